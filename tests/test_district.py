"""District planning (planner.district): tiles, bound, stitch, Dask LocalCluster, cache, CLI.

The small site is a row of four 25 m x 15 m buildings 15 m apart; the tile grid starts at the
boundary's corner (x = 499 985), so with 100 m tiles the third building (x 500 080..500 105)
straddles the border x = 500 085; it is owned by the tile holding its representative point.
Documented margin: a tiled connected plan may use up to ``TILED_MARGIN`` (20 %, + 1) more
standpoints than the untiled optimum; on this site both find 10. Without connectivity the seam
windows recover the untiled optimum exactly here (8).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import threading
import time
from pathlib import Path

import district_sites
import numpy as np
import pytest
import scipy.sparse as sp
import shapely
from district_sites import CRS, X0, write_row
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import box

from planner.cli.main import main
from planner.district import DistrictOptions, plan_district
from planner.district.bound import disjoint_tiles, global_bound, integer_bound
from planner.district.cache import TileCache, tile_key
from planner.district.task import tile_input
from planner.district.tiles import auto_tile_size, make_tiles, wall_building
from planner.errors import ParameterError
from planner.params import PlanParameters
from planner.pipeline import make_plan
from planner.site.model import load_site

TILE_M = 100.0
PARAMS = PlanParameters(grid_step_m=2.0, max_range_m=30.0, min_overlap_m=10.0)
TILED_MARGIN = 0.2
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def row_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("district") / "row.geojson"
    write_row(path)
    return path


@pytest.fixture(scope="module")
def row(row_file):
    return load_site(row_file, crs=CRS, max_range_m=PARAMS.max_range_m)


client = district_sites.client  # shared fixture (tests/district_sites.py)


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("tile-cache")


@pytest.fixture(scope="module")
def tiled(row, client, cache_dir):
    opts = DistrictOptions(tiles=TILE_M, cache_dir=cache_dir, route=False, time_limit_s=30)
    return plan_district(row, PARAMS, opts, client=client)


@pytest.fixture(scope="module")
def untiled(row):
    return make_plan(row, PARAMS, route=False, time_limit_s=30).plan


# --- tiles ---------------------------------------------------------------------------------


def test_every_wall_owned_once_and_buildings_not_cut(row):
    tiles = make_tiles(row, PARAMS, TILE_M)
    assert len(tiles) == 2
    owned = np.concatenate([t.walls for t in tiles])
    assert sorted(owned.tolist()) == np.flatnonzero(row.walls.target).tolist()
    b = wall_building(row)
    for t in tiles:  # a building's walls all lie in one tile
        for other in tiles:
            if other is not t:
                assert not set(b[t.walls]) & set(b[other.walls])
    # the straddling building: cut by the border, all its walls owned by one tile
    cx = shapely.get_coordinates(shapely.centroid(row.buildings))[:, 0]
    third = int(np.argmin(np.abs(cx - (X0 + 92.5))))
    assert all(row.buildings[third].intersects(t.square) for t in tiles)
    rep = shapely.point_on_surface(row.buildings[third])
    home = next(t for t in tiles if t.square.contains(rep))
    assert np.isin(np.flatnonzero(b == third), home.walls).all()


def test_region_holds_every_candidate_that_can_see_an_owned_wall(row):
    for t in make_tiles(row, PARAMS, TILE_M):
        lines = row.walls.lines()[t.walls]
        grown = shapely.union_all(shapely.buffer(lines, PARAMS.max_range_m - 1e-6))
        assert t.region.buffer(1e-6).covers(grown)


def test_tile_size_validation_and_auto(row):
    with pytest.raises(ParameterError, match="positive"):
        make_tiles(row, PARAMS, -5)
    with pytest.raises(ParameterError, match="--tiles"):
        DistrictOptions(tiles="big")
    side = auto_tile_size(row, PARAMS, 10_000)
    assert side >= 2 * PARAMS.max_range_m and side % 10 == 0


# --- bound ---------------------------------------------------------------------------------


def test_global_bound_sums_disjoint_regions_only():
    a, b, c = box(0, 0, 10, 10), box(5, 0, 15, 10), box(20, 0, 30, 10)
    total, chosen = global_bound([a, b, c], [2.0, 3.0000001, 4.2])
    assert chosen == [1, 2] and total == 3 + 5  # a overlaps b (the larger): not summed
    assert integer_bound(float("inf")) == 0 and integer_bound(2.9999999) == 3


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 20), st.integers(0, 20), st.integers(1, 6),
                          st.floats(0, 9)), min_size=1, max_size=8))  # fmt: skip
def test_disjoint_tiles_are_pairwise_disjoint_and_maximal(specs):
    regions = [box(x, y, x + s, y + s) for x, y, s, _ in specs]
    bounds = [v for *_, v in specs]
    chosen = disjoint_tiles(regions, bounds)
    for i in chosen:
        for j in chosen:
            assert i == j or not regions[i].intersects(regions[j])
    for k in range(len(regions)):  # maximal: every other positive tile touches a chosen one
        if k not in chosen and bounds[k] > 0:
            assert any(regions[k].intersects(regions[i]) for i in chosen)


# --- tiled plan on a LocalCluster with 2 workers ------------------------------------------


def test_driver_memory_per_phase(tiled):
    """solver.driver_peak_mb / driver_rss_mb: one entry per driver phase, each peak at least
    the RSS held at the phase's end, the grid stage not above the run's peak."""
    s = tiled["solver"]
    peak, rss = s["driver_peak_mb"], s["driver_rss_mb"]
    phases = ["candidates", "tiling", "tiles", "seam_repair", "seams_index", "seams_inputs",
              "seams_solve", "seams_accept", "dask_close", "stitch_prune", "stitch_evaluate",
              "bound", "plan_dict"]  # fmt: skip
    assert list(peak) == phases and list(rss) == phases
    for k in phases:
        assert 50 < rss[k] <= peak[k] < 64 * 1024, k  # MiB: a Python process with numpy
    assert max(peak.values()) >= peak["candidates"]


def test_tiled_and_untiled_agree(tiled, untiled):
    s = tiled["solver"]
    assert tiled["coverage"]["coverage_pct"] == 100.0 and not tiled["coverage"]["uncovered"]
    assert tiled["network"]["connected"]
    n_t, n_u = len(tiled["standpoints"]), len(untiled["standpoints"])
    assert n_t <= math.floor((1 + TILED_MARGIN) * n_u) + 1
    # the global bound is valid: no plan (the untiled optimum included) beats it
    assert s["bound"] <= untiled["solver"]["objective"] and s["bound"] <= n_t
    assert s["gap"] == pytest.approx((n_t - s["bound"]) / n_t, abs=1e-6)
    assert len(s["tiles"]) == 2 and {t["status"] for t in s["tiles"]} <= {"optimal", "feasible"}
    assert all(len(t["outline"]) == 5 and t["seconds"] > 0 for t in s["tiles"])


def test_border_wall_counted_once(tiled, untiled):
    ct, cu = tiled["coverage"], untiled["coverage"]
    for key in ("wall_length_m", "observable_length_m", "unobservable_length_m"):
        assert ct[key] == pytest.approx(cu[key], abs=1e-2)
    assert ct["covered_length_m"] == pytest.approx(cu["observable_length_m"], abs=1e-2)


def test_tile_inputs_keep_global_reachability_and_grid(row):
    from planner.coverage.grid import build_candidates

    cands = build_candidates(row, PARAMS)
    for t in make_tiles(row, PARAMS, TILE_M):
        inp = tile_input(row, cands, t, PARAMS)
        assert np.allclose(inp.cand_xy, inp.cand_ij * PARAMS.grid_step_m)
        idx = {tuple(v): k for k, v in enumerate(cands.ij.tolist())}
        rows = [idx[tuple(v)] for v in inp.cand_ij.tolist()]
        assert np.array_equal(inp.cand_reachable, cands.reachable[rows])
        assert inp.site.walls.target.sum() == len(t.walls)


def test_seam_windows_recover_the_untiled_plain_cover(row, client):
    params = PARAMS.replace(connectivity=False)
    untiled = make_plan(row, params, route=False, time_limit_s=30).plan
    opts = DistrictOptions(tiles=60.0, use_cache=False, route=False, time_limit_s=30)
    plan = plan_district(row, params, opts, client=client)
    s = plan["solver"]
    assert plan["coverage"]["coverage_pct"] == 100.0
    assert s["stitch"]["windows_saved"] >= 1  # three tiles of 60 m: the seams cost standpoints
    assert len(plan["standpoints"]) == len(untiled["standpoints"])
    assert s["bound"] <= len(untiled["standpoints"])


def test_connected_seam_windows_keep_the_network_connected(row, client, untiled):
    """Three 60 m tiles, connected: the windows never add standpoints, never disconnect."""
    base = DistrictOptions(tiles=60.0, use_cache=False, route=False, time_limit_s=30)
    plans = [
        plan_district(row, PARAMS, dataclasses.replace(base, seam_windows=w), client=client)
        for w in (False, True)
    ]
    for plan in plans:
        assert plan["coverage"]["coverage_pct"] == 100.0 and plan["network"]["connected"]
    without, with_w = (len(p["standpoints"]) for p in plans)
    assert with_w <= without
    assert with_w <= math.floor((1 + TILED_MARGIN) * len(untiled["standpoints"])) + 1
    log = plans[1]["solver"]["seam_windows"]
    assert log and all(w["after"] <= w["before"] for w in log)
    statuses = {"optimal", "feasible", "infeasible", "rejected", "bound"}
    assert {w["status"] for w in log} <= statuses


def test_link_pins_joins_pins_of_one_component_only():
    from planner.district.seams import LINK_M, link_pins
    from planner.network.problem import CoverProblem

    n = 5
    problem = CoverProblem(
        xy=np.zeros((n, 2)), candidate=np.arange(n), scan=sp.csr_matrix(np.eye(n, dtype=bool)),
        piece_length_m=np.ones(n), piece_target_length_m=np.ones(n), targets=np.arange(n),
        overlap_m=sp.csr_matrix((n, n)), min_overlap_m=1.0, pinned=np.array([1, 2, 3, 4]),
    )  # fmt: skip
    linked = link_pins(problem, problem.pinned, np.array([7, 3, 7, 7]))
    edges = {tuple(e) for e in linked.edges().tolist()}
    # pins 1, 3, 4 (component 7) form one path; pin 2 (component 3) and row 0 stay apart
    assert len(edges) == 2 and all(u in (1, 3, 4) and v in (1, 3, 4) for u, v in edges)
    assert linked.overlap_m.max() == LINK_M


def test_seam_repair_links_networks_across_tiles(row):
    from planner.coverage.grid import build_candidates
    from planner.district.stitch import n_components, seam_repair

    cands = build_candidates(row, PARAMS)
    tiles = make_tiles(row, PARAMS, TILE_M)
    ok = np.flatnonzero(cands.reachable)
    west = ok[np.argmin(cands.xy[ok, 0])]
    east = ok[np.argmax(cands.xy[ok, 0])]
    xy = cands.xy[[west, east]]  # ~ 150 m apart: no shared wall
    assert n_components(row, PARAMS, xy) == 2
    fixed, added, message = seam_repair(row, PARAMS, cands, tiles, xy)
    assert message == "" and added >= 1 and len(fixed) == 2 + added
    assert n_components(row, PARAMS, fixed) == 1
    assert all(any(np.allclose(p, q) for q in fixed) for p in xy)  # the originals are kept


# --- cache ---------------------------------------------------------------------------------


def test_cache_hit_path(row, tiled, cache_dir):
    # every tile is in the cache: no cluster is needed (client=None would start one otherwise)
    t = time.perf_counter()
    opts = DistrictOptions(
        tiles=TILE_M, cache_dir=cache_dir, route=False, time_limit_s=30, seam_windows=False
    )
    again = plan_district(row, PARAMS, opts)
    assert again["solver"]["tiles_cached"] == 2 and again["solver"]["tiles_computed"] == 0
    assert again["solver"]["stitch"]["union"] == tiled["solver"]["stitch"]["union"]
    assert time.perf_counter() - t < 60


def test_cache_key_changes_with_parameters(row):
    from planner.coverage.grid import build_candidates

    cands = build_candidates(row, PARAMS)
    t = make_tiles(row, PARAMS, TILE_M)[1]
    k1 = tile_key(tile_input(row, cands, t, PARAMS))
    assert k1 == tile_key(tile_input(row, cands, t, PARAMS))
    assert k1 != tile_key(tile_input(row, cands, t, PARAMS.replace(min_overlap_m=12.0)))
    assert TileCache(None).load(k1) is None


def test_cli_plan_tiles_from_cache(row_file, tiled, cache_dir, tmp_path, capfd):
    out = tmp_path / "plan.json"
    rc = main(["plan", str(row_file), "--crs", CRS, "--grid-step-m", "2", "--max-range-m", "30",
               "--min-overlap-m", "10", "--tiles", str(TILE_M), "--cache-dir", str(cache_dir),
               "--time-limit-s", "30", "--no-route", "--no-seam-windows", "--out", str(out),
               "--quiet"])  # fmt: skip
    assert rc == 0
    plan = json.loads(out.read_text())
    assert plan["format"] == "scanplan.plan/1" and plan["solver"]["tiles_cached"] == 2
    assert plan["solver"]["stitch"]["union"] == tiled["solver"]["stitch"]["union"]
    assert "seam_windows" not in plan["solver"]
    assert "standpoints" in capfd.readouterr().out
    rc = main(["plan", str(row_file), "--tiles", "auto", "--pin", "1,2", "--quiet"])
    assert rc != 0 and "--pin is not supported with --tiles" in capfd.readouterr().err


# --- a worker killed mid-run ---------------------------------------------------------------


def test_killed_worker_reruns_its_tile(row, client):
    pids = client.run(os.getpid)  # {worker address: pid}
    killed: dict[str, int] = {}

    def killer() -> None:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not killed:
            busy = [w for w, keys in client.processing().items() if keys]
            if busy:
                killed["pid"] = pids[busy[0]]
                os.kill(killed["pid"], signal.SIGKILL)
                return
            time.sleep(0.05)

    th = threading.Thread(target=killer, daemon=True)
    th.start()
    opts = DistrictOptions(tiles=TILE_M, use_cache=False, route=False, time_limit_s=30)
    plan = plan_district(row, PARAMS, opts, client=client)
    th.join(timeout=5)
    assert killed, "no tile was seen running"
    assert plan["coverage"]["coverage_pct"] == 100.0 and plan["network"]["connected"]
    workers = {t["worker"].rsplit(":", 1)[1] for t in plan["solver"]["tiles"]}
    assert str(killed["pid"]) not in workers  # its tile was re-run on a live worker


@pytest.mark.parametrize("site_name", ["row", "block"])
def test_wall_accounting_matches_the_pieces(site_name, row):
    """The accounting from raw intervals equals the one from build_coverage's pieces."""
    from planner.coverage.grid import build_candidates
    from planner.coverage.pieces import build_coverage, merge_runs
    from planner.district.task import wall_accounting

    if site_name == "row":
        site, params = row, PARAMS
    else:
        site = load_site(ROOT / "sample_sites" / "block.geojson")
        params = PlanParameters()
    cands = build_candidates(site, params, force=True)
    # some unreachable candidates, so that all three sets are non-empty somewhere
    reach = cands.reachable & (np.arange(len(cands)) % 3 != 0)
    cands = dataclasses.replace(cands, reachable=reach)
    cov = build_coverage(site, params, cands)
    ours = wall_accounting(cov.visibility, site.walls, reach)

    def runs(mask):
        return merge_runs(cov.piece_wall[mask], cov.piece_t0[mask], cov.piece_t1[mask])

    ref = (
        runs(cov.piece_target & cov.piece_reachable),
        runs(cov.piece_target & (cov.piece_count == 0)),
        runs(cov.piece_target & (cov.piece_count > 0) & ~cov.piece_reachable),
    )
    for a, b in zip(ours, ref, strict=True):
        keep_a, keep_b = a[2] - a[1] > 1e-5, b[2] - b[1] > 1e-5  # tick-rounding crumbs
        np.testing.assert_array_equal(a[0][keep_a], b[0][keep_b])
        np.testing.assert_allclose(a[1][keep_a], b[1][keep_b], atol=2e-6)
        np.testing.assert_allclose(a[2][keep_a], b[2][keep_b], atol=2e-6)
    assert sum(len(x[0]) for x in ours) > 0
