"""Walking distances and paths between standpoints, in one of two walk models.

``free`` (the default, ``walk_model`` in :class:`~planner.params.PlanParameters`): shortest walks
in the continuous walkable space, any angle, on the reduced visibility graph of
:mod:`planner.route.visgraph` (exact for the free-space polygon; every leg keeps the clearance,
stays out of restricted areas and inside the boundary).

``grid`` (the paper's model, kept for comparison): the walking graph ``G_d`` is
:class:`planner.coverage.grid.Candidates`' graph: grid points joined to their 8 neighbours
where the straight move stays in the free space (``clearance_m`` from buildings and obstacles,
outside restricted areas, inside the boundary). A standpoint that is not a grid point
(pinned by the user) is joined to every grid point and every other such standpoint within
:data:`CONNECT_RADII_STEPS` grid steps whose straight segment is covered by the free space too;
the radius grows until at least one such move exists.

:func:`walking_distances` runs one Dijkstra per standpoint on the model's graph
(``scipy.sparse.csgraph.dijkstra`` with ``indices=``) and keeps the shortest-path trees, so the
actual path of every leg can be rebuilt (:meth:`WalkingDistances.path`). :func:`astar_distance`
is an A* search (Euclidean heuristic, admissible because no move is shorter than the straight
line between its ends) kept as an independent check and as the alternative the benchmark
measures: all-pairs A* in Python was 17x (20 standpoints) to 78x (100 standpoints) slower than
one SciPy Dijkstra per standpoint on Helsinki 300 m (``bench/bench_route.py`` prints both), so
Dijkstra is what this module uses (in both models).
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import shapely
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from planner.coverage.grid import Candidates
from planner.errors import ParameterError, UnreachableError
from planner.params import WALK_MODELS
from planner.route.visgraph import attach_points, visibility_graph

#: A point closer than this to a grid point (metres) is that grid point.
ON_GRID_TOL_M = 1e-6
#: Radii (in grid steps) tried, in turn, to join an off-grid standpoint to the walking graph.
CONNECT_RADII_STEPS = (2.0, 4.0, 8.0)


@dataclass(frozen=True, slots=True, eq=False)
class WalkingDistances:
    """Pairwise walking distances between points, with the shortest-path trees.

    Attributes
    ----------
    points_xy : ndarray, shape (k, 2)
        The points (site CRS, metres), in the order given.
    matrix : ndarray, shape (k, k)
        Walking distance between every pair, metres; ``inf`` where no walk exists. Symmetric.
    node : ndarray, shape (k,), int64
        Node of each point in the walking graph: a candidate index (``< len(candidates)``) or
        ``len(candidates) + j`` for the ``j``-th off-grid point.
    off_grid : ndarray, shape (k,), bool
        The point is not a grid point and was joined to the grid by straight moves.
    graph_xy : ndarray, shape (N, 2)
        Coordinates of every walking-graph node: the candidates, then the off-grid points.
    predecessors : ndarray, shape (k, N), int32
        Shortest-path tree from each point: ``predecessors[a, v]`` is the node before ``v`` on a
        shortest walk from point ``a`` (``-9999`` at the root and where unreachable).
    seconds : float
        Time to build the graph and run the searches, seconds.
    """

    points_xy: NDArray[np.float64]
    matrix: NDArray[np.float64]
    node: NDArray[np.int64]
    off_grid: NDArray[np.bool_]
    graph_xy: NDArray[np.float64]
    predecessors: NDArray[np.int32]
    seconds: float

    def __len__(self) -> int:
        return int(self.points_xy.shape[0])

    def path_nodes(self, a: int, b: int) -> NDArray[np.int64]:
        """Walking-graph nodes of a shortest walk from point ``a`` to point ``b``, both ends
        included, shape (m,).

        Raises
        ------
        UnreachableError
            No walk joins the two points.
        """
        k = len(self)
        if not (0 <= a < k and 0 <= b < k):
            raise ParameterError(f"Point indices must lie in 0..{k - 1}, got {a} and {b}.")
        if not np.isfinite(self.matrix[a, b]):
            raise UnreachableError(
                f"No walk joins point {a} at {_fmt(self.points_xy[a])} and point {b} at "
                f"{_fmt(self.points_xy[b])}."
            )
        pred = self.predecessors[a]
        src, cur = int(self.node[a]), int(self.node[b])
        out = [cur]
        while cur != src:
            cur = int(pred[cur])
            out.append(cur)
        return np.array(out[::-1], dtype=np.int64)

    def path(self, a: int, b: int) -> NDArray[np.float64]:
        """Polyline of a shortest walk from point ``a`` to point ``b`` (site CRS, metres),
        shape (m, 2), ``m >= 2``; straight runs are merged (collinear vertices dropped).

        Its first and last vertices are exactly the two points.
        """
        xy = self.graph_xy[self.path_nodes(a, b)]
        xy[0], xy[-1] = self.points_xy[a], self.points_xy[b]
        if len(xy) == 1:
            return np.vstack([xy, xy])
        return simplify_collinear(xy)

    def groups(self) -> list[NDArray[np.int64]]:
        """Groups of points that can reach each other, largest first (ties: lowest index)."""
        k = len(self)
        finite = np.isfinite(self.matrix)
        ncomp, label = connected_components(sp.csr_matrix(finite), directed=False)
        groups = [np.flatnonzero(label == c).astype(np.int64) for c in range(ncomp)]
        return sorted(groups, key=lambda g: (-len(g), int(g[0]) if k else 0))


def simplify_collinear(xy: NDArray[np.float64], *, tol_m: float = 1e-9) -> NDArray[np.float64]:
    """Drop interior vertices of a polyline (shape (m, 2)) that lie on a straight run, and
    repeated vertices; the length and the shape are unchanged."""
    xy = np.asarray(xy, dtype=float)
    if len(xy) > 1:
        keep = np.ones(len(xy), dtype=bool)
        keep[1:] = np.any(np.abs(np.diff(xy, axis=0)) > tol_m, axis=1)
        keep[-1] = True
        xy = xy[keep]
        if len(xy) > 1 and np.all(np.abs(xy[-1] - xy[-2]) <= tol_m):
            xy = np.delete(xy, -2, axis=0)
    if len(xy) < 3:
        return xy
    d1 = xy[1:-1] - xy[:-2]
    d2 = xy[2:] - xy[1:-1]
    cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    dot = np.einsum("ij,ij->i", d1, d2)
    straight = (np.abs(cross) <= tol_m * np.hypot(*d1.T) * np.hypot(*d2.T) + tol_m**2) & (dot > 0)
    keep = np.concatenate([[True], ~straight, [True]])
    return xy[keep]


def polyline_length(xy: NDArray[np.float64]) -> float:
    """Length of a polyline, shape (m, 2), metres."""
    xy = np.asarray(xy, dtype=float)
    return float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0


def _fmt(p: NDArray[np.float64]) -> str:
    return f"({p[0]:.2f}, {p[1]:.2f})"


def _validate_points(points_xy: NDArray[np.float64]) -> NDArray[np.float64]:
    p = np.asarray(points_xy, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] == 0:
        raise ParameterError(
            f"points_xy must have shape (k, 2) with k >= 1 (site CRS metres), got {p.shape}."
        )
    if not np.isfinite(p).all():
        raise ParameterError("points_xy holds non-finite coordinates.")
    return p


def _walk_model(candidates: Candidates, walk_model: str | None) -> str:
    model = candidates.walk_model if walk_model is None else walk_model
    if model not in WALK_MODELS:
        raise ParameterError(f"walk_model must be one of {', '.join(WALK_MODELS)}, got {model!r}.")
    return model


def walking_graph(
    candidates: Candidates, points_xy: NDArray[np.float64], *, walk_model: str | None = None
) -> tuple[sp.csr_matrix, NDArray[np.float64], NDArray[np.int64], NDArray[np.bool_]]:
    """The walking graph with the points attached.

    Parameters
    ----------
    candidates : Candidates
        Grid points, their 8-neighbour moves and the free space.
    points_xy : ndarray, shape (k, 2)
        Points to attach (site CRS, metres).
    walk_model : {"free", "grid"}, optional
        Default: ``candidates.walk_model``. ``free``: the reduced visibility graph of the free
        space (nodes: its reflex vertices, then the distinct points; ``off_grid`` still says
        which points are not grid points). ``grid``: the octilinear grid graph (below).

    Returns
    -------
    graph : scipy.sparse.csr_matrix, shape (N, N)
        Symmetric, move lengths in metres; ``N = len(candidates) + (number of off-grid points)``.
    graph_xy : ndarray, shape (N, 2)
    node : ndarray, shape (k,), int64
        Graph node of each point.
    off_grid : ndarray, shape (k,), bool

    Raises
    ------
    UnreachableError
        A point lies outside the free space, or no straight move joins it to the graph; the
        message names the points (index and x, y).
    """
    p = _validate_points(points_xy)
    if _walk_model(candidates, walk_model) == "free":
        return _free_walking_graph(candidates, p)
    n = len(candidates)
    g = candidates.grid_step_m
    adj = candidates.adjacency()
    if n:
        dist0, near = cKDTree(candidates.xy).query(p)
        on_grid = np.asarray(dist0 <= ON_GRID_TOL_M, dtype=bool)
    else:
        near, on_grid = np.zeros(len(p), np.int64), np.zeros(len(p), bool)
    node = np.where(on_grid, near, -1).astype(np.int64)
    off_idx = np.flatnonzero(~on_grid)
    if len(off_idx) == 0:
        return adj, candidates.xy.copy(), node, ~on_grid
    # Off-grid points that coincide share one graph node n + j.
    off_xy, inv = np.unique(p[off_idx], axis=0, return_inverse=True)
    point_off = np.full(len(p), -1, dtype=np.int64)
    point_off[off_idx] = np.asarray(inv).ravel()
    node[off_idx] = n + point_off[off_idx]
    graph_xy = np.vstack([candidates.xy, off_xy])
    m = len(off_xy)

    inside = shapely.covers(candidates.free, shapely.points(off_xy))
    if not inside.all():
        bad = np.flatnonzero(np.isin(point_off, np.flatnonzero(~inside)))
        raise UnreachableError(
            "These standpoints lie outside the walkable free space (closer than clearance_m to "
            "a building or obstacle, in a restricted area, or outside the boundary): "
            + ", ".join(f"{i} at {_fmt(p[i])}" for i in bad)
            + ". Move them into free space or lower clearance_m."
        )
    coo = adj.tocoo()
    rows, cols, lens = [coo.row.astype(np.int64)], [coo.col.astype(np.int64)], [coo.data]
    tree = cKDTree(graph_xy)
    todo = np.arange(m)
    for steps in CONNECT_RADII_STEPS:  # grow the radius only for points still not joined
        if len(todo) == 0:
            break
        # one list of graph nodes per point (SciPy returns an object array of lists)
        hits = np.asarray(tree.query_ball_point(off_xy[todo], r=steps * g), dtype=object)
        src = np.repeat(todo + n, [len(h) for h in hits]).astype(np.int64)
        dst = np.concatenate([np.asarray(h, dtype=np.int64) for h in hits])
        src, dst = src[dst != src], dst[dst != src]
        segs = shapely.linestrings(np.stack([graph_xy[src], graph_xy[dst]], axis=1))
        good = shapely.covers(candidates.free, segs)
        src, dst = src[good], dst[good]
        w = np.hypot(*(graph_xy[dst] - graph_xy[src]).T)
        rows += [src, dst]
        cols += [dst, src]
        lens += [w, w]
        joined = np.zeros(m, dtype=bool)
        joined[src - n] = True
        todo = todo[~joined[todo]]
    if len(todo):
        bad = np.flatnonzero(np.isin(point_off, todo))
        raise UnreachableError(
            "These standpoints cannot be joined to the walking grid by a straight move within "
            f"{CONNECT_RADII_STEPS[-1] * g:g} m that keeps clearance: "
            + ", ".join(f"{i} at {_fmt(p[i])}" for i in bad)
            + ". Move them, or use a smaller grid_step_m."
        )
    graph = _min_duplicates(np.concatenate(rows), np.concatenate(cols), np.concatenate(lens), n + m)
    return graph, graph_xy, node, ~on_grid


def _free_walking_graph(
    candidates: Candidates, p: NDArray[np.float64]
) -> tuple[sp.csr_matrix, NDArray[np.float64], NDArray[np.int64], NDArray[np.bool_]]:
    """The ``free`` model's graph: visibility graph of the free space with the points."""
    vg = visibility_graph(candidates.free, candidates.parts if len(candidates.parts) else None)
    graph, graph_xy, node, inside = attach_points(vg, p)
    if not inside.all():
        bad = np.flatnonzero(~inside)
        raise UnreachableError(
            "These standpoints lie outside the walkable free space (closer than clearance_m to "
            "a building or obstacle, in a restricted area, or outside the boundary): "
            + ", ".join(f"{i} at {_fmt(p[i])}" for i in bad)
            + ". Move them into free space or lower clearance_m."
        )
    if len(candidates):
        off_grid = np.asarray(cKDTree(candidates.xy).query(p)[0] > ON_GRID_TOL_M, dtype=bool)
    else:
        off_grid = np.ones(len(p), dtype=bool)
    return graph, graph_xy, node, off_grid


