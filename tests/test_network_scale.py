"""Tests of the network stage at scale: bounds, LNS, cuts, progress, stopping, time limit, SIGINT.

Known answers: the corridor instance (two target walls joined only by a chain of ``L`` relay
candidates: plain optimum 2, connected optimum ``L + 1``). Bound techniques are checked against
exhaustive search; every cut the separation routines produce is checked against every
connected cover of small random instances.
"""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from test_network import _sample_problem, exhaustive_optimum, random_problem

from planner.network.bounds import cover_bound, packing_bound
from planner.network.check import check_solution
from planner.network.connectivity import analyse_connectivity, overlap_adjacency, target_matrix
from planner.network.lns import LnsSettings, improve_by_lns, warm_start
from planner.network.milp import NetworkOptions, NetworkProgress, solve_network
from planner.network.presolve import presolve
from planner.network.problem import CoverProblem, problem_from_matrix
from planner.network.separation import (
    SeparationGraph,
    separate_fractional,
    separate_groups,
    terminal_groups,
)

ROOT = Path(__file__).resolve().parents[1]


def corridor(length: int, *, decoys: int = 3) -> CoverProblem:
    """Targets A and B at the ends of a chain of ``length + 1`` candidates (see module doc).

    Candidate ``i`` scans link pieces ``i - 1`` and ``i`` (5 m each, not targets); 0 also
    scans A, ``length`` also scans B. Decoys scan A and B but share only 1 m (piece C) with
    each other and nothing with the chain: with ``min_overlap_m = 5`` the only connected covers
    use the whole chain, while two decoys (or one decoy) cover A and B.
    """
    n_chain = length + 1
    n = n_chain + decoys
    pieces = 2 + length + 1  # A, B, links 0..length-1, C
    scan = np.zeros((n, pieces), bool)
    scan[0, 0] = scan[length, 1] = True
    for i in range(length):
        scan[i, 2 + i] = scan[i + 1, 2 + i] = True
    for d in range(decoys):
        scan[n_chain + d, [0 if d % 2 == 0 else 1, pieces - 1]] = True
    lengths = np.r_[1.0, 1.0, np.full(length, 5.0), 1.0]
    target = np.r_[True, True, np.zeros(length + 1, bool)]
    return problem_from_matrix(scan, lengths, target=target, min_overlap_m=5.0)


def connected_covers(problem: CoverProblem) -> list[np.ndarray]:
    """Every connected cover (0/1 vectors), by enumeration (n <= 12)."""
    n = problem.n_candidates
    out = []
    for k in range(1, n + 1):
        for combo in itertools.combinations(range(n), k):
            rows = np.array(combo)
            if not check_solution(problem, rows):
                x = np.zeros(n)
                x[rows] = 1.0
                out.append(x)
    return out


# ---------------------------------------------------------------------------------------------
# Known answers and exhaustive agreement where the connected optimum is far above the plain one
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("length", [3, 6])
def test_corridor_needs_the_whole_chain(length: int) -> None:
    problem = corridor(length)
    plain = solve_network(problem, NetworkOptions(connectivity=False, time_limit_s=20))
    conn = solve_network(problem, NetworkOptions(time_limit_s=20))
    assert plain.objective == 2 and plain.status == "optimal"
    assert conn.objective == length + 1 and conn.status == "optimal"
    assert conn.bound == length + 1


def strip_problem(seed: int, *, n_cand: int = 11) -> CoverProblem:
    """Random candidates on a 60 m x 10 m strip: a few short target pieces, many link pieces.

    A candidate scans a piece within 12 m unless a random occlusion (probability 0.2) hides
    it; link pieces (5 m, not targets) give the overlap, 10 m of it makes neighbours. Targets
    spread along the strip need relays between them.
    """
    rng = np.random.default_rng(seed)
    cand = rng.uniform([0, 0], [60, 10], size=(n_cand, 2))
    links = rng.uniform([0, 0], [60, 10], size=(40, 2))
    tgts = rng.uniform([0, 0], [60, 10], size=(4, 2))
    mid = np.vstack([tgts, links])
    scan = np.linalg.norm(cand[:, None] - mid[None], axis=2) <= 12.0
    scan &= rng.random(scan.shape) > 0.2
    lengths = np.r_[np.ones(4), np.full(len(links), 5.0)]
    target = np.r_[np.ones(4, bool), np.zeros(len(links), bool)]
    return problem_from_matrix(scan, lengths, xy=cand, target=target, min_overlap_m=10.0)


