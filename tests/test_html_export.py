"""``planner export --html``: viser's self-contained scene page, decoded and checked."""

from __future__ import annotations

import base64
import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planner.cli.main import main
from planner.coverage.grid import build_candidates
from planner.errors import SiteFileError, SiteNotFoundError
from planner.params import PlanParameters
from planner.plan.html import export_html, find_plan_site, plan_to_html
from planner.route.route import plan_route
from planner.site.model import load_site

ROOT = Path(__file__).resolve().parents[1]
SQUARE = ROOT / "sample_sites" / "square.geojson"


def embedded_messages(page: str) -> list[dict[str, Any]]:
    """The scene messages viser serialized into the page (its documented embed format)."""
    import msgspec
    import zstandard

    m = re.search(r'window\.__VISER_EMBED_DATA__="([A-Za-z0-9+/=]+)"', page)
    assert m, "no embedded scene in the page"
    raw = base64.b64decode(m.group(1))
    inner = zstandard.ZstdDecompressor().decompress(
        raw[8:], max_output_size=int.from_bytes(raw[:8], "little")
    )
    n = int.from_bytes(inner[:8], "little")
    data = msgspec.msgpack.decode(inner[8 : 8 + n])
    return [msg for _t, msg in data["messages"]]


@pytest.fixture(scope="module")
def square_plan() -> dict[str, Any]:
    """Two standpoints west and east of the square building, with a real closed route."""
    site = load_site(SQUARE)
    cand = build_candidates(site, PlanParameters())
    cx, cy = np.asarray(site.buildings[0].centroid.coords[0])
    reach = cand.xy[cand.reachable]
    pts = np.array([reach[np.argmin(np.hypot(*(reach - [cx + dx, cy]).T))] for dx in (-15.0, 15.0)])
    route = plan_route(cand, pts, closed=True)
    ll = site.to_lonlat(pts)
    return {
        "format": "scanplan.plan/1",
        "crs": site.crs,
        "site": {"name": site.name, "source": str(SQUARE), "notes": []},
        "standpoints": [
            {"id": 10 + i, "x": float(x), "y": float(y), "lon": float(lo), "lat": float(la)}
            for i, ((x, y), (lo, la)) in enumerate(zip(pts, ll, strict=True))
        ],
        "overlap_edges": [{"a": 10, "b": 11, "overlap_m": 0.0}],
        "route": {**route.to_json(), "order": [10, 11]},
        "coverage": {"uncovered": [[cx - 10, cy + 10, cx + 10, cy + 10]]},
    }


def test_page_is_viser_client_with_the_plan_scene(square_plan: dict[str, Any]) -> None:
    site = load_site(SQUARE)
    page = plan_to_html(square_plan, site=site)
    assert page.lstrip().lower().startswith("<!doctype html")
    assert "<script" in page and "http://" not in page.split("__VISER_EMBED_DATA__")[1][:200]
    msgs = embedded_messages(page)
    by_name: dict[str, list[dict[str, Any]]] = {}
    for msg in msgs:
        by_name.setdefault(msg.get("name", ""), []).append(msg)
    for node in ("/site/ground", "/site/wall", "/site/roof", "/site/boundary", "/plan/overlap"):
        assert node in by_name, f"{node} missing"
    assert "/plan/route/0" in by_name and "/plan/uncovered" in by_name
    types = {m["type"] for m in msgs}
    assert {"SetCameraPositionMessage", "SetCameraLookAtMessage"} <= types  # opens on the site
    # markers at the standpoints, in local coordinates (minus the rounded boundary centre)
    minx, miny, maxx, maxy = site.boundary.bounds
    origin = np.round([0.5 * (minx + maxx), 0.5 * (miny + maxy)])
    for sp, visit in zip(square_plan["standpoints"], ("1", "2"), strict=True):
        pos = [m for m in by_name[f"/plan/standpoints/{sp['id']}"] if "position" in m]
        assert pos and np.allclose(
            pos[0]["position"], [sp["x"] - origin[0], sp["y"] - origin[1], 1.5], atol=1e-6
        )
        label = [m for m in by_name[f"/plan/labels/{sp['id']}"] if m["type"] == "LabelMessage"]
        assert label[0]["props"]["text"] == visit  # visiting order, not the id


def test_cli_writes_the_page_from_the_plan_and_its_site(
    square_plan: dict[str, Any], tmp_path: Path
) -> None:
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps(square_plan))
    out = tmp_path / "view" / "plan.html"
    assert main(["export", str(plan), "--html", str(out)]) == 0
    assert len(embedded_messages(out.read_text(encoding="utf-8"))) > 20
    # a site given explicitly wins over the plan's site.source
    other = dict(square_plan, site={"name": "x", "source": "gone.geojson"})
    plan.write_text(json.dumps(other))
    assert main(["export", str(plan), "--html", str(out), "--site", str(SQUARE)]) == 0
    assert main(["export", str(plan), "--html", str(out)]) == 2  # one-line error, no traceback


def test_missing_site_and_crs_mismatch_are_clear_errors(square_plan: dict[str, Any]) -> None:
    with pytest.raises(SiteNotFoundError, match="--site"):
        find_plan_site({"site": {"source": "nowhere/site.geojson"}})
    with pytest.raises(SiteNotFoundError, match="names no site file"):
        export_html({**square_plan, "site": {}}, "unused.html")
    site = load_site(SQUARE, crs="EPSG:3857")
    with pytest.raises(SiteFileError, match="EPSG:3857"):
        plan_to_html(square_plan, site=site)


def test_planner_does_not_import_viser_or_workbench() -> None:
    code = (
        "import sys, planner.cli.main, planner.plan.html, planner.pipeline\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('viser', 'workbench')]\n"
        "print(bad); raise SystemExit(1 if bad else 0)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stdout + done.stderr
