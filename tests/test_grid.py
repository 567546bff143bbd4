"""Candidate grid: anchoring, clearance, restricted areas, walking graph, reachability, limits."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from conftest import SAMPLES
from shapely.geometry import box

from planner.coverage.grid import build_candidates
from planner.errors import SiteGeometryError, TooManyCandidatesError
from planner.params import PlanParameters
from planner.site.model import load_site, site_from_metric

PAPER = PlanParameters()


def test_grid_is_anchored_at_multiples_of_the_step():
    site = load_site(SAMPLES / "campus.geojson")
    c = build_candidates(site, PAPER)
    assert np.allclose(c.xy, c.ij * 1.5)
    assert len(c) > 1000


def test_clearance_and_restricted_areas_respected():
    site = load_site(SAMPLES / "block.geojson")
    c = build_candidates(site, PAPER)
    pts = shapely.points(c.xy)
    assert (shapely.distance(site.blocked(), pts) >= PAPER.clearance_m - 1e-6).all()
    for r in site.restricted:
        assert not shapely.contains(r, pts).any()
    assert shapely.covers(site.boundary, pts).all()


def test_walking_moves_are_octilinear_and_stay_in_free_space():
    site = load_site(SAMPLES / "block.geojson")
    c = build_candidates(site, PAPER)
    d = np.abs(c.ij[c.edges[:, 1]] - c.ij[c.edges[:, 0]])
    assert (d.max(axis=1) == 1).all()
    assert np.allclose(c.edge_length_m, 1.5 * np.hypot(d[:, 0], d[:, 1]))
    segs = shapely.linestrings(np.stack([c.xy[c.edges[:, 0]], c.xy[c.edges[:, 1]]], axis=1))
    assert shapely.covers(c.free, segs).all()
    adj = c.adjacency()
    assert (adj != adj.T).nnz == 0


def test_closed_courtyard_is_an_unreachable_pocket():
    site = load_site(SAMPLES / "block.geojson")
    c = build_candidates(site, PAPER)
    pocket = ~c.reachable
    court = box(356037 + 7, 5645030 + 5, 356037 + 18, 5645030 + 13)
    assert pocket.sum() > 0
    assert shapely.contains_xy(court, c.xy[pocket, 0], c.xy[pocket, 1]).all()
    # starting the robot in the courtyard makes the courtyard the reachable part
    c2 = build_candidates(site, PAPER, start_xy=np.array(court.centroid.coords[0]))
    assert c2.reachable.sum() == pocket.sum()


def test_too_many_candidates_is_refused_with_a_count():
    site = load_site(SAMPLES / "block.geojson")
    with pytest.raises(TooManyCandidatesError, match=r"about [\d,]+ candidates.*limit 200,000"):
        build_candidates(site, PAPER.replace(grid_step_m=0.2))
    c = build_candidates(site, PAPER.replace(grid_step_m=0.25), force=True)
    assert len(c) > 200_000 * 0.5


def test_no_free_space():
    site = site_from_metric([box(0, 0, 10, 10)], boundary=box(-0.5, -0.5, 10.5, 10.5))
    with pytest.raises(SiteGeometryError, match=r"no free space|No grid point"):
        build_candidates(site, PAPER)


def test_grid_built_in_chunks_is_the_grid_built_at_once(monkeypatch):
    # the clearance test and the walking moves run in chunks of CHUNK_POINTS geometries (to
    # bound a district's transient memory): chunk borders must not change a single point or move
    import planner.coverage.grid as grid

    site = load_site(SAMPLES / "block.geojson")
    whole = build_candidates(site, PAPER)
    assert len(whole) > 5 * 997 and len(whole.edges) > 5 * 997
    monkeypatch.setattr(grid, "CHUNK_POINTS", 997)  # a prime: borders fall everywhere
    chunked = build_candidates(site, PAPER)
    for name in ("xy", "ij", "edges", "edge_length_m", "component", "reachable"):
        assert np.array_equal(getattr(whole, name), getattr(chunked, name)), name