def _far_above(seed: int) -> CoverProblem | None:
    problem = strip_problem(seed)
    if len(problem.targets) < 4:
        return None
    conn = exhaustive_optimum(problem, connectivity=True)
    plain = exhaustive_optimum(problem, connectivity=False)
    if conn is None or conn < plain + 2:
        return None
    return problem


FAR_SEEDS = [s for s in range(60) if _far_above(s) is not None][:6]


def test_there_are_instances_far_above_the_plain_optimum() -> None:
    assert len(FAR_SEEDS) >= 3


@pytest.mark.parametrize("seed", FAR_SEEDS)
@pytest.mark.parametrize("fractional", ["none", "groups", "all"])
def test_exhaustive_agreement_far_above_plain(seed: int, fractional: str) -> None:
    problem = _far_above(seed)
    expected = exhaustive_optimum(problem, connectivity=True)
    res = solve_network(problem, NetworkOptions(time_limit_s=30, fractional_cuts=fractional))
    assert res.status == "optimal" and res.objective == expected == res.bound
    assert check_solution(problem, res.chosen) == []


# ---------------------------------------------------------------------------------------------
# One regression test per bound technique: never above the exhaustive optimum
# ---------------------------------------------------------------------------------------------


def _presolved(problem: CoverProblem):
    report = analyse_connectivity(problem)
    allowed = np.isin(report.component, report.feasible_components)
    return presolve(problem, connectivity=True, allowed=allowed)


@pytest.mark.parametrize("seed", range(10))
def test_packing_and_cover_bounds_are_valid(seed: int) -> None:
    problem = random_problem(seed, pinned=seed % 3 == 0)
    plain = exhaustive_optimum(problem, connectivity=False)
    conn = exhaustive_optimum(problem, connectivity=True)
    forced = np.zeros(problem.n_candidates, bool)
    forced[problem.pinned] = True
    scan = sp.csr_matrix(problem.scan)[:, problem.targets]
    assert packing_bound(scan, forced) <= plain
    if conn is None:
        return
    pre = _presolved(problem)
    empty = np.zeros(0, np.int64)
    bound, _ = cover_bound(pre, problem.n_candidates, empty, time_limit_s=10, seed=0)
    assert plain <= bound <= conn  # the plain cover of the reduced problem lies in between


def test_packing_bound_by_hand() -> None:
    # Pieces 0 and 1 have disjoint scanners {0}, {1, 2}; piece 2 is scanned by 0 and 2.
    cover = sp.csr_matrix(np.array([[1, 0, 1], [0, 1, 0], [0, 1, 1]], bool))
    assert packing_bound(cover, np.zeros(3, bool)) == 2
    assert packing_bound(cover, np.array([False, False, True])) == 2  # forced 2, then piece 0
    assert packing_bound(cover.tocsc(), np.zeros(3, bool)) == 2  # CSC is taken as it is


