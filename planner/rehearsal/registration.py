"""Registration of station scans along the plan's overlap edges (ICP + pose graph).

The paper registers its scans pairwise with ICP along the planned network; the plan's overlap
edges (two standpoints that scan at least ``min_overlap_m`` of common wall) are the pairs that
are expected to register. This module does that, and measures how well each pair's geometry
actually constrains the alignment (overlap length is only the planner's proxy).

Preprocessing (per scan, once)
------------------------------
(P1) Voxel down-sampling to the finest voxel; the covariance of the points in each cubic
     cell of size ``normal_cells_m[0]`` (then coarser sizes for the points still without a
     normal; O(n) sums, no neighbour search); the normal is the covariance's smallest
     eigenvector, oriented towards the scanner (the station frame's origin).
(P2) Only *planar* cells count: at least 6 points and eigenvalues l0 <= l1 <= l2 with
     l1 > PLANAR_RATIO l2 (not a line: the far ground rings of a panoramic scan and the
     columns on grazing walls give line-shaped neighbourhoods whose normal is arbitrary) and
     l0 < PLANAR_RATIO l1 (flat). Points in no planar cell (corners, edges, clutter) are
     dropped.
(P3) Coarser levels take one point per voxel (with its own normal).

Pairwise ICP (point-to-plane, degeneracy-aware; b onto a)
--------------------------------------------------------
(I1) Correspondences: the nearest target point within the level's ``max_correspondence_m``
     whose normal agrees with the (rotated) source normal, cos > NORMAL_AGREEMENT (signed
     for station scans, so the two faces of a thin wall never match). The plane of a pair has
     the mean of both normals (symmetric point-to-plane, more accurate on sparse scans).
(I2) Residuals ``r_i = n_i . (p_i - q_i)`` with Cauchy weights ``1 / (1 + (r_i / k)^2)``;
     ``k`` is three robust standard deviations of the residuals (1.4826 * their median
     absolute value), clipped to [MIN_KERNEL_M, a third of the level's distance].
(I3) Gauss-Newton on the normalised normal matrix ``H = mean w_i J_i^T J_i``, ``J_i = [(p_i
     - c) x n_i / L, n_i]`` (c the centroid, L the RMS radius of the matches), solved only in
     eigen-directions with eigenvalue > DEGENERATE_RATIO * largest: a direction the shared
     geometry does not constrain keeps its initial value instead of drifting (open3d's own
     point-to-plane ICP solves the singular system and can jump kilometres).
(I4) Update ``T <- exp(step) T``, until the step is below 1e-7 rad and 10 um.
(I5) Reported: ``fitness`` (share of the source's finest-level points with an *inlier*
     correspondence, |r| <= ``inlier_distance_m``) and ``inlier_rmse_m`` (RMS point-to-plane
     residual of the inliers, metres); the constraint analysis and the pose graph use the
     inliers.
(G)  Without an initial pose of a or b: FPFH features (open3d) + RANSAC give a start. Station
     scans are levelled (z up), so the RANSAC searches x, y, z and heading only, from two
     correspondences per hypothesis, on keypoints off the ground. On the extruded (LoD1)
     scenes FPFH matches are rarely right (measured: 0-4 of ~400 mutual matches on the campus
     pairs, all walls flat and alike), so an exhaustive levelled search (heading sweep with
     FFT cross-correlation of wall-point occupancy images, :func:`_levelled_search`) adds its
     best hypotheses; the candidate whose coarsest-level ICP ends with the highest fitness is
     refined. :func:`register_pair` uses open3d's general 6-degree-of-freedom RANSAC.

Network
-------
(R1)-(R2) Preprocess, then ICP along every edge from ``inv(P_a) @ P_b`` (initial poses) or (G).
(R3) An edge **fails** when ``fitness < min_fitness``, ``inlier_rmse_m > max_rmse_m``, or the ICP
     moved the start by more than ``max_correction_m`` / ``max_correction_deg``. Failed edges
     are left out. Stations are grouped into connected components of the remaining edges; only
     the anchor's component is registered, and a station with no edge to it is reported as
     *not registrable* and is not merged.
(R4) Pose graph per component (open3d ``global_optimization``, Levenberg-Marquardt), the
     anchor held fixed, node poses started along a maximum-fitness spanning tree. Each edge's
     information matrix is its weighted point-to-plane normal matrix, so a direction the shared
     geometry does not constrain gets no weight.
(R4') An edge whose ICP result the optimised network contradicts by more than
     ``max_graph_residual_m`` (RMS motion of its matched points) converged to a wrong alignment
     (e.g. turned by 90 degrees between orthogonal walls): the worst such edge is marked
     ``inconsistent`` and dropped, and (R3)-(R4) are repeated. A weak prior ties every node to
     its start pose so that a direction no edge constrains stays where it started.
(R5) Per station the optimised pose and, when the true pose is known (simulation), its error;
     per edge, the disagreement between its ICP result and the optimised poses.

Constraint strength of an edge
------------------------------
The eigenvalues of H at the solution (I3, unweighted) lie in [0, 1] (trace <= 2); the smallest
and its eigenvector are the weakest constrained combination of motion. The 3x3 translation
block ``mean n_i n_i^T`` (trace 1) says which **sliding direction** is weak: two scans sharing
one flat facade and some ground leave the slide along the facade unconstrained (eigenvalue ~0,
eigenvector along the facade), while two walls at a corner and the ground constrain every
direction (1/3 each at best). An edge whose smallest translation eigenvalue is below
``weak_eigenvalue`` is reported ``weak``.

Frames
------
Poses are 4x4 station -> world matrices; world = CRS minus the scan set's ``origin`` (metres).
Edge transforms map station b's coordinates into station a's (``T_ab = inv(P_a) @ P_b``).
"""

from __future__ import annotations

import json
import math
import re
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.errors import ParameterError, SiteFileError, SiteNotFoundError
from planner.rehearsal.clouds import CLOUD_SUFFIXES, PointCloud, apply_transform, read_cloud, rotate

#: Edge status values.
EDGE_OK, EDGE_WEAK, EDGE_FAILED, EDGE_INCONSISTENT = "ok", "weak", "failed", "inconsistent"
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
        An edge whose smallest translation eigenvalue is below this is ``weak``.
    global_voxel_m : float
        Voxel of the FPFH + RANSAC global initialisation (used when a pose is missing).
    ransac_iterations : int
        RANSAC iterations of the global initialisation.
    search_cell_m, search_step_deg : float
        Cell size (metres) and heading step (degrees) of the exhaustive levelled search that
        backs up FPFH + RANSAC when a pose is missing.
    seed : int
        Seed of open3d's random generator (RANSAC).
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
    global_voxel_m: float = 0.4
    ransac_iterations: int = 200_000
    search_cell_m: float = 0.5
    search_step_deg: float = 3.0
    seed: int = 0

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
        for name in ("max_iterations", "max_icp_points", "ransac_iterations"):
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
        ):
            if not getattr(self, name) > 0:
                raise ParameterError(f"{name} must be > 0, got {getattr(self, name)}.")
        if not 0 <= self.weak_eigenvalue < 1:
            raise ParameterError(f"weak_eigenvalue must lie in [0, 1), got {self.weak_eigenvalue}.")

    @property
    def voxel_m(self) -> float:
        """The finest voxel, metres."""
        return self.levels[-1][0]


# --------------------------------------------------------------------------------------------
# Input: a set of station scans
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class ScanSet:
    """Station scans, each in its own frame, with optional initial and true poses.

    Attributes
    ----------
    station_ids : ndarray, shape (k,), int64
    clouds : tuple of ndarray, each shape (n_i, 3), float64
        Points in each station's frame, metres.
    initial_poses : ndarray, shape (k, 4, 4)
        Station -> world initial guesses; all-NaN where unknown (-> global initialisation).
    true_poses : ndarray, shape (k, 4, 4)
        Station -> world ground truth (simulation); all-NaN where unknown.
    origin : ndarray, shape (3,)
        CRS coordinates of the world frame's origin, metres.
    crs : str or None
    source : str
    """

    station_ids: NDArray[np.int64]
    clouds: tuple[NDArray[np.float64], ...]
    initial_poses: NDArray[np.float64]
    true_poses: NDArray[np.float64]
    origin: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    crs: str | None = None
    source: str = ""

    def __post_init__(self) -> None:
        ids = np.asarray(self.station_ids, dtype=np.int64)
        k = len(ids)
        if len(np.unique(ids)) != k:
            raise ParameterError("station_ids must be distinct.")
        clouds = tuple(np.asarray(c, dtype=np.float64) for c in self.clouds)
        if len(clouds) != k or any(c.ndim != 2 or c.shape[1] != 3 for c in clouds):
            raise ParameterError("Give one (n, 3) point array per station.")
        for name in ("initial_poses", "true_poses"):
            poses = np.asarray(getattr(self, name), dtype=np.float64)
            if poses.shape != (k, 4, 4):
                raise ParameterError(f"{name} must have shape ({k}, 4, 4), got {poses.shape}.")
            object.__setattr__(self, name, poses)
        object.__setattr__(self, "station_ids", ids)
        object.__setattr__(self, "clouds", clouds)
        object.__setattr__(self, "origin", np.asarray(self.origin, dtype=np.float64).reshape(3))

    @property
    def has_initial(self) -> NDArray[np.bool_]:
        """Which stations have an initial pose, shape (k,)."""
        return np.isfinite(self.initial_poses).all(axis=(1, 2))

    @property
    def has_true(self) -> NDArray[np.bool_]:
        """Which stations have a true pose, shape (k,)."""
        return np.isfinite(self.true_poses).all(axis=(1, 2))

    def index_of(self, station_id: int) -> int:
        """Position of a station id in this set."""
        hits = np.flatnonzero(self.station_ids == station_id)
        if len(hits) == 0:
            raise ParameterError(
                f"Station {station_id} is not in the scan set (it has {self.station_ids.tolist()})."
            )
        return int(hits[0])


