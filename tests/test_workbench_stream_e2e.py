"""Browser test of the streamed network solve (issue 10): the page shows the provisional
incumbent ("Improving… … provisional") while a real solve runs, and the "Stop and keep best"
button ends it with a valid plan (Playwright + chromium, process workers). The site is the town
block at its default 34 m of overlap, whose optimum no run has proven (README: 35-36
standpoints against a bound of 28 after 120 s): the campus is proven optimal within a few
seconds, too fast to show a provisional plan and stop it."""

from __future__ import annotations

import time
from typing import Any

import pytest
import workbench_fixtures
from test_workbench_e2e import ARTIFACTS, wait_for

from planner.pipeline import check
from planner.site.model import load_site
from workbench.app import AppOptions, running_app
from workbench.screenshot import CHROMIUM
from workbench.sites import defaults_for

pytestmark = pytest.mark.e2e


if not CHROMIUM.exists():
    pytest.skip("Debian's chromium is not installed (/usr/bin/chromium)", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api")


browser = workbench_fixtures.browser  # shared fixture (tests/workbench_fixtures.py)


def screenshot(page: Any, name: str) -> None:
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / f"e2e_{name}.png"), timeout=180_000)


def test_provisional_plan_shown_and_stop_keeps_the_best(browser: Any, samples: Any) -> None:
    site = load_site(samples / "block.geojson")
    opts = AppOptions(backend="process", debounce_s=0.0, time_limit_s=120.0, plan_on_start=False)
    with running_app(site, options=opts) as app:
        page = browser.new_page()
        try:
            page.goto(f"http://127.0.0.1:{app.server.get_port()}")
            page.get_by_text("Scan-planning workbench").wait_for(timeout=180_000)
            wait_for(lambda: app.server.get_clients(), 30, "the browser to connect")
            t0 = time.monotonic()
            app.request_plan(debounce_s=0.0)
            page.get_by_text("Improving…").first.wait_for(timeout=90_000)
            t_shown = time.monotonic() - t0
            assert app.plan is None and app.provisional is not None  # no final plan yet
            page.get_by_text("provisional").first.wait_for(timeout=10_000)
            screenshot(page, "stream_provisional")
            stop = page.get_by_role("button", name="Stop and keep best")
            stop.wait_for(timeout=30_000)
            stop.dispatch_event("click", timeout=30_000)  # the panel re-renders as text changes
            wait_for(lambda: app._stop_requested, 30, "the click to reach the session")
            print("shown", t_shown, "clicked", time.monotonic() - t0)
            assert app.wait_idle(90), "the stopped solve did not finish"
            t_done = time.monotonic() - t0
            solver = app.plan["solver"]
            assert solver["status"] == "feasible", solver
            # stopped, not timed out: the network stage ended well inside its 120 s limit
            assert solver["seconds"] < 100, (t_shown, t_done, solver["seconds"])
            page.get_by_text("Stopped early").first.wait_for(timeout=30_000)
            ev, _ = check(site, defaults_for(site.name), app.standpoints.xy)
            assert ev.connected and len(ev.uncovered) == 0
            screenshot(page, "stream_stopped")
        finally:
            page.close()