@pytest.mark.parametrize("seed", range(6))
def test_greedy_on_masked_components_equals_greedy_on_sliced_ones(seed: int) -> None:
    """Two copies of a random site that share no overlap: two feasible components.

    The baseline masks each component in the whole matrices instead of slicing them; its plan
    must be the one the sliced computation gives (the smaller of the two components' plans).
    """
    from planner.network.greedy import cover_then_repair, greedy_cover

    base = random_problem(seed, n_cand=9, n_pieces=12, min_overlap_m=1.0)
    if exhaustive_optimum(base, connectivity=True) is None:
        pytest.skip("this seed has no connected cover")
    n = base.n_candidates
    scan = sp.vstack([base.scan, base.scan]).tocsr()
    both = problem_from_matrix(
        scan,
        base.piece_length_m,
        target=base.piece_target_length_m > 0,
        min_overlap_m=base.min_overlap_m,
    )
    ov = base.overlap_m.toarray()
    ov2 = ov * np.random.default_rng(seed).uniform(0.5, 1.0, ov.shape)
    ov2 = np.minimum(ov2, ov2.T)
    import dataclasses

    both = dataclasses.replace(both, overlap_m=sp.csr_matrix(sp.block_diag([ov, ov2])))
    report = analyse_connectivity(both)
    cover = target_matrix(both)
    adj = overlap_adjacency(both)
    weight = both.piece_target_length_m[both.targets]
    want = []
    for c in report.feasible_components:
        rows = np.flatnonzero(report.component == c)
        local = cover_then_repair(
            cover[rows], weight, adj[rows][:, rows].tocsr(), np.zeros(len(rows), bool)
        )
        want.append(rows[local])
    got = greedy_cover(both, connectivity=True, report=report, cover=cover, adjacency=adj)
    assert not check_solution(both, got)
    best = min(want, key=len)
    assert len(got) == len(best)
    np.testing.assert_array_equal(got, np.sort(best))
    assert len(report.feasible_components) >= 1 and n == base.n_candidates


def _check_cuts_hold(problem: CoverProblem, cuts, covers) -> None:
    pre = _presolved(problem)
    for cut in cuts:
        for x in covers:
            xl = x[pre.rows]
            lhs = xl[cut.plus].sum() - xl[cut.sep].sum()
            assert lhs <= cut.rhs + 1e-9, (cut, np.flatnonzero(xl))


@pytest.mark.parametrize("seed", range(12))
def test_fractional_cuts_hold_for_every_connected_cover(seed: int) -> None:
    if seed % 2:
        problem = strip_problem(seed, n_cand=10)
    else:
        problem = random_problem(seed, n_cand=10, min_overlap_m=5.0)
    if exhaustive_optimum(problem, connectivity=True) is None:
        pytest.skip("no connected cover")
    pre = _presolved(problem)
    if pre.adjacency is None or pre.n_candidates < 3:
        pytest.skip("reduced to a trivial problem")
    covers = [x for x in connected_covers(problem)]
    # the connected covers of the original problem that survive presolve
    covers = [x for x in covers if x[np.setdiff1d(np.arange(len(x)), pre.rows)].sum() == 0]
    g = SeparationGraph.of(pre.adjacency, pre.cover, pre.forced)
    rng = np.random.default_rng(seed)
    for _ in range(20):
        vals = rng.random(pre.n_candidates) * (rng.random(pre.n_candidates) < 0.6)
        cuts = separate_fractional(g, vals, margin=0.0) + separate_groups(
            g, vals, terminal_groups(g), margin=0.0
        )
        _check_cuts_hold(problem, cuts, covers)


def test_group_cut_on_the_corridor() -> None:
    problem = corridor(4, decoys=0)  # no presolve: it would force the whole chain
    g = SeparationGraph.of(
        overlap_adjacency(problem), target_matrix(problem), np.zeros(problem.n_candidates, bool)
    )
    vals = np.full(problem.n_candidates, 0.3)
    cuts = separate_groups(g, vals, terminal_groups(g))
    assert cuts, "a chain at 0.3 violates every separator cut"
    for cut in cuts:  # every middle node of the chain is a separator alone
        assert cut.rhs == -1 and len(cut.sep) == 1
    # a deadline already passed: no max-flow runs, nothing is found (SCIP's callback then
    # returns before the time limit instead of after a whole round)
    assert separate_groups(g, vals, terminal_groups(g), deadline=time.perf_counter()) == []
    assert separate_groups(g, vals, terminal_groups(g), deadline=time.perf_counter() + 60)


