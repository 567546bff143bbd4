"""Overlap between viewers and candidate dominance, computed from exact intervals.

*Overlap* of viewers ``u`` and ``v`` is the wall length both scan, summed over every wall
(targets or not): ``sum_w |I_u,w ∩ I_v,w|``. A sweep per wall over intervals sorted by start
forms only pairs of intervals that actually intersect, so only viewer pairs that share a wall
are ever touched.

*Dominance*: ``u`` is dominated by ``v`` when every interval of ``u`` lies inside an interval of
``v`` (on every wall, targets or not) and ``v`` scans strictly more, or the same with a smaller
index. Dropping all dominated candidates is exact for the plain **and** the connected cover:
replacing a chosen ``u`` by a dominating ``v`` keeps every covered piece covered and never lowers
any overlap (``I_u ⊆ I_v`` implies ``|I_u ∩ I_x| <= |I_v ∩ I_x|`` for every ``x``), so the
overlap graph edges of ``u`` are edges of ``v`` and connectivity survives. Domination is
acyclic (strict length, then index), so each dropped candidate has an undominated superset.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from planner.coverage.visibility import Visibility


@numba.njit(cache=True)
def _pair_sweep(
    wall: NDArray[np.int64],
    t0: NDArray[np.float64],
    t1: NDArray[np.float64],
    viewer: NDArray[np.int64],
    write: bool,
    rows: bool,
    out_a: NDArray[np.int64],
    out_b: NDArray[np.int64],
    out_len: NDArray[np.float64],
) -> int:
    """Every intersecting pair ``i < j`` of intervals of different viewers on the same wall
    (the arrays sorted by wall, then ``t0``): returns their count and, when ``write``, stores
    the shared length ``min(t1[i], t1[j]) - t0[j]`` in ``out_len`` and in ``out_a`` /
    ``out_b`` the viewers ``viewer[i]``, ``viewer[j]`` -- or, with ``rows``, the sorted
    positions ``i``, ``j`` themselves (the registrability sums of
    :mod:`planner.coverage.registrability` need the wall and the ends). The one sweep of the
    sparse overlap and of the registrability geometry."""
    n = wall.shape[0]
    c = 0
    for i in range(n):
        j = i + 1
        while j < n and wall[j] == wall[i] and t0[j] < t1[i]:
            if viewer[j] != viewer[i]:
                ov = min(t1[i], t1[j]) - t0[j]
                if ov > 0.0:
                    if write:
                        out_a[c] = i if rows else viewer[i]
                        out_b[c] = j if rows else viewer[j]
                        out_len[c] = ov
                    c += 1
            j += 1
    return c


def sweep_pairs(
    wall: NDArray[np.int64],
    t0: NDArray[np.float64],
    t1: NDArray[np.float64],
    viewer: NDArray[np.int64],
    *,
    rows: bool = False,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """:func:`_pair_sweep` twice (count, then fill): ``(a, b, shared length)`` per
    intersecting interval pair, shape (m,) each; ``a``, ``b`` are viewers, or with ``rows``
    positions in the (wall, t0)-sorted input arrays."""
    e_i = np.zeros(0, np.int64)
    e_f = np.zeros(0)
    cnt = _pair_sweep(wall, t0, t1, viewer, False, rows, e_i, e_i, e_f)
    oa = np.empty(cnt, np.int64)
    ob = np.empty(cnt, np.int64)
    ol = np.empty(cnt)
    _pair_sweep(wall, t0, t1, viewer, True, rows, oa, ob, ol)
    return oa, ob, ol


@numba.njit(cache=True)
def _dense_overlap(
    wall: NDArray[np.int64],
    t0: NDArray[np.float64],
    t1: NDArray[np.float64],
    viewer: NDArray[np.int64],
    n: int,
) -> NDArray[np.float64]:
    """The same sweep as :func:`_pair_sweep`, summing straight into a dense upper triangle."""
    out = np.zeros((n, n))
    m = wall.shape[0]
    for i in range(m):
        j = i + 1
        while j < m and wall[j] == wall[i] and t0[j] < t1[i]:
            if viewer[j] != viewer[i]:
                ov = min(t1[i], t1[j]) - t0[j]
                if ov > 0.0:
                    a, b = viewer[i], viewer[j]
                    if a > b:
                        a, b = b, a
                    out[a, b] += ov
            j += 1
    return out


#: Up to this many viewers the overlap is summed in a dense matrix (n^2 * 8 bytes).
DENSE_MAX = 3000

#: Pairs kept by ``pairwise_overlap(..., min_overlap_m=L)`` reach ``L`` minus this (metres): a
#: hair below the edge tolerance of :mod:`planner.network.connectivity` (1e-9 m), so no edge is
#: lost to rounding.
KEEP_TOLERANCE_M = 1e-6


@numba.njit(cache=True)
def _forward_rows(
    vptr: NDArray[np.int64],
    pos: NDArray[np.int64],
    wall: NDArray[np.int64],
    t0: NDArray[np.float64],
    t1: NDArray[np.float64],
    viewer: NDArray[np.int64],
    write: bool,
    ptr: NDArray[np.int64],
    col: NDArray[np.integer[Any]],
    dat: NDArray[np.float64],
) -> int:
    """Row ``u`` of ``A``, where ``A[u, v]`` sums the overlaps of the sweep pairs ``(i, j)`` of
    :func:`_pair_sweep` whose earlier interval ``i`` is ``u``'s and later ``j`` is ``v``'s.

    The sweep's pairs are those of ``A`` exactly, so the off-diagonal overlap is ``A + A^T``.
    Row by row with a dense scratch of ``n`` floats: memory is the stored entries of ``A``
    (viewer pairs), never the interval pairs. ``write=False`` counts the entries per row into
    ``ptr[1:]``; ``write=True`` fills ``col``/``dat`` (columns sorted) from the prefix sums.
    """
    n = vptr.shape[0] - 1
    m = wall.shape[0]
    scratch = np.zeros(n)
    seen = np.zeros(n, np.bool_)
    touched = np.empty(n, np.int64)
    total = 0
    for u in range(n):
        nt = 0
        for q in range(vptr[u], vptr[u + 1]):
            k = pos[q]
            j = k + 1
            while j < m and wall[j] == wall[k] and t0[j] < t1[k]:
                v = viewer[j]
                if v != u:
                    ov = min(t1[k], t1[j]) - t0[j]
                    if ov > 0.0:
                        if not seen[v]:
                            seen[v] = True
                            touched[nt] = v
                            nt += 1
                        scratch[v] += ov
                j += 1
        if write:
            cols = np.sort(touched[:nt])
            c = ptr[u]
            for v in cols:
                col[c] = v
                dat[c] = scratch[v]
                c += 1
        else:
            ptr[u + 1] = nt
        for t in range(nt):
            v = touched[t]
            scratch[v] = 0.0
            seen[v] = False
        total += nt
    return total


@numba.njit(cache=True)
def _lower_counts(
    ptr: NDArray[np.int64], col: NDArray[np.integer[Any]], n: int
) -> NDArray[np.int64]:
    """Row pointer of ``L^T`` for the strictly lower part ``L`` of ``A`` (entries ``v < u``)."""
    cnt = np.zeros(n + 1, np.int64)
    for u in range(n):
        for k in range(ptr[u], ptr[u + 1]):
            if col[k] < u:
                cnt[col[k] + 1] += 1
    for i in range(n):
        cnt[i + 1] += cnt[i]
    return cnt


@numba.njit(cache=True)
def _lower_fill(
    ptr: NDArray[np.int64],
    col: NDArray[np.integer[Any]],
    dat: NDArray[np.float64],
    t_ptr: NDArray[np.int64],
    t_col: NDArray[np.integer[Any]],
    t_dat: NDArray[np.float64],
) -> None:
    """Fill ``L^T`` (row ``v`` holds ``(u, A[u, v])`` for ``u > v``, sorted: rows in order)."""
    fill = t_ptr[:-1].copy()
    for u in range(ptr.shape[0] - 1):
        for k in range(ptr[u], ptr[u + 1]):
            v = col[k]
            if v < u:
                t_col[fill[v]] = u
                t_dat[fill[v]] = dat[k]
                fill[v] += 1


@numba.njit(cache=True)
def _upper_sum(
    a_ptr: NDArray[np.int64],
    a_col: NDArray[np.integer[Any]],
    a_dat: NDArray[np.float64],
    t_ptr: NDArray[np.int64],
    t_col: NDArray[np.integer[Any]],
    t_dat: NDArray[np.float64],
    keep_from: float,
    write: bool,
    ptr: NDArray[np.int64],
    col: NDArray[np.integer[Any]],
    dat: NDArray[np.float64],
) -> int:
    """Strict upper triangle ``U = triu(A, 1) + L^T`` (``U[u, v] = A[u, v] + A[v, u]``, the
    off-diagonal overlap), entries below ``keep_from`` dropped; ``write=False`` counts into
    ``ptr[1:]``, ``write=True`` fills."""
    n = a_ptr.shape[0] - 1
    total = 0
    for u in range(n):
        p, pe = a_ptr[u], a_ptr[u + 1]
        while p < pe and a_col[p] <= u:  # A has no diagonal; skip its lower part
            p += 1
        q, qe = t_ptr[u], t_ptr[u + 1]
        c = ptr[u] if write else 0
        while p < pe or q < qe:
            ca = a_col[p] if p < pe else n
            cb = t_col[q] if q < qe else n
            v = min(ca, cb)
            val = 0.0  # the same additions, in the same order, as A + A^T summed before
            if ca == v:
                val += a_dat[p]
                p += 1
            if cb == v:
                val += t_dat[q]
                q += 1
            if val < keep_from:
                continue
            if write:
                col[c] = v
                dat[c] = val
            c += 1
        if write:
            total += c - ptr[u]
        else:
            ptr[u + 1] = c
            total += c
    return total


@numba.njit(cache=True)
def _mirror_counts(
    u_ptr: NDArray[np.int64], u_col: NDArray[np.integer[Any]], n: int
) -> NDArray[np.int64]:
    """Row pointer of ``U + U^T + diag``: each row's upper entries, lower entries and diagonal."""
    cnt = np.ones(n + 1, np.int64)
    cnt[0] = 0
    for u in range(n):
        cnt[u + 1] += u_ptr[u + 1] - u_ptr[u]
        for k in range(u_ptr[u], u_ptr[u + 1]):
            cnt[u_col[k] + 1] += 1
    for i in range(n):
        cnt[i + 1] += cnt[i]
    return cnt


