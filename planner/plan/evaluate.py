"""Independent evaluation of any set of standpoints (``planner check``, and every written plan).

Coverage and connectivity are recomputed here from the **exact intervals** of the standpoints
themselves (a fresh :func:`~planner.coverage.visibility.compute_visibility` call), never from a
solver's
variables: the observable wall is the union of what the reachable grid candidates scan, and the
standpoints' union of intervals is subtracted from it interval by interval.

Slivers (``min_gap_m``): the uncovered intervals are chained into maximal contiguous stretches
(intervals on one wall are already maximal; intervals on two walls whose end points coincide
within :data:`JOIN_TOL_M`, around a building corner, are one stretch). A stretch shorter than
``min_gap_m`` is an *ignored sliver*; every other stretch is *uncovered*. This is measured here,
independently of the piece runs the cover model exempts (:mod:`planner.coverage.slivers`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
import shapely
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from planner.coverage.overlap import pairwise_overlap
from planner.coverage.pieces import Coverage, merge_runs, subtract_intervals
from planner.coverage.registrability import registrable_overlap
from planner.coverage.visibility import compute_visibility
from planner.params import PlanParameters
from planner.plan.links import LinkGeometry, link_geometry, link_lines, rigid_groups
from planner.site.model import Site

if TYPE_CHECKING:
    from planner.plan.model import Plan

#: A standpoint closer than ``clearance_m - CLEARANCE_TOL_M`` to a building breaks clearance.
CLEARANCE_TOL_M = 1e-3
#: Uncovered intervals whose end points are closer than this (metres) form one stretch.
JOIN_TOL_M = 1e-6


@dataclass(frozen=True, slots=True, eq=False)
class Evaluation:
    """What a set of standpoints achieves.

    Attributes
    ----------
    xy : ndarray, shape (k, 2)
        The standpoints (site CRS, metres).
    wall_length_m, unobservable_length_m, unreachable_length_m, observable_length_m : float
        Target wall totals, metres (as in the plan format).
    covered_length_m : float
        Observable target wall scanned by at least one standpoint, metres (exact: slivers
        count as not covered).
    uncovered : ndarray, shape (u, 4)
        Observable wall no standpoint scans, in stretches of at least ``min_gap_m``:
        ``x0, y0, x1, y1`` (site CRS), one row per wall interval.
    uncovered_wall : ndarray, shape (u,), int64
        Wall index of each uncovered interval.
    slivers : ndarray, shape (s, 4)
        Unscanned observable wall in maximal stretches shorter than ``min_gap_m`` (ignored
        slivers), one row per wall interval.
    sliver_count : int
        Number of ignored sliver stretches (a stretch around a corner has two rows).
    overlap_m : ndarray, shape (k, k)
        Shared scanned length between standpoints (all walls), metres; diagonal = own total.
    edges : ndarray, shape (e, 2), int64
        Pairs with overlap >= ``min_overlap_m`` (and, with ``registrability: geometry``, shared
        walls that fix the pose: :mod:`planner.coverage.registrability`).
    components : list of ndarray
        Connected components of the overlap graph (standpoint indices), largest first.
    clearance_violations : list of (int, str)
        Standpoints that break clearance / stand in a building, a restricted area or outside
        the boundary, with the reason.
    unobservable, unreachable : ndarray, shape (q, 4)
        Target wall stretches no free-space candidate scans / only pocket candidates scan.
    links : LinkGeometry or None
        The shared-wall geometry of each edge (:mod:`planner.plan.links`), row ``j`` for
        ``edges[j]``; None where it was not computed.
    """

    xy: NDArray[np.float64]
    wall_length_m: float
    unobservable_length_m: float
    unreachable_length_m: float
    observable_length_m: float
    covered_length_m: float
    uncovered: NDArray[np.float64]
    uncovered_wall: NDArray[np.int64]
    slivers: NDArray[np.float64]
    sliver_count: int
    overlap_m: NDArray[np.float64]
    edges: NDArray[np.int64]
    components: list[NDArray[np.int64]]
    clearance_violations: list[tuple[int, str]]
    unobservable: NDArray[np.float64]
    unreachable: NDArray[np.float64]
    links: LinkGeometry | None = None

    @property
    def coverage_pct(self) -> float:
        """Covered share of the observable wall, percent."""
        if self.observable_length_m <= 0:
            return 100.0
        return 100.0 * self.covered_length_m / self.observable_length_m

    @property
    def uncovered_length_m(self) -> float:
        """Length of the uncovered stretches (slivers excluded), metres."""
        return float(np.hypot(*(self.uncovered[:, 2:] - self.uncovered[:, :2]).T).sum())

    @property
    def sliver_length_m(self) -> float:
        """Length of the ignored slivers, metres."""
        return float(np.hypot(*(self.slivers[:, 2:] - self.slivers[:, :2]).T).sum())

    @property
    def coverage_pct_ignoring_slivers(self) -> float:
        """Covered share of the observable wall counting ignored slivers as covered, percent."""
        if self.observable_length_m <= 0:
            return 100.0
        return 100.0 * (self.covered_length_m + self.sliver_length_m) / self.observable_length_m

    @property
    def connected(self) -> bool:
        return len(self.components) <= 1

    def summary(self, crs: str, *, max_stretches: int = 10, more_hint: str = "") -> str:
        """A short human summary (lines of text; coordinates in ``crs``, lengths in metres).

        At most ``max_stretches`` uncovered stretches are listed (the rest are counted, followed
        by ``more_hint``, e.g. where the full list is).
        """
        return "\n".join(
            [f"{len(self.xy)} standpoints ({crs})"]
            + coverage_lines(
                coverage_pct=self.coverage_pct,
                covered_length_m=self.covered_length_m,
                observable_length_m=self.observable_length_m,
                unobservable_length_m=self.unobservable_length_m,
                unreachable_length_m=self.unreachable_length_m,
                sliver_count=self.sliver_count,
                sliver_length_m=self.sliver_length_m,
                coverage_pct_ignoring_slivers=self.coverage_pct_ignoring_slivers,
                uncovered=self.uncovered,
                uncovered_length_m=self.uncovered_length_m,
                n_edges=len(self.edges),
                components=[c.tolist() for c in self.components],
                clearance_violations=self.clearance_violations,
                max_stretches=max_stretches,
                more_hint=more_hint,
            )
            + self._link_lines()
        )

    def _link_lines(self) -> list[str]:
        lg = self.links
        if lg is None:
            return []
        return link_lines(
            np.arange(len(self.xy)), self.edges, lg, lg.rigid_groups,
            min_constraint_m=lg.min_constraint_m, min_ground_m2=lg.min_ground_m2,
        )  # fmt: skip


def coverage_lines(
    *,
    coverage_pct: float,
    covered_length_m: float,
    observable_length_m: float,
    unobservable_length_m: float,
    unreachable_length_m: float,
    sliver_count: int,
    sliver_length_m: float,
    coverage_pct_ignoring_slivers: float,
    uncovered: NDArray[np.float64],
    uncovered_length_m: float,
    n_edges: int,
    components: Sequence[Sequence[int]],
    clearance_violations: Sequence[tuple[int, str]],
    max_stretches: int = 10,
    more_hint: str = "",
) -> list[str]:
    """The coverage and overlap-graph lines of :meth:`Evaluation.summary` (and of a plan's
    summary, :func:`plan_summary`): one wording for ``planner check`` and ``planner plan``."""
    lines = [
        f"coverage of observable walls: {coverage_pct:.1f} % "
        f"({covered_length_m:.1f} of {observable_length_m:.1f} m; "
        f"unobservable {unobservable_length_m:.1f} m, unreachable "
        f"{unreachable_length_m:.1f} m)",
        f"ignoring slivers (stretches < min_gap_m: {sliver_count}, "
        f"{1000 * sliver_length_m:.0f} mm): {coverage_pct_ignoring_slivers:.2f} %",
        f"uncovered stretches: {len(uncovered)} ({uncovered_length_m:.1f} m)",
    ]
    for x0, y0, x1, y1 in np.asarray(uncovered, float).reshape(-1, 4)[:max_stretches]:
        lines.append(f"  ({x0:.2f}, {y0:.2f}) -> ({x1:.2f}, {y1:.2f})")
    if len(uncovered) > max_stretches:
        lines.append(f"  ... {len(uncovered) - max_stretches} more{more_hint}")
    connected = len(components) <= 1
    lines.append(
        f"overlap graph: {n_edges} edges, {len(components)} component(s)"
        + ("" if connected else " — NOT registrable as one network")
    )
    if not connected:
        for c in components:
            lines.append(f"  component: standpoints {list(c)}")
    for i, why in clearance_violations:
        lines.append(f"standpoint {i} {why}")
    return lines


def plan_summary(plan: Plan) -> str:
    """A short human summary of a plan (``planner plan`` prints it): the solver's line, then
    the coverage lines of :meth:`Evaluation.summary` from the plan's own ``coverage`` and
    ``network`` objects, the route, the survey time and the seconds per stage."""
    s = plan.solver
    if s is not None and s.status == "infeasible":
        lines = [f"INFEASIBLE: {s.message or ''}"]
        if s.max_connectable_overlap_m is not None:
            lines.append(
                f"largest min_overlap_m that links the site: {s.max_connectable_overlap_m} m"
            )
        return "\n".join(lines)
    extra = {} if s is None else s.extra
    gap = None if s is None else s.gap
    lines = [
        f"{plan.n_standpoints} standpoints ({s.status if s else 'no solver'}; lower bound "
        f"{s.bound if s else None}, gap {'-' if gap is None else f'{100 * gap:.1f} %'}; "
        f"greedy {extra.get('greedy_count')}) in {plan.crs}"
    ]
    c, net = plan.coverage, plan.network
    if c is None:
        lines.append("no coverage summary in the plan (check it with `planner check`)")
    else:
        sl = c.ignored_slivers
        pct = c.coverage_pct or 0.0
        comps = (net.components if net and net.components is not None else None) or ()
        lines += coverage_lines(
            coverage_pct=pct,
            covered_length_m=c.covered_length_m or 0.0,
            observable_length_m=c.observable_length_m or 0.0,
            unobservable_length_m=c.unobservable_length_m or 0.0,
            unreachable_length_m=c.unreachable_length_m or 0.0,
            sliver_count=(sl.count if sl else None) or 0,
            sliver_length_m=(sl.length_m if sl else None) or 0.0,
            coverage_pct_ignoring_slivers=(
                pct if c.coverage_pct_ignoring_slivers is None else c.coverage_pct_ignoring_slivers
            ),
            uncovered=np.zeros((0, 4)) if c.uncovered is None else c.uncovered,
            uncovered_length_m=c.uncovered_length_m,
            n_edges=len(plan.edges),
            components=[comp.tolist() for comp in comps],
            clearance_violations=(net.clearance_violations if net else None) or (),
            more_hint=" (see --out / --json)",
        )
    lk, params = plan.links, plan.parameters
    if lk is not None and params is not None:
        rigid = net.rigid_groups if net is not None else None
        lines += link_lines(
            plan.ids, plan.edges, lk,
            rigid_groups(len(plan.ids), plan.edges, lk.pose_fixed) if rigid is None else rigid,
            min_constraint_m=params.min_constraint_m, min_ground_m2=params.min_ground_m2,
        )  # fmt: skip
    lines += _plan_tail(plan)
    return "\n".join(lines)


def _plan_tail(plan: Plan) -> list[str]:
    """Route, survey time, survey-time objective and timing lines of :func:`plan_summary`."""
    lines = []
    for j, r in enumerate(plan.routes):
        name = "route" if len(plan.routes) == 1 else f"route {j + 1}"
        lines.append(
            f"{name}: {'closed loop' if r.closed else 'open path'} of {r.length_m:.1f} m, "
            f"order {r.order.tolist()}"
        )
    st = plan.survey_time_s or {}
    total = st.get("total")
    if total is not None:
        lines.append(
            f"survey time: {total / 60:.1f} min ({(st.get('scans') or 0) / 60:.1f} min "
            f"scanning, {(st.get('walking') or 0) / 60:.1f} min walking)"
        )
    sv = plan.solver.extra.get("survey_time") if plan.solver else None
    if sv:
        lines.append(
            f"survey-time objective: {sv['status']} by {sv['method']} "
            f"(lower bound {sv['bound_s'] / 60:.1f} min, gap {100 * sv['gap']:.1f} %; "
            f"the count plan had {sv['count_plan_stations']} stations)"
        )
    if plan.timings_s:
        lines.append("seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in plan.timings_s.items()))
    return lines


def clearance_violations(
    site: Site, xy: NDArray[np.float64], params: PlanParameters
) -> list[tuple[int, str]]:
    """Standpoints that stand where they may not, with a human reason each."""
    out: list[tuple[int, str]] = []
    if len(xy) == 0:
        return out
    pts = shapely.points(xy)
    blocked = site.blocked()
    dist = np.asarray(shapely.distance(blocked, pts), dtype=np.float64)
    inside = np.asarray(shapely.contains(blocked, pts), dtype=bool)
    in_boundary = np.asarray(shapely.covers(site.boundary, pts), dtype=bool)
    restricted = (
        np.asarray(shapely.contains(shapely.union_all(site.restricted), pts), dtype=bool)
        if len(site.restricted)
        else np.zeros(len(xy), bool)
    )
    for i in range(len(xy)):
        if inside[i]:
            out.append((i, "stands inside a building or obstacle"))
        elif dist[i] < params.clearance_m - CLEARANCE_TOL_M:
            gap = f"{dist[i]:.2f} m from a building/obstacle"
            out.append((i, f"is {gap} (clearance {params.clearance_m} m)"))
        if restricted[i]:
            out.append((i, "stands in a restricted area"))
        if not in_boundary[i]:
            out.append((i, "stands outside the site boundary"))
    return out


def sliver_stretches(
    p0: NDArray[np.float64], p1: NDArray[np.float64], length: NDArray[np.float64], min_gap_m: float
) -> tuple[NDArray[np.bool_], int]:
    """Which uncovered intervals (ends ``p0``, ``p1``, shape (u, 2); ``length`` (u,), metres)
    belong to a maximal stretch shorter than ``min_gap_m``; and how many such stretches.

    Intervals whose end points coincide within :data:`JOIN_TOL_M` are chained into one stretch.
    """
    u = len(length)
    if u == 0 or min_gap_m <= 0:
        return np.zeros(u, dtype=bool), 0
    ends = np.vstack([p0, p1])
    pairs = cKDTree(ends).query_pairs(JOIN_TOL_M, output_type="ndarray") % u
    adj = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(u, u))
    n, label = connected_components(adj, directed=False)
    total = np.bincount(label, weights=length, minlength=n)
    short = total < min_gap_m
    return short[label], int(short.sum())


def overlap_components(
    overlap_m: NDArray[np.float64],
    min_overlap_m: float,
    allowed: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.int64], list[NDArray[np.int64]]]:
    """The overlap graph of ``k`` standpoints and its components.

    Parameters
    ----------
    overlap_m : ndarray, shape (k, k)
        Shared scanned wall length, metres.
    min_overlap_m : float
        An edge needs at least this (1e-9 m tolerance).
    allowed : ndarray, shape (k, k), optional
        Under ``registrability: geometry``: an edge also needs ``allowed[a, b] > 0``.

    Returns
    -------
    edges : ndarray, shape (e, 2), int64
        Pairs ``a < b``.
    components : list of ndarray (int64)
        Largest first (ties: smallest member first).
    """
    k = len(overlap_m)
    iu, ju = np.triu_indices(k, 1)
    keep = overlap_m[iu, ju] >= min_overlap_m - 1e-9
    if allowed is not None:
        keep &= allowed[iu, ju] > 0
    edges = np.stack([iu[keep], ju[keep]], axis=1).astype(np.int64)
    return edges, list(rigid_groups(k, edges, np.ones(len(edges), bool)))


def evaluate_standpoints(
    site: Site,
    params: PlanParameters,
    coverage: Coverage,
    standpoints_xy: NDArray[np.float64],
) -> Evaluation:
    """Coverage, overlap graph and clearance of ``standpoints_xy`` from exact intervals.

    Parameters
    ----------
    site, params
    coverage : Coverage
        The candidate grid's coverage (defines which wall is observable / unreachable).
    standpoints_xy : ndarray, shape (k, 2)
        Standpoints in the site CRS, metres.
    """
    xy = np.asarray(standpoints_xy, dtype=float).reshape(-1, 2)
    vis = compute_visibility(site, xy, params)
    walls = site.walls
    tgt = walls.target[vis.wall]
    scanned = merge_runs(vis.wall[tgt], vis.t0[tgt], vis.t1[tgt])
    observable = coverage.observable_intervals()
    unc_w, unc_0, unc_1 = subtract_intervals(observable, scanned)
    uncovered_len = float((unc_1 - unc_0).sum())
    p0 = walls.start[unc_w] + walls.direction[unc_w] * unc_0[:, None]
    p1 = walls.start[unc_w] + walls.direction[unc_w] * unc_1[:, None]
    sliver, n_slivers = sliver_stretches(p0, p1, unc_1 - unc_0, params.min_gap_m)
    segs = np.concatenate([p0, p1], axis=1) if len(unc_w) else np.zeros((0, 4))
    k = len(xy)
    overlap = pairwise_overlap(vis).toarray() if k else np.zeros((0, 0))
    allowed = None
    if k and params.registrability != "length":  # registrability criteria (7), (10)
        allowed = registrable_overlap(
            sp.csr_matrix(overlap),
            vis,
            walls,
            registrability=params.registrability,
            min_constraint_m=params.min_constraint_m,
            max_range_m=params.max_range_m,
            ground=(site, xy, params.min_range_m, params.min_ground_m2),
        ).toarray()
    edges, comps = overlap_components(overlap, params.min_overlap_m, allowed)
    return Evaluation(
        xy=xy,
        wall_length_m=coverage.wall_length_m,
        unobservable_length_m=coverage.unobservable_length_m,
        unreachable_length_m=coverage.unreachable_length_m,
        observable_length_m=coverage.observable_length_m,
        covered_length_m=coverage.observable_length_m - uncovered_len,
        uncovered=segs[~sliver],
        uncovered_wall=unc_w[~sliver],
        slivers=segs[sliver],
        sliver_count=n_slivers,
        overlap_m=overlap,
        edges=edges,
        components=comps,
        clearance_violations=clearance_violations(site, xy, params),
        unobservable=coverage.segments(
            coverage.piece_target & (coverage.piece_count == 0), walls.start, walls.direction
        ),
        unreachable=coverage.segments(
            coverage.piece_target & (coverage.piece_count > 0) & ~coverage.piece_reachable,
            walls.start,
            walls.direction,
        ),
        links=link_geometry(site, params, vis, xy, edges) if len(edges) else None,
    )