def test_lns_keeps_a_valid_plan_and_never_grows() -> None:
    problem = _sample_problem("block", grid_step_m=4.0, min_overlap_m=15.0)
    pre = _presolved(problem)
    start = warm_start(pre, connectivity=True, deadline=time.perf_counter() + 30)
    res = improve_by_lns(
        pre, problem.xy[pre.rows], start, LnsSettings(deadline=time.perf_counter() + 4)
    )
    assert len(res.chosen) <= len(start)
    assert check_solution(problem, pre.rows[res.chosen]) == []


# ---------------------------------------------------------------------------------------------
# Time limit, stop, progress
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def block15() -> CoverProblem:
    return _sample_problem("block", grid_step_m=4.0, min_overlap_m=15.0)


@pytest.mark.parametrize("limit", [0.01, 1.0, 3.0])
def test_time_limit_covers_the_whole_stage(block15: CoverProblem, limit: float) -> None:
    t = time.perf_counter()
    res = solve_network(block15, NetworkOptions(time_limit_s=limit))
    wall = time.perf_counter() - t
    assert check_solution(block15, res.chosen) == []
    # analysis + greedy always run (they give the plan); the rest honours the limit
    assert wall <= max(limit, res.model_size["first_plan_s"]) + 1.5
    assert res.bound >= res.model_size["packing_bound"] > 1
    assert res.bound <= res.objective


@pytest.mark.parametrize("polls", [1, 3, 10, 40])
def test_stop_at_any_moment_keeps_a_valid_plan(polls: int) -> None:
    problem = _far_above(FAR_SEEDS[0])
    expected = exhaustive_optimum(problem, connectivity=True)
    count = {"n": 0}

    def stop() -> bool:
        count["n"] += 1
        return count["n"] > polls

    res = solve_network(problem, NetworkOptions(time_limit_s=30, stop=stop))
    assert check_solution(problem, res.chosen) == []
    assert res.bound <= expected <= res.objective
    assert res.status == ("optimal" if res.objective == res.bound else "feasible")


@pytest.mark.parametrize("polls", [1, 2, 3, 5, 8, 13, 21])
def test_a_milp_stopped_in_any_callback_returns_a_plan_or_none(
    block15: CoverProblem, polls: int
) -> None:
    """A stop at a candidate solution must not hand back a plan whose lazy rows never came."""
    from planner.network.lp import build_cuts_model
    from planner.network.scip import MilpSettings, solve_milp

    pre = _presolved(block15)
    start = warm_start(pre, connectivity=True, deadline=time.perf_counter() + 30)
    count = {"n": 0}

    def stop() -> bool:
        count["n"] += 1
        return count["n"] > polls

    built = build_cuts_model(pre, len(start), start)
    out = solve_milp(
        pre,
        built,
        MilpSettings(time_limit_s=30, separator_cuts=True, neighbour_rows=True, should_stop=stop),
    )
    if out.chosen is not None:
        assert check_solution(block15, pre.rows[out.chosen]) == []


def test_stop_from_another_thread(block15: CoverProblem) -> None:
    stop = threading.Event()
    timer = threading.Timer(3.0, stop.set)
    timer.start()
    t = time.perf_counter()
    res = solve_network(block15, NetworkOptions(time_limit_s=120, stop=stop.is_set))
    timer.cancel()
    assert time.perf_counter() - t < 3.0 + 5.0
    assert check_solution(block15, res.chosen) == []
    if res.status != "optimal":
        assert "stopped on request" in res.message


def test_progress_streams_plans_and_bounds(block15: CoverProblem) -> None:
    seen: list[NetworkProgress] = []
    res = solve_network(block15, NetworkOptions(time_limit_s=20, on_progress=seen.append))
    assert seen[0].stage == "greedy" and seen[0].chosen is not None
    assert seen[-1].stage == "done"
    plans = [p for p in seen if p.chosen is not None]
    sizes = [len(p.chosen) for p in plans]
    assert sizes == sorted(sizes, reverse=True) and len(set(sizes)) == len(sizes)
    for p in plans:
        assert check_solution(block15, p.chosen) == [] and p.objective == len(p.chosen)
    bounds = [p.bound for p in seen]
    assert all(b <= res.objective for b in bounds)
    assert seen[-1].objective == res.objective and seen[-1].bound == res.bound


