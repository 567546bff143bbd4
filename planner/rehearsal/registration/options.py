"""Settings of the registration: ICP schedule, acceptance thresholds, constants."""

from __future__ import annotations

import math
from dataclasses import dataclass

from planner.errors import ParameterError

#: Edge status values.
EDGE_OK, EDGE_WEAK, EDGE_FAILED, EDGE_INCONSISTENT = "ok", "weak", "failed", "inconsistent"
#: Station status values (:mod:`planner.rehearsal.registration.assess`), best first.
STATION_REGISTERED = "registered"
STATION_WEAK = "weakly constrained"
STATION_INCONSISTENT = "inconsistent"
STATION_NOT_REGISTERED = "not registered"
STATION_STATUSES = (STATION_REGISTERED, STATION_WEAK, STATION_INCONSISTENT, STATION_NOT_REGISTERED)
#: (P2) eigenvalue ratio of a planar neighbourhood.
PLANAR_RATIO = 0.05
#: (I1) smallest cosine between the normals of two corresponding points (45 degrees).
NORMAL_AGREEMENT = math.cos(math.radians(45.0))
#: (I2) smallest Cauchy scale, metres (a few times a TLS range noise).
MIN_KERNEL_M = 0.01
#: (I3) eigen-directions weaker than this fraction of the strongest are not updated.
DEGENERATE_RATIO = 1e-3


