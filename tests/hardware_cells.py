"""Lab cells whose devices are emulators, for the ``dpaftg replay --hardware`` tests (tests/test_replay_cli.py).

Run as a script, it replays one episode with ``--hardware`` on such a cell in a fresh process, the arms'
controllers each emulated in a process of its own (as on a lab's machines): the replay's timing is what is
checked, and the pytest process holds every earlier test's threads and objects.

    python tests/hardware_cells.py STORE CELL WORKDIR [replay options...]
"""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path

import numpy as np
import yaml

ARMS: list = []  # the in-process emulators of the newest hardware_cell, in the order the cell lists its arms


def emulated_arm(config, stack: contextlib.ExitStack, workdir: Path):
    """The driver table's FRI emulator in this process, at ``initial_q``, on a loopback address of its own (a
    cell file refuses two arms behind one controller); kept in ARMS."""
    from dpaftg_ctrl.drivers.fri.emulate import start_emulator
    from dpaftg_ctrl.net import loopback_host

    emulator, emulated = start_emulator(config, stack, host=loopback_host(), catch_up_s=1.0)
    ARMS.append(emulator)
    return emulated


@contextlib.contextmanager
def hardware_cell(cell_file: Path, episode_store: Path, workdir: Path, offset: float = 0.0,
                  arms: str = f"{__name__}:emulated_arm"):
    """A cell file whose devices are emulators (the arms at the episode's first posture, + ``offset`` rad on
    the chisel arm's first joint), as a real cell's file points at the hardware; with the arms' start joints
    (those of this process's emulators). ``arms``: the arms' emulator; the default's joints can be looked at
    (``moved``), emulate_fri_process runs each in a process of its own, as a controller is a machine of its
    own."""
    from dpaftg_ctrl.cli.hw import emulated_cell
    from dpaftg_ctrl.cli.replay import _with_start
    from dpaftg_ctrl.config.cell import load_cell_config
    from dpaftg_ctrl.recording import EpisodeStore
    from dpaftg_ctrl.runtime.replay import episode_commands

    commands = episode_commands(EpisodeStore(episode_store, mode="r").read("episode_000000"))
    cfg = _with_start(load_cell_config(cell_file), commands)
    if offset:
        q0 = list(cfg.robots[0].initial_q)
        q0[0] += offset
        cfg = cfg.model_copy(update={"robots": (cfg.robots[0].model_copy(update={"initial_q": tuple(q0)}),
                                                *cfg.robots[1:])})
    ARMS.clear()
    with contextlib.ExitStack() as stack:
        emu_cfg = emulated_cell(cfg, stack, workdir, emulators={"kuka_fri": arms})
        data = emu_cfg.model_dump(mode="json", exclude_none=True)
        data["runtime"]["realtime_priority"] = None  # no SCHED_FIFO for a test process
        path = workdir / "hardware.yaml"
        path.write_text(yaml.safe_dump(data))
        yield path, [np.array(a.q) for a in ARMS]


def moved(start: list[np.ndarray]) -> float:
    """The largest joint travel of any emulated arm since ``start``."""
    return max(float(np.abs(a.q - q0).max()) for a, q0 in zip(ARMS, start, strict=True))


if __name__ == "__main__":
    from dpaftg_ctrl.cli import main

    store, cell_file, workdir = (Path(a) for a in sys.argv[1:4])
    with hardware_cell(cell_file, store, workdir, arms="dpaftg_ctrl.cli.replay:emulate_fri_process") as (cell, _):
        code = main(["replay", str(store), "--episode", "0", "--cell", str(cell), "--hardware", *sys.argv[4:]])
    sys.exit(code)
