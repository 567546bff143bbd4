"""The workbench's objective selector, survey time and sliver figures (issues 15 and 9), without
a browser: GUI handles are set from Python (their callbacks run in the calling thread)."""

from __future__ import annotations

import workbench_fixtures
from workbench_fixtures import SQUARE

from planner.params import PlanParameters
from workbench.gui import metrics_markdown
from workbench.survey import (
    OBJECTIVE_LABELS,
    SurveyFigures,
    objective_label,
    shown_figures,
    sliver_lines,
    survey_lines,
    two_stage_summary,
)

square = workbench_fixtures.square  # shared fixtures (tests/workbench_fixtures.py)
app = workbench_fixtures.app


def test_survey_figures_by_hand():
    f = SurveyFigures(6, 142.0, 120.0, 1.0)  # 6 * 120 s + 142 m / (1 m/s) = 862 s = 14.37 min
    assert f.scans_s == 720.0 and f.walking_s == 142.0 and f.total_s == 862.0
    assert f.text() == "6 stations, 142 m, 14.4 min"
    slow = SurveyFigures(1, None, 90.0, 0.5)
    assert slow.total_s == 90.0 and slow.text() == "1 station, no route, 1.5 min"
    assert (
        shown_figures(3, 60.0, PlanParameters(scan_time_s=60.0, walk_speed_mps=2.0)).total_s
        == 210.0
    )
    for label, value in OBJECTIVE_LABELS.items():
        assert objective_label(value) == label


def test_survey_lines_side_by_side():
    shown = SurveyFigures(7, 98.0, 120.0, 1.0)  # 938 s = 15.6 min
    two = {"stations": 6, "route_length_m": 242.0, "survey_time_s": {"total": 962.0}}  # 16.0 min
    lines = survey_lines(shown, objective="survey-time", two_stage=two, edited=False)
    assert "7 stations, 98 m, 15.6 min" in lines[0] and "14.0 min scanning" in lines[0]
    assert "7 stations, 98 m, 15.6 min vs 6 stations, 242 m, 16.0 min" in lines[1]
    assert "saves 0.4 min" in lines[1] and "re-planned" in lines[1]
    bounded = survey_lines(
        shown, objective="survey-time", two_stage=two, edited=False, bound_s=600.0
    )
    assert "at least:** 10.0 min" in bounded[1] and bounded[2] == lines[1]
    # a count plan, or an edited one, shows only its own time
    assert len(survey_lines(shown, objective="count", two_stage=two, edited=False)) == 1
    assert len(survey_lines(shown, objective="survey-time", two_stage=two, edited=True)) == 1
    same = survey_lines(SurveyFigures(6, 242.0, 120, 1), objective="survey-time", two_stage=two,
                        edited=False)  # fmt: skip
    assert "already the fastest" in same[1]
    none = survey_lines(shown, objective="survey-time", two_stage=None, edited=False)
    assert "not available" in none[1]
    assert survey_lines(SurveyFigures(0, None, 120, 1), objective="count", two_stage=None,
                        edited=False) == []  # fmt: skip


def test_two_stage_summary_of_a_plan():
    plan = {
        "standpoints": [{"id": 0}, {"id": 1}],
        "route": {"length_m": 40.5},
        "survey_time_s": {"scans": 240.0, "walking": 40.5, "total": 280.5},
    }
    assert two_stage_summary(plan) == {
        "stations": 2,
        "route_length_m": 40.5,
        "survey_time_s": {"scans": 240.0, "walking": 40.5, "total": 280.5},
    }
    assert two_stage_summary({"standpoints": [{"id": 0}], "route": None})["route_length_m"] is None


def test_sliver_lines_in_words():
    cov = {
        "coverage_pct": 99.98,
        "coverage_pct_ignoring_slivers": 100.0,
        "ignored_slivers": {"count": 2, "length_m": 0.031, "segments": []},
    }
    (line,) = sliver_lines(cov, 0.05)
    assert "99.98 %" in line and "100.00 %" in line and "2 tiny gaps" in line
    assert "3 cm in all" in line and "shorter than 5 cm" in line
    one = sliver_lines({**cov, "ignored_slivers": {"count": 1, "length_m": 0.004}}, 0.005)
    assert "1 tiny gap " in one[0] and "4 mm" in one[0] and "5 mm" in one[0]
    none = sliver_lines({**cov, "ignored_slivers": {"count": 0, "length_m": 0.0}}, 0.05)
    assert "no tiny gaps" in none[0]
    assert sliver_lines({}, 0.05) == []  # an older plan without the figures: nothing claimed
    text = metrics_markdown(
        n=2, n_pinned=0, colouring=None, plan={"coverage": cov}, route_length_m=10.0,
        route_note="", edited=False, n_edges=1, connected=True, slivers=[line],
        survey=["**Survey time:** x"],
    )  # fmt: skip
    assert line in text and text.index("Survey time") > text.index("Route length")


