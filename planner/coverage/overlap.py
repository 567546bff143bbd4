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


@numba.njit(cache=True)
def _to_csr(
    a: NDArray[np.int64], b: NDArray[np.int64], val: NDArray[np.float64], n: int
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Symmetric CSR (duplicates summed, columns sorted) from pairs ``(a, b, val)``."""
    m = a.shape[0]
    cnt = np.zeros(n + 1, np.int64)
    for k in range(m):
        cnt[a[k] + 1] += 1
        cnt[b[k] + 1] += 1
    for i in range(n):
        cnt[i + 1] += cnt[i]
    fill = cnt[:-1].copy()
    col = np.empty(2 * m, np.int64)
    dat = np.empty(2 * m)
    for k in range(m):
        col[fill[a[k]]] = b[k]
        dat[fill[a[k]]] = val[k]
        fill[a[k]] += 1
        col[fill[b[k]]] = a[k]
        dat[fill[b[k]]] = val[k]
        fill[b[k]] += 1
    scratch = np.zeros(n)
    seen = np.zeros(n, np.bool_)
    out_ptr = np.zeros(n + 1, np.int64)
    out_col = np.empty(2 * m, np.int64)
    out_dat = np.empty(2 * m)
    buf = np.empty(n, np.int64)
    c = 0
    for i in range(n):
        s, e = cnt[i], cnt[i + 1]
        touched = buf
        nt = 0
        for k in range(s, e):
            j = col[k]
            if not seen[j]:
                seen[j] = True
                touched[nt] = j
                nt += 1
            scratch[j] += dat[k]
        touched = np.sort(buf[:nt])
        for j in touched:
            out_col[c] = j
            out_dat[c] = scratch[j]
            c += 1
            scratch[j] = 0.0
            seen[j] = False
        out_ptr[i + 1] = c
    return out_ptr, out_col[:c], out_dat[:c]


def pairwise_overlap(vis: Visibility) -> sp.csr_matrix:
    """Shared scanned length between all viewers of ``vis``, metres.

    Returns
    -------
    scipy.sparse.csr_matrix, shape (n, n)
        Symmetric; the diagonal holds each viewer's total scanned length; only pairs with a
        positive overlap are stored.
    """
    n = vis.n_viewers
    order = np.lexsort((vis.t0, vis.wall))
    w, a, b, v = vis.wall[order], vis.t0[order], vis.t1[order], vis.viewer[order]
    if n <= DENSE_MAX:
        upper = sp.csr_matrix(_dense_overlap(w, a, b, v, n))
        return (upper + upper.T + sp.diags(vis.scanned_length())).tocsr()
    oa, ob, ol = sweep_pairs(w, a, b, v)
    # the diagonal (own scanned length) as pairs (i, i, len/2): _to_csr adds both directions
    idx = np.arange(n, dtype=np.int64)
    ptr, col, dat = _to_csr(
        np.concatenate([oa, idx]), np.concatenate([ob, idx]),
        np.concatenate([ol, 0.5 * vis.scanned_length()]), n,
    )  # fmt: skip
    return sp.csr_matrix((dat, col, ptr), shape=(n, n))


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