def _min_duplicates(
    row: NDArray[np.int64], col: NDArray[np.int64], data: NDArray[np.float64], size: int
) -> sp.csr_matrix:
    """CSR matrix keeping the smallest value of repeated entries (not their sum)."""
    order = np.lexsort((data, col, row))
    row, col, data = row[order], col[order], data[order]
    first = np.ones(len(row), dtype=bool)
    first[1:] = (row[1:] != row[:-1]) | (col[1:] != col[:-1])
    return sp.csr_matrix((data[first], (row[first], col[first])), shape=(size, size))


def walking_distances(
    candidates: Candidates, points_xy: NDArray[np.float64], *, walk_model: str | None = None
) -> WalkingDistances:
    """Pairwise walking distances (and shortest-path trees) between points.

    Parameters
    ----------
    candidates : Candidates
        The candidate grid and its walking graph (:func:`planner.coverage.grid.build_candidates`).
    points_xy : ndarray, shape (k, 2)
        Points to join (site CRS, metres): grid points or user-pinned points in free space.
    walk_model : {"free", "grid"}, optional
        Default ``candidates.walk_model`` (see :func:`walking_graph`).

    Returns
    -------
    WalkingDistances
        ``matrix[a, b]`` is ``inf`` when no walk joins ``a`` and ``b`` (e.g. a closed courtyard).

    Raises
    ------
    UnreachableError
        A point cannot be joined to the walking graph at all (message names it).
    ParameterError
        ``points_xy`` is not a (k, 2) array of finite numbers.
    """
    t0 = time.perf_counter()
    graph, graph_xy, node, off_grid = walking_graph(candidates, points_xy, walk_model=walk_model)
    p = np.asarray(points_xy, dtype=float)
    uniq, inv = np.unique(node, return_inverse=True)
    inv = np.asarray(inv).ravel()
    # The graph is symmetric by construction: directed=True skips SciPy's symmetrisation.
    dist, pred = dijkstra(graph, directed=True, indices=uniq, return_predecessors=True)
    matrix = dist[:, uniq][inv][:, inv]
    matrix = 0.5 * (matrix + matrix.T)  # exact up to rounding; make it symmetric bit for bit
    np.fill_diagonal(matrix, 0.0)
    return WalkingDistances(
        points_xy=p.copy(),
        matrix=matrix,
        node=node,
        off_grid=off_grid,
        graph_xy=graph_xy,
        predecessors=pred[inv].astype(np.int32),
        seconds=time.perf_counter() - t0,
    )


