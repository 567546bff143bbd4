"""Browser end-to-end tests of the workbench: Playwright driving Debian's chromium.

The server runs in this process (the app with its default process backend); the browser is
Chromium with software WebGL (flags from ``shared/notes/viser-testing.md``). Each test acts like
a user (types into number boxes, drags the gizmo with the mouse, uploads a file), asserts on
the server-side state and saves a screenshot to ``artifacts/``.
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import workbench_fixtures
from workbench_fixtures import VIEWPORT

from workbench.app import App
from workbench.screenshot import CHROMIUM

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "artifacts"


if not CHROMIUM.exists():
    pytest.skip("Debian's chromium is not installed (/usr/bin/chromium)", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api")


def wait_for(cond: Callable[[], Any], timeout: float = 60.0, what: str = "condition") -> Any:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = cond()
        if v:
            return v
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


browser = workbench_fixtures.browser  # shared fixtures (tests/workbench_fixtures.py)
app = workbench_fixtures.e2e_app


@pytest.fixture(scope="module")
def page(browser: Any, app: App) -> Iterator[Any]:
    """One page for the module: software WebGL needs ~10 s to draw the first frame."""
    pg = browser.new_page()
    pg.goto(f"http://127.0.0.1:{app.server.get_port()}")
    pg.get_by_text("Scan-planning workbench").wait_for(timeout=60_000)
    wait_for(lambda: app.server.get_clients(), 30, "the browser to connect")
    pg.evaluate("() => 1")  # returns once the first frames (shader compiles) are done
    try:
        yield pg
    finally:
        pg.close()


@pytest.fixture(autouse=True)
def fresh_plan(app: App) -> Iterator[None]:
    """Each test starts from the planner's plan (earlier tests may have edited it)."""
    assert app.wait_idle(120)
    app.discard_edits()
    yield


def screenshot(page: Any, name: str) -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    path = ARTIFACTS / f"e2e_{name}.png"
    page.screenshot(path=str(path))
    return path


def client_of(app: App) -> Any:
    return next(iter(app.server.get_clients().values()))


def look_at(app: App, target_local: np.ndarray, *, height: float, back: float = 8.0) -> None:
    """Point the browser's camera down at a scene point (local coordinates)."""
    cam = client_of(app).camera
    cam.position = tuple(np.asarray(target_local, float) + [0.0, -back, height])
    cam.look_at = tuple(np.asarray(target_local, float))


def project(app: App, p_local: np.ndarray) -> tuple[float, float]:
    """Screen pixel of a scene point, from the client's camera (vertical fov)."""
    cam = client_of(app).camera
    eye = np.asarray(cam.position, float)
    f = np.asarray(cam.look_at, float) - eye
    f /= np.linalg.norm(f)
    up = np.asarray(cam.up_direction, float)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    v = np.asarray(p_local, float) - eye
    z = v @ f
    t = math.tan(cam.fov / 2)
    ndc = np.array([(v @ r) / (z * t * cam.aspect), (v @ u) / (z * t)])
    return (ndc[0] + 1) / 2 * VIEWPORT["width"], (1 - ndc[1]) / 2 * VIEWPORT["height"]


def number_box(page: Any, label: str) -> Any:
    return page.locator(
        f"xpath=//label[normalize-space(text())='{label}']/ancestor::div"
        "[.//input[contains(@class,'NumberInput-input')]][1]"
        "//input[contains(@class,'NumberInput-input')]"
    ).first


def type_number(page: Any, label: str, text: str) -> None:
    """Put ``text`` into a slider's number box in one input event and press Enter (arrow keys
    would move the camera; typing key by key sends every prefix, e.g. 3 before 30, and on a
    loaded machine a prefix can be planned before the full value arrives)."""
    box = number_box(page, label)
    box.fill(text)
    box.press("Enter")


def canvas_pixels(page: Any, name: str | None = None) -> np.ndarray:
    """The page as an RGB array (saved as an artifact too when ``name`` is given)."""
    from PIL import Image

    path = screenshot(page, name or "pixels")
    return np.asarray(Image.open(path).convert("RGB"), dtype=float)


def test_page_loads_and_shows_the_buildings(page: Any, app: App) -> None:
    c = app.site.buildings[0].centroid
    centre = app.frame.to_local([[c.x, c.y]], app.site.building_heights_m[0])[0]
    look_at(app, centre, height=45.0, back=20.0)
    page.wait_for_timeout(5000)  # software WebGL on a loaded 2-core machine draws slowly
    page.evaluate("() => 1")
    x, y = project(app, centre)
    assert 0 < x < VIEWPORT["width"] and 0 < y < VIEWPORT["height"]
    with_site = canvas_pixels(page, "page_loads")
    app.set_layer("site", False)
    app.set_layer("walls", False)
    page.wait_for_timeout(5000)
    page.evaluate("() => 1")
    without = canvas_pixels(page, "page_site_layer_hidden")
    app.set_layer("site", True)
    app.set_layer("walls", True)
    xi, yi = int(x), int(y)
    roof = with_site[yi - 5 : yi + 6, xi - 5 : xi + 6].mean(axis=(0, 1))
    empty = without[yi - 5 : yi + 6, xi - 5 : xi + 6].mean(axis=(0, 1))
    # the roof is drawn (light building colour) where the background shows without the layer
    assert np.abs(roof - empty).max() > 25, (roof, empty)
    page.get_by_text("Plan ready").first.wait_for(timeout=60_000)


