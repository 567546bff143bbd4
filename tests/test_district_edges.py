"""Overlap edges of district problems (planner.district.edges, planner.coverage.overlap's
row-by-row sum): the thresholded sparse overlap against brute force, the tile's edge set
against the untiled formulation, and tiled planning under ``registrability: geometry``.

The geometry site is a 3 x 2 grid of 20 m x 20 m buildings, 14 m streets (range 50 m,
``min_overlap_m`` 10 m, ``min_constraint_m`` 1 m, ``min_ground_m2`` 20 m²): registrable under
``geometry``. The row of four buildings of ``test_district`` is not (its north and south
facades are straight, the gaps between the buildings show only parallel walls).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import scipy.sparse as sp
from district_sites import CRS, X0, Y0, lonlat_ring
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import box

from planner.coverage.grid import build_candidates
from planner.coverage.overlap import _sparse_overlap, pairwise_overlap
from planner.coverage.pieces import build_coverage, cover_problem
from planner.coverage.registrability import registrable_overlap
from planner.coverage.visibility import Visibility, compute_visibility
from planner.district import DistrictOptions, plan_district
from planner.district.edges import edge_overlap
from planner.district.task import tile_input, tile_problem
from planner.district.tiles import make_tiles
from planner.network.milp import NetworkOptions, solve_network
from planner.params import PlanParameters
from planner.pipeline import make_plan, prepare
from planner.plan.evaluate import evaluate_standpoints
from planner.site.model import load_site

PARAMS = PlanParameters(grid_step_m=2.0, max_range_m=30.0, min_overlap_m=10.0)  # test_district's
GEO = PlanParameters(
    grid_step_m=2.0, max_range_m=50.0, min_overlap_m=10.0, registrability="geometry",
    min_constraint_m=1.0, min_ground_m2=20.0,
)  # fmt: skip
MARGIN = 0.2  # test_district's documented margin: tiled <= floor(1.2 * untiled) + 1


def _vis(intervals: list[tuple[int, int, float, float]], n: int) -> Visibility:
    """Visibility from (viewer, wall, t0, t1) rows, sorted as compute_visibility sorts."""
    rows = sorted(intervals)
    v = np.array([r[0] for r in rows], np.int64)
    ptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(v, minlength=n), out=ptr[1:])
    return Visibility(
        v, np.array([r[1] for r in rows], np.int64), np.array([r[2] for r in rows]),
        np.array([r[3] for r in rows]), ptr,
    )  # fmt: skip


def _brute(vis: Visibility) -> np.ndarray:
    n = vis.n_viewers
    out = np.zeros((n, n))
    for i in range(len(vis.wall)):
        for j in range(len(vis.wall)):
            if vis.wall[i] == vis.wall[j]:
                ov = min(vis.t1[i], vis.t1[j]) - max(vis.t0[i], vis.t0[j])
                out[vis.viewer[i], vis.viewer[j]] += max(ov, 0.0)
    return out


def test_overlap_known_answer_by_hand():
    """Viewer 0 scans [0, 10] of wall 0 and [0, 4] of wall 1; viewer 1 [6, 20] of wall 0;
    viewer 2 [2, 3] of wall 1 and [8, 9] of wall 0. Shared: 0-1: 4 m; 0-2: 1 + 1 = 2 m;
    1-2: 1 m. Diagonal: 14, 14, 2 m. Threshold 2 m keeps 0-1 and 0-2 only."""
    vis = _vis([(0, 0, 0, 10), (0, 1, 0, 4), (1, 0, 6, 20), (2, 1, 2, 3), (2, 0, 8, 9)], 3)
    want = np.array([[14, 4, 2], [4, 14, 1], [2, 1, 2]], float)
    for m in (pairwise_overlap(vis), _sparse_overlap(vis, 0.0)):
        assert np.allclose(m.toarray(), want)
    cut = want * (want >= 2)
    np.fill_diagonal(cut, np.diag(want))
    for m in (pairwise_overlap(vis, min_overlap_m=2.0), _sparse_overlap(vis, 2.0 - 1e-6)):
        assert np.allclose(m.toarray(), cut)
        assert m.nnz == 7  # 3 diagonal + 2 pairs both ways


_interval = st.tuples(
    st.integers(0, 7), st.integers(0, 3), st.floats(0, 20, allow_nan=False),
    st.floats(0.1, 15, allow_nan=False),
)  # fmt: skip


@settings(max_examples=60, deadline=None)
@given(st.lists(_interval, min_size=1, max_size=40), st.sampled_from([0.0, 1.0, 5.0]))
def test_row_by_row_overlap_matches_brute_force(raw, threshold):
    """Disjoint intervals per (viewer, wall), as compute_visibility gives them."""
    seen: dict[tuple[int, int], list[tuple[float, float]]] = {}
    rows = []
    for v, w, a, ln in raw:
        b = a + ln
        if any(a < q1 and p0 < b for p0, q1 in seen.get((v, w), [])):
            continue
        seen.setdefault((v, w), []).append((a, b))
        rows.append((v, w, a, b))
    vis = _vis(rows, 8)
    want = _brute(vis)
    cut = np.where(want >= threshold - 1e-6, want, 0.0)
    np.fill_diagonal(cut, np.diag(want))
    sparse = _sparse_overlap(vis, max(threshold - 1e-6, 0.0)).toarray()
    dense = pairwise_overlap(vis, min_overlap_m=threshold).toarray()
    assert np.allclose(sparse, cut, atol=1e-9) and np.allclose(dense, cut, atol=1e-9)


# --- the tile's edges and plans against the untiled formulation ----------------------------


def _site(boxes, max_range_m):
    import tempfile
    from pathlib import Path

    feats = [
        {"type": "Feature", "properties": {"kind": "building", "height_m": 12},
         "geometry": {"type": "Polygon", "coordinates": [lonlat_ring(b)]}}
        for b in boxes
    ]  # fmt: skip
    path = Path(tempfile.mkdtemp()) / "site.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "features": feats}))
    return load_site(path, crs=CRS, max_range_m=max_range_m)


@pytest.fixture(scope="module")
def row():
    """test_district's row of four 25 m x 15 m buildings, 15 m apart."""
    boxes = [box(X0 + 40 * i, Y0, X0 + 40 * i + 25, Y0 + 15) for i in range(4)]
    return _site(boxes, PARAMS.max_range_m)


