"""Valid lower bounds for the whole district, assembled from the tiles.

Two bounds; the district reports the larger (:func:`district_bound`). Both hold for every plan
``S`` in the sense of premise (P):

(P) ``S`` is a set of *reachable global grid candidates* that covers every target piece of
    every tile (a tile's target pieces are the pieces of its owned walls that some reachable
    candidate scans, less the ``min_gap_m`` slivers, :func:`planner.coverage.pieces.cover_problem`;
    the untiled planner's plans, plain or connected, and the stitched district plan are such
    sets).

Disjoint tiles (the old bound, :func:`global_bound`)
----------------------------------------------------
**Claim.** Let ``T*`` be a set of tiles whose regions are pairwise disjoint, and ``b_t`` a
lower bound of the *plain* set cover of tile ``t``'s target pieces over the candidates in its
region ``R_t``. Then every plan ``S`` has ``|S| >= sum_{t in T*} ceil(b_t)``.

**Proof.** Take ``t in T*`` and a target piece ``q`` of ``t``. ``S`` scans ``q`` from some
standpoint ``s``; ``s`` is a reachable grid candidate within ``max_range_m`` of ``q``, so ``s``
lies in ``R_t`` (the region is the hull of the tile and its walls grown by ``max_range_m``,
:mod:`planner.district.tiles`) and, being a global candidate inside ``R_t``, it is one of the
tile problem's candidates. Hence ``S ∩ R_t`` is a feasible plain cover of tile ``t``'s targets
and ``|S ∩ R_t| >= OPT_t >= ceil(b_t)`` (``OPT_t`` is an integer). Connectivity only adds
constraints, so this also holds when ``S`` is a connected network (whose restriction to
``R_t`` need not be connected — which is why the *plain* cover bound is used). The regions of
``T*`` are disjoint, so the sets ``S ∩ R_t`` are disjoint subsets of ``S`` and
``|S| >= sum_t |S ∩ R_t| >= sum_t ceil(b_t)``. ∎

:func:`disjoint_tiles` picks a disjoint family greedily (largest bound first).

LP duals assembled from the tiles (:func:`tile_duals`, :func:`lp_bound`)
------------------------------------------------------------------------
Each tile ``t`` solves the LP relaxation of the plain cover of its target pieces over its
undominated reachable candidates, restricted to the columns its presolve keeps (HiGHS,
:func:`planner.network.bounds.presolved_cover_dual`; the full LP cost half the tile time and
doubled the worker's memory on whole Helsinki) and keeps the dual ``y_tq >= 0`` of each
target piece ``q`` (only ``y_tq > 0`` is kept; any ``y >= 0`` is valid, step 4). A target
piece is a *group* of raw wall pieces with one scanner set (:mod:`planner.coverage.pieces`);
its raw pieces on the tile's owned walls have positive length.

**Claim.** With ``U_t(q)``, ``load``, ``m_tq`` and ``y'`` as in steps 1-3, every plan ``S``
has ``|S| >= ceil(Σ_{t,q} y'_tq − 1e-6)``.

1. *Touchers.* ``U_t(q)`` is the set of reachable global candidates one of whose exact
   visibility intervals overlaps an owned raw piece of ``q`` in positive length (in the
   pieces' tick of :data:`~planner.coverage.visibility.T_RESOLUTION_M`). Every plan meets it:
   that raw piece has positive length and lies on a target wall, ``S`` covers it (P), so some
   interval of some ``s ∈ S`` overlaps it. A candidate outside ``R_t`` sees no owned wall (it
   is farther than ``max_range_m``), so the tile computes ``U_t(q)`` exactly from the
   intervals of *all* its reachable candidates — the dominated ones that its set cover dropped
   included (:func:`tile_duals` reads their intervals; no dominance argument is needed). For
   an undominated candidate ``p`` (a row of the tile's cover) ``p ∈ U_t(q)`` iff ``p`` scans
   ``q``: raw pieces are cut at every row's interval ends, so a row overlapping a raw piece
   contains it, and a row scanning ``q`` contains all of ``q``'s raw pieces.
2. *Load.* For every reachable candidate ``p``:
   ``load(p) = Σ_t c_t(p)``, ``c_t(p) = Σ_{q : p ∈ U_t(q)} y_tq`` (the tiles' contributions;
   the tiles hold disjoint owned walls, each pair ``(t, q)`` is its own term).
3. *Scaling.* ``m_tq = max(1, max_{p ∈ U_t(q)} load(p))`` and ``y'_tq = y_tq / m_tq``.
4. *Dual feasibility for every candidate.* For every reachable global candidate ``p``,
   ``Σ_{(t,q) : p ∈ U_t(q)} y'_tq <= Σ_{(t,q) : p ∈ U_t(q)} y_tq / max(1, load(p))
   = load(p) / max(1, load(p)) <= 1`` (each ``m_tq >= max(1, load(p))`` as ``p ∈ U_t(q)``).
   A candidate in no ``U_t(q)`` has sum 0. Step 4 holds whatever the ``y_tq >= 0`` are: the
   tiles' LP optimality only makes the bound large, its validity does not depend on it.
5. *Weak duality.* For every plan ``S``:
   ``|S| >= Σ_{p ∈ S} Σ_{(t,q) : p ∈ U_t(q)} y'_tq = Σ_{(t,q)} y'_tq |S ∩ U_t(q)|
   >= Σ_{(t,q)} y'_tq`` (step 4, then step 1: ``|S ∩ U_t(q)| >= 1``); ``|S|`` is an integer,
   so ``|S| >= ceil(Σ y' − 1e-6)`` (the tolerance absorbs float rounding of the sums).
6. Connectivity only restricts ``S``; the maximum of two valid bounds is valid. ∎
7. *Re-optimised on the kept pieces.* Steps 1 and 5 need of ``y'`` only ``y' >= 0`` and step
   4's inequality for every reachable candidate. The driver knows, for every kept piece
   ``(t, q)``, all of ``U_t(q)``, hence every such inequality that involves a kept piece (a
   candidate touching none has the empty sum 0). So it solves
   ``max Σ y''  s.t.  Σ_{(t,q) : p ∈ U_t(q)} y''_tq <= 1`` for every listed candidate ``p``,
   ``y'' >= 0`` (HiGHS, the duals made feasible in floating point as
   :func:`planner.network.bounds.cover_lp_dual` does): the whole district's dual LP
   restricted to the kept pieces, of which ``y'`` is a feasible point, so ``Σ y'' >= Σ y'``
   when HiGHS solves it; ``y''`` replaces ``y'`` when its sum is larger, with the same
   bound argument (steps 4-5). ∎

Without the scaling the sum of the tile LPs over-counts: a candidate on a border that scans
pieces of two tiles is paid for by both (tests/test_district_bound.py, the hand-worked case).

*Independent check.* :func:`check_lp_bound` recomputes step 4 from the tiles' raw pairs as a
sparse product (a separate code path from :func:`lp_bound`'s segment maxima) and the tests
compare the assembled bound with the brute-force optimum of the untiled cover.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
import shapely
from numpy.typing import NDArray
from shapely.geometry import Polygon

from planner.coverage.pieces import position_keys
from planner.network.bounds import cover_lp_dual

#: Tolerance when rounding a solver bound up to an integer.
BOUND_TOL = 1e-6
#: Largest dual row sum :func:`check_lp_bound` accepts (float rounding of the scaled sums).
FEASIBILITY_TOL = 1e-9


def disjoint_tiles(regions: Sequence[Polygon], bounds: Sequence[float]) -> list[int]:
    """Indices of tiles with pairwise disjoint regions, greedily by decreasing bound.

    Parameters
    ----------
    regions : sequence of Polygon
        Candidate regions of the tiles (site CRS).
    bounds : sequence of float
        Each tile's plain-cover lower bound (number of standpoints).
    """
    b = np.asarray(bounds, float)
    if len(regions) != len(b):
        raise ValueError("disjoint_tiles: one bound per region is needed.")
    arr = np.array(list(regions), dtype=object)
    tree = shapely.STRtree(arr)
    taken: list[int] = []
    blocked = np.zeros(len(arr), bool)
    for i in np.argsort(-b, kind="stable"):
        if blocked[i] or not b[i] > 0:
            continue
        taken.append(int(i))
        blocked[tree.query(arr[i], predicate="intersects")] = True
    return sorted(taken)


def integer_bound(value: float) -> int:
    """``ceil(value)`` with a small tolerance (a bound of 3.0000001 proves 3, not 4)."""
    if not math.isfinite(value):
        return 0
    return max(0, math.ceil(value - BOUND_TOL))


def global_bound(regions: Sequence[Polygon], bounds: Sequence[float]) -> tuple[int, list[int]]:
    """The disjoint-tile lower bound and the tiles it sums (see the module docstring)."""
    ints = [integer_bound(v) for v in bounds]
    chosen = disjoint_tiles(regions, ints)
    return sum(ints[i] for i in chosen), chosen


# --- LP duals: the tile side ---------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class TileDuals:
    """A tile's share of the district LP bound (module docstring, steps 1-2), sparse.

    Attributes
    ----------
    y : ndarray, shape (k,), float64
        Dual ``y_tq > 0`` of each kept target piece (standpoints; feasible in the tile).
    group : ndarray, shape (k,), int64
        Column of each kept piece in the tile's cover (its target index).
    ptr : ndarray, shape (k + 1,), int64
        Touchers ``U_t(q)`` of piece ``i`` are ``cand[ptr[i]:ptr[i+1]]`` (sorted, unique).
    cand : ndarray, shape (nnz,), int32
        Row of ``ij`` of each toucher.
    ij : ndarray, shape (u, 2), int64
        Global grid indices (``xy = ij * grid_step_m``) of the reachable candidates that touch
        a kept piece: the candidates' global ids.
    lp_value : float
        ``Σ y``: the tile's LP bound as returned by HiGHS (before the district's scaling).
    seconds : float
        Wall-clock seconds of the LP and the touchers.
    """

    y: NDArray[np.float64]
    group: NDArray[np.int64]
    ptr: NDArray[np.int64]
    cand: NDArray[np.int32]
    ij: NDArray[np.int64]
    lp_value: float
    seconds: float = 0.0

    def __post_init__(self) -> None:
        k = len(self.y)
        if self.ptr.shape != (k + 1,) or int(self.ptr[-1]) != len(self.cand):
            raise ValueError("TileDuals: ptr must hold len(y) + 1 offsets ending at len(cand).")
        if self.group.shape != (k,):
            raise ValueError("TileDuals: one group per dual value is needed.")
        if np.any(self.y < 0) or (len(self.cand) and int(self.cand.max()) >= len(self.ij)):
            raise ValueError("TileDuals: y must be >= 0 and cand must index ij.")

    @property
    def nbytes(self) -> int:
        """Size of the arrays, bytes (what the tile result carries for the bound)."""
        arrays = (self.y, self.group, self.ptr, self.cand, self.ij)
        return int(sum(a.nbytes for a in arrays))

    @staticmethod
    def empty(lp_value: float = 0.0, seconds: float = 0.0) -> TileDuals:
        """No kept piece (still a valid share: it adds nothing)."""
        z = np.zeros(0)
        return TileDuals(z, np.zeros(0, np.int64), np.zeros(1, np.int64), np.zeros(0, np.int32),
                         np.zeros((0, 2), np.int64), lp_value, seconds)  # fmt: skip


def touchers(
    pieces: tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]],
    intervals: tuple[
        NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]
    ],
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Pairs ``(group, viewer)``: the viewer's interval overlaps a raw piece of the group.

    Parameters
    ----------
    pieces : (group, wall, t0, t1)
        Raw wall pieces (metres along the wall), pairwise disjoint on each wall.
    intervals : (viewer, wall, t0, t1)
        Visibility intervals (metres along the wall).

    Returns
    -------
    group, viewer : ndarray, shape (e,), int64
        Unique pairs, sorted by group then viewer. Overlap is positive length in ticks of
        :data:`~planner.coverage.visibility.T_RESOLUTION_M`, both sides keyed as the critical
        points are (:func:`planner.coverage.pieces.position_keys`).
    """
    g, pw, p0, p1 = pieces
    v, iw, i0, i1 = intervals
    a, b = position_keys(pw, p0), position_keys(pw, p1)
    order = np.argsort(a, kind="stable")
    a, b, g = a[order], b[order], np.asarray(g, np.int64)[order]
    k0, k1 = position_keys(iw, i0), position_keys(iw, i1)
    lo = np.searchsorted(b, k0, side="right")  # first piece ending after the interval's start
    hi = np.searchsorted(a, k1, side="left")  # pieces starting before its end: [0, hi)
    n = np.maximum(hi - lo, 0)
    rep = np.repeat(np.arange(len(k0)), n)
    offs = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    pg, pv = g[lo[rep] + offs], np.asarray(v, np.int64)[rep]
    if len(pg) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    pair = np.unique(np.stack([pg, pv], axis=1), axis=0)
    return pair[:, 0], pair[:, 1]


