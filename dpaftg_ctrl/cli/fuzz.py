"""``dpaftg fuzz``: the codec fuzzers (docs/safety.md, "Fuzzing the codecs").

    dpaftg fuzz {bus,fri,rdt,can,all} [--cases N] [--seed S] [--timeout T] [--json PATH]
    dpaftg fuzz TARGET --replay INDEX [--seed S]

Prints one line of counts per target (accepted, refused with the codec's documented error, other
exceptions, check failures, hangs) and the whole report as JSON (``--json -``: on stdout; default: not
written). Exit status: 0 when every target ran every case with no defect and no hang, 1 otherwise, 2 for a
bad argument.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

CHOICES = ("bus", "fri", "rdt", "can", "all")


def _cmd_fuzz(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.fuzzing import TARGETS, FuzzReport, replay_case, run_target

    targets = list(TARGETS) if args.target == "all" else [args.target]
    if args.replay is not None:
        if args.target == "all":
            print("dpaftg fuzz: --replay needs one target", file=sys.stderr)
            return 2
        out = replay_case(args.target, args.seed, args.replay)
        print(json.dumps({k: v for k, v in out.items() if k != "traceback"}, indent=1))
        if "traceback" in out:
            print(out["traceback"], file=sys.stderr)
        return 0 if out["outcome"] in ("accepted", "refused") else 1
    if args.cases < 1 or args.seed < 0 or not args.timeout > 0:
        print("dpaftg fuzz: --cases must be >= 1, --seed >= 0, --timeout > 0", file=sys.stderr)
        return 2
    reports = []
    for name in targets:
        rep = run_target(name, args.cases, args.seed, timeout_s=args.timeout)
        reports.append(rep)
        print(rep.line(), flush=True)
        for d in rep.defects[:5]:
            print(f"  {d['outcome']} at case {d['index']} ({d.get('kind')}): {d['type']}: {d['message'][:200]}"
                  f"{'  [' + d['where'] + ']' if d.get('where') else ''}", flush=True)
    report = FuzzReport(args.seed, args.cases, reports)
    text = json.dumps(report.to_dict(), indent=1)
    if args.json == "-":
        print(text)
    elif args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text + "\n")
        print(f"report: {args.json}")
    print("all targets: " + ("0 defects, 0 hangs" if report.ok else "DEFECTS FOUND (replay one with --replay INDEX)"))
    return 0 if report.ok else 1


DEFAULT_TIMEOUT_S = 5.0  # = fuzzing.runner.DEFAULT_TIMEOUT_S (not imported here: it pulls numpy into --help)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fuzz", help="fuzz the bus, FRI, RDT and CAN codecs (counts and JSON; exit 1 on a defect)")
    p.add_argument("target", choices=CHOICES, help="which codec (all: each in turn)")
    p.add_argument("--cases", type=int, default=10_000, help="generated cases per target (default 10000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S,
                   help=f"watchdog: a case running longer is a hang (s, default {DEFAULT_TIMEOUT_S:g})")
    p.add_argument("--json", metavar="PATH", help="write the report as JSON ('-': print it)")
    p.add_argument("--replay", type=int, metavar="INDEX", help="run one case in this process and show it")
    p.set_defaults(func=_cmd_fuzz)