@pytest.fixture(scope="module")
def grid():
    boxes = [
        box(X0 + 34 * i, Y0 + 34 * j, X0 + 34 * i + 20, Y0 + 34 * j + 20)
        for i in range(3) for j in range(2)
    ]  # fmt: skip
    return _site(boxes, GEO.max_range_m)


def _old_tile_problem(inp):
    """The tile problem as solve_tile built it before (HEAD 6bb6363): cover_problem on the
    undominated reachable candidates' coverage, with its full pairwise overlap."""
    from shapely.geometry import Polygon

    from planner.coverage.grid import Candidates
    from planner.coverage.overlap import dominated_viewers

    p, site = inp.params, inp.site
    vis_all = compute_visibility(site, inp.cand_xy, p)
    allowed = np.asarray(inp.cand_reachable, bool)
    rows = np.flatnonzero(allowed & ~dominated_viewers(vis_all, len(site.walls), allowed=allowed))
    k = len(rows)
    cands = Candidates(
        inp.cand_xy[rows], inp.cand_ij[rows], p.grid_step_m, np.zeros((0, 2), np.int64),
        np.zeros(0), np.zeros(k, np.int64), np.ones(k, bool), Polygon(),
    )  # fmt: skip
    cov = build_coverage(site, p, cands, visibility=vis_all.subset(rows), seed=inp.seed)
    return cover_problem(cov, p, n_walls=len(site.walls), reduce=False)


def _edge_set(problem):
    xy = np.round(problem.xy / 1e-3).astype(np.int64)
    return {tuple(sorted((tuple(xy[a]), tuple(xy[b])))) for a, b in problem.edges()}


def test_tile_edges_and_plans_match_the_full_overlap(row):
    """Every tile of the row site (three 60 m tiles, connected): the thresholded tile
    problem has the same candidates, targets and edges as with cover_problem's full matrix, and
    the same optimal connected plan size."""
    cands = build_candidates(row, PARAMS)
    for tile in make_tiles(row, PARAMS, 60.0):
        inp = tile_input(row, cands, tile, PARAMS)
        new, _ = tile_problem(inp)
        old = _old_tile_problem(inp)
        assert np.array_equal(new.xy, old.xy)
        assert np.array_equal(new.targets, old.targets)
        assert _edge_set(new) == _edge_set(old) and len(new.edges())
        off = sp.triu(new.overlap_m, 1)
        assert off.nnz == len(new.edges())  # nothing below min_overlap_m is stored
        opts = NetworkOptions(connectivity=True, time_limit_s=30)
        a, b = solve_network(new, opts), solve_network(old, opts)
        if a.status == b.status == "optimal":
            assert len(a.chosen) == len(b.chosen)