@dataclass(frozen=True, slots=True)
class RegistrationOptions:
    """Settings of the pairwise ICP and the pose graph.

    Attributes
    ----------
    levels : tuple of (voxel_m, max_correspondence_m)
        Coarse-to-fine ICP schedule, coarse first: voxel of the down-sampled scans and largest
        correspondence distance at each level, metres. The first distance must reach across
        the initial relative error (0.3 m / 2 deg per station give up to 2.7 m at 30 m); the
        last voxel is the finest resolution used.
    max_iterations : int
        Largest number of ICP iterations per level.
    max_icp_points : int
        At most this many source points per ICP iteration (an evenly spread subset; the final
        fitness, RMSE and constraint analysis use all of them).
    normal_cells_m : tuple of float
        Cell sizes of the normal estimates, fine to coarse, metres: a point's normal is that
        of its cell's points at the finest size where the cell is planar (P2).
    inlier_distance_m : float
        A final correspondence is an inlier when its point-to-plane residual is at most this,
        metres.
    min_fitness : float
        An edge whose final fitness (share of b's finest-level points with an inlier
        correspondence in a) is below this fails (0..1).
    max_rmse_m : float
        An edge whose final point-to-plane RMSE is above this fails, metres.
    max_correction_m, max_correction_deg : float
        An edge whose ICP moved the initial relative pose by more than this fails (ICP
        converged somewhere else), metres and degrees.
    max_graph_residual_m : float
        An edge that disagrees with the optimised network by more than this (RMS motion of its
        matched points, metres) is ``inconsistent`` and dropped (R4').
    weak_eigenvalue : float
        An edge whose smallest translation or rotation eigenvalue (both as shares of points,
        the rotation at the scan's range) is below this is ``weak``.
    max_error_m, max_error_deg : float
        Pose tolerance, metres and degrees (default 1 cm / 0.05 deg): in simulation (true
        poses known) a station farther than this from its true pose is not ``registered``;
        a station whose predicted uncertainty times ``sigma_factor`` exceeds it is
        ``weakly constrained``.
    sigma_factor : float
        How many predicted standard deviations must fit into the tolerance.
    model_tolerance_m : float
        With a model: a station whose points' 95th-percentile distance to the model exceeds
        this is ``inconsistent`` (metres; set it above the model's own accuracy and clutter).
    model_points : int
        Points per station (an even subset) used for the distance to the model.
    global_voxel_m : float
        Voxel of the FPFH + RANSAC global initialisation (used when a pose is missing).
    ransac_iterations : int
        RANSAC iterations of the global initialisation.
    search_cell_m, search_step_deg : float
        Cell size (metres) and heading step (degrees) of the exhaustive levelled search that
        backs up FPFH + RANSAC when a pose is missing.
    seed : int
        Seed of open3d's random generator (RANSAC).
    pose_graph : {"open3d", "open3d-loops", "lm"}
        Pose-graph back end (R4, :mod:`~planner.rehearsal.registration.posegraph`): open3d's
        ``global_optimization`` (default); the same with the edges off the start tree as
        loop closures open3d's line process may prune; or our own Levenberg-Marquardt.
    """

    levels: tuple[tuple[float, float], ...] = ((0.5, 2.5), (0.25, 1.0), (0.1, 0.4))
    max_iterations: int = 30
    max_icp_points: int = 20_000
    normal_cells_m: tuple[float, ...] = (1.0, 2.0, 4.0)
    inlier_distance_m: float = 0.05
    min_fitness: float = 0.02
    max_rmse_m: float = 0.03
    max_correction_m: float = 5.0
    max_correction_deg: float = 20.0
    max_graph_residual_m: float = 0.02
    weak_eigenvalue: float = 0.005
    max_error_m: float = 0.01
    max_error_deg: float = 0.05
    sigma_factor: float = 3.0
    model_tolerance_m: float = 0.05
    model_points: int = 20_000
    global_voxel_m: float = 0.4
    ransac_iterations: int = 200_000
    search_cell_m: float = 0.5
    search_step_deg: float = 3.0
    seed: int = 0
    pose_graph: str = "open3d"

    def __post_init__(self) -> None:
        try:
            levels = tuple((float(v), float(d)) for v, d in self.levels)
        except (TypeError, ValueError):
            raise ParameterError(
                f"levels must be (voxel_m, max_distance_m) pairs, got {self.levels!r}."
            ) from None
        if not levels:
            raise ParameterError("levels must hold at least one (voxel_m, max_distance_m) pair.")
        for v, d in levels:
            if not (math.isfinite(v) and math.isfinite(d) and v > 0 and d > 0):
                raise ParameterError(
                    f"Each ICP level needs voxel_m > 0 and max_distance_m > 0, got ({v}, {d})."
                )
        if any(levels[i + 1][0] > levels[i][0] for i in range(len(levels) - 1)):
            raise ParameterError("ICP levels must go from coarse to fine (voxel_m decreasing).")
        object.__setattr__(self, "levels", levels)
        cells = tuple(float(c) for c in self.normal_cells_m)
        if not cells or any(not (math.isfinite(c) and c > 0) for c in cells):
            raise ParameterError(f"normal_cells_m must be positive sizes, got {cells!r}.")
        object.__setattr__(self, "normal_cells_m", cells)
        for name in ("max_iterations", "max_icp_points", "ransac_iterations", "model_points"):
            if int(getattr(self, name)) < 1:
                raise ParameterError(f"{name} must be >= 1, got {getattr(self, name)}.")
        if not 0 <= self.min_fitness <= 1:
            raise ParameterError(f"min_fitness must lie in [0, 1], got {self.min_fitness}.")
        for name in (
            "inlier_distance_m",
            "max_rmse_m",
            "global_voxel_m",
            "max_correction_m",
            "max_graph_residual_m",
            "search_cell_m",
            "search_step_deg",
            "max_correction_deg",
            "max_error_m",
            "max_error_deg",
            "sigma_factor",
            "model_tolerance_m",
        ):
            if not getattr(self, name) > 0:
                raise ParameterError(f"{name} must be > 0, got {getattr(self, name)}.")
        if self.pose_graph not in ("open3d", "open3d-loops", "lm"):
            raise ParameterError(
                f"pose_graph must be 'open3d', 'open3d-loops' or 'lm', got {self.pose_graph!r}."
            )
        if not 0 <= self.weak_eigenvalue < 1:
            raise ParameterError(f"weak_eigenvalue must lie in [0, 1), got {self.weak_eigenvalue}.")

    @property
    def voxel_m(self) -> float:
        """The finest voxel, metres."""
        return self.levels[-1][0]
