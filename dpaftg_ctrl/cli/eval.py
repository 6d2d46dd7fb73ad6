"""``dpaftg eval``: the paper's evaluation protocol in simulation; ``dpaftg reproduce``: the whole pipeline
(collect demonstrations, train DPA-FTG, its ablations and the baselines, evaluate)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dpaftg_ctrl.config.overrides import add_set_argument

DEFAULT_CELL = "configs/cells/sim_pair.yaml"


def cmd_eval(args: argparse.Namespace) -> int:
    import time

    from dpaftg_ctrl.config.errors import ConfigError
    from dpaftg_ctrl.evaluation.outputs import write_outputs
    from dpaftg_ctrl.evaluation.protocol import load_protocol
    from dpaftg_ctrl.evaluation.provenance import append_run, command_line
    from dpaftg_ctrl.evaluation.publish import RUNS_FILE, load_eval_dir, save_eval_config
    from dpaftg_ctrl.evaluation.runner import EvalRunner

    try:
        protocol = load_protocol(args.protocol)
    except (ConfigError, OSError) as exc:
        print(f"dpaftg eval: {exc}", file=sys.stderr)
        return 2
    cell = args.cell or protocol.cell or DEFAULT_CELL
    out = Path(args.out)
    runs: list[dict] = []
    if args.tables_only:
        try:
            _, _, rows = load_eval_dir(out)
        except (OSError, ValueError) as exc:
            print(f"dpaftg eval: --tables-only: {exc}", file=sys.stderr)
            return 2
        if not rows:
            print(f"dpaftg eval: --tables-only: no finished trials in {out}", file=sys.stderr)
            return 2
        runs = _runs(out / RUNS_FILE)
    else:
        runner = EvalRunner(protocol, cell, out, quick=args.quick, max_duration=args.max_duration,
                            resume=not args.fresh, progress=not args.quiet, jobs=args.jobs, overrides=args.overrides)
        start = time.monotonic()
        try:
            runner.preflight()  # every entry loads, or nothing runs and nothing is written
            out.mkdir(parents=True, exist_ok=True)
            save_eval_config(out, protocol, cell=cell, quick=args.quick, max_duration=args.max_duration)
            rows = runner.run()
        except ValueError as exc:  # ConfigError is one  # a policy that cannot be loaded: refused before any trial ran
            print(f"dpaftg eval: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:  # the finished trials are in their files; log the attempt, then stop
            append_run(out / RUNS_FILE, {"command": command_line(args.argv), "wall_s":
                                         round(time.monotonic() - start, 2), "trials": len(runner.trials),
                                         "trials_resumed": runner.resumed, "jobs": args.jobs, "interrupted": True})
            raise
        runs = append_run(out / RUNS_FILE, {"command": command_line(args.argv), "wall_s":
                                            round(time.monotonic() - start, 2), "trials": len(runner.trials),
                                            "trials_run": len(runner.trials) - runner.resumed,
                                            "trials_resumed": runner.resumed, "jobs": args.jobs})
        if runner.resumed:
            print(f"{runner.resumed} of {len(runner.trials)} trials taken from their files in {out / 'trials'}")
    tables = write_outputs(rows, protocol, out, cell=cell, quick=args.quick, provenance={"eval_runs": runs})
    for r in tables["method_comparison"]:
        print(f"{r['name']}: {r['trials']} trials, completion {_rate(r['completion_pct'], r['completion_ci'])}, "
              f"success {_rate(r['success_pct'], r['success_ci'])}, mean quality {_num(r['mean_quality'])}, "
              f"mean peak force {_num(r['mean_peak_force_n'], 1)} N")
    print(f"-> {out / 'tables.md'}, {out / 'results.json'}")
    return 0


def _runs(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    data = json.loads(path.read_text())
    return data if isinstance(data, list) else []


def _rate(pct: float | None, ci: list[float] | None) -> str:
    from dpaftg_ctrl.evaluation.report import fmt_rate

    return fmt_rate(pct, ci) + ("%" if pct is not None else "")


def cmd_report(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.evaluation.publish import publish

    try:
        tables = publish(args.eval, args.out, timings=args.timings, notes=args.notes)
    except (OSError, ValueError) as exc:
        print(f"dpaftg report: {exc}", file=sys.stderr)
        return 2
    agr = tables["agreement"]
    print(f"{len(tables['method_comparison'])} methods, {max(0, len(tables['ablations']) - 1)} ablations; "
          f"{agr['disagreements']} of {len(agr['rates'])} rates outside the paper's figure by our intervals")
    print(f"-> {Path(args.out) / 'tables.md'}, {Path(args.out) / 'results.json'}")
    return 0


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _num(v: float | None, digits: int = 2) -> str:
    return "NA" if v is None else f"{v:.{digits}f}"


def cmd_reproduce(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.evaluation.reproduce import reproduce

    return reproduce(Path(args.out), cell=args.cell, demos_per_shape=args.demos_per_shape, dry_run=args.dry_run,
                     quick=args.quick, stages=args.stage, jobs=args.jobs, fresh=args.fresh)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="the paper's evaluation in simulation: trials, tables, plots")
    p.add_argument("--cell", default=None, help=f"cell YAML (default: the protocol's, else {DEFAULT_CELL})")
    p.add_argument("--protocol", required=True, help="protocol YAML, e.g. configs/eval/paper.yaml")
    p.add_argument("--out", required=True, help="directory for results.json, tables.md/json and the plots")
    p.add_argument("--quick", action="store_true", help="a small smoke run (the protocol's quick section)")
    p.add_argument("--resume", action="store_true",
                   help="keep the finished trials in OUT/trials/ (the default; see --fresh)")
    p.add_argument("--fresh", action="store_true", help="remove OUT/trials/ and run every trial again")
    p.add_argument("--tables-only", action="store_true", help="recompute the tables from the trials in OUT")
    p.add_argument("--max-duration", type=float, default=None, help="override the simulated seconds per trial")
    p.add_argument("--jobs", type=_positive_int, default=1,
                   help="worker processes running trials side by side (the same results as --jobs 1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_set_argument(p, "the cell file (every trial's)")
    p.set_defaults(func=cmd_eval)
    rp = sub.add_parser("report", help="an evaluation's report in docs/results/ form (tables vs the paper, "
                                       "results.json, plots, provenance)")
    rp.add_argument("--eval", required=True, help="the evaluation directory (`dpaftg eval --out`)")
    rp.add_argument("--out", required=True, help="the report directory, e.g. docs/results")
    rp.add_argument("--timings", default=None, help="`dpaftg reproduce`'s OUT/timings.json (per-stage times)")
    rp.add_argument("--notes", default=None,
                    help="Markdown: where and why the simulation differs from the paper (put in tables.md)")
    rp.set_defaults(func=cmd_report)
    r = sub.add_parser("reproduce", help="collect demos, train DPA-FTG + ablations + baselines, evaluate")
    r.add_argument("--out", required=True, help="working directory (demos, runs, eval, timings.json)")
    r.add_argument("--cell", default=DEFAULT_CELL)
    r.add_argument("--demos-per-shape", type=int, default=17, help="17 x 3 shapes = the paper's 51 demos")
    r.add_argument("--stage", action="append", choices=("collect", "train", "eval", "report"),
                   help="run only these stages (repeatable); default all")
    r.add_argument("--quick", action="store_true", help="tiny epochs and a quick evaluation (smoke run)")
    r.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    r.add_argument("--jobs", type=_positive_int, default=2,
                   help="processes at once: the train stage's trainings (each with its share of the cores), the "
                        "eval stage's trial workers")
    r.add_argument("--fresh", action="store_true",
                   help="run every stage again (default: a restart skips the finished stages and trials)")
    r.set_defaults(func=cmd_reproduce)