@numba.njit(cache=True)
def _mirror_fill(
    u_ptr: NDArray[np.int64],
    u_col: NDArray[np.integer[Any]],
    u_dat: NDArray[np.float64],
    diag: NDArray[np.float64],
    ptr: NDArray[np.int64],
    col: NDArray[np.integer[Any]],
    dat: NDArray[np.float64],
) -> None:
    """Fill ``U + U^T + diag`` with sorted rows: when row ``u`` is reached, its entries left of
    the diagonal (from the rows before it) are in place; then the diagonal, then ``U``'s row."""
    fill = ptr[:-1].copy()
    for u in range(u_ptr.shape[0] - 1):
        col[fill[u]] = u
        dat[fill[u]] = 0.0 + diag[u]
        fill[u] += 1
        for k in range(u_ptr[u], u_ptr[u + 1]):
            v = u_col[k]
            col[fill[u]] = v
            dat[fill[u]] = u_dat[k]
            fill[u] += 1
            col[fill[v]] = u
            dat[fill[v]] = u_dat[k]
            fill[v] += 1


def count_interval_pairs(vis: Visibility) -> int:
    """Intersecting interval pairs of different viewers on a common wall (no memory beyond a
    sort): the size of the pair lists that per-pair sweeps such as
    :func:`planner.coverage.registrability.pair_geometry` build."""
    order = np.lexsort((vis.t0, vis.wall))
    e_i, e_f = np.zeros(0, np.int64), np.zeros(0)
    return int(
        _pair_sweep(vis.wall[order], vis.t0[order], vis.t1[order], vis.viewer[order], False,
                    False, e_i, e_i, e_f)
    )  # fmt: skip


