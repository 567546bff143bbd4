"""The stop-and-go route: the shortest walk that visits every chosen standpoint.

:func:`plan_route` joins the standpoints to the walking graph, computes walking distances and
leg paths (:mod:`planner.route.walking`; ``walk_model`` ``free`` = any-angle shortest walks in
the continuous free space, the default, or ``grid`` = the paper's octilinear grid moves), solves
the TSP exactly (:mod:`planner.route.tsp`) and returns a :class:`Route` whose polyline is the
path actually to walk (it keeps ``clearance_m``, stays out of restricted areas and inside the
boundary, because every edge of either walking graph does).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.coverage.grid import Candidates
from planner.errors import ParameterError, SolverError, UnreachableError
from planner.route.tsp import TourResult, check_tour, solve_tsp
from planner.route.walking import WalkingDistances, polyline_length, walking_distances

#: How many standpoints an error message lists before it says "and N more".
MAX_NAMED = 12


@dataclass(frozen=True, slots=True, eq=False)
class Route:
    """A route through standpoints.

    Attributes
    ----------
    order : ndarray, shape (k,), int64
        Indices into the standpoints passed to :func:`plan_route`, in visiting order.
    closed : bool
        The route returns to ``order[0]``.
    length_m : float
        Length of :attr:`polyline`, metres.
    polyline : ndarray, shape (m, 2)
        The path to walk (site CRS, metres): starts at ``order[0]``, passes every standpoint in
        order, and returns to the start when ``closed``.
    leg_length_m : ndarray, shape (k,) if closed else (k - 1,)
        Walking length of each leg, metres (leg ``i`` ends at ``order[i + 1]``; the last leg of a
        closed route returns to ``order[0]``).
    status : str
        ``"optimal"`` (proven shortest) or ``"feasible"`` (time limit hit).
    bound : float
        Proven lower bound on the shortest possible length, metres.
    gap : float
        ``(length_m - bound) / length_m`` (0 when the length is 0).
    seconds : float
        Wall-clock time: distances plus TSP, seconds.
    distance_seconds : float
        Of which the walking-distance computation, seconds.
    """

    order: NDArray[np.int64]
    closed: bool
    length_m: float
    polyline: NDArray[np.float64]
    leg_length_m: NDArray[np.float64]
    status: str
    bound: float
    gap: float
    seconds: float
    distance_seconds: float = 0.0

    def to_json(self, ids: Sequence[int] | None = None) -> dict[str, Any]:
        """The plan's ``route`` object (``plan-format.md``), with extra solver fields.

        Parameters
        ----------
        ids : sequence of int, optional
            Standpoint id of each index (default: the index itself).
        """
        order = self.order.tolist()
        if ids is not None:
            order = [int(ids[i]) for i in order]
        return {
            "order": order,
            "closed": bool(self.closed),
            "length_m": round(float(self.length_m), 3),
            "polyline": np.round(self.polyline, 3).tolist(),
            "leg_length_m": np.round(self.leg_length_m, 3).tolist(),
            "status": self.status,
            "bound": round(float(self.bound), 3),
            "gap": float(self.gap),
            "seconds": round(float(self.seconds), 3),
        }


def _name_points(idx: NDArray[np.int64], xy: NDArray[np.float64]) -> str:
    shown = ", ".join(f"{int(i)} at ({xy[i, 0]:.2f}, {xy[i, 1]:.2f})" for i in idx[:MAX_NAMED])
    more = len(idx) - MAX_NAMED
    return shown + (f" and {more} more" if more > 0 else "")


def resolve_endpoint(
    spec: str | int | None, points_xy: NDArray[np.float64], *, ids: Sequence[int] | None = None
) -> int | None:
    """Turn a ``--start``/``--end`` value into a standpoint index.

    Parameters
    ----------
    spec : str or int or None
        A standpoint id (``"3"``) or a position ``"x,y"`` in the site CRS (metres), which picks
        the standpoint nearest to it (straight-line distance).
    points_xy : ndarray, shape (k, 2)
    ids : sequence of int, optional
        Standpoint ids in index order (default ``0..k-1``).

    Raises
    ------
    ParameterError
        Neither an existing id nor ``x,y``.
    """
    if spec is None:
        return None
    p = np.asarray(points_xy, dtype=float)
    ids_list = list(range(len(p))) if ids is None else [int(i) for i in ids]
    text = str(spec).strip()
    if "," in text:
        try:
            x, y = (float(v) for v in text.split(","))
        except ValueError:
            raise ParameterError(
                f"Cannot read {text!r} as a position x,y (site CRS metres) or a standpoint id."
            ) from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ParameterError(f"Position {text!r} is not finite.")
        return int(np.argmin(np.hypot(p[:, 0] - x, p[:, 1] - y)))
    try:
        sid = int(text)
    except ValueError:
        raise ParameterError(
            f"Cannot read {text!r} as a standpoint id or a position x,y (site CRS metres)."
        ) from None
    if sid not in ids_list:
        raise ParameterError(
            f"There is no standpoint with id {sid}; ids are {ids_list[:20]}"
            + (" ..." if len(ids_list) > 20 else "")
            + "."
        )
    return ids_list.index(sid)


def _route_from_tour(
    wd: WalkingDistances,
    members: NDArray[np.int64],
    tour: TourResult,
    distance_seconds: float,
    t0: float,
) -> Route:
    """Route over ``members`` (global indices) from a tour over their local indices."""
    order = members[tour.order]
    k = len(order)
    pairs = list(zip(order[:-1].tolist(), order[1:].tolist()))
    if tour.closed and k > 1:
        pairs.append((int(order[-1]), int(order[0])))
    legs = [wd.path(a, b) for a, b in pairs]
    if legs:
        polyline = np.vstack([legs[0]] + [leg[1:] for leg in legs[1:]])
    else:
        polyline = wd.points_xy[order[:1]].copy()
    leg_len = np.array([polyline_length(leg) for leg in legs], dtype=float)
    length = float(leg_len.sum())
    if not math.isclose(length, tour.length, rel_tol=1e-7, abs_tol=1e-6):
        raise SolverError(
            f"Internal error: the walked polyline is {length} m but the tour length is "
            f"{tour.length} m."
        )
    bound = min(tour.bound, length)
    if length - bound <= 1e-9 * max(length, 1.0):  # proven optimal up to float rounding
        bound = length
    return Route(
        order=order.astype(np.int64),
        closed=tour.closed,
        length_m=length,
        polyline=polyline,
        leg_length_m=leg_len,
        status=tour.status,
        bound=bound,
        gap=0.0 if length <= 0 else max(0.0, (length - bound) / length),
        seconds=time.perf_counter() - t0,
        distance_seconds=distance_seconds,
    )


def plan_route(
    candidates: Candidates,
    points_xy: NDArray[np.float64],
    *,
    closed: bool = True,
    start: int | None = None,
    end: int | None = None,
    time_limit_s: float = 30.0,
    split_unreachable: bool = False,
    walk_model: str | None = None,
) -> Route | list[Route]:
    """Shortest walkable route through all points (exact TSP on walking distances).

    Parameters
    ----------
    candidates : Candidates
        Candidate grid and walking graph (:func:`planner.coverage.grid.build_candidates`).
    points_xy : ndarray, shape (k, 2)
        The standpoints, site CRS metres (grid points or pinned points in free space).
    closed : bool
        Closed loop (default) or open path (solved exactly, not by dropping a leg).
    start, end : int, optional
        Index of the standpoint to visit first / last (see :func:`resolve_endpoint`). A closed
        loop ends at its start.
    time_limit_s : float
        Time limit of the exact TSP per reachable group, seconds.
    split_unreachable : bool
        When some standpoints cannot reach the others, return one route per reachable group
        (largest first) instead of raising.
    walk_model : {"free", "grid"}, optional
        Walking model (default ``candidates.walk_model``, i.e. the plan's ``walk_model``).

    Returns
    -------
    Route, or list of Route when ``split_unreachable`` (even if there is only one group).

    Raises
    ------
    UnreachableError
        A standpoint cannot be joined to the walking graph, or (without ``split_unreachable``)
        cannot be reached from the others; the message names it (index and x, y).
    ParameterError
        Malformed points or endpoints.
    """
    t0 = time.perf_counter()
    p = np.asarray(points_xy, dtype=float)
    k = p.shape[0] if p.ndim == 2 else 0
    for name, v in (("start", start), ("end", end)):
        if v is not None and (
            isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= v < k
        ):
            raise ParameterError(f"{name} must be a standpoint index in 0..{k - 1}, got {v!r}.")
    wd = walking_distances(candidates, p, walk_model=walk_model)
    dist_s = wd.seconds
    groups = wd.groups()
    if len(groups) > 1 and not split_unreachable:
        anchor = start if start is not None else (end if end is not None else None)
        main = next(g for g in groups if anchor in g) if anchor is not None else groups[0]
        others = np.sort(np.concatenate([g for g in groups if g is not main]))
        raise UnreachableError(
            f"{len(others)} standpoint(s) cannot be reached on foot from standpoint "
            f"{int(main[0])} and the {len(main) - 1} other(s) it can reach (e.g. an enclosed "
            f"courtyard): {_name_points(others, p)}. Add a passage to the site, remove those "
            "standpoints, or ask for one route per reachable group (--split-unreachable)."
            + (
                " With walk_model 'grid' the octilinear grid can cut off narrow streets that "
                "the free space joins: use walk_model 'free' (--walk-model free)."
                if (walk_model or candidates.walk_model) == "grid"
                else ""
            )
        )
    routes = []
    for members in groups:
        sub = wd.matrix[np.ix_(members, members)]
        loc_start = (
            int(np.flatnonzero(members == start)[0])
            if start is not None and start in members
            else None
        )
        loc_end = (
            int(np.flatnonzero(members == end)[0]) if end is not None and end in members else None
        )
        tour = solve_tsp(
            sub, closed=closed, start=loc_start, end=loc_end, time_limit_s=time_limit_s
        )
        problems = check_tour(
            sub,
            tour.order,
            closed=closed,
            start=loc_start,
            end=None if closed else loc_end,
            length=tour.length,
        )
        if problems:
            raise SolverError("The TSP returned an invalid tour: " + "; ".join(problems))
        routes.append(_route_from_tour(wd, members, tour, dist_s, t0))
    return routes if split_unreachable else routes[0]
