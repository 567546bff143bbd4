"""Scanner and planning parameters (names as in ``plan-format.md``: CLI flags, JSON and GUI).

All lengths are metres, all angles degrees. The dataclass is frozen: a planning run is a pure
function of a :class:`~planner.site.model.Site` and a :class:`PlanParameters`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from planner._validate import finite_fields
from planner.errors import ParameterError

#: Values of :attr:`PlanParameters.objective`.
OBJECTIVES = ("count", "survey-time")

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
    registrability : {"length", "geometry"}
        ``length``: an overlap edge needs ``min_overlap_m`` of shared wall (the paper);
        ``geometry``: the shared walls must also fix the planar pose
        (:mod:`planner.coverage.registrability`, criterion (7)).
    min_constraint_m : float
        With ``geometry``: smallest eigenvalue of ``sum l_i n_i n_i^T`` over the shared wall
        pieces (the shared length in the weaker direction) and the rotation equivalent at
        ``max_range_m``, metres (default 5: calibrated with the simulator, see the README).
    min_ground_m2 : float
        With ``geometry``: the observable ground two standpoints must share, square metres
        (the only surface fixing the height; criterion (10) of
        :mod:`planner.coverage.registrability`; default calibrated with the simulator).
    connectivity : bool
        Require the chosen standpoints to be connected in the overlap graph.
    closed_route : bool
        Plan a closed loop (``True``) or an open path.
    objective : {"count", "survey-time"}
        ``count``: fewest standpoints, then the shortest route (the paper's two stages);
        ``survey-time``: minimise ``n · scan_time_s + route_length_m / walk_speed_mps``
        (see :mod:`planner.network.survey_time`).
    scan_time_s : float
        Time per station (setup + a 360° scan), seconds (> 0; default 120).
    walk_speed_mps : float
        Walking speed between stations, metres per second (> 0; default 1.0, a walking robot).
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
    registrability: str = "length"
    min_constraint_m: float = 5.0
    min_ground_m2: float = 50.0
    connectivity: bool = True
    closed_route: bool = True
    objective: str = "count"
    scan_time_s: float = 120.0
    walk_speed_mps: float = 1.0
    min_gap_m: float = 0.05
    walk_model: str = "free"

    def __post_init__(self) -> None:
        finite_fields(self)  # bools are bools, strings strings, numbers finite (_validate)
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
        if self.objective not in OBJECTIVES:
            raise ParameterError(
                f"objective must be one of {', '.join(OBJECTIVES)}, got {self.objective!r}."
            )
        if self.scan_time_s <= 0:
            raise ParameterError(
                f"scan_time_s must be > 0 s, got {self.scan_time_s}; a 360° scan with setup "
                "takes about 60-240 s."
            )
        if self.walk_speed_mps <= 0:
            raise ParameterError(
                f"walk_speed_mps must be > 0 m/s, got {self.walk_speed_mps}; a walking robot "
                "does about 1 m/s."
            )
        self._check_registrability()
        if self.min_gap_m < 0:
            raise ParameterError(f"min_gap_m must be >= 0 m (0 = exact), got {self.min_gap_m}.")
        if self.walk_model not in WALK_MODELS:
            raise ParameterError(
                f"walk_model must be one of {', '.join(WALK_MODELS)}, got {self.walk_model!r}."
            )

    def _check_registrability(self) -> None:
        if self.registrability not in ("length", "geometry"):
            raise ParameterError(
                f"registrability must be 'length' (the paper: shared wall length only) or "
                f"'geometry' (the shared walls must also fix the pose), got "
                f"{self.registrability!r}."
            )
        if self.min_constraint_m < 0:
            raise ParameterError(f"min_constraint_m must be >= 0 m, got {self.min_constraint_m}.")
        if self.min_ground_m2 < 0:
            raise ParameterError(f"min_ground_m2 must be >= 0 m², got {self.min_ground_m2}.")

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
