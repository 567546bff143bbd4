"""Browser test of the district view (issue 14): a real tiled plan (Dask LocalCluster, 2
workers) of a small row of buildings opened with ``plan=``; the tile outlines are drawn in the
page (pixels differ where an outline is shown and hidden) and a click on a tile selects it."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import shapely
import workbench_fixtures
from test_workbench_district import OPTS, PARAMS, row, row_file, tiled  # noqa: F401 (fixtures)
from test_workbench_e2e import ARTIFACTS, VIEWPORT, look_at, project, wait_for

from workbench.app import App, running_app
from workbench.screenshot import CHROMIUM

pytestmark = pytest.mark.e2e

if not CHROMIUM.exists():
    pytest.skip("Debian's chromium is not installed (/usr/bin/chromium)", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api")


browser = workbench_fixtures.browser  # shared fixture (tests/workbench_fixtures.py)


def _pixels(page: Any, name: str) -> np.ndarray:
    """The page as an RGB array, saved to ``artifacts/`` (software WebGL on a loaded machine can
    take a minute for one screenshot)."""
    from PIL import Image

    ARTIFACTS.mkdir(exist_ok=True)
    path = ARTIFACTS / f"e2e_{name}.png"
    page.screenshot(path=str(path), timeout=180_000)
    return np.asarray(Image.open(path).convert("RGB"), dtype=float)


def _free_point(app: App, i: int) -> np.ndarray:
    """A ground point inside tile ``i`` far from every building (site CRS)."""
    tiles = app.district.tiles
    assert tiles is not None
    poly = tiles.polygons[i]
    lo, hi = tiles.outlines[i].min(axis=0), tiles.outlines[i].max(axis=0)
    g = np.stack(np.meshgrid(*[np.linspace(a + 3, b - 3, 15) for a, b in zip(lo, hi)]), -1)
    pts = g.reshape(-1, 2)
    pts = pts[shapely.contains_xy(poly, pts[:, 0], pts[:, 1])]
    blocked = shapely.union_all(app.site.buildings)
    d = shapely.distance(shapely.points(pts), blocked)
    return pts[int(np.argmax(d))]


def test_tile_outlines_render_and_a_click_selects(browser: Any, row: Any, tiled: Any) -> None:  # noqa: F811
    with running_app(row, params=PARAMS, options=OPTS, plan=tiled) as app:
        page = browser.new_page()
        try:
            page.goto(f"http://127.0.0.1:{app.server.get_port()}")
            page.get_by_text("Scan-planning workbench").wait_for(timeout=180_000)
            wait_for(lambda: app.server.get_clients(), 30, "the browser to connect")
            page.get_by_text("District plan").first.wait_for(timeout=120_000)
            tiles = app.district.tiles
            i = int(np.argmax([len(tiles.members(t)) for t in range(len(tiles))]))
            q = _free_point(app, i)
            target = app.frame.to_local(q[None], 0.0)[0]
            look_at(app, target, height=90.0, back=25.0)
            page.wait_for_timeout(4000)
            page.evaluate("() => 1")
            # the outlines are drawn: hiding them (nothing else) changes the canvas
            shown = _pixels(page, "district_tiles")
            handles = app.server.scene._handle_from_node_name
            outlines = [handles[f"/district/tiles/{t}"] for t in range(len(tiles))]
            for h in outlines:
                h.visible = False
            page.wait_for_timeout(4000)
            page.evaluate("() => 1")
            hidden = _pixels(page, "district_tiles_hidden")
            for h in outlines:
                h.visible = True
            w = VIEWPORT["width"] - 420  # left of the panel
            diff = np.abs(shown[150:, :w] - hidden[150:, :w]).max(axis=2)
            assert (diff > 40).sum() > 100, (diff > 40).sum()
            # click the ground of tile i: it is selected, its standpoints drawn one by one
            page.wait_for_timeout(2000)
            cx, cy = project(app, target)
            page.mouse.click(cx, cy)
            wait_for(lambda: app.district.selected == i, 60, "the tile to be selected")
            names = set(app.server.scene._handle_from_node_name)
            n_marks = sum(n.startswith("/district/selected/standpoints/") for n in names)
            assert n_marks == len(tiles.members(i))
            page.get_by_text("Standpoints here (stitched plan)").first.wait_for(timeout=30_000)
            _pixels(page, "district_tile_selected")
        finally:
            page.close()
