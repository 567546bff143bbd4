"""Shortest walks in the continuous free space: a reduced visibility graph (the ``free`` model).

The walkable space ``F`` (:func:`planner.coverage.grid.free_space`: boundary minus buildings and
obstacles grown by ``clearance_m``, minus restricted areas) is a polygon with holes. A shortest
path between two points of a polygonal domain is a polyline whose interior vertices are *reflex*
vertices of the domain (interior angle > 180 degrees: the corners of the grown obstacles, i.e. the
vertices of their clearance arcs, and the re-entrant corners of the boundary), and at each such
vertex both of its segments are *tangent* to the boundary (the vertex's two ring neighbours lie on
one side of the segment's line). So the exact shortest paths in ``F`` are shortest paths in the
graph on the reflex vertices plus the query points whose edges are the mutually visible
(segment inside ``F``), tangent pairs: the *reduced visibility graph*. Dijkstra on it
(:func:`scipy.sparse.csgraph.dijkstra`) gives walking distances that are exact for the polygon
``F`` (whose clearance arcs are 16-segment chords per quarter circle, so a path may come at most
1.2 mm closer than ``clearance_m`` at a corner, plus the :data:`PART_SNAP_M` tolerance).

Why this and not a fine grid with smoothing: old-town free spaces have few vertices (Helsinki
300 m x 300 m at 1 m clearance: 1,776 reflex vertices), a numba pass tests the tangency of all
vertex pairs in milliseconds, and the few survivors are tested for visibility in one vectorised
GEOS call against one prepared polygon; the graph (1,964 edges there) takes 0.12-0.16 s and the
result is exact, where a grid is neither exact nor cheaper (``bench/bench_route.py`` prints the
timings: 0.07-0.4 s for a whole 60-standpoint distance matrix).

Edges only join vertices/points of the same free-space part (parts touching in a single point
are separate, as in reachability). Visibility is tested against ``F`` grown by
:data:`PART_SNAP_M` (mitred), so segments along the boundary and points exactly at the
clearance count as inside.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse as sp
import shapely
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry

from planner.coverage.grid import PART_SNAP_M, part_of

#: Relative tolerance of the tangency test (sine of the angle between segment and neighbour).
TANGENT_TOL = 1e-9


@dataclass(frozen=True, slots=True, eq=False)
class VisibilityGraph:
    """Reduced visibility graph of the free space on its reflex vertices.

    Attributes
    ----------
    xy : ndarray, shape (m, 2)
        Reflex vertices (site CRS, metres).
    prev_xy, next_xy : ndarray, shape (m, 2)
        Their neighbours along the ring (free space on the left going prev -> vertex -> next).
    part : ndarray, shape (m,), int64
        Free-space part of each vertex (index into ``parts``).
    parts : ndarray of Polygon, shape (q,)
        The connected parts of the free space (as :attr:`Candidates.parts`).
    region : shapely geometry
        The free space grown by :data:`PART_SNAP_M`, prepared: visibility is "segment covered
        by ``region``".
    edges : ndarray, shape (e, 2), int64
        Visible tangent vertex pairs ``a < b``.
    length_m : ndarray, shape (e,)
        Edge lengths, metres.
    seconds : float
        Build time, seconds.
    """

    xy: NDArray[np.float64]
    prev_xy: NDArray[np.float64]
    next_xy: NDArray[np.float64]
    part: NDArray[np.int64]
    parts: NDArray[np.object_]
    region: BaseGeometry
    edges: NDArray[np.int64]
    length_m: NDArray[np.float64]
    seconds: float

    def __len__(self) -> int:
        return int(self.xy.shape[0])


def reflex_vertices(
    parts: NDArray[np.object_],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """Reflex vertices of every part: ``(xy, prev_xy, next_xy, part)`` (see VisibilityGraph)."""
    out: list[list[NDArray[np.float64]]] = [[], [], []]
    labels = []
    for k, poly in enumerate(parts):
        poly = shapely.orient_polygons(poly)  # exterior CCW, holes CW: interior on the left
        for ring in [poly.exterior, *poly.interiors]:
            c = np.asarray(ring.coords)[:-1]
            if len(c) < 3:
                continue
            prev, nxt = np.roll(c, 1, axis=0), np.roll(c, -1, axis=0)
            d1, d2 = c - prev, nxt - c
            cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
            scale = np.hypot(*d1.T) * np.hypot(*d2.T)
            right = cross < -TANGENT_TOL * scale  # a right turn: interior angle > 180 degrees
            for lst, arr in zip(out, (c, prev, nxt), strict=True):
                lst.append(arr[right])
            labels.append(np.full(int(right.sum()), k, dtype=np.int64))
    if not labels:
        z = np.zeros((0, 2))
        return z, z, z, np.zeros(0, np.int64)
    xy, prev, nxt = (np.concatenate(lst) for lst in out)
    return xy, prev, nxt, np.concatenate(labels)


def _tangent(
    at: NDArray[np.float64], prev: NDArray[np.float64], nxt: NDArray[np.float64],
    other: NDArray[np.float64],
) -> NDArray[np.bool_]:  # fmt: skip
    """Segment ``at -> other`` is tangent at ``at``: ``prev`` and ``nxt`` (the vertex's ring
    neighbours) are not strictly on opposite sides of its line (all arrays shape (k, 2))."""
    d = other - at
    a, b = prev - at, nxt - at
    sa = d[:, 0] * a[:, 1] - d[:, 1] * a[:, 0]
    sb = d[:, 0] * b[:, 1] - d[:, 1] * b[:, 0]
    dn = np.hypot(*d.T)
    ta = TANGENT_TOL * dn * np.hypot(*a.T)
    tb = TANGENT_TOL * dn * np.hypot(*b.T)
    return ~(((sa > ta) & (sb < -tb)) | ((sa < -ta) & (sb > tb)))


@numba.njit(cache=True)
def _tangent_pairs(
    xy: NDArray[np.float64], prev: NDArray[np.float64], nxt: NDArray[np.float64],
    part: NDArray[np.int64], fill: bool, out: NDArray[np.int64],
) -> int:  # fmt: skip
    """Vertex pairs ``i < j`` of one part whose segment is tangent at both ends (as
    :func:`_tangent`); counts them, and writes them to ``out`` (shape (count, 2)) if ``fill``."""
    m = xy.shape[0]
    k = 0
    for i in range(m):
        for j in range(i + 1, m):
            if part[i] != part[j]:
                continue
            ok = True
            for end in range(2):
                a, b = (i, j) if end == 0 else (j, i)
                dx, dy = xy[b, 0] - xy[a, 0], xy[b, 1] - xy[a, 1]
                px, py = prev[a, 0] - xy[a, 0], prev[a, 1] - xy[a, 1]
                qx, qy = nxt[a, 0] - xy[a, 0], nxt[a, 1] - xy[a, 1]
                sa, sb = dx * py - dy * px, dx * qy - dy * qx
                dn = np.hypot(dx, dy)
                ta = TANGENT_TOL * dn * np.hypot(px, py)
                tb = TANGENT_TOL * dn * np.hypot(qx, qy)
                if (sa > ta and sb < -tb) or (sa < -ta and sb > tb):
                    ok = False
                    break
            if ok:
                if fill:
                    out[k, 0] = i
                    out[k, 1] = j
                k += 1
    return k


def _visible(
    region: BaseGeometry, p: NDArray[np.float64], q: NDArray[np.float64]
) -> NDArray[np.bool_]:
    """Segments ``p[i] -> q[i]`` lie in ``region`` (shape (k,))."""
    if len(p) == 0:
        return np.zeros(0, dtype=bool)
    return np.asarray(
        shapely.covers(region, shapely.linestrings(np.stack([p, q], axis=1))), dtype=bool
    )


def visibility_graph(
    free: BaseGeometry, parts: NDArray[np.object_] | None = None
) -> VisibilityGraph:
    """The reduced visibility graph of a free space (see the module docstring).

    Parameters
    ----------
    free : shapely geometry
        The walkable free space (site CRS, metres).
    parts : ndarray of Polygon, optional
        Its connected parts (:func:`planner.coverage.grid.free_parts`); computed if omitted.
    """
    from planner.coverage.grid import free_parts

    t0 = time.perf_counter()
    parts = free_parts(free) if parts is None else parts
    region = shapely.buffer(free, PART_SNAP_M, join_style="mitre")
    shapely.prepare(region)
    xy, prev, nxt, part = reflex_vertices(parts)
    # tangent at both ends (numba: all O(m^2) pairs, cheap), then visible (GEOS, vectorised)
    count = _tangent_pairs(xy, prev, nxt, part, False, np.zeros((0, 2), np.int64))
    pairs = np.zeros((count, 2), np.int64)
    _tangent_pairs(xy, prev, nxt, part, True, pairs)
    edges = pairs[_visible(region, xy[pairs[:, 0]], xy[pairs[:, 1]])]
    length = np.hypot(*(xy[edges[:, 1]] - xy[edges[:, 0]]).T) if len(edges) else np.zeros(0)
    return VisibilityGraph(
        xy, prev, nxt, part, parts, region, edges, length, time.perf_counter() - t0
    )


def attach_points(
    vg: VisibilityGraph, points_xy: NDArray[np.float64]
) -> tuple[sp.csr_matrix, NDArray[np.float64], NDArray[np.int64], NDArray[np.bool_]]:
    """The visibility graph with points attached (each point joined to every visible vertex of
    its part whose segment is tangent there, and to every visible point of its part).

    Parameters
    ----------
    vg : VisibilityGraph
    points_xy : ndarray, shape (k, 2)
        Points (site CRS, metres); coinciding points share one node.

    Returns
    -------
    graph : scipy.sparse.csr_matrix, shape (N, N)
        Symmetric, edge lengths in metres; nodes ``0..m-1`` are the reflex vertices, then the
        distinct points.
    graph_xy : ndarray, shape (N, 2)
    node : ndarray, shape (k,), int64
        Graph node of each point.
    inside : ndarray, shape (k,), bool
        The point lies in the free space (within :data:`PART_SNAP_M`); a point outside gets a
        node without edges.
    """
    p = np.asarray(points_xy, dtype=float).reshape(-1, 2)
    m = len(vg)
    uniq, inv = np.unique(p, axis=0, return_inverse=True)
    inv = np.asarray(inv).ravel()
    u = len(uniq)
    upart = part_of(vg.parts, uniq)
    inside_u = upart >= 0
    rows, cols, lens = [vg.edges[:, 0]], [vg.edges[:, 1]], [vg.length_m]
    # point -> vertex (tangent at the vertex, same part, visible)
    pi, vi = np.nonzero(upart[:, None] == vg.part[None, :])
    tan = _tangent(vg.xy[vi], vg.prev_xy[vi], vg.next_xy[vi], uniq[pi])
    pi, vi = pi[tan], vi[tan]
    vis = _visible(vg.region, uniq[pi], vg.xy[vi])
    rows.append(m + pi[vis])
    cols.append(vi[vis])
    lens.append(np.hypot(*(uniq[pi[vis]] - vg.xy[vi[vis]]).T))
    # point -> point (same part, visible)
    a, b = np.triu_indices(u, 1)
    same = (upart[a] == upart[b]) & inside_u[a]
    a, b = a[same], b[same]
    vis = _visible(vg.region, uniq[a], uniq[b])
    rows.append(m + a[vis])
    cols.append(m + b[vis])
    lens.append(np.hypot(*(uniq[a[vis]] - uniq[b[vis]]).T))
    r, c, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(lens)
    w = np.maximum(w, 1e-12)  # a stored zero would not be an edge for csgraph
    n = m + u
    g = sp.coo_matrix((np.r_[w, w], (np.r_[r, c], np.r_[c, r])), shape=(n, n)).tocsr()
    graph_xy = np.vstack([vg.xy, uniq]) if m else uniq.copy()
    return g, graph_xy, (m + inv).astype(np.int64), inside_u[inv]
