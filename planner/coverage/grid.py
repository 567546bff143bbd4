"""Candidate standpoint grid, walkable free space, reachability and the octilinear grid graph.

Candidates are the grid points ``(i*g, j*g)`` (``g = grid_step_m``, integers ``i, j``, in the
site CRS) inside the boundary, at least ``clearance_m`` from every building and obstacle (a
*closed* constraint: a point exactly ``clearance_m`` away is a candidate, up to
:data:`CLEARANCE_TOL_M`, so 1 mm footprint snapping cannot drop a row of points lying exactly at
the clearance) and outside restricted areas.

**Reachability is decided on the continuous walkable space**, never on the grid: the free space
``F = boundary - buffer(buildings + obstacles, clearance_m) - restricted`` is a (multi)polygon and
its connected parts (polygons of positive area; parts touching in a single point or joined by a
zero-width line are separate, so a street exactly ``2 * clearance_m`` wide is not walkable) are
the areas the robot can walk in. A candidate belongs to the part within :data:`PART_SNAP_M` of it;
the *reachable* part is the one holding ``start_xy`` (else the part with the most candidates),
and a candidate is reachable iff it lies in that part. A 2.6 m street with 1 m clearance is thus
walkable whether or not grid points line up along it.

The octilinear walking graph (8-neighbour moves whose straight segment stays in ``F``, the
paper's ``G_d``) is still built: it is the ``grid`` walk model of :mod:`planner.route.walking`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import shapely
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry

from planner.errors import ParameterError, SiteGeometryError, TooManyCandidatesError
from planner.params import MAX_CANDIDATES, PlanParameters
from planner.site.model import Site

#: Segments of the circle used when growing obstacles by the clearance.
BUFFER_QUAD_SEGS = 16
#: Tolerance of the closed clearance constraint, metres: a point at distance
#: ``>= clearance_m - CLEARANCE_TOL_M`` from every building/obstacle keeps clearance.
CLEARANCE_TOL_M = 1e-6
#: A candidate belongs to a free-space part within this distance of it, metres. The polygon
#: ``F`` differs from the exact offset set by the buffer's circle chords (inside, <= 1.2 mm at
#: 1 m clearance) and GEOS's input simplification (measured <= 0.4 mm on Munich's old town).
PART_SNAP_M = 1e-3
#: Octilinear neighbour offsets (di, dj); the other four are their reverses.
_OFFSETS = np.array([[1, 0], [0, 1], [1, 1], [1, -1]])

#: Grid points (or walking moves) turned into shapely geometries at once while building the
#: grid: bounds the transient memory of a district's grid (~0.3 kB per geometry).
CHUNK_POINTS = 100_000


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
        Free-space part (index into :attr:`parts`) each candidate lies in; ``-1`` for a
        candidate in no part of positive area (e.g. on the centre line of a street exactly
        ``2 * clearance_m`` wide).
    reachable : ndarray, shape (n,), bool
        Candidate lies in the free-space part the robot walks in (:attr:`main_part`).
    free : shapely geometry
        Free space: boundary minus grown obstacles minus restricted areas (prepared).
    parts : ndarray of shapely Polygon, shape (q,)
        Connected parts of :attr:`free`, largest area first.
    main_part : int
        Index of the reachable part in :attr:`parts` (``-1`` if there is none).
    walk_model : str
        Default walk model of the route (``"free"`` or ``"grid"``, see
        :mod:`planner.route.walking`).
    """

    xy: NDArray[np.float64]
    ij: NDArray[np.int64]
    grid_step_m: float
    edges: NDArray[np.int64]
    edge_length_m: NDArray[np.float64]
    component: NDArray[np.int64]
    reachable: NDArray[np.bool_]
    free: BaseGeometry
    parts: NDArray[np.object_] = field(default_factory=lambda: np.zeros(0, dtype=object))
    main_part: int = -1
    walk_model: str = "free"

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


