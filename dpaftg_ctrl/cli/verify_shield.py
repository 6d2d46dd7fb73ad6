"""``dpaftg verify-shield``: run the shield's properties against a cell file; exit 0 only when every one holds.

    dpaftg verify-shield --cell CELL [--cases N] [--seed S] [--report DIR] [--only P,...] [--jobs J]
    dpaftg verify-shield --replay COUNTEREXAMPLE.json

Exit status: 0 every property holds; 1 a property failed (the report names it, the limit, and the
counterexample file); 2 the cell file was refused or a counterexample could not be read.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

# the shield-testing kit lives with the safety package; the command names it by reference (docs/architecture.md)
KIT = "dpaftg_ctrl.safety.testing"
REPORT = "dpaftg_ctrl.safety.testing.report"


def _verify(args: argparse.Namespace) -> int:
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")  # one solver thread per process: the cases are many and small
    from dpaftg_ctrl.config import ConfigError

    if args.replay:
        return _replay(args.replay)
    if not args.cell:
        print("verify-shield: --cell CELL (or --replay FILE) is required", file=sys.stderr)
        return 2
    from dpaftg_ctrl.refs import resolve

    verify = resolve(f"{KIT}:verify")
    format_markdown, write_report = resolve(f"{REPORT}:format_markdown"), resolve(f"{REPORT}:write_report")
    try:
        kit = resolve(f"{KIT}:ShieldKit.from_path")(args.cell)
    except ConfigError as exc:
        for fault in exc.faults:
            print(fault, file=sys.stderr)
        return 2
    only = [p.strip() for p in args.only.split(",") if p.strip()] if args.only else None
    report_dir = Path(args.report) if args.report else Path("runs") / "verify-shield" / kit.cell.name
    try:
        report = verify(kit, args.cases, args.seed, report_dir=report_dir, only=only, progress=not args.no_progress,
                        jobs=args.jobs)
    except ValueError as exc:
        print(f"verify-shield: {exc}", file=sys.stderr)
        return 2
    js, md = write_report(report, report_dir)
    print(format_markdown(report))
    print(f"report: {md} and {js}")
    for p in report.properties:
        if p.failure:
            where = p.failure.get("counterexample", "(no report directory)")
            print(f"FAILED {p.name}: limit {p.failure['limit']}: {p.failure['message']}\n  counterexample: {where}",
                  file=sys.stderr)
    return 0 if report.passed else 1


def _replay(path: str) -> int:
    from dpaftg_ctrl.refs import resolve

    try:
        ce, outcome = resolve(f"{KIT}:replay")(path)
    except (OSError, ValueError, KeyError) as exc:
        print(f"verify-shield: cannot replay {path}: {exc}", file=sys.stderr)
        return 2
    print(f"{path}: property {ce.property}, case {ce.index} of seed {ce.seed}, cell {ce.cell_path}")
    print(f"recorded: limit {ce.limit}: {ce.message}")
    if outcome.failure is None:
        print("replayed: the property now holds for this case")
        return 0
    same = outcome.failure.limit == ce.limit and outcome.failure.message == ce.message
    print(f"replayed: limit {outcome.failure.limit}: {outcome.failure.message}")
    print("the same failure" if same else "a different failure")
    return 1


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("verify-shield", help="check the safety shield's properties against a cell file "
                                             "(exit 0 only when every one holds)")
    p.add_argument("--cell", help="cell file (configs/cells/...)")
    p.add_argument("--cases", type=int, default=10_000, help="cases per property (default 10000)")
    p.add_argument("--seed", type=int, default=0, help="the same seed draws the same cases (default 0)")
    p.add_argument("--report", metavar="DIR", help="report.md, report.json and counterexamples/ "
                                                   "(default runs/verify-shield/CELL_NAME)")
    p.add_argument("--only", metavar="P,...", help="run only these properties")
    p.add_argument("--jobs", type=int, default=1, help="processes (same result for any number; default 1)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--replay", metavar="FILE", help="run one counterexample file again")
    p.set_defaults(func=_verify)
