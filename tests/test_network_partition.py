"""The partition lower bound (``bench/partition_bound.py``; measured, not adopted: README
method note "Partition bound") against hand work and exhaustive search.

Known answer: the corridor of ``tests/test_network_scale.py`` (plain optimum 2, connected
optimum ``L + 1``) cut in the middle of its chain: the bound is ``L + 1``. Property: on small
random instances and random partitions the bound never exceeds the exhaustive connected
optimum, and each part's bound equals an exhaustive ``LB_r`` written here (independent of the
bound's code). The same tests catch the two wrong variants the module docstring warns about:
requiring each part connected instead of condition (c), and the excess-length row (12) on the
sub-problem with its virtual node.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from test_network import exhaustive_optimum, random_problem
from test_network_scale import corridor, strip_problem

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))  # not adopted: bench/

import partition_bound as partition
from partition_bound import (
    bisection_parts,
    check_partition,
    coupled_bound,
    kmeans_parts,
    owned_targets,
    part_problem,
    partition_bound,
    restriction_ok,
    spectral_parts,
)

from planner.errors import ParameterError, SolverError
from planner.network.bounds import excess_row
from planner.network.presolve import ExcessRow, Presolved, presolve
from planner.network.problem import CoverProblem


def _unreduced(problem: CoverProblem) -> Presolved:
    return presolve(problem, connectivity=True, enabled=False)


def _bound(pre: Presolved, part: np.ndarray) -> int | None:
    res = partition_bound(pre, part, deadline=time.perf_counter() + 60, part_time_s=20)
    return None if res is None else res.bound


def exhaustive_part_bound(pre: Presolved, part: np.ndarray, *, connected_part: bool) -> float:
    """``Σ_r LB_r`` by enumeration, written from the definition: (a) cover ``T_r``, (b) forced,
    (c) every component of ``G[X_r]`` meets ``∂V_r``; ``connected_part=True`` is the WRONG
    variant that asks ``G[X_r]`` connected instead of (c)."""
    g = sp.csr_matrix(pre.graph(), dtype=bool).toarray()
    cover = pre.cover.toarray()
    total = 0
    for r in np.unique(part):
        nodes = np.flatnonzero(part == r)
        owned = [t for t in range(cover.shape[1]) if np.all(part[cover[:, t]] == r)]
        forced = set(np.flatnonzero(pre.forced & (part == r)).tolist())
        if not owned and not forced:
            continue
        boundary = {int(u) for u in nodes if g[u][part != r].any()}
        best = None
        for k in range(len(nodes) + 1):
            for combo in itertools.combinations(nodes.tolist(), k):
                if not forced <= set(combo):
                    continue
                if owned and not all(cover[list(combo), t].any() for t in owned):
                    continue
                comps = _components(g, list(combo))
                if connected_part and len(comps) > 1:
                    continue
                if not connected_part and not all(c & boundary for c in comps):
                    continue
                best = k
                break
            if best is not None:
                break
        if best is None:  # only the wrong variant can be infeasible: it claims "no plan"
            assert connected_part
            return math.inf
        total += best
    return total


def _components(g: np.ndarray, nodes: list[int]) -> list[set[int]]:
    left, out = set(nodes), []
    while left:
        seen, stack = set(), [left.pop()]
        while stack:
            u = stack.pop()
            seen.add(u)
            for v in list(left):
                if g[u, v]:
                    left.discard(v)
                    stack.append(v)
        out.append(seen)
    return out


def _two_anchors(pre: Presolved, part: np.ndarray) -> bool:
    owner = owned_targets(pre, part)
    anchors = set(owner[owner >= 0].tolist()) | set(part[pre.forced].tolist())
    return len(anchors) >= 2


# ---------------------------------------------------------------------------------------------
# Hand-worked: the corridor
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("length", [3, 5])
def test_corridor_cut_in_the_middle_gives_the_connected_optimum(length: int) -> None:
    """Chain 0..L, A scanned by 0 and the decoys 3k (even), B by L and the odd decoys. Part 0 =
    chain 0..h and A's decoys, part 1 = the rest. T_0 = {A}, T_1 = {B}, ∂V_0 = {h}, ∂V_1 = {h+1}
    (decoys have no edges). LB_0 = h + 1 (a decoy alone would be a component without a boundary
    node), LB_1 = L − h: the bound is L + 1, the connected optimum, while the plain optimum is 2."""
    problem = corridor(length)
    pre = _unreduced(problem)
    n_chain, h = length + 1, length // 2
    part = np.ones(pre.n_candidates, np.int64)
    part[: h + 1] = 0
    part[n_chain::2] = 0  # decoys 0, 2 scan A
    res = partition_bound(pre, part, deadline=time.perf_counter() + 60)
    assert res is not None and res.complete
    assert [p["bound"] for p in res.parts] == [h + 1, length - h]
    assert [p["boundary"] for p in res.parts] == [1, 1]
    assert res.bound == length + 1 == exhaustive_optimum(problem, connectivity=True)
    assert exhaustive_optimum(problem, connectivity=False) == 2
    for r in (0, 1):
        assert check_partition(pre, part, part_problem(pre, part, r), r) == []
    assert restriction_ok(pre, part, np.arange(n_chain))
    # asking each part connected instead of (c) loses it here: a decoy alone is connected
    assert exhaustive_part_bound(pre, part, connected_part=True) == 2


@pytest.mark.parametrize("length", [3, 5])
def test_coupled_corridor_gives_the_connected_optimum(length: int) -> None:
    problem = corridor(length)
    pre = _unreduced(problem)
    part = np.ones(pre.n_candidates, np.int64)
    part[: length // 2 + 1] = 0
    part[length + 1 :: 2] = 0
    assert coupled_bound(pre, part, time_limit_s=20) == (length + 1, True)


def test_one_anchor_part_claims_nothing() -> None:
    problem = corridor(3)
    pre = _unreduced(problem)
    part = np.zeros(pre.n_candidates, np.int64)
    part[1] = 1  # a relay alone owns no target: only part 0 is an anchor
    assert partition_bound(pre, part, deadline=time.perf_counter() + 10) is None
    assert coupled_bound(pre, part, time_limit_s=10) is None


def test_labels_of_the_wrong_length_are_refused() -> None:
    pre = _unreduced(corridor(3))
    with pytest.raises(ParameterError, match="one label per candidate"):
        partition_bound(pre, np.zeros(3, np.int64), deadline=time.perf_counter() + 10)


def test_partitions_have_the_requested_parts() -> None:
    problem = strip_problem(3, n_cand=40)
    pre = _unreduced(problem)
    xy = problem.xy[pre.rows]
    for part in (kmeans_parts(xy, 4), bisection_parts(xy, 4), spectral_parts(pre.graph(), 4)):
        assert part.shape == (pre.n_candidates,) and set(part.tolist()) == {0, 1, 2, 3}
    sizes = np.bincount(bisection_parts(xy, 4))
    assert sizes.max() - sizes.min() <= 1


def test_a_part_out_of_time_contributes_its_forced_count_only() -> None:
    problem = corridor(5)
    pre = _unreduced(problem)
    part = np.ones(pre.n_candidates, np.int64)
    part[:3] = 0
    part[6::2] = 0  # A's decoys with A's end of the chain: two anchor parts
    res = partition_bound(pre, part, deadline=time.perf_counter() - 1.0)
    assert res is not None and not res.complete and res.bound == int(pre.forced.sum())


# ---------------------------------------------------------------------------------------------
# Property: never above the exhaustive optimum; each part equals exhaustive LB_r
# ---------------------------------------------------------------------------------------------


def _instance(seed: int, n_parts: int, strip: bool) -> tuple[CoverProblem, Presolved, np.ndarray]:
    problem = strip_problem(seed, n_cand=10) if strip else random_problem(seed, n_cand=10)
    pre = _unreduced(problem)
    part = np.random.default_rng(seed).integers(0, n_parts, pre.n_candidates)
    if strip:  # spatial parts: the strip's relays matter
        part = bisection_parts(problem.xy[pre.rows], n_parts)
    return problem, pre, part


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 4), st.booleans())
def test_bound_never_above_the_exhaustive_optimum(seed: int, n_parts: int, strip: bool) -> None:
    problem, pre, part = _instance(seed, n_parts, strip)
    opt = exhaustive_optimum(problem, connectivity=True)
    if opt is None or not len(pre.targets):
        return
    got = _bound(pre, part)
    if not _two_anchors(pre, part):
        assert got is None
        return
    assert got is not None and got <= opt
    assert got == exhaustive_part_bound(pre, part, connected_part=False)
    coupled = coupled_bound(pre, part, time_limit_s=20)
    assert coupled is not None and coupled[1] and got <= coupled[0] <= opt


def _far_cases() -> list[tuple[int, int]]:
    out = []
    for seed in range(200):
        problem, pre, part = _instance(seed, 2, True)
        if len(pre.targets) and _two_anchors(pre, part):
            opt = exhaustive_optimum(problem, connectivity=True)
            if opt is not None and opt > exhaustive_optimum(problem, connectivity=False):
                out.append((seed, opt))
        if len(out) == 8:
            break
    return out


FAR = _far_cases()


def test_the_bound_beats_the_plain_optimum_somewhere() -> None:
    """On strip instances whose connected optimum is above the plain one, bisection reaches
    above the plain optimum on at least one of them (and never above the connected one)."""
    above = 0
    for seed, opt in FAR:
        problem, pre, part = _instance(seed, 2, True)
        got = _bound(pre, part)
        assert got is not None and got <= opt
        above += got > exhaustive_optimum(problem, connectivity=False)
    assert len(FAR) >= 4 and above >= 1


def test_asking_each_part_connected_breaks_the_bound() -> None:
    """The wrong variant of (c) (``G[X_r]`` connected) exceeds the optimum on some instance:
    the property test above would fail with it."""
    bad = 0
    for seed in range(80):
        for n_parts in (2, 3):
            problem, pre, part = _instance(seed, n_parts, False)
            opt = exhaustive_optimum(problem, connectivity=True)
            if opt is None or not len(pre.targets) or not _two_anchors(pre, part):
                continue
            bad += exhaustive_part_bound(pre, part, connected_part=True) > opt
        if bad:
            break
    assert bad


def _with_copied_excess(pre: Presolved):
    """A ``part_problem`` that (wrongly, step 8) copies the reduced problem's excess row (12)
    onto the sub-problem as the LNS does for its sub-problems (``ExcessRow.restrict``), with
    ``s_ρ = 0`` for ρ: valid for sub-problems whose solutions solve the whole problem, not for
    a part."""
    real = part_problem
    ex = pre.excess
    assert ex is not None

    def wrong(pre_, part, r, owner=None):
        pp = real(pre_, part, r, owner)
        row = ex.restrict(pp.nodes)
        row = ExcessRow(
            coef_m=np.append(row.coef_m, -ex.overlap_m), rhs_m=row.rhs_m, overlap_m=ex.overlap_m
        )
        return dataclasses.replace(pp, sub=dataclasses.replace(pp.sub, excess=row))

    return wrong


def test_the_excess_row_on_the_sub_problem_breaks_the_bound(monkeypatch) -> None:
    """Step 8: with (12) on the sub-problems the bound exceeds the optimum (or the part's
    model is infeasible although the optimum's restriction solves it) on some instance."""
    bad = 0
    for seed in range(60):
        problem, pre, part = _instance(seed, 2, True)
        opt = exhaustive_optimum(problem, connectivity=True)
        if opt is None or not len(pre.targets) or not _two_anchors(pre, part):
            continue
        pre = dataclasses.replace(pre, excess=excess_row(problem, pre))
        with monkeypatch.context() as m:
            m.setattr(partition, "part_problem", _with_copied_excess(pre))
            try:
                got = _bound(pre, part)
            except SolverError:  # "infeasible": no bound at all
                got = math.inf
        bad += got is not None and got > opt
        if bad:
            break
    assert bad


def test_presolved_block_like_instance_checks() -> None:
    """On a presolved instance the sub-problems pass the independent check and the bound is
    valid for the reduced problem (presolve keeps the optimum)."""
    for seed, opt in FAR[:3]:
        problem = strip_problem(seed, n_cand=10)
        pre = presolve(problem, connectivity=True)
        if pre.n_candidates < 2:
            continue
        part = bisection_parts(problem.xy[pre.rows], 2)
        for r in np.unique(part):
            assert check_partition(pre, part, part_problem(pre, part, int(r)), int(r)) == []
        got = _bound(pre, part)
        assert got is None or got <= opt
