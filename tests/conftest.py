"""Shared fixtures: paths to the sample sites and to the real data in ../shared/data."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_sites"
DATA = ROOT.parent / "shared" / "data"

# `square` / `block` (site + candidate grid) for the walking and route tests; a module that
# defines its own fixture of the same name uses that one.
pytest_plugins = ("walk_sites",)


def data_path(*parts: str) -> Path:
    """A file under ../shared/data, or skip the test cleanly when it is absent."""
    p = DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"real data not available: {p}")
    return p


@pytest.fixture(scope="session")
def samples() -> Path:
    return SAMPLES
