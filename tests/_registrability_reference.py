"""The registrability computation as it was before issue 11's speed-up (commit 6bb6363),
kept verbatim as the reference the fast kernels of :mod:`planner.coverage.registrability`
are checked against: sorted cell lists merged per pair for the ground (9), the interval
sweep's rows reduced by ``np.unique`` / ``bincount`` and ``numpy.linalg.eigh`` for (2)-(6)."""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np
import scipy.sparse as sp
import shapely
from numpy.typing import NDArray

from planner.coverage.registrability import GROUND_CELL_M, PairGeometry, ground_annulus
from planner.coverage.visibility import Visibility
from planner.errors import ParameterError
from planner.site.walls import Walls


@numba.njit(cache=True)
def _common_counts(
    cells: NDArray[np.int64], ptr: NDArray[np.int64], a: NDArray[np.int64], b: NDArray[np.int64]
) -> NDArray[np.int64]:
    """Size of the intersection of the sorted cell lists ``cells[ptr[a]:ptr[a+1]]`` and the
    same of ``b``, per pair (one merge each)."""
    out = np.zeros(len(a), np.int64)
    for k in range(len(a)):
        i, i1 = ptr[a[k]], ptr[a[k] + 1]
        j, j1 = ptr[b[k]], ptr[b[k] + 1]
        c = 0
        while i < i1 and j < j1:
            if cells[i] < cells[j]:
                i += 1
            elif cells[i] > cells[j]:
                j += 1
            else:
                c += 1
                i += 1
                j += 1
        out[k] = c
    return out


def _lens_m2(r: float, d: NDArray[np.float64]) -> NDArray[np.float64]:
    """Area of the intersection of two discs of radius ``r`` whose centres are ``d`` apart."""
    q = np.clip(d / (2.0 * r), 0.0, 1.0)
    return 2.0 * r * r * np.arccos(q) - 0.5 * d * np.sqrt(np.clip(4.0 * r * r - d * d, 0.0, None))


def shared_ground_m2(
    site: Any,
    xy: NDArray[np.float64],
    a: NDArray[np.int64],
    b: NDArray[np.int64],
    *,
    min_range_m: float,
    max_range_m: float,
    at_least_m2: float = 0.0,
) -> NDArray[np.float64]:
    """Eq. (9): shared observable ground ``A_ab`` of the viewer pairs ``(a[p], b[p])``.

    Each viewer's visible ground (its viewshed clipped to the annulus (8)) is rasterised on one
    grid of :data:`GROUND_CELL_M` cells (a cell counts when its centre is visible), and
    ``A_ab`` is the number of cells both see times the cell area (one sorted merge per pair):
    the error is of the order of the region's perimeter times a cell, well under a square
    metre per metre of boundary at 0.5 m cells.

    Parameters
    ----------
    site : Site
        The site (its buildings and obstacles occlude the ground).
    xy : ndarray, shape (n, 2)
        Viewer positions, site CRS metres.
    a, b : ndarray, shape (P,), int64
        Pairs of viewer indices.
    min_range_m, max_range_m : float
        The scanner's range, metres (eq. (8)).
    at_least_m2 : float
        Pairs whose ground discs overlap by less than this without any occlusion (the lens of
        two discs of radius ``r_out``, an upper bound of ``A_ab``) are given 0 without
        rasterising, square metres.

    Returns
    -------
    ndarray, shape (P,)
        Square metres.
    """
    from planner.coverage.viewshed import occluder_index, viewshed

    r_in, r_out = ground_annulus(min_range_m, max_range_m)
    out = np.zeros(len(a))
    if r_out <= r_in or len(a) == 0:
        return out
    d = np.hypot(*(xy[a] - xy[b]).T)
    # two discs of radius r_out farther apart than 2 r_out share nothing (9)
    near = (d < 2.0 * r_out) & (_lens_m2(r_out, d) >= at_least_m2 - 1e-9)
    used = np.unique(np.concatenate([a[near], b[near]]))
    if len(used) == 0:
        return out
    c = GROUND_CELL_M
    lo = xy[used].min(axis=0) - r_out - c
    ny = int(math.ceil((xy[used, 1].max() + r_out + c - lo[1]) / c)) + 1
    idx = occluder_index(site)
    lists: list[NDArray[np.int64]] = [np.zeros(0, np.int64)] * len(xy)
    half = int(math.ceil(r_out / c)) + 1
    for i in used:
        poly = viewshed(site, xy[i], max_range_m=r_out, min_range_m=r_in, index=idx)
        if poly.is_empty:
            continue
        i0, j0 = np.floor((xy[i] - lo) / c).astype(np.int64)
        mi, mj = np.meshgrid(
            np.arange(i0 - half, i0 + half + 1), np.arange(j0 - half, j0 + half + 1)
        )
        gi, gj = mi.ravel(), mj.ravel()
        cx, cy = lo[0] + (gi + 0.5) * c, lo[1] + (gj + 0.5) * c
        rr = np.hypot(cx - xy[i, 0], cy - xy[i, 1])
        keep = (rr <= r_out) & (rr >= r_in)
        shapely.prepare(poly)
        keep[keep] = shapely.contains_xy(poly, cx[keep], cy[keep])
        lists[i] = np.sort(gi[keep] * ny + gj[keep])
    ptr = np.zeros(len(xy) + 1, np.int64)
    np.cumsum([len(v) for v in lists], out=ptr[1:])
    cells = np.concatenate(lists) if ptr[-1] else np.zeros(0, np.int64)
    out[near] = _common_counts(cells, ptr, a[near], b[near]) * (c * c)
    return out