def tile_duals(
    cover: sp.csr_matrix | NDArray[np.float64],
    pieces: tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]],
    intervals: tuple[
        NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]
    ],
    ij: NDArray[np.int64],
    *,
    time_limit_s: float = 10.0,
) -> TileDuals:
    """The tile's LP dual and, per kept piece, its touchers' global ids (steps 1-2).

    Parameters
    ----------
    cover : scipy.sparse.csr_matrix, shape (m, r), bool, or ndarray, shape (r,)
        The tile's plain cover (undominated reachable candidates x target pieces), whose LP
        dual is solved here; or a dual ``y >= 0`` of it already (e.g.
        :func:`planner.network.bounds.presolved_cover_dual`).
    pieces : (group, wall, t0, t1)
        The raw pieces of the target pieces on the tile's owned walls; ``group`` is the column
        of ``cover`` (0..r-1), walls any consistent index (sub-site), metres.
    intervals : (viewer, wall, t0, t1)
        Visibility intervals of *every* reachable candidate of the region on owned walls
        (dominated ones included); ``viewer`` indexes ``ij``.
    ij : ndarray, shape (n, 2), int64
        Global grid indices of the viewers.
    time_limit_s : float
        HiGHS time limit (on expiry the share is empty: valid, only weaker).
    """
    t0 = time.perf_counter()
    if isinstance(cover, np.ndarray):
        y = np.clip(np.asarray(cover, float), 0.0, None)
    else:
        y = cover_lp_dual(cover, time_limit_s=time_limit_s)
    lp_value = float(y.sum())
    keep = np.flatnonzero(y > 0)
    if len(keep) == 0:
        return TileDuals.empty(lp_value, time.perf_counter() - t0)
    col = np.full(len(y), -1, np.int64)
    col[keep] = np.arange(len(keep))
    g, pw, p0, p1 = pieces
    sel = col[np.asarray(g, np.int64)] >= 0
    grp, viewer = touchers((col[g[sel]], pw[sel], p0[sel], p1[sel]), intervals)
    count = np.bincount(grp, minlength=len(keep))
    ptr = np.zeros(len(keep) + 1, np.int64)
    np.cumsum(count, out=ptr[1:])
    used, cand = np.unique(viewer, return_inverse=True)
    yk = np.where(count > 0, y[keep], 0.0)  # (a piece no candidate touches: never, but safe)
    return TileDuals(
        y=yk, group=keep.astype(np.int64), ptr=ptr, cand=cand.astype(np.int32).ravel(),
        ij=np.asarray(ij, np.int64)[used], lp_value=lp_value, seconds=time.perf_counter() - t0,
    )  # fmt: skip


