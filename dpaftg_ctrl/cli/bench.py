"""``dpaftg bench NAME``: benchmarks that print their figures (and write JSON with ``--json``).

Each module of ``dpaftg_ctrl.bench`` with a ``register(subparsers)`` adds one benchmark.
"""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    from dpaftg_ctrl.cli import discover

    p = sub.add_parser("bench", help="run a benchmark and print its figures")
    bench_sub = p.add_subparsers(dest="bench", metavar="BENCHMARK")
    discover("dpaftg_ctrl.bench", bench_sub)
    p.set_defaults(func=lambda args: p.print_help() or 0)
