"""Tests of :mod:`planner.network.lns_worker`: the LNS in a second process beside the MILP.

The worker must only ever hand back connected covers that shrink, end when asked (and when
its time is up), leave no process behind, and :func:`solve_network` must give the same
guarantees with it as without it (exhaustive optimum on small instances, valid plan and bound
when stopped).
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_network import _sample_problem, exhaustive_optimum
from test_network_scale import FAR_SEEDS, _far_above, _presolved

import planner.network.lns_worker as lw
import planner.network.milp as milp
from planner.network.check import check_solution
from planner.network.lns_worker import LnsWorker
from planner.network.milp import NetworkOptions, solve_network
from planner.network.problem import CoverProblem

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def block15() -> CoverProblem:
    return _sample_problem("block", grid_step_m=4.0, min_overlap_m=15.0)


def _worker(problem: CoverProblem, *, seconds: float, seed: int = 0):
    """A worker from a deliberately poor connected cover: every reduced candidate."""
    pre = _presolved(problem)
    start = np.arange(pre.n_candidates, dtype=np.int64)
    assert check_solution(problem, pre.rows[start]) == []
    worker = LnsWorker(
        pre, problem.xy[pre.rows], start, seconds=seconds, seed=seed, neighbour_rows=True
    )
    return worker, pre, start


def test_worker_sends_shrinking_connected_covers_and_ends(block15: CoverProblem) -> None:
    worker, pre, start = _worker(block15, seconds=8.0)
    plans = []
    t = time.perf_counter()
    while time.perf_counter() - t < 6.0:
        plans += worker.poll()
        time.sleep(0.1)
    more, summary = worker.finish()
    plans += more
    assert worker._proc.returncode is not None  # the child has ended
    assert plans, "from every candidate, the LNS must find smaller plans"
    sizes = [len(p) for p in plans]
    assert sizes == sorted(sizes, reverse=True) and len(set(sizes)) == len(sizes)
    assert sizes[0] < len(start)
    for plan in plans:
        assert check_solution(block15, pre.rows[plan]) == []
    assert summary.steps is not None and summary.steps >= 1
    assert summary.improvements == len(plans)


def test_worker_ends_at_once_when_asked(block15: CoverProblem) -> None:
    worker, _pre, _start = _worker(block15, seconds=120.0, seed=1)
    time.sleep(3.0)
    t = time.perf_counter()
    _plans, _summary = worker.finish()
    assert time.perf_counter() - t < lw.JOIN_S + 2.0
    assert worker._proc.returncode is not None


def test_worker_keeps_to_its_deadline(block15: CoverProblem) -> None:
    worker, _pre, _start = _worker(block15, seconds=4.0, seed=2)
    try:
        worker._proc.wait(4.0 + 10.0)  # start-up, one sub-MILP step past the deadline at most
    finally:
        _plans, summary = worker.finish()
    assert summary.steps is not None  # it ended by itself and said so


def test_a_script_without_a_main_guard_runs_once(tmp_path: Path) -> None:
    """The child is a fresh interpreter that never imports the caller's ``__main__``."""
    marker = tmp_path / "runs.txt"
    script = tmp_path / "plan.py"
    script.write_text(
        "import sys\n"
        f"sys.path[:0] = [{str(ROOT)!r}, {str(ROOT / 'tests')!r}]\n"
        f"open({str(marker)!r}, 'a').write('run\\n')\n"
        "import planner.network.milp as milp\n"
        "from test_network import _sample_problem\n"
        "from planner.network.milp import NetworkOptions, solve_network\n"
        "milp.LNS_MIN_CANDIDATES = 1\n"
        "p = _sample_problem('block', grid_step_m=4.0, min_overlap_m=15.0)\n"
        "r = solve_network(p, NetworkOptions(time_limit_s=8, exact_search=False))\n"
        "print(r.model_size.get('lns_process'), r.objective)\n"
    )
    out = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=120, cwd=tmp_path
    )
    assert out.returncode == 0, out.stderr
    assert marker.read_text() == "run\n"
    assert "Fatal Python error" not in out.stderr


