"""Shared fixtures of the walking/route tests: sample sites with their candidate grids."""

from __future__ import annotations

from pathlib import Path

import pytest

from planner.coverage.grid import Candidates, build_candidates
from planner.params import PlanParameters
from planner.site.model import Site, load_site

SAMPLES = Path(__file__).resolve().parents[1] / "sample_sites"
CLEARANCE = 1.0
TOL = 0.01  # metres: the clearance buffer is a polygon (16 segments per quarter circle)


@pytest.fixture(scope="module")
def square() -> tuple[Site, Candidates]:
    site = load_site(SAMPLES / "square.geojson")
    return site, build_candidates(site, PlanParameters(clearance_m=CLEARANCE))


@pytest.fixture(scope="module")
def block() -> tuple[Site, Candidates]:
    site = load_site(SAMPLES / "block.geojson")
    return site, build_candidates(site, PlanParameters(clearance_m=CLEARANCE))