def _two_pass(kernel, n: int, *args):  # type: ignore[no-untyped-def]
    """Run a count-then-write numba ``kernel`` into a CSR triple of exactly the right size."""
    ptr = np.zeros(n + 1, np.int64)
    # int32 columns whenever the viewers fit (what scipy stores anyway): half the memory of the
    # three CSR copies that make the peak of the row-by-row overlap
    idx = np.int32 if n < np.iinfo(np.int32).max else np.int64
    e_i, e_f = np.zeros(0, idx), np.zeros(0)
    kernel(*args, False, ptr, e_i, e_f)
    np.cumsum(ptr, out=ptr)
    col = np.empty(int(ptr[-1]), idx)
    dat = np.empty(int(ptr[-1]))
    kernel(*args, True, ptr, col, dat)
    return ptr, col, dat


def _sparse_overlap(vis: Visibility, keep_from: float) -> sp.csr_matrix:
    """:func:`pairwise_overlap` without forming interval pairs: ``A`` row by row
    (:func:`_forward_rows`), the transpose of its lower part, the upper triangle
    ``U = triu(A + A^T, 1)`` merged row by row, then ``U + U^T + diag``. Peak memory: ``A``,
    half its transpose and ``U`` (about two CSR copies of the viewer pairs in contact; the full
    transpose of ``A`` made 1.5 more), plus the intervals."""
    n = vis.n_viewers
    order = np.lexsort((vis.t0, vis.wall))
    w, a, b, v = vis.wall[order], vis.t0[order], vis.t1[order], vis.viewer[order]
    pos = np.empty(len(order), np.int64)
    pos[order] = np.arange(len(order), dtype=np.int64)  # sorted position of each interval
    a_ptr, a_col, a_dat = _two_pass(_forward_rows, n, vis.ptr, pos, w, a, b, v)
    del pos, w, a, b, v, order
    t_ptr = _lower_counts(a_ptr, a_col, n)
    t_col, t_dat = np.empty(int(t_ptr[-1]), a_col.dtype), np.empty(int(t_ptr[-1]))
    _lower_fill(a_ptr, a_col, a_dat, t_ptr, t_col, t_dat)
    u_ptr, u_col, u_dat = _two_pass(
        _upper_sum, n, a_ptr, a_col, a_dat, t_ptr, t_col, t_dat, keep_from
    )
    del a_ptr, a_col, a_dat, t_ptr, t_col, t_dat
    ptr = _mirror_counts(u_ptr, u_col, n)
    col, dat = np.empty(int(ptr[-1]), u_col.dtype), np.empty(int(ptr[-1]))
    _mirror_fill(u_ptr, u_col, u_dat, vis.scanned_length(), ptr, col, dat)
    return sp.csr_matrix((dat, col, ptr), shape=(n, n))


