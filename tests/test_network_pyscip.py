"""The PySCIPOpt connectivity model of ``bench/pyscip_connected.py`` against exhaustive search.

PySCIPOpt is not in ``environment.txt``: without it the module is skipped. The instances are
small enough to enumerate every subset: the random geometric ones of ``tests/test_network.py``
and *relay chains* (candidates along a wall whose targets sit far apart, so the connected
optimum needs relays and is well above the plain optimum). The propagation rules (P1)-(P3) are
checked on their own against enumeration of every connected cover within random bounds: they
must never cut off or fix away a connected cover, in particular never an optimum.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

pytest.importorskip("pyscipopt")

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
from pyscip_connected import (
    PROP_CUTOFF,
    PyscipSettings,
    propagate_connected,
    solve_pyscip,
)
from test_network import (
    exhaustive_optimum,
    presolved_connected,
    random_problem,
    relay_gaps,
    relay_problem,
)
from test_network_bounds import connected_cover_masks

from planner.network.check import check_solution
from planner.network.connectivity import overlap_adjacency
from planner.network.problem import CoverProblem


def _solve_and_compare(problem: CoverProblem, enabled: bool, *, propagate: bool = True) -> None:
    expected = exhaustive_optimum(problem, connectivity=True)
    pre = presolved_connected(problem, enabled=enabled)
    if expected is None:
        assert pre is None  # the exact connectivity analysis agrees: no connected cover
        return
    assert pre is not None
    from planner.network.milp import _single_solution

    out = solve_pyscip(
        pre,
        pre.n_candidates,
        np.zeros(0, np.int64),  # no warm start: the handler has to find and prove it
        PyscipSettings(time_limit_s=30, propagate=propagate),
        neighbour_rows=_single_solution(pre) is None,
    )
    assert out.optimal
    assert out.chosen is not None
    assert len(out.chosen) == expected
    assert out.dual_bound <= expected + 1e-6
    assert check_solution(problem, pre.rows[out.chosen], connectivity=True) == []


@pytest.mark.parametrize("seed", range(12))
def test_random_instances_match_exhaustive_search(seed: int) -> None:
    problem = random_problem(seed, pinned=seed % 4 == 3)
    _solve_and_compare(problem, enabled=False)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    n_cand=st.integers(6, 12),
    n_pieces=st.integers(10, 24),
    window=st.integers(2, 4),
    enabled=st.booleans(),
    propagate=st.booleans(),
)
def test_relay_chains_match_exhaustive_search(
    seed: int, n_cand: int, n_pieces: int, window: int, enabled: bool, propagate: bool
) -> None:
    problem = relay_problem(seed, n_cand, n_pieces, window)
    _solve_and_compare(problem, enabled, propagate=propagate)


def test_relay_chains_need_relays() -> None:
    """The relay instances are the hard kind: connected optimum well above the plain one."""
    gaps = relay_gaps(range(30), 12, 20, 3)
    assert len(gaps) >= 10
    assert max(gaps) >= 3
    assert np.mean(gaps) >= 1.0


def _check_propagation(seed: int, relay: bool, p_zero: float, p_one: float) -> str:
    """Propagate under random bounds and compare with every connected cover within them;
    returns what the rules did (``"cutoff"``, ``"reduced"`` or ``"nothing"``)."""
    problem = relay_problem(seed, 10, 18, 3) if relay else random_problem(seed, n_cand=10)
    n = problem.n_candidates
    rng = np.random.default_rng(seed + 1)
    alive = rng.random(n) >= p_zero
    one = alive & (rng.random(n) < p_one)
    covers = []
    for rows in connected_cover_masks(problem):  # every connected cover, by enumeration
        chosen = np.zeros(n, bool)
        chosen[rows] = True
        if (chosen <= alive).all() and (chosen >= one).all():
            covers.append(chosen)
    scanners = sp.csr_matrix(problem.scan, dtype=bool)[:, problem.targets].T.tocsr()
    code, fix0, fix1 = propagate_connected(overlap_adjacency(problem), scanners, alive, one)
    if code == PROP_CUTOFF:
        assert covers == [], "cutoff although a connected cover exists within the bounds"
        return "cutoff"
    assert not (fix0 & ~alive).any() and not (fix1 & one).any()
    for chosen in covers:
        assert not (chosen & fix0).any(), "a connected cover was fixed away"
        assert (chosen | ~fix1).all(), "a node fixed to 1 is missing from a connected cover"
    return "reduced" if fix0.any() or fix1.any() else "nothing"


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    relay=st.booleans(),
    p_zero=st.floats(0.0, 0.5),
    p_one=st.floats(0.0, 0.3),
)
def test_propagation_never_cuts_off_a_connected_cover(
    seed: int, relay: bool, p_zero: float, p_one: float
) -> None:
    _check_propagation(seed, relay, p_zero, p_one)


def test_propagation_acts_on_relay_chains() -> None:
    """The rules do fire (fixings and cutoffs), and stay sound, on relay chains."""
    seen = [_check_propagation(seed, True, 0.2, 0.2) for seed in range(40)]
    assert seen.count("reduced") >= 5
    assert seen.count("cutoff") >= 1


def test_propagation_fixes_an_articulation_between_forced_nodes() -> None:
    """Path 0-1-2-3-4 with 0 and 4 fixed to 1: 1, 2, 3 must be taken; 5 (off the path) not."""
    n = 6
    dense = np.zeros((n, n), bool)
    dense[[0, 1, 2, 3, 1], [1, 2, 3, 4, 5]] = True
    adj = sp.csr_matrix(dense | dense.T)
    scanners = sp.csr_matrix(np.eye(n, dtype=bool)[[0, 4]])  # two targets: nodes 0 and 4
    alive = np.ones(n, bool)
    one = np.zeros(n, bool)
    one[[0, 4]] = True
    code, fix0, fix1 = propagate_connected(adj, scanners, alive, one)
    assert code != PROP_CUTOFF
    assert fix1.tolist() == [False, True, True, True, False, False]
    assert not fix0.any()
    alive[2] = False  # now 0 and 4 are separated: cutoff
    code, _, _ = propagate_connected(adj, scanners, alive, one)
    assert code == PROP_CUTOFF
