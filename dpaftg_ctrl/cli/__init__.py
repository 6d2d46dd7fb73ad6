"""The ``dpaftg`` command line.

Each module of this package that defines ``register(subparsers)`` adds its sub-commands; ``main`` discovers
them, so a new command is one new module. Modules import their heavy dependencies inside the command
functions, so that ``dpaftg --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

__all__ = ["CommandError", "build_parser", "command_group", "discover", "main"]


class CommandError(SystemExit):
    """A refusal that ends a command before it does anything (a cell file or a checkpoint that cannot be used):
    ``main`` prints its one-line message on stderr and returns 2, without a traceback."""

    def __init__(self, message: str) -> None:
        super().__init__(2)
        self.message = message

    def __str__(self) -> str:
        return self.message


def command_group(sub: argparse._SubParsersAction, name: str, help: str) -> argparse._SubParsersAction:
    """The sub-commands of ``dpaftg NAME`` (``import``, ``export``, ...), shared by every module that adds
    one (``import lerobot`` and ``import mocap`` live in different modules)."""
    parser = sub.choices.get(name)
    if parser is None:
        parser = sub.add_parser(name, help=help)
        parser.set_defaults(_group=parser.add_subparsers(dest="kind", metavar="KIND", required=True))
    return parser.get_default("_group")


def discover(package: str, parser_group: argparse._SubParsersAction) -> None:
    """Call ``register(parser_group)`` of every module in ``package`` (sorted by name)."""
    pkg = importlib.import_module(package)
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{package}.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(parser_group)


def build_parser() -> argparse.ArgumentParser:
    from dpaftg_ctrl import __version__

    parser = argparse.ArgumentParser(
        prog="dpaftg",
        description="DPA-FTG control framework: simulate, train, evaluate and run the bimanual iiwa cell.")
    parser.add_argument("--version", action="version", version=f"dpaftg {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    discover("dpaftg_ctrl.cli", sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # the command as given, for provenance records
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except CommandError as exc:
        print(exc.message, file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
