"""Candidate standpoint grid, octilinear walking graph and reachability.

Candidates are the grid points ``(i*g, j*g)`` (``g = grid_step_m``, integers ``i, j``, in the
site CRS) inside the boundary and outside buildings and obstacles grown by ``clearance_m`` and
outside restricted areas. The walking graph joins 8-neighbours whose straight move stays in
that free space. Only the component the robot walks in is *reachable* (by default the one with
the most candidates).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import shapely
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components
from shapely.geometry.base import BaseGeometry

from planner.errors import ParameterError, SiteGeometryError, TooManyCandidatesError
from planner.params import MAX_CANDIDATES, PlanParameters
from planner.site.model import Site

#: Segments of the circle used when growing obstacles by the clearance.
BUFFER_QUAD_SEGS = 16
#: Octilinear neighbour offsets (di, dj); the other four are their reverses.
_OFFSETS = np.array([[1, 0], [0, 1], [1, 1], [1, -1]])


@dataclass(frozen=True, slots=True, eq=False)
class Candidates:
    """Candidate standpoints and the walking graph on them.

    Attributes
    ----------
    xy : ndarray, shape (n, 2)
        Candidate coordinates in the site CRS, metres.
    ij : ndarray, shape (n, 2), int64
        Grid indices: ``xy = ij * grid_step_m``.
    grid_step_m : float
        Grid spacing, metres.
    edges : ndarray, shape (e, 2), int64
        Walking-graph edges (candidate index pairs, ``a < b``), 8-neighbour moves.
    edge_length_m : ndarray, shape (e,)
        Length of each move, metres (``g`` or ``g*sqrt(2)``).
    component : ndarray, shape (n,), int64
        Connected component of each candidate in the walking graph.
    reachable : ndarray, shape (n,), bool
        Candidate lies in the component the robot walks in.
    free : shapely geometry
        Free space: boundary minus grown obstacles minus restricted areas.
    """

    xy: NDArray[np.float64]
    ij: NDArray[np.int64]
    grid_step_m: float
    edges: NDArray[np.int64]
    edge_length_m: NDArray[np.float64]
    component: NDArray[np.int64]
    reachable: NDArray[np.bool_]
    free: BaseGeometry

    def __len__(self) -> int:
        return int(self.xy.shape[0])

    def adjacency(self) -> sp.csr_matrix:
        """Symmetric sparse adjacency (n x n) with move lengths in metres."""
        n = len(self)
        a, b = self.edges.T
        m = sp.coo_matrix((self.edge_length_m, (a, b)), shape=(n, n))
        return (m + m.T).tocsr()


def free_space(site: Site, clearance_m: float) -> BaseGeometry:
    """Boundary minus buildings/obstacles grown by ``clearance_m`` minus restricted areas."""
    blocked = site.blocked()
    if clearance_m > 0:
        blocked = shapely.buffer(blocked, clearance_m, quad_segs=BUFFER_QUAD_SEGS)
    free = shapely.difference(site.boundary, blocked)
    if len(site.restricted):
        free = shapely.difference(free, shapely.union_all(site.restricted))
    shapely.prepare(free)
    return free


def estimate_candidate_count(site: Site, params: PlanParameters) -> int:
    """Approximate number of candidates (free area / g^2), without building the grid."""
    area = site.boundary.area - site.boundary.intersection(site.blocked()).area
    return int(math.ceil(area / params.grid_step_m**2))


def build_candidates(
    site: Site,
    params: PlanParameters,
    *,
    start_xy: NDArray[np.float64] | None = None,
    force: bool = False,
) -> Candidates:
    """Build the candidate grid and its walking graph.

    Parameters
    ----------
    site : Site
    params : PlanParameters
        Uses ``grid_step_m`` and ``clearance_m``.
    start_xy : ndarray, shape (2,), optional
        Where the robot starts (site CRS): the reachable component is the one nearest to it.
        Default: the component with the most candidates.
    force : bool
        Build even when more than :data:`~planner.params.MAX_CANDIDATES` candidates result.

    Raises
    ------
    TooManyCandidatesError
        The grid would exceed the limit and ``force`` is false.
    SiteGeometryError
        No candidate lies in free space.
    """
    g = params.grid_step_m
    estimate = estimate_candidate_count(site, params)
    if estimate > MAX_CANDIDATES and not force:
        raise TooManyCandidatesError(
            f"grid_step_m = {g} m would make about {estimate:,} candidates on this site "
            f"(limit {MAX_CANDIDATES:,}). Use a larger grid step (e.g. "
            f"{g * math.sqrt(estimate / MAX_CANDIDATES):.2f} m), a smaller boundary, or force it."
        )
    free = free_space(site, params.clearance_m)
    if free.is_empty:
        raise SiteGeometryError(
            "There is no free space for standpoints: the boundary lies entirely within "
            f"clearance_m = {params.clearance_m} m of buildings/obstacles or in restricted areas."
        )
    minx, miny, maxx, maxy = free.bounds
    i = np.arange(math.ceil(minx / g), math.floor(maxx / g) + 1, dtype=np.int64)
    j = np.arange(math.ceil(miny / g), math.floor(maxy / g) + 1, dtype=np.int64)
    ii, jj = np.meshgrid(i, j, indexing="ij")
    ij = np.stack([ii.ravel(), jj.ravel()], axis=1)
    xy = ij.astype(float) * g
    inside = shapely.contains_xy(free, xy[:, 0], xy[:, 1])
    ij, xy = ij[inside], xy[inside]
    if len(xy) == 0:
        raise SiteGeometryError(
            f"No grid point (step {g} m) lies in the free space; use a smaller grid_step_m or "
            "clearance_m."
        )
    edges, lengths = _walking_edges(ij, xy, g, free)
    n = len(xy)
    ncomp, label = connected_components(
        sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n)),
        directed=False,
    )
    comp = label.astype(np.int64)
    if start_xy is not None:
        start = np.asarray(start_xy, dtype=float).reshape(2)
        main = comp[int(np.argmin(np.hypot(*(xy - start).T)))]
    else:
        main = int(np.argmax(np.bincount(comp, minlength=ncomp)))
    return Candidates(xy, ij, g, edges, lengths, comp, comp == main, free)


def _walking_edges(
    ij: NDArray[np.int64], xy: NDArray[np.float64], g: float, free: BaseGeometry
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """8-neighbour moves whose straight segment is covered by the free space."""
    if len(ij) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    lo = ij.min(axis=0)
    span = ij.max(axis=0) - lo + 3
    key = (ij[:, 0] - lo[0] + 1) * span[1] + (ij[:, 1] - lo[1] + 1)
    order = np.argsort(key)
    skey = key[order]
    a_all, b_all = [], []
    for di, dj in _OFFSETS:
        nkey = key + di * span[1] + dj
        pos = np.searchsorted(skey, nkey)
        pos = np.minimum(pos, len(skey) - 1)
        hit = skey[pos] == nkey
        a_all.append(np.flatnonzero(hit))
        b_all.append(order[pos[hit]])
    a = np.concatenate(a_all)
    b = np.concatenate(b_all)
    if len(a) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    segs = shapely.linestrings(np.stack([xy[a], xy[b]], axis=1))
    ok = shapely.covers(free, segs)
    a, b = a[ok], b[ok]
    e = np.sort(np.stack([a, b], axis=1), axis=1).astype(np.int64)
    length = np.hypot(*(xy[e[:, 1]] - xy[e[:, 0]]).T)
    return e, length


def check_grid_step(params: PlanParameters) -> None:
    """Reject a grid step that cannot work with the clearance (kept for the public boundary)."""
    if params.grid_step_m > params.max_range_m:
        raise ParameterError(
            f"grid_step_m ({params.grid_step_m} m) is larger than max_range_m "
            f"({params.max_range_m} m): no two standpoints could share a wall."
        )
