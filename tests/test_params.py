"""Parameter validation at the public boundary."""

from __future__ import annotations

import math

import pytest

from planner.errors import ParameterError
from planner.params import PlanParameters


def test_paper_defaults():
    p = PlanParameters()
    assert (p.grid_step_m, p.min_range_m, p.max_range_m) == (1.5, 1.0, 50.0)
    assert (p.max_incidence_deg, p.min_overlap_m, p.clearance_m) == (70.0, 50.0, 1.0)
    assert p.tan_incidence == pytest.approx(math.tan(math.radians(70)))
    assert PlanParameters.from_json(p.to_json()) == p


@pytest.mark.parametrize(
    ("changes", "words"),
    [
        ({"grid_step_m": 0}, "grid_step_m must be > 0"),
        ({"grid_step_m": -1}, "grid_step_m must be > 0"),
        ({"min_range_m": -1}, "min_range_m must be >= 0"),
        ({"min_range_m": 10, "max_range_m": 5}, "must be larger than min_range_m"),
        ({"min_range_m": 5, "max_range_m": 5}, "must be larger than min_range_m"),
        ({"max_incidence_deg": 0}, "strictly between 0 and 90"),
        ({"max_incidence_deg": 90}, "strictly between 0 and 90"),
        ({"max_incidence_deg": 120}, "strictly between 0 and 90"),
        ({"min_overlap_m": -5}, "min_overlap_m must be >= 0"),
        ({"clearance_m": -0.1}, "clearance_m must be >= 0"),
        ({"max_range_m": float("nan")}, "finite"),
        ({"grid_step_m": "1.5"}, "must be a number"),
        ({"connectivity": "yes"}, "true or false"),
    ],
)
def test_absurd_parameters_are_refused(changes, words):
    with pytest.raises(ParameterError, match=words):
        PlanParameters(**changes)
