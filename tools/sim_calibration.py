"""The simulation's calibration checks (issue #3): does the simulated task need what DPA-FTG brings?

    .venv/bin/python tools/sim_calibration.py --episodes 10 --json runs/calibration.json

1. Open-loop replay: the expert's actions recorded on one seed, replayed blind on other seeds, should end
   in quality <= 1 or an abort in >= 50 % of the trials (the task needs feedback).
2. Force reaction off: the expert with ``force_reaction=false`` should see >= 1.5x the mean peak force and
   lower task success (the force loop matters).
3. Geometry: an expert planning on the square's edges (``SquarePriorExpert``) should do worse on the
   triangle than the expert that sees the triangle (strategies must follow geometry).
4. Determinism: the same seed twice in fresh sessions gives the same results.json row.

Prints each figure with its target and writes them all to ``--json``. Figures, not tests: nothing here
asserts; the verdicts are printed next to the numbers.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

CELL = "configs/cells/sim_pair.yaml"
VOLATILE = ("wall_s", "real_time_factor")  # machine-dependent fields of a results row


def _episodes(session: Any, seeds: list[int], max_duration: float) -> list[dict[str, Any]]:
    from dpaftg_ctrl.metrics import episode_metrics

    rows = []
    for seed in seeds:
        o = session.run(seed, max_duration)
        row = episode_metrics(o.record)
        row["wall_s"] = round(o.wall_s, 3)
        rows.append(row)
    return rows


def _rate(rows: list[dict[str, Any]], key: str) -> float:
    return sum(bool(r[key]) for r in rows) / max(len(rows), 1)


def _mean_peak(rows: list[dict[str, Any]]) -> float | None:
    done = [r["peak_force_n"] for r in rows if r["completed"]]
    every = [r["peak_force_n"] for r in rows]
    vals = done or every
    return round(sum(vals) / len(vals), 3) if vals else None


def replay_check(cell: str, source_seed: int, seeds: list[int], max_duration: float) -> dict[str, Any]:
    from dpaftg_ctrl.policies.expert.calibration import ActionRecorder, OpenLoopReplay
    from dpaftg_ctrl.runtime.session import SimSession

    session = SimSession(cell, "expert", "square")
    try:
        recorder = ActionRecorder(session.policy)
        session.policy = recorder
        source = _episodes(session, [source_seed], max_duration)[0]
        session.policy = OpenLoopReplay(recorder.actions, recorder.phases, recorder.phase_names)
        rows = _episodes(session, seeds, max_duration)
    finally:
        session.close()
    bad = sum(1 for r in rows if r["quality"] <= 1 or r["outcome"] == "abort")
    return {"source": source, "trials": rows, "fail_share": round(bad / len(rows), 3), "target": ">= 0.5",
            "met": bad / len(rows) >= 0.5}


def force_reaction_check(cell: str, seeds: list[int], max_duration: float) -> dict[str, Any]:
    from dpaftg_ctrl.runtime.session import SimSession

    out: dict[str, Any] = {}
    for label, options in (("with_reaction", {}), ("without_reaction", {"force_reaction": False})):
        session = SimSession(cell, "expert", "square", options)
        try:
            rows = _episodes(session, seeds, max_duration)
        finally:
            session.close()
        out[label] = {"success": _rate(rows, "success"), "mean_peak_force_n": _mean_peak(rows), "trials": rows}
    on, off = out["with_reaction"], out["without_reaction"]
    ratio = (off["mean_peak_force_n"] or 0.0) / max(on["mean_peak_force_n"] or 1e-9, 1e-9)
    out["peak_force_ratio"] = round(ratio, 3)
    out["target"] = "ratio >= 1.5 and lower success"
    out["met"] = ratio >= 1.5 and off["success"] < on["success"]
    return out


def geometry_check(cell: str, seeds: list[int], max_duration: float) -> dict[str, Any]:
    from dpaftg_ctrl.policies.expert.calibration import SquarePriorExpert
    from dpaftg_ctrl.runtime.session import SimSession

    square = SimSession(cell, "expert", "square")
    try:
        square.cell.reset_world(0)
        square_context = square.cell.task_context()
    finally:
        square.close()
    out: dict[str, Any] = {}
    session = SimSession(cell, "expert", "triangle")
    try:
        out["expert"] = {"trials": _episodes(session, seeds, max_duration)}
        session.policy = SquarePriorExpert(session.cfg, square_context)
        out["square_prior"] = {"trials": _episodes(session, seeds, max_duration)}
    finally:
        session.close()
    for v in out.values():
        v["success"] = _rate(v["trials"], "success")
        v["mean_quality"] = round(sum(r["quality"] for r in v["trials"]) / len(v["trials"]), 3)
    out["target"] = "square prior does worse on the triangle (success, then quality)"
    e, s = out["expert"], out["square_prior"]
    out["met"] = (s["success"], s["mean_quality"]) < (e["success"], e["mean_quality"])
    return out


def determinism_check(cell: str, seed: int, max_duration: float) -> dict[str, Any]:
    from dpaftg_ctrl.runtime.session import SimSession

    rows = []
    for _ in range(2):
        session = SimSession(cell, "expert", "square")
        try:
            row = _episodes(session, [seed], max_duration)[0]
        finally:
            session.close()
        rows.append({k: v for k, v in row.items() if k not in VOLATILE})
    return {"rows": rows, "identical": rows[0] == rows[1], "target": "identical", "met": rows[0] == rows[1]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cell", default=CELL)
    ap.add_argument("--episodes", type=int, default=10, help="trials per condition")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-duration", type=float, default=40.0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    seeds = [args.seed + i for i in range(args.episodes)]
    report: dict[str, Any] = {"cell": args.cell, "episodes": args.episodes}
    t0 = time.perf_counter()
    r = report["open_loop_replay"] = replay_check(args.cell, args.seed, [s + 1 for s in seeds], args.max_duration)
    print(f"open-loop replay of seed {args.seed} on {len(seeds)} other seeds: {r['fail_share']:.0%} end in quality "
          f"<= 1 or an abort (target >= 50%: {'met' if r['met'] else 'NOT met'})", flush=True)
    r = report["force_reaction"] = force_reaction_check(args.cell, seeds, args.max_duration)
    on, off = r["with_reaction"], r["without_reaction"]
    print(f"force reaction off: mean peak {off['mean_peak_force_n']} N vs {on['mean_peak_force_n']} N "
          f"({r['peak_force_ratio']:.2f}x), success {off['success']:.0%} vs {on['success']:.0%} "
          f"(target >= 1.5x and lower: {'met' if r['met'] else 'NOT met'})", flush=True)
    r = report["geometry"] = geometry_check(args.cell, seeds, args.max_duration)
    print(f"triangle: square-prior expert success {r['square_prior']['success']:.0%} (quality "
          f"{r['square_prior']['mean_quality']:.2f}) vs expert {r['expert']['success']:.0%} (quality "
          f"{r['expert']['mean_quality']:.2f}) ({'met' if r['met'] else 'NOT met'})", flush=True)
    r = report["determinism"] = determinism_check(args.cell, args.seed + 3, args.max_duration)
    print(f"same seed twice: results rows {'identical' if r['identical'] else 'DIFFER'}", flush=True)
    report["wall_s"] = round(time.perf_counter() - t0, 1)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=1, default=str))
    print(json.dumps({k: report[k]["met"] for k in ("open_loop_replay", "force_reaction", "geometry",
                                                    "determinism")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