def scan_set_from_simulation(sim: Any) -> ScanSet:
    """The :class:`ScanSet` of a :class:`planner.rehearsal.scanner.Simulation` (true + initial
    poses)."""
    return ScanSet(
        station_ids=sim.station_ids,
        clouds=tuple(s.points for s in sim.scans),
        initial_poses=np.stack([s.initial_pose for s in sim.scans]),
        true_poses=np.stack([s.true_pose for s in sim.scans]),
        origin=sim.origin,
        crs=sim.crs,
        source="simulation",
    )


def _pose_or_nan(value: Any, where: str) -> NDArray[np.float64]:
    if value is None:
        return np.full((4, 4), np.nan)
    m = np.asarray(value, dtype=np.float64)
    if m.shape != (4, 4):
        raise SiteFileError(f"{where}: a pose must be a 4x4 matrix, got shape {m.shape}.")
    return m


def load_scan_dir(path: str | Path, *, use_initial_poses: bool = True) -> ScanSet:
    """Read station scans from a folder.

    With a ``poses.json`` (written by ``python -m planner simulate``): its stations, files,
    origin, CRS and poses. Without one: every point-cloud file in the folder
    (:data:`planner.rehearsal.clouds.CLOUD_SUFFIXES`), the station id taken from the last number
    in the
    file name (else the file's position in name order), and no poses (-> FPFH + RANSAC).

    Parameters
    ----------
    use_initial_poses : bool
        False drops the initial poses (to test the global initialisation).

    Raises
    ------
    SiteNotFoundError, SiteFileError
    """
    folder = Path(path)
    if not folder.is_dir():
        raise SiteNotFoundError(f"Scan folder {str(folder)!r} does not exist or is not a folder.")
    poses_path = folder / "poses.json"
    if poses_path.is_file():
        try:
            doc = json.loads(poses_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise SiteFileError(f"Cannot read {str(poses_path)!r}: {exc}.") from None
        stations = doc.get("stations")
        if not isinstance(stations, list) or not stations:
            raise SiteFileError(f"{str(poses_path)!r} lists no stations.")
        ids, clouds, init, true = [], [], [], []
        for i, st in enumerate(stations):
            where = f"{poses_path} station {i}"
            try:
                ids.append(int(st["id"]))
                clouds.append(read_cloud(folder / st["file"]).xyz)
            except (KeyError, TypeError, ValueError) as exc:
                raise SiteFileError(f"{where}: needs 'id' and 'file' ({exc}).") from None
            init.append(_pose_or_nan(st.get("initial_pose") if use_initial_poses else None, where))
            true.append(_pose_or_nan(st.get("true_pose"), where))
        return ScanSet(
            np.array(ids),
            tuple(clouds),
            np.stack(init),
            np.stack(true),
            np.asarray(doc.get("origin", [0, 0, 0]), dtype=np.float64),
            doc.get("crs"),
            str(folder),
        )
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in CLOUD_SUFFIXES)
    files = [p for p in files if not p.name.startswith(("scene.", "registered"))]
    if not files:
        raise SiteFileError(
            f"{str(folder)!r} holds no poses.json and no point cloud file "
            f"({', '.join(CLOUD_SUFFIXES)})."
        )
    ids = []
    for i, p in enumerate(files):
        nums = re.findall(r"\d+", p.stem)
        ids.append(int(nums[-1]) if nums else i)
    if len(set(ids)) != len(ids):
        ids = list(range(len(files)))
    clouds = [read_cloud(p) for p in files]
    crs = next((c.crs for c in clouds if c.crs), None)
    nan = np.full((len(files), 4, 4), np.nan)
    return ScanSet(
        np.array(ids), tuple(c.xyz for c in clouds), nan, nan.copy(), np.zeros(3), crs, str(folder)
    )


