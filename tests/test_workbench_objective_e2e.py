"""Browser test of the objective selector (issue 15; Playwright + Debian chromium): choosing
"Shortest survey time" and typing a scan time in the page re-plans with the survey-time
objective, and the page shows that plan's survey time beside the fewest-stations plan's."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
import workbench_fixtures
from test_workbench_e2e import screenshot, type_number, wait_for
from workbench_fixtures import chromium

from workbench.app import App
from workbench.screenshot import CHROMIUM

pytestmark = pytest.mark.e2e

if not CHROMIUM.exists():
    pytest.skip("Debian's chromium is not installed (/usr/bin/chromium)", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api")


app = workbench_fixtures.e2e_app  # shared fixture (tests/workbench_fixtures.py)


@pytest.fixture(scope="module")
def page(app: App) -> Iterator[Any]:
    with chromium() as ctx:
        pg = ctx.new_page()
        pg.goto(f"http://127.0.0.1:{app.server.get_port()}")
        pg.get_by_text("Scan-planning workbench").wait_for(timeout=60_000)
        wait_for(lambda: app.server.get_clients(), 30, "the browser to connect")
        pg.evaluate("() => 1")
        yield pg


def dropdown(page: Any, label: str) -> Any:
    return page.locator(
        f"xpath=//label[normalize-space(text())='{label}']/ancestor::div[.//input][1]//input"
    ).first


def test_objective_selector_plans_for_survey_time(page: Any, app: App) -> None:
    page.get_by_text("Survey time:", exact=False).first.wait_for(timeout=30_000)
    assert dropdown(page, "Optimise for").input_value() == "Fewest stations"
    type_number(page, "Scan time per station (s)", "30")
    wait_for(lambda: app.plan_params.scan_time_s == 30.0 and not app.runner.busy, 120, "re-plan")
    gen = app.plan_generation
    dropdown(page, "Optimise for").click()
    page.get_by_role("option", name="Shortest survey time").click()
    wait_for(lambda: app.params.objective == "survey-time", 30, "the choice on the server")
    wait_for(lambda: app.plan_generation > gen and not app.runner.busy, 180, "the re-plan")
    assert app.plan["parameters"]["objective"] == "survey-time"
    assert app.plan["parameters"]["scan_time_s"] == 30.0 and app.two_stage is not None
    page.get_by_text("vs fewest stations first", exact=False).first.wait_for(timeout=30_000)
    assert dropdown(page, "Optimise for").input_value() == "Shortest survey time"
    screenshot(page, "objective_survey_time")
