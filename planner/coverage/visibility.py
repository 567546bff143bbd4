"""Exact scanned intervals on straight walls, with occlusion, range annulus and incidence limit.

For a viewer ``p`` and a wall edge ``w`` (start ``a``, unit direction ``d``, outward normal
``n``, length ``L``) let ``h = (p - a) . n`` be the perpendicular distance (``p`` must be on the
outer side, ``h > 0``) and ``t_perp = (p - a) . d`` the foot of the perpendicular. The point at
arc length ``t`` is scanned iff

1. ``0 <= t <= L``;
2. incidence: ``|t - t_perp| <= h tan(alpha_max)`` (angle between beam and normal <= alpha_max);
3. range: ``d_min^2 <= h^2 + (t - t_perp)^2 <= d_max^2`` (an interval, or two when ``h < d_min``);
4. no occluder edge crosses the open segment ``p -> w(t)``.

(4) is evaluated exactly per occluder: in local coordinates with ``p`` at the origin, ``x``
along ``d`` and ``y`` towards the wall (the wall line is ``y = h``), the part of an occluder with
``0 < y < h`` hides exactly its central projection from ``p`` onto the wall line,
``x' = x h / y``. That part is a sub-segment (clip to the strip), and central projection maps it
monotonically, so its shadow is the interval between the projections of the clipped end points.
The scanned set is the allowed interval(s) of (1)-(3) minus the union of the shadows: interval
arithmetic, no ray sampling. Endpoints are rounded to :data:`T_RESOLUTION_M`.

Occluder parts within :data:`WALL_TOL_M` of the wall line count as the wall's own surface.

The kernel is compiled with numba and runs in parallel over viewers; only occluders and walls
within ``max_range_m`` of a viewer are considered (found with a shapely STRtree).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import shapely
from numpy.typing import NDArray

from planner.params import PlanParameters
from planner.site.model import Site
from planner.site.walls import Segments, Walls

#: Interval end points are rounded to this resolution (metres) so that end points that agree
#: geometrically agree numerically; intervals shorter than it are dropped.
T_RESOLUTION_M = 1e-6
_EPS = 1e-9
#: Occluder parts less than this (metres) in front of a wall's line count as that wall's own
#: surface, not as occluders: footprints are snapped to 1 mm, so a touching building or
#: obstacle can sit a fraction of a millimetre in front of the wall it touches.
WALL_TOL_M = 2e-3


@dataclass(frozen=True, slots=True, eq=False)
class Visibility:
    """Scanned wall intervals of a set of viewers, sorted by viewer, wall, ``t0``.

    Attributes
    ----------
    viewer : ndarray, shape (m,), int64
        Index of the viewer (row of the points given) of each interval.
    wall : ndarray, shape (m,), int64
        Wall edge index into ``site.walls``.
    t0, t1 : ndarray, shape (m,)
        Interval ``[t0, t1]`` in metres of arc length from the wall's start, ``t0 < t1``.
    ptr : ndarray, shape (n_viewers + 1,), int64
        Intervals of viewer ``i`` are ``ptr[i]:ptr[i+1]``.
    """

    viewer: NDArray[np.int64]
    wall: NDArray[np.int64]
    t0: NDArray[np.float64]
    t1: NDArray[np.float64]
    ptr: NDArray[np.int64]

    @property
    def n_viewers(self) -> int:
        return int(len(self.ptr) - 1)

    @property
    def length(self) -> NDArray[np.float64]:
        """Interval lengths, shape (m,), metres."""
        return self.t1 - self.t0

    def of(self, i: int) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
        """``(wall, t0, t1)`` of viewer ``i``."""
        s = slice(self.ptr[i], self.ptr[i + 1])
        return self.wall[s], self.t0[s], self.t1[s]

    def scanned_length(self, walls: Walls | None = None) -> NDArray[np.float64]:
        """Total scanned length per viewer, metres; target walls only when ``walls`` is given."""
        lengths = self.length
        if walls is not None:
            lengths = np.where(walls.target[self.wall], lengths, 0.0)
        return np.bincount(self.viewer, weights=lengths, minlength=self.n_viewers).astype(float)

    def subset(self, viewers: NDArray[np.int64]) -> Visibility:
        """The intervals of some viewers, renumbered ``0..len(viewers)-1`` in the given order."""
        viewers = np.asarray(viewers, dtype=np.int64)
        counts = self.ptr[viewers + 1] - self.ptr[viewers]
        idx = (
            np.concatenate([np.arange(self.ptr[v], self.ptr[v + 1]) for v in viewers])
            if len(viewers)
            else np.zeros(0, np.int64)
        )
        ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        return Visibility(
            np.repeat(np.arange(len(viewers), dtype=np.int64), counts),
            self.wall[idx],
            self.t0[idx],
            self.t1[idx],
            ptr,
        )


def _neighbours(
    points: NDArray[np.float64], segs: Segments, radius: float
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """CSR (ptr, idx) of segments within ``radius`` of each point."""
    n = len(points)
    if len(segs) == 0 or n == 0:
        return np.zeros(n + 1, np.int64), np.zeros(0, np.int64)
    tree = shapely.STRtree(segs.lines())
    pi, si = tree.query(shapely.points(points), predicate="dwithin", distance=radius)
    order = np.lexsort((si, pi))
    pi, si = pi[order], si[order]
    ptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(pi, minlength=n), out=ptr[1:])
    return ptr, si.astype(np.int64)


@numba.njit(cache=True, fastmath=False, nogil=True)
def _allowed(
    h: float,
    tp: float,
    length: float,
    dmin: float,
    dmax: float,
    tan_a: float,
    base0: NDArray[np.float64],
    base1: NDArray[np.float64],
) -> tuple[int, float, float]:
    """Conditions (1)-(3) on one wall: up to two intervals written to ``base0/base1``.

    Returns their number (0, 1 or 2) and the hull ``[lo, hi]`` of (1) and (2) with the outer
    range limit (shadows outside it are skipped).
    """
    half = min(h * tan_a, np.sqrt(max(dmax * dmax - h * h, 0.0)))
    lo = max(tp - half, 0.0)
    hi = min(tp + half, length)
    if hi - lo <= T_RESOLUTION_M:
        return 0, lo, hi
    if h >= dmin:
        base0[0] = lo
        base1[0] = hi
        return 1, lo, hi
    nb = 0
    hole = np.sqrt(dmin * dmin - h * h)  # (3) the inner range limit cuts a hole around tp
    if tp - hole > lo:
        base0[nb] = lo
        base1[nb] = min(tp - hole, hi)
        nb += 1
    if tp + hole < hi:
        base0[nb] = max(tp + hole, lo)
        base1[nb] = hi
        nb += 1
    return nb, lo, hi


@numba.njit(cache=True, fastmath=False, nogil=True)
def _shadow(
    x1: float, y1: float, x2: float, y2: float, h: float, tp: float
) -> tuple[bool, float, float]:
    """(4) The shadow of one occluder edge on the wall line, in wall parameter ``t``.

    ``(x1, y1)``, ``(x2, y2)``: the edge's ends in local coordinates (viewer at the origin, x
    along the wall, y towards it; the wall line is ``y = h``). The part inside the strip
    ``_EPS <= y <= h - WALL_TOL_M`` is projected centrally onto the wall line. Returns
    ``(casts, s0, s1)``; ``casts`` is False when no part of the edge lies in the strip.
    """
    ytop = h - WALL_TOL_M
    if (y1 <= _EPS and y2 <= _EPS) or (y1 >= ytop and y2 >= ytop):
        return False, 0.0, 0.0
    if y1 > y2:
        x1, y1, x2, y2 = x2, y2, x1, y1
    if y1 < _EPS:  # clip to the strip
        s = (_EPS - y1) / (y2 - y1)
        x1 = x1 + s * (x2 - x1)
        y1 = _EPS
    if y2 > ytop:
        s = (ytop - y1) / (y2 - y1)
        x2 = x1 + s * (x2 - x1)
        y2 = ytop
    X1 = x1 * h / y1 + tp
    X2 = x2 * h / y2 + tp
    return True, min(X1, X2), max(X1, X2)


@numba.njit(cache=True, fastmath=False, nogil=True)
def _sort_by_start(sh0: NDArray[np.float64], sh1: NDArray[np.float64], ns: int) -> None:
    """Sort the first ``ns`` intervals by start, in place (insertion sort: ``ns`` is small)."""
    for i in range(1, ns):
        a0 = sh0[i]
        a1 = sh1[i]
        j = i - 1
        while j >= 0 and sh0[j] > a0:
            sh0[j + 1] = sh0[j]
            sh1[j + 1] = sh1[j]
            j -= 1
        sh0[j + 1] = a0
        sh1[j + 1] = a1


@numba.njit(cache=True, fastmath=False, nogil=True)
def _emit(
    w: int,
    t0: float,
    t1: float,
    out_w: NDArray[np.int64],
    out_t: NDArray[np.float64],
    count: int,
    write: bool,
) -> int:
    """Round ``[t0, t1]`` to :data:`T_RESOLUTION_M`; store it unless empty. Returns the count."""
    r0 = np.round(t0 / T_RESOLUTION_M) * T_RESOLUTION_M
    r1 = np.round(t1 / T_RESOLUTION_M) * T_RESOLUTION_M
    if r1 - r0 < T_RESOLUTION_M * 0.5:
        return count
    if write:
        out_w[count] = w
        out_t[2 * count] = r0
        out_t[2 * count + 1] = r1
    return count + 1


@numba.njit(cache=True, fastmath=False, nogil=True)
def _subtract(
    w: int,
    cur: float,
    end: float,
    sh0: NDArray[np.float64],
    sh1: NDArray[np.float64],
    ns: int,
    out_w: NDArray[np.int64],
    out_t: NDArray[np.float64],
    count: int,
    write: bool,
) -> int:
    """Emit ``[cur, end]`` minus the union of the sorted shadows. Returns the new count."""
    for i in range(ns):
        if sh1[i] <= cur:
            continue
        if sh0[i] >= end:
            break
        if sh0[i] > cur:
            count = _emit(w, cur, sh0[i], out_w, out_t, count, write)
        cur = max(cur, sh1[i])
        if cur >= end:
            break
    if cur < end:
        count = _emit(w, cur, end, out_w, out_t, count, write)
    return count


@numba.njit(cache=True, fastmath=False, nogil=True)
def _intervals_one(
    px: float,
    py: float,
    w_idx: NDArray[np.int64],
    o_idx: NDArray[np.int64],
    wa: NDArray[np.float64],
    wd: NDArray[np.float64],
    wn: NDArray[np.float64],
    wl: NDArray[np.float64],
    oa: NDArray[np.float64],
    ob: NDArray[np.float64],
    dmin: float,
    dmax: float,
    tan_a: float,
    out_w: NDArray[np.int64],
    out_t: NDArray[np.float64],
    write: bool,
) -> int:
    """Intervals of one viewer; writes them when ``write`` and returns their count."""
    count = 0
    n_occ = o_idx.shape[0]
    sh0 = np.empty(n_occ)
    sh1 = np.empty(n_occ)
    base0 = np.empty(2)
    base1 = np.empty(2)
    for k in range(w_idx.shape[0]):
        w = w_idx[k]
        dx, dy = wd[w, 0], wd[w, 1]
        nx, ny = wn[w, 0], wn[w, 1]
        h = (px - wa[w, 0]) * nx + (py - wa[w, 1]) * ny
        if h <= _EPS or h > dmax:
            continue
        tp = (px - wa[w, 0]) * dx + (py - wa[w, 1]) * dy
        nb, lo, hi = _allowed(h, tp, wl[w], dmin, dmax, tan_a, base0, base1)
        if nb == 0:
            continue
        ns = 0  # shadows of occluders, in wall parameter t
        for m in range(n_occ):
            o = o_idx[m]
            # local coordinates: x along d, y towards the wall (-n)
            casts, s0, s1 = _shadow(
                (oa[o, 0] - px) * dx + (oa[o, 1] - py) * dy,
                -((oa[o, 0] - px) * nx + (oa[o, 1] - py) * ny),
                (ob[o, 0] - px) * dx + (ob[o, 1] - py) * dy,
                -((ob[o, 0] - px) * nx + (ob[o, 1] - py) * ny),
                h,
                tp,
            )
            if casts and not (s1 <= lo or s0 >= hi or s1 - s0 <= 0.0):
                sh0[ns] = s0
                sh1[ns] = s1
                ns += 1
        _sort_by_start(sh0, sh1, ns)
        for b in range(nb):
            count = _subtract(w, base0[b], base1[b], sh0, sh1, ns, out_w, out_t, count, write)
    return count


@numba.njit(cache=True, parallel=True, nogil=True)
def _kernel(
    pts: NDArray[np.float64],
    w_ptr: NDArray[np.int64],
    w_idx: NDArray[np.int64],
    o_ptr: NDArray[np.int64],
    o_idx: NDArray[np.int64],
    wa: NDArray[np.float64],
    wd: NDArray[np.float64],
    wn: NDArray[np.float64],
    wl: NDArray[np.float64],
    oa: NDArray[np.float64],
    ob: NDArray[np.float64],
    dmin: float,
    dmax: float,
    tan_a: float,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    n = pts.shape[0]
    counts = np.zeros(n, np.int64)
    dummy_w = np.zeros(0, np.int64)
    dummy_t = np.zeros(0)
    for i in numba.prange(n):
        counts[i] = _intervals_one(
            pts[i, 0], pts[i, 1], w_idx[w_ptr[i] : w_ptr[i + 1]], o_idx[o_ptr[i] : o_ptr[i + 1]],
            wa, wd, wn, wl, oa, ob, dmin, dmax, tan_a, dummy_w, dummy_t, False,
        )  # fmt: skip
    ptr = np.zeros(n + 1, np.int64)
    for i in range(n):
        ptr[i + 1] = ptr[i] + counts[i]
    out_w = np.empty(ptr[n], np.int64)
    out_t = np.empty(2 * ptr[n])
    for i in numba.prange(n):
        s = ptr[i]
        e = ptr[i + 1]
        _intervals_one(
            pts[i, 0], pts[i, 1], w_idx[w_ptr[i] : w_ptr[i + 1]], o_idx[o_ptr[i] : o_ptr[i + 1]],
            wa, wd, wn, wl, oa, ob, dmin, dmax, tan_a, out_w[s:e], out_t[2 * s : 2 * e], True,
        )  # fmt: skip
    return ptr, out_w, out_t


def compute_visibility(
    site: Site, points_xy: NDArray[np.float64], params: PlanParameters
) -> Visibility:
    """Exact scanned intervals of every viewer on every wall of the site.

    Parameters
    ----------
    site : Site
    points_xy : ndarray, shape (n, 2)
        Viewer positions in the site CRS, metres.
    params : PlanParameters
        Uses ``min_range_m``, ``max_range_m`` and ``max_incidence_deg``.

    Returns
    -------
    Visibility
        Intervals sorted by viewer, then wall, then ``t0`` (non-overlapping per viewer and wall).
    """
    pts = np.ascontiguousarray(np.atleast_2d(np.asarray(points_xy, dtype=np.float64)))
    if pts.size == 0:
        pts = np.zeros((0, 2))
    walls, occ = site.walls, site.occluders
    # A wall point within range lies within range of p; an occluder that hides it lies on the
    # segment from p, so also within range.
    w_ptr, w_idx = _neighbours(pts, walls, params.max_range_m)
    o_ptr, o_idx = _neighbours(pts, occ, params.max_range_m)
    ptr, out_w, out_t = _kernel(
        pts,
        w_ptr,
        w_idx,
        o_ptr,
        o_idx,
        np.ascontiguousarray(walls.start),
        np.ascontiguousarray(walls.direction),
        np.ascontiguousarray(walls.normal),
        np.ascontiguousarray(walls.length),
        np.ascontiguousarray(occ.start),
        np.ascontiguousarray(occ.end),
        float(params.min_range_m),
        float(params.max_range_m),
        float(params.tan_incidence),
    )
    viewer = np.repeat(np.arange(len(pts), dtype=np.int64), np.diff(ptr))
    return Visibility(viewer, out_w, out_t[0::2].copy(), out_t[1::2].copy(), ptr)