def free_parts(free: BaseGeometry) -> NDArray[np.object_]:
    """Connected parts of the free space (polygons of positive area), largest area first."""
    parts = np.asarray(shapely.get_parts(free), dtype=object)
    parts = parts[shapely.area(parts) > 0] if len(parts) else parts
    return parts[np.argsort(-shapely.area(parts), kind="stable")] if len(parts) else parts


def keeps_clearance(site: Site, xy: NDArray[np.float64], clearance_m: float) -> NDArray[np.bool_]:
    """Points (shape (k, 2), site CRS) that may be standpoints, shape (k,): strictly inside the
    boundary, not in or on a restricted area, not inside a building/obstacle and at distance
    ``>= clearance_m - CLEARANCE_TOL_M`` from every one (the closed clearance constraint).

    The distance test runs against every ring edge of the buildings and obstacles (an STRtree
    of segments: small envelopes, so each point meets only the few edges near it)."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    pts: NDArray[np.object_] = np.asarray(shapely.points(xy), dtype=object)
    shapely.prepare(site.boundary)
    # strictly inside, as before: not on its line
    ok = np.asarray(shapely.contains(site.boundary, pts), dtype=bool)
    if len(site.restricted):
        ok &= ~shapely.intersects(shapely.union_all(site.restricted), pts)
    blocked = site.blocked()
    if blocked.is_empty:
        return ok
    ok[ok] = ~shapely.intersects_xy(blocked, xy[ok, 0], xy[ok, 1])
    rings = shapely.get_rings(shapely.get_parts(blocked))
    coords, ring_of = shapely.get_coordinates(rings, return_index=True)
    same = ring_of[1:] == ring_of[:-1]
    edges: NDArray[np.object_] = np.asarray(
        shapely.linestrings(np.stack([coords[:-1][same], coords[1:][same]], axis=1)), dtype=object
    )
    if clearance_m > CLEARANCE_TOL_M and len(edges):
        idx = np.flatnonzero(ok)
        hit = shapely.STRtree(edges).query(
            pts[idx], predicate="dwithin", distance=clearance_m - CLEARANCE_TOL_M
        )
        ok[idx[hit[0]]] = False
    return ok


def part_of(
    parts: NDArray[np.object_], xy: NDArray[np.float64], *, main: int = -1
) -> NDArray[np.int64]:
    """Free-space part of each point (shape (k, 2)): index into ``parts`` of the part holding
    it, else of a part within :data:`PART_SNAP_M` (``main`` if that one is among them, else the
    lowest); ``-1`` if none."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    out = np.full(len(xy), -1, dtype=np.int64)
    if len(parts) == 0 or len(xy) == 0:
        return out
    for k, part in enumerate(parts):  # interiors: prepared point-in-polygon, fast
        todo = np.flatnonzero(out < 0)
        shapely.prepare(part)
        out[todo[shapely.contains_xy(part, xy[todo, 0], xy[todo, 1])]] = k
    rest = np.flatnonzero(out < 0)  # on or just outside a part's boundary
    if len(rest) == 0:
        return out
    tree = shapely.STRtree(parts)
    pt_i, part_i = tree.query(shapely.points(xy[rest]), predicate="dwithin", distance=PART_SNAP_M)
    if len(pt_i) == 0:
        return out
    rank = np.where(part_i == main, -1, part_i)  # the main part wins ties
    order = np.lexsort((rank, pt_i))
    pt_i, part_i = pt_i[order], part_i[order]
    first = np.r_[True, pt_i[1:] != pt_i[:-1]]
    out[rest[pt_i[first]]] = part_i[first]
    return out