# --- LP duals: the driver side -------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class LpBound:
    """The assembled district LP bound (module docstring, steps 2-5).

    Attributes
    ----------
    value : float
        ``Σ y'`` (standpoints).
    bound : int
        ``ceil(value − 1e-6)``.
    y : ndarray, shape (K,), float64
        Scaled duals ``y'`` of every tile's kept pieces, tiles in order.
    piece_tile : ndarray, shape (K,), int64
        Index (in the sequence given) of the tile of each piece.
    pair_piece, pair_cand : ndarray, shape (E,), int64
        Every ``(piece, candidate)`` touch pair; candidates are rows of ``ij``.
    ij : ndarray, shape (N, 2), int64
        Global grid indices of every candidate touching some kept piece.
    load : ndarray, shape (N,), float64
        ``load(p)`` of step 2 (before scaling).
    naive : float
        ``Σ_t Σ_q y_tq``, the unscaled sum of the tile LPs (not a valid bound in general).
    scaled_value : float
        ``Σ y'`` of step 3; ``value`` is the larger of it and step 7's ``Σ y''``.
    method : str
        ``"scaled"`` (step 3) or ``"reoptimised"`` (step 7): which one ``y`` is.
    seconds : float
        Driver seconds of the assembly (step 7's LP included).
    """

    value: float
    bound: int
    y: NDArray[np.float64]
    piece_tile: NDArray[np.int64]
    pair_piece: NDArray[np.int64]
    pair_cand: NDArray[np.int64]
    ij: NDArray[np.int64]
    load: NDArray[np.float64]
    naive: float
    scaled_value: float = 0.0
    method: str = "scaled"
    seconds: float = 0.0


