"""``dpaftg sim`` (evaluate a policy in the simulated cell) and ``dpaftg collect`` (record demonstrations).

Both run episodes of a :class:`~dpaftg_ctrl.runtime.session.SimSession` (the runtime's episode session); a
session that cannot be opened raises, and ``dpaftg`` ends with exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from dpaftg_ctrl.config.overrides import add_set_argument

__all__ = ["register"]

DEFAULT_CELL = "configs/cells/sim_pair.yaml"


def _plot_force(rec: Any, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(9, 3.2), dpi=120)
    colors = ["#dddddd", "#ffe0b0", "#c8e6ff", "#ffd0d8", "#d8f5d0"]
    if len(rec.t):
        for i, name in enumerate(rec.phase_names):
            mask = rec.phase == i
            if np.any(mask):
                ax.axvspan(rec.t[mask][0], rec.t[mask][-1], color=colors[i % len(colors)], alpha=0.8, lw=0,
                           label=name.replace("_", " "))
        for k, lab in enumerate(("$F_x$", "$F_y$", "$F_z$")):
            ax.plot(rec.t, rec.force[:, k], lw=0.8, label=lab)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("chisel force (N)")
    ax.set_title(f"{rec.shape}, seed {rec.seed}")
    ax.legend(loc="upper left", fontsize=7, ncol=4)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _write_video(frames: list[Any], path: Path, fps: float) -> Path:
    from PIL import Image

    imgs = [Image.fromarray(f) for f in frames]
    if not imgs:
        return path
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0)
    return path


def _reference_times(path: str | None) -> dict[str, float]:
    if not path:
        return {}
    rows = json.loads(Path(path).read_text())
    acc: dict[str, list[float]] = {}
    for r in rows:
        if r.get("completed"):
            acc.setdefault(r["shape"], []).append(float(r["duration_s"]))
    return {k: sum(v) / len(v) for k, v in acc.items()}


def cmd_sim(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from dpaftg_ctrl.metrics import episode_metrics, summarize
    from dpaftg_ctrl.runtime.session import SimSession, parse_policy_options

    out = Path(args.out)
    shape = args.workpiece or args.shape
    session = SimSession(args.cell, args.policy, shape, parse_policy_options(args.option), gui=args.gui,
                         planner_latency=args.planner_latency, overrides=args.overrides)
    out.mkdir(parents=True, exist_ok=True)
    refs = _reference_times(args.reference)
    outcomes = []
    try:
        for i in tqdm(range(args.episodes), desc=f"sim {session.shape}", unit="ep", disable=args.quiet):
            if i and not args.gui:  # a fresh world for every episode (the policy loaded once): a reused one
                # starts from the last episode's PyBullet residue, and seed 3 of a run from seed 0 would not
                # be seed 3 run alone
                fresh = SimSession(args.cell, session.policy, shape, planner_latency=args.planner_latency,
                                   overrides=args.overrides)
                session.close()
                session = fresh
            seed = args.seed + i
            outcomes.append(session.run(seed, args.max_duration, video_every=6 if args.video and i == 0 else 0,
                                        video_camera=args.video_camera))
    finally:
        session.close()
    shape_name = outcomes[0].record.shape if outcomes else str(shape)
    if shape_name not in refs and args.policy == "expert":
        done = [o.record.time for o in outcomes if o.record.completed and not o.record.aborted]
        if done:
            refs[shape_name] = sum(done) / len(done)
    rows = [episode_metrics(o.record, refs.get(o.record.shape)) for o in outcomes]
    for row, o in zip(rows, outcomes, strict=True):
        row["wall_s"] = round(o.wall_s, 3)
        row["real_time_factor"] = round(o.record.time / o.wall_s, 3) if o.wall_s > 0 else None
        row["released"] = sum(1 for e in o.record.events if e.get("kind") == "bond_release")
    (out / "results.json").write_text(json.dumps(rows, indent=1))
    (out / "summary.json").write_text(json.dumps(summarize(rows), indent=1))
    if outcomes:
        _plot_force(outcomes[0].record, out / "force_profile.png")
        if args.video and outcomes[0].frames:
            _write_video(outcomes[0].frames, out / "episode.gif", 10.0)
    s = summarize(rows)
    peak = s["mean_peak_force_n"]  # over completed episodes only: none completed, none to average
    peak_text = f"{peak:.1f} N" if peak is not None else "n/a (no episode completed)"
    print(f"{s['trials']} episodes of {shape_name}: completion {s['completion']:.0%}, success {s['success']:.0%}, "
          f"mean quality {s['mean_quality']:.2f}, mean peak force {peak_text} -> {out}")
    return 0


def cmd_collect(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from dpaftg_ctrl.runtime.collect import CollectPlan, collect
    from dpaftg_ctrl.runtime.session import parse_policy_options

    shapes = tuple(s.strip() for s in args.shapes.split(",") if s.strip())
    if args.disturbance_window and not args.disturbance:
        print("dpaftg collect: --disturbance-window needs --disturbance (the offset's std)", file=sys.stderr)
        return 2
    window = list(args.disturbance_window) if args.disturbance_window else None
    disturbance = ({"command_disturbance": {"joint_offset_std": args.disturbance, "window_s": window,
                                            "press_std": args.press, "press_direction": args.press_direction}}
                   if args.disturbance or args.press else None)
    attrs = {"command_disturbance_std": float(args.disturbance),
             **({"command_disturbance_window": window} if window else {}),
             **({"press_disturbance_std": float(args.press), "press_disturbance_direction": args.press_direction}
                if args.press else {})}
    plan = CollectPlan(args.cell, shapes, args.episodes_per_shape, seed=args.seed, max_duration=args.max_duration,
                       options={"cameras": True, **parse_policy_options(args.option)}, simulation=disturbance,
                       overrides=tuple(args.overrides or ()), attrs=attrs)
    bar = tqdm(total=len(plan.draws()), desc="demonstrations", unit="ep", disable=args.quiet)

    def on_episode(shape: str, seed: int, metrics: dict[str, Any] | None) -> None:
        bar.update(1)
        if metrics is not None:
            bar.set_postfix(shape=shape, success=metrics["success"])

    try:
        # --resume: a (shape, seed) already recorded whole is not recorded again (an interrupted episode is
        # left incomplete in the store, and readers skip it)
        kept, skipped = collect(plan, args.out, jobs=args.jobs, resume=args.resume, on_episode=on_episode)
    finally:
        bar.close()
    print(f"{kept} demonstrations -> {args.out}" + (f" ({skipped} already there)" if skipped else ""))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="run a policy in the simulated cell and score it with the paper's metrics")
    p.add_argument("--cell", default=DEFAULT_CELL)
    p.add_argument("--policy", default="expert", help="a policy name or a checkpoint directory")
    p.add_argument("--shape", default=None, help="square, circle, octagon, hexagon, triangle")
    p.add_argument("--workpiece", default=None, help="a workpiece YAML (shape: polygon, vertices: ...)")
    p.add_argument("--episodes", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True)
    p.add_argument("--max-duration", type=float, default=40.0, help="simulated seconds per episode")
    p.add_argument("--video", action="store_true", help="write the first episode as an animated GIF")
    p.add_argument("--video-camera", default="global_left")
    p.add_argument("--reference", default=None, help="expert results.json for the speed metric")
    p.add_argument("--option", action="append", help="policy option KEY=VALUE (e.g. force_reaction=false)")
    p.add_argument("--planner-latency", type=float, default=None)
    p.add_argument("--gui", action="store_true")
    p.add_argument("--quiet", action="store_true")
    add_set_argument(p)
    p.set_defaults(func=cmd_sim)
    c = sub.add_parser("collect", help="record scripted-expert demonstrations to a zarr episode store")
    c.add_argument("--cell", default=DEFAULT_CELL)
    c.add_argument("--shapes", default="square,circle,octagon")
    c.add_argument("--episodes-per-shape", type=int, default=17)
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--out", required=True)
    c.add_argument("--max-duration", type=float, default=40.0)
    c.add_argument("--option", action="append")
    c.add_argument("--disturbance", type=float, default=0.0, metavar="RAD",
                   help="a random joint offset on the arms while demonstrating (DART): its std per joint, rad "
                        "(simulation.command_disturbance); the recorded actions stay the expert's")
    c.add_argument("--disturbance-window", type=float, nargs=2, metavar=("START", "STOP"),
                   help="move the offset only in this span of episode time, s (e.g. 0 2.6: the approach); "
                        "after it the offset is held and the expert recovers from it")
    c.add_argument("--press", type=float, default=0.0, metavar="M",
                   help="push the chisel toward the substrate while its tip is near it (DART in contact): the "
                        "std of the depth, m (simulation.command_disturbance.press_std)")
    c.add_argument("--press-direction", choices=("down", "both"), default="both",
                   help="'down': push only; 'both': push or lift (simulation.command_disturbance.press_direction)")
    c.add_argument("--resume", action="store_true",
                   help="record only the (shape, seed) episodes the store lacks (a restart after an interruption)")
    c.add_argument("--jobs", type=int, default=1,
                   help="worker processes, each recording whole episodes; the store ends in the order one "
                        "process writes")
    c.add_argument("--quiet", action="store_true")
    add_set_argument(c)
    c.set_defaults(func=cmd_collect)
