"""Brute-force reference visibility: a slow test oracle for :mod:`planner.coverage.visibility`.

Dense ray sampling with shapely, for the tests (hypothesis property tests against the exact
kernel) and the benchmark (the speed-up of the exact kernel); the planner never calls it.
Every sample point along a wall is tested on its own: front side, incidence, range, and whether
the straight segment from the viewer hits any building or obstacle (shapely ``intersects``).
Slow (about 10 ms per campus candidate at 1 cm, 200 times the exact kernel) and approximate by
construction (resolution = the sample step) — that is the point: it shares no code with
:mod:`planner.coverage.visibility` except the documented wall tolerance
:data:`~planner.coverage.visibility.WALL_TOL_M`.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from numpy.typing import NDArray

from planner.coverage.visibility import WALL_TOL_M
from planner.params import PlanParameters
from planner.site.model import Site


def sampled_visibility(
    site: Site,
    viewer: NDArray[np.float64],
    params: PlanParameters,
    *,
    step_m: float = 0.005,
) -> list[tuple[int, NDArray[np.float64], NDArray[np.bool_]]]:
    """Per wall: sample positions ``t`` (metres) and whether each is scanned from ``viewer``.

    Parameters
    ----------
    site : Site
    viewer : ndarray, shape (2,)
        Scanner position in the site CRS, metres.
    params : PlanParameters
        Range and incidence limits (``min_range_m``, ``max_range_m``, ``max_incidence_deg``).
    step_m : float
        Sample spacing along each wall, metres; samples sit at ``step_m / 2 + k * step_m``.

    Returns
    -------
    list of (wall, t, scanned)
        One entry per wall of ``site.walls``: its index, the sample positions ``t`` (k,) in
        metres from the wall's start and whether each sample is scanned, (k,) bool.
    """
    blocked = site.blocked()
    shapely.prepare(blocked)
    p = np.asarray(viewer, dtype=float)
    tan_a = math.tan(math.radians(params.max_incidence_deg))
    out = []
    for w in range(len(site.walls)):
        a = site.walls.start[w]
        b = site.walls.end[w]
        n = site.walls.normal[w]
        length = float(np.hypot(*(b - a)))
        d = (b - a) / length
        t = np.arange(step_m / 2, length, step_m)
        q = a + t[:, None] * d
        v = q - p
        dist = np.hypot(v[:, 0], v[:, 1])
        front = (p - a) @ n > 1e-9
        cos_inc = (-v @ n) / np.maximum(dist, 1e-12)  # beam arrives against the normal
        inc_ok = cos_inc >= math.cos(math.atan(tan_a)) - 1e-12
        rng_ok = (dist >= params.min_range_m) & (dist <= params.max_range_m)
        ok = front & inc_ok & rng_ok
        idx = np.flatnonzero(ok)
        if len(idx):
            # stop the ray 2 mm (perpendicular) short of the wall: the wall itself and what
            # touches it within the planner's documented 2 mm wall tolerance are no hit
            back = WALL_TOL_M / np.maximum(cos_inc[idx], 1e-6)
            short = q[idx] - v[idx] / dist[idx, None] * back[:, None]
            rays = shapely.linestrings(np.stack([np.broadcast_to(p, short.shape), short], 1))
            hit = shapely.intersects(blocked, rays)
            ok[idx[hit]] = False
        out.append((w, t, ok))
    return out


def shortest_walks(
    free, points: NDArray[np.float64], *, tol_m: float = 1e-3
) -> NDArray[np.float64]:
    """Shortest-path lengths between all ``points`` (shape (k, 2)) inside the polygon ``free``.

    Full visibility graph: every vertex of every ring is a node (no reflex or tangency pruning)
    and every pair whose segment shapely says lies in ``free`` grown by ``tol_m`` is an edge;
    then Dijkstra. Slow (O(v^2) shapely tests) and shares no code with
    :mod:`planner.route.visgraph`. Returns a (k, k) matrix, metres (``inf``: no path).
    """
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra

    region = shapely.buffer(free, tol_m)
    shapely.prepare(region)
    rings = []
    for poly in shapely.get_parts(free):
        rings += [np.asarray(poly.exterior.coords)[:-1]]
        rings += [np.asarray(r.coords)[:-1] for r in poly.interiors]
    q = np.asarray(points, float).reshape(-1, 2)
    pts = np.vstack([q, *rings])
    i, j = np.triu_indices(len(pts), 1)
    ok = shapely.covers(region, shapely.linestrings(np.stack([pts[i], pts[j]], axis=1)))
    i, j = i[ok], j[ok]
    w = np.maximum(np.hypot(*(pts[i] - pts[j]).T), 1e-12)
    g = sp.coo_matrix((np.r_[w, w], (np.r_[i, j], np.r_[j, i])), shape=(len(pts),) * 2).tocsr()
    return dijkstra(g, indices=np.arange(len(q)))[:, : len(q)]


def shortest_walk(
    free, a: NDArray[np.float64], b: NDArray[np.float64], *, tol_m: float = 1e-3
) -> float:
    """Shortest-path length from ``a`` to ``b`` inside ``free`` (see :func:`shortest_walks`)."""
    return float(shortest_walks(free, np.array([a, b], float), tol_m=tol_m)[0, 1])
