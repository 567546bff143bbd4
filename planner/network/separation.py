"""Separation of the node-separator cuts (9)/(10) of :mod:`planner.network.milp`.

Cuts are returned as :class:`Cut` records ``Σ_{a∈plus} x_a − Σ_{s∈sep} x_s <= rhs``:

- (9)  ``x_u <= Σ_{s∈S} x_s`` (``plus = [u]``, ``rhs = 0``) for ``u`` outside an anchor ``Q`` (a
  node set every solution meets: the forced nodes, or the scanners of one target) and ``S`` a
  set meeting every ``u``–``Q`` path of the overlap graph ``G``;
- (10) ``x_u + x_v − 1 <= Σ_{s∈S} x_s`` (``plus = [u, v]``, ``rhs = 1``) for a ``u``–``v``
  node separator ``S``.

:func:`separate_integer` finds every violated cut class on an integer point (components of the
chosen set); :func:`separate_fractional` separates (9) on an LP point exactly, by node-capacitated
maximum flow on the *support graph* (capacities ``x*``; nodes with ``x* = 0`` cost nothing and
are left out of the flow network), from up to ``max_sources`` nodes ``u`` (largest ``x*_u``
first) to each anchor. Cut selection: a cut is kept only when violated by ``margin``; every
separator is made *minimal* (only nodes of ``N(C)`` adjacent to the anchor's side, ``C`` the
source side of the minimum cut); the cut is applied to every node of ``C`` it violates (nested
cuts, one flow); optionally the *back-cut* (the minimum cut nearest the anchor) is added too.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components, maximum_flow

#: Pair cuts (10) use at most this many nodes of each of the two components.
PAIR_CUTS_PER_SIDE = 5
#: Integer separation returns at most about this many cuts per call.
MAX_CUTS = 400
#: Capacities of the max-flow network are ``round(x* · FLOW_SCALE)`` (integers).
FLOW_SCALE = 10_000
#: LP values below this count as zero (not in the support graph).
SUPPORT_EPS = 1e-6


@dataclass(frozen=True, slots=True)
class Cut:
    """``Σ_{a∈plus} x_a − Σ_{s∈sep} x_s <= rhs`` (local candidate indices)."""

    plus: NDArray[np.int64]
    sep: NDArray[np.int64]
    rhs: int


@dataclass(frozen=True, slots=True, eq=False)
class SeparationGraph:
    """The reduced problem in the form the separation routines use.

    Attributes
    ----------
    adj : scipy.sparse.csr_matrix, shape (m, m), bool
        Overlap graph ``G`` on the reduced candidates.
    cover : scipy.sparse.csr_matrix, shape (m, q), bool
        Candidate scans target piece.
    scanners : scipy.sparse.csr_matrix, shape (q, m), bool
        ``cover.T``.
    forced : ndarray, shape (m,), bool
        Candidates fixed to 1.
    """

    adj: sp.csr_matrix
    cover: sp.csr_matrix
    scanners: sp.csr_matrix
    forced: NDArray[np.bool_]

    @classmethod
    def of(cls, adj: sp.csr_matrix, cover: sp.csr_matrix, forced: NDArray[np.bool_]):
        """Build from the adjacency, the cover matrix and the forced mask."""
        return cls(sp.csr_matrix(adj), sp.csr_matrix(cover), cover.T.tocsr(), forced)

    def anchors(self, count: int = 2) -> list[NDArray[np.bool_]]:
        """Up to ``count`` disjoint anchors: the forced set, or the scanners of rare targets."""
        m = self.adj.shape[0]
        if self.forced.any():
            return [self.forced.copy()]
        sizes = np.diff(self.scanners.indptr)
        used = np.zeros(m, bool)
        out: list[NDArray[np.bool_]] = []
        for t in np.argsort(sizes, kind="stable"):
            who = self.scanners.indices[self.scanners.indptr[t] : self.scanners.indptr[t + 1]]
            if used[who].any():
                continue
            anchor = np.zeros(m, bool)
            anchor[who] = True
            used |= anchor
            out.append(anchor)
            if len(out) >= count:
                break
        return out


def reach(
    adj: sp.csr_matrix, start: NDArray[np.bool_], blocked: NDArray[np.bool_]
) -> NDArray[np.bool_]:
    """Nodes reachable from ``start`` in ``G`` minus ``blocked`` (start nodes not blocked)."""
    seen = start & ~blocked
    frontier = np.flatnonzero(seen)
    while len(frontier):
        nbr = adj[frontier].indices
        nbr = np.unique(nbr[~seen[nbr] & ~blocked[nbr]])
        seen[nbr] = True
        frontier = nbr.astype(np.int64)
    return seen


def minimal_separator(
    g: SeparationGraph, comp: NDArray[np.bool_], anchor: NDArray[np.bool_]
) -> NDArray[np.int64]:
    """Minimal subset of ``N(comp)`` meeting every path from ``comp`` to ``anchor``."""
    m = g.adj.shape[0]
    nb = np.zeros(m, bool)
    nb[g.adj[np.flatnonzero(comp)].indices] = True
    nb &= ~comp
    z = reach(g.adj, anchor & ~nb, nb)
    near_z = np.zeros(m, bool)
    zi = np.flatnonzero(z)
    if len(zi):
        near_z[g.adj[zi].indices] = True
    return np.flatnonzero(nb & (anchor | near_z)).astype(np.int64)


def _anchor_for(g: SeparationGraph, comp: NDArray[np.bool_]) -> NDArray[np.bool_] | None:
    """An anchor set disjoint from ``comp`` (forced nodes, or scanners of a missed target)."""
    if g.forced.any() and not (g.forced & comp).any():
        return g.forced.copy()
    hit = np.zeros(g.cover.shape[1], bool)
    ci = np.flatnonzero(comp)
    if len(ci):
        hit[g.cover[ci].indices] = True
    missed = np.flatnonzero(~hit)
    if len(missed) == 0:
        return None
    sizes = np.diff(g.scanners.indptr)[missed]
    t = missed[np.argmin(sizes)]
    anchor = np.zeros(g.adj.shape[0], bool)
    anchor[g.scanners[t].indices] = True
    return anchor


def _pair_cuts(g: SeparationGraph, complete: list[NDArray[np.bool_]]) -> list[Cut]:
    """(10) between components that are complete covers: separate each from the first."""
    cuts: list[Cut] = []
    first = complete[0]
    for comp in complete[1:]:
        sep = minimal_separator(g, comp, first)
        for u in np.flatnonzero(comp)[:PAIR_CUTS_PER_SIDE]:
            for v in np.flatnonzero(first)[:PAIR_CUTS_PER_SIDE]:
                cuts.append(Cut(np.array([u, v], np.int64), sep, 1))
    return cuts


def separate_integer(g: SeparationGraph, chosen: NDArray[np.bool_]) -> list[Cut]:
    """Cuts (9)/(10) violated by an integer point ``chosen``; empty when it is connected."""
    idx = np.flatnonzero(chosen)
    if len(idx) <= 1:
        return []
    n_comp, labels = connected_components(g.adj[idx][:, idx], directed=False)
    if n_comp == 1:
        return []
    m = g.adj.shape[0]
    cuts: list[Cut] = []
    complete: list[NDArray[np.bool_]] = []
    for c in range(n_comp):
        comp = np.zeros(m, bool)
        comp[idx[labels == c]] = True
        anchor = _anchor_for(g, comp)
        if anchor is None:
            complete.append(comp)
            continue
        sep = minimal_separator(g, comp, anchor)
        cuts.extend(Cut(np.array([u], np.int64), sep, 0) for u in np.flatnonzero(comp))  # (9)
        if len(cuts) >= MAX_CUTS:
            return cuts
    if len(complete) > 1:
        cuts.extend(_pair_cuts(g, complete))
    return cuts


@dataclass(frozen=True, slots=True, eq=False)
class _FlowNet:
    """Node-split flow network on the support ``W``: in ``i``, out ``k + i``, sink ``2k``."""

    nodes: NDArray[np.int64]  # (k,) candidate of each support position
    graph: sp.csr_matrix  # (2k + 1, 2k + 1) int32 capacities
    sink: int


def _flow_net(g: SeparationGraph, vals: NDArray[np.float64], anchor: NDArray[np.bool_]):
    nodes = np.flatnonzero(vals > SUPPORT_EPS)
    k = len(nodes)
    sub = g.adj[nodes][:, nodes].tocoo()
    big = np.int32(FLOW_SCALE * (k + 2))
    cap = np.maximum(np.rint(vals[nodes] * FLOW_SCALE), 1).astype(np.int32)
    qpos = np.flatnonzero(anchor[nodes])
    rows = np.concatenate([np.arange(k), k + sub.row, k + qpos])
    cols = np.concatenate([k + np.arange(k), sub.col, np.full(len(qpos), 2 * k)])
    data = np.concatenate([cap, np.full(sub.nnz + len(qpos), big, np.int32)])
    graph = sp.csr_matrix((data, (rows, cols)), shape=(2 * k + 1,) * 2, dtype=np.int32)
    return _FlowNet(nodes, graph, 2 * k)


def _any(m: sp.csr_matrix) -> Any:
    """scipy's stubs type ``maximum_flow`` for sparse arrays; it takes matrices too."""
    return m


