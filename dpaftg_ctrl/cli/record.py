"""``dpaftg record``: hand-guided demonstrations on the real cell, every device at its native rate.

The arms move in the controller's own hand-guiding mode with FRI only monitoring (the Sunrise application
opens its FRI session without a motion overlay, so it never leaves MONITORING_READY): nothing is commanded.
A robot whose session is in a command state is refused at the start (exit 2), and ends the episode in progress
(kept, marked incomplete) should it enter one. Episodes start and stop by key press (Enter, or ``s`` + Enter
on a pipe; ``q`` quits), by the gripper's button (``--button-can-id``), or with ``--start now`` /
``--duration``. The store is the collect format (docs/lab-demonstrations.md; dpaftg_ctrl.recording.native).

``--emulate`` records against the emulators of ``dpaftg check-hw --emulate`` instead, the FRI emulators
hand-guided along a slow motion of every joint (``emulate_fri_hand_guided``); every emulator keeps its rate
on its own schedule (a stall of its thread is made up for, as hardware with its own clock would), so that
the recorded sample counts measure the drivers and the recorder.

Exit status: 0 done; 1 a device failed; 2 refused (config, simulated cell, commanding session); 130 stopped by
Ctrl-C or SIGTERM (an episode in progress is kept, marked incomplete).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
import tempfile
import threading
import time
from datetime import UTC
from pathlib import Path
from typing import Any

__all__ = ["GUIDED_POSTURE", "emulate_fri_hand_guided", "guided_motion", "register"]

GUIDED_POSTURE = (0.0, 0.7, 0.0, -1.3, 0.0, 1.1, 0.0)
COMMANDING = ("COMMANDING_WAIT", "COMMANDING_ACTIVE")
FIRST_SAMPLES_S = 5.0
CHECK_EVERY_S = 0.1


def guided_motion(q0: Any, seed: int = 0) -> Any:
    """What a person guiding the arm might do: every joint swings slowly about ``q0`` (0.05-0.15 rad,
    0.2-0.5 Hz), starting at rest."""
    import numpy as np

    rng = np.random.default_rng(seed)
    q0 = np.asarray(q0, dtype=np.float64)
    amp = rng.uniform(0.05, 0.15, q0.shape)
    freq = rng.uniform(0.2, 0.5, q0.shape)

    def motion(t: float) -> Any:
        return q0 + amp * (1.0 - np.cos(2 * math.pi * freq * t)) / 2

    return motion


def emulate_fri_hand_guided(config: Any, stack: contextlib.ExitStack, workdir: Path) -> Any:
    """The FRI controller emulator of ``dpaftg check-hw --emulate``, in hand-guiding mode: the session held
    at MONITORING_READY, the joints moved by ``guided_motion`` from the arm's ``initial_q`` (else
    GUIDED_POSTURE)."""
    from dpaftg_ctrl.refs import resolve

    start_emulator = resolve("dpaftg_ctrl.drivers.fri.emulate:start_emulator")  # the core reaches drivers by name
    q0 = config.initial_q if config.initial_q is not None else GUIDED_POSTURE
    # catch_up_s: a stall of the emulator's thread (a loaded host) delays its cycles, it does not drop them,
    # as the controller's real-time clock would not: the recorded rate is then the driver's and the recorder's
    emu, emulated = start_emulator(config.model_copy(update={"initial_q": tuple(q0)}), stack, catch_up_s=1.0)
    emu.hand_guide(guided_motion(q0, seed=config.port))  # before the driver connects: it sees a guided arm
    return emulated


def _session_states(cell: Any) -> dict[str, str]:
    details = {name: r.health().detail for name, r in cell.robots.items()}
    return {name: str(d["session_state"]) for name, d in details.items() if "session_state" in d}


def _commanding(cell: Any) -> str | None:
    bad = {n: s for n, s in _session_states(cell).items() if s in COMMANDING}
    if not bad:
        return None
    return (f"FRI session of {', '.join(f'{n} in {s}' for n, s in bad.items())}: the arm would be held, not "
            "hand-guided. Start the Sunrise application's hand-guiding mode with FRI opened for monitoring only")


def _wait_first_samples(cell: Any, timeout: float) -> list[str]:
    """Names of the devices without a sample after ``timeout`` s (empty: all have one)."""
    deadline = time.monotonic() + timeout
    while True:
        missing = [d.name for d in cell.devices() if d.read() is None]
        if not missing or time.monotonic() > deadline:
            return missing
        time.sleep(0.02)


def _episode_attrs(cfg: Any, args: argparse.Namespace) -> dict[str, Any]:
    from datetime import datetime


    native = {}
    for r in cfg.robots:
        period = getattr(r, "send_period_ms", None)
        native[f"joints/{r.name}"] = None if period is None else 1000.0 / period
    for s in cfg.force_sensors:
        native[f"wrench/{s.name}"] = getattr(s, "rate_hz", None)
    for c in cfg.cameras:
        native[f"camera/{c.name}"] = getattr(c, "fps", None)
    for g in cfg.grippers:
        native[f"gripper/{g.name}"] = getattr(g, "encoder_rate_hz", None)
    return {
        "cell": cfg.name, "policy": "hand-guided", "seed": 0, "shape": args.shape, "operator": args.operator,
        "notes": args.notes, "source": "hand-guided", "robot_order": [r.name for r in cfg.robots],
        "dofs": [r.robot_model(placed=False).dof for r in cfg.robots],
        "force_sensor_order": [s.name for s in cfg.force_sensors], "camera_order": [c.name for c in cfg.cameras],
        "gripper_order": [g.name for g in cfg.grippers], "control_hz": cfg.rates.control_hz,
        "planner_hz": cfg.rates.planner_hz, "hidden": {}, "phase_names": [], "configured_rates_hz": native,
        "started_at": datetime.now(UTC).isoformat(timespec="seconds"),
    }


class _Terminated(Exception):
    """SIGTERM: the episode in progress is kept, marked incomplete."""


def _on_sigterm(signum: int, frame: Any) -> None:
    raise _Terminated()


def cmd_record(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.cell import Cell, CellError
    from dpaftg_ctrl.config.cell import load_cell_config
    from dpaftg_ctrl.config.errors import ConfigError

    try:
        cfg = load_cell_config(args.cell)
    except (ConfigError, OSError) as exc:
        print(f"dpaftg record: {exc}", file=sys.stderr)
        return 2
    if cfg.is_simulated:
        print(f"dpaftg record: {args.cell} is a simulated cell: nothing to hand-guide (record the scripted "
              "expert with dpaftg collect)", file=sys.stderr)
        return 2
    button_cfg = None
    if args.button_can_id is not None:
        grippers = [g for g in cfg.grippers if args.button_gripper in (None, g.name)]
        if len(grippers) != 1 or not hasattr(grippers[0], "channel"):
            print(f"dpaftg record: --button-can-id needs one CAN gripper (--button-gripper NAME); the cell has "
                  f"{[g.name for g in cfg.grippers]}", file=sys.stderr)
            return 2
        button_cfg = grippers[0]
    old_handler = None
    if threading.current_thread() is threading.main_thread():
        old_handler = signal.signal(signal.SIGTERM, _on_sigterm)
    with contextlib.ExitStack() as stack:
        if old_handler is not None:
            stack.callback(signal.signal, signal.SIGTERM, old_handler)
        if args.emulate:
            from dpaftg_ctrl.cli.hw import emulated_cell

            workdir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="dpaftg-record-")))
            try:
                cfg = emulated_cell(cfg, stack, workdir, emulators={
                    "kuka_fri": "dpaftg_ctrl.cli.record:emulate_fri_hand_guided"})
            except Exception as exc:
                print(f"dpaftg record: cannot start the emulators: {type(exc).__name__}: {exc}", file=sys.stderr)
                return 1
            if button_cfg is not None:
                button_cfg = next(g for g in cfg.grippers if g.name == button_cfg.name)
            print(f"emulators started on loopback for {len(cfg.devices())} devices (arms hand-guided)", flush=True)
        try:
            cell = Cell.from_config(cfg)
            stack.callback(cell.close)  # stop() reaches no arm in monitoring mode: FRI sends positions only
            cell.connect()               # in COMMANDING_ACTIVE
        except CellError as exc:
            print(f"dpaftg record: {exc}", file=sys.stderr)
            return 1
        missing = _wait_first_samples(cell, FIRST_SAMPLES_S)
        if missing:
            print(f"dpaftg record: no sample from {missing} within {FIRST_SAMPLES_S} s", file=sys.stderr)
            return 1
        why = _commanding(cell)
        if why is not None:
            print(f"dpaftg record: {why}", file=sys.stderr)
            return 2
        button = None
        if button_cfg is not None:
            from dpaftg_ctrl.refs import resolve

            button = resolve("dpaftg_ctrl.drivers.can_gripper.button:open_button")(button_cfg, args.button_can_id)
            stack.callback(button.close)
        keys = None
        if args.start != "now" or args.duration is None:
            from dpaftg_ctrl.recording.triggers import KeyTrigger

            keys = KeyTrigger()
            stack.callback(keys.close)
        try:
            return _session(cell, cfg, args, keys, button)
        except (KeyboardInterrupt, _Terminated):
            print("interrupted", file=sys.stderr)
            return 130


def _session(cell: Any, cfg: Any, args: argparse.Namespace, keys: Any, button: Any) -> int:
    from dpaftg_ctrl.recording import EpisodeStore
    from dpaftg_ctrl.recording.native import NativeRecorder

    store = EpisodeStore(args.out, mode="a")
    how = ["Enter" if keys is not None else None, "the gripper button" if button is not None else None]
    how_text = " or ".join(h for h in how if h) or "--duration"
    states = _session_states(cell)
    print(f"ready: {len(cell.devices())} devices streaming" + (f"; FRI {states}" if states else "")
          + f"; start/stop with {how_text}" + ("; q quits" if keys is not None else ""), flush=True)
    done = 0
    rec: NativeRecorder | None = None
    started = 0.0
    pending_start = args.start == "now"
    next_check = 0.0
    try:
        while True:
            events = keys.take() if keys is not None else []
            if button is not None:
                events += ["toggle"] * button.presses()
            now = time.monotonic()
            if rec is not None and args.duration is not None and now - started >= args.duration:
                events.append("toggle")
            if rec is not None and now >= next_check:
                next_check = now + CHECK_EVERY_S
                why = _commanding(cell)
                if why is not None:
                    _finish(rec, complete=False, status="incomplete", incomplete_reason=why)
                    print(f"dpaftg record: {why}", file=sys.stderr)
                    return 2
            if pending_start:
                events.insert(0, "toggle")
                pending_start = False
            for ev in events:
                if ev == "toggle" and rec is None:
                    writer = store.create_episode(_episode_attrs(cfg, args), background=True)
                    rec = NativeRecorder(cell, writer)
                    rec.start()
                    started = time.monotonic()
                    print(f"{writer.name}: recording -> {args.out}", flush=True)
                elif ev == "toggle" and rec is not None:
                    _finish(rec, complete=True)
                    rec = None
                    done += 1
                    if args.episodes is not None and done >= args.episodes:
                        return 0
                    if args.start == "now":
                        pending_start = True
                elif ev in ("quit", "eof"):
                    if rec is not None:
                        _finish(rec, complete=True)
                        rec = None
                    return 0
            time.sleep(0.01)
    except BaseException:
        if rec is not None:
            _finish(rec, complete=False, status="interrupted")
        raise


def _finish(rec: Any, complete: bool, **attrs: Any) -> None:
    name = rec.writer.name
    summary = rec.finish(complete=complete, **attrs)
    rates = ", ".join((f"{s} {v['rows']} @ {v['rate_hz']:.1f} Hz" if v["rate_hz"] else f"{s} {v['rows']}")
                      + (f" (LOST {v['overflow']}: capture queue full)" if v.get("overflow") else "")
                      for s, v in summary["streams"].items())
    state = "complete" if complete and "incomplete_reason" not in summary else "INCOMPLETE"
    print(f"{name}: {state}; {rates}", flush=True)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("record", help="hand-guided demonstrations: every device of the cell at its native rate")
    p.add_argument("--cell", required=True, help="cell YAML (a real cell)")
    p.add_argument("--out", required=True, help="episode store (created or appended to)")
    p.add_argument("--emulate", action="store_true", help="record the device emulators (hand-guided arms)")
    p.add_argument("--shape", default="", help="the workpiece's shape (episode metadata)")
    p.add_argument("--operator", default="", help="who demonstrated (episode metadata)")
    p.add_argument("--notes", default="", help="free text (episode metadata)")
    p.add_argument("--start", choices=("key", "now"), default="key",
                   help="key: wait for Enter or the button; now: start at once (and again after each stop)")
    p.add_argument("--duration", type=float, default=None, help="stop each episode after this many seconds")
    p.add_argument("--episodes", type=int, default=None, help="quit after this many episodes")
    p.add_argument("--button-can-id", type=lambda s: int(s, 0), default=None, metavar="ID",
                   help="start/stop on the gripper button: the CAN id its node sends (e.g. 0x7E0)")
    p.add_argument("--button-gripper", default=None, help="the gripper whose bus carries the button")
    p.set_defaults(func=cmd_record)
