"""(R1)-(R3) Pairwise ICP along the overlap edges and each edge's status.

One :class:`EdgeFit` record per edge replaces the former parallel arrays; :func:`edge_results`
assembles the public, columnar :class:`~planner.rehearsal.registration.results.EdgeResults`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.rehearsal.registration.global_init import (
    _Features,
    _levelled_global_init,
    _levelled_search,
    _station_features,
)
from planner.rehearsal.registration.icp import _icp, _IcpOut, _prepare, _Prepared
from planner.rehearsal.registration.options import (
    EDGE_FAILED,
    EDGE_OK,
    EDGE_WEAK,
    RegistrationOptions,
)
from planner.rehearsal.registration.scans import ScanSet
from planner.rehearsal.registration.se3 import (
    _information,
    constraint_matrix,
    horizontal_spread,
    pose_difference,
    rotation_constraint,
)


def barely_fixed(
    translation_eigenvalues: NDArray[np.float64],
    rotation_eigenvalues: NDArray[np.float64],
    opts: RegistrationOptions,
) -> bool:
    """(R3) The ``weak`` rule of an ICP fit: its smallest translation or rotation eigenvalue
    (ascending arrays, shares of points) is below ``opts.weak_eigenvalue``."""
    return bool(
        translation_eigenvalues[0] < opts.weak_eigenvalue
        or rotation_eigenvalues[0] < opts.weak_eigenvalue
    )


@dataclass(frozen=True, slots=True, eq=False)
class EdgeFit:
    """The pairwise ICP of one edge (station b onto station a) and its constraint analysis.

    Attributes
    ----------
    init : str
        ``"poses"``, ``"features"`` or ``"search"``.
    start, transform : ndarray, shape (4, 4)
        Start and result of the ICP, b -> a.
    fitness, rmse_m : float
        Share of b's points with an inlier match; inlier point-to-plane RMSE, metres.
    n_matches : int
    eigenvalues, weak_direction : ndarray, shape (6,)
        Normalised 6x6 normal matrix: ascending eigenvalues, eigenvector of the smallest.
    translation_eigenvalues : ndarray, shape (3,)
    weak_translation : ndarray, shape (3,)
        Least constrained slide, a's frame (unit).
    rotation_eigenvalues : ndarray, shape (3,)
        Rotation eigenvalues with translation free, as equivalent fractions at b's scan range
        (:func:`~planner.rehearsal.registration.se3.rotation_constraint`), ascending.
    weak_rotation : ndarray, shape (3,)
        Least constrained rotation axis, a's frame (unit).
    horizontal_eigenvalues : ndarray, shape (2,)
    weak_horizontal : ndarray, shape (3,)
    information : ndarray, shape (6, 6)
        Weighted point-to-plane information about a's origin, (rotation, translation).
    weight_sum : float
        Sum of the Cauchy weights of the inliers (``information / weight_sum`` is normalised).
    seconds : float
    """

    init: str
    start: NDArray[np.float64]
    transform: NDArray[np.float64]
    fitness: float
    rmse_m: float
    n_matches: int
    eigenvalues: NDArray[np.float64]
    weak_direction: NDArray[np.float64]
    translation_eigenvalues: NDArray[np.float64]
    weak_translation: NDArray[np.float64]
    rotation_eigenvalues: NDArray[np.float64]
    weak_rotation: NDArray[np.float64]
    horizontal_eigenvalues: NDArray[np.float64]
    weak_horizontal: NDArray[np.float64]
    information: NDArray[np.float64]
    weight_sum: float
    seconds: float

    def failed(self, opts: RegistrationOptions) -> bool:
        """(R3) ICP did not converge to a usable alignment."""
        moved_m, moved_deg = pose_difference(self.start, self.transform)
        return bool(
            self.fitness < opts.min_fitness
            or not self.rmse_m <= opts.max_rmse_m
            or self.n_matches < 6
            or moved_m > opts.max_correction_m
            or moved_deg > opts.max_correction_deg
        )

    def weak(self, opts: RegistrationOptions) -> bool:
        """(R3) A translation **or** a rotation is barely fixed by the shared geometry."""
        return barely_fixed(self.translation_eigenvalues, self.rotation_eigenvalues, opts)

    def status(self, opts: RegistrationOptions) -> str:
        return EDGE_FAILED if self.failed(opts) else EDGE_WEAK if self.weak(opts) else EDGE_OK


def prepare_stations(
    scans: ScanSet, ia: NDArray[np.int64], ib: NDArray[np.int64], opts: RegistrationOptions
) -> tuple[dict[int, _Prepared], dict[int, _Features]]:
    """(R1) Preprocess every station on an edge (its own frame: the scanner at the origin);
    FPFH features for the stations on an edge without both initial poses."""
    import open3d as o3d

    used = np.unique(np.concatenate([ia, ib])) if len(ia) else np.zeros(0, np.int64)
    has_init = scans.has_initial
    prepared: dict[int, _Prepared] = {}
    features: dict[int, _Features] = {}
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        for i in used:
            prepared[int(i)] = _prepare(scans.clouds[i], opts, np.zeros(3))
        for a, b in zip(ia, ib, strict=True):
            if not (has_init[a] and has_init[b]):
                for i in (int(a), int(b)):
                    if i not in features:
                        features[i] = _station_features(scans.clouds[i], opts)
    return prepared, features


def _scan_radius(prep: _Prepared) -> float:
    """RMS distance of a station's finest-level points from its scanner, metres."""
    p = prep.levels[-1].points
    return math.sqrt(max(float(np.mean(np.einsum("ij,ij->i", p, p))), 1e-12)) if len(p) else 1.0


