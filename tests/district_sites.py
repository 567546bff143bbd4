"""Small metric test sites for the district tests, written as GeoJSON (WGS84) like a user's.

One place for the coordinates, the CRS and the row of four buildings that
``tests/test_district*.py`` share, and their Dask client fixture (a test module uses it with
``client = district_sites.client``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Polygon, box

X0, Y0 = 500_000.0, 6_000_000.0
CRS = "EPSG:32632"


def lonlat_ring(poly: Polygon) -> list[list[float]]:
    """The exterior ring of a polygon in :data:`CRS`, as WGS84 ``[lon, lat]`` pairs."""
    from planner.site.model import _transformer

    t = _transformer(CRS, "EPSG:4326")
    xy = np.asarray(poly.exterior.coords)
    lon, lat = t.transform(xy[:, 0], xy[:, 1])
    return [[float(a), float(b)] for a, b in zip(lon, lat, strict=True)]


def write_row(path: Path) -> Path:
    """Four 25 m x 15 m buildings, 12 m high, 40 m apart along x from (X0, Y0)."""
    feats = [
        {"type": "Feature", "properties": {"kind": "building", "height_m": 12},
         "geometry": {"type": "Polygon", "coordinates": [lonlat_ring(
             box(X0 + 40 * i, Y0, X0 + 40 * i + 25, Y0 + 15))]}}
        for i in range(4)
    ]  # fmt: skip
    path.write_text(json.dumps({"type": "FeatureCollection", "features": feats}))
    return path


@pytest.fixture(scope="module")
def client():
    """A LocalCluster of 2 workers and its client, for one test module."""
    from planner.district.dask_run import start_client

    c, cluster = start_client(None, 2)
    yield c
    c.close()
    cluster.close()