def test_objective_selector_replans_with_survey_time(app):
    g = app.gui
    assert g.choices["objective"].value == "Fewest stations"
    assert g.numbers["scan_time_s"].value == 120.0 and g.numbers["walk_speed_mps"].value == 1.0
    count_plan = app.plan
    assert "**Survey time:** " in g.metrics.content and "fewest stations first" not in (
        g.metrics.content
    )
    st = count_plan["survey_time_s"]
    assert f"{st['total'] / 60:.1f} min" in g.metrics.content  # the plan's own figure
    g.numbers["scan_time_s"].value = 30.0
    assert app.wait_idle(120) and app.plan_params.scan_time_s == 30.0
    g.choices["objective"].value = "Shortest survey time"
    assert app.wait_idle(180)
    assert app.plan_params.objective == "survey-time" and app.plan_params.scan_time_s == 30.0
    plan = app.plan
    assert plan["parameters"]["objective"] == "survey-time" and "survey_time" in plan["solver"]
    assert app.two_stage is not None
    assert app.two_stage["stations"] == plan["solver"]["survey_time"]["count_plan_stations"]
    text = g.metrics.content
    assert "Survey time vs fewest stations first" in text and " vs " in text
    mine = shown_figures(len(app.standpoints), app.route_length_m, app.plan_params)
    assert abs(mine.total_s - plan["survey_time_s"]["total"]) < 1.0
    # the survey-time plan is never slower than the two-stage one (same time per station)
    assert plan["survey_time_s"]["total"] <= app.two_stage["survey_time_s"]["total"] + 1e-6


def test_objective_controls_reset_to_defaults(app):
    g = app.gui
    g.numbers["walk_speed_mps"].value = 0.5
    assert app.wait_idle(120) and app.plan_params.walk_speed_mps == 0.5
    app.reset_parameters()
    assert app.wait_idle(120)
    assert g.numbers["walk_speed_mps"].value == 1.0 and app.plan_params.walk_speed_mps == 1.0
    assert g.choices["objective"].value == "Fewest stations"


def test_sliver_figures_are_shown_with_the_plan(app):
    cov = app.plan["coverage"]
    assert "coverage_pct_ignoring_slivers" in cov
    assert "**Coverage:** " in app.gui.metrics.content
    assert f"{cov['coverage_pct']:.1f}" in app.gui.metrics.content


def test_walk_model_and_registrability_selectors_reach_the_plan(app):
    g = app.gui
    assert g.choices["walk_model"].value == "Any direction (free space)"
    assert g.choices["registrability"].value == "Enough wall (min overlap)"
    free_length = app.plan["route"]["length_m"]
    g.choices["walk_model"].value = "Along the candidate grid (paper)"
    assert app.wait_idle(120) and app.plan["parameters"]["walk_model"] == "grid"
    # octilinear moves on the grid are never shorter than any-angle paths through free space
    assert app.plan["route"]["length_m"] >= free_length - 1e-6
    g.numbers["min_constraint_m"].value = 2.0
    assert app.wait_idle(120) and app.plan_params.min_constraint_m == 2.0
    # the lone square cannot be linked by walls facing two ways at 10 m overlap: the planner
    # got the choice (its answer names it) and the controls go back to the plan drawn
    g.choices["registrability"].value = "Walls facing two ways"
    assert app.wait_idle(120)
    assert app.last_error is not None and "walls facing two ways (at least 2 m" in app.last_error
    assert g.choices["registrability"].value == "Enough wall (min overlap)"
    assert app.params == app.plan_params and app.plan_params.registrability == "length"
    app.reset_parameters()
    assert app.wait_idle(120) and g.choices["walk_model"].value == "Any direction (free space)"
    assert app.plan_params == SQUARE


def test_registrability_message_in_gui_words():
    from workbench.messages import plain

    text = plain(
        "(With registrability 'geometry' an edge also needs shared walls that fix the pose, "
        "min_constraint_m = 5 m. Lower --min-constraint-m, or plan with --registrability length "
        "and check the result with `register`.)"
    )
    assert "--" not in text and "`register`" not in text and "min_constraint_m" not in text
    assert "“Walls facing two ways”" in text and "“Enough wall (min overlap)”" in text
