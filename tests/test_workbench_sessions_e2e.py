"""Browser tests of per-tab sessions and the "one source of truth" screen (Playwright + chromium).

One app in per-tab mode (``AppOptions(shared=False)``, process workers); two browser tabs, each
with its own session. The tests act through the pages (typing into number boxes, clicking
buttons, uploading files), assert on the sessions' server-side state and on what the pages
show, and save screenshots to ``artifacts/``.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import workbench_fixtures
from test_workbench_e2e import number_box, screenshot, type_number, wait_for
from test_workbench_sessions import osm_town

from planner.params import PlanParameters
from planner.site.model import load_site
from workbench.app import App, AppOptions, running_app
from workbench.screenshot import CHROMIUM
from workbench.session import Session

pytestmark = pytest.mark.e2e


if not CHROMIUM.exists():
    pytest.skip("Debian's chromium is not installed (/usr/bin/chromium)", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api")


browser = workbench_fixtures.browser  # shared fixture (tests/workbench_fixtures.py)


@pytest.fixture(scope="module")
def app(samples) -> Iterator[App]:
    site = load_site(samples / "square.geojson")
    opts = AppOptions(backend="process", debounce_s=0.3, shared=False, workers=2)
    with running_app(site, options=opts) as a:
        yield a


def _open(browser: Any, app: App) -> tuple[Any, Session]:
    known = set(app.sessions)
    pg = browser.new_page()
    pg.goto(f"http://127.0.0.1:{app.server.get_port()}")
    pg.get_by_text("Scan-planning workbench").wait_for(timeout=60_000)
    new = wait_for(lambda: set(app.sessions) - known, 30, "the tab's session")
    session = app.sessions[next(iter(new))]
    assert session.wait_idle(180), "the tab's first plan did not arrive"
    pg.evaluate("() => 1")
    return pg, session


@pytest.fixture(scope="module")
def tabs(browser: Any, app: App) -> Iterator[tuple[Any, Session, Any, Session]]:
    a, sa = _open(browser, app)
    b, sb = _open(browser, app)
    try:
        yield a, sa, b, sb
    finally:
        for pg in (a, b):
            if not pg.is_closed():
                pg.close()


def box_value(page: Any, label: str) -> float:
    return float(number_box(page, label).input_value())


def test_legend_is_visible_at_load(tabs: Any) -> None:
    a, sa, _, _ = tabs
    legend = a.get_by_text("Numbers: visit order", exact=False).first
    legend.wait_for(state="visible", timeout=30_000)
    assert legend.is_visible()
    for words in ("pinned (kept by re-optimise)", "selected (drag its arrows)", "not scanned"):
        assert a.get_by_text(words, exact=False).first.is_visible()
    assert sa.site_handles["north_label"].text == "N" and "scale" in sa.site_handles
    screenshot(a, "sessions_legend")


def test_two_tabs_keep_different_plans(tabs: Any) -> None:
    a, sa, b, sb = tabs
    assert sa is not sb and sa.params == sb.params == PlanParameters(min_overlap_m=10.0)
    type_number(a, "Min overlap (m)", "15")
    wait_for(lambda: sa.plan_params.min_overlap_m == 15.0 and not sa.runner.busy, 120, "A's plan")
    b.wait_for_timeout(1000)
    assert sb.plan_params.min_overlap_m == 10.0 and sb.params.min_overlap_m == 10.0
    assert box_value(a, "Min overlap (m)") == 15.0 and box_value(b, "Min overlap (m)") == 10.0
    # a change in B stays in B
    b.get_by_text("Connected overlap graph").first.click()
    wait_for(lambda: sb.plan_params.connectivity is False and not sb.runner.busy, 120, "B's plan")
    assert len(sb.standpoints) == 2 and sa.plan_params.connectivity is True
    screenshot(a, "sessions_tab_a")
    screenshot(b, "sessions_tab_b")


def test_infeasible_value_leaves_controls_and_scene_consistent(tabs: Any) -> None:
    a, sa, _, _ = tabs
    drawn = sa.plan_params.min_overlap_m
    xy = sa.standpoints.xy.copy()
    type_number(a, "Min overlap (m)", "30")
    wait_for(lambda: sa.last_error and "largest min overlap" in sa.last_error, 120, "the answer")
    a.get_by_text(
        "The largest min overlap that can be connected is 20.0 m", exact=False
    ).first.wait_for(timeout=30_000)
    wait_for(lambda: box_value(a, "Min overlap (m)") == drawn, 30, "the control to revert")
    assert sa.params == sa.plan_params and not sa.pending
    np.testing.assert_array_equal(sa.standpoints.xy, xy)
    assert len(sa._markers) == len(sa.plan["standpoints"]) == len(xy)
    assert a.get_by_text("Pending").count() == 0
    screenshot(a, "sessions_infeasible")


def test_reset_restores_defaults(tabs: Any) -> None:
    a, sa, _, _ = tabs
    type_number(a, "Max range (m)", "35")
    wait_for(lambda: sa.plan_params.max_range_m == 35.0 and not sa.runner.busy, 120, "the plan")
    a.get_by_role("button", name="Reset to defaults").click()
    wait_for(lambda: sa.params == PlanParameters(min_overlap_m=10.0), 30, "the reset")
    wait_for(lambda: box_value(a, "Max range (m)") == 50.0, 30, "the control to show 50")
    assert box_value(a, "Min overlap (m)") == 10.0
    wait_for(lambda: sa.plan_params == sa.params and not sa.runner.busy, 120, "the re-plan")


def test_stale_cloud_is_marked(tabs: Any) -> None:
    a, sa, _, _ = tabs
    assert sa.wait_idle(120)
    a.get_by_text("Inspect clouds").first.click()
    sa.inspect.step.value = 2.0  # a coarse scanner keeps the simulation short
    a.get_by_role("button", name="Simulate + register scans").click()
    wait_for(lambda: sa.inspect.data is not None, 180, "the simulated cloud")
    assert not sa.inspect.stale
    sa.move_standpoint(0, sa.standpoints.xy[0] + np.array([1.5, 0.0]))
    assert sa.inspect.stale
    a.get_by_text("Stale", exact=False).first.wait_for(timeout=30_000)
    screenshot(a, "sessions_stale_cloud")
    sa.discard_edits()


def test_osm_upload_asks_for_the_area(tabs: Any) -> None:
    _, _, b, sb = tabs
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "town.osm"
        f.write_bytes(osm_town(6))
        b.locator(
            "xpath=//button[normalize-space(.)='Upload GeoJSON / OSM']"
            "/preceding-sibling::input[@type='file']"
        ).set_input_files(str(f), timeout=120_000)
        b.get_by_text("Choose the area to plan").first.wait_for(timeout=60_000)
    wait_for(lambda: sb.area.preview is not None, 60, "the extract to be read")
    assert sb.plan is None and sb.site.name == "town"
    b.get_by_text("candidate standpoints", exact=False).first.wait_for(timeout=30_000)
    assert b.get_by_role("button", name="Plan this area").is_visible()
    assert b.get_by_text("File uploaded successfully").count() == 0
    screenshot(b, "sessions_osm_area")


def test_a_closed_tab_frees_its_session(tabs: Any, app: App) -> None:
    _, sa, b, sb = tabs
    b.close()
    wait_for(lambda: sb not in app.sessions.values(), 30, "the session to close")
    assert sb.runner._closed and sa in app.sessions.values()
    wait_for(lambda: app.pool.in_use == 0, 60, "the workers to be given back")
