"""(R4) Pose graph: components, spanning-tree start and three back ends
(``RegistrationOptions.pose_graph``).

- ``"open3d"`` (default): open3d's ``PoseGraph`` + ``global_optimization`` with
  ``GlobalOptimizationLevenbergMarquardt`` (:func:`optimise_pose_graph_open3d`): one
  ``PoseGraphEdge`` per working edge (source b, target a, the ICP transform ``T_ab``), its
  information -- the weighted point-to-plane normal matrix ICP computed -- moved into the frame
  of open3d's residual (:func:`_open3d_information`) plus a ridge of :data:`OPEN3D_RIDGE` of its
  mean eigenvalue (against drift in directions no edge constrains), every edge certain, the
  anchor as ``reference_node``, convergence thresholds tightened to 1e-12.
- ``"open3d-loops"``: the same, the edges off the spanning tree ``uncertain`` loop closures that
  open3d's line process may prune.
- ``"lm"``: our own Levenberg-Marquardt, :func:`optimise_pose_graph` -- numpy/scipy,
  central-difference Jacobians of right perturbations, the anchor held fixed, and a weak prior
  (1e-9 of the mean edge information) towards the spanning-tree start, so a direction no edge
  constrains keeps its start value.

All minimise :func:`pose_graph_cost` (open3d with its first-order residual: the optima agree
to micrometres at ICP-sized edge noise); the README's "Rehearsal" benchmark section has the
comparison that decided the default (same poses, 10-230x faster).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from planner.errors import ParameterError
from planner.rehearsal.registration.se3 import _edge_residual, _exp, _log

#: Pose-graph back ends (module docstring).
POSE_GRAPH_BACKENDS = ("open3d", "open3d-loops", "lm")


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
    backend: str = "lm",
    prune_distance_m: float = 0.02,
) -> tuple[dict[int, NDArray[np.float64]], NDArray[np.bool_]]:
    """(R4) Pose-graph optimisation of one component.

    ``backend`` is ``"open3d"`` (:func:`optimise_pose_graph_open3d`, every edge certain),
    ``"open3d-loops"`` (the same, the edges off the spanning tree as uncertain loop closures with
    line-process scale ``prune_distance_m``) or ``"lm"`` (:func:`optimise_pose_graph`).

    Returns
    -------
    poses : dict
        Station index -> optimised pose.
    kept : ndarray, shape (E,), bool
        False for an edge the back end pruned itself (open3d's line process; never for "lm").
    """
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
    on_tree = np.zeros(len(la), dtype=bool)
    lookup: dict[tuple[int, int], int] = {}
    for j, (x, y) in enumerate(zip(la, lb, strict=True)):
        lookup.setdefault((int(x), int(y)), j)
    for x, y in zip(tree.row, tree.col, strict=True):
        j = lookup.get((int(x), int(y)), lookup.get((int(y), int(x)), -1))
        on_tree[j] = True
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
    if backend in ("open3d", "open3d-loops"):
        poses, kept = optimise_pose_graph_open3d(
            np.stack(init),
            edges_local,
            tr,
            np.stack(info),
            fixed=r,
            uncertain=~on_tree if backend == "open3d-loops" else None,
            prune_distance_m=prune_distance_m,
        )
    elif backend == "lm":
        poses = optimise_pose_graph(np.stack(init), edges_local, tr, np.stack(info), fixed=r)
        kept = np.ones(len(la), dtype=bool)
    else:
        raise ParameterError(f"pose_graph must be one of {POSE_GRAPH_BACKENDS}, got {backend!r}.")
    return {int(members[n]): poses[n] for n in range(m)}, kept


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


def _adjoint(t: NDArray[np.float64]) -> NDArray[np.float64]:
    """6x6 adjoint of a rigid transform in (rotation, translation) order:
    ``T exp(xi) inv(T) = exp(Ad(T) xi)``."""
    rot, p = t[:3, :3], t[:3, 3]
    skew = np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])
    ad = np.zeros((6, 6))
    ad[:3, :3] = rot
    ad[3:, 3:] = rot
    ad[3:, :3] = skew @ rot
    return ad


def _open3d_information(
    transform: NDArray[np.float64], information: NDArray[np.float64]
) -> NDArray[np.float64]:
    """An edge's information in the frame of open3d's residual.

    Ours is about a's frame, ``r_a = log(inv(P_a) P_b inv(T_ab))``; open3d's pose graph (source
    b, target a, transformation ``T_ab``) linearises ``inv(T_ab) inv(P_a) P_b``, the same small
    motion in b's frame: ``r_a = Ad(T_ab) r_b``, so ``Lambda_b = Ad^T Lambda_a Ad``.
    """
    ad = _adjoint(transform)
    out = ad.T @ information @ ad
    return np.asarray(0.5 * (out + out.T), dtype=np.float64)


#: Ridge added to each edge's information for open3d, as a share of its mean eigenvalue: the
#: counterpart of the LM's weak prior. Without it open3d's LM lets a direction no edge
#: constrains drift (measured: 168 m on a grid whose edges all leave y free; 2 m with it,
#: where the start was).
OPEN3D_RIDGE = 1e-9


def optimise_pose_graph_open3d(
    poses: NDArray[np.float64],
    edges: NDArray[np.int64],
    transforms: NDArray[np.float64],
    information: NDArray[np.float64],
    *,
    fixed: int,
    uncertain: NDArray[np.bool_] | None = None,
    prune_distance_m: float = 0.02,
    max_iterations: int = 100,
    frame: str = "b",
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """open3d's ``global_optimization`` (Levenberg-Marquardt) on the same pose graph.

    Each edge becomes ``PoseGraphEdge(source=b, target=a, T_ab, information)`` (open3d's
    convention ``T_ab = inv(P_a) P_b``); node ``fixed`` is open3d's ``reference_node`` (its
    pose is restored afterwards; open3d itself optimises every node). Edges flagged
    ``uncertain`` are loop closures with a line process (Choi et al. 2015): open3d prunes one
    whose confidence ends below ``edge_prune_threshold`` (0.25), i.e. whose residual motion
    exceeds about ``prune_distance_m`` (the line-process weight is ``prune_distance_m^2`` times
    the mean ``information[5, 5]``, a number of matches).

    Parameters
    ----------
    poses, edges, transforms, information
        As :func:`pose_graph_cost` (information in a's frame).
    fixed : int
        Node held (gauge).
    uncertain : ndarray, shape (E,), bool, optional
        Loop-closure edges open3d may prune (default none).
    prune_distance_m : float
        open3d's ``max_correspondence_distance`` (line-process scale), metres.
    max_iterations : int
    frame : {"b", "a"}
        ``"b"`` passes the information moved into open3d's residual frame
        (:func:`_open3d_information`); ``"a"`` passes ours unchanged (benchmark only: the naive
        use, wrong by the adjoint).

    Returns
    -------
    poses : ndarray, shape (m, 4, 4)
    kept : ndarray, shape (E,), bool
        False for the loop closures open3d pruned.
    """
    import open3d as o3d

    if frame not in ("a", "b"):
        raise ParameterError(f"frame must be 'a' or 'b', got {frame!r}.")
    if not 0 <= fixed < len(poses):
        raise ParameterError(f"fixed must name one of the {len(poses)} nodes, got {fixed}.")
    reg = o3d.pipelines.registration
    p = np.array(poses, dtype=np.float64, copy=True)
    unc = np.zeros(len(edges), dtype=bool) if uncertain is None else np.asarray(uncertain, bool)
    kept = np.ones(len(edges), dtype=bool)
    if len(p) < 2 or len(edges) == 0:
        return p, kept
    graph = reg.PoseGraph()
    for pose in p:
        graph.nodes.append(reg.PoseGraphNode(pose))
    for j, ((a, b), tab, lam) in enumerate(zip(edges, transforms, information, strict=True)):
        info = _open3d_information(tab, lam) if frame == "b" else np.asarray(lam, np.float64)
        info = info + OPEN3D_RIDGE * float(np.trace(info)) / 6.0 * np.eye(6)
        graph.edges.append(
            reg.PoseGraphEdge(int(b), int(a), tab, info, uncertain=bool(unc[j]), confidence=1.0)
        )
    criteria = reg.GlobalOptimizationConvergenceCriteria()
    criteria.max_iteration = max_iterations
    # open3d's defaults (1e-6 relative increment of the pose vector, world metres) stop ~5 um
    # short on a 40 m graph; these run to the float limit in a few more iterations.
    criteria.min_relative_increment = 1e-12
    criteria.min_relative_residual_increment = 1e-12
    criteria.min_right_term = 1e-12
    criteria.min_residual = 1e-30
    option = reg.GlobalOptimizationOption(
        max_correspondence_distance=prune_distance_m,
        edge_prune_threshold=0.25,
        preference_loop_closure=1.0,
        reference_node=int(fixed),
    )
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        reg.global_optimization(graph, reg.GlobalOptimizationLevenbergMarquardt(), criteria, option)
    out = np.stack([np.asarray(n.pose, dtype=np.float64) for n in graph.nodes])
    # open3d returns the graph without the pruned edges, the others in their order.
    left = [(int(e.source_node_id), int(e.target_node_id)) for e in graph.edges]
    k = 0
    for j, (a, b) in enumerate(edges):
        kept[j] = k < len(left) and left[k] == (int(b), int(a))
        k += int(kept[j])
    return out, kept
