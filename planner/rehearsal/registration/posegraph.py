"""(R4) Pose graph: components, spanning-tree start and Levenberg-Marquardt."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from planner.errors import ParameterError
from planner.rehearsal.registration.se3 import _edge_residual, _exp, _log


def _components(
    station_ids: NDArray[np.int64],
    ia: NDArray[np.int64],
    ib: NDArray[np.int64],
    anchor_id: int | None,
) -> tuple[NDArray[np.int64], int]:
    """Connected components of the usable edges, numbered 0 = the anchor's, then by lowest
    station id; the anchor defaults to the lowest id of the largest component."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    k = len(station_ids)
    adj = coo_matrix((np.ones(len(ia)), (ia, ib)), shape=(k, k))
    ncomp, labels = connected_components(adj, directed=False)
    sizes = np.bincount(labels, minlength=ncomp)
    if anchor_id is None:
        biggest = np.flatnonzero(sizes == sizes.max())
        anchor_id = min(int(np.min(station_ids[labels == c])) for c in biggest)
    hits = np.flatnonzero(station_ids == anchor_id)
    if len(hits) == 0:
        raise ParameterError(
            f"Anchor station {anchor_id} is not in the scan set ({station_ids.tolist()})."
        )
    anchor = int(hits[0])
    main = labels[anchor]
    order = [main] + sorted(
        (c for c in range(ncomp) if c != main),
        key=lambda c: int(np.min(station_ids[labels == c])),
    )
    comp = np.empty(k, dtype=np.int64)
    for new, old in enumerate(order):
        comp[labels == old] = new
    return comp, anchor


def _optimise_component(
    members: NDArray[np.int64],
    root: int,
    root_pose: NDArray[np.float64],
    ia: NDArray[np.int64],
    ib: NDArray[np.int64],
    tr: NDArray[np.float64],
    fitness: NDArray[np.float64],
    info: list[NDArray[np.float64]],
) -> dict[int, NDArray[np.float64]]:
    """(R4) Pose-graph optimisation of one component; returns station index -> pose."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import minimum_spanning_tree

    local = {int(i): n for n, i in enumerate(members)}
    m = len(members)
    # Initial node poses along a maximum-fitness spanning tree from the root.
    w = 2.0 - fitness  # positive, smaller is better
    la = np.array([local[int(i)] for i in ia])
    lb = np.array([local[int(i)] for i in ib])
    tree = minimum_spanning_tree(coo_matrix((w, (la, lb)), shape=(m, m))).tocoo()
    nbrs: dict[int, list[tuple[int, int, bool]]] = {n: [] for n in range(m)}
    lookup: dict[tuple[int, int], int] = {}
    for j, (x, y) in enumerate(zip(la, lb, strict=True)):
        lookup.setdefault((int(x), int(y)), j)
    for x, y in zip(tree.row, tree.col, strict=True):
        j = lookup.get((int(x), int(y)), lookup.get((int(y), int(x)), -1))
        forward = (int(la[j]), int(lb[j])) == (int(x), int(y))
        nbrs[int(x)].append((int(y), j, forward))
        nbrs[int(y)].append((int(x), j, not forward))
    init = [np.full((4, 4), np.nan) for _ in range(m)]
    r = local[root]
    init[r] = root_pose
    stack = [r]
    while stack:
        u = stack.pop()
        for v_, j, forward in nbrs[u]:
            if np.isfinite(init[v_]).all():
                continue
            # Edge j maps b's frame into a's: P_b = P_a @ T_ab.
            if forward:  # u is a, v is b
                init[v_] = init[u] @ tr[j]
            else:  # u is b, v is a
                init[v_] = init[u] @ np.linalg.inv(tr[j])
            stack.append(v_)
    edges_local = np.stack([la, lb], axis=1)
    poses = optimise_pose_graph(np.stack(init), edges_local, tr, np.stack(info), fixed=r)
    return {int(members[n]): poses[n] for n in range(m)}


def pose_graph_cost(
    poses: NDArray[np.float64],
    edges: NDArray[np.int64],
    transforms: NDArray[np.float64],
    information: NDArray[np.float64],
) -> float:
    """Sum over edges of ``r_e^T Lambda_e r_e``, ``r_e = log(inv(P_a) P_b inv(T_ab))``.

    Parameters
    ----------
    poses : ndarray, shape (m, 4, 4)
        Node -> world poses.
    edges : ndarray, shape (E, 2)
        Node indices (a, b); ``transforms[e]`` maps b's frame into a's.
    transforms : ndarray, shape (E, 4, 4)
    information : ndarray, shape (E, 6, 6)
        Per-edge information in (rotation, translation) order, a's frame.
    """
    cost = 0.0
    for (a, b), tab, lam in zip(edges, transforms, information, strict=True):
        r = _edge_residual(poses[a], poses[b], tab)
        cost += float(r @ lam @ r)
    return cost


def _normal_equations(
    p: NDArray[np.float64],
    edges: NDArray[np.int64],
    transforms: NDArray[np.float64],
    information: NDArray[np.float64],
    fixed: int,
    col: dict[int, int],
    nvar: int,
    eps: float = 1e-6,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Gauss-Newton ``H = sum J^T Lambda J`` and ``g = sum J^T Lambda r`` of the edge terms, with
    central-difference Jacobians of the right perturbations of the free nodes."""
    h = np.zeros((nvar, nvar))
    g = np.zeros(nvar)
    for (a, b), tab, lam in zip(edges, transforms, information, strict=True):
        r0 = _edge_residual(p[a], p[b], tab)
        blocks = []
        for node, is_a in ((a, True), (b, False)):
            if node == fixed:
                continue
            jac = np.empty((6, 6))
            for d in range(6):
                step = np.zeros(6)
                step[d] = eps
                plus, minus = p[node] @ _exp(step), p[node] @ _exp(-step)
                if is_a:
                    rp, rm = _edge_residual(plus, p[b], tab), _edge_residual(minus, p[b], tab)
                else:
                    rp, rm = _edge_residual(p[a], plus, tab), _edge_residual(p[a], minus, tab)
                jac[:, d] = (rp - rm) / (2 * eps)
            blocks.append((col[node], jac))
        for ci, ji in blocks:
            g[ci : ci + 6] += ji.T @ lam @ r0
            for cj, jj in blocks:
                h[ci : ci + 6, cj : cj + 6] += ji.T @ lam @ jj
    return h, g


