"""The ``dpaftg`` command line: a thin layer over the library.

Each module of this package that defines ``register(subparsers)`` adds its sub-commands; ``main`` discovers
them, so a new command is one new module. Modules import their heavy dependencies inside the command
functions, so that ``dpaftg --help`` stays fast.

Exit codes, the same for every command (README, "Exit codes"): 0 done; 1 the command ran and what it ran or
checked failed (an aborted episode, a device fault, a property that does not hold); 2 bad input, refused
before anything ran -- every :class:`~dpaftg_ctrl.errors.InputError` the library raises (a cell file, a
checkpoint, a policy name, an option), a missing input file, a :class:`CommandError` of a command, and
argparse's usage errors; 130 interrupted. ``main`` prints the reason on stderr, without a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

from dpaftg_ctrl.errors import InputError

__all__ = ["EXIT_BAD_INPUT", "EXIT_FAILED", "CommandError", "build_parser", "command_group", "discover", "main"]

EXIT_FAILED = 1
EXIT_BAD_INPUT = 2


class CommandError(InputError):
    """A command's own refusal of its arguments, before it does anything; ``main`` prints the message as it
    is and returns 2."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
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
        return EXIT_BAD_INPUT
    except (InputError, FileNotFoundError) as exc:  # ConfigError, PolicyError, SessionError, a missing file
        print(f"dpaftg {args.command}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
