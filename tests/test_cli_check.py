"""planner/cli/commands/check.py: checking a plan.json warns when the options differ from the
parameters the plan was made with."""

from __future__ import annotations

from planner.cli.commands.check import planned_differently
from planner.params import PlanParameters


def test_same_parameters_give_no_note() -> None:
    assert planned_differently(PlanParameters(), PlanParameters()) == []
    # the grid step does not change what check reports for given standpoints
    assert planned_differently(PlanParameters(grid_step_m=0.5), PlanParameters()) == []


def test_a_different_overlap_is_named_with_the_option_to_give() -> None:
    made = PlanParameters(min_overlap_m=10.0, registrability="geometry")
    (note,) = planned_differently(made, PlanParameters())
    assert "min_overlap_m 50.0 (plan: 10.0)" in note
    assert "registrability length (plan: geometry)" in note
    assert note.endswith("add --min-overlap-m 10.0 --registrability geometry")
