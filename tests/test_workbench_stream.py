"""Streaming the network solve into the workbench (issue 10), with real solves (no browser).

The town block at its default 34 m of overlap is a real slow solve: its greedy first plan
arrives within a second of the network stage, then better plans and bounds stream in, and no
run has proven its optimum (README: 35-36 standpoints against a bound of 28 after 120 s). So
each test sees the incumbent drawn (provisional) long before the solve could end, and "Stop
and keep best" ends it early. (These tests used the campus until the exact small-k search of
``planner/network/kcover.py`` proved its optimum about a second after the first plan.)
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from workbench_fixtures import second_tab

from planner.params import PlanParameters
from planner.pipeline import check
from planner.site.model import load_site
from workbench.app import AppOptions, running_app
from workbench.session import Session, improving_text
from workbench.sites import defaults_for

LIMIT_S = 120.0  # far beyond the time this test lets the solver run


@pytest.fixture(scope="module")
def block(samples):
    return load_site(samples / "block.geojson")


@pytest.fixture(scope="module")
def campus(samples):
    return load_site(samples / "campus.geojson")


def wait_for(pred: Callable[[], Any], timeout: float, what: str) -> Any:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = pred()
        if got:
            return got
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _drawn(s: Session) -> list[Any]:
    return [r for _, r, drawn in list(s.stream_log) if drawn]


def test_improving_text_in_words():
    from planner.network.options import NetworkProgress

    r = NetworkProgress("lns", 12.4, 28, 18.0, 10 / 28)
    assert improving_text(r).startswith("Improving… 28 standpoints, bound 18, gap 36 %, 12 s")
    assert "no plan yet" in improving_text(NetworkProgress("presolve", 1.0, None, 0.0, None))


@pytest.mark.parametrize("backend", ["process", "thread"])
def test_incumbents_stream_and_stop_keeps_a_valid_plan(block, backend):
    params = defaults_for(block.name)
    opts = AppOptions(backend=backend, debounce_s=0.0, time_limit_s=LIMIT_S, plan_on_start=False)
    with running_app(block, options=opts) as app:
        s = app.session
        t0 = time.monotonic()
        s.request_plan(debounce_s=0.0)
        assert s.gui.stop.visible  # the button is there while the job runs
        # >= 2 reports of the real solve reach the session before the final plan, and the first
        # plan is drawn (provisional) at once
        wait_for(lambda: len(s.stream_log) >= 2 and _drawn(s), 90, "two network reports")
        t_first = time.monotonic() - t0
        assert s.plan is None and s.runner.busy  # still solving: no final plan yet
        first = _drawn(s)[0]
        assert s.provisional is not None and len(s.standpoints) == first.objective
        assert len(s._markers) == first.objective  # the incumbent's markers are in the scene
        assert s.colouring is not None and s.colouring.unscanned_length_m < 1.0
        assert "Improving…" in s.gui.status.content
        assert "improving" in s.gui.metrics.content and "At least needed" in s.gui.metrics.content
        assert s.stop_solve()
        t_stop = time.monotonic()
        assert s.wait_idle(90)
        t_done = time.monotonic()
        solver = s.plan["solver"]
        assert solver["status"] == "feasible", solver  # stopped: not proven optimal
        # stopped, not timed out: the network stage ended well inside its limit
        assert solver["seconds"] < 0.8 * LIMIT_S, (t_first, t_done - t_stop, solver["seconds"])
        assert s.provisional is None and not s.gui.stop.visible
        assert "Stopped early" in s.gui.status.content
        assert solver["bound"] <= solver["objective"] == len(s.standpoints)
        assert s.route_polyline is not None  # the route was planned for the kept plan
        ev, _ = check(block, params, s.standpoints.xy)
        assert ev.connected and len(ev.uncovered) == 0, ev.uncovered
        assert solver["objective"] <= first.objective  # kept the best, not an older incumbent


def test_a_stream_never_reaches_another_session(block, campus):
    opts = AppOptions(
        backend="process", debounce_s=0.0, time_limit_s=LIMIT_S, shared=False, plan_on_start=False
    )
    p = defaults_for(block.name)
    with running_app(block, options=opts) as a, second_tab() as other:
        s1 = Session(a, a.server, block, params=p, plan_on_start=False)
        # the other tab plans the campus without connectivity: done in seconds, while the
        # block's connected solve streams on (the block's plain cover is not proven in 120 s)
        s2 = Session(
            a, other, campus, params=PlanParameters(connectivity=False), plan_on_start=False
        )
        try:
            s1.request_plan(debounce_s=0.0)
            s2.request_plan(debounce_s=0.0)
            wait_for(lambda: _drawn(s1), 90, "session 1's first incumbent")
            assert s2.wait_idle(90)
            assert s2.plan["parameters"]["connectivity"] is False
            assert s2.provisional is None
            # every report s2 got came from its own (unconnected) solve
            k2 = s2.plan["solver"]["objective"]
            assert all(r.objective is None or r.objective >= k2 for _, r, _ in s2.stream_log)
            n2 = len(s2.stream_log)
            assert s1.stop_solve() and not s2.stop_solve()  # s2 has nothing to stop
            assert s1.wait_idle(90)
            assert len(s2.stream_log) == n2  # s1's stream did not touch s2
            assert np.array_equal(s2.standpoints.xy, np.array(
                [[q["x"], q["y"]] for q in s2.plan["standpoints"]]
            ))  # fmt: skip
        finally:
            s1.close()
            s2.close()


def test_a_newer_request_replaces_the_stream(block):
    # 30 s: the connected solve still runs when the first plan is drawn (a few seconds in), and
    # the block's plain cover that replaces it ends at its limit (it is not proven in 120 s)
    opts = AppOptions(backend="process", debounce_s=0.0, time_limit_s=30.0, plan_on_start=False)
    with running_app(block, options=opts) as app:
        s = app.session
        s.request_plan(debounce_s=0.0)
        wait_for(lambda: _drawn(s), 90, "the first incumbent")
        s.gui.connectivity.value = False  # a new request: the connected solve is cancelled
        assert s.wait_idle(90)
        assert s.runner.cancelled_runs == 1
        assert s.plan["parameters"]["connectivity"] is False and s.provisional is None
        # the log holds the plain solve's reports only: no LNS (connected solves alone run
        # it) and one non-increasing sequence of plans ending at the plan shown
        assert all(r.stage != "lns" for _, r, _ in s.stream_log)
        sizes = [r.objective for _, r, _ in s.stream_log if r.objective is not None]
        assert sizes == sorted(sizes, reverse=True)
        assert sizes[-1] == s.plan["solver"]["objective"]