def pairwise_overlap(vis: Visibility, *, min_overlap_m: float = 0.0) -> sp.csr_matrix:
    """Shared scanned length between all viewers of ``vis``, metres.

    Parameters
    ----------
    vis : Visibility
    min_overlap_m : float
        Off-diagonal pairs overlapping less than this (minus :data:`KEEP_TOLERANCE_M`) are not
        stored. Default 0: every positive overlap. A positive value keeps exactly the pairs
        that are overlap edges at that threshold (what the network model needs), but then
        anything computed from smaller overlaps (``max_connectable_overlap_m`` below the
        threshold) is not available from the result.

    Returns
    -------
    scipy.sparse.csr_matrix, shape (n, n)
        Symmetric; the diagonal holds each viewer's total scanned length; only pairs with a
        positive overlap (at least ``min_overlap_m``) are stored. Up to :data:`DENSE_MAX`
        viewers it is summed in a dense matrix; above, row by row (:func:`_sparse_overlap`),
        so memory follows the viewer pairs that share wall, not the intervals' pairs.
    """
    n = vis.n_viewers
    keep_from = max(float(min_overlap_m) - KEEP_TOLERANCE_M, 0.0)
    if n > DENSE_MAX:
        return _sparse_overlap(vis, keep_from)
    order = np.lexsort((vis.t0, vis.wall))
    w, a, b, v = vis.wall[order], vis.t0[order], vis.t1[order], vis.viewer[order]
    upper = _dense_overlap(w, a, b, v, n)
    if keep_from > 0:
        upper[upper < keep_from] = 0.0
    up = sp.csr_matrix(upper)
    return (up + up.T + sp.diags(vis.scanned_length())).tocsr()


