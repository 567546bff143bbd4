"""The command-line interface, ``python -m planner COMMAND``; see :mod:`planner.cli.main`."""

from planner.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