@pytest.mark.parametrize("max_pairs", [1_000_000, 2_000])
def test_geometry_edges_match_the_untiled_rule(grid, max_pairs, monkeypatch):
    """edge_overlap under geometry (per cell pair, (E3) on the length edges only) gives the
    edges of the untiled rule (registrable_overlap with ground on all viewers at once); also
    when the cell pairs are split down (a tiny MAX_INTERVAL_PAIRS forces the quartering)."""
    import planner.district.edges as edges_mod

    monkeypatch.setattr(edges_mod, "MAX_INTERVAL_PAIRS", max_pairs)
    cands = build_candidates(grid, GEO)
    xy = cands.xy[cands.reachable][::5]
    vis = compute_visibility(grid, xy, GEO)
    full = pairwise_overlap(vis)
    untiled = registrable_overlap(
        full, vis, grid.walls, registrability="geometry", min_constraint_m=GEO.min_constraint_m,
        max_range_m=GEO.max_range_m, ground=(grid, xy, GEO.min_range_m, GEO.min_ground_m2),
    )  # fmt: skip

    def edges(m):
        u = sp.triu(m, 1).tocoo()
        keep = u.data >= GEO.min_overlap_m - 1e-9
        return set(zip(u.row[keep].tolist(), u.col[keep].tolist(), strict=True))

    got, want = edges(edge_overlap(vis, grid, xy, GEO)), edges(untiled)
    assert got == want
    assert 0 < len(want) < len(edges(full))  # geometry drops some length edges here


def test_tiled_geometry_plan_is_registrable_on_the_whole_site(grid):
    """Four 60 m tiles under geometry: the stitched plan, re-checked by the untiled code on the
    whole site (its coverage and its geometric edge set), covers every observable wall and is
    one network; its size is within the documented margin of the untiled plan's."""
    untiled = make_plan(grid, GEO, route=False, time_limit_s=10).plan
    opts = DistrictOptions(tiles=60.0, use_cache=False, route=False, time_limit_s=5, n_workers=1)
    plan = plan_district(grid, GEO, opts)
    assert plan["parameters"]["registrability"] == "geometry"
    xy = np.array([[s["x"], s["y"]] for s in plan["standpoints"]])
    ev = evaluate_standpoints(grid, GEO, prepare(grid, GEO).coverage, xy)
    assert ev.covered_length_m == pytest.approx(ev.observable_length_m, abs=1e-3)
    assert len(ev.components) == 1 and plan["network"]["connected"]
    n_u = len(untiled["standpoints"])
    assert n_u > 0 and len(xy) <= math.floor((1 + MARGIN) * n_u) + 1


def test_tiled_geometry_says_when_the_site_cannot_be_linked(row):
    """The row site under geometry: untiled it is infeasible; tiled, the stitched plan is not
    one network, and the message says so with the geometry rule and what to relax."""
    geo = PARAMS.replace(registrability="geometry", min_constraint_m=2.0, min_ground_m2=0.0)
    untiled = make_plan(row, geo, route=False, time_limit_s=10).plan
    assert untiled["solver"]["status"] == "infeasible"
    opts = DistrictOptions(tiles=100.0, use_cache=False, route=False, time_limit_s=10,
                           n_workers=1, seam_windows=False)  # fmt: skip
    plan = plan_district(row, geo, opts)
    msg = plan["solver"]["message"]
    assert not plan["network"]["connected"]
    assert msg.startswith("Connectivity is not achieved at min_overlap_m = 10 m")
    assert "registrability 'geometry'" in msg and "--min-constraint-m" in msg


def test_survey_time_objective_is_refused_with_tiles(row, tmp_path, capfd):
    """Its route term is one tour through the whole district: refused, saying why, before
    any work (API and CLI)."""
    from planner.cli.main import main
    from planner.errors import ParameterError

    st_params = PARAMS.replace(objective="survey-time")
    with pytest.raises(ParameterError, match="route term"):
        plan_district(row, st_params, DistrictOptions(tiles=100.0, use_cache=False))
    path = tmp_path / "row.geojson"
    ring = lonlat_ring(box(X0, Y0, X0 + 25, Y0 + 15))
    feats = [
        {"type": "Feature", "properties": {"kind": "building", "height_m": 12},
         "geometry": {"type": "Polygon", "coordinates": [ring]}}
    ]  # fmt: skip
    path.write_text(json.dumps({"type": "FeatureCollection", "features": feats}))
    rc = main(["plan", str(path), "--crs", CRS, "--tiles", "auto", "--objective", "survey-time",
               "--quiet"])  # fmt: skip
    err = capfd.readouterr().err
    assert rc != 0 and "--objective survey-time is not supported with --tiles" in err
    assert "does not split into tiles" in err
