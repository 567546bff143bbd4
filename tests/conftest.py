"""Shared fixtures: paths to the sample sites and to the real data in ../shared/data."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_sites"
DATA = ROOT.parent / "shared" / "data"

# `square` / `block` (site + candidate grid) for the walking and route tests; a module that
# defines its own fixture of the same name uses that one.
pytest_plugins = ("walk_sites",)


CHROMIUM = Path("/usr/bin/chromium")


def pytest_sessionstart(session: pytest.Session) -> None:
    """In CI (``CI=true``) the browser tests must run: a missing chromium or Playwright is an
    error, not a skip. Locally they are skipped with a reason; ``-m "not e2e"`` skips the check."""
    if os.environ.get("CI", "").lower() not in ("1", "true", "yes"):
        return
    if "not e2e" in (session.config.getoption("markexpr", "") or ""):
        return
    missing = [] if CHROMIUM.exists() else [str(CHROMIUM)]
    if importlib.util.find_spec("playwright") is None:
        missing.append("the playwright package")
    if missing:
        raise pytest.UsageError(
            f"CI=true but {' and '.join(missing)} is missing, so the browser tests would be "
            "skipped: run `bash scripts/setup_system.sh test` (and `make setup`) first."
        )


def data_path(*parts: str) -> Path:
    """A file under ../shared/data, or skip the test cleanly when it is absent."""
    p = DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"real data not available: {p}")
    return p


@pytest.fixture(scope="session")
def samples() -> Path:
    return SAMPLES