def astar_distance(
    graph: sp.csr_matrix, graph_xy: NDArray[np.float64], source: int, target: int
) -> tuple[float, NDArray[np.int64]]:
    """A* shortest walk between two graph nodes (Euclidean heuristic).

    Parameters
    ----------
    graph : scipy.sparse.csr_matrix, shape (N, N)
        Symmetric move lengths, metres (e.g. from :func:`walking_graph`).
    graph_xy : ndarray, shape (N, 2)
        Node coordinates, metres.
    source, target : int
        Node indices.

    Returns
    -------
    length : float
        Walking distance, metres (``inf`` if unreachable).
    nodes : ndarray, shape (m,), int64
        The nodes of the walk, both ends included (empty if unreachable).
    """
    indptr, indices, data = graph.indptr, graph.indices, graph.data
    tx, ty = graph_xy[target]
    best = {source: 0.0}
    parent = {source: -1}
    heap = [(math.hypot(*(graph_xy[source] - graph_xy[target])), 0.0, source)]
    closed: set[int] = set()
    while heap:
        _, gcost, u = heapq.heappop(heap)
        if u == target:
            out = [u]
            while parent[out[-1]] != -1:
                out.append(parent[out[-1]])
            return gcost, np.array(out[::-1], dtype=np.int64)
        if u in closed:
            continue
        closed.add(u)
        for k in range(indptr[u], indptr[u + 1]):
            v = int(indices[k])
            ng = gcost + float(data[k])
            if ng < best.get(v, math.inf):
                best[v] = ng
                parent[v] = u
                h = math.hypot(graph_xy[v, 0] - tx, graph_xy[v, 1] - ty)
                heapq.heappush(heap, (ng + h, ng, v))
    return math.inf, np.zeros(0, np.int64)


def astar_matrix(
    candidates: Candidates, points_xy: NDArray[np.float64], *, walk_model: str | None = None
) -> NDArray[np.float64]:
    """All-pairs walking distances by one A* search per pair, shape (k, k), metres.

    The slow alternative to :func:`walking_distances` (kept as an independent check and for
    the benchmark's comparison).
    """
    graph, graph_xy, node, _ = walking_graph(candidates, points_xy, walk_model=walk_model)
    k = len(node)
    out = np.zeros((k, k))
    for a in range(k):
        for b in range(a + 1, k):
            out[a, b] = out[b, a] = astar_distance(graph, graph_xy, int(node[a]), int(node[b]))[0]
    return out
