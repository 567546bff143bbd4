"""(R3)-(R4') The network: components of the working edges, pose graphs, loop consistency."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.errors import ParameterError
from planner.rehearsal.registration.edges import EdgeFit
from planner.rehearsal.registration.options import RegistrationOptions
from planner.rehearsal.registration.posegraph import _components, _optimise_component
from planner.rehearsal.registration.scans import ScanSet
from planner.rehearsal.registration.se3 import _edge_residual


@dataclass(frozen=True, slots=True, eq=False)
class Network:
    """The solved network.

    Attributes
    ----------
    component : ndarray, shape (k,), int64
        Component of the edges kept in the graph (0 = the anchor's).
    anchor : int
        Index of the anchor station.
    poses : ndarray, shape (k, 4, 4)
        Optimised station -> world poses (NaN for a station without any edge outside the
        anchor's component).
    graph_residual_m : ndarray, shape (E,)
        RMS point-to-plane motion by which the optimised poses contradict each edge, metres.
    in_graph : ndarray, shape (E,), bool
        Edge kept in the final pose graph (not failed, not inconsistent).
    inconsistent : ndarray, shape (E,), bool
        Edge dropped by (R4').
    """

    component: NDArray[np.int64]
    anchor: int
    poses: NDArray[np.float64]
    graph_residual_m: NDArray[np.float64]
    in_graph: NDArray[np.bool_]
    inconsistent: NDArray[np.bool_]


def anchor_pose_of(
    scans: ScanSet, anchor: int, anchor_pose: NDArray[np.float64] | str
) -> NDArray[np.float64]:
    """Where the anchor station is placed in the world (see ``register_scans``)."""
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


def _residual_m(pa: NDArray[np.float64], pb: NDArray[np.float64], fit: EdgeFit) -> float:
    r = _edge_residual(pa, pb, fit.transform)
    return math.sqrt(max(float(r @ fit.information @ r), 0.0) / max(fit.weight_sum, 1e-12))


def _solve_once(
    scans: ScanSet,
    ia: NDArray[np.int64],
    ib: NDArray[np.int64],
    fits: list[EdgeFit],
    good: NDArray[np.bool_],
    anchor_id: int | None,
    anchor_pose: NDArray[np.float64] | str,
    opts: RegistrationOptions | None = None,
) -> tuple[NDArray[np.int64], int, NDArray[np.float64], NDArray[np.float64]]:
    """(R4) Components of the ``good`` edges and a pose graph per component."""
    o = opts or RegistrationOptions()
    k = len(scans.station_ids)
    comp, anchor = _components(scans.station_ids, ia[good], ib[good], anchor_id)
    p0 = anchor_pose_of(scans, anchor, anchor_pose)
    poses = np.full((k, 4, 4), np.nan)
    residual = np.full(len(fits), np.nan)
    for c in range(int(comp.max()) + 1):
        members = np.flatnonzero(comp == c)
        root = anchor if c == 0 else int(members[np.argmin(scans.station_ids[members])])
        has_init = scans.has_initial[root]
        root_pose = p0 if c == 0 else (scans.initial_poses[root] if has_init else np.eye(4))
        if len(members) == 1:
            if c == 0:
                poses[root] = root_pose
            continue
        sel = np.flatnonzero(good & (comp[ia] == c))
        solved, _ = _optimise_component(
            members,
            root,
            root_pose,
            ia[sel],
            ib[sel],
            np.stack([fits[j].transform for j in sel]),
            np.array([fits[j].fitness for j in sel]),
            [fits[j].information for j in sel],
            backend=o.pose_graph,
            prune_distance_m=o.max_graph_residual_m,
        )  # an edge open3d's line process pruned is left to (R4') below
        for i, p in solved.items():
            poses[i] = p
        for j in sel:
            residual[j] = _residual_m(poses[ia[j]], poses[ib[j]], fits[j])
    return comp, anchor, poses, residual


def solve_network(
    scans: ScanSet,
    ia: NDArray[np.int64],
    ib: NDArray[np.int64],
    fits: list[EdgeFit],
    *,
    anchor_id: int | None,
    anchor_pose: NDArray[np.float64] | str,
    opts: RegistrationOptions,
) -> Network:
    """(R3)-(R4'): drop failed edges, solve, drop the worst edge the loops contradict, repeat."""
    good = np.array([not f.failed(opts) for f in fits], dtype=bool)
    inconsistent = np.zeros(len(fits), dtype=bool)
    while True:
        comp, anchor, poses, residual = _solve_once(
            scans, ia, ib, fits, good, anchor_id, anchor_pose, opts
        )
        over = good & (residual > opts.max_graph_residual_m)
        if not over.any():
            break
        worst = int(np.argmax(np.where(over, residual, -np.inf)))
        good[worst] = False
        inconsistent[worst] = True
    for j in np.flatnonzero(inconsistent):  # how far the final network contradicts them
        if comp[ia[j]] == comp[ib[j]] and np.isfinite(poses[ia[j]]).all():
            residual[j] = _residual_m(poses[ia[j]], poses[ib[j]], fits[j])
    return Network(comp, anchor, poses, residual, good, inconsistent)
