"""Survey time and sliver figures of the plan shown, in words (issues 15 and 9).

* :class:`SurveyFigures`: stations, route length and time on site of a plan
  (``n · scan_time_s + route_length_m / walk_speed_mps``, the plan format's ``survey_time_s``);
* :func:`two_stage_summary`: the few numbers of the two-stage (count) plan a planner worker
  re-plans next to a survey-time plan, so the screen can show both side by side;
* :func:`survey_lines`, :func:`sliver_lines`: the metrics panel's lines.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from planner.params import PlanParameters
from workbench.messages import metres

#: Objective choices of the parameters panel: label shown -> ``PlanParameters.objective``.
OBJECTIVE_LABELS = {"Fewest stations": "count", "Shortest survey time": "survey-time"}


def objective_label(objective: str) -> str:
    """The panel's label of ``objective`` (``"count"`` or ``"survey-time"``)."""
    for label, value in OBJECTIVE_LABELS.items():
        if value == objective:
            return label
    raise ValueError(f"unknown objective {objective!r}")


@dataclass(frozen=True, slots=True)
class SurveyFigures:
    """Stations, route and time on site of one plan.

    Attributes
    ----------
    stations : int
        Number of standpoints.
    route_length_m : float or None
        Walking route length, metres (``None``: no route, e.g. a single standpoint's plan
        without one); counted as 0 m of walking.
    scan_time_s : float
        Time per station (scan and setup), seconds.
    walk_speed_mps : float
        Walking speed, metres per second.
    """

    stations: int
    route_length_m: float | None
    scan_time_s: float
    walk_speed_mps: float

    @property
    def scans_s(self) -> float:
        """Time spent scanning, seconds."""
        return self.stations * self.scan_time_s

    @property
    def walking_s(self) -> float:
        """Time spent walking, seconds."""
        return (self.route_length_m or 0.0) / self.walk_speed_mps

    @property
    def total_s(self) -> float:
        """Time on site, seconds."""
        return self.scans_s + self.walking_s

    def text(self) -> str:
        """E.g. ``"6 stations, 142 m, 13.2 min"``."""
        route = "no route" if self.route_length_m is None else f"{self.route_length_m:.0f} m"
        word = "station" if self.stations == 1 else "stations"
        return f"{self.stations} {word}, {route}, {self.total_s / 60:.1f} min"


def shown_figures(n: int, route_length_m: float | None, params: PlanParameters) -> SurveyFigures:
    """The figures of what is on screen: ``n`` standpoints and the route drawn (metres)."""
    return SurveyFigures(n, route_length_m, params.scan_time_s, params.walk_speed_mps)


def two_stage_summary(plan: dict[str, Any]) -> dict[str, Any]:
    """The numbers of a count (two-stage) plan the screen compares with: ``stations``,
    ``route_length_m`` (metres or ``None``) and ``survey_time_s`` (the plan's object)."""
    route = plan.get("route") or {}
    return {
        "stations": len(plan.get("standpoints", [])),
        "route_length_m": route.get("length_m"),
        "survey_time_s": dict(plan.get("survey_time_s") or {}),
    }


def survey_lines(
    shown: SurveyFigures,
    *,
    objective: str,
    two_stage: dict[str, Any] | None,
    edited: bool,
    bound_s: float | None = None,
) -> list[str]:
    """Metrics lines: the time on site of the plan shown and, for a survey-time plan, the
    two-stage plan of the same parameters beside it and the solver's proven lower bound
    ``bound_s`` (seconds) on the survey time."""
    if shown.stations == 0:
        return []
    split = (
        f"{shown.scans_s / 60:.1f} min scanning at {shown.scan_time_s:g} s per station, "
        f"{shown.walking_s / 60:.1f} min walking at {shown.walk_speed_mps:g} m/s"
    )
    lines = [f"**Survey time:** {shown.text()} ({split})"]
    if objective != "survey-time" or edited:
        return lines
    if bound_s is not None:
        lines.append(f"**Survey time at least:** {bound_s / 60:.1f} min for any plan (proven)")
    if two_stage is None:
        lines.append("**Fewest stations first:** not available for this plan.")
        return lines
    other = SurveyFigures(
        int(two_stage["stations"]),
        two_stage.get("route_length_m"),
        shown.scan_time_s,
        shown.walk_speed_mps,
    )
    saved = other.total_s - shown.total_s
    verdict = (
        f"this plan saves {saved / 60:.1f} min"
        if saved >= 3.0  # seconds: below 0.05 min the two print the same
        else "the same time: fewest stations was already the fastest"
    )
    lines.append(
        f"**Survey time vs fewest stations first:** {shown.text()} vs {other.text()} — "
        f"{verdict} (the fewest-stations plan was re-planned with the same values for this "
        "comparison)"
    )
    return lines


def _short_length(x: float) -> str:
    return f"{1000 * x:.0f} mm" if 0.0 < x < 0.01 else metres(x)


def sliver_lines(coverage: dict[str, Any], min_gap_m: float) -> list[str]:
    """Metrics lines on the tiny uncovered stretches the planner was allowed to leave (each
    shorter than ``min_gap_m``, metres); empty when the plan does not report them."""
    slivers = coverage.get("ignored_slivers")
    pct, pct_ign = coverage.get("coverage_pct"), coverage.get("coverage_pct_ignoring_slivers")
    if not isinstance(slivers, dict) or pct is None or pct_ign is None:
        return []
    count = int(slivers.get("count", 0))
    if count == 0:
        return [f"**Coverage:** {pct:.1f} % of the walls that can be seen; no tiny gaps left."]
    length = _short_length(float(slivers.get("length_m", 0.0)))
    gaps = "1 tiny gap" if count == 1 else f"{count} tiny gaps"
    return [
        f"**Coverage:** {pct:.2f} % of the walls that can be seen, {pct_ign:.2f} % counting "
        f"the {gaps} left on purpose ({length} in all, each shorter than "
        f"{_short_length(min_gap_m)})"
    ]
