"""Command-line interface: ``python -m planner COMMAND ...``.

Each subcommand lives in its own module under :mod:`planner.cli.commands` with two functions,
``add_parser(subparsers)`` (registers the subcommand and its options) and ``run(args)``
(returns the exit code). Errors the planner raises on purpose (:class:`PlannerError`) are
printed as one line ``error: ...`` with exit code 2; nothing else is caught.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from planner.errors import PlannerError

#: Subcommand modules, in the order ``--help`` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "planner.cli.commands.plan",
    "planner.cli.commands.check",
    "planner.cli.commands.export",
    "planner.cli.commands.simulate",
    "planner.cli.commands.register",
    "planner.cli.commands.compare",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m planner",
        description=(
            "Plan stop-and-go laser scanning: where the scanner must stop so that every facade "
            "is scanned and every scan can be registered, and in which order to walk."
        ),
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        module = importlib.import_module(name)
        p = module.add_parser(sub)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from planner._stderr import filter_native_stderr

    filter_native_stderr()
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args))
    except PlannerError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
