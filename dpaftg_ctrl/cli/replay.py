"""``dpaftg replay STORE --episode N --cell C``: an episode's commands through the shield before an arm moves.

Where it plays (dpaftg_ctrl.runtime.replay):

- a simulated cell: lockstep, the world reset with the episode's seed and workpiece, the arms started at the
  episode's first posture;
- a real cell: always first the shield alone on joints integrated from its own commands (``kinematic``);
  with ``--emulate`` then against the device emulators (thread mode, the FRI emulators started at the
  episode's first posture); with ``--hardware --speed-scale S`` (S <= MAX_HARDWARE_SPEED) on the arms
  themselves, only when the kinematic check stayed within ``--max-change``, every arm stands within
  START_TOLERANCE_RAD of the episode's first posture, and the operator confirmed (or ``--yes``).

The report: how much the shield changed the commands (RMS and largest, rad/s; changed ticks; relative
change), which limits were active on how many ticks, the events, and how far the replayed joints strayed from
the recording's. Exit status: 0 within ``--max-change`` (RMS, rad/s), 3 beyond it or stopped by the shield or
monitor, 2 refused.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

__all__ = ["MAX_HARDWARE_SPEED", "START_TOLERANCE_RAD", "register"]

MAX_HARDWARE_SPEED = 0.5
START_TOLERANCE_RAD = 0.05
DEFAULT_MAX_CHANGE = 0.05  # rad/s RMS over every joint and tick
READY_TIMEOUT_S = 10.0


def _episode(store_path: str, which: str) -> Any:
    from dpaftg_ctrl.cli import CommandError
    from dpaftg_ctrl.recording import EpisodeStore

    store = EpisodeStore(store_path, mode="r")
    names = store.episodes()
    name = which if which in names else (f"episode_{int(which):06d}" if which.isdigit() else which)
    if name not in names:
        raise CommandError(f"dpaftg replay: no complete episode '{which}' in {store_path} (have {names[:10]}"
                           f"{' ...' if len(names) > 10 else ''})")
    return store.read(name)


def emulate_fri_process(config: Any, stack: contextlib.ExitStack, workdir: Path) -> Any:
    """The FRI controller emulator for one arm in a process of its own (as the controller is its own machine:
    a collection pause of this process must not stall the arm's datagrams), started at ``initial_q``; each on a
    loopback address of its own (127.0.0.N), as a cell file refuses two arms behind one controller."""
    import subprocess

    from dpaftg_ctrl.net import free_udp_port, loopback_host

    port = free_udp_port()
    host = loopback_host()
    argv = [sys.executable, "-m", "dpaftg_ctrl.drivers.fri.emulator_cli", "--client-port", str(port), "--version",
            config.fri_version, "--period-ms", str(config.send_period_ms), "--stage-cycles", "3",
            "--bind-host", host]
    if config.initial_q is not None:  # "--initial-q=...": the first value may start with "-"
        argv.append("--initial-q=" + ",".join(repr(float(v)) for v in config.initial_q))
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)

    def stop() -> None:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)

    stack.callback(stop)
    line = proc.stdout.readline() if proc.stdout is not None else ""
    if "emulator on" not in line:
        raise RuntimeError(f"the FRI emulator for {config.name} did not start (exit code {proc.poll()})")
    return config.model_copy(update={"bind_host": "127.0.0.1", "port": port, "controller_host": host})


def _with_start(cfg: Any, commands: Any) -> Any:
    """``cfg`` with every robot's initial_q at the episode's first posture."""
    first = commands.split(commands.q[0])
    robots = tuple(r.model_copy(update={"initial_q": tuple(float(v) for v in first[r.name])})
                   if r.name in first else r for r in cfg.robots)
    return cfg.model_copy(update={"robots": robots})


def _check_cell(cfg: Any, commands: Any) -> str | None:
    robots = [r.name for r in cfg.robots]
    if robots != commands.robots:
        return f"the episode's robots {commands.robots} are not the cell's {robots}"
    return None


def _run_cell(cfg: Any, commands: Any, mode: str, seed: int, speed: float) -> Any:
    """Replay on a built cell (simulated: lockstep; else thread mode). Returns the report."""
    import numpy as np

    from dpaftg_ctrl.cell import KINDS, Cell
    from dpaftg_ctrl.runtime.replay import ReplayPolicy, ShieldProbe, tracking_error
    from dpaftg_ctrl.runtime.shield import default_shield

    policy = ReplayPolicy(commands, cfg.rates.control_hz, speed)
    flt, mon = default_shield(cfg)
    probe = ShieldProbe(flt, commands.robots, 1.0 / cfg.rates.control_hz)
    path: list[tuple[float, Any]] = []

    def on_tick(info: Any) -> bool:
        if info.obs is not None:  # the joints this tick's command started from: episode time one tick back
            path.append((policy.episode_time - policy.dt * policy.s,
                         np.concatenate([info.obs.joints[r].q for r in commands.robots])))
        return policy.finished

    duration = commands.duration / speed + 2.0 / cfg.rates.control_hz
    # the replay is open loop and plans nothing: a real cell's cameras are neither needed nor opened (a camera
    # pipeline's start and stop are the slowest and least reliable part of opening a cell)
    kinds = KINDS if cfg.is_simulated else tuple(k for k in KINDS if k != "camera")
    cell = Cell.from_config(cfg, kinds=kinds)
    with cell, contextlib.ExitStack() as stack:
        if not cfg.is_simulated:
            # the runner collects and freezes the heap right before its first tick: a full collection here
            # (0.15-0.2 s with torch and pybullet loaded) holds every driver's receive thread back, and the first
            # tick found the F/T sample stale (a stop at tick 0). Collected and frozen now, before the wait for
            # fresh samples, the runner's own collection has little left to do.
            gc.collect()
            gc.freeze()
            stack.callback(gc.unfreeze)
            _wait_ready(cell, READY_TIMEOUT_S)
        if cfg.is_simulated:
            from dpaftg_ctrl.runtime.lockstep import LockstepRunner

            runner: Any = LockstepRunner(cell, policy, safety_filter=probe, monitor=mon)
            result = runner.run_episode(duration, seed=seed, on_tick=on_tick)
        else:
            from dpaftg_ctrl.runtime.realtime import RealtimeRunner

            runner = RealtimeRunner(cell, policy, safety_filter=probe, monitor=mon, mode="thread",
                                    realtime_priority=... if mode == "hardware" else None)
            result = runner.run(duration, seed=seed, on_tick=on_tick)
    rep = probe.report(mode, speed, commands.dofs)
    rep.aborted, rep.abort_reason = result.aborted, result.abort_reason
    events: dict[str, int] = {}
    for ev in result.events:  # the runner's: the filter's and the monitor's, as the run saw them
        key = f"{ev.severity.name} {ev.kind.value}: {ev.message}"[:120]
        events[key] = events.get(key, 0) + 1
    rep.events = events
    rep.tracking_max_rad = tracking_error(commands, path)
    if path:
        rep.travel_rad = float(np.abs(np.stack([q for _, q in path]) - path[0][1]).max())
    return rep


def _wait_ready(cell: Any, timeout: float) -> None:
    """Until every FRI session is COMMANDING_ACTIVE and every device's newest sample is fresh (at most
    ``timeout`` s; the runner's own checks then stop the replay if they are not)."""
    import time

    stale = cell.config.safety.stale_joint_s
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        healths = [d.health() for d in cell.devices()]
        sessions = [h.detail.get("session_state") for h in healths if "session_state" in h.detail]
        fresh = all(h.age_s is not None and h.age_s < stale for h in healths)
        if fresh and all(s == "COMMANDING_ACTIVE" for s in sessions):
            return
        time.sleep(0.02)


def _print(rep: Any, label: str, bound: float) -> None:
    at = rep.change_max_at
    where = f" ({at['robot']} joint {at['joint']} at t={at['t']:.2f} s)" if at else ""
    share = rep.changed_ticks / rep.ticks if rep.ticks else 0.0
    print(f"{label}: {rep.ticks} ticks at speed {rep.speed_scale:g}; shield change rms {rep.change_rms:.4f} rad/s "
          f"(bound {bound:g}), max {rep.change_max:.4f} rad/s{where}, {rep.changed_ticks} ticks changed "
          f"({share:.1%}), relative {rep.relative_change:.2%}", flush=True)
    active = ", ".join(f"{k} ({v} ticks)" for k, v in rep.active.items()) or "none"
    print(f"  limits active: {active}", flush=True)
    if rep.events:
        print("  events: " + "; ".join(f"{k} x{v}" for k, v in rep.events.items()), flush=True)
    if rep.tracking_max_rad is not None:
        print(f"  replayed joints within {rep.tracking_max_rad:.4f} rad of the recording's", flush=True)
    if rep.skipped_ticks:
        print(f"  the control loop ran late: {rep.skipped_ticks} control periods skipped (not played late), "
              f"longest gap between ticks {rep.longest_gap_s * 1e3:.1f} ms", flush=True)
    if rep.aborted:
        print(f"  STOPPED: {rep.abort_reason}", flush=True)


def _passed(rep: Any, bound: float) -> bool:
    return not rep.aborted and rep.change_rms <= bound


def cmd_replay(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.config.cell import load_cell_config
    from dpaftg_ctrl.config.errors import ConfigError
    from dpaftg_ctrl.runtime.replay import episode_commands, kinematic_replay

    try:
        cfg = load_cell_config(args.cell)
    except (ConfigError, OSError) as exc:
        print(f"dpaftg replay: {exc}", file=sys.stderr)
        return 2
    episode = _episode(args.store, args.episode)
    commands = episode_commands(episode)
    why = _check_cell(cfg, commands)
    if why is None and abs(commands.control_hz - cfg.rates.control_hz) > 1e-9:
        why = f"the episode's control rate {commands.control_hz:g} Hz is not the cell's {cfg.rates.control_hz:g} Hz"
    speed = args.speed_scale
    if why is None and args.hardware:
        if cfg.is_simulated:
            why = "--hardware on a simulated cell"
        elif args.emulate:
            why = "--hardware and --emulate together"
        elif speed is None or not 0 < speed <= MAX_HARDWARE_SPEED:
            why = f"--hardware needs --speed-scale in (0, {MAX_HARDWARE_SPEED}] (a reduced speed)"
    if why is None and speed is not None and not 0 < speed <= 1:
        why = f"--speed-scale {speed}: must be in (0, 1]"
    if why is not None:
        print(f"dpaftg replay: {why}", file=sys.stderr)
        return 2
    speed = 1.0 if speed is None else speed
    a = episode.attrs
    print(f"replay {episode.name} of {args.store} ({a.get('source') or a.get('policy')}, shape "
          f"{a.get('shape') or '-'}, seed {a.get('seed')}, {commands.duration:.2f} s) on {cfg.name}", flush=True)
    seed = int(args.seed if args.seed is not None else a.get("seed", 0) or 0)
    reports = []
    cfg = _with_start(cfg, commands)
    if cfg.is_simulated:
        sim = cfg.simulation
        shape = a.get("shape")
        if shape and shape != sim.workpiece:
            cfg = cfg.model_copy(update={"simulation": sim.model_copy(update={"workpiece": str(shape)})})
        rep = _run_cell(cfg, commands, "simulated", seed, speed)
        _print(rep, "simulated cell", args.max_change)
        reports.append(rep)
    else:
        rep, _ = kinematic_replay(cfg, commands, speed)
        _print(rep, "shield alone (kinematic)", args.max_change)
        reports.append(rep)
        if args.emulate:
            from dpaftg_ctrl.cli.hw import emulated_cell

            with contextlib.ExitStack() as stack:
                workdir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="dpaftg-replay-")))
                emu_cfg = emulated_cell(cfg, stack, workdir, emulators={
                    "kuka_fri": "dpaftg_ctrl.cli.replay:emulate_fri_process"})
                rep = _run_cell(emu_cfg, commands, "emulators", seed, speed)
            _print(rep, "emulators", args.max_change)
            reports.append(rep)
        elif args.hardware:
            if not _passed(rep, args.max_change):
                print(f"dpaftg replay: not moving the arms: the shield changed the commands by "
                      f"{rep.change_rms:.4f} rad/s RMS (bound {args.max_change:g})", file=sys.stderr)
                return 3
            code = _hardware(cfg, commands, args, reports, seed=seed, speed=speed)
            if code is not None:
                return code
        else:
            print("  (add --emulate to replay against the device emulators, --hardware --speed-scale S to move "
                  "the arms)", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({"episode": episode.name, "store": args.store, "cell": cfg.name,
                                               "max_change": args.max_change,
                                               "reports": [r.to_dict() for r in reports]}, indent=1))
    return 0 if all(_passed(r, args.max_change) for r in reports) else 3


