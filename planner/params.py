"""Scanner and planning parameters (names as in ``plan-format.md``: CLI flags, JSON and GUI).

All lengths are metres, all angles degrees. The dataclass is frozen: a planning run is a pure
function of a :class:`~planner.site.model.Site` and a :class:`PlanParameters`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from planner.errors import ParameterError

#: Largest candidate grid built without ``force=True`` (documented in the README).
MAX_CANDIDATES = 200_000
#: Walk models (``walk_model``): continuous free space (default) or the octilinear grid.
WALK_MODELS = ("free", "grid")


@dataclass(frozen=True, slots=True)
class PlanParameters:
    """Scanner model and planning options.

    Attributes
    ----------
    grid_step_m : float
        Spacing of the candidate standpoint grid, metres (paper: 1.5).
    min_range_m, max_range_m : float
        A wall point counts as scanned only at a distance in ``[min, max]`` metres (paper: 1, 50).
    max_incidence_deg : float
        Largest angle between the beam and the wall normal, degrees, in (0, 90) (paper: 70).
    min_overlap_m : float
        Two standpoints are registrable neighbours when they share at least this much scanned
        wall length, metres (paper: 50).
    clearance_m : float
        No standpoint or route closer than this to a building or obstacle, metres (default 1).
    connectivity : bool
        Require the chosen standpoints to be connected in the overlap graph.
    closed_route : bool
        Plan a closed loop (``True``) or an open path.
    min_gap_m : float
        The plan may leave observable wall uncovered only in maximal contiguous stretches each
        shorter than this, metres (listed as ``coverage.ignored_slivers``); 0 = cover exactly.
    walk_model : str
        ``"free"``: walking distances and route polylines are shortest paths in the continuous
        walkable space (any angle); ``"grid"``: the paper's octilinear moves on the grid.
    """

    grid_step_m: float = 1.5
    min_range_m: float = 1.0
    max_range_m: float = 50.0
    max_incidence_deg: float = 70.0
    min_overlap_m: float = 50.0
    clearance_m: float = 1.0
    connectivity: bool = True
    closed_route: bool = True
    min_gap_m: float = 0.05
    walk_model: str = "free"

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.type in ("str", str):
                continue
            if f.type in ("bool", bool):
                if not isinstance(value, bool):
                    raise ParameterError(f"{f.name} must be true or false, got {value!r}.")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParameterError(f"{f.name} must be a number, got {value!r}.")
            if not math.isfinite(value):
                raise ParameterError(f"{f.name} must be a finite number, got {value!r}.")
            object.__setattr__(self, f.name, float(value))
        if self.grid_step_m <= 0:
            raise ParameterError(
                f"grid_step_m must be > 0 m, got {self.grid_step_m}; the paper uses 1.5 m."
            )
        if self.min_range_m < 0:
            raise ParameterError(f"min_range_m must be >= 0 m, got {self.min_range_m}.")
        if self.max_range_m <= self.min_range_m:
            raise ParameterError(
                f"max_range_m ({self.max_range_m}) must be larger than min_range_m "
                f"({self.min_range_m}); the paper uses 1 m and 50 m."
            )
        if not 0 < self.max_incidence_deg < 90:
            raise ParameterError(
                f"max_incidence_deg must lie strictly between 0 and 90 degrees (0 = head-on), "
                f"got {self.max_incidence_deg}; the paper uses 70."
            )
        if self.min_overlap_m < 0:
            raise ParameterError(f"min_overlap_m must be >= 0 m, got {self.min_overlap_m}.")
        if self.clearance_m < 0:
            raise ParameterError(f"clearance_m must be >= 0 m, got {self.clearance_m}.")
        if self.min_gap_m < 0:
            raise ParameterError(f"min_gap_m must be >= 0 m (0 = exact), got {self.min_gap_m}.")
        if self.walk_model not in WALK_MODELS:
            raise ParameterError(
                f"walk_model must be one of {', '.join(WALK_MODELS)}, got {self.walk_model!r}."
            )

    @property
    def tan_incidence(self) -> float:
        """``tan(max_incidence_deg)``: half-width of the incidence cone per metre of distance."""
        return math.tan(math.radians(self.max_incidence_deg))

    def replace(self, **changes: Any) -> PlanParameters:
        """Return a copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_json(self) -> dict[str, Any]:
        """The ``parameters`` object of the plan format."""
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> PlanParameters:
        """Read the ``parameters`` object of a plan; unknown keys are ignored."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})


#: Names of the numeric parameters, in the order the CLI and GUI show them.
NUMERIC_PARAMETERS = (
    "grid_step_m",
    "min_range_m",
    "max_range_m",
    "max_incidence_deg",
    "min_overlap_m",
    "clearance_m",
)