# ---------------------------------------------------------------------------------------------
# Ctrl-C during the SCIP solve
# ---------------------------------------------------------------------------------------------


def test_first_sigint_during_the_solve_stops_at_once(tmp_path: Path) -> None:
    out = tmp_path / "plan.json"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "planner", "plan", str(ROOT / "sample_sites" / "block.geojson")]
    cmd += ["--min-overlap-m", "30", "--time-limit-s", "300", "--out", str(out)]
    proc = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    lines = []
    for line in proc.stderr:
        lines.append(line)
        if "solving with SCIP" in line or "large-neighbourhood" in line:
            break
    time.sleep(1.0)
    t = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    rc = proc.wait(timeout=30)
    assert rc == 130, "".join(lines) + proc.stderr.read()
    assert time.perf_counter() - t < 10
    assert not out.exists()
    time.sleep(1.0)
    assert _lns_children() == [], "the LNS process outlived the Ctrl-C"


def _lns_children() -> list[int]:
    """Running LNS worker processes (planner.network.lns_worker's children), by pid."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        if b"lns_worker import _child" in cmd:
            found.append(int(entry.name))
    return found


def test_make_plan_passes_progress_and_stop_through() -> None:
    from planner.params import PlanParameters
    from planner.pipeline import make_plan
    from planner.site.model import load_site

    site = load_site(ROOT / "sample_sites" / "square.geojson")
    seen: list[NetworkProgress] = []
    res = make_plan(
        site,
        PlanParameters(min_overlap_m=10.0),
        route=False,
        on_network_progress=seen.append,
        stop=lambda: False,
    )
    first = next(p for p in seen if p.chosen is not None)
    assert first.xy.shape == (len(first.chosen), 2)
    assert seen[-1].stage == "done" and seen[-1].objective == len(res.plan["standpoints"])


# ---------------------------------------------------------------------------------------------
# The probe: a first short MILP run on problems that get the LNS
# ---------------------------------------------------------------------------------------------


def test_a_probe_that_proves_the_optimum_ends_the_call(monkeypatch: pytest.MonkeyPatch) -> None:
    import planner.network.milp as milp

    monkeypatch.setattr(milp, "LNS_MIN_CANDIDATES", 1)  # every problem "gets the LNS"
    problem = _far_above(FAR_SEEDS[0])
    expected = exhaustive_optimum(problem, connectivity=True)
    res = solve_network(
        problem, NetworkOptions(time_limit_s=30, lns_process=False, exact_search=False)
    )
    assert res.status == "optimal" and res.objective == expected
    assert res.model_size["probe_bound"] == expected
    assert "lns_steps" not in res.model_size  # nothing ran after the probe
    assert "cover_bound" not in res.model_size
    assert check_solution(problem, res.chosen) == []


def test_stages_go_on_after_a_probe_cut_short(
    monkeypatch: pytest.MonkeyPatch, block15: CoverProblem
) -> None:
    import planner.network.milp as milp

    monkeypatch.setattr(milp, "LNS_MIN_CANDIDATES", 1)
    monkeypatch.setattr(milp, "PROBE_MAX_S", 0.2)  # too short to prove anything here
    res = solve_network(
        block15, NetworkOptions(time_limit_s=12, lns_process=False, exact_search=False)
    )
    size = res.model_size
    assert size["probe_s"] < 5.0  # the probe's 0.2 s plus building its model and SCIP's exit
    assert res.status == "optimal" or "lns_steps" in size
    assert check_solution(block15, res.chosen) == []
    assert res.bound <= res.objective