def _hardware(cfg: Any, commands: Any, args: argparse.Namespace, reports: list[Any], *, seed: int,
              speed: float) -> int | None:
    """The arms themselves; None when it ran (the report appended), else the exit status of a refusal."""
    import numpy as np

    from dpaftg_ctrl.cell import Cell

    first = commands.split(commands.q[0])
    probe_cell = Cell.from_config(cfg, kinds=("robot",))
    with probe_cell:
        import time

        deadline = time.monotonic() + 5.0
        while any(r.read() is None for r in probe_cell.robots.values()) and time.monotonic() < deadline:
            time.sleep(0.02)
        far = {}
        for name, robot in probe_cell.robots.items():
            s = robot.read()
            if s is None:
                print(f"dpaftg replay: no joint state from {name}", file=sys.stderr)
                return 2
            d = float(np.abs(np.asarray(s.q) - first[name]).max())
            if d > START_TOLERANCE_RAD:
                far[name] = d
    if far:
        print("dpaftg replay: not at the episode's first posture (bring the arms there by hand-guiding or the "
              "pendant): " + ", ".join(f"{n} off by {d:.3f} rad" for n, d in far.items()), file=sys.stderr)
        return 2
    if not args.yes:
        print(f"move the arms of {cfg.name} along {commands.duration / speed:.1f} s at speed {speed:g}? "
              "type 'yes': ", end="", flush=True)
        if sys.stdin.readline().strip() != "yes":
            print("dpaftg replay: not confirmed; nothing moved", file=sys.stderr)
            return 2
    rep = _run_cell(cfg, commands, "hardware", seed, speed)
    _print(rep, "hardware", args.max_change)
    reports.append(rep)
    return None


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="play an episode's commands through the shield (sim, emulators, hardware)")
    p.add_argument("store", help="episode store")
    p.add_argument("--episode", required=True, help="episode index or name (episode_000003)")
    p.add_argument("--cell", required=True, help="cell YAML: simulated, or real (with --emulate / --hardware)")
    p.add_argument("--emulate", action="store_true", help="a real cell: replay against the device emulators")
    p.add_argument("--hardware", action="store_true", help="a real cell: move the arms (needs --speed-scale)")
    p.add_argument("--speed-scale", type=float, default=None,
                   help=f"play the same path slower (0 < S <= 1; <= {MAX_HARDWARE_SPEED} on hardware)")
    p.add_argument("--max-change", type=float, default=DEFAULT_MAX_CHANGE,
                   help="bound on the shield's RMS change of the commands (rad/s): beyond it exit 3 and, before "
                        "--hardware, nothing moves")
    p.add_argument("--seed", type=int, default=None, help="simulated cell: the world's seed (default: the episode's)")
    p.add_argument("--yes", action="store_true", help="--hardware: do not ask for confirmation")
    p.add_argument("--json", help="write the reports here")
    p.set_defaults(func=cmd_replay)
