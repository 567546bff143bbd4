"""Geometric registrability of two standpoints: do their shared walls fix the planar pose?

The paper's criterion is the shared scanned wall **length** ``L_uv >= min_overlap_m``. Length
alone does not say whether ICP can align the two scans: 50 m of one straight facade lets the
scans slide along it, while 15 m split over two perpendicular walls fixes them. With
``registrability: geometry`` an overlap edge also needs the shared walls to constrain the
three planar degrees of freedom (x, y and heading; the ground fixes z, roll and pitch).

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

Computation: one sweep per wall over the intervals sorted by start (as
:func:`planner.coverage.overlap.pairwise_overlap`) lists every intersecting interval pair
with its wall; the six sums of (2)-(3) are accumulated per viewer pair by sparse
(``bincount``) reductions -- only pairs that share a wall are ever touched. Coordinates are
taken relative to the walls' mean start point (``m`` is a lever arm: CRS coordinates would
cancel catastrophically in (5); ``S`` does not depend on that origin).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from planner.coverage.visibility import Visibility
from planner.errors import ParameterError
from planner.site.walls import Walls

#: Registrability criteria (``parameters.registrability``).
REGISTRABILITY = ("length", "geometry")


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
) -> sp.csr_matrix:
    """The overlap matrix the network consumes, with pairs failing (7) removed.

    Under ``length`` the matrix is returned unchanged (the paper). Under ``geometry`` an
    off-diagonal entry survives iff its pair passes the geometric half of (7) (so the
    connectivity analysis can still lower the length threshold to find the largest
    connectable ``min_overlap_m``); the diagonal (each viewer's own
    scanned length) is kept. ``CoverProblem.edges`` (``overlap_m >= min_overlap_m``) then
    yields exactly the edges of (7), and the MILP, greedy, presolve and connectivity analysis
    run unchanged on it.
    """
    if registrability not in REGISTRABILITY:
        raise ParameterError(
            f"registrability must be one of {REGISTRABILITY}, got {registrability!r}."
        )
    if registrability == "length":
        return overlap_m
    geo = pair_geometry(vis, walls, max_range_m=max_range_m)
    bad = ~geo.constrained(min_constraint_m)  # the length half is CoverProblem.edges' job
    coo = overlap_m.tocoo()
    nv = overlap_m.shape[0]
    lo_, hi_ = np.minimum(coo.row, coo.col), np.maximum(coo.row, coo.col)
    drop_keys = geo.a[bad] * nv + geo.b[bad]
    drop = np.isin(lo_.astype(np.int64) * nv + hi_, drop_keys) & (coo.row != coo.col)
    keep = ~drop
    return sp.csr_matrix((coo.data[keep], (coo.row[keep], coo.col[keep])), shape=overlap_m.shape)
