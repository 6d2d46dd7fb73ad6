"""``dpaftg bench sim``: real-time factor of the simulated cell, physics alone and full episodes of a policy.

Physics alone: the world stepped at the control period with the arms holding still (substeps, impedance
torques, sheet springs, bonds, F/T). Episodes: a policy (``--policy``: the scripted expert by default, or a
learned one, whose planner runs inline in the lockstep loop, so its cost counts) through the LockstepRunner
and the cell's safety shield, timed on the wall clock and on the process's CPU clock (on a machine shared with
other jobs the CPU figure is what the wall figure would be on an idle core); prints per-episode figures and, with
``--json``, writes them.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any


def _physics_rtf(cell_path: str, shape: str, seconds: float) -> dict[str, Any]:
    from dpaftg_ctrl.cell import Cell
    from dpaftg_ctrl.config import load_cell_config

    cfg = load_cell_config(cell_path)
    cfg = cfg.model_copy(update={"simulation": cfg.simulation.model_copy(update={"workpiece": shape})})
    cell = Cell.from_config(cfg)
    try:
        cell.connect()
        stepper = cell.stepper
        dt = 1.0 / cfg.rates.control_hz
        n = round(seconds / dt)
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(n):
            stepper.advance(dt)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        cell.close()
    substeps = round(cfg.simulation.physics_hz * dt)
    return {"sim_s": n * dt, "wall_s": round(wall, 4), "real_time_factor": round(n * dt / wall, 3),
            "cpu_s": round(cpu, 4), "cpu_real_time_factor": round(n * dt / max(cpu, 1e-9), 3),
            "physics_hz": cfg.simulation.physics_hz, "substeps_per_tick": substeps,
            "solver_iterations": cfg.simulation.solver_iterations,
            "us_per_substep": round(wall / (n * substeps) * 1e6, 1),
            "force_sensor_hz": {f.name: f.rate_hz for f in cfg.force_sensors}}


def _p50(stats: dict[str, Any], key: str) -> float:
    entry = stats.get(key) or {}
    return round(float(entry.get("p50", float("nan"))), 3)


def cmd_bench_sim(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.metrics import episode_metrics
    from dpaftg_ctrl.runtime.session import SimSession

    report: dict[str, Any] = {"cell": args.cell, "shape": args.shape, "policy": args.policy}
    report["physics_only"] = _physics_rtf(args.cell, args.shape, args.physics_seconds)
    p = report["physics_only"]
    print(f"physics only ({p['physics_hz']:g} Hz, {p['substeps_per_tick']} substeps/tick, "
          f"{p['solver_iterations']} solver iterations): {p['sim_s']:.1f} s simulated in {p['wall_s']:.2f} s "
          f"-> {p['real_time_factor']:.2f}x real time, {p['cpu_real_time_factor']:.2f}x per CPU second "
          f"({p['us_per_substep']:.0f} us per physics step)")
    episodes = []
    if args.episodes > 0:
        try:
            from dpaftg_ctrl.runtime.session import parse_policy_options

            session = SimSession(args.cell, args.policy, args.shape, parse_policy_options(args.option),
                                 planner_latency=args.planner_latency)
        except Exception as exc:
            print(f"episodes skipped: {exc}")
            session = None
        if session is not None:
            try:
                for i in range(args.episodes):
                    c0 = time.process_time()
                    o = session.run(args.seed + i, args.max_duration)
                    cpu = time.process_time() - c0
                    m = episode_metrics(o.record)
                    stats = o.result.stats
                    row = {"seed": args.seed + i, "sim_s": round(o.record.time, 3), "wall_s": round(o.wall_s, 3),
                           "real_time_factor": round(o.record.time / o.wall_s, 3), "cpu_s": round(cpu, 3),
                           "cpu_real_time_factor": round(o.record.time / max(cpu, 1e-9), 3),
                           "completed": m["completed"], "success": m["success"], "peak_force_n": m["peak_force_n"],
                           "physics_ms_p50": _p50(stats, "physics_ms"),
                           "control_ms_p50": round(_p50(stats, "tick_cost_us") / 1000.0, 3), "timing": stats}
                    episodes.append(row)
                    print(f"episode seed {row['seed']}: {row['sim_s']:.2f} s simulated in {row['wall_s']:.2f} s "
                          f"-> {row['real_time_factor']:.2f}x real time, {row['cpu_real_time_factor']:.2f}x per CPU "
                          f"second (completed {row['completed']}; per tick "
                          f"physics {row['physics_ms_p50']:.2f} ms, control {row['control_ms_p50']:.2f} ms)")
            except Exception as exc:  # e.g. no safety shield installed: report what was measured
                print(f"episodes stopped: {type(exc).__name__}: {exc}")
            finally:
                session.close()
    report["episodes"] = episodes
    if episodes:
        total_sim = sum(e["sim_s"] for e in episodes)
        total_wall = sum(e["wall_s"] for e in episodes)
        total_cpu = sum(e["cpu_s"] for e in episodes)
        report["episode_real_time_factor"] = round(total_sim / total_wall, 3)
        report["episode_cpu_real_time_factor"] = round(total_sim / max(total_cpu, 1e-9), 3)
        print(f"{args.policy} episodes: {report['episode_real_time_factor']:.2f}x real time overall, "
              f"{report['episode_cpu_real_time_factor']:.2f}x per CPU second (the wall figure on an idle core)")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1, default=str))
    print(json.dumps({k: v for k, v in report.items() if k != "episodes"}, default=str))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="real-time factor of the simulated cell (physics alone, a policy's episodes)")
    p.add_argument("--cell", default="configs/cells/sim_pair.yaml")
    p.add_argument("--policy", default="expert", help="a policy name or a checkpoint directory")
    p.add_argument("--option", action="append", help="policy option KEY=VALUE")
    p.add_argument("--planner-latency", type=float, default=None,
                   help="s from observation to visible plan (default: the measured planner time)")
    p.add_argument("--shape", default="square")
    p.add_argument("--physics-seconds", type=float, default=5.0)
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-duration", type=float, default=30.0)
    p.add_argument("--json", default=None, help="write the figures to this JSON file")
    p.set_defaults(func=cmd_bench_sim)