@pytest.mark.parametrize("seed", FAR_SEEDS[:4])
def test_solve_with_the_worker_matches_exhaustive_search(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(milp, "LNS_MIN_CANDIDATES", 1)  # every problem "gets the LNS"
    monkeypatch.setattr(lw, "usable_cpus", lambda: 2)
    problem = _far_above(seed)
    expected = exhaustive_optimum(problem, connectivity=True)
    t = time.perf_counter()
    res = solve_network(problem, NetworkOptions(time_limit_s=30, exact_search=False))
    assert res.status == "optimal" and res.objective == expected == res.bound
    assert check_solution(problem, res.chosen) == []
    assert res.model_size["lns_process"] is True  # it started, then was ended
    # proven: the worker is killed, not waited for (its start-up alone takes 1-3 s)
    assert time.perf_counter() - t < lw.JOIN_S


def test_finish_without_waiting_kills_at_once(block15: CoverProblem) -> None:
    worker, _pre, _start = _worker(block15, seconds=120.0, seed=3)
    t = time.perf_counter()
    _plans, _summary = worker.finish(wait_s=0.0)
    assert time.perf_counter() - t < 1.5
    assert worker._proc.returncode is not None


def test_worker_runs_beside_the_milp_and_the_plan_is_valid(
    block15: CoverProblem, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(milp, "LNS_MIN_CANDIDATES", 1)
    monkeypatch.setattr(lw, "usable_cpus", lambda: 2)
    res = solve_network(block15, NetworkOptions(time_limit_s=10, exact_search=False))
    size = res.model_size
    assert res.status == "optimal" or size.get("lns_process") is True
    assert check_solution(block15, res.chosen) == []
    assert res.bound <= res.objective


def test_one_cpu_or_the_option_off_runs_the_lns_before_the_milp(
    block15: CoverProblem, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(milp, "LNS_MIN_CANDIDATES", 1)
    monkeypatch.setattr(milp, "PROBE_MAX_S", 0.2)

    def no_worker(*_args: object, **_kwargs: object) -> None:
        raise AssertionError("no second process on one CPU or with lns_process=False")

    monkeypatch.setattr(milp, "LnsWorker", no_worker)
    monkeypatch.setattr(lw, "usable_cpus", lambda: 1)
    res = solve_network(block15, NetworkOptions(time_limit_s=6, exact_search=False))
    assert check_solution(block15, res.chosen) == []
    assert "lns_process" not in res.model_size
    monkeypatch.setattr(lw, "usable_cpus", lambda: 2)
    res = solve_network(
        block15, NetworkOptions(time_limit_s=6, lns_process=False, exact_search=False)
    )
    assert "lns_process" not in res.model_size


def test_stop_ends_the_worker_too(block15: CoverProblem, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(milp, "LNS_MIN_CANDIDATES", 1)
    monkeypatch.setattr(milp, "PROBE_MAX_S", 0.2)
    monkeypatch.setattr(lw, "usable_cpus", lambda: 2)
    started: list[LnsWorker] = []
    real = milp.LnsWorker

    def spy(*args: object, **kwargs: object) -> LnsWorker:
        w = real(*args, **kwargs)  # type: ignore[arg-type]
        started.append(w)
        return w

    monkeypatch.setattr(milp, "LnsWorker", spy)
    t0 = time.perf_counter()
    res = solve_network(
        block15,
        NetworkOptions(
            time_limit_s=120, exact_search=False, stop=lambda: time.perf_counter() - t0 > 6.0
        ),
    )
    assert time.perf_counter() - t0 < 6.0 + lw.JOIN_S + 5.0
    assert check_solution(block15, res.chosen) == []
    for w in started:
        assert w._proc.returncode is not None


def test_a_child_that_dies_at_start_up_leaves_the_solve_unharmed(
    block15: CoverProblem, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(lw, "_CHILD", "import sys; sys.exit(3)")
    worker, _pre, _start = _worker(block15, seconds=60.0, seed=0)
    t = time.perf_counter()
    plans, summary = worker.finish()
    assert time.perf_counter() - t < lw.JOIN_S
    assert plans == [] and summary.steps is None
    assert not Path(worker._path).exists()  # the job file it never read is gone too
    monkeypatch.setattr(milp, "LNS_MIN_CANDIDATES", 1)
    monkeypatch.setattr(lw, "usable_cpus", lambda: 2)
    res = solve_network(block15, NetworkOptions(time_limit_s=6, exact_search=False))
    assert check_solution(block15, res.chosen) == []
    assert res.model_size["lns_process"] is True and res.model_size["lns_steps"] is None
