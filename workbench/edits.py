"""The edited set of standpoints and what is derived from it for display (no viser).

* :class:`Standpoints` — positions, pins and exact visibility, replaced as a whole on change;
* :func:`visit_order` — the label of each standpoint: its place on the route (1, 2, ...);
* :func:`keep_numbering` — after a re-plan, standpoints that did not move keep their index
  (so the selection and the user's mental map survive a re-optimise);
* :func:`label_heights` — label heights that keep labels of nearby standpoints apart.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.coverage.visibility import Visibility


@dataclass(frozen=True, slots=True, eq=False)
class Standpoints:
    """The edited set of standpoints (replaced as a whole on every change).

    Attributes
    ----------
    xy : ndarray, shape (k, 2)
        Site CRS, metres.
    pinned : ndarray, shape (k,), bool
        Kept by "re-optimise" (every dragged or added standpoint is pinned).
    vis : tuple of Visibility
        Exact intervals of each standpoint (one viewer each).
    """

    xy: NDArray[np.float64]
    pinned: NDArray[np.bool_]
    vis: tuple[Visibility, ...]

    def __len__(self) -> int:
        return int(len(self.xy))


def empty_standpoints() -> Standpoints:
    """No standpoints."""
    return Standpoints(np.zeros((0, 2)), np.zeros(0, bool), ())


def visit_order(route: Any, k: int) -> NDArray[np.int64]:
    """Place of each of ``k`` standpoints on the route, 1-based, shape (k,).

    ``route`` is the plan format's route (``order`` lists standpoint indices in walking order);
    standpoints it does not visit (no route yet, unreachable) get 0.
    """
    out = np.zeros(k, np.int64)
    order = route.get("order") if isinstance(route, dict) else None
    if not order:
        return out
    for place, i in enumerate(order, start=1):
        if isinstance(i, int) and 0 <= i < k and out[i] == 0:
            out[i] = place
    return out


def keep_numbering(
    old_xy: NDArray[np.float64], new_xy: NDArray[np.float64], *, tol_m: float = 0.05
) -> NDArray[np.int64]:
    """A permutation ``p`` of the new standpoints: ``new_xy[p]`` keeps every new standpoint
    that is (within ``tol_m``) at an old standpoint's place at that old index.

    The others fill the remaining places in their original order. Example: old ``[A, B, C]``,
    new ``[C, D, A]`` -> ``p = [2, 1, 0]`` (A at 0, D in B's free slot, C at 2).
    """
    old = np.asarray(old_xy, float).reshape(-1, 2)
    new = np.asarray(new_xy, float).reshape(-1, 2)
    n = len(new)
    slot = np.full(max(n, len(old)), -1, np.int64)
    used = np.zeros(n, bool)
    if len(old) and n:
        d = np.hypot(*(old[:, None, :] - new[None, :, :]).transpose(2, 0, 1))
        for i in range(len(old)):
            j = int(np.argmin(np.where(used, np.inf, d[i])))
            if not used[j] and d[i, j] <= tol_m and i < n:
                slot[i], used[j] = j, True
    rest = iter(np.flatnonzero(~used).tolist())
    for i in range(n):
        if slot[i] < 0:
            slot[i] = next(rest)
    return slot[:n]


def label_heights(
    xy: NDArray[np.float64], *, min_sep_m: float, base_m: float, step_m: float
) -> NDArray[np.float64]:
    """Height of each standpoint's label above its marker, shape (k,).

    Labels of standpoints closer than ``min_sep_m`` (on the ground) would overlap on screen:
    each label is raised by ``step_m`` per closer, earlier neighbour already at that height
    (greedy, in index order), so a cluster's labels stack instead of covering each other.
    """
    p = np.asarray(xy, float).reshape(-1, 2)
    k = len(p)
    level = np.zeros(k, np.int64)
    for i in range(1, k):
        near = np.flatnonzero(np.hypot(*(p[:i] - p[i]).T) < min_sep_m)
        taken = set(level[near].tolist())
        while level[i] in taken:
            level[i] += 1
    return np.asarray(base_m + step_m * level, dtype=np.float64)


def renumber_plan(plan: dict[str, Any], perm: np.ndarray) -> dict[str, Any]:
    """``plan`` with its standpoints in the order ``perm`` (new index i = old ``perm[i]``); ids
    and the route's order follow."""
    old_to_new = {int(o): i for i, o in enumerate(perm.tolist())}
    sps = plan.get("standpoints", [])
    new_sps = [dict(sps[int(o)], id=i) for i, o in enumerate(perm.tolist())]
    out = dict(plan, standpoints=new_sps)
    route = plan.get("route")
    if isinstance(route, dict) and route.get("order") is not None:
        out["route"] = dict(route, order=[old_to_new.get(int(i), int(i)) for i in route["order"]])
    if plan.get("overlap_edges"):
        out["overlap_edges"] = [
            dict(e, a=old_to_new.get(int(e["a"]), e["a"]), b=old_to_new.get(int(e["b"]), e["b"]))
            for e in plan["overlap_edges"]
        ]
    return out
