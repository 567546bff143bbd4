"""Critical points, wall pieces, the coverage relation and the overlap graph.

Per wall, the end points of every candidate's scanned intervals (the *critical points*) cut the
wall into pieces; on each piece the set of candidates that scan it is constant, so covering one
point per piece covers the continuous walls. Pieces with identical candidate sets are merged
(their lengths add) into *groups*; the coverage relation is a sparse candidates x groups matrix.

Merging uses a sweep over the critical points: each candidate gets two random 64-bit keys, and
a piece's signature is (sum of keys, sum of other keys, count) of the candidates scanning it,
accumulated with prefix sums (wrapping arithmetic). Two different sets share a signature with
probability about ``2**-128`` per pair. The members of each group are then listed exactly by a
second sweep that keeps the active set of candidates.

Overlap between two candidates is the total length of the groups both scan (every wall, targets
or not: ICP registers on any shared surface) = ``S diag(len) S^T``, computed sparsely so only
pairs that share a piece are ever formed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
import scipy.sparse as sp
import shapely
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry

from planner.coverage.grid import Candidates
from planner.coverage.overlap import dominated_viewers, pairwise_overlap
from planner.coverage.visibility import T_RESOLUTION_M, Visibility, compute_visibility
from planner.errors import ParameterError
from planner.network.problem import CoverProblem, scanned_columns
from planner.params import PlanParameters
from planner.site.model import Site
from planner.site.walls import Segments, Walls

_TICK_BITS = 40  # t in micrometres < 2**40 um = 1 100 km per wall


def position_keys(wall: NDArray[np.integer[Any]], t: NDArray[np.float64]) -> NDArray[np.int64]:
    """Positions along the walls as sortable integers ``wall << 40 | tick`` (``tick`` = ``t``
    in :data:`~planner.coverage.visibility.T_RESOLUTION_M`): the keys of the critical points
    (two positions with one key are one critical point), shape as ``t``.
    """
    ticks = np.round(np.asarray(t, float) / T_RESOLUTION_M).astype(np.int64)
    return (np.asarray(wall, np.int64) << _TICK_BITS) | ticks


@dataclass(frozen=True, slots=True, eq=False)
class Coverage:
    """Which candidate scans which part of which wall.

    Attributes
    ----------
    xy : ndarray, shape (n, 2)
        Viewer positions: the grid candidates, then any extra points (site CRS, metres).
    reachable : ndarray, shape (n,), bool
        Viewer may be chosen (in the walking component; extra points count as reachable).
    candidate : ndarray, shape (n,), int64
        Index into the :class:`~planner.coverage.grid.Candidates`, ``-1`` for extra points.
    visibility : Visibility
        Exact intervals of every viewer.
    piece_wall, piece_t0, piece_t1 : ndarray, shape (p,)
        Raw pieces between consecutive critical points (wall index, metres along the wall).
    piece_count : ndarray, shape (p,), int64
        Number of viewers scanning the piece.
    piece_group : ndarray, shape (p,), int64
        Merged group of the piece, ``-1`` when no viewer scans it.
    piece_reachable : ndarray, shape (p,), bool
        Some reachable viewer scans the piece.
    piece_target : ndarray, shape (p,), bool
        The piece lies on a target wall (inside the boundary).
    scan : scipy.sparse.csr_matrix, shape (n, g), bool
        ``scan[v, k]``: viewer ``v`` scans group ``k``.
    group_length_m, group_target_length_m : ndarray, shape (g,)
        Total (and on-target) length of each group, metres.
    """

    xy: NDArray[np.float64]
    reachable: NDArray[np.bool_]
    candidate: NDArray[np.int64]
    visibility: Visibility
    piece_wall: NDArray[np.int64]
    piece_t0: NDArray[np.float64]
    piece_t1: NDArray[np.float64]
    piece_count: NDArray[np.int64]
    piece_group: NDArray[np.int64]
    piece_reachable: NDArray[np.bool_]
    piece_target: NDArray[np.bool_]
    scan: sp.csr_matrix
    group_length_m: NDArray[np.float64]
    group_target_length_m: NDArray[np.float64]

    @property
    def piece_length_m(self) -> NDArray[np.float64]:
        return self.piece_t1 - self.piece_t0

    @property
    def wall_length_m(self) -> float:
        """Total target wall length, metres."""
        return float(self.piece_length_m[self.piece_target].sum())

    @property
    def unobservable_length_m(self) -> float:
        """Target wall length that no viewer anywhere in free space scans, metres."""
        m = self.piece_target & (self.piece_count == 0)
        return float(self.piece_length_m[m].sum())

    @property
    def unreachable_length_m(self) -> float:
        """Target wall length scanned only from unreachable pockets, metres."""
        m = self.piece_target & (self.piece_count > 0) & ~self.piece_reachable
        return float(self.piece_length_m[m].sum())

    @property
    def observable_length_m(self) -> float:
        m = self.piece_target & self.piece_reachable
        return float(self.piece_length_m[m].sum())

    def segments(self, mask: NDArray[np.bool_], walls_start: NDArray[np.float64],
                 walls_dir: NDArray[np.float64]) -> NDArray[np.float64]:  # fmt: skip
        """Pieces selected by ``mask`` merged along each wall, as ``(k, 4)`` x0, y0, x1, y1."""
        if not mask.any():
            return np.zeros((0, 4))
        w, t0, t1 = merge_runs(self.piece_wall[mask], self.piece_t0[mask], self.piece_t1[mask])
        p0 = walls_start[w] + walls_dir[w] * t0[:, None]
        p1 = walls_start[w] + walls_dir[w] * t1[:, None]
        return np.concatenate([p0, p1], axis=1)

    @property
    def has_matrices(self) -> bool:
        """Whether ``scan`` and ``visibility`` are present (not a :meth:`without_matrices`
        copy)."""
        return bool(self.scan.shape[1] == len(self.group_length_m))

    def without_matrices(self) -> Coverage:
        """This coverage without ``scan`` and the viewers' intervals, its large parts.

        The copy keeps the viewers and every piece and group array: enough for
        :func:`planner.plan.evaluate.evaluate_standpoints` (which recomputes the standpoints'
        own intervals), wall colouring and the route, not for :func:`cover_problem`. ``scan``
        becomes an empty ``(n, 0)`` matrix and ``visibility`` has no interval.
        """
        n = len(self.xy)
        z = np.zeros(0)
        zi = np.zeros(0, np.int64)
        return dataclasses.replace(
            self,
            scan=sp.csr_matrix(np.zeros((n, 0), dtype=bool)),
            visibility=Visibility(zi, zi, z, z, np.zeros(n + 1, np.int64)),
        )

    def observable_intervals(
        self,
    ) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
        """Observable target wall parts, merged: ``(wall, t0, t1)``."""
        m = self.piece_target & self.piece_reachable
        return merge_runs(self.piece_wall[m], self.piece_t0[m], self.piece_t1[m])

    def overlap(self, rows: NDArray[np.int64]) -> sp.csr_matrix:
        """Shared scanned length (metres) between viewers ``rows``, from the exact intervals."""
        return pairwise_overlap(self.visibility.subset(np.asarray(rows, np.int64)))


def merge_runs(
    wall: NDArray[np.int64], t0: NDArray[np.float64], t1: NDArray[np.float64]
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """Union of intervals per wall: returns sorted, disjoint, maximal ``(wall, t0, t1)``."""
    if len(wall) == 0:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
    order = np.lexsort((t0, wall))
    w, a, b = wall[order], t0[order], t1[order]
    # running max of ends within each wall
    out_w, out_a, out_b = [], [], []
    starts = np.flatnonzero(np.r_[True, w[1:] != w[:-1]])
    ends = np.r_[starts[1:], len(w)]
    for s, e in zip(starts, ends, strict=True):
        aa, bb = a[s:e], b[s:e]
        run_end = np.maximum.accumulate(bb)
        new = np.r_[True, aa[1:] > run_end[:-1] + 0.5 * T_RESOLUTION_M]
        idx = np.flatnonzero(new)
        out_a.append(aa[idx])
        out_b.append(run_end[np.r_[idx[1:] - 1, len(aa) - 1]])
        out_w.append(np.full(len(idx), w[s]))
    return (
        np.concatenate(out_w).astype(np.int64),
        np.concatenate(out_a),
        np.concatenate(out_b),
    )


def subtract_intervals(
    a: tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]],
    b: tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]],
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """``a - b`` for interval sets given as ``(wall, t0, t1)`` (each merged by wall)."""
    aw, a0, a1 = merge_runs(*a)
    bw, b0, b1 = merge_runs(*b)
    ow, o0, o1 = [], [], []
    bstart = np.searchsorted(bw, aw, side="left")
    bend = np.searchsorted(bw, aw, side="right")
    for k in range(len(aw)):
        cur, end = a0[k], a1[k]
        for j in range(bstart[k], bend[k]):
            if b1[j] <= cur:
                continue
            if b0[j] >= end:
                break
            if b0[j] > cur + 0.5 * T_RESOLUTION_M:
                ow.append(aw[k])
                o0.append(cur)
                o1.append(b0[j])
            cur = max(cur, b1[j])
            if cur >= end:
                break
        if cur < end - 0.5 * T_RESOLUTION_M:
            ow.append(aw[k])
            o0.append(cur)
            o1.append(end)
    return np.array(ow, np.int64), np.array(o0, float), np.array(o1, float)


@numba.njit(cache=True)
def _members(
    crit_n: int,
    ev_pos: NDArray[np.int64],
    ev_viewer: NDArray[np.int64],
    ev_add: NDArray[np.bool_],
    rep_piece: NDArray[np.int64],
    rep_ptr: NDArray[np.int64],
    n_viewers: int,
    out: NDArray[np.integer[Any]],
) -> None:
    """Sweep critical points in order; write the active viewers at each representative piece
    into ``out`` (shape ``(rep_ptr[-1],)``, int32 or int64).

    Events are sorted by position, removals before additions at equal positions. Piece ``j``
    lies between critical points ``j`` and ``j + 1``.
    """
    pos = np.full(n_viewers, -1, np.int64)
    active = np.empty(n_viewers, np.int64)
    size = 0
    e = 0
    r = 0
    n_ev = ev_pos.shape[0]
    n_rep = rep_piece.shape[0]
    for j in range(crit_n):
        while e < n_ev and ev_pos[e] == j:
            v = ev_viewer[e]
            if ev_add[e]:
                if pos[v] < 0:
                    pos[v] = size
                    active[size] = v
                    size += 1
            elif pos[v] >= 0:
                k = pos[v]
                last = active[size - 1]
                active[k] = last
                pos[last] = k
                pos[v] = -1
                size -= 1
            e += 1
        while r < n_rep and rep_piece[r] == j:
            s = rep_ptr[r]
            for k in range(size):
                out[s + k] = active[k]
            r += 1


def build_coverage(
    site: Site,
    params: PlanParameters,
    candidates: Candidates,
    *,
    extra_xy: NDArray[np.float64] | None = None,
    visibility: Visibility | None = None,
    seed: int = 0,
) -> Coverage:
    """Pieces, groups, coverage matrix for the candidates (plus extra viewers, e.g. pins).

    Parameters
    ----------
    site, params, candidates
        The site, scanner parameters and candidate grid.
    extra_xy : ndarray, shape (k, 2), optional
        More viewers (site CRS) appended after the grid candidates, counted as reachable.
    visibility : Visibility, optional
        Precomputed visibility of exactly these viewers (grid then extra).
    seed : int
        Seed of the random signature keys (any seed gives the same result with overwhelming
        probability).
    """
    extra = np.zeros((0, 2)) if extra_xy is None else np.atleast_2d(np.asarray(extra_xy, float))
    xy = np.concatenate([candidates.xy, extra]) if len(extra) else candidates.xy
    n = len(xy)
    reachable = np.concatenate([candidates.reachable, np.ones(len(extra), bool)])
    cand_idx = np.concatenate([np.arange(len(candidates)), -np.ones(len(extra), np.int64)])
    vis = compute_visibility(site, xy, params) if visibility is None else visibility
    if vis.n_viewers != n:
        raise ParameterError("build_coverage: visibility does not match the viewers.")
    walls = site.walls
    pc = _pieces(vis, walls, n, seed)
    group, rep_piece, rep_count = _groups(pc)
    n_groups = len(rep_piece)
    rep_ptr = np.concatenate([[0], np.cumsum(rep_count)]).astype(np.int64)
    members = _group_members(vis, pc, rep_piece, rep_ptr, n)
    # int32 indices whenever they fit (scipy's own choice): the matrix holds one entry per
    # (viewer, group) pair, 51 M on a 300 m city box, so int64 would double its peak
    ptr: NDArray[np.integer[Any]] = rep_ptr.astype(members.dtype)
    csc = sp.csc_matrix((np.ones(len(members), bool), members, ptr), shape=(n, n_groups))
    del members, ptr
    scan = csc.tocsr()
    del csc
    scanned = pc.count > 0
    length = pc.t1 - pc.t0
    target = walls.target[pc.wall]
    # bincount with weights is float64 (numpy's stubs say int): asarray only fixes the type
    glen = np.asarray(
        np.bincount(group[scanned], weights=length[scanned], minlength=n_groups), np.float64
    )
    gtl = np.asarray(
        np.bincount(
            group[scanned], weights=np.where(target, length, 0.0)[scanned], minlength=n_groups
        ),
        np.float64,
    )
    reach_groups = scanned_columns(scan, reachable)
    p_reach = np.zeros(len(pc.first), bool)
    p_reach[scanned] = reach_groups[group[scanned]]
    return Coverage(
        xy=xy,
        reachable=reachable,
        candidate=cand_idx.astype(np.int64),
        visibility=vis,
        piece_wall=pc.wall.astype(np.int64),
        piece_t0=pc.t0,
        piece_t1=pc.t1,
        piece_count=pc.count.astype(np.int64),
        piece_group=group,
        piece_reachable=p_reach,
        piece_target=target,
        scan=scan,
        group_length_m=glen,
        group_target_length_m=gtl,
    )


@dataclass(frozen=True, slots=True, eq=False)
class _Pieces:
    """Critical points of all walls and the pieces between consecutive ones.

    ``crit`` (c,) sorted unique keys ``wall << _TICK_BITS | tick`` (tick = t in
    :data:`T_RESOLUTION_M`); ``i0``/``i1`` (k,) position in ``crit`` of each visibility
    interval's start/end; per piece (p,): ``first`` (its first critical point), ``wall``,
    ``t0``/``t1`` (metres), ``count`` (viewers scanning it) and ``sig`` (p, 3) its signature
    (two random-key sums over its viewers, and the count).
    """

    crit: NDArray[np.int64]
    i0: NDArray[np.int64]
    i1: NDArray[np.int64]
    first: NDArray[np.int64]
    wall: NDArray[np.int64]
    t0: NDArray[np.float64]
    t1: NDArray[np.float64]
    count: NDArray[np.int64]
    sig: NDArray[np.int64]


def _pieces(vis: Visibility, walls: Walls, n: int, seed: int) -> _Pieces:
    """Critical points as integer keys, and piece signatures by prefix sums of random keys."""
    nw = len(walls)
    wl_tick = np.round(walls.length / T_RESOLUTION_M).astype(np.int64)
    k0, k1 = position_keys(vis.wall, vis.t0), position_keys(vis.wall, vis.t1)
    wall_ids = np.arange(nw, dtype=np.int64)
    crit = np.unique(
        np.concatenate([k0, k1, wall_ids << _TICK_BITS, (wall_ids << _TICK_BITS) | wl_tick])
    )
    cw = crit >> _TICK_BITS
    ct = (crit & ((1 << _TICK_BITS) - 1)).astype(np.float64) * T_RESOLUTION_M
    is_piece = np.r_[cw[1:] == cw[:-1], False]  # piece j between crit j and j+1
    i0 = np.searchsorted(crit, k0)
    i1 = np.searchsorted(crit, k1)
    rng = np.random.default_rng(seed)
    r1 = rng.integers(0, 2**63, size=n, dtype=np.int64).astype(np.uint64)
    r2 = rng.integers(0, 2**63, size=n, dtype=np.int64).astype(np.uint64)
    m = len(crit)
    h1 = np.zeros(m, np.uint64)
    h2 = np.zeros(m, np.uint64)
    cnt = np.zeros(m, np.int64)
    with np.errstate(over="ignore"):
        np.add.at(h1, i0, r1[vis.viewer])
        np.add.at(h1, i1, (~r1[vis.viewer]) + np.uint64(1))  # two's complement negation
        np.add.at(h2, i0, r2[vis.viewer])
        np.add.at(h2, i1, (~r2[vis.viewer]) + np.uint64(1))
        h1 = np.cumsum(h1, dtype=np.uint64)
        h2 = np.cumsum(h2, dtype=np.uint64)
    np.add.at(cnt, i0, 1)
    np.add.at(cnt, i1, -1)
    cnt = np.cumsum(cnt)
    pj = np.flatnonzero(is_piece)
    sig = np.stack([h1[pj].view(np.int64), h2[pj].view(np.int64), cnt[pj]], axis=1)
    return _Pieces(crit, i0, i1, pj, cw[pj], ct[pj], ct[pj + 1], cnt[pj], sig)


def _groups(
    pc: _Pieces,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Scanned pieces with equal signatures form a group, numbered along the walls.

    Returns ``group`` (p,) (-1: not scanned), and per group its representative piece (the
    first along the walls, an index into ``pc.first``) and its number of viewers.
    """
    scanned = pc.count > 0
    group = np.full(len(pc.first), -1, np.int64)
    if not scanned.any():
        return group, np.zeros(0, np.int64), np.zeros(0, np.int64)
    uniq, first, inv = np.unique(pc.sig[scanned], axis=0, return_index=True, return_inverse=True)
    group[scanned] = inv.ravel()
    rep_local = np.flatnonzero(scanned)[first]  # representative piece (index into pc.first)
    # Number groups in the order of their representative piece along the walls.
    order_rep = np.argsort(pc.first[rep_local], kind="stable")
    relabel = np.empty(len(uniq), np.int64)
    relabel[order_rep] = np.arange(len(uniq))
    group[scanned] = relabel[group[scanned]]
    return group, rep_local[order_rep], pc.count[rep_local][order_rep]


