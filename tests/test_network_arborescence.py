"""Tests of the directed-cut (Steiner-arborescence) root LP (planner.network.arborescence).

Known answers: the square and other cycles (hand-worked below). Validity: on small random
instances and on strip instances whose connected optimum is far above the plain one, the LP
never exceeds the exhaustive connected optimum and never falls below the cover LP it contains.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_network import exhaustive_optimum, random_problem
from test_network_bounds import cycle, root_lp
from test_network_scale import FAR_SEEDS, _far_above, _presolved

from planner.errors import ParameterError
from planner.network.arborescence import arborescence_lp, root_set
from planner.network.bounds import excess_row
from planner.network.presolve import presolve

# ---------------------------------------------------------------------------------------------
# Known answers
# ---------------------------------------------------------------------------------------------


def test_square_group_cuts_reach_the_connected_optimum() -> None:
    """The 4-cycle: candidate ``i`` scans pieces ``i`` and ``i + 1 mod 4`` (all 4 m).

    Piece ``p`` is scanned by ``{p − 1, p}``. Plain cover: ``{0, 2}`` (optimum 2, not adjacent);
    ``x = 1/2`` gives the cover LP 2. Connected optimum 3 (a path of three).

    Directed LP, root set ``R = {3, 0}`` (piece 0, the first of the rarest). (A1) + (A2) summed
    give ``Σ x = 1 + Σ y``. Group cuts (A5): ``S = {1, 2}`` (piece 2): ``y01 + y32 >= 1``;
    ``S = {2, 3}`` (piece 3): ``z3 + y12 + y03 >= 1``; ``S = {0, 1}`` (piece 1):
    ``z0 + y30 + y21 >= 1``. The last two summed with (A1): ``y12 + y03 + y30 + y21 >= 1``, an
    arc set disjoint from the first cut's, so ``Σ y >= 2`` and ``Σ x >= 3``: the LP is the
    connected optimum 3 (and not above it, being a relaxation).

    Node cuts (A4) alone: ``x = 1/2``, ``z0 = z3 = 1/2``, ``y01 = y12 = 1/2`` (a chain from
    node 0) satisfies (A1)–(A4) (every node receives flow ``1/2 = x_k``; ``y_ij + y_ji <= 1/2``),
    so that LP stays at the cover LP 2.
    """
    problem = cycle(4)
    pre = _presolved(problem)
    assert pre.n_candidates == 4 and not pre.forced.any()
    np.testing.assert_array_equal(root_set(pre), [0, 3])
    assert root_lp(pre, None) == pytest.approx(2.0)
    assert exhaustive_optimum(problem, connectivity=False) == 2
    assert exhaustive_optimum(problem, connectivity=True) == 3
    res = arborescence_lp(pre)
    assert res.complete and res.value == pytest.approx(3.0, abs=1e-6)
    assert res.history[0] == pytest.approx(2.0) and res.group_cuts >= 3
    nodes = arborescence_lp(pre, group_cuts=False)
    assert nodes.complete and nodes.value == pytest.approx(2.0, abs=1e-6)


@pytest.mark.parametrize("n", [5, 7, 8])
def test_cycles_directed_lp_is_the_connected_optimum(n: int) -> None:
    # Cover LP n / 2 (tests/test_network_bounds.py); connected optimum n - 1 (paths). The same
    # chain point as for the square satisfies the node cuts; group cuts close the gap fully.
    problem = cycle(n)
    pre = _presolved(problem)
    assert exhaustive_optimum(problem, connectivity=True) == n - 1
    assert arborescence_lp(pre).value == pytest.approx(n - 1, abs=1e-6)
    assert arborescence_lp(pre, group_cuts=False).value == pytest.approx(n / 2, abs=1e-6)


def test_forced_candidate_is_the_root() -> None:
    problem = cycle(6)
    pre = _presolved(problem)
    forced = pre.forced.copy()
    forced[2] = True
    pre2 = dataclasses.replace(pre, forced=forced)
    np.testing.assert_array_equal(root_set(pre2), [2])
    res = arborescence_lp(pre2)
    assert res.value == pytest.approx(5.0, abs=1e-6) and res.x[2] == pytest.approx(1.0)


# ---------------------------------------------------------------------------------------------
# Validity against exhaustive search
# ---------------------------------------------------------------------------------------------


def _check(problem, *, with_row: bool) -> tuple[float, float, int]:
    conn = exhaustive_optimum(problem, connectivity=True)
    pre = _presolved(problem)
    row = excess_row(problem, pre) if with_row else None
    res = arborescence_lp(pre, excess=row)
    cover = root_lp(pre, row)
    assert res.complete
    assert res.value >= cover - 1e-6  # it contains the cover rows (and (12))
    assert res.value <= conn + 1e-6  # a relaxation of the connected cover
    assert np.all(np.diff(res.history) >= -1e-6)  # rounds only add rows
    return cover, res.value, conn


def _connectable(seed: int):
    problem = random_problem(seed, min_overlap_m=2.0, pinned=seed % 4 == 0)
    return problem if exhaustive_optimum(problem, connectivity=True) is not None else None


#: Random instances (11 candidates, 2 m overlap) with a connected cover: 17 of seeds 0-59, among
#: them seeds 17 and 43 whose connected optimum is above the plain one (7 > 4, 5 > 4).
CONNECTABLE = [s for s in range(60) if _connectable(s) is not None]


def test_there_are_connectable_random_instances() -> None:
    assert len(CONNECTABLE) >= 10


@pytest.mark.parametrize("seed", CONNECTABLE)
@pytest.mark.parametrize("with_row", [False, True])
def test_never_above_the_exhaustive_optimum(seed: int, with_row: bool) -> None:
    _check(_connectable(seed), with_row=with_row)


@pytest.mark.parametrize("seed", FAR_SEEDS)
@pytest.mark.parametrize("with_row", [False, True])
def test_far_above_plain_never_above(seed: int, with_row: bool) -> None:
    _check(_far_above(seed), with_row=with_row)


def test_strictly_stronger_than_the_cover_lp_on_some_far_instance() -> None:
    gains = [_check(_far_above(s), with_row=False) for s in FAR_SEEDS]
    assert any(v > c + 0.25 for c, v, _ in gains)


# ---------------------------------------------------------------------------------------------
# Input errors
# ---------------------------------------------------------------------------------------------


def test_needs_a_connected_presolve() -> None:
    problem = cycle(5)
    pre = presolve(problem, connectivity=False)
    with pytest.raises(ParameterError, match="connectivity=True"):
        arborescence_lp(pre)
    with pytest.raises(ParameterError, match="margin"):
        arborescence_lp(_presolved(problem), margin=0.0)