@numba.njit(cache=True)
def _shared_sweep(
    wall: NDArray[np.int64],
    t0: NDArray[np.float64],
    t1: NDArray[np.float64],
    viewer: NDArray[np.int64],
    write: bool,
    out: NDArray[np.float64],
) -> int:
    """Intersecting interval pairs of different viewers on the same wall (sorted by wall,
    t0): rows ``(a, b, wall, lo, hi)`` written to ``out`` when ``write``; returns the count."""
    n = wall.shape[0]
    c = 0
    for i in range(n):
        j = i + 1
        while j < n and wall[j] == wall[i] and t0[j] < t1[i]:
            if viewer[j] != viewer[i]:
                hi = min(t1[i], t1[j])
                if hi > t0[j]:
                    if write:
                        a, b = viewer[i], viewer[j]
                        if a > b:
                            a, b = b, a
                        out[c, 0] = a
                        out[c, 1] = b
                        out[c, 2] = wall[i]
                        out[c, 3] = t0[j]
                        out[c, 4] = hi
                    c += 1
            j += 1
    return c


def _pieces(vis: Visibility) -> NDArray[np.float64]:
    order = np.lexsort((vis.t0, vis.wall))
    w, a, b, v = vis.wall[order], vis.t0[order], vis.t1[order], vis.viewer[order]
    dummy = np.zeros((0, 5))
    cnt = _shared_sweep(w, a, b, v, False, dummy)
    out = np.empty((cnt, 5))
    _shared_sweep(w, a, b, v, True, out)
    return out


