import sys

from dpaftg_ctrl.cli import main

sys.exit(main())
