"""District plans in the workbench (issue 14): a real tiled plan (Dask LocalCluster, 2 workers)
of a small row of buildings opened in the district view: tile outlines, batched standpoints and
walls, selecting a tile, the --plan option and the upload path."""

from __future__ import annotations

import json

import numpy as np
import pytest
import test_district
from test_district import CRS, PARAMS

from planner.district import DistrictOptions, plan_district
from planner.district.dask_run import start_client
from workbench.__main__ import main
from workbench.app import AppOptions, running_app
from workbench.district import district_tiles, is_district, tile_label

OPTS = AppOptions(backend="thread", debounce_s=0.0, plan_on_start=False)
row_file = test_district.row_file  # the same row of four buildings (tests/test_district.py)
row = test_district.row


@pytest.fixture(scope="module")
def tiled(row, tmp_path_factory):
    client, cluster = start_client(None, 2)
    try:
        opts = DistrictOptions(
            tiles=60.0,
            cache_dir=tmp_path_factory.mktemp("wb-tile-cache"),
            route=False,
            time_limit_s=30,
        )
        return plan_district(row, PARAMS, opts, client=client)
    finally:
        client.close()
        cluster.close()


def test_tiles_read_and_standpoints_assigned(row, tiled):
    assert is_district(tiled) and not is_district({"solver": {"status": "optimal"}})
    tiles = district_tiles(row, tiled)
    assert len(tiles) == len(tiled["solver"]["tiles"]) >= 2
    # the outlines come back to the tile squares in the site's CRS (from WGS84 in the plan)
    for ring in tiles.outlines:
        w, h = np.ptp(ring, axis=0)
        assert w == pytest.approx(60.0, abs=0.05) or h == pytest.approx(60.0, abs=0.05)
    # every standpoint is in exactly one tile, and in the tile whose square contains it
    assert (tiles.standpoint_tile >= 0).all()
    for j, i in enumerate(tiles.standpoint_tile):
        lo, hi = tiles.outlines[i].min(axis=0), tiles.outlines[i].max(axis=0)
        assert (tiles.xy[j] >= lo - 1e-6).all() and (tiles.xy[j] <= hi + 1e-6).all()
    assert sum(len(tiles.members(i)) for i in range(len(tiles))) == len(tiled["standpoints"])
    e = {"id": 3, "status": "optimal", "objective": 4, "bound": 3.0}
    assert tile_label(e, 5) == "tile 3 · optimal · 5 standpoints · gap 25 %"


def test_district_view_draws_batched_nodes_and_selects_a_tile(row, tiled):
    with running_app(row, params=PARAMS, options=OPTS, plan=tiled) as app:
        s = app.session
        tiles = s.district.tiles
        assert s.district.active and tiles is not None
        handles = s.target.scene._handle_from_node_name
        names = set(handles)
        for i in range(len(tiles)):
            assert {f"/district/tiles/{i}", f"/district/tiles/{i}/label"} <= names
        # one node for all standpoints, one for all walls: no per-standpoint handles
        k = len(tiled["standpoints"])
        assert handles["/district/standpoints"].points.shape == (k, 3)
        assert not any(n.startswith("/standpoints/") for n in names)
        walls = handles["/district/walls"]
        assert walls.points.shape[0] >= int(row.walls.target.sum())
        assert "District plan" in s.gui.status.content and "tiles" in s.gui.metrics.content
        # select the tile with the most standpoints: its markers, overlap edges and numbers
        i = int(np.argmax([len(tiles.members(t)) for t in range(len(tiles))]))
        members = tiles.members(i)
        s.district.select_tile(i)
        names = set(s.target.scene._handle_from_node_name)
        marks = {n for n in names if n.startswith("/district/selected/standpoints/")}
        assert len(marks) == len(members)
        if len(members) >= 2:
            assert len(s.district.selected_edges) >= 1  # a connected tile plan overlaps
            assert "/district/selected/overlap" in names
        assert f"Tile {tiles.entries[i]['id']}" in s.gui.tile_info.content
        assert f"Standpoints here (stitched plan):** {len(members)}" in s.gui.tile_info.content
        s.district.select_tile(None)
        assert not any(
            n.startswith("/district/selected") for n in s.target.scene._handle_from_node_name
        )
        # a new plan request replaces the district view by the planner's own plan
        s.request_plan(debounce_s=0.0)
        assert s.wait_idle(180)
        assert not s.district.active and s.plan is not None
        assert "/district/standpoints" not in s.target.scene._handle_from_node_name


def test_plan_upload_opens_the_district_view(row, tiled):
    with running_app(row, params=PARAMS, options=OPTS) as app:
        assert app.load_standpoints("plan.json", json.dumps(tiled).encode())
        assert app.district.active and len(app.district.tiles) == len(tiled["solver"]["tiles"])


def test_plan_option_errors_are_one_line(row_file, tiled, tmp_path, capsys):
    other = dict(tiled, crs="EPSG:32633")
    bad = tmp_path / "other.json"
    bad.write_text(json.dumps(other))
    argv = [str(row_file), "--crs", CRS, "--plan", str(bad), "--port", "18431"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    # one line; the plan reader finds the lon, lat disagreeing with x, y in the other CRS first
    assert err.startswith("error: ") and err.count("\n") == 1 and "crs" in err
    assert main([str(row_file), "--plan", str(tmp_path / "missing.json")]) == 2
    assert "does not exist" in capsys.readouterr().err
