"""Sliver tolerance (``min_gap_m``): which wall pieces a plan may leave uncovered.

The contract: a plan may leave observable wall uncovered only in *maximal contiguous stretches*
each shorter than ``min_gap_m`` (``0`` = cover everything exactly). Exempting every piece shorter
than ``min_gap_m`` would be wrong: several adjacent short pieces could then all stay uncovered
and add up to a longer gap. The rule used here is exact and conservative:

1. A piece is *short* when it is an observable target piece shorter than ``min_gap_m``.
2. Short pieces that touch (consecutive along a wall, or the end pieces of two walls meeting at
   a common end point within :data:`JOINT_TOL_M`, i.e. around a building corner) form *runs*
   (connected components of the touching relation).
3. A piece is exempt iff it lies in a run whose total length is ``< min_gap_m``.

Every other observable piece must be covered. Then any uncovered stretch lies inside one run
(its neighbours outside the run are covered, or not observable, which ends a stretch), so it is
shorter than ``min_gap_m``. Runs of short pieces that add up to ``min_gap_m`` or more are
required in full (a valid but possibly not the smallest relaxation). The independent check in
:mod:`planner.plan.evaluate` measures the stretches a plan actually leaves from exact intervals.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from planner.coverage.pieces import Coverage
from planner.site.walls import Segments

#: Two wall end points closer than this (metres) are one joint (a building corner).
JOINT_TOL_M = 1e-6


def wall_joints(walls: Segments) -> NDArray[np.int64]:
    """Pairs of wall ends that meet, shape (j, 2, 2): ``[[wall_a, end_a], [wall_b, end_b]]``
    with ``end`` 0 = start, 1 = end."""
    n = len(walls)
    if n == 0:
        return np.zeros((0, 2, 2), np.int64)
    ends = np.vstack([walls.start, walls.end])  # row r: wall r % n, end r // n
    pairs = cKDTree(ends).query_pairs(JOINT_TOL_M, output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros((0, 2, 2), np.int64)
    return np.stack([pairs % n, pairs // n], axis=-1).astype(np.int64)


def exempt_pieces(
    coverage: Coverage, min_gap_m: float, *, walls: Segments | None = None
) -> NDArray[np.bool_]:
    """Raw pieces the plan may leave uncovered (rules 1-3 of the module docstring), shape (p,).

    Parameters
    ----------
    coverage : Coverage
    min_gap_m : float
        Longest uncovered stretch allowed is anything ``< min_gap_m``, metres; 0 exempts nothing.
    walls : Segments, optional
        The site's walls, to join runs around corners. Without them a run touching a wall end is
        never exempt (still correct, only stricter).
    """
    p = len(coverage.piece_wall)
    if min_gap_m <= 0 or p == 0:
        return np.zeros(p, dtype=bool)
    length = coverage.piece_length_m
    short = coverage.piece_target & coverage.piece_reachable & (length < min_gap_m)
    w = coverage.piece_wall
    order = np.lexsort((coverage.piece_t0, w))
    ws = w[order]
    same = ws[1:] == ws[:-1]
    a, b = order[:-1][same], order[1:][same]  # consecutive pieces on one wall
    first = order[np.r_[True, ~same]]  # first / last piece of each wall (with pieces)
    last = order[np.r_[~same, True]]
    at_end = np.zeros(p, dtype=bool)
    if walls is None:
        at_end[first] = at_end[last] = True
    else:
        piece_at = np.full((len(walls), 2), -1, np.int64)
        piece_at[w[first], 0] = first
        piece_at[w[last], 1] = last
        j = wall_joints(walls)
        if len(j):
            pa = piece_at[j[:, 0, 0], j[:, 0, 1]]
            pb = piece_at[j[:, 1, 0], j[:, 1, 1]]
            ok = (pa >= 0) & (pb >= 0)
            a, b = np.r_[a, pa[ok]], np.r_[b, pb[ok]]
    link = short[a] & short[b]
    adj = sp.coo_matrix((np.ones(int(link.sum())), (a[link], b[link])), shape=(p, p))
    _, label = connected_components(adj, directed=False)
    total = np.bincount(label, weights=np.where(short, length, 0.0))
    blocked = np.bincount(label, weights=at_end.astype(float)) > 0  # walls=None only
    return short & (total[label] < min_gap_m) & ~blocked[label]


def required_groups(
    coverage: Coverage, min_gap_m: float, *, walls: Segments | None = None
) -> NDArray[np.bool_]:
    """Groups (columns of ``coverage.scan``) holding a target piece that must be covered: an
    observable piece that is not exempt, shape (g,)."""
    g = coverage.scan.shape[1]
    need = coverage.piece_target & ~exempt_pieces(coverage, min_gap_m, walls=walls)
    need &= coverage.piece_group >= 0
    out = np.zeros(g, dtype=bool)
    out[coverage.piece_group[need]] = True
    return out