def optimise_pose_graph(
    poses: NDArray[np.float64],
    edges: NDArray[np.int64],
    transforms: NDArray[np.float64],
    information: NDArray[np.float64],
    *,
    fixed: int,
    max_iterations: int = 100,
) -> NDArray[np.float64]:
    """Levenberg-Marquardt on :func:`pose_graph_cost` with node ``fixed`` held.

    Every other node is updated by a right perturbation ``P_i <- P_i exp(delta_i)``; the
    Jacobians are central differences (the graphs are small: one node per station). A
    direction no edge constrains (zero information) has zero gradient and keeps its start value.

    Returns
    -------
    ndarray, shape (m, 4, 4)
        Optimised poses.
    """
    p = np.array(poses, dtype=np.float64, copy=True)
    m = len(p)
    free = [n for n in range(m) if n != fixed]
    col = {n: 6 * k for k, n in enumerate(free)}
    nvar = 6 * len(free)
    if nvar == 0 or len(edges) == 0:
        return p
    mu = 1e-4
    start = p.copy()
    # Weak prior towards the start poses: 1e-9 of the mean edge information per node.
    prior = 1e-9 * float(np.mean([np.trace(lam) for lam in information])) / 6.0

    def total(q: NDArray[np.float64]) -> float:
        c = pose_graph_cost(q, edges, transforms, information)
        return c + prior * sum(
            float(np.sum(_log(np.linalg.solve(start[n], q[n])) ** 2)) for n in free
        )

    cost = total(p)
    for _ in range(max_iterations):
        h, g = _normal_equations(p, edges, transforms, information, fixed, col, nvar)
        for n in free:  # prior terms (Jacobian ~ identity near the start)
            ci = col[n]
            g[ci : ci + 6] += prior * _log(np.linalg.solve(start[n], p[n]))
            h[ci : ci + 6, ci : ci + 6] += prior * np.eye(6)
        diag = np.diag(h).copy()
        floor = 1e-12 * max(float(diag.max()), 1e-300)
        improved = False
        for _ in range(12):
            a_mat = h + mu * np.diag(np.maximum(diag, floor)) + floor * np.eye(nvar)
            delta = np.asarray(-np.linalg.solve(a_mat, g), dtype=np.float64)
            trial = p.copy()
            for n in free:
                trial[n] = p[n] @ _exp(delta[col[n] : col[n] + 6])
            new_cost = total(trial)
            if new_cost <= cost:
                improved = True
                done = cost - new_cost <= 1e-12 * max(cost, 1e-300) or np.abs(delta).max() < 1e-12
                p, cost = trial, new_cost
                mu = max(mu / 3.0, 1e-12)
                break
            mu *= 4.0
        if not improved or done:
            break
    return p