def _group_members(
    vis: Visibility,
    pc: _Pieces,
    rep_piece: NDArray[np.int64],
    rep_ptr: NDArray[np.int64],
    n: int,
) -> NDArray[np.integer[Any]]:
    """Viewers of each group (CSC row indices, group ``g`` at ``rep_ptr[g]:rep_ptr[g+1]``;
    int32 when the viewers and the entries fit, else int64).

    One sweep over the interval start/end events along the critical points, reading the
    active viewers at each group's representative piece.
    """
    ev_pos = np.concatenate([pc.i1, pc.i0])
    ev_add = np.concatenate([np.zeros(len(pc.i1), bool), np.ones(len(pc.i0), bool)])
    ev_viewer = np.concatenate([vis.viewer, vis.viewer])
    ev_order = np.lexsort((ev_add, ev_pos))  # removals first at equal positions
    small = max(n, int(rep_ptr[-1])) < np.iinfo(np.int32).max
    out: NDArray[np.integer[Any]] = np.empty(int(rep_ptr[-1]), np.int32 if small else np.int64)
    _members(
        len(pc.crit),
        ev_pos[ev_order],
        ev_viewer[ev_order],
        ev_add[ev_order],
        pc.first[rep_piece],
        rep_ptr,
        n,
        out,
    )
    return out


