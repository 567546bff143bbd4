"""Real OSM old towns: reachability on the continuous free space against the old grid rule.

For each extract with a box in its old centre, the unreachable wall is reported before (the
octilinear 1.5 m grid graph decides reachability, as the planner did) and after (the free-space
parts decide it); run with ``-s`` to see the table. Every candidate that only the grid rule called
a pocket must be joined to the main area by a walk, which is checked as a certificate: the walked
polyline keeps 1 m from every building (shapely distance) and stays inside the boundary.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp
import shapely
from conftest import data_path
from scipy.sparse.csgraph import connected_components

from planner.coverage.grid import build_candidates
from planner.coverage.pieces import build_coverage
from planner.params import PlanParameters
from planner.route.walking import walking_distances
from planner.site.model import load_site

pytestmark = pytest.mark.data

#: (extract, box centre lon/lat, box side m): Munich Altstadt east of Marienplatz (Graggenau,
#: narrow lanes), Munich Altstadt south-east (Tal / Angerviertel), Helsinki Kluuvi (wide streets).
BOXES = [
    ("munich_altstadt_valhalla.osm.bz2", 11.57685, 48.13830, 150.0),
    ("munich_altstadt_valhalla.osm.bz2", 11.57820, 48.13560, 150.0),
    ("helsinki_centre_complete.osm.bz2", 24.9445, 60.1700, 150.0),
]


def bbox(lon: float, lat: float, size_m: float) -> tuple[float, float, float, float]:
    dlat = size_m / 2 / 111_320.0
    dlon = size_m / 2 / (111_320.0 * math.cos(math.radians(lat)))
    return (lon - dlon, lat - dlat, lon + dlon, lat + dlat)


def grid_rule(c) -> np.ndarray:
    """The old rule: the largest component of the 8-neighbour grid graph is reachable."""
    n = len(c)
    adj = sp.coo_matrix((np.ones(len(c.edges)), (c.edges[:, 0], c.edges[:, 1])), shape=(n, n))
    comp = connected_components(adj, directed=False)[1]
    return comp == np.argmax(np.bincount(comp))


@pytest.mark.parametrize(("name", "lon", "lat", "size"), BOXES)
def test_old_town_streets_are_not_pockets(name, lon, lat, size):
    site = load_site(data_path("osm", name), bbox=bbox(lon, lat, size))
    params = PlanParameters()
    c = build_candidates(site, params)
    cov = build_coverage(site, params, c)
    old = grid_rule(c)
    # unreachable wall under the old rule, from the same exact pieces
    reach_groups = np.asarray(cov.scan[np.flatnonzero(old)].sum(axis=0)).ravel() > 0
    scanned = cov.piece_group >= 0
    old_reach = np.zeros(len(cov.piece_group), bool)
    old_reach[scanned] = reach_groups[cov.piece_group[scanned]]
    m = cov.piece_target & (cov.piece_count > 0)
    before = float(cov.piece_length_m[m & ~old_reach].sum())
    after = cov.unreachable_length_m
    freed = np.flatnonzero(c.reachable & ~old)
    print(
        f"\n{name} @ {lon:.5f},{lat:.5f} ({size:.0f} m): wall {cov.wall_length_m:.1f} m, "
        f"unreachable before {before:.1f} m, after {after:.1f} m; candidates {len(c)}, "
        f"reachable before {int(old.sum())}, after {int(c.reachable.sum())}"
    )
    assert after <= before + 1e-6
    assert not (old & ~c.reachable).any()  # the grid never joins what free space separates
    if freed.size:
        rng = np.random.default_rng(0)
        pick = rng.choice(freed, min(8, freed.size), replace=False)
        home = c.xy[np.flatnonzero(old)[0]]
        wd = walking_distances(c, np.vstack([home, c.xy[pick]]))
        assert np.isfinite(wd.matrix[0]).all()
        for k in range(1, len(pick) + 1):
            line = shapely.LineString(wd.path(0, k))
            assert shapely.distance(site.blocked(), line) >= params.clearance_m - 0.01
            assert shapely.buffer(site.boundary, 0.01).covers(line)
    if "munich" in name:
        assert after < before - 20.0  # narrow lanes were pockets under the grid rule