def lp_bound(
    duals: Sequence[TileDuals | None], *, reoptimise: bool = True, time_limit_s: float = 60.0
) -> LpBound:
    """Assemble the tiles' duals into a dual of the whole district's plain cover (steps 2-5,
    and with ``reoptimise`` step 7 within ``time_limit_s``).

    ``None`` (a tile without duals, e.g. a cached result of older code) adds nothing.
    """
    t0 = time.perf_counter()
    parts = [(i, d) for i, d in enumerate(duals) if d is not None and len(d.y)]
    if not parts:
        z, zi = np.zeros(0), np.zeros(0, np.int64)
        return LpBound(0.0, 0, z, zi, zi, zi, np.zeros((0, 2), np.int64), z, 0.0)
    y = np.concatenate([d.y for _, d in parts])
    piece_tile = np.concatenate([np.full(len(d.y), i, np.int64) for i, d in parts])
    ij_all = np.concatenate([d.ij for _, d in parts])
    ij, inv = np.unique(ij_all, axis=0, return_inverse=True)
    inv = inv.ravel()
    p_off = np.cumsum([0] + [len(d.y) for _, d in parts])
    c_off = np.cumsum([0] + [len(d.ij) for _, d in parts])
    pair_piece = np.concatenate(
        [
            np.repeat(np.arange(len(d.y)), np.diff(d.ptr)) + p_off[k]
            for k, (_, d) in enumerate(parts)
        ]
    )
    pair_cand = np.concatenate(
        [inv[c_off[k] + d.cand.astype(np.int64)] for k, (_, d) in enumerate(parts)]
    )
    # step 2 (bincount with weights is float64; numpy's stubs say int)
    load = np.asarray(np.bincount(pair_cand, weights=y[pair_piece], minlength=len(ij)), float)
    m = np.ones(len(y))  # step 3: max(1, max load over the piece's touchers)
    np.maximum.at(m, pair_piece, load[pair_cand])
    touched = np.bincount(pair_piece, minlength=len(y)) > 0
    ys = np.where(touched, y / m, 0.0)
    scaled = float(ys.sum())
    best, method = ys, "scaled"
    if reoptimise:  # step 7
        a = sp.csr_matrix(
            (np.ones(len(pair_cand), bool), (pair_cand, pair_piece)), shape=(len(ij), len(y))
        )
        y7 = np.where(touched, cover_lp_dual(a, time_limit_s=time_limit_s), 0.0)
        if float(y7.sum()) > scaled:
            best, method = y7, "reoptimised"
    value = float(best.sum())
    return LpBound(
        value, integer_bound(value), best, piece_tile, pair_piece, pair_cand, ij, load,
        float(y.sum()), scaled, method, time.perf_counter() - t0,
    )  # fmt: skip


