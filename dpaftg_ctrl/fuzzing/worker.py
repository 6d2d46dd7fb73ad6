"""``python -m dpaftg_ctrl.fuzzing.worker``: the process that runs a fuzz target's cases (see ``runner``)."""

from __future__ import annotations

import sys

from dpaftg_ctrl.fuzzing.runner import main

if __name__ == "__main__":
    sys.exit(main())