def fit_edge(
    scans: ScanSet,
    a: int,
    b: int,
    prepared: dict[int, _Prepared],
    features: dict[int, _Features],
    opts: RegistrationOptions,
) -> EdgeFit:
    """(R2) ICP of station b onto station a (indices), from the initial poses or (G)."""
    t0 = time.perf_counter()
    if scans.has_initial[a] and scans.has_initial[b]:
        start = np.linalg.solve(scans.initial_poses[a], scans.initial_poses[b])
        init = "poses"
    else:
        # (G) candidates: FPFH + RANSAC and the exhaustive levelled search; keep the one whose
        # coarsest-level ICP ends with the highest fitness.
        cands = [("features", _levelled_global_init(features[b], features[a], opts))]
        cands += [("search", t_) for t_ in _levelled_search(prepared[b], prepared[a], opts)]
        scored = [
            (_icp(prepared[b], prepared[a], c_, opts, signed=True, n_levels=1).fitness, i_)
            for i_, (_, c_) in enumerate(cands)
        ]
        init, start = cands[max(scored)[1]]
    out: _IcpOut = _icp(prepared[b], prepared[a], start, opts, signed=True)
    w, v, wt, vt = constraint_matrix(out.points, out.normals)
    wr, vr = rotation_constraint(out.points, out.normals, _scan_radius(prepared[b]))
    wh, vh = horizontal_spread(out.normals)
    return EdgeFit(
        init=init,
        start=start,
        transform=out.transform,
        fitness=out.fitness,
        rmse_m=out.rmse,
        n_matches=len(out.points),
        eigenvalues=w,
        weak_direction=v[:, 0],
        translation_eigenvalues=wt,
        weak_translation=vt[:, 0],
        rotation_eigenvalues=wr,
        weak_rotation=vr,
        horizontal_eigenvalues=wh,
        weak_horizontal=vh,
        information=_information(out.points, out.normals, out.weights),
        weight_sum=float(out.weights.sum()),
        seconds=time.perf_counter() - t0,
    )


def fit_edges(
    scans: ScanSet, ia: NDArray[np.int64], ib: NDArray[np.int64], opts: RegistrationOptions
) -> list[EdgeFit]:
    """(R1)-(R2) for every edge ``(ia[j], ib[j])`` (station indices)."""
    import open3d as o3d

    prepared, features = prepare_stations(scans, ia, ib, opts)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        return [
            fit_edge(scans, int(a), int(b), prepared, features, opts)
            for a, b in zip(ia, ib, strict=True)
        ]
