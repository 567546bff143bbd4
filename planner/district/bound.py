"""A valid lower bound for the whole district from the tile bounds.

**Claim.** Let ``T*`` be a set of tiles whose regions are pairwise disjoint, and ``b_t`` a
lower bound of the *plain* set cover of tile ``t``'s target pieces over the candidates in its
region ``R_t``. Then every plan ``S`` of reachable grid candidates that scans all observable
wall of the site (with or without connectivity; the untiled planner's plans are such plans)
has ``|S| >= sum_{t in T*} ceil(b_t)``.

**Proof.** Take ``t in T*`` and a target piece ``q`` owned by ``t`` that some reachable
candidate scans (an observable piece; the tile problem's targets are exactly these). ``S``
scans ``q`` from some standpoint ``s``; ``s`` is a reachable grid candidate within
``max_range_m`` of ``q``, so ``s`` lies in ``R_t`` (the region is the hull of the tile and its
walls grown by ``max_range_m``, :mod:`planner.district.tiles`) and, being a global candidate
inside ``R_t``, it is one of the tile problem's candidates. Hence ``S ∩ R_t`` is a feasible
plain cover of tile ``t``'s targets and ``|S ∩ R_t| >= OPT_t >= ceil(b_t)`` (``OPT_t`` is an
integer). Connectivity only adds constraints, so this also holds when ``S`` is a connected
network (whose restriction to ``R_t`` need not be connected — which is why the *plain* cover
bound is used, not the tile's connected bound). The regions of ``T*`` are disjoint, so the
sets ``S ∩ R_t`` are disjoint subsets of ``S`` and
``|S| >= sum_t |S ∩ R_t| >= sum_t ceil(b_t)``. ∎

Any disjoint family gives a valid bound; :func:`disjoint_tiles` picks one greedily (largest
bound first) to make it large. The global gap is ``(objective − bound) / objective``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import shapely
from shapely.geometry import Polygon

#: Tolerance when rounding a solver bound up to an integer.
BOUND_TOL = 1e-6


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
    """The district lower bound and the tiles it sums (see the module docstring)."""
    ints = [integer_bound(v) for v in bounds]
    chosen = disjoint_tiles(regions, ints)
    return sum(ints[i] for i in chosen), chosen
