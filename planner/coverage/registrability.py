"""Geometric registrability of two standpoints: do their shared walls fix the planar pose, and
do they share the ground that fixes the height?

The paper's criterion is the shared scanned wall **length** ``L_uv >= min_overlap_m``. Length
alone does not say whether ICP can align the two scans: 50 m of one straight facade lets the
scans slide along it, while 15 m split over two perpendicular walls fixes them. With
``registrability: geometry`` an overlap edge also needs the shared walls to constrain the
three planar degrees of freedom (x, y and heading, eqs. (1)-(7)) and to share observable
*ground*, the only surface that fixes the height z (eqs. (8)-(10)).

Derivation
----------
Point-to-plane ICP on the shared wall pieces ``i`` (length ``l_i``, unit outward normal
``n_i`` in the plane, points ``p(s) = a_i + s d_i``, ``s`` in ``[0, l_i]``) minimises
``sum (n . (R p + t - q))^2``; linearised in ``xi = (t_x, t_y, theta)`` every wall point
contributes ``J = [n_x, n_y, m]``, ``m = p x n = p_x n_y - p_y n_x``. With uniform sampling
(one point per metre; the scale cancels in the thresholds) the information is

``H = sum_i int_0^l_i J J^T ds``                                                        (1)

``N = H_tt = sum_i l_i n_i n_i^T``                          (translation block, metres)  (2)

``h = H_t theta = sum_i l_i n_i m_i^c``, ``H_theta theta = sum_i (l_i (m_i^c)^2 + l_i^3/12)`` (3)

where ``m_i^c`` is ``m`` at the piece's midpoint (``m`` is linear in ``s`` with slope
``d x n = +-1``, so ``int m^2 = l (m^c)^2 + l^3 / 12``). The weakest slide is the smallest
eigenvalue of ``N``:

``lambda_t = lambda_min(N)``  (metres: the shared length in the weaker direction)         (4)

It is 0 for one straight facade and ``L / 2`` for equal lengths along two perpendicular
walls. The heading with the translation free is the Schur complement

``S = H_theta theta - h^T N^+ h``  (metres cubed; ``N^+`` the pseudo-inverse)            (5)

A heading error ``delta`` moves a point at range ``R`` by ``R delta``; the wall length that
would fix a *translation* of that size as well is

``lambda_r = S / R^2``,  ``R = max_range_m / 2``                                          (6)

(``R`` stands for the scan's RMS range: a panoramic scan's points lie mostly well inside the
largest range; the registration's own check uses the measured RMS range.)

(``S`` is the spread, or lever arm, of the shared walls: ``l^3 / 12`` for one straight piece;
more when pieces lie far apart). An edge ``{u, v}`` exists iff

``L_uv >= min_overlap_m``  and  ``lambda_t >= min_constraint_m``  and
``lambda_r >= min_constraint_m``                                                         (7)

Every term of (1) is a sum of positive semi-definite contributions of the shared pieces, so
``lambda_t`` and ``S`` never decrease when a standpoint scans a superset of walls (Weyl's
inequality; the Schur complement is monotone in the Loewner order): dropping dominated
candidates (:mod:`planner.coverage.overlap`) stays exact under (7).

The vertical
------------
Walls are vertical, so their normals ``(n_x, n_y, 0)`` give every wall point the 6-DoF row
``[n_x, n_y, 0, -z n_y, z n_x, m]`` (``xi = (t, omega)``): the column of ``t_z`` is zero --
**no amount of wall fixes the height**. Only surfaces with a vertical normal component do;
from the ground a levelled scanner sees only the ground plane (roofs are above it). A ground
point ``(x, y, 0)``, normal ``e_z``, contributes ``[0, 0, 1, y, -x, 0]``, so the
information in ``t_z`` is the number of shared ground points, ``rho A`` for a shared ground
region of area ``A`` (``rho`` points per square metre), and ``sigma_z = sigma / sqrt(rho A)``.
A scanner at height ``h`` sees the ground where its beam meets it at an incidence of at most
``theta_g`` and within its elevation limit ``e_min`` (below the horizon) and range:

``r_out = min(h tan theta_g, sqrt(max_range_m^2 - h^2))``,
``r_in = max(h / tan|e_min|, sqrt(max(min_range_m^2 - h^2, 0)))``                        (8)

and occlusion by buildings and obstacles: its visible ground ``G_u`` is the 2D viewshed of the
standpoint clipped to the annulus ``[r_in, r_out]``. Two standpoints share the ground

``A_uv = area(G_u  intersect  G_v)``  (square metres; 0 when ``|u - v| >= 2 r_out``)      (9)

and under ``geometry`` an edge needs, besides (7),

``A_uv >= min_ground_m2``                                                                (10)

(``h``, ``theta_g``, ``e_min`` are :data:`GROUND_INSTRUMENT_HEIGHT_M`,
:data:`GROUND_MAX_INCIDENCE_DEG`, :data:`GROUND_ELEVATION_MIN_DEG`, the defaults of the
simulated scanner :class:`planner.rehearsal.scanner.ScannerModel`: 1.5 m and 85 deg give
``r_out = 17.1 m``). Roll and pitch are not a separate term: the shared ground's extent (its
second moment) and the height spread of the shared walls (``-z n_y``, ``z n_x``) fix them, and
an edge passing (7) and (10) has both in the simulator's calibration (README). Unlike (7),
(10) is **not** monotone in the scanned walls (a dominated candidate may share more ground
than its dominator), so under ``geometry`` the dominance reduction of the candidates is a
heuristic: a network it misses is reported as infeasible, never as a wrong edge.

Computation of (2)-(6): the interval sweep of :mod:`planner.coverage.overlap`
(:func:`~planner.coverage.overlap.sweep_pairs`, the one kernel both modules use) lists every
intersecting interval pair; one numba kernel numbers the viewer pairs (a counting sort by the
smaller viewer, a scratch index over the other), adds the six sums of (2)-(3) per pair in
sweep order -- only pairs that share a wall are ever touched -- and solves the 2x2 eigenproblem
in closed form (LAPACK's ``dlaev2``, the step ``numpy.linalg.eigh`` takes). Coordinates are
taken relative to the walls' mean start point (``m`` is a lever arm: CRS coordinates would
cancel catastrophically in (5); ``S`` does not depend on that origin).
Computation of (9), only for the pairs passing (7), cheapest test first: the unoccluded lens
of the two discs bounds (9), so pairs whose lens is below ``min_ground_m2`` get 0 at once;
every standpoint left gets one viewshed, clipped to the annulus (8) and rasterised once on
0.5 m cells as a bit window (rows of 64-bit words); a pair's shared area is the popcount of
the AND of its two windows, shifted by their offset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
import scipy.sparse as sp
import shapely
from numpy.typing import NDArray

from planner.coverage.overlap import sweep_pairs
from planner.coverage.visibility import Visibility
from planner.errors import ParameterError
from planner.site.walls import Walls

#: Registrability criteria (``parameters.registrability``).
REGISTRABILITY = ("length", "geometry")
#: Height of the scanner's optical centre above the ground assumed by eq. (8), metres.
GROUND_INSTRUMENT_HEIGHT_M = 1.5
#: Largest incidence of a ground return assumed by eq. (8), degrees (0 = head-on).
GROUND_MAX_INCIDENCE_DEG = 85.0
#: Lowest beam elevation assumed by eq. (8), degrees above the horizon.
GROUND_ELEVATION_MIN_DEG = -60.0
#: Raster cell of the visible ground in eq. (9), metres.
GROUND_CELL_M = 0.5


def ground_annulus(min_range_m: float, max_range_m: float) -> tuple[float, float]:
    """``(r_in, r_out)`` of eq. (8): the horizontal distances, metres, between which a
    levelled scanner at :data:`GROUND_INSTRUMENT_HEIGHT_M` returns points of the ground."""
    h = GROUND_INSTRUMENT_HEIGHT_M
    r_out = h * math.tan(math.radians(GROUND_MAX_INCIDENCE_DEG))
    r_out = min(r_out, math.sqrt(max(max_range_m**2 - h**2, 0.0)))
    r_in = h / math.tan(math.radians(-GROUND_ELEVATION_MIN_DEG))
    r_in = max(r_in, math.sqrt(max(min_range_m**2 - h**2, 0.0)))
    return r_in, r_out


@numba.njit(cache=True)
def _popcount(x: np.uint64) -> np.int64:
    """Number of set bits of a 64-bit word (SWAR)."""
    x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
    x = (x & np.uint64(0x3333333333333333)) + ((x >> np.uint64(2)) & np.uint64(0x3333333333333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return np.int64((x * np.uint64(0x0101010101010101)) >> np.uint64(56))


@numba.njit(cache=True)
def _common_bits(
    bits: NDArray[np.uint64],
    oi: NDArray[np.int64],
    oj: NDArray[np.int64],
    a: NDArray[np.int64],
    b: NDArray[np.int64],
) -> NDArray[np.int64]:
    """Cells set in both windows ``bits[a[k]]`` and ``bits[b[k]]``, per pair.

    ``bits[u]`` is viewer ``u``'s (W, nw) window of the global cell grid whose cell ``(0, 0)``
    is ``(oi[u], oj[u])``: row ``r`` is grid column ``oi + r``, bit ``c`` of the row (word
    ``c // 64``, bit ``c % 64``) grid row ``oj + c``. Per pair, the rows both windows hold are
    ANDed word by word, ``b``'s row shifted by the windows' offset, and popcounted."""
    n_rows, nw = bits.shape[1], bits.shape[2]
    out = np.zeros(len(a), np.int64)
    for k in range(len(a)):
        u, v = a[k], b[k]
        di, dj = oi[v] - oi[u], oj[v] - oj[u]
        if abs(di) >= n_rows or abs(dj) >= 64 * nw:
            continue
        c = np.int64(0)
        for r in range(max(0, di), min(n_rows, n_rows + di)):
            ru, rv = bits[u, r], bits[v, r - di]
            for w in range(nw):
                # bits of v's row at positions 64 w - dj .. 64 w - dj + 63 (zero outside)
                p = 64 * w - dj
                q, s = p >> 6, p & 63
                chunk = np.uint64(0)
                if 0 <= q < nw:
                    chunk = rv[q] >> np.uint64(s)
                if s > 0 and 0 <= q + 1 < nw:
                    chunk |= rv[q + 1] << np.uint64(64 - s)
                c += _popcount(ru[w] & chunk)
        out[k] = c
    return out


@numba.njit(cache=True)
def _window_bits(
    x0: NDArray[np.float64],
    y0: NDArray[np.float64],
    x1: NDArray[np.float64],
    y1: NDArray[np.float64],
    cx: NDArray[np.float64],
    cy: NDArray[np.float64],
    px: float,
    py: float,
    r_in: float,
    r_out: float,
    out: NDArray[np.uint64],
) -> None:
    """Pack into ``out`` (W, nw) the cells ``(r, c)`` whose centre ``(cx[r], cy[c])`` lies in
    the annulus (8) around ``(px, py)`` and inside the polygon of edges
    ``(x0, y0) -> (x1, y1)`` (all its rings; even-odd rule: a vertical ray up from the centre
    crosses an odd number of edges, each edge counted on the half-open span
    ``min(x0, x1) <= x < max(x0, x1)``)."""
    n_rows, n_cols = cx.shape[0], cy.shape[0]
    ys = np.empty(x0.shape[0])
    for r in range(n_rows):
        x = cx[r]
        nc = 0
        for e in range(x0.shape[0]):
            if (x0[e] > x) != (x1[e] > x):
                ys[nc] = y0[e] + (x - x0[e]) * (y1[e] - y0[e]) / (x1[e] - x0[e])
                nc += 1
        if nc == 0:
            continue
        for c in range(n_cols):
            rr = math.hypot(x - px, cy[c] - py)  # libm's hypot, as numpy.hypot
            if not (rr <= r_out and rr >= r_in):
                continue
            above = 0
            for t in range(nc):
                if ys[t] > cy[c]:
                    above += 1
            if above % 2 == 1:
                out[r, c >> 6] |= np.uint64(1) << np.uint64(c & 63)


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
    ``A_ab`` is the number of cells both see times the cell area (an AND and popcount of
    two bit windows per pair, :func:`_common_bits`):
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
    idx = occluder_index(site)
    half = int(math.ceil(r_out / c)) + 1
    width = 2 * half + 1
    nw = (width + 63) // 64
    slot = np.full(len(xy), -1, np.int64)
    slot[used] = np.arange(len(used))
    bits = np.zeros((len(used), width, nw), np.uint64)
    corner = np.zeros((len(used), 2), np.int64)
    for k, i in enumerate(used):
        i0, j0 = np.floor((xy[i] - lo) / c).astype(np.int64)
        corner[k] = i0 - half, j0 - half
        # each cell centre is tested against the annulus (8) and the viewshed polygon (cast
        # without its r_in hole: the annulus test removes those cells)
        poly = viewshed(site, xy[i], max_range_m=r_out, index=idx)
        if poly.is_empty:
            continue
        gi = np.arange(i0 - half, i0 + half + 1)  # window rows: grid columns
        gj = np.arange(j0 - half, j0 + half + 1)
        cx, cy = lo[0] + (gi + 0.5) * c, lo[1] + (gj + 0.5) * c
        ring = [shapely.get_coordinates(r) for r in shapely.get_rings(poly)]
        e0 = np.concatenate([q[:-1] for q in ring]).T.copy()
        e1 = np.concatenate([q[1:] for q in ring]).T.copy()
        _window_bits(
            e0[0], e0[1], e1[0], e1[1], cx, cy, xy[i, 0], xy[i, 1], r_in, r_out, bits[k]
        )  # fmt: skip
    pa, pb = slot[a[near]], slot[b[near]]
    out[near] = _common_bits(bits, corner[:, 0], corner[:, 1], pa, pb) * (c * c)
    return out


@numba.njit(cache=True)
def _eig2(a: float, b: float, c: float) -> tuple[float, float, float, float]:
    """Eigen-decomposition of the positive semi-definite ``[[a, b], [b, c]]``: ``(big,
    small, x, y)`` with ``(x, y)`` the unit eigenvector of ``small``; both eigenvalues
    clipped at 0.

    LAPACK's ``dlaev2`` (the 2x2 step of ``numpy.linalg.eigh``): the larger eigenvalue from
    ``(a + c + hypot(a - c, 2 b)) / 2``, the smaller as ``det / big`` in the form
    ``(acmx / big) acmn - (b / big) b`` (no cancellation at the scale of ``big``, so a nearly
    singular ``N`` keeps its small eigenvalue to relative precision), the rotation from the
    better conditioned of its two formulas."""
    sm, df, tb = a + c, a - c, b + b
    adf, ab = abs(df), abs(tb)
    acmx, acmn = (a, c) if abs(a) > abs(c) else (c, a)
    if adf > ab:
        rt = adf * math.sqrt(1.0 + (ab / adf) ** 2)
    elif adf < ab:
        rt = ab * math.sqrt(1.0 + (adf / ab) ** 2)
    else:
        rt = ab * math.sqrt(2.0)
    if sm > 0.0:
        rt1 = 0.5 * (sm + rt)
        rt2 = (acmx / rt1) * acmn - (b / rt1) * b
    else:
        rt1, rt2 = 0.5 * rt, -0.5 * rt
    cs = df + rt if df >= 0.0 else df - rt
    if abs(cs) > ab:
        ct = -tb / cs
        sn1 = 1.0 / math.sqrt(1.0 + ct * ct)
        cs1 = ct * sn1
    elif ab == 0.0:
        cs1, sn1 = 1.0, 0.0
    else:
        tn = -cs / tb
        cs1 = 1.0 / math.sqrt(1.0 + tn * tn)
        sn1 = tn * cs1
    if df >= 0.0:  # sgn1 == sgn2 (sm >= 0 for a PSD matrix): swap to rt1's eigenvector
        cs1, sn1 = -sn1, cs1
    big = max(rt1, 0.0)
    # (cs1, sn1) is rt1's eigenvector; rt2's is perpendicular to it
    return big, min(max(rt2, 0.0), big), -sn1, cs1


@numba.njit(cache=True)
def _pair_kernel(
    ri: NDArray[np.int64],
    rj: NDArray[np.int64],
    ln: NDArray[np.float64],
    wall: NDArray[np.int64],
    t0: NDArray[np.float64],
    t1: NDArray[np.float64],
    viewer: NDArray[np.int64],
    start: NDArray[np.float64],
    direction: NDArray[np.float64],
    normal: NDArray[np.float64],
    n_viewers: int,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Eqs. (2)-(5) per viewer pair ``a < b`` from the shared pieces ``k`` (the sorted
    positions ``ri[k]``, ``rj[k]`` of its two intervals, shared length ``ln[k]``; ``start``
    relative to the origin).

    Pieces are bucketed by ``a`` (a counting sort) to number the pairs (in order of first
    appearance) through a scratch index over ``b``; the sums are then added in sweep order,
    so each pair adds its pieces in the order of the reference ``bincount``. Per pair, in
    closed form (:func:`_eig2`), in ``N``'s eigenbasis
    ``h^T N^+ h = sum_k (e_k . h)^2 / lambda_k`` over the eigenvalues above ``1e-9`` of the
    largest. Returns ``(a, b, out)``, ``out`` of shape (P, 5): ``L``, ``lambda_t`` (4), the
    weak direction's ``x``, ``y``, and ``S`` (5)."""
    m = ri.shape[0]
    pa = np.empty(m, np.int64)
    pb = np.empty(m, np.int64)
    cnt = np.zeros(n_viewers + 1, np.int64)
    for k in range(m):
        u, v = viewer[ri[k]], viewer[rj[k]]
        if u > v:
            u, v = v, u
        pa[k], pb[k] = u, v
        cnt[u + 1] += 1
    for u in range(n_viewers):
        cnt[u + 1] += cnt[u]
    fill = cnt[:-1].copy()
    perm = np.empty(m, np.int64)
    for k in range(m):
        perm[fill[pa[k]]] = k
        fill[pa[k]] += 1
    slot = np.full(n_viewers, -1, np.int64)
    out_a = np.empty(m, np.int64)
    out_b = np.empty(m, np.int64)
    pid = np.empty(m, np.int64)
    n_pairs = 0
    for u in range(n_viewers):
        first = n_pairs
        for q in range(cnt[u], cnt[u + 1]):
            v = pb[perm[q]]
            if slot[v] < 0:
                slot[v] = n_pairs
                out_a[n_pairs] = u
                out_b[n_pairs] = v
                n_pairs += 1
            pid[perm[q]] = slot[v]
        for r in range(first, n_pairs):
            slot[out_b[r]] = -1
    sums = np.zeros((n_pairs, 7))  # L, N_xx, N_xy, N_yy, h_x, h_y, H_theta theta
    for k in range(m):
        p = pid[k]
        i, j = ri[k], rj[k]
        w = wall[j]
        mid = 0.5 * (t0[j] + min(t1[i], t1[j]))
        px = start[w, 0] + direction[w, 0] * mid
        py = start[w, 1] + direction[w, 1] * mid
        nx, ny = normal[w, 0], normal[w, 1]
        mc = px * ny - py * nx  # lever arm p x n at the piece's midpoint
        x = ln[k]
        sums[p, 0] += x
        sums[p, 1] += x * (nx * nx)  # (2)
        sums[p, 2] += x * nx * ny
        sums[p, 3] += x * (ny * ny)
        sums[p, 4] += x * nx * mc  # (3)
        sums[p, 5] += x * ny * mc
        sums[p, 6] += x * (mc * mc) + x**3.0 / 12.0
    out = np.empty((n_pairs, 5))
    for k in range(n_pairs):
        p, q, r = sums[k, 1], sums[k, 2], sums[k, 3]
        hx, hy = sums[k, 4], sums[k, 5]
        big, small, ex, ey = _eig2(p, q, r)
        tol = 1e-9 * max(big, 1e-300)
        schur = sums[k, 6]  # (5)
        if big > tol:
            schur -= (ey * hx - ex * hy) ** 2 / big  # strong axis (ey, -ex)
        if small > tol:
            schur -= (ex * hx + ey * hy) ** 2 / small
        out[k, 0] = sums[k, 0]
        out[k, 1] = small
        out[k, 2] = ex
        out[k, 3] = ey
        out[k, 4] = max(schur, 0.0)
    return out_a[:n_pairs], out_b[:n_pairs], out


@dataclass(frozen=True, slots=True, eq=False)
class PairGeometry:
    """Shared-wall geometry of every viewer pair ``a < b`` that shares wall (P pairs).

    Attributes
    ----------
    a, b : ndarray, shape (P,), int64
        Viewer indices, ``a < b``.
    shared_m : ndarray, shape (P,)
        Shared scanned wall length ``L_ab``, metres.
    translation_m : ndarray, shape (P,)
        ``lambda_t`` of eq. (4), metres.
    rotation_m : ndarray, shape (P,)
        ``lambda_r`` of eq. (6), metres.
    weak_direction : ndarray, shape (P, 2)
        Unit eigenvector of ``lambda_t``: the least constrained slide (site CRS).
    """

    a: NDArray[np.int64]
    b: NDArray[np.int64]
    shared_m: NDArray[np.float64]
    translation_m: NDArray[np.float64]
    rotation_m: NDArray[np.float64]
    weak_direction: NDArray[np.float64]

    def constrained(self, min_constraint_m: float) -> NDArray[np.bool_]:
        """The geometric half of criterion (7) per pair (1e-9 m tolerance)."""
        tol = 1e-9
        return (self.translation_m >= min_constraint_m - tol) & (
            self.rotation_m >= min_constraint_m - tol
        )

    def passes(self, min_overlap_m: float, min_constraint_m: float) -> NDArray[np.bool_]:
        """Criterion (7) per pair (same 1e-9 m tolerance as ``CoverProblem.edges``)."""
        return (self.shared_m >= min_overlap_m - 1e-9) & self.constrained(min_constraint_m)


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
    order = np.lexsort((vis.t0, vis.wall))
    w, t0, t1, v = vis.wall[order], vis.t0[order], vis.t1[order], vis.viewer[order]
    ri, rj, ln = sweep_pairs(w, t0, t1, v, rows=True)
    origin = walls.start.mean(axis=0) if len(walls.start) else np.zeros(2)
    # coordinates relative to the walls' mean start: m is a lever arm (5)
    start = np.ascontiguousarray(walls.start - origin)
    pa, pb, out = _pair_kernel(
        ri, rj, ln, w, t0, t1, v, start, np.ascontiguousarray(walls.direction),
        np.ascontiguousarray(walls.normal), vis.n_viewers,
    )  # fmt: skip
    order = np.argsort(pa * vis.n_viewers + pb)  # pairs sorted by (a, b)
    out = out[order]
    return PairGeometry(
        a=pa[order],
        b=pb[order],
        shared_m=out[:, 0],
        translation_m=out[:, 1],  # (4)
        rotation_m=out[:, 4] / (0.5 * max_range_m) ** 2,  # (6)
        weak_direction=out[:, 2:4],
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
    if registrability not in REGISTRABILITY:
        raise ParameterError(
            f"registrability must be one of {REGISTRABILITY}, got {registrability!r}."
        )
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
    drop_keys = geo.a[bad] * nv + geo.b[bad]  # sorted: the pairs are sorted by (a, b)
    key = lo_.astype(np.int64) * nv + hi_
    at = np.minimum(np.searchsorted(drop_keys, key), max(len(drop_keys) - 1, 0))
    drop = (coo.row != coo.col) & (drop_keys[at] == key if len(drop_keys) else False)
    keep = ~drop
    return sp.csr_matrix((coo.data[keep], (coo.row[keep], coo.col[keep])), shape=overlap_m.shape)


def warm_up() -> None:
    """Compile (or load from numba's on-disk cache) the kernels of ``geometry``: one pair of
    standpoints at a box. ``make setup`` runs it, so a first plan does not pay the compile."""
    from shapely.geometry import box

    from planner.coverage.overlap import pairwise_overlap
    from planner.coverage.visibility import compute_visibility
    from planner.params import PlanParameters
    from planner.site.model import site_from_metric

    site = site_from_metric([box(0, 0, 10, 10)], boundary=box(-30, -30, 40, 40))
    xy = np.array([[14.0, -4.0], [16.0, -6.0]])
    params = PlanParameters(max_range_m=30.0, registrability="geometry", min_constraint_m=0.1)
    vis = compute_visibility(site, xy, params)
    registrable_overlap(
        pairwise_overlap(vis), vis, site.walls, registrability="geometry",
        min_constraint_m=0.1, max_range_m=30.0, ground=(site, xy, 0.5, 1.0),
    )  # fmt: skip
