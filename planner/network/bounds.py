"""Lower bounds on the number of standpoints that need no connectivity model.

Both are valid for the connected problem too: a connected cover is a cover.

- :func:`packing_bound`: target pieces whose scanner sets are pairwise disjoint each need their
  own standpoint (a greedy packing, rarest pieces first; instant, no LP).
- :func:`cover_bound`: the plain set cover (1)-(4) of the (connectivity-presolved) problem,
  solved by SCIP within a time limit: its optimum, or its dual bound (at least the LP bound of
  the cover once the root LP is solved). Presolve keeps the connected optimum, so the plain cover
  of the reduced problem is a relaxation of the original connected problem.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from planner.network.lp import build_cuts_model
from planner.network.presolve import Presolved
from planner.network.scip import MilpSettings, solve_milp


def packing_bound(cover: sp.csr_matrix | sp.csc_matrix, forced: NDArray[np.bool_]) -> int:
    """Forced candidates plus a packing of pieces with disjoint scanners (none forced).

    Parameters
    ----------
    cover : scipy.sparse.csr_matrix or csc_matrix, shape (m, q), bool
        Candidate scans target piece (CSC is used as it is: no conversion).
    forced : ndarray, shape (m,), bool
        Candidates every solution contains.

    Returns
    -------
    int
        A lower bound on the size of every cover that contains the forced candidates.
    """
    scanners = (cover if sp.isspmatrix_csc(cover) else sp.csc_matrix(cover)).T.tocsr()
    sizes = np.diff(scanners.indptr)
    used = np.asarray(forced, bool).copy()
    count = int(used.sum())
    for t in np.argsort(sizes, kind="stable"):
        who = scanners.indices[scanners.indptr[t] : scanners.indptr[t + 1]]
        if len(who) and not used[who].any():
            used[who] = True
            count += 1
    return count


def cover_bound(
    pre: Presolved,
    ub: int,
    hint: NDArray[np.int64],
    *,
    time_limit_s: float,
    seed: int,
    should_stop: Callable[[], bool] | None = None,
) -> tuple[float, NDArray[np.int64] | None]:
    """Lower bound from the plain cover of ``pre`` (see the module docstring).

    Returns
    -------
    bound : float
        ``ceil`` of SCIP's dual bound (the optimum when proven), or ``-inf``.
    chosen : ndarray (int64) or None
        An optimal plain cover (local indices) when proven, else ``None``.
    """
    plain = Presolved(
        rows=pre.rows,
        forced=pre.forced,
        targets=pre.targets,
        cover=pre.cover,
        weight_m=pre.weight_m,
        adjacency=None,
        connectivity=False,
        stats={},
    )
    built = build_cuts_model(plain, ub, hint)
    out = solve_milp(
        plain,
        built,
        MilpSettings(time_limit_s=time_limit_s, seed=seed, should_stop=should_stop),
    )
    if out.optimal and out.chosen is not None:
        return float(len(out.chosen)), out.chosen
    if math.isfinite(out.dual_bound):
        return float(math.ceil(out.dual_bound - 1e-6)), None
    return -math.inf, None
