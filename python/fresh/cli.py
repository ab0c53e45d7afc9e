"""The ``fresh`` command line.

Sub-commands live in :mod:`fresh.commands`; this module only dispatches. The
``fresh-events`` entry point runs the Rust converter (the same code as the standalone
binary) inside this Python process.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from fresh.commands import MODULES
from fresh.exceptions import FreshError


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command registered."""
    parser = argparse.ArgumentParser(
        prog="fresh",
        description="Event-RGB fusion for spacecraft pose estimation (the FRESH method).",
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in MODULES:
        module = importlib.import_module(f"fresh.commands.{name}")
        p = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.register(p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Runs ``fresh`` with ``argv`` (default: ``sys.argv[1:]``); returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        from fresh import __version__

        print(__version__)
        return 0
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        return int(func(args) or 0)
    except FreshError as e:
        print(f"fresh: error: {e}", file=sys.stderr)
        return 1


def fresh_events_main() -> int:
    """Entry point of the ``fresh-events`` script installed with the wheel."""
    from fresh import _fresh

    return int(_fresh.fresh_events_cli(sys.argv))


if __name__ == "__main__":
    sys.exit(main())