def pair_geometry(vis: Visibility, walls: Walls, *, max_range_m: float) -> PairGeometry:
    """Eqs. (2)-(6) for every pair of viewers of ``vis`` that share a wall.

    Parameters
    ----------
    vis : Visibility
        Scanned wall intervals (every wall, targets or not).
    walls : Walls
        The site's walls (start, direction, outward normal; site CRS).
    max_range_m : float
        The scanner's largest range, metres; ``R = max_range_m / 2`` in eq. (6).
    """
    if not max_range_m > 0:
        raise ParameterError(f"max_range_m must be > 0, got {max_range_m}.")
    rows = _pieces(vis)
    pa, pb = rows[:, 0].astype(np.int64), rows[:, 1].astype(np.int64)
    w = rows[:, 2].astype(np.int64)
    lo, hi = rows[:, 3], rows[:, 4]
    ln = hi - lo
    origin = walls.start.mean(axis=0) if len(walls.start) else np.zeros(2)
    mid = walls.start[w] - origin + walls.direction[w] * (0.5 * (lo + hi))[:, None]
    n = walls.normal[w]
    m_c = mid[:, 0] * n[:, 1] - mid[:, 1] * n[:, 0]  # lever arm p x n at the midpoint
    nv = vis.n_viewers
    key = pa * nv + pb
    uniq, inv = np.unique(key, return_inverse=True)
    npairs = len(uniq)

    def total(x: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.bincount(inv, weights=x, minlength=npairs).astype(np.float64)

    shared = total(ln)
    nxx, nxy = total(ln * n[:, 0] ** 2), total(ln * n[:, 0] * n[:, 1])
    nyy = total(ln * n[:, 1] ** 2)
    hx, hy = total(ln * n[:, 0] * m_c), total(ln * n[:, 1] * m_c)  # (3)
    htt = total(ln * m_c**2 + ln**3 / 12.0)
    nmat = np.stack([np.stack([nxx, nxy], -1), np.stack([nxy, nyy], -1)], -2)  # (2)
    lam, vec = np.linalg.eigh(nmat) if npairs else (np.zeros((0, 2)), np.zeros((0, 2, 2)))
    lam = np.clip(lam, 0.0, None)
    # (5) h^T N^+ h in N's eigenbasis; eigenvalues below 1e-9 of the largest count as zero.
    hv = np.einsum("pij,pi->pj", vec, np.stack([hx, hy], -1)) if npairs else np.zeros((0, 2))
    big = lam[:, 1:2] if npairs else np.zeros((0, 1))
    inv_l = np.where(lam > 1e-9 * np.maximum(big, 1e-300), 1.0 / np.maximum(lam, 1e-300), 0.0)
    schur = np.clip(htt - np.sum(hv**2 * inv_l, axis=1), 0.0, None)
    return PairGeometry(
        a=(uniq // nv).astype(np.int64),
        b=(uniq % nv).astype(np.int64),
        shared_m=shared,
        translation_m=lam[:, 0] if npairs else np.zeros(0),  # (4)
        rotation_m=schur / (0.5 * max_range_m) ** 2,  # (6)
        weak_direction=vec[:, :, 0] if npairs else np.zeros((0, 2)),
    )


def registrable_overlap(
    overlap_m: sp.csr_matrix,
    vis: Visibility,
    walls: Walls,
    *,
    registrability: str,
    min_constraint_m: float,
    max_range_m: float,
    ground: tuple[Any, NDArray[np.float64], float, float] | None = None,
) -> sp.csr_matrix:
    """The overlap matrix the network consumes, with pairs failing (7) removed.

    Under ``length`` the matrix is returned unchanged (the paper). Under ``geometry`` an
    off-diagonal entry survives iff its pair passes the geometric half of (7) (so the
    connectivity analysis can still lower the length threshold to find the largest
    connectable ``min_overlap_m``); the diagonal (each viewer's own
    scanned length) is kept. ``CoverProblem.edges`` (``overlap_m >= min_overlap_m``) then
    yields exactly the edges of (7), and the MILP, greedy, presolve and connectivity analysis
    run unchanged on it.

    ``ground = (site, xy, min_range_m, min_ground_m2)`` (``xy`` the viewers' positions, shape
    (n, 2)) also drops the pairs that pass (7) but share less than ``min_ground_m2`` of
    observable ground, eq. (10); ``None`` checks (7) only.
    """
    if registrability == "length":
        return overlap_m
    geo = pair_geometry(vis, walls, max_range_m=max_range_m)
    bad = ~geo.constrained(min_constraint_m)  # the length half is CoverProblem.edges' job
    if ground is not None:
        site, xy, min_range_m, min_ground_m2 = ground
        ok = np.flatnonzero(~bad)
        area = shared_ground_m2(
            site,
            xy,
            geo.a[ok],
            geo.b[ok],
            min_range_m=min_range_m,
            max_range_m=max_range_m,
            at_least_m2=min_ground_m2,
        )
        bad[ok[area < min_ground_m2 - 1e-9]] = True  # (10)
    coo = overlap_m.tocoo()
    nv = overlap_m.shape[0]
    lo_, hi_ = np.minimum(coo.row, coo.col), np.maximum(coo.row, coo.col)
    drop_keys = geo.a[bad] * nv + geo.b[bad]
    drop = np.isin(lo_.astype(np.int64) * nv + hi_, drop_keys) & (coo.row != coo.col)
    keep = ~drop
    return sp.csr_matrix((coo.data[keep], (coo.row[keep], coo.col[keep])), shape=overlap_m.shape)
