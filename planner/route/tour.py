"""Tours as records: :class:`TourResult`, input validation, lengths and the independent checker.

Shared by the exact solver (:mod:`planner.route.tsp`) and the baselines
(:mod:`planner.route.heuristics`): a distance matrix is validated once
(:func:`validate_distances`), an open path is turned into a tour through a dummy depot
(:func:`augment_with_depot`), a cycle given by its edges is walked into a visiting order
(:func:`order_from_cycle`) and any order is re-checked without the solver (:func:`check_tour`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.errors import ParameterError

#: Relative tolerance when comparing tour lengths (metres are summed over many legs).
LENGTH_RTOL = 1e-9
#: Absolute tolerance, metres.
LENGTH_ATOL = 1e-6


@dataclass(frozen=True, slots=True, eq=False)
class TourResult:
    """A visiting order and how good it is.

    Attributes
    ----------
    order : ndarray, shape (n,), int64
        Node indices in visiting order. A closed loop returns from ``order[-1]`` to ``order[0]``.
    closed : bool
        Closed loop (``True``) or open path.
    length : float
        Length of the tour or path under the distance matrix, metres.
    status : str
        ``"optimal"`` (proven) or ``"feasible"`` (time limit hit, or a heuristic).
    bound : float
        Proven lower bound on the optimal length, metres (0 for heuristics).
    gap : float
        ``(length - bound) / length`` (0 when ``length`` is 0).
    seconds : float
        Wall-clock time of the solve.
    method : str
        ``"dfj-gscip"``, ``"trivial"``, ``"nearest-neighbour"`` or ``"ortools-gls"``.
    cuts : int
        Number of subtour cuts (3) added, at the root LP and lazily (DFJ only).
    edges_fixed : int
        Edge variables removed by reduced-cost fixing (5) (DFJ only).
    edges : int
        Edge variables of the model (DFJ only).
    """

    order: NDArray[np.int64]
    closed: bool
    length: float
    status: str
    bound: float
    gap: float
    seconds: float
    method: str
    cuts: int = 0
    edges_fixed: int = 0
    edges: int = 0


def validate_distances(
    dist: NDArray[np.float64], start: int | None, end: int | None, closed: bool
) -> NDArray[np.float64]:
    d = np.asarray(dist, dtype=float)
    if d.ndim != 2 or d.shape[0] != d.shape[1] or d.shape[0] == 0:
        raise ParameterError(
            f"The distance matrix must be square (n x n, n >= 1), got shape {d.shape}."
        )
    n = d.shape[0]
    bad = ~np.isfinite(d)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise ParameterError(
            f"The distance matrix has {int(bad.sum())} non-finite entries (first: [{i}, {j}] = "
            f"{d[i, j]}): some points cannot reach each other. Route each reachable group "
            "separately (planner.route.route.plan_route(..., split_unreachable=True))."
        )
    if (d < 0).any():
        i, j = np.argwhere(d < 0)[0]
        raise ParameterError(f"Distances must be >= 0 metres; d[{i}, {j}] = {d[i, j]}.")
    asym = np.abs(d - d.T)
    if asym.max() > LENGTH_ATOL + LENGTH_RTOL * np.abs(d).max():
        i, j = np.unravel_index(int(np.argmax(asym)), asym.shape)
        raise ParameterError(
            f"The distance matrix must be symmetric (walking distances are): d[{i}, {j}] = "
            f"{d[i, j]} but d[{j}, {i}] = {d[j, i]}."
        )
    for name, v in (("start", start), ("end", end)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer))):
            raise ParameterError(f"{name} must be a node index (int) or None, got {v!r}.")
        if v is not None and not 0 <= v < n:
            raise ParameterError(f"{name} = {v} is not a node index in 0..{n - 1}.")
    if closed and end is not None and start is not None and end != start:
        raise ParameterError(
            f"A closed route ends where it starts, so end ({end}) must equal start ({start}); "
            "ask for an open route to end elsewhere."
        )
    if not closed and start is not None and end is not None and start == end and n > 1:
        raise ParameterError(
            f"An open route cannot start and end at the same standpoint ({start}) when it has "
            f"{n} standpoints; ask for a closed route instead."
        )
    return 0.5 * (d + d.T)


def tour_length(dist: NDArray[np.float64], order: NDArray[np.int64], *, closed: bool) -> float:
    """Length of visiting ``order`` under ``dist`` (metres), closing the loop if ``closed``."""
    o = np.asarray(order, dtype=np.int64)
    if len(o) < 2:
        return 0.0
    nxt = np.roll(o, -1) if closed else o[1:]
    cur = o if closed else o[:-1]
    return float(np.asarray(dist, dtype=float)[cur, nxt].sum())


def check_tour(
    dist: NDArray[np.float64],
    order: NDArray[np.int64],
    *,
    closed: bool,
    start: int | None = None,
    end: int | None = None,
    length: float | None = None,
) -> list[str]:
    """Independently re-check a visiting order; return the problems found (``[]`` if none).

    Checks that ``order`` is a permutation of all nodes, that it starts at ``start`` and (open
    paths) ends at ``end``, and, if given, that ``length`` equals the recomputed length.
    """
    d = np.asarray(dist, dtype=float)
    n = d.shape[0]
    o = np.asarray(order)
    problems: list[str] = []
    if o.ndim != 1 or len(o) != n:
        return [f"order has shape {o.shape}, expected ({n},)"]
    if not np.issubdtype(o.dtype, np.integer):
        return [f"order must hold integers, got dtype {o.dtype}"]
    if not np.array_equal(np.sort(o), np.arange(n)):
        missing = sorted(set(range(n)) - set(o.tolist()))
        problems.append(f"order is not a permutation of 0..{n - 1} (missing {missing[:10]})")
        return problems
    if start is not None and o[0] != start:
        problems.append(f"order starts at {o[0]}, not at the fixed start {start}")
    if end is not None:
        last = o[0] if closed else o[-1]
        if last != end:
            problems.append(f"the route ends at {last}, not at the fixed end {end}")
    if length is not None:
        real = tour_length(d, o, closed=closed)
        if not math.isclose(real, length, rel_tol=1e-7, abs_tol=1e-6):
            problems.append(f"reported length {length} m differs from the recomputed {real} m")
    return problems


def augment_with_depot(
    d: NDArray[np.float64], closed: bool
) -> tuple[NDArray[np.float64], int | None]:
    """Distance matrix of ``V'`` (with the dummy depot as last node for open paths)."""
    if closed:
        return d, None
    n = d.shape[0]
    a = np.zeros((n + 1, n + 1))
    a[:n, :n] = d
    return a, n


