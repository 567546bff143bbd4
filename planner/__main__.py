"""``python -m planner``: the command-line interface."""

from planner.cli.main import main

raise SystemExit(main())