def _residual_side(net: _FlowNet, flow: Any, start: int, *, forward: bool):
    """Nodes reachable from ``start`` in the residual graph (or reaching it, ``forward=False``)."""
    res = (net.graph - flow).tocsr()
    res.data = (res.data > 0).astype(np.int8)
    res.eliminate_zeros()
    if not forward:
        res = res.T.tocsr()
    return reachable(res, start)


def reachable(graph: sp.csr_matrix, start: int) -> NDArray[np.bool_]:
    """Nodes reachable from ``start`` along the stored entries of ``graph`` (rows = tails),
    shape (n,): breadth-first, one sparse row slice per level."""
    seen = np.zeros(graph.shape[0], bool)
    seen[start] = True
    frontier = np.array([start])
    while len(frontier):
        nbr = np.unique(graph[frontier].indices)
        nbr = nbr[~seen[nbr]]
        seen[nbr] = True
        frontier = nbr
    return seen


def _cuts_from_side(
    g: SeparationGraph,
    vals: NDArray[np.float64],
    anchor: NDArray[np.bool_],
    comp_nodes: NDArray[np.int64],
    margin: float,
) -> tuple[list[Cut], NDArray[np.int64]]:
    """(9) for every node of ``comp`` violated by ``margin`` with the minimal separator."""
    m = g.adj.shape[0]
    comp = np.zeros(m, bool)
    comp[comp_nodes] = True
    comp &= ~anchor
    if not comp.any():
        return [], comp_nodes[:0]
    sep = minimal_separator(g, comp, anchor)
    lhs = float(vals[sep].sum())
    hit = np.flatnonzero(comp & (vals > lhs + margin))
    return [Cut(np.array([u], np.int64), sep, 0) for u in hit], hit


