"""Seam windows (planner.district.seams, plan.improve_seams): the incremental driver against the
whole-site reference, the spatial index, the incremental overlap graph, the window bound.

Site: the row of four 25 m x 15 m buildings of tests/test_district.py (15 m apart), tiles of
60 m (three tiles, so several windows in every round of SHIFTS).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.sparse as sp
import shapely
from district_sites import CRS, X0, Y0, write_row
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon, box

from planner.coverage.grid import build_candidates
from planner.district.cache import TileCache
from planner.district.dask_run import run_tiles, start_client
from planner.district.plan import improve_seams
from planner.district.seams import (
    SHIFTS,
    Network,
    SiteIndex,
    apply,
    window_bound,
    window_input,
    windows,
)
from planner.district.stitch import overlap_graph, seam_repair, union_standpoints
from planner.district.task import tile_input
from planner.district.tiles import make_tiles
from planner.network.problem import CoverProblem
from planner.params import PlanParameters
from planner.site.model import load_site

TILE_M = 60.0
PARAMS = PlanParameters(grid_step_m=2.0, max_range_m=30.0, min_overlap_m=10.0)


@pytest.fixture(scope="module")
def row(tmp_path_factory):
    path = tmp_path_factory.mktemp("seams") / "row.geojson"
    write_row(path)
    return load_site(path, crs=CRS, max_range_m=PARAMS.max_range_m)


@pytest.fixture(scope="module")
def client():
    c, cluster = start_client(None, 1)
    yield c
    c.close()
    cluster.close()


def _start(site, params, client):
    """Grid, tiles and the stitched tile plans (with connectivity: seam-repaired)."""
    cands = build_candidates(site, params, force=True)
    tiles = make_tiles(site, params, TILE_M)
    inputs = [tile_input(site, cands, t, params, time_limit_s=30.0, seed=0) for t in tiles]
    results, _ = run_tiles(inputs, cache=TileCache(None), client=client)
    xy = union_standpoints(results, params.grid_step_m)
    if params.connectivity:
        xy, _, _ = seam_repair(site, params, cands, tiles, xy)
    return cands, tiles, xy


@pytest.mark.parametrize("connectivity", [False, True])
def test_incremental_driver_accepts_what_the_reference_accepts(row, client, connectivity):
    """Same accepted windows, same final standpoints (same order) as the whole-site
    recomputation without bound skips; the bound skips only windows the reference solved
    without gain."""
    params = PARAMS.replace(connectivity=connectivity)
    cands, tiles, xy0 = _start(row, params, client)
    runs = {}
    for inc in (False, True):
        tm: dict[str, float] = {}
        xy, log = improve_seams(row, params, cands, tiles, TILE_M, xy0, lambda: client, 30.0,
                                lambda *a: None, tm, incremental=inc)  # fmt: skip
        runs[inc] = (xy, log, tm)
    (ref_xy, ref_log, _), (xy, log, tm) = runs[False], runs[True]
    assert len(ref_log) >= 4  # several windows were solved
    assert sum(w["before"] - w["after"] for w in ref_log) >= 1  # and some were accepted
    assert [(w["id"], w["before"], w["after"]) for w in log] == [
        (w["id"], w["before"], w["after"]) for w in ref_log
    ]
    for w, r in zip(log, ref_log, strict=True):
        if w["status"] == "bound":
            assert r["after"] == r["before"] and w["bound"] >= w["before"]
        else:
            assert w["status"] == r["status"]
    assert np.array_equal(xy, ref_xy)
    assert set(tm) >= {"seams_inputs", "seams_solve", "seams_accept", "seams_skipped_empty"}


def test_window_inputs_through_the_index_equal_the_full_scan(row):
    params = PARAMS.replace(connectivity=True)
    cands = build_candidates(row, params, force=True)
    tiles = make_tiles(row, params, TILE_M)
    ok = np.flatnonzero(cands.reachable)
    xy = cands.xy[ok[:: max(1, len(ok) // 40)]]
    adj = overlap_graph(row, params, xy)
    index = SiteIndex.of(row, cands)
    n = 0
    for sh in SHIFTS:
        for group in windows(row, params, TILE_M, tiles, sh):
            for w in group:
                a, b = (window_input(row, cands, w, xy, params, window_id=0, time_limit_s=1.0,
                                     adjacency=adj, index=i) for i in (None, index))  # fmt: skip
                for f in ("cand_xy", "cand_reachable", "pins_xy", "pin_component"):
                    assert np.array_equal(getattr(a, f), getattr(b, f)), f
                assert a.current == b.current
                for f in ("start", "end", "normal", "target", "height_m", "ring"):
                    assert np.array_equal(getattr(a.site.walls, f), getattr(b.site.walls, f))
                assert np.array_equal(a.site.occluders.start, b.site.occluders.start)
                assert np.array_equal(a.site.building_heights_m, b.site.building_heights_m)
                assert shapely.equals(a.site.blocked_geometry, b.site.blocked_geometry)
                n += 1
    assert n >= 4


def test_window_site_holds_the_buildings_within_twice_the_range(row):
    """A window's sub-site keeps the buildings within 2 max_range_m of it (not the district's:
    they are pickled into every window task), and the shared ground (E3) of every pair with a
    window viewer is the same on that sub-site as on the whole site."""
    from planner.coverage.registrability import shared_ground_m2

    params = PARAMS.replace(max_range_m=15.0, min_range_m=1.0)  # 2 r = 30 m < the row's 145 m
    cands = build_candidates(row, params, force=True)
    tiles = make_tiles(row, params, TILE_M)
    ok = np.flatnonzero(cands.reachable)
    xy = cands.xy[ok[:: max(1, len(ok) // 60)]]
    index = SiteIndex.of(row, cands)
    r2 = 2 * params.max_range_m
    cut = 0
    for sh in SHIFTS:
        for w in (w for g in windows(row, params, TILE_M, tiles, sh) for w in g):
            inp = window_input(row, cands, w, xy, params, window_id=0, time_limit_s=1.0,
                               index=index)  # fmt: skip
            d = shapely.distance(w, row.buildings)
            kept = shapely.distance(w, inp.site.buildings)
            assert len(kept) == int((d <= r2 + 1e-6).sum())  # buffer of 2 r: within 2 r
            assert (kept <= r2 + 1e-6).all()
            cut += len(kept) < len(row.buildings)
            if len(inp.cand_xy) == 0:
                continue
            view = np.concatenate([inp.cand_xy[:: max(1, len(inp.cand_xy) // 8)], inp.pins_xy])
            m = len(view) - len(inp.pins_xy)
            a, b = (v.ravel() for v in np.meshgrid(np.arange(m), np.arange(len(view))))
            a, b = a[a < b], b[a < b]
            kw = {"min_range_m": params.min_range_m, "max_range_m": params.max_range_m}
            full = shared_ground_m2(row, view, a, b, **kw)
            sub = shared_ground_m2(inp.site, view, a, b, **kw)
            assert np.allclose(sub, full, atol=1e-6)
    assert cut >= 2  # the test cuts something


@settings(max_examples=30, deadline=None)
@given(x0=st.floats(-50, 200), y0=st.floats(-50, 80), w=st.floats(0.5, 90), h=st.floats(0.5, 90))
def test_candidates_in_equals_contains_xy(row_grid, x0, y0, w, h):
    cands, index = row_grid
    # a box and a rotated box (not axis-aligned: the bounding-box filter must still be exact)
    square = box(X0 + x0, Y0 + y0, X0 + x0 + w, Y0 + y0 + h)
    for poly in (square, shapely.affinity.rotate(square, 30)):
        want = np.flatnonzero(shapely.contains_xy(poly, cands.xy[:, 0], cands.xy[:, 1]))
        assert np.array_equal(index.candidates_in(cands, poly), want)


@pytest.fixture(scope="module")
def row_grid(row):
    cands = build_candidates(row, PARAMS, force=True)
    return cands, SiteIndex.of(row, cands)


def test_candidates_in_keeps_grid_points_on_the_window_edge_out(row_grid):
    """contains_xy leaves boundary points out; a window edge through grid points shows it."""
    cands, index = row_grid
    x, y = cands.xy[len(cands.xy) // 2]
    poly = box(x, y - 10, x + 10, y + 10)  # the left edge passes through grid points
    got = index.candidates_in(cands, poly)
    assert len(got) and not np.any(cands.xy[got, 0] == x)
    assert np.array_equal(
        got, np.flatnonzero(shapely.contains_xy(poly, cands.xy[:, 0], cands.xy[:, 1]))
    )


def test_network_replaced_equals_the_whole_site_graph(row):
    """The incremental graph after replacing a window's standpoints is the whole-site graph of
    the new standpoints (same order as apply), for windows over every part of the row."""
    params = PARAMS.replace(connectivity=True)
    cands = build_candidates(row, params, force=True)
    ok = np.flatnonzero(cands.reachable)
    rng = np.random.default_rng(3)
    xy = cands.xy[rng.choice(ok, 30, replace=False)]
    net = Network.of(row, params, xy)
    changed = 0
    for ax in np.arange(X0 - 20, X0 + 160, 45.0):
        window = box(ax, Y0 - 25, ax + 60, Y0 + 40)
        inside = ok[shapely.contains_xy(window, cands.xy[ok, 0], cands.xy[ok, 1])]
        chosen = cands.xy[rng.choice(inside, min(3, len(inside)), replace=False)]
        new = net.replaced(row, params, window, chosen)
        from planner.district.seams import WindowResult

        res = WindowResult(0, "optimal", chosen, 0, True, 0.0)
        assert np.array_equal(new.xy, apply(net.xy, window, res))
        want = overlap_graph(row, params, new.xy)
        assert (abs(new.adjacency - want)).nnz == 0
        changed += int(new.adjacency.nnz != net.adjacency.nnz)
        net = new
    assert changed >= 1
    assert Network.of(row, params, np.zeros((0, 2))).n_components() == 0


def _problem(scan: np.ndarray, pinned: np.ndarray) -> CoverProblem:
    n, g = scan.shape
    return CoverProblem(
        xy=np.zeros((n, 2)), candidate=np.arange(n), scan=sp.csr_matrix(scan),
        piece_length_m=np.ones(g), piece_target_length_m=np.ones(g),
        targets=np.flatnonzero(scan.any(axis=0)), overlap_m=sp.csr_matrix((n, n)),
        min_overlap_m=1.0, pinned=pinned,
    )  # fmt: skip


def _brute_force(scan: np.ndarray, pinned: np.ndarray) -> int:
    """Fewest non-pinned rows that, with the pins, cover every scanned piece."""
    need = scan.any(axis=0) & ~scan[pinned].any(axis=0)
    free = [p for p in range(scan.shape[0]) if p not in set(pinned.tolist())]
    for k in range(len(free) + 1):
        for rows in itertools.combinations(free, k):
            if not need.any() or scan[list(rows)].any(axis=0)[need].all():
                return k
    raise AssertionError("the pins and rows do not cover the scanned pieces")


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 9), st.integers(1, 10), st.integers(0, 2))
def test_window_bound_never_exceeds_the_optimum(seed, n, g, p):
    rng = np.random.default_rng(seed)
    scan = rng.random((n, g)) < 0.35
    pinned = np.arange(n - min(p, n - 1), n, dtype=np.int64)
    opt = _brute_force(scan, pinned)
    for current in range(0, opt + 3):  # the LP runs only while the packing is below current
        assert window_bound(_problem(scan, pinned), current) <= opt


def test_window_bound_is_tight_on_a_cycle():
    """Pieces on a 5-cycle of rows (row i scans pieces i and i+1): the packing gives 2, the LP
    5/2 -> 3, the optimum is 3; a pin covering pieces 0, 1 leaves a path of 3 pieces: 2."""
    scan = np.zeros((5, 5), bool)
    for i in range(5):
        scan[i, [i, (i + 1) % 5]] = True
    none = np.zeros(0, np.int64)
    assert window_bound(_problem(scan, none), 2) == 2  # the packing already reaches current
    assert window_bound(_problem(scan, none), 3) == 3  # the LP's dual
    pinned = np.vstack([scan, np.eye(5, dtype=bool)[0] | np.eye(5, dtype=bool)[1]])
    assert (
        window_bound(_problem(pinned, np.array([5])), 5) == 2 == _brute_force(pinned, np.array([5]))
    )


def test_empty_window_polygon_selects_nothing(row_grid):
    cands, index = row_grid
    assert len(index.candidates_in(cands, box(X0 - 500, Y0 - 500, X0 - 490, Y0 - 490))) == 0
    assert len(index.candidates_in(cands, Polygon())) == 0