def test_changing_a_slider_replans(page: Any, app: App) -> None:
    gen = app.plan_generation
    type_number(page, "Min overlap (m)", "15")
    wait_for(lambda: app.params.min_overlap_m == 15.0, 30, "the slider value on the server")
    wait_for(lambda: app.plan_generation > gen and not app.runner.busy, 120, "the re-plan")
    assert app.plan["parameters"]["min_overlap_m"] == 15.0
    page.get_by_text("Plan ready").first.wait_for(timeout=30_000)
    screenshot(page, "slider_replans")


def _drag_direction(app: App, i: int, dist: float) -> np.ndarray:
    """An axis move of standpoint ``i`` by ``dist`` that stays free and changes what it scans."""
    from planner.plan.evaluate import clearance_violations
    from workbench.live import standpoint_visibility

    xy0 = app.standpoints.xy[i]
    base = standpoint_visibility(app.site, xy0, app.live_params)
    for d in ([1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]):
        q = xy0 + dist * np.asarray(d)
        if clearance_violations(app.site, q[None], app.live_params):
            continue
        v = standpoint_visibility(app.site, q, app.live_params)
        if abs(v.scanned_length()[0] - base.scanned_length()[0]) > 1.0:
            return np.asarray(d)
    raise AssertionError("no axis move changes what the standpoint scans")


def test_dragging_a_standpoint_changes_its_coverage(page: Any, app: App) -> None:
    app.select(0)
    xy0 = app.standpoints.xy[0].copy()
    before = app.colouring
    seen0 = float(app.standpoints.vis[0].scanned_length()[0])
    axis = _drag_direction(app, 0, 10.0)
    gizmo = app.frame.to_local(xy0, 0.2)[0]
    look_at(app, gizmo, height=30.0, back=6.0)
    page.evaluate("() => 1")
    page.wait_for_timeout(1000)
    scale = float(app._gizmo.scale)
    grab = gizmo + np.r_[np.abs(axis), 0.0] * 0.8 * scale  # on the arrow of that axis
    start = project(app, grab)
    end = project(app, grab + np.r_[axis, 0.0] * 10.0)
    page.mouse.move(*start)
    page.wait_for_timeout(400)
    page.mouse.down()
    for k in (1, 2, 3):
        page.mouse.move(
            start[0] + (end[0] - start[0]) * k / 3, start[1] + (end[1] - start[1]) * k / 3
        )
        page.wait_for_timeout(100)
    page.mouse.up()
    wait_for(lambda: np.hypot(*(app.standpoints.xy[0] - xy0)) > 3.0, 30, "the standpoint to move")
    moved = app.standpoints.xy[0] - xy0
    assert moved @ axis > 3.0 and abs(moved @ axis[::-1]) < 0.5  # along the axis, on the ground
    assert app.edited and app.standpoints.pinned[0]
    # its coverage changed: it scans a different wall length, and the walls were recoloured
    assert abs(float(app.standpoints.vis[0].scanned_length()[0]) - seen0) > 0.5
    assert app.colouring is not before
    wait_for(lambda: "out of date" not in app.route_note, 30, "the route recomputed on release")
    page.wait_for_timeout(1000)
    screenshot(page, "drag_standpoint")


def test_invalid_upload_shows_an_error_and_the_app_keeps_working(page: Any, app: App) -> None:
    site = app.site
    with tempfile.TemporaryDirectory() as tmp:
        bad = Path(tmp) / "broken.geojson"
        bad.write_text('{"type": "FeatureCollection", "features": [{"geometry": 5}]}')
        # the hidden file input of the "Upload GeoJSON / OSM" button (what its click opens)
        page.locator(
            "xpath=//button[normalize-space(.)='Upload GeoJSON / OSM']"
            "/preceding-sibling::input[@type='file']"
        ).set_input_files(str(bad), timeout=120_000)
        page.get_by_text("Upload rejected").first.wait_for(timeout=30_000)
    assert app.site is site and "geometry" in app.last_error  # the reader names what is missing
    screenshot(page, "invalid_upload")
    gen = app.plan_generation
    type_number(page, "Min overlap (m)", "12")
    wait_for(lambda: app.params.min_overlap_m == 12.0, 30, "the typed value on the server")
    wait_for(lambda: app.plan_generation > gen and not app.runner.busy, 120, "a re-plan")
    assert app.plan["parameters"]["min_overlap_m"] == 12.0 and app.site is site