def cover_problem(
    coverage: Coverage,
    params: PlanParameters,
    *,
    n_walls: int,
    pinned: NDArray[np.int64] | None = None,
    forbid: BaseGeometry | None = None,
    reduce: bool = True,
    walls: Segments | None = None,
    overlap: bool = True,
) -> CoverProblem:
    """The set-cover input: reachable, undominated viewers and the observable pieces.

    Parameters
    ----------
    coverage : Coverage
    params : PlanParameters
        Uses ``min_overlap_m`` and ``min_gap_m``: groups whose target pieces all lie in runs of
        short pieces adding up to less than ``min_gap_m`` are not targets
        (:mod:`planner.coverage.slivers`).
    n_walls : int
        ``len(site.walls)``.
    pinned : ndarray of int, optional
        Viewer indices (rows of ``coverage``) that must be chosen (kept even if dominated).
    forbid : shapely geometry, optional
        Areas where no standpoint may be chosen (pinned viewers are kept).
    reduce : bool
        Drop dominated candidates (exact for the plain and the connected cover, see
        :mod:`planner.coverage.overlap`).
    walls : Segments, optional
        The site's walls (``site.walls``): lets sliver runs continue around building corners.
    overlap : bool
        ``False``: ``overlap_m`` holds only its diagonal (each candidate's scanned length, the
        same values), no pair: for a plain cover, which never reads the pairs (13.2 M of them,
        151 MiB, on Helsinki 300 m). Connectivity, registrability and the survey-time objective
        need them.
    """
    from planner.coverage.slivers import required_groups

    if not coverage.has_matrices:
        raise ParameterError(
            "cover_problem needs the full coverage, but this one was made without its matrices "
            "(Coverage.without_matrices, e.g. a plan's slim copy): build it again with "
            "planner.pipeline.prepare."
        )
    keep = coverage.reachable.copy()
    pinned = np.zeros(0, np.int64) if pinned is None else np.asarray(pinned, np.int64)
    if forbid is not None and not forbid.is_empty:
        keep &= ~shapely.contains_xy(forbid, coverage.xy[:, 0], coverage.xy[:, 1])
    if reduce:
        keep &= ~dominated_viewers(coverage.visibility, n_walls, allowed=keep)
    keep[pinned] = True
    rows = np.flatnonzero(keep).astype(np.int64)
    # The overlap first: its build's scratch (the forward pairs, part of their transpose and
    # the upper triangle) is freed before the row subset of the scan matrix is made.
    vis = coverage.visibility.subset(rows)
    overlap_m = pairwise_overlap(vis) if overlap else sp.diags(vis.scanned_length()).tocsr()
    del vis
    scan = coverage.scan[rows].tocsr()
    scanned = scanned_columns(scan)
    required = required_groups(coverage, params.min_gap_m, walls=walls)
    targets = np.flatnonzero(scanned & (coverage.group_target_length_m > 0) & required).astype(
        np.int64
    )
    row_of = np.full(len(coverage.xy), -1, np.int64)
    row_of[rows] = np.arange(len(rows))
    return CoverProblem(
        xy=coverage.xy[rows],
        candidate=rows,
        scan=scan,
        piece_length_m=coverage.group_length_m,
        piece_target_length_m=coverage.group_target_length_m,
        targets=targets,
        overlap_m=overlap_m,
        min_overlap_m=params.min_overlap_m,
        pinned=row_of[pinned],
    )