def check_lp_bound(lp: LpBound) -> float:
    """Largest dual row sum ``Σ_{(t,q) : p ∈ U_t(q)} y'_tq`` over all candidates (step 4).

    Computed as a sparse product of the touch pairs (not :func:`lp_bound`'s segment maxima).

    Raises
    ------
    ArithmeticError
        A row sum exceeds ``1 + FEASIBILITY_TOL``: the assembled duals are not feasible (a
        defect, please report it; the bound must not be used).
    """
    if len(lp.y) == 0:
        return 0.0
    a = sp.csr_matrix(
        (np.ones(len(lp.pair_cand)), (lp.pair_cand, lp.pair_piece)), shape=(len(lp.ij), len(lp.y))
    )
    worst = float(np.max(np.asarray(a @ lp.y)))
    if worst > 1.0 + FEASIBILITY_TOL:
        raise ArithmeticError(
            f"district LP bound: a candidate's dual row sum is {worst:.9f} > 1; the assembled "
            "duals are infeasible (a defect: please report it with the site)."
        )
    return worst


@dataclass(frozen=True, slots=True, eq=False)
class DistrictBound:
    """The district's reported bound: the larger of the two (module docstring).

    Attributes
    ----------
    bound : int
    method : str
        ``"lp-duals"`` or ``"disjoint-tiles"`` (the one that gave ``bound``; ties: lp-duals).
    disjoint_bound : int
    disjoint_tiles : list of int
        Tiles summed by the disjoint bound.
    lp : LpBound
    """

    bound: int
    method: str
    disjoint_bound: int
    disjoint_tiles: list[int]
    lp: LpBound

    def to_json(self) -> dict[str, Any]:
        """``solver.bound_method``, ``solver.disjoint_bound``, ``solver.lp_bound`` (integer),
        ``solver.lp_value`` (the dual's sum), ``solver.lp_scaled`` (step 3's sum),
        ``solver.lp_method`` (``scaled`` / ``reoptimised``), ``solver.lp_naive`` (unscaled sum
        of the tile LPs, not a bound), ``solver.lp_seconds`` (driver)."""
        return {
            "bound_method": self.method,
            "disjoint_bound": self.disjoint_bound,
            "lp_bound": self.lp.bound,
            "lp_value": round(self.lp.value, 4),
            "lp_scaled": round(self.lp.scaled_value, 4),
            "lp_method": self.lp.method,
            "lp_naive": round(self.lp.naive, 4),
            "lp_seconds": round(self.lp.seconds, 3),
        }


def district_bound(
    regions: Sequence[Polygon],
    cover_bounds: Sequence[float],
    duals: Sequence[TileDuals | None],
) -> DistrictBound:
    """Both bounds and the larger one (see the module docstring)."""
    if len(duals) != len(regions):
        raise ValueError("district_bound: one TileDuals (or None) per region is needed.")
    disjoint, chosen = global_bound(regions, cover_bounds)
    lp = lp_bound(duals)
    check_lp_bound(lp)
    method = "lp-duals" if lp.bound >= disjoint else "disjoint-tiles"
    return DistrictBound(max(lp.bound, disjoint), method, disjoint, chosen, lp)