def edges_from_plan(plan: Mapping[str, Any]) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """The overlap edges of a plan dict (``plan-format.md``).

    Returns
    -------
    edges : ndarray, shape (E, 2), int64
        Standpoint id pairs ``(a, b)``.
    overlap_m : ndarray, shape (E,)
        Their shared scanned wall length, metres.

    Raises
    ------
    SiteFileError
        Malformed ``overlap_edges``.
    """
    raw = plan.get("overlap_edges") or []
    if not isinstance(raw, list):
        raise SiteFileError("The plan's 'overlap_edges' must be a list of {a, b, overlap_m}.")
    try:
        edges = np.array([[int(e["a"]), int(e["b"])] for e in raw], dtype=np.int64).reshape(-1, 2)
        overlap = np.array([float(e.get("overlap_m", np.nan)) for e in raw], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise SiteFileError(f"Malformed overlap edge in the plan ({exc}).") from None
    return edges, overlap


def standpoints_from_plan(plan: Mapping[str, Any]) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Standpoint ids (k,) and ``x, y`` (k, 2) in the plan's CRS, metres."""
    raw = plan.get("standpoints") or []
    try:
        ids = np.array([int(s["id"]) for s in raw], dtype=np.int64)
        xy = np.array([[float(s["x"]), float(s["y"])] for s in raw], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise SiteFileError(f"Malformed standpoint in the plan ({exc}).") from None
    return ids, xy.reshape(-1, 2)


# --------------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class EdgeResults:
    """Per overlap edge (E edges), arrays aligned with ``a`` and ``b``.

    Attributes
    ----------
    a, b : ndarray, shape (E,), int64
        Station ids; ``transform`` maps b's frame into a's.
    overlap_m : ndarray, shape (E,)
        The plan's shared wall length (NaN when not given), metres.
    init : tuple of str
        ``"poses"`` (from initial poses), ``"features"`` (FPFH + RANSAC) or ``"search"``
        (exhaustive levelled search).
    fitness : ndarray, shape (E,)
        Final ICP fitness: share of b's down-sampled points with a correspondence.
    inlier_rmse_m : ndarray, shape (E,)
        Final ICP RMS point-to-point distance of the correspondences, metres.
    correspondences : ndarray, shape (E,), int64
    transform : ndarray, shape (E, 4, 4)
        ICP result, b -> a.
    eigenvalues : ndarray, shape (E, 6)
        Eigenvalues of the normalised point-to-plane normal matrix, ascending.
    weak_direction : ndarray, shape (E, 6)
        Eigenvector of the smallest one: (rotation x, y, z in metres at scale L; translation
        x, y, z), in station a's frame.
    translation_eigenvalues : ndarray, shape (E, 3)
        Eigenvalues of ``mean n n^T``, ascending (sum 1).
    weak_translation_world : ndarray, shape (E, 3)
        The least constrained sliding direction, in the world frame (unit vector).
    horizontal_eigenvalues : ndarray, shape (E, 2)
        Eigenvalues of the horizontal (x, y) block of ``mean n n^T`` in a's levelled frame,
        ascending: the spread of the shared walls' directions (0 = one facade direction only).
    weak_horizontal_world : ndarray, shape (E, 3)
        The least constrained horizontal slide in the world frame (unit vector, z = 0).
    graph_residual_m : ndarray, shape (E,)
        How far the optimised poses disagree with the edge's ICP result, as the RMS
        point-to-plane motion of the edge's matched points, metres (NaN if not in the graph).
        Only constrained directions count: a weak edge's free slide does not show here.
    status : tuple of str
        ``ok``, ``weak``, ``failed`` or ``inconsistent`` (see the module docstring).
    seconds : ndarray, shape (E,)
    """

    a: NDArray[np.int64]
    b: NDArray[np.int64]
    overlap_m: NDArray[np.float64]
    init: tuple[str, ...]
    fitness: NDArray[np.float64]
    inlier_rmse_m: NDArray[np.float64]
    correspondences: NDArray[np.int64]
    transform: NDArray[np.float64]
    eigenvalues: NDArray[np.float64]
    weak_direction: NDArray[np.float64]
    translation_eigenvalues: NDArray[np.float64]
    weak_translation_world: NDArray[np.float64]
    horizontal_eigenvalues: NDArray[np.float64]
    weak_horizontal_world: NDArray[np.float64]
    graph_residual_m: NDArray[np.float64]
    status: tuple[str, ...]
    seconds: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.a)

    @property
    def min_eigenvalue(self) -> NDArray[np.float64]:
        """Smallest eigenvalue of the 6x6 normalised normal matrix, shape (E,)."""
        return self.eigenvalues[:, 0] if len(self) else np.zeros(0)

    @property
    def min_translation_eigenvalue(self) -> NDArray[np.float64]:
        """Smallest translation eigenvalue, shape (E,)."""
        return self.translation_eigenvalues[:, 0] if len(self) else np.zeros(0)


@dataclass(frozen=True, slots=True, eq=False)
class StationResults:
    """Per station (k stations), aligned with ``station_id``.

    Attributes
    ----------
    station_id : ndarray, shape (k,), int64
    registered : ndarray, shape (k,), bool
        In the anchor's component (its points are in the registered cloud).
    component : ndarray, shape (k,), int64
        Connected component of the non-failed edges (0 = the anchor's).
    pose : ndarray, shape (k, 4, 4)
        Optimised station -> world pose (poses of other components are relative to their own
        first station; NaN for a station with no edge at all).
    error_m, error_deg : ndarray, shape (k,)
        Pose error against the true pose after holding the anchor at its true pose (NaN when
        the truth is unknown or the station is not registered).
    initial_error_m, initial_error_deg : ndarray, shape (k,)
        The initial pose's error against the true pose (NaN if either is unknown).
    n_points : ndarray, shape (k,), int64
        Points of the full scan.
    """

    station_id: NDArray[np.int64]
    registered: NDArray[np.bool_]
    component: NDArray[np.int64]
    pose: NDArray[np.float64]
    error_m: NDArray[np.float64]
    error_deg: NDArray[np.float64]
    initial_error_m: NDArray[np.float64]
    initial_error_deg: NDArray[np.float64]
    n_points: NDArray[np.int64]


@dataclass(frozen=True, slots=True, eq=False)
class RegistrationResult:
    """Everything :func:`register_scans` found.

    Attributes
    ----------
    edges : EdgeResults
    stations : StationResults
    anchor_id : int
        The station held fixed (its pose defines the registered cloud's placement).
    origin : ndarray, shape (3,)
    crs : str or None
    messages : tuple of str
        What the user must know (unregistrable stations, failed or weak edges).
    seconds : float
    options : RegistrationOptions
    """

    edges: EdgeResults
    stations: StationResults
    anchor_id: int
    origin: NDArray[np.float64]
    crs: str | None
    messages: tuple[str, ...]
    seconds: float
    options: RegistrationOptions

    @property
    def registrable(self) -> bool:
        """True when every station is registered into one network."""
        return bool(self.stations.registered.all())

    @property
    def unregistered_ids(self) -> NDArray[np.int64]:
        """Ids of the stations left out of the registered cloud."""
        return self.stations.station_id[~self.stations.registered]

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready report (numbers rounded sensibly)."""
        e, s = self.edges, self.stations

        def num(x: float, nd: int) -> float | None:
            return None if not np.isfinite(x) else round(float(x), nd)

        return {
            "format": "scanplan.registration/1",
            "crs": self.crs,
            "origin": [float(c) for c in self.origin],
            "anchor": self.anchor_id,
            "registrable": self.registrable,
            "seconds": round(self.seconds, 3),
            "messages": list(self.messages),
            "options": {
                k: (list(map(list, v)) if k == "levels" else v)
                for k, v in asdict(self.options).items()
            },
            "edges": [
                {
                    "a": int(e.a[i]),
                    "b": int(e.b[i]),
                    "overlap_m": num(e.overlap_m[i], 2),
                    "init": e.init[i],
                    "status": e.status[i],
                    "fitness": num(e.fitness[i], 4),
                    "inlier_rmse_m": num(e.inlier_rmse_m[i], 5),
                    "correspondences": int(e.correspondences[i]),
                    "min_eigenvalue": num(e.eigenvalues[i, 0], 5),
                    "translation_eigenvalues": [num(v, 5) for v in e.translation_eigenvalues[i]],
                    "weak_translation_world": [num(v, 3) for v in e.weak_translation_world[i]],
                    "horizontal_eigenvalues": [num(v, 5) for v in e.horizontal_eigenvalues[i]],
                    "weak_horizontal_world": [num(v, 3) for v in e.weak_horizontal_world[i]],
                    "graph_residual_m": num(e.graph_residual_m[i], 5),
                    "transform_b_to_a": np.round(e.transform[i], 9).tolist(),
                    "seconds": num(e.seconds[i], 3),
                }
                for i in range(len(e))
            ],
            "stations": [
                {
                    "id": int(s.station_id[i]),
                    "registered": bool(s.registered[i]),
                    "component": int(s.component[i]),
                    "points": int(s.n_points[i]),
                    "pose": None
                    if not np.isfinite(s.pose[i]).all()
                    else np.round(s.pose[i], 9).tolist(),
                    "error_m": num(s.error_m[i], 5),
                    "error_deg": num(s.error_deg[i], 4),
                    "initial_error_m": num(s.initial_error_m[i], 4),
                    "initial_error_deg": num(s.initial_error_deg[i], 3),
                }
                for i in range(len(s.station_id))
            ],
        }


@dataclass(frozen=True, slots=True, eq=False)
class PairResult:
    """One pairwise registration (:func:`register_pair`).

    Attributes
    ----------
    transform : ndarray, shape (4, 4)
        Source -> target, in the input clouds' coordinates.
    fitness, inlier_rmse_m : float
    correspondences : int
    eigenvalues : ndarray, shape (6,)
    weak_direction : ndarray, shape (6,)
    translation_eigenvalues : ndarray, shape (3,)
    weak_translation : ndarray, shape (3,)
        Least constrained sliding direction (target frame).
    horizontal_eigenvalues : ndarray, shape (2,)
        Of the (x, y) block of ``mean n n^T`` (z taken as up).
    weak_horizontal : ndarray, shape (3,)
        Least constrained horizontal slide (target frame, z = 0).
    init : str
        ``"given"``, ``"identity"`` or ``"features"``.
    seconds : float
    """

    transform: NDArray[np.float64]
    fitness: float
    inlier_rmse_m: float
    correspondences: int
    eigenvalues: NDArray[np.float64]
    weak_direction: NDArray[np.float64]
    translation_eigenvalues: NDArray[np.float64]
    weak_translation: NDArray[np.float64]
    horizontal_eigenvalues: NDArray[np.float64]
    weak_horizontal: NDArray[np.float64]
    init: str
    seconds: float


# --------------------------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------------------------


def pose_difference(a: NDArray[np.float64], b: NDArray[np.float64]) -> tuple[float, float]:
    """Translation (metres) and rotation angle (degrees) of ``inv(a) @ b``."""
    d = np.linalg.solve(a, b)
    ang = math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(d[:3, :3])) - 1.0) / 2.0))))
    return float(np.linalg.norm(d[:3, 3])), ang


def constraint_matrix(
    points: NDArray[np.float64], normals: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Eigen-analysis of the normalised point-to-plane normal matrix (module docstring).

    Parameters
    ----------
    points : ndarray, shape (n, 3)
        Matched points in the target frame, metres.
    normals : ndarray, shape (n, 3)
        Unit normals of their target correspondences.

    Returns
    -------
    eigenvalues : ndarray, shape (6,)
        Ascending, of ``H = mean J^T J`` with ``J = [(p - c) x n / L, n]``.
    eigenvectors : ndarray, shape (6, 6)
        Columns match ``eigenvalues``.
    translation_eigenvalues : ndarray, shape (3,)
        Ascending, of ``mean n n^T``.
    translation_eigenvectors : ndarray, shape (3, 3)
    """
    p = np.asarray(points, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    if len(p) == 0:
        return np.zeros(6), np.eye(6), np.zeros(3), np.eye(3)
    q = p - p.mean(axis=0)
    scale = math.sqrt(max(float(np.mean(np.einsum("ij,ij->i", q, q))), 1e-12))
    jac = np.concatenate([np.cross(q, n) / scale, n], axis=1)
    h = jac.T @ jac / len(p)
    w, v = np.linalg.eigh(h)
    wt, vt = np.linalg.eigh(n.T @ n / len(p))
    return np.clip(w, 0.0, None), v, np.clip(wt, 0.0, None), vt


def horizontal_spread(
    normals: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Spread of horizontal normal directions: eigen-analysis of the (x, y) block of
    ``mean n n^T`` (z is up).

    Returns
    -------
    eigenvalues : ndarray, shape (2,)
        Ascending; the smaller is 0 when every shared wall faces the same way.
    weak : ndarray, shape (3,)
        Unit horizontal direction (z = 0) of the smaller one: the slide the walls do not fix.
    """
    n = np.asarray(normals, dtype=np.float64)
    if len(n) == 0:
        return np.zeros(2), np.array([1.0, 0.0, 0.0])
    w, v = np.linalg.eigh(n[:, :2].T @ n[:, :2] / len(n))
    return np.clip(w, 0.0, None), np.array([v[0, 0], v[1, 0], 0.0])


def _information(
    points: NDArray[np.float64], normals: NDArray[np.float64], weights: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Point-to-plane information matrix, open3d's (rotation, translation) order, target frame.

    ``sum_i w_i J_i^T J_i`` with ``J_i = [p_i x n_i, n_i]`` (uncentred: open3d linearises a
    pose about the target frame's origin), for residuals in metres.
    """
    jac = np.concatenate([np.cross(points, normals), normals], axis=1)
    return (jac * weights[:, None]).T @ jac


# --------------------------------------------------------------------------------------------
# Preprocessing and ICP
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class _Level:
    points: NDArray[np.float64]  # (n, 3)
    normals: NDArray[np.float64]  # (n, 3), unit, oriented towards the viewpoint
    tree: Any  # scipy cKDTree of points


@dataclass(frozen=True, slots=True, eq=False)
class _Prepared:
    levels: tuple[_Level, ...]  # one per RegistrationOptions.levels entry
    n_points: int


def _cell_planes(
    pts: NDArray[np.float64], cell: float
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """(P1)-(P2) for one cell size: per point the normal of its cell's points and whether the
    cell is planar (at least 6 points, eigenvalues l0 <= l1 <= l2 with l1 > PLANAR_RATIO l2 and
    l0 < PLANAR_RATIO l1). Vectorised with bincount sums: O(n)."""
    keys = np.floor(pts / cell).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, inv, count = np.unique(flat, return_inverse=True, return_counts=True)
    nc = len(count)
    local = pts - pts.mean(axis=0)
    mean = np.stack([np.bincount(inv, local[:, d], nc) for d in range(3)], axis=1) / count[:, None]
    cov = np.empty((nc, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            sij = np.bincount(inv, local[:, i] * local[:, j], nc) / count
            cov[:, i, j] = cov[:, j, i] = sij - mean[:, i] * mean[:, j]
    lam, vec = np.linalg.eigh(cov)
    planar = (
        (count >= 6)
        & (lam[:, 1] > PLANAR_RATIO * lam[:, 2])
        & (lam[:, 0] < PLANAR_RATIO * lam[:, 1])
    )
    return vec[:, :, 0][inv], planar[inv]


def _prepare(
    xyz: NDArray[np.float64],
    opts: RegistrationOptions,
    viewpoint: NDArray[np.float64] | None,
) -> _Prepared:
    """Steps (P1)-(P3) of the module docstring for one cloud."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    from planner.rehearsal.clouds import voxel_downsample_indices

    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.ascontiguousarray(xyz, dtype=np.float64))
    pts = np.asarray(pc.voxel_down_sample(opts.voxel_m).points)  # (P1)
    normals = np.zeros_like(pts)
    done = np.zeros(len(pts), dtype=bool)
    for cell in opts.normal_cells_m:  # finest planar cell wins
        if done.all():
            break
        n_c, ok_c = _cell_planes(pts, cell)
        new = ok_c & ~done
        normals[new] = n_c[new]
        done |= new
    pts, normals = pts[done], normals[done]  # (P2) planar neighbourhoods only
    if viewpoint is None:  # no scanner position: orient "up" (consistent for ground and roofs)
        towards = np.broadcast_to(np.array([0.0, 0.0, 1.0]), pts.shape)
    else:
        towards = viewpoint - pts
    flip = np.einsum("ij,ij->i", normals, towards) < 0
    normals[flip] *= -1.0
    levels = []
    for voxel, _ in opts.levels:  # (P3) one representative point per voxel, its own normal
        idx = voxel_downsample_indices(pts, voxel) if voxel > opts.voxel_m else slice(None)
        p, n = pts[idx], normals[idx]
        levels.append(_Level(p, n, cKDTree(p)))
    return _Prepared(tuple(levels), len(xyz))


def _rotation(w: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrix of a rotation vector (Rodrigues), radians."""
    theta = float(np.linalg.norm(w))
    if theta < 1e-15:
        return np.eye(3)
    k = w / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * kx + (1.0 - math.cos(theta)) * (kx @ kx)


@dataclass(frozen=True, slots=True, eq=False)
class _IcpOut:
    transform: NDArray[np.float64]
    fitness: float
    rmse: float
    points: NDArray[np.float64]  # matched source points in the target frame (finest level)
    normals: NDArray[np.float64]  # their target normals
    weights: NDArray[np.float64]


def _match(
    src: _Level, tgt: _Level, t: NDArray[np.float64], dmax: float, signed: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """(I1) nearest target point within dmax with a compatible normal."""
    p = rotate(t[:3, :3], src.points) + t[:3, 3]
    ns = rotate(t[:3, :3], src.normals)
    if len(tgt.points) == 0:
        return p[:0], p[:0], p[:0], np.zeros(len(p), bool)
    dist, idx = tgt.tree.query(p, distance_upper_bound=dmax, workers=-1)
    ok = np.isfinite(dist)
    nt = tgt.normals[idx[ok]]
    dots = np.einsum("ij,ij->i", ns[ok], nt)
    good = (dots if signed else np.abs(dots)) > NORMAL_AGREEMENT
    ok[ok] = good
    # Symmetric objective: the plane normal is the mean of both normals (sign-aligned).
    n = ns[ok] * np.where(dots[good] < 0, -1.0, 1.0)[:, None] + nt[good]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return p[ok], tgt.points[idx[ok]], n, ok


def _icp(
    src: _Prepared,
    tgt: _Prepared,
    init: NDArray[np.float64],
    opts: RegistrationOptions,
    *,
    signed: bool,
    n_levels: int | None = None,
) -> _IcpOut:
    """Coarse-to-fine, degeneracy-aware point-to-plane ICP, steps (I1)-(I5); ``n_levels``
    stops after that many levels (and evaluates there)."""
    t = np.asarray(init, dtype=np.float64).copy()
    last = len(opts.levels) if n_levels is None else max(1, min(n_levels, len(opts.levels)))
    for level, (_, dmax) in enumerate(opts.levels[:last]):
        s_lv, t_lv = src.levels[level], tgt.levels[level]
        if len(s_lv.points) > opts.max_icp_points:  # an evenly spread, deterministic subset
            sub = np.linspace(0, len(s_lv.points) - 1, opts.max_icp_points).astype(np.int64)
            s_lv = _Level(s_lv.points[sub], s_lv.normals[sub], None)
        kernel = dmax / 3.0
        for _ in range(opts.max_iterations):
            p, q, n, _ = _match(s_lv, t_lv, t, dmax, signed)
            if len(p) < 6:
                break
            r = np.einsum("ij,ij->i", p - q, n)  # point-to-plane residuals
            # (I2) Cauchy weights; scale: 3 robust standard deviations of the residuals, at
            # most a third of the correspondence distance, at least MIN_KERNEL_M.
            scale_r = 3.0 * 1.4826 * float(np.median(np.abs(r)))
            k_i = min(kernel, max(scale_r, MIN_KERNEL_M))
            w = 1.0 / (1.0 + (r / k_i) ** 2)
            c = p.mean(axis=0)
            scale = math.sqrt(max(float(np.mean(np.sum((p - c) ** 2, axis=1))), 1e-12))
            jac = np.concatenate([np.cross(p - c, n) / scale, n], axis=1)
            h = (jac * w[:, None]).T @ jac / len(p)
            g = (jac * w[:, None]).T @ r / len(p)
            lam, vec = np.linalg.eigh(h)
            # (I3) solve only in well-constrained directions; the others keep their prior.
            keep = lam > DEGENERATE_RATIO * max(float(lam[-1]), 1e-300)
            x = -(vec[:, keep] @ ((vec[:, keep].T @ g) / lam[keep]))
            omega, trans = x[:3] / scale, x[3:]
            rot = _rotation(omega)
            step = np.eye(4)
            step[:3, :3] = rot
            step[:3, 3] = c + trans - rot @ c  # rotate about the centroid, then translate
            t = step @ t  # (I4)
            if np.linalg.norm(omega) < 1e-7 and np.linalg.norm(trans) < 1e-5:
                break
    # (I5) final matches at the finest level; inliers within inlier_distance_m of the plane.
    dmax = opts.levels[last - 1][1]
    p, q, n, _ok = _match(src.levels[last - 1], tgt.levels[last - 1], t, dmax, signed)
    r = np.einsum("ij,ij->i", p - q, n)
    w = 1.0 / (1.0 + (r / (dmax / 3.0)) ** 2)
    inl = np.abs(r) <= (opts.inlier_distance_m if last == len(opts.levels) else dmax / 3.0)
    n_src = max(len(src.levels[last - 1].points), 1)
    return _IcpOut(
        transform=t,
        fitness=float(inl.sum() / n_src),
        rmse=float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else float("nan"),
        points=p[inl],
        normals=n[inl],
        weights=w[inl],
    )


def _fpfh(
    xyz: NDArray[np.float64],
    voxel: float,
    viewpoint: NDArray[np.float64] | None,
    *,
    max_abs_nz: float | None = None,
) -> tuple[Any, Any]:
    """Down-sampled open3d cloud with normals and its FPFH features (radius 6 voxels);
    with ``max_abs_nz``, points on near-horizontal surfaces are dropped first."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.ascontiguousarray(xyz, dtype=np.float64))
    down = pc.voxel_down_sample(voxel)
    down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * voxel, max_nn=30))
    if viewpoint is not None:
        down.orient_normals_towards_camera_location(viewpoint)
    if max_abs_nz is not None:
        keep = np.flatnonzero(np.abs(np.asarray(down.normals)[:, 2]) < max_abs_nz)
        down = down.select_by_index(keep.tolist())
    feat = o3d.pipelines.registration.compute_fpfh_feature(
        down, o3d.geometry.KDTreeSearchParamHybrid(radius=6.0 * voxel, max_nn=100)
    )
    return down, feat


def _global_init(
    source: NDArray[np.float64], target: NDArray[np.float64], opts: RegistrationOptions
) -> NDArray[np.float64]:
    """(G) FPFH features + RANSAC (open3d, 6 degrees of freedom): source -> target."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    v = opts.global_voxel_m
    o3d.utility.random.seed(int(opts.seed))
    src, fs = _fpfh(source, v, None)
    tgt, ft = _fpfh(target, v, None)
    result = reg.registration_ransac_based_on_feature_matching(
        src,
        tgt,
        fs,
        ft,
        True,
        1.5 * v,
        reg.TransformationEstimationPointToPoint(False),
        3,
        [
            reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
            reg.CorrespondenceCheckerBasedOnDistance(1.5 * v),
        ],
        reg.RANSACConvergenceCriteria(opts.ransac_iterations, 0.999),
    )
    return np.asarray(result.transformation)


@dataclass(frozen=True, slots=True, eq=False)
class _Features:
    points: NDArray[np.float64]  # (n, 3) keypoints (not on the ground), station frame
    features: NDArray[np.float64]  # (n, 33) FPFH
    tree: Any  # cKDTree of features


def _station_features(xyz: NDArray[np.float64], opts: RegistrationOptions) -> _Features:
    """FPFH keypoints of a levelled station scan: points off near-horizontal surfaces (the
    ground's features all look alike)."""
    from scipy.spatial import cKDTree

    down, feat = _fpfh(xyz, opts.global_voxel_m, np.zeros(3), max_abs_nz=0.7)
    f = np.asarray(feat.data).T
    return _Features(np.asarray(down.points), f, cKDTree(f))


def _occupancy(
    xy: NDArray[np.float64], origin: NDArray[np.float64], shape: tuple[int, int], cell: float
) -> NDArray[np.float64]:
    """Counts of points per cell of a 2D grid (cells outside the grid are dropped)."""
    ij = np.floor((xy - origin) / cell).astype(np.int64)
    ok = (ij[:, 0] >= 0) & (ij[:, 0] < shape[0]) & (ij[:, 1] >= 0) & (ij[:, 1] < shape[1])
    img = np.zeros(shape)
    np.add.at(img, (ij[ok, 0], ij[ok, 1]), 1.0)
    return img


def _levelled_search(
    src: _Prepared, tgt: _Prepared, opts: RegistrationOptions, n_best: int = 3
) -> list[NDArray[np.float64]]:
    """(G) Exhaustive search over heading and horizontal shift of two levelled scans.

    The wall points (normal within 60 deg of horizontal) of the coarsest level are projected
    to occupancy images. Stage 1: for every heading on a ``search_step_deg`` grid, the rotated
    source image (cells of ``2 * search_cell_m``) is cross-correlated with the blurred target
    image by FFT; the peak gives the shift and its height the score. Stage 2: around the best
    headings (at least ``3 * search_step_deg`` apart) the same at ``search_cell_m`` cells and
    a third of the step. The vertical offset comes from the ground (median height of the
    near-horizontal points). Returns up to ``n_best`` hypotheses, best first.
    """
    from scipy.ndimage import gaussian_filter

    s_lv, t_lv = src.levels[0], tgt.levels[0]
    s_wall = s_lv.points[np.abs(s_lv.normals[:, 2]) < 0.5, :2]
    t_wall = t_lv.points[np.abs(t_lv.normals[:, 2]) < 0.5, :2]
    if len(s_wall) < 10 or len(t_wall) < 10:
        return []

    def ground_z(lv: _Level) -> float:
        g = lv.points[np.abs(lv.normals[:, 2]) > 0.9, 2]
        return float(np.median(g)) if len(g) else 0.0

    tz = ground_z(t_lv) - ground_z(s_lv)
    radius = float(np.max(np.linalg.norm(s_wall, axis=1)))

    def sweep(
        cell: float, yaws: NDArray[np.float64]
    ) -> list[tuple[float, float, NDArray[np.float64]]]:
        t_min = t_wall.min(axis=0) - radius
        t_shape = tuple(int(v) for v in np.ceil((t_wall.max(axis=0) + radius - t_min) / cell) + 1)
        s_n = int(np.ceil(2 * radius / cell)) + 1
        pad = (t_shape[0] + s_n, t_shape[1] + s_n)  # linear (not circular) correlation
        target = gaussian_filter(np.minimum(_occupancy(t_wall, t_min, t_shape, cell), 1.0), 1.0)
        f_target = np.fft.rfft2(target, s=pad)
        s_origin = np.array([-radius, -radius])
        out = []
        for yaw in yaws:
            c, s_ = math.cos(yaw), math.sin(yaw)
            rxy = np.stack(
                [c * s_wall[:, 0] - s_ * s_wall[:, 1], s_ * s_wall[:, 0] + c * s_wall[:, 1]], 1
            )
            img = np.minimum(_occupancy(rxy, s_origin, (s_n, s_n), cell), 1.0)
            corr = np.fft.irfft2(f_target * np.conj(np.fft.rfft2(img, s=pad)), s=pad)
            di, dj = np.unravel_index(int(np.argmax(corr)), corr.shape)
            di = di - pad[0] if di > t_shape[0] else di  # negative shifts wrap around
            dj = dj - pad[1] if dj > t_shape[1] else dj
            out.append(
                (float(corr[di, dj]), float(yaw), t_min - s_origin + np.array([di, dj]) * cell)
            )
        return out

    step = math.radians(opts.search_step_deg)
    coarse = sweep(2.0 * opts.search_cell_m, np.arange(0.0, 2 * math.pi, step))
    coarse.sort(key=lambda r: -r[0])
    chosen: list[tuple[float, float, NDArray[np.float64]]] = []
    for r in coarse:
        if all(abs((r[1] - c[1] + math.pi) % (2 * math.pi) - math.pi) >= 3 * step for c in chosen):
            chosen.append(r)
        if len(chosen) == n_best:
            break
    refined = []
    for _, yaw0, _ in chosen:
        fine = sweep(opts.search_cell_m, yaw0 + np.linspace(-step, step, 7))
        refined.append(max(fine, key=lambda r: r[0]))
    refined.sort(key=lambda r: -r[0])
    hyps = []
    for _, yaw, shift in refined:
        t = np.eye(4)
        c, s_ = math.cos(yaw), math.sin(yaw)
        t[:3, :3] = [[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]]
        t[:3, 3] = [shift[0], shift[1], tz]
        hyps.append(t)
    return hyps


def _fit_levelled(p: NDArray[np.float64], q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Least-squares rotation about z plus translation with ``q ~ R p + t`` (4 dof)."""
    pc, qc = p.mean(axis=0), q.mean(axis=0)
    a, b = p[:, :2] - pc[:2], q[:, :2] - qc[:2]
    yaw = math.atan2(
        float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])),
        float(np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])),
    )
    c, s = math.cos(yaw), math.sin(yaw)
    out = np.eye(4)
    out[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    out[:3, 3] = qc - out[:3, :3] @ pc
    return out


def _levelled_global_init(
    src: _Features, tgt: _Features, opts: RegistrationOptions
) -> NDArray[np.float64]:
    """(G) For levelled scans: FPFH matches + 2-point RANSAC over (x, y, z, heading).

    Mutual nearest neighbours in feature space give correspondences; each hypothesis comes from
    two of them (heading from the horizontal directions, translation from the first, rejected
    when the two distances disagree by more than two voxels); the one with the most
    correspondences within two voxels wins and is refined by least squares on its inliers.
    """
    if len(src.points) < 3 or len(tgt.points) < 3:
        return np.eye(4)
    _, j = tgt.tree.query(src.features, workers=-1)
    _, i_back = src.tree.query(tgt.features, workers=-1)
    mutual = i_back[j] == np.arange(len(j))
    p, q = src.points[mutual], tgt.points[j[mutual]]
    m = len(p)
    if m < 3:
        return np.eye(4)
    tol = 2.0 * opts.global_voxel_m
    rng = np.random.default_rng(opts.seed)
    n_hyp = min(opts.ransac_iterations, 20_000)
    ia, ib = rng.integers(0, m, n_hyp), rng.integers(0, m, n_hyp)
    dp, dq = p[ib] - p[ia], q[ib] - q[ia]
    lp, lq = np.linalg.norm(dp, axis=1), np.linalg.norm(dq, axis=1)
    valid = (np.hypot(dp[:, 0], dp[:, 1]) > 4 * tol) & (np.abs(lp - lq) < tol)
    valid &= np.abs(dp[:, 2] - dq[:, 2]) < tol
    ia, ib, dp, dq = ia[valid], ib[valid], dp[valid], dq[valid]
    if len(ia) == 0:
        return np.eye(4)
    yaw = np.arctan2(dq[:, 1], dq[:, 0]) - np.arctan2(dp[:, 1], dp[:, 0])
    c, s = np.cos(yaw), np.sin(yaw)
    tx = q[ia, 0] - (c * p[ia, 0] - s * p[ia, 1])
    ty = q[ia, 1] - (s * p[ia, 0] + c * p[ia, 1])
    tz = q[ia, 2] - p[ia, 2]
    best, best_count = 0, -1
    for c0 in range(0, len(ia), 500):  # score in chunks: (chunk, m) distance tables
        sl = slice(c0, c0 + 500)
        x = c[sl, None] * p[None, :, 0] - s[sl, None] * p[None, :, 1] + tx[sl, None]
        y = s[sl, None] * p[None, :, 0] + c[sl, None] * p[None, :, 1] + ty[sl, None]
        z = p[None, :, 2] + tz[sl, None]
        d2 = (x - q[None, :, 0]) ** 2 + (y - q[None, :, 1]) ** 2 + (z - q[None, :, 2]) ** 2
        counts = np.sum(d2 < tol * tol, axis=1)
        k = int(np.argmax(counts))
        if counts[k] > best_count:
            best, best_count = c0 + k, int(counts[k])
    t = np.eye(4)
    t[:3, :3] = [[c[best], -s[best], 0.0], [s[best], c[best], 0.0], [0.0, 0.0, 1.0]]
    t[:3, 3] = [tx[best], ty[best], tz[best]]
    for _ in range(2):  # refine on the inliers
        inl = np.linalg.norm(apply_transform(t, p) - q, axis=1) < tol
        if inl.sum() < 3:
            break
        t = _fit_levelled(p[inl], q[inl])
    return t


# --------------------------------------------------------------------------------------------
# Public functions
# --------------------------------------------------------------------------------------------


def register_pair(
    source: NDArray[np.float64] | PointCloud,
    target: NDArray[np.float64] | PointCloud,
    *,
    init: NDArray[np.float64] | str = "identity",
    options: RegistrationOptions | None = None,
) -> PairResult:
    """Register one cloud onto another (point-to-plane ICP, optional FPFH + RANSAC start).

    Both clouds are shifted by a common offset (the target's rounded centroid) first, so map
    coordinates (UTM, RD) keep their precision; the result is in the input coordinates.
    Without a scanner position, normals are compared without their sign.

    Parameters
    ----------
    source, target : ndarray (n, 3) or PointCloud
        Metres, any common frame.
    init : ndarray (4, 4), "identity" or "features"
        Starting source -> target transform, or FPFH + RANSAC.
    options : RegistrationOptions, optional

    Returns
    -------
    PairResult
    """
    import open3d as o3d

    t0 = time.perf_counter()
    opts = options or RegistrationOptions()
    s = np.asarray(source.xyz if isinstance(source, PointCloud) else source, dtype=np.float64)
    t = np.asarray(target.xyz if isinstance(target, PointCloud) else target, dtype=np.float64)
    for name, arr in (("source", s), ("target", t)):
        if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) < 10:
            raise ParameterError(f"The {name} cloud needs at least 10 points of shape (n, 3).")
    offset = np.round(t.mean(axis=0))
    shift, unshift = np.eye(4), np.eye(4)
    shift[:3, 3] = -offset
    unshift[:3, 3] = offset
    s_loc, t_loc = s - offset, t - offset
    if isinstance(init, str):
        if init not in ("identity", "features"):
            raise ParameterError(
                f"init must be a 4x4 matrix, 'identity' or 'features', got {init!r}."
            )
        how = init
    else:
        m = np.asarray(init, dtype=np.float64)
        if m.shape != (4, 4) or not np.isfinite(m).all():
            raise ParameterError(f"init must be a finite 4x4 matrix, got shape {m.shape}.")
        how = "given"
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        if how == "identity":
            start = np.eye(4)
        elif how == "features":
            start = _global_init(s_loc, t_loc, opts)
        else:
            start = shift @ m @ unshift
        out = _icp(
            _prepare(s_loc, opts, None), _prepare(t_loc, opts, None), start, opts, signed=False
        )
    w, v, wt, vt = constraint_matrix(out.points, out.normals)
    wh, vh = horizontal_spread(out.normals)
    return PairResult(
        transform=unshift @ out.transform @ shift,
        fitness=out.fitness,
        inlier_rmse_m=out.rmse,
        correspondences=len(out.points),
        eigenvalues=w,
        weak_direction=v[:, 0],
        translation_eigenvalues=wt,
        weak_translation=vt[:, 0],
        horizontal_eigenvalues=wh,
        weak_horizontal=vh,
        init=how,
        seconds=time.perf_counter() - t0,
    )


def _components(
    station_ids: NDArray[np.int64],
    ia: NDArray[np.int64],
    ib: NDArray[np.int64],
    anchor_id: int | None,
) -> tuple[NDArray[np.int64], int]:
    """Connected components of the usable edges, numbered 0 = the anchor's, then by lowest
    station id; the anchor defaults to the lowest id of the largest component."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    k = len(station_ids)
    adj = coo_matrix((np.ones(len(ia)), (ia, ib)), shape=(k, k))
    ncomp, labels = connected_components(adj, directed=False)
    sizes = np.bincount(labels, minlength=ncomp)
    if anchor_id is None:
        biggest = np.flatnonzero(sizes == sizes.max())
        anchor_id = min(int(np.min(station_ids[labels == c])) for c in biggest)
    hits = np.flatnonzero(station_ids == anchor_id)
    if len(hits) == 0:
        raise ParameterError(
            f"Anchor station {anchor_id} is not in the scan set ({station_ids.tolist()})."
        )
    anchor = int(hits[0])
    main = labels[anchor]
    order = [main] + sorted(
        (c for c in range(ncomp) if c != main),
        key=lambda c: int(np.min(station_ids[labels == c])),
    )
    comp = np.empty(k, dtype=np.int64)
    for new, old in enumerate(order):
        comp[labels == old] = new
    return comp, anchor


def _anchor_pose(
    scans: ScanSet, anchor: int, anchor_pose: NDArray[np.float64] | str
) -> NDArray[np.float64]:
    """Where the anchor station is placed in the world (see :func:`register_scans`)."""
    if isinstance(anchor_pose, str):
        if anchor_pose == "initial":
            return scans.initial_poses[anchor] if scans.has_initial[anchor] else np.eye(4)
        if anchor_pose == "true":
            if not scans.has_true[anchor]:
                raise ParameterError(
                    f"anchor_pose='true' needs the true pose of station "
                    f"{int(scans.station_ids[anchor])}, which is unknown (only simulated scans "
                    "have one); use 'initial'."
                )
            return scans.true_poses[anchor]
        raise ParameterError(
            f"anchor_pose must be 'initial', 'true' or a 4x4 matrix, got {anchor_pose!r}."
        )
    p0 = np.asarray(anchor_pose, dtype=np.float64)
    if p0.shape != (4, 4) or not np.isfinite(p0).all():
        raise ParameterError(f"anchor_pose must be a finite 4x4 matrix, got shape {p0.shape}.")
    return p0


def register_scans(
    scans: ScanSet,
    edges: NDArray[np.int64] | Sequence[Sequence[int]],
    *,
    overlap_m: NDArray[np.float64] | Sequence[float] | None = None,
    anchor_id: int | None = None,
    anchor_pose: NDArray[np.float64] | str = "initial",
    options: RegistrationOptions | None = None,
) -> RegistrationResult:
    """Register station scans along overlap edges, then optimise a pose graph.

    Parameters
    ----------
    scans : ScanSet
    edges : array, shape (E, 2)
        Station id pairs (the plan's ``overlap_edges``); ids not in ``scans`` are an error.
    overlap_m : array, shape (E,), optional
        The plan's overlap length per edge (reported only).
    anchor_id : int, optional
        Station held fixed; default the lowest id of the largest component.
    anchor_pose : ndarray (4, 4), "initial" or "true"
        Where the anchor is placed in the world: its initial pose (identity if unknown), its
        true pose (simulation: as if georeferenced by targets, the paper's two extra
        standpoints), or an explicit pose.
    options : RegistrationOptions, optional

    Returns
    -------
    RegistrationResult

    Raises
    ------
    ParameterError
        Unknown station ids, self-loops, or an unusable anchor.
    """
    import open3d as o3d

    t_start = time.perf_counter()
    opts = options or RegistrationOptions()
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    k = len(scans.station_ids)
    pos = {int(sid): i for i, sid in enumerate(scans.station_ids)}
    for a, b in e:
        if int(a) not in pos or int(b) not in pos:
            missing = [int(x) for x in (a, b) if int(x) not in pos]
            raise ParameterError(
                f"Overlap edge ({a}, {b}) names station(s) {missing} that have no scan; the "
                f"scans are {scans.station_ids.tolist()}."
            )
        if a == b:
            raise ParameterError(f"Overlap edge ({a}, {b}) joins a station to itself.")
    ov = (
        np.full(len(e), np.nan)
        if overlap_m is None
        else np.asarray(overlap_m, dtype=np.float64).reshape(-1)
    )
    if ov.shape != (len(e),):
        raise ParameterError("overlap_m needs one value per edge.")
    ia = np.array([pos[int(a)] for a in e[:, 0]], dtype=np.int64)
    ib = np.array([pos[int(b)] for b in e[:, 1]], dtype=np.int64)
    has_init = scans.has_initial
    messages: list[str] = []

    # (R1) Preprocess each station that takes part in an edge (in its own frame: the scanner
    # sits at the origin, so normals are oriented towards it).
    used = np.unique(np.concatenate([ia, ib])) if len(e) else np.zeros(0, np.int64)
    prepared: dict[int, _Prepared] = {}
    features: dict[int, _Features] = {}
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        for i in used:
            prepared[int(i)] = _prepare(scans.clouds[i], opts, np.zeros(3))
        for j in range(len(e)):
            if not (has_init[ia[j]] and has_init[ib[j]]):
                for i in (int(ia[j]), int(ib[j])):
                    if i not in features:
                        features[i] = _station_features(scans.clouds[i], opts)

        # (R2) Pairwise ICP along the edges: b (source) onto a (target).
        ne = len(e)
        tr = np.tile(np.eye(4), (ne, 1, 1))
        start_tr = np.tile(np.eye(4), (ne, 1, 1))
        fitness = np.zeros(ne)
        rmse = np.full(ne, np.nan)
        ncorr = np.zeros(ne, dtype=np.int64)
        eig = np.zeros((ne, 6))
        weak6 = np.zeros((ne, 6))
        eig_t = np.zeros((ne, 3))
        weak_t = np.zeros((ne, 3))
        eig_h = np.zeros((ne, 2))
        weak_h = np.zeros((ne, 3))
        init_kind: list[str] = []
        secs = np.zeros(ne)
        info: list[NDArray[np.float64]] = []
        wsum = np.zeros(ne)
        for j in range(ne):
            t0 = time.perf_counter()
            a, b = int(ia[j]), int(ib[j])
            if has_init[a] and has_init[b]:
                start = np.linalg.solve(scans.initial_poses[a], scans.initial_poses[b])
                init_kind.append("poses")
                out = _icp(prepared[b], prepared[a], start, opts, signed=True)
            else:
                # (G) candidates: FPFH + RANSAC, and the exhaustive levelled search; keep the
                # one whose ICP ends with the highest fitness.
                cands = [("features", _levelled_global_init(features[b], features[a], opts))]
                cands += [("search", t_) for t_ in _levelled_search(prepared[b], prepared[a], opts)]
                scored = [
                    (_icp(prepared[b], prepared[a], c_, opts, signed=True, n_levels=1).fitness, i_)
                    for i_, (_, c_) in enumerate(cands)
                ]
                pick = max(scored)[1]
                init_kind.append(cands[pick][0])
                start = cands[pick][1]
                out = _icp(prepared[b], prepared[a], start, opts, signed=True)
            start_tr[j] = start
            tr[j], fitness[j], rmse[j], ncorr[j] = (
                out.transform,
                out.fitness,
                out.rmse,
                len(out.points),
            )
            w, v, wt, vt = constraint_matrix(out.points, out.normals)
            eig[j], weak6[j], eig_t[j], weak_t[j] = w, v[:, 0], wt, vt[:, 0]
            eig_h[j], weak_h[j] = horizontal_spread(out.normals)
            info.append(_information(out.points, out.normals, out.weights))
            wsum[j] = float(out.weights.sum())
            secs[j] = time.perf_counter() - t0

    # (R3) Edge status; components of the usable edges.
    moved = np.array([pose_difference(start_tr[j], tr[j]) for j in range(ne)]).reshape(-1, 2)
    failed = (
        (fitness < opts.min_fitness)
        | ~(rmse <= opts.max_rmse_m)
        | (ncorr < 6)
        | (moved[:, 0] > opts.max_correction_m)
        | (moved[:, 1] > opts.max_correction_deg)
    )
    weak = ~failed & (eig_t[:, 0] < opts.weak_eigenvalue)
    status = tuple(
        EDGE_FAILED if f else EDGE_WEAK if w_ else EDGE_OK
        for f, w_ in zip(failed, weak, strict=True)
    )
    good = ~failed
    inconsistent = np.zeros(ne, dtype=bool)
    user_anchor = anchor_id
    while True:
        comp, anchor = _components(scans.station_ids, ia[good], ib[good], user_anchor)
        p0 = _anchor_pose(scans, anchor, anchor_pose)
        # (R4) Pose graph per component with at least one edge.
        poses = np.full((k, 4, 4), np.nan)
        graph_res_m = np.full(ne, np.nan)
        for c in range(int(comp.max()) + 1):
            members = np.flatnonzero(comp == c)
            root = anchor if c == 0 else int(members[np.argmin(scans.station_ids[members])])
            root_pose = (
                p0 if c == 0 else (scans.initial_poses[root] if has_init[root] else np.eye(4))
            )
            if len(members) == 1:
                if c == 0:
                    poses[root] = root_pose
                continue
            sel = np.flatnonzero(good & (comp[ia] == c))
            poses_c = _optimise_component(
                members,
                root,
                root_pose,
                ia[sel],
                ib[sel],
                tr[sel],
                fitness[sel],
                [info[j] for j in sel],
            )
            for i, p in poses_c.items():
                poses[i] = p
            for j in sel:
                r = _edge_residual(poses[ia[j]], poses[ib[j]], tr[j])
                graph_res_m[j] = math.sqrt(max(float(r @ info[j] @ r), 0.0) / max(wsum[j], 1e-12))
        # (R4') An edge the rest of the network contradicts converged to a wrong alignment
        # (e.g. rotated by 90 deg between orthogonal walls): drop the worst one and solve again.
        over = good & (graph_res_m > opts.max_graph_residual_m)
        if not over.any():
            break
        worst = int(np.argmax(np.where(over, graph_res_m, -np.inf)))
        good[worst] = False
        inconsistent[worst] = True
    status = tuple(EDGE_INCONSISTENT if inconsistent[j] else status[j] for j in range(ne))
    for j in np.flatnonzero(inconsistent):  # how far the final network contradicts them
        if comp[ia[j]] == comp[ib[j]] and np.isfinite(poses[ia[j]]).all():
            r = _edge_residual(poses[ia[j]], poses[ib[j]], tr[j])
            graph_res_m[j] = math.sqrt(max(float(r @ info[j] @ r), 0.0) / max(wsum[j], 1e-12))
    # (R5) Station results.
    registered = comp == 0
    err_m = np.full(k, np.nan)
    err_deg = np.full(k, np.nan)
    ini_m = np.full(k, np.nan)
    ini_deg = np.full(k, np.nan)
    has_true = scans.has_true
    if has_true[anchor]:
        gauge = scans.true_poses[anchor] @ np.linalg.inv(poses[anchor])
        for i in np.flatnonzero(registered & has_true):
            err_m[i], err_deg[i] = pose_difference(scans.true_poses[i], gauge @ poses[i])
    for i in np.flatnonzero(has_true & has_init):
        ini_m[i], ini_deg[i] = pose_difference(scans.true_poses[i], scans.initial_poses[i])

    # World directions of the weak slides (station a's rotation).
    rot_a = np.where(
        np.isfinite(poses[ia]).all(axis=(1, 2))[:, None, None],
        poses[ia],
        np.where(has_init[ia][:, None, None], scans.initial_poses[ia], np.eye(4)),
    )
    weak_world = np.einsum("eij,ej->ei", rot_a[:, :3, :3], weak_t) if ne else np.zeros((0, 3))

    ids = scans.station_ids
    for j in np.flatnonzero(failed):
        messages.append(
            f"edge {e[j, 0]}-{e[j, 1]} failed to register (fitness {fitness[j]:.3f}, inlier RMSE "
            f"{rmse[j] * 1000:.1f} mm); it was left out of the pose graph."
        )
    for j in np.flatnonzero(inconsistent):
        where = (
            f"by {graph_res_m[j] * 1000:.0f} mm"
            if np.isfinite(graph_res_m[j])
            else "(it would join otherwise separate stations)"
        )
        messages.append(
            f"edge {e[j, 0]}-{e[j, 1]} registered (fitness {fitness[j]:.3f}) but the rest of the "
            f"network contradicts it {where}: ICP converged to a wrong alignment; it was left "
            "out of the pose graph."
        )
    weak_h_world = np.einsum("eij,ej->ei", rot_a[:, :3, :3], weak_h) if ne else np.zeros((0, 3))
    for j in np.flatnonzero(weak & ~inconsistent):
        if eig_h[j, 0] < opts.weak_eigenvalue:
            d = weak_h_world[j]
            what = (
                f"the shared walls all face one way (horizontal spread {eig_h[j, 0]:.4f}): a "
                f"slide along ({d[0]:+.2f}, {d[1]:+.2f}) is barely fixed"
            )
        else:
            d = weak_world[j]
            what = (
                f"a slide along ({d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f}) is barely fixed "
                "(vertical: too little shared ground)"
                if abs(d[2]) > 0.9
                else f"a slide along ({d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f}) is barely fixed"
            )
        messages.append(
            f"edge {e[j, 0]}-{e[j, 1]} is weakly constrained (smallest translation eigenvalue "
            f"{eig_t[j, 0]:.4f}): {what}."
        )
    for c in range(1, int(comp.max()) + 1):
        members = ids[comp == c]
        in_c = comp[ia] == c
        to_main = (in_c & (comp[ib] == 0)) | ((comp[ib] == c) & (comp[ia] == 0))
        why = (
            "its overlap edges to the network failed to register"
            if to_main.any()
            else "the plan has no overlap edge linking it to the network"
        )
        messages.append(
            f"station(s) {members.tolist()} cannot be registered to the network of station "
            f"{int(ids[anchor])}: {why}; not merged into the registered cloud."
        )
    edges_out = EdgeResults(
        a=e[:, 0].copy(),
        b=e[:, 1].copy(),
        overlap_m=ov,
        init=tuple(init_kind),
        fitness=fitness,
        inlier_rmse_m=rmse,
        correspondences=ncorr,
        transform=tr,
        eigenvalues=eig,
        weak_direction=weak6,
        translation_eigenvalues=eig_t,
        weak_translation_world=weak_world,
        horizontal_eigenvalues=eig_h,
        weak_horizontal_world=weak_h_world,
        graph_residual_m=graph_res_m,
        status=status,
        seconds=secs,
    )
    stations_out = StationResults(
        station_id=ids.copy(),
        registered=registered,
        component=comp,
        pose=poses,
        error_m=err_m,
        error_deg=err_deg,
        initial_error_m=ini_m,
        initial_error_deg=ini_deg,
        n_points=np.array([len(c) for c in scans.clouds], dtype=np.int64),
    )
    return RegistrationResult(
        edges=edges_out,
        stations=stations_out,
        anchor_id=int(ids[anchor]),
        origin=scans.origin.copy(),
        crs=scans.crs,
        messages=tuple(messages),
        seconds=time.perf_counter() - t_start,
        options=opts,
    )


def _optimise_component(
    members: NDArray[np.int64],
    root: int,
    root_pose: NDArray[np.float64],
    ia: NDArray[np.int64],
    ib: NDArray[np.int64],
    tr: NDArray[np.float64],
    fitness: NDArray[np.float64],
    info: list[NDArray[np.float64]],
) -> dict[int, NDArray[np.float64]]:
    """(R4) Pose-graph optimisation of one component; returns station index -> pose."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import minimum_spanning_tree

    local = {int(i): n for n, i in enumerate(members)}
    m = len(members)
    # Initial node poses along a maximum-fitness spanning tree from the root.
    w = 2.0 - fitness  # positive, smaller is better
    la = np.array([local[int(i)] for i in ia])
    lb = np.array([local[int(i)] for i in ib])
    tree = minimum_spanning_tree(coo_matrix((w, (la, lb)), shape=(m, m))).tocoo()
    nbrs: dict[int, list[tuple[int, int, bool]]] = {n: [] for n in range(m)}
    lookup = {}
    for j, (x, y) in enumerate(zip(la, lb, strict=True)):
        lookup.setdefault((int(x), int(y)), j)
    for x, y in zip(tree.row, tree.col, strict=True):
        j = lookup.get((int(x), int(y)), lookup.get((int(y), int(x))))
        forward = (int(la[j]), int(lb[j])) == (int(x), int(y))
        nbrs[int(x)].append((int(y), j, forward))
        nbrs[int(y)].append((int(x), j, not forward))
    init = [np.full((4, 4), np.nan) for _ in range(m)]
    r = local[root]
    init[r] = root_pose
    stack = [r]
    while stack:
        u = stack.pop()
        for v_, j, forward in nbrs[u]:
            if np.isfinite(init[v_]).all():
                continue
            # Edge j maps b's frame into a's: P_b = P_a @ T_ab.
            if forward:  # u is a, v is b
                init[v_] = init[u] @ tr[j]
            else:  # u is b, v is a
                init[v_] = init[u] @ np.linalg.inv(tr[j])
            stack.append(v_)
    edges_local = np.stack([la, lb], axis=1)
    poses = optimise_pose_graph(np.stack(init), edges_local, tr, np.stack(info), fixed=r)
    return {int(members[n]): poses[n] for n in range(m)}


def _exp(xi: NDArray[np.float64]) -> NDArray[np.float64]:
    """4x4 transform of a 6-vector (rotation vector, translation)."""
    out = np.eye(4)
    out[:3, :3] = _rotation(xi[:3])
    out[:3, 3] = xi[3:]
    return out


def _log(t: NDArray[np.float64]) -> NDArray[np.float64]:
    """6-vector (rotation vector, translation) of a 4x4 rigid transform."""
    from scipy.spatial.transform import Rotation

    return np.concatenate([Rotation.from_matrix(t[:3, :3]).as_rotvec(), t[:3, 3]])


def _edge_residual(
    pa: NDArray[np.float64], pb: NDArray[np.float64], tab: NDArray[np.float64]
) -> NDArray[np.float64]:
    """log(inv(P_a) P_b inv(T_ab)): the small motion, in a's frame, from measured to estimated."""
    return _log(np.linalg.solve(pa, pb) @ np.linalg.inv(tab))


def pose_graph_cost(
    poses: NDArray[np.float64],
    edges: NDArray[np.int64],
    transforms: NDArray[np.float64],
    information: NDArray[np.float64],
) -> float:
    """Sum over edges of ``r_e^T Lambda_e r_e``, ``r_e = log(inv(P_a) P_b inv(T_ab))``.

    Parameters
    ----------
    poses : ndarray, shape (m, 4, 4)
        Node -> world poses.
    edges : ndarray, shape (E, 2)
        Node indices (a, b); ``transforms[e]`` maps b's frame into a's.
    transforms : ndarray, shape (E, 4, 4)
    information : ndarray, shape (E, 6, 6)
        Per-edge information in (rotation, translation) order, a's frame.
    """
    cost = 0.0
    for (a, b), tab, lam in zip(edges, transforms, information, strict=True):
        r = _edge_residual(poses[a], poses[b], tab)
        cost += float(r @ lam @ r)
    return cost


def optimise_pose_graph(
    poses: NDArray[np.float64],
    edges: NDArray[np.int64],
    transforms: NDArray[np.float64],
    information: NDArray[np.float64],
    *,
    fixed: int,
    max_iterations: int = 100,
) -> NDArray[np.float64]:
    """Levenberg-Marquardt on :func:`pose_graph_cost` with node ``fixed`` held.

    Every other node is updated by a right perturbation ``P_i <- P_i exp(delta_i)``; the
    Jacobians are central differences (the graphs are small: one node per station). A
    direction no edge constrains (zero information) has zero gradient and keeps its start value.

    Returns
    -------
    ndarray, shape (m, 4, 4)
        Optimised poses.
    """
    p = np.array(poses, dtype=np.float64, copy=True)
    m = len(p)
    free = [n for n in range(m) if n != fixed]
    col = {n: 6 * k for k, n in enumerate(free)}
    nvar = 6 * len(free)
    if nvar == 0 or len(edges) == 0:
        return p
    eps = 1e-6
    mu = 1e-4
    start = p.copy()
    # Weak prior towards the start poses: 1e-9 of the mean edge information per node.
    prior = 1e-9 * float(np.mean([np.trace(lam) for lam in information])) / 6.0

    def total(q: NDArray[np.float64]) -> float:
        c = pose_graph_cost(q, edges, transforms, information)
        return c + prior * sum(
            float(np.sum(_log(np.linalg.solve(start[n], q[n])) ** 2)) for n in free
        )

    cost = total(p)
    for _ in range(max_iterations):
        h = np.zeros((nvar, nvar))
        g = np.zeros(nvar)
        for (a, b), tab, lam in zip(edges, transforms, information, strict=True):
            r0 = _edge_residual(p[a], p[b], tab)
            blocks = []
            for node, is_a in ((a, True), (b, False)):
                if node == fixed:
                    continue
                jac = np.empty((6, 6))
                for d in range(6):
                    step = np.zeros(6)
                    step[d] = eps
                    plus, minus = p[node] @ _exp(step), p[node] @ _exp(-step)
                    if is_a:
                        rp = _edge_residual(plus, p[b], tab)
                        rm = _edge_residual(minus, p[b], tab)
                    else:
                        rp = _edge_residual(p[a], plus, tab)
                        rm = _edge_residual(p[a], minus, tab)
                    jac[:, d] = (rp - rm) / (2 * eps)
                blocks.append((col[node], jac))
            for ci, ji in blocks:
                g[ci : ci + 6] += ji.T @ lam @ r0
                for cj, jj in blocks:
                    h[ci : ci + 6, cj : cj + 6] += ji.T @ lam @ jj
        for n in free:  # prior terms (Jacobian ~ identity near the start)
            ci = col[n]
            g[ci : ci + 6] += prior * _log(np.linalg.solve(start[n], p[n]))
            h[ci : ci + 6, ci : ci + 6] += prior * np.eye(6)
        diag = np.diag(h).copy()
        floor = 1e-12 * max(float(diag.max()), 1e-300)
        improved = False
        for _ in range(12):
            a_mat = h + mu * np.diag(np.maximum(diag, floor)) + floor * np.eye(nvar)
            delta = -np.linalg.solve(a_mat, g)
            trial = p.copy()
            for n in free:
                trial[n] = p[n] @ _exp(delta[col[n] : col[n] + 6])
            new_cost = total(trial)
            if new_cost <= cost:
                improved = True
                done = cost - new_cost <= 1e-12 * max(cost, 1e-300) or np.abs(delta).max() < 1e-12
                p, cost = trial, new_cost
                mu = max(mu / 3.0, 1e-12)
                break
            mu *= 4.0
        if not improved or done:
            break
    return p


def registered_cloud(
    scans: ScanSet, result: RegistrationResult, *, include_unregistered: bool = False
) -> PointCloud:
    """The registered stations' points in the CRS (float64), with a ``station`` field.

    Only the anchor's component is included unless ``include_unregistered`` (then other
    components are placed with their own, unrelated, poses — for inspection only).
    """
    xyz, st = [], []
    for i, sid in enumerate(scans.station_ids):
        if not (result.stations.registered[i] or include_unregistered):
            continue
        pose = result.stations.pose[i]
        if not np.isfinite(pose).all():
            continue
        xyz.append(apply_transform(pose, scans.clouds[i]) + scans.origin)
        st.append(np.full(len(scans.clouds[i]), sid, dtype=np.int32))
    if not xyz:
        return PointCloud(np.zeros((0, 3)), {"station": np.zeros(0, np.int32)}, crs=scans.crs)
    return PointCloud(np.concatenate(xyz), {"station": np.concatenate(st)}, crs=scans.crs)


def write_report(path: str | Path, result: RegistrationResult) -> Path:
    """Write :meth:`RegistrationResult.to_json` to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result.to_json(), indent=1) + "\n", encoding="utf-8")
    return path


def read_plan(path: str | Path) -> dict[str, Any]:
    """Read a plan.json (via :mod:`planner.plan.planfile` when it exists, else plain JSON)."""
    path = Path(path)
    if not path.is_file():
        raise SiteNotFoundError(f"Plan file {str(path)!r} does not exist. Check the path.")
    try:
        from planner.plan import planfile  # type: ignore[attr-defined]

        reader = getattr(planfile, "read_plan", None)
    except ImportError:
        reader = None
    if reader is not None:
        plan = reader(path)
        if isinstance(plan, dict):
            return plan
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SiteFileError(f"Cannot read plan {str(path)!r}: {exc}.") from None
    if not isinstance(data, dict) or "standpoints" not in data:
        raise SiteFileError(
            f"{str(path)!r} is not a plan (no 'standpoints'); make one with "
            "`python -m planner plan SITE`."
        )
    return data
