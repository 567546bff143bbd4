"""Command-line interface: ``python -m planner COMMAND ...``.

Each subcommand lives in its own module under :mod:`planner.cli.commands` with two functions,
``add_parser(subparsers)`` (registers the subcommand and its options) and ``run(args)``
(returns the exit code). Every failure the user can cause is printed as ONE line
``error: ...`` on stderr with exit code 2, no traceback: errors the planner raises on purpose
(:class:`PlannerError`), command-line mistakes (:class:`Parser` overrides argparse's
usage-plus-error), inputs nested too deeply (``RecursionError``) and inputs too large for the
memory (``MemoryError``). Ctrl-C prints ``interrupted`` and exits with 130; output files are
replaced atomically (:mod:`planner._files`), so an interrupted run leaves them as they were.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from collections.abc import Sequence
from typing import NoReturn

from planner.errors import PlannerError


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one ``error:`` line (exit 2), not usage + error.

    Option values may start with a minus sign followed by a digit (``--bbox -200,10,...``,
    ``--start -5.5,3``): argparse would otherwise take them for an unknown option.
    """

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self._negative_number_matcher = re.compile(r"^-\.?\d")

    def error(self, message: str) -> NoReturn:
        """Print ``error: PROG: MESSAGE (see PROG --help)`` on one line and exit with 2."""
        text = " ".join(message.split())
        print(f"error: {self.prog}: {text} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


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
    parser = Parser(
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
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a command-line error (2, already printed)
        return exc.code if isinstance(exc.code, int) else 2
    try:
        return int(args._run(args))
    except PlannerError as exc:
        print(f"error: {_one_line(str(exc))}", file=sys.stderr)
        return 2
    except RecursionError:
        print("error: an input is nested too deeply to be read.", file=sys.stderr)
        return 2
    except MemoryError:
        print(
            "error: out of memory: an input or a setting is too large for this machine (crop "
            "the site with --bbox, use a coarser --grid-step-m or --angular-step-deg).",
            file=sys.stderr,
        )
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def _one_line(text: str) -> str:
    return " ".join(text.split())