def separate_fractional(
    g: SeparationGraph,
    vals: NDArray[np.float64],
    *,
    margin: float = 0.1,
    max_sources: int = 30,
    back_cuts: bool = True,
) -> list[Cut]:
    """Rooted cuts (9) violated by an LP point ``vals`` by more than ``margin`` (max-flow).

    For each anchor (:meth:`SeparationGraph.anchors`) and each support node ``u`` outside it
    (largest ``x*_u`` first, at most ``max_sources``), the minimum node cut between ``u`` and
    the anchor with capacities ``x*`` is computed; when its value is below ``x*_u − margin``,
    the source side ``C`` (nodes fully reachable in the residual graph) gives the cut with the
    minimal separator of ``C``, applied to every violated node of ``C``; with ``back_cuts`` the
    side nearest the anchor is used as well.
    """
    cuts: list[Cut] = []
    for anchor in g.anchors():
        net = _flow_net(g, vals, anchor)
        k = len(net.nodes)
        if k == 0 or not anchor[net.nodes].any():
            continue
        done = anchor[net.nodes].copy()
        order = np.argsort(-vals[net.nodes], kind="stable")
        tried = 0
        for i in order:
            if done[i] or vals[net.nodes[i]] <= margin or tried >= max_sources:
                continue
            tried += 1
            res = maximum_flow(_any(net.graph), k + int(i), net.sink, method="dinic")
            if res.flow_value / FLOW_SCALE >= vals[net.nodes[i]] - margin:
                continue
            flow = res.flow.tocsr()
            side = _residual_side(net, flow, k + int(i), forward=True)
            comp_nodes = net.nodes[side[:k] & side[k : 2 * k]]
            comp_nodes = np.union1d(comp_nodes, net.nodes[[i]])
            new, hit = _cuts_from_side(g, vals, anchor, comp_nodes, margin)
            cuts += new
            done[np.isin(net.nodes, hit)] = True
            done[i] = True
            if back_cuts:
                sink_side = _residual_side(net, flow, net.sink, forward=False)
                far = net.nodes[~sink_side[:k] & ~sink_side[k : 2 * k]]
                cuts += _cuts_from_side(g, vals, anchor, far, margin)[0]
    return cuts


def terminal_groups(g: SeparationGraph, limit: int = 64) -> list[NDArray[np.int64]]:
    """Scanner sets of target pieces, pairwise disjoint (rarest first), for cuts (11).

    With forced candidates the first group is the forced set (the root).
    """
    m = g.adj.shape[0]
    used = g.forced.copy()
    groups = [np.flatnonzero(g.forced)] if g.forced.any() else []
    sizes = np.diff(g.scanners.indptr)
    for t in np.argsort(sizes, kind="stable"):
        who = g.scanners.indices[g.scanners.indptr[t] : g.scanners.indptr[t + 1]]
        if len(who) == 0 or used[who].any():
            continue
        used[who] = True
        groups.append(who.astype(np.int64))
        if len(groups) >= limit:
            break
    return groups if m else []


