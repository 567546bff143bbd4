"""What a registration found: per edge, per station, per pair."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.rehearsal.registration.options import STATION_REGISTERED, RegistrationOptions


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
    rotation_eigenvalues : ndarray, shape (E, 3)
        Rotation eigenvalues with the translation free, as shares of points at b's scan range
        (:func:`~planner.rehearsal.registration.se3.rotation_constraint`), ascending.
    weak_rotation_axis_world : ndarray, shape (E, 3)
        The least constrained rotation axis, world frame (unit vector).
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
    rotation_eigenvalues: NDArray[np.float64]
    weak_rotation_axis_world: NDArray[np.float64]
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
    status : tuple of str
        ``registered``, ``weakly constrained``, ``inconsistent`` or ``not registered``
        (:mod:`planner.rehearsal.registration.assess`).
    reason : tuple of str
        Why a station is not ``registered`` (empty when it is).
    registered : ndarray, shape (k,), bool
        In the anchor's component (its points are in the registered cloud) -- *connected*,
        not necessarily trustworthy: see ``status``.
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
    sigma_translation_m, sigma_rotation_deg : ndarray, shape (k,)
        Predicted standard deviation of the pose in its weakest slide / rotation, from the
        network's information (:mod:`~planner.rehearsal.registration.assess`, (1)-(2));
        metres, degrees; 0 for the anchor, NaN off the network.
    weak_translation_world, weak_rotation_axis_world : ndarray, shape (k, 3)
        Their directions (world frame, unit vectors).
    cycle_checked : ndarray, shape (k,), bool
        The station lies on a loop of working edges (its edges were cross-checked).
    model_p50_m, model_p95_m : ndarray, shape (k,)
        Median and 95th percentile of its points' distance to the model (NaN without one).
    """

    station_id: NDArray[np.int64]
    status: tuple[str, ...]
    reason: tuple[str, ...]
    registered: NDArray[np.bool_]
    component: NDArray[np.int64]
    pose: NDArray[np.float64]
    error_m: NDArray[np.float64]
    error_deg: NDArray[np.float64]
    initial_error_m: NDArray[np.float64]
    initial_error_deg: NDArray[np.float64]
    n_points: NDArray[np.int64]
    sigma_translation_m: NDArray[np.float64]
    weak_translation_world: NDArray[np.float64]
    sigma_rotation_deg: NDArray[np.float64]
    weak_rotation_axis_world: NDArray[np.float64]
    cycle_checked: NDArray[np.bool_]
    model_p50_m: NDArray[np.float64]
    model_p95_m: NDArray[np.float64]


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
        """True only when **every** station's status is ``registered`` (the headline)."""
        return all(s == STATION_REGISTERED for s in self.stations.status)

    @property
    def connected(self) -> bool:
        """Every station is in the anchor's network (a weaker claim than :attr:`registrable`)."""
        return bool(self.stations.registered.all())

    @property
    def unregistered_ids(self) -> NDArray[np.int64]:
        """Ids of the stations left out of the registered cloud."""
        return self.stations.station_id[~self.stations.registered]

    def ids_with_status(self, status: str) -> list[int]:
        """Station ids with this status."""
        return [
            int(i) for i, s in zip(self.stations.station_id, self.stations.status) if s == status
        ]

    @property
    def headline(self) -> str:
        """One line: ``registered`` only when every station is; else which and what to do."""
        from planner.rehearsal.registration.report import headline

        return headline(self)

    def station_table(self) -> list[dict[str, Any]]:
        """The per-station table shown by the CLI, ``--json`` and the workbench (one dict per
        station; numbers rounded, NaN/inf as None)."""
        from planner.rehearsal.registration.report import station_rows

        return station_rows(self)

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
            "connected": self.connected,
            "headline": self.headline,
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
                    "rotation_eigenvalues": [num(v, 5) for v in e.rotation_eigenvalues[i]],
                    "weak_rotation_axis_world": [num(v, 3) for v in e.weak_rotation_axis_world[i]],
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
                    **row,
                    "component": int(s.component[i]),
                    "pose": None
                    if not np.isfinite(s.pose[i]).all()
                    else np.round(s.pose[i], 9).tolist(),
                }
                for i, row in enumerate(self.station_table())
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
    rotation_eigenvalues : ndarray, shape (3,)
        Rotation eigenvalues with the translation free, as shares of points at the source's
        RMS radius about its centroid (no scanner position is known), ascending.
    status : str
        ``ok``, ``weak`` or ``failed`` by the same rules as a network edge (R3).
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
    rotation_eigenvalues: NDArray[np.float64]
    status: str
    init: str
    seconds: float