def order_from_cycle(
    succ_edges: NDArray[np.int64],
    n_total: int,
    dummy: int | None,
    start: int | None,
    end: int | None,
) -> NDArray[np.int64]:
    """Walk the cycle given by its edges; rotate/orient it for start, end and the dummy."""
    nbr: list[list[int]] = [[] for _ in range(n_total)]
    for u, v in succ_edges.tolist():
        nbr[u].append(v)
        nbr[v].append(u)
    first = dummy if dummy is not None else (start if start is not None else 0)
    cycle = [first]
    prev, cur = -1, first
    for _ in range(n_total - 1):
        a, b = nbr[cur]
        nxt = a if a != prev else b
        cycle.append(nxt)
        prev, cur = cur, nxt
    order = np.array(cycle, dtype=np.int64)
    if dummy is None:
        # Closed loop: it starts at `first`; orient it canonically (smaller second node first).
        if len(order) > 2 and order[1] > order[-1]:
            order = np.concatenate([order[:1], order[1:][::-1]])
        return order
    path = order[1:]
    if (
        (start is not None and path[0] != start)
        or (start is None and end is not None and path[-1] != end)
        or (start is None and end is None and len(path) > 1 and path[0] > path[-1])
    ):
        path = path[::-1]
    return np.ascontiguousarray(path)


def trivial_tour(
    d: NDArray[np.float64], closed: bool, start: int | None, end: int | None, t0: float
) -> TourResult:
    n = d.shape[0]
    if n == 1:
        order = np.zeros(1, np.int64)
    else:  # n == 2, closed
        s = 0 if start is None else start
        order = np.array([s, 1 - s], dtype=np.int64)
    length = tour_length(d, order, closed=closed)
    return TourResult(
        order, closed, length, "optimal", length, 0.0, time.perf_counter() - t0, "trivial"
    )