def _group_cut_net(
    sub: sp.coo_matrix, cap: NDArray[np.int32], src: NDArray[np.int64], dst: NDArray[np.int64]
) -> sp.csr_matrix:
    """Node-split network on the support (``k`` nodes): source ``2k`` → ``src``, ``dst`` → sink."""
    k = len(cap)
    big = np.int32(FLOW_SCALE * (k + 2))
    rows = np.concatenate([np.arange(k), k + sub.row, np.full(len(src), 2 * k), k + dst])
    cols = np.concatenate([k + np.arange(k), sub.col, src, np.full(len(dst), 2 * k + 1)])
    data = np.concatenate([cap, np.full(sub.nnz + len(src) + len(dst), big, np.int32)])
    return sp.csr_matrix((data, (rows, cols)), shape=(2 * k + 2,) * 2, dtype=np.int32)


def _trim(g: SeparationGraph, sep: NDArray[np.bool_], side: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Keep the nodes of ``sep`` in ``side`` or adjacent to what ``side`` reaches avoiding it."""
    z = reach(g.adj, side & ~sep, sep)
    near = np.zeros(len(sep), bool)
    zi = np.flatnonzero(z)
    if len(zi):
        near[g.adj[zi].indices] = True
    return sep & (side | near)


def separate_groups(
    g: SeparationGraph,
    vals: NDArray[np.float64],
    groups: list[NDArray[np.int64]],
    *,
    margin: float = 0.1,
    deadline: float | None = None,
) -> list[Cut]:
    """Cuts (11) ``Σ_{s∈S} x_s >= 1`` violated by ``vals`` by more than ``margin`` (max-flow).

    With ``deadline`` (a :func:`time.perf_counter` value) the groups after it are skipped: the
    cuts found so far are returned (one max-flow per group; a round takes ~0.6 s on Kirchberg).

    ``S`` separates the group ``groups[i]`` (i >= 1) from the root group ``groups[0]`` (every
    solution contains a node of each and joins them by a path, so every such ``S`` holds a
    chosen node; ``S`` may contain group nodes). The minimum cut is found on the support graph
    (capacities ``x*``); the separator in ``G`` is the saturated support nodes plus the zero
    nodes next to the source side, then trimmed to a minimal one from both sides.
    """
    if len(groups) < 2:
        return []
    m = g.adj.shape[0]
    nodes = np.flatnonzero(vals > SUPPORT_EPS)
    k = len(nodes)
    pos = np.full(m, -1, np.int64)
    pos[nodes] = np.arange(k)
    sub = g.adj[nodes][:, nodes].tocoo()
    cap = np.maximum(np.rint(vals[nodes] * FLOW_SCALE), 1).astype(np.int32)
    root = np.zeros(m, bool)
    root[groups[0]] = True
    dst = pos[groups[0]]
    dst = dst[dst >= 0]
    cuts: list[Cut] = []
    for grp in groups[1:]:
        if deadline is not None and time.perf_counter() >= deadline:
            break
        src = pos[grp]
        src = src[src >= 0]
        if len(src) == 0 or len(dst) == 0:
            continue
        net = _group_cut_net(sub, cap, src, dst)
        res = maximum_flow(_any(net), 2 * k, 2 * k + 1, method="dinic")
        if res.flow_value / FLOW_SCALE >= 1.0 - margin:
            continue
        flow_net = _FlowNet(nodes, net, 2 * k + 1)
        side = _residual_side(flow_net, res.flow.tocsr(), 2 * k, forward=True)
        cut_support = nodes[side[:k] & ~side[k : 2 * k]]
        full = nodes[side[:k] & side[k : 2 * k]]
        sep = np.zeros(m, bool)
        sep[cut_support] = True
        near = np.zeros(m, bool)
        if len(full):
            near[g.adj[full].indices] = True
        near[grp] = True
        sep |= near & (vals <= SUPPORT_EPS)
        start = np.zeros(m, bool)
        start[grp] = True
        sep = _trim(g, _trim(g, sep, root), start)
        if vals[sep].sum() < 1.0 - margin:
            cuts.append(Cut(np.zeros(0, np.int64), np.flatnonzero(sep).astype(np.int64), -1))
    return cuts