def build_candidates(
    site: Site,
    params: PlanParameters,
    *,
    start_xy: NDArray[np.float64] | None = None,
    force: bool = False,
) -> Candidates:
    """Build the candidate grid, its reachability on the free space and the grid graph.

    Parameters
    ----------
    site : Site
    params : PlanParameters
        Uses ``grid_step_m``, ``clearance_m`` and ``walk_model``.
    start_xy : ndarray, shape (2,), optional
        Where the robot starts (site CRS): the reachable part is the free-space part holding it
        (or the part nearest to it). Default: the part with the most candidates.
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
    i = np.arange(math.ceil((minx - PART_SNAP_M) / g), math.floor((maxx + PART_SNAP_M) / g) + 1)
    j = np.arange(math.ceil((miny - PART_SNAP_M) / g), math.floor((maxy + PART_SNAP_M) / g) + 1)
    ii, jj = np.meshgrid(i.astype(np.int64), j.astype(np.int64), indexing="ij")
    ij = np.stack([ii.ravel(), jj.ravel()], axis=1)
    xy = ij.astype(float) * g
    # Prefilter: points surely too close. The margin exceeds GEOS's buffer input simplification
    # (up to 1 % of the distance) and the circle chords, so no point at the clearance is lost.
    inner_m = 0.97 * params.clearance_m - 2 * PART_SNAP_M
    if inner_m > 0:
        inner = shapely.buffer(site.blocked(), inner_m, quad_segs=BUFFER_QUAD_SEGS)
        shapely.prepare(inner)
        keep = ~shapely.contains_xy(inner, xy[:, 0], xy[:, 1])
        ij, xy = ij[keep], xy[keep]
    # in chunks: the test makes a shapely point per grid point (~0.3 kB each), so a district's
    # million points at once would cost far more than the arrays they are tested for
    ok = np.concatenate(
        [
            keeps_clearance(site, xy[k : k + CHUNK_POINTS], params.clearance_m)
            for k in range(0, len(xy), CHUNK_POINTS)
        ]
        or [np.zeros(0, bool)]
    )
    ij, xy = ij[ok], xy[ok]
    if len(xy) == 0:
        raise SiteGeometryError(
            f"No grid point (step {g} m) lies in the free space; use a smaller grid_step_m or "
            "clearance_m."
        )
    parts = free_parts(free)
    comp = part_of(parts, xy)
    main = _main_part(parts, comp, start_xy)
    if main >= 0:  # a point on the boundary of the main part and another part: main
        other = np.flatnonzero(comp != main)
        near = shapely.dwithin(parts[main], shapely.points(xy[other]), PART_SNAP_M)
        comp[other[near]] = main
    edges, lengths = _walking_edges(ij, xy, g, free)
    return Candidates(
        xy, ij, g, edges, lengths, comp, (comp == main) & (main >= 0), free,
        parts=parts, main_part=main, walk_model=params.walk_model,
    )  # fmt: skip


def _main_part(
    parts: NDArray[np.object_], comp: NDArray[np.int64], start_xy: NDArray[np.float64] | None
) -> int:
    """The part the robot walks in: the one holding (or nearest to) ``start_xy``, else the one
    with the most candidates (ties: the larger area)."""
    if len(parts) == 0:
        return -1
    if start_xy is not None:
        start = shapely.points(np.asarray(start_xy, dtype=float).reshape(2))
        return int(np.argmin(shapely.distance(parts, start)))
    counts = np.bincount(comp[comp >= 0], minlength=len(parts))
    return int(np.argmax(counts)) if counts.sum() else 0


def _walking_edges(
    ij: NDArray[np.int64], xy: NDArray[np.float64], g: float, free: BaseGeometry
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """8-neighbour moves whose straight segment is covered by the free space (grown by
    :data:`PART_SNAP_M`, so points exactly at the clearance are joined too)."""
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
    grown = shapely.buffer(free, PART_SNAP_M, join_style="mitre")
    shapely.prepare(grown)
    ok = np.zeros(len(a), bool)
    for k in range(0, len(a), CHUNK_POINTS):  # in chunks: one shapely segment per move
        s = slice(k, k + CHUNK_POINTS)
        ok[s] = shapely.covers(grown, shapely.linestrings(np.stack([xy[a[s]], xy[b[s]]], axis=1)))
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