@numba.njit(cache=True)
def _contained(
    u_w: NDArray[np.int64],
    u_a: NDArray[np.float64],
    u_b: NDArray[np.float64],
    v_w: NDArray[np.int64],
    v_a: NDArray[np.float64],
    v_b: NDArray[np.float64],
) -> bool:
    """Every interval of u lies inside one interval of v (both sorted by wall, t0)."""
    j = 0
    nv = v_w.shape[0]
    for k in range(u_w.shape[0]):
        while j < nv and (v_w[j] < u_w[k] or (v_w[j] == u_w[k] and v_b[j] < u_b[k])):
            j += 1
        if j >= nv or v_w[j] != u_w[k] or v_a[j] > u_a[k] or v_b[j] < u_b[k]:
            return False
    return True


@numba.njit(cache=True)
def _dominated(
    ptr: NDArray[np.int64],
    wall: NDArray[np.int64],
    t0: NDArray[np.float64],
    t1: NDArray[np.float64],
    total: NDArray[np.float64],
    allowed: NDArray[np.bool_],
    s_wall_ptr: NDArray[np.int64],
    s_t0: NDArray[np.float64],
    s_t1: NDArray[np.float64],
    s_viewer: NDArray[np.int64],
) -> NDArray[np.bool_]:
    n = ptr.shape[0] - 1
    dom = np.zeros(n, np.bool_)
    for u in range(n):
        s, e = ptr[u], ptr[u + 1]
        if not allowed[u] or e == s:
            dom[u] = allowed[u] and e == s  # scans nothing: dominated by anyone
            continue
        # u's longest interval: any dominator must contain it
        best = s
        for k in range(s, e):
            if t1[k] - t0[k] > t1[best] - t0[best]:
                best = k
        w = wall[best]
        a, b = t0[best], t1[best]
        lo, hi = s_wall_ptr[w], s_wall_ptr[w + 1]
        for q in range(lo, hi):
            if s_t0[q] > a:
                break  # sorted by t0
            if s_t1[q] < b:
                continue
            v = s_viewer[q]
            if v == u or not allowed[v]:
                continue
            if total[v] < total[u] or (total[v] == total[u] and v > u):
                continue
            if _contained(
                wall[s:e], t0[s:e], t1[s:e],
                wall[ptr[v]:ptr[v + 1]], t0[ptr[v]:ptr[v + 1]], t1[ptr[v]:ptr[v + 1]],
            ):  # fmt: skip
                dom[u] = True
                break
    return dom


def dominated_viewers(
    vis: Visibility, n_walls: int, allowed: NDArray[np.bool_] | None = None
) -> NDArray[np.bool_]:
    """Viewers whose scanned set lies inside another allowed viewer's (see module docstring).

    Parameters
    ----------
    vis : Visibility
    n_walls : int
        Number of walls of the site (for indexing).
    allowed : ndarray of bool, shape (n,), optional
        Only allowed viewers can dominate or be dominated (others are never marked).

    Returns
    -------
    ndarray of bool, shape (n,)
    """
    n = vis.n_viewers
    allowed = np.ones(n, bool) if allowed is None else np.asarray(allowed, bool)
    order = np.lexsort((vis.t0, vis.wall))
    s_wall = vis.wall[order]
    s_wall_ptr = np.zeros(n_walls + 1, np.int64)
    np.cumsum(np.bincount(s_wall, minlength=n_walls), out=s_wall_ptr[1:])
    total = np.round(vis.scanned_length() / 1e-6) * 1e-6
    return _dominated(
        vis.ptr, vis.wall, vis.t0, vis.t1, total, allowed,
        s_wall_ptr, vis.t0[order], vis.t1[order], vis.viewer[order],
    )  # fmt: skip
