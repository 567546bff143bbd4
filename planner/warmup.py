"""Compile numba's kernels ahead of a user's first plan (``make setup`` runs :func:`warm_up`).

Every numba kernel of the planner is compiled with ``cache=True``: the first call of a fresh
checkout (or after a source change) compiles it and writes the machine code beside the module
in ``__pycache__``; later processes load it. Without this warm-up the first plan a user makes
pays that compile on their critical path (about 10 s for the network stage's kernels on the
2-core reference machine, on top of the coverage kernels that
:func:`planner.coverage.registrability.warm_up` compiles).
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
from shapely.geometry import box

from planner.coverage.overlap import _sparse_overlap
from planner.coverage.registrability import warm_up as warm_up_coverage
from planner.coverage.visibility import compute_visibility
from planner.network.connectivity import max_connectable_overlap
from planner.network.greedy import greedy_cover
from planner.network.kcover import connected_cover_at_most
from planner.network.moves import MoveArrays
from planner.network.presolve import _sole_rows, containment_pairs, presolve
from planner.network.problem import problem_from_matrix
from planner.network.swaps import improve_by_swaps
from planner.params import PlanParameters
from planner.pipeline import make_plan
from planner.site.model import site_from_metric


def warm_up() -> float:
    """Run every kernel of a plan once on a 10 m box: visibility, overlap, registrability
    (``geometry``), pieces, greedy, presolve, bounds, the connected network and the route.

    Returns
    -------
    float
        Wall-clock seconds it took (a warm cache: about 2 s).
    """
    t = time.perf_counter()
    warm_up_coverage()
    # The connectivity kernels (overlap graph, components, repair, spanning forest) first:
    # compiled inside the connected plan below they use up its time limit before presolve,
    # whose kernels would then stay cold.
    chain = problem_from_matrix(
        np.array([[1, 1, 0, 0], [0, 1, 1, 0], [0, 0, 1, 1]], bool), np.ones(4), min_overlap_m=0.5
    )
    greedy_cover(chain, connectivity=True)
    max_connectable_overlap(chain)
    # the exact small-k search (its first call compiles every kernel it calls)
    for k in (2, 3):
        connected_cover_at_most(presolve(chain, connectivity=True), k, time_limit_s=600.0)
    # the swap search of the LNS (one call compiles its whole walk)
    whole = presolve(chain, connectivity=True, enabled=False)
    improve_by_swaps(
        MoveArrays.of(whole), np.arange(3), deadline=time.perf_counter() + 600.0, max_steps=1
    )
    site = site_from_metric([box(0, 0, 10, 10)], boundary=box(-30, -30, 40, 40))
    for params, lean in (
        (PlanParameters(max_range_m=30.0, min_overlap_m=5.0), False),
        (PlanParameters(max_range_m=30.0, connectivity=False), True),
    ):
        make_plan(site, params, time_limit_s=5.0, lean=lean)
    # paths a 10 m box does not reach: the row-by-row overlap of more than DENSE_MAX viewers,
    # presolve's sole-scanner rows and its sparse containment search
    vis = compute_visibility(site, np.array([[14.0, -4.0], [16.0, -6.0]]), PlanParameters())
    _sparse_overlap(vis, 0.0)
    _sole_rows(sp.csr_matrix(np.eye(2, dtype=bool)), np.arange(2))
    containment_pairs(sp.csr_matrix(np.eye(2, dtype=bool)), sp.csr_matrix(np.eye(2, dtype=bool)),
                      same=True, dense=False)  # fmt: skip
    return time.perf_counter() - t
