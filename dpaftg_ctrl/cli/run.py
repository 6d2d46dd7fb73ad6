"""``dpaftg run``, ``dpaftg planner-node``, ``dpaftg control-node``, ``dpaftg view``.

``run`` drives the simulated cell or the hardware identically: the cell file's ``runtime.mode`` (or
``--mode``) picks lockstep, thread or process (then a planner node is started as a child process on loopback).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dpaftg_ctrl.cli import CommandError
from dpaftg_ctrl.config.overrides import add_set_argument

if TYPE_CHECKING:
    from dpaftg_ctrl.cell import Cell
    from dpaftg_ctrl.config.cell_config import CellConfig
    from dpaftg_ctrl.policy import Policy

__all__ = ["register"]


def load_policy(spec: str, cfg: CellConfig) -> Policy:
    """A registered policy name (``expert``) or a checkpoint directory (its ``config.json`` names the policy);
    one that cannot be loaded raises PolicyError (exit 2)."""
    from dpaftg_ctrl.policy_registry import load_policy as build

    return build(spec, cfg)


def _load_cell(path: str, overrides: list[str] | None = None) -> CellConfig:
    from dpaftg_ctrl.config.cell import load_cell_config

    return load_cell_config(path, overrides=overrides or ())


def _print_result(i: int, res: Any) -> None:
    s = res.stats
    cost = s["tick_cost_us"]
    line = (f"episode {i}: {res.ticks} ticks ({res.duration:.2f} s), plans {res.plans}, "
            f"tick cost p50 {cost['p50']:.0f} us p99 {cost['p99']:.0f} us, overruns {s['overruns']}")
    if "jitter_ms" in s:
        line += f", jitter p99 {s['jitter_ms']['p99']:.3f} ms"
    if res.aborted:
        line += f"; STOPPED: {res.abort_reason}"
    elif res.completed:
        line += "; completed"
    print(line, flush=True)


def _cmd_run(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.cell import Cell

    cfg = _load_cell(args.cell, args.overrides)
    mode = args.mode or cfg.runtime.mode
    policy = load_policy(args.policy, cfg)
    store = None
    if args.record:
        from dpaftg_ctrl.recording import EpisodeStore

        store = EpisodeStore(args.record, mode="a")
    cell = Cell.from_config(cfg)
    aborted = 0
    with cell:
        if mode == "lockstep":
            from dpaftg_ctrl.runtime.lockstep import LockstepRunner

            for i in range(args.episodes):
                writer = store.create_episode({}) if store is not None else None
                runner = LockstepRunner(cell, policy, planner_latency=args.latency, recorder=writer)
                res = runner.run_episode(args.duration, seed=args.seed + i)
                _print_result(i, res)
                aborted += res.aborted
        else:
            res = _run_realtime(cell, policy, mode, args, store)
            _print_result(0, res)
            aborted += res.aborted
    return 1 if aborted else 0


def _run_realtime(cell: Cell, policy: Policy, mode: str, args: argparse.Namespace, store: Any) -> Any:
    from dpaftg_ctrl.bus.session import free_tcp_endpoint, open_session
    from dpaftg_ctrl.bus.telemetry import ControlTelemetry

    cfg = cell.config
    writer = store.create_episode({}) if store is not None else None
    if mode == "thread":
        from dpaftg_ctrl.bus.keys import Keys
        from dpaftg_ctrl.runtime.realtime import RealtimeRunner

        session = open_session(cfg.bus) if cfg.bus.enabled and cfg.runtime.telemetry else None
        try:
            telemetry = None if session is None else ControlTelemetry(
                session, Keys(cfg.bus.key_prefix, cfg.name), list(cell.robots), list(cell.force_sensors),
                list(cell.grippers))
            runner = RealtimeRunner(cell, policy, mode="thread", recorder=writer, telemetry=telemetry)
            return runner.run(args.duration, seed=args.seed)
        finally:
            if session is not None:
                session.close()
    from dpaftg_ctrl.bus.control import ControlNode
    from dpaftg_ctrl.bus.planner_child import wait_for_planner

    endpoint = free_tcp_endpoint()
    session = None if cfg.bus.io_process else open_session(cfg.bus, listen=(endpoint,), connect=())
    child = None
    try:
        node = ControlNode.create(cell, policy, session, recorder=writer, hold_on_plan_timeout=False,
                                  listen=(endpoint,), connect=())
        try:
            sets = [a for item in args.overrides for a in ("--set", item)]  # the same cell as this process
            child = subprocess.Popen([sys.executable, "-m", "dpaftg_ctrl", "planner-node", "--cell", args.cell,
                                      "--policy", args.policy, "--connect", endpoint, "--seed", str(args.seed),
                                      *sets], stdout=subprocess.PIPE, text=True)
            wait_for_planner(child, 60.0)
            return node.runner.run(args.duration, seed=args.seed)
        finally:
            node.close()
    finally:
        if child is not None:
            child.terminate()
            child.wait(5)
        if session is not None:
            session.close()


def _cmd_planner_node(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.bus.keys import Keys
    from dpaftg_ctrl.bus.nodes import PlannerNode
    from dpaftg_ctrl.bus.session import open_session
    from dpaftg_ctrl.cell import Cell

    cfg = _load_cell(args.cell, args.overrides)
    policy = load_policy(args.policy, cfg)
    policy.reset(args.seed)
    dofs = {r.name: r.robot_model(placed=False).dof for r in cfg.robots}
    cam_cell = None
    cameras: dict[str, Any] = {}
    if policy.requirements.cameras:
        if cfg.is_simulated:
            raise CommandError("dpaftg planner-node: the simulated cameras live in the control process; run a "
                               "camera-using policy on a simulated cell in lockstep or thread mode")
        cam_cell = Cell.from_config(cfg, kinds=("camera",))
        cam_cell.connect()
        cameras = cam_cell.cameras
    overrides: dict[str, Any] = {}
    if args.connect:
        overrides = {"listen": (), "connect": tuple(args.connect)}
    session = open_session(cfg.bus, **overrides)
    node = PlannerNode(session, Keys(cfg.bus.key_prefix, cfg.name), cfg, policy, cameras, dofs=dofs)
    print(f"planner node for cell '{cfg.name}' at {cfg.rates.planner_hz:g} Hz", flush=True)
    try:
        node.run(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        node.close()
        session.close()
        if cam_cell is not None:
            cam_cell.close()
    print(f"planner node: {node.plans} plans published, {node.errors} messages refused", flush=True)
    return 0


def _cmd_control_node(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.bus.control import ControlNode
    from dpaftg_ctrl.bus.session import open_session
    from dpaftg_ctrl.cell import Cell

    cfg = _load_cell(args.cell, args.overrides)
    policy = load_policy(args.policy, cfg)
    writer = None
    if args.record:
        from dpaftg_ctrl.recording import EpisodeStore

        writer = EpisodeStore(args.record, mode="a").create_episode({})
    session = None if cfg.bus.io_process else open_session(cfg.bus)
    cell = Cell.from_config(cfg)
    try:
        with cell:
            node = ControlNode.create(cell, policy, session, recorder=writer, hold_on_plan_timeout=True)
            try:
                res = node.runner.run(args.duration, seed=args.seed)
            finally:
                node.close()
        _print_result(0, res)
        print(f"plans received {node.plans.received}, refused {node.plans.refused}, resumes "
              f"{res.extra.get('resumes', 0)}", flush=True)
    finally:
        if session is not None:
            session.close()
    return 1 if res.aborted else 0


def _cmd_view(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.runtime import view

    if args.rerun or args.save:
        return _view_rerun(args)
    if args.recording:
        return view.show_recording(Path(args.recording), args.episode, args.plot)
    if not args.cell:
        raise CommandError("dpaftg view: give --cell CONFIG (live) or --recording PATH (saved run)")
    return view.show_live(_load_cell(args.cell, args.overrides), args.connect, args.duration)


def _view_rerun(args: argparse.Namespace) -> int:
    try:
        from dpaftg_ctrl.runtime import rerun_view
    except ImportError as exc:
        raise CommandError(f"dpaftg view --rerun needs rerun-sdk ({exc}): pip install -e '.[rerun]'") from None
    cell = _load_cell(args.cell, args.overrides) if args.cell else None
    if args.recording:
        return rerun_view.view_recording(Path(args.recording), args.episode, args.save, cell)
    if cell is None:
        raise CommandError("dpaftg view: give --cell CONFIG (live) or --recording PATH (saved run)")
    return rerun_view.view_live(cell, args.connect, args.duration, args.save)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a policy on a cell (simulated or real), as its runtime mode says")
    p.add_argument("--cell", required=True, help="cell YAML file")
    p.add_argument("--policy", required=True, help="checkpoint directory or registered policy name")
    p.add_argument("--mode", choices=("lockstep", "thread", "process"), help="override runtime.mode")
    p.add_argument("--duration", type=float, default=30.0, help="seconds per episode")
    p.add_argument("--episodes", type=int, default=1, help="lockstep: number of episodes")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--latency", type=float, default=None, help="lockstep: fixed planner latency (s)")
    p.add_argument("--record", help="zarr episode store to append the run to")
    add_set_argument(p)
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("planner-node", help="the slow loop in its own process: plans over zenoh")
    p.add_argument("--cell", required=True)
    p.add_argument("--policy", required=True)
    p.add_argument("--connect", action="append", help="zenoh endpoint of the control node (repeatable)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--seed", type=int, default=0)
    add_set_argument(p)
    p.set_defaults(func=_cmd_planner_node)

    p = sub.add_parser("control-node", help="the 60 Hz loop fed by a planner node over zenoh")
    p.add_argument("--cell", required=True)
    p.add_argument("--policy", required=True)
    p.add_argument("--duration", type=float, default=3600.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--record", help="zarr episode store to append the run to")
    add_set_argument(p)
    p.set_defaults(func=_cmd_control_node)

    p = sub.add_parser("view", help="live view of a cell's telemetry, or a saved recording (headless), or in Rerun")
    p.add_argument("--cell", help="cell YAML (live: subscribes to its telemetry; with --recording and --rerun: "
                                  "the robots' placements)")
    p.add_argument("--connect", action="append", help="zenoh endpoint to connect to (live)")
    p.add_argument("--duration", type=float, default=None, help="live: stop after this many seconds")
    p.add_argument("--recording", help="zarr episode store (headless summary)")
    p.add_argument("--episode", help="episode name (default: the last complete one)")
    p.add_argument("--plot", help="write a PNG of joints, force, skill and events")
    p.add_argument("--rerun", action="store_true", help="show it in the Rerun viewer (the 'rerun' extra): arms, "
                   "wrench, cameras, time series, plan, shield, events (docs/rerun.md)")
    p.add_argument("--save", metavar="FILE.rrd", help="write the Rerun recording to this file instead (headless)")
    add_set_argument(p)
    p.set_defaults(func=_cmd_view)
