"""The ``cellsim`` command line.

Each sub-command lives in its own module under :mod:`cellsim.commands` and exposes
``register(subparsers)``; those modules import only the standard library at import time, so that
``cellsim --help`` stays fast and a missing optional extra only matters for the command that
needs it. Errors caused by the user's input are printed as one line on stderr with exit code 2;
no traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from cellsim.errors import CellsimError

__all__ = ["COMMAND_MODULES", "build_parser", "main"]

#: Sub-command name -> module that registers it (in ``--help`` order).
COMMAND_MODULES: dict[str, str] = {
    "evaluate": "cellsim.commands.evaluate",
    "demos": "cellsim.commands.demos",
    "play": "cellsim.commands.play",
    "train": "cellsim.commands.train",
    "plot": "cellsim.commands.plot",
    "sweep": "cellsim.commands.sweep",
    "calibrate": "cellsim.commands.calibrate",
    "record": "cellsim.commands.record",
}


def build_parser() -> argparse.ArgumentParser:
    """Build the top-level parser with every available sub-command."""
    parser = argparse.ArgumentParser(
        prog="cellsim",
        description=(
            "Simulate robotic cell rotation (Eq. 1-5 of the paper), train and evaluate "
            "controllers, and calibrate the simulator from micrographs."
        ),
    )
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in COMMAND_MODULES.values():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name == module_name:  # the command is not part of this build yet
                continue
            raise
        module.register(sub)
    return parser


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"cellsim {version('cellsim')}"
    except PackageNotFoundError:  # running from a source tree
        return "cellsim (source)"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        result = args.func(args)
    except (CellsimError, ValueError, FileNotFoundError, PermissionError, IsADirectoryError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"cellsim {args.command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"cellsim {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `cellsim ... | head`
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
