"""Sites: GeoJSON and OSM loading, walls from the union, and every bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import SAMPLES, data_path
from shapely.geometry import box, mapping

from planner.errors import (
    CRSError,
    PlannerError,
    SiteFileError,
    SiteGeometryError,
    SiteNotFoundError,
)
from planner.site.model import DEFAULT_HEIGHT_M, load_site, site_from_geojson, utm_crs_for


def fc(*features) -> dict:
    return {"type": "FeatureCollection", "features": list(features)}


def feat(geom, **props) -> dict:
    return {"type": "Feature", "properties": props, "geometry": mapping(geom)}


LON, LAT = 7.1, 50.7
D = 1e-4  # ~7 m in lon, ~11 m in lat


def lonlat_box(i0, j0, i1, j1):
    return box(LON + i0 * D, LAT + j0 * D, LON + i1 * D, LAT + j1 * D)


def write(tmp_path: Path, data, name="site.geojson") -> Path:
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else json.dumps(data))
    return p


@pytest.mark.parametrize("name", ["campus", "square", "block"])
def test_sample_sites_load(name):
    site = load_site(SAMPLES / f"{name}.geojson")
    assert site.crs == "EPSG:32632"
    assert site.walls.target.any()
    assert np.allclose(np.hypot(*site.walls.normal.T), 1.0)
    assert not site.notes


def test_walls_have_outward_normals_and_inner_rings():
    site = load_site(SAMPLES / "block.geojson")
    # walk a tiny step along each normal: it must leave the building material
    mid = 0.5 * (site.walls.start + site.walls.end)
    out = mid + 0.01 * site.walls.normal
    inn = mid - 0.01 * site.walls.normal
    import shapely

    blocked = site.blocked()
    assert not shapely.contains_xy(blocked, out[:, 0], out[:, 1]).any()
    assert shapely.contains_xy(blocked, inn[:, 0], inn[:, 1]).all()
    assert len(set(site.walls.ring.tolist())) == 13  # 12 exteriors (terrace A+B: one) + 1 courtyard


def test_touching_buildings_share_no_wall(tmp_path):
    site = load_site(
        write(tmp_path, fc(feat(lonlat_box(0, 0, 1, 1)), feat(lonlat_box(1, 0, 2, 1))))
    )
    assert len(site.walls) == 4


def test_heights_and_default(tmp_path):
    p = write(
        tmp_path, fc(feat(lonlat_box(0, 0, 1, 1), height_m=21.5), feat(lonlat_box(3, 0, 4, 1)))
    )
    site = load_site(p)
    assert sorted(site.building_heights_m.tolist()) == [DEFAULT_HEIGHT_M, 21.5]
    assert any("no height" in n for n in site.notes)


def test_utm_zone_and_explicit_crs(tmp_path):
    assert utm_crs_for(7.1, 50.7) == "EPSG:32632"
    assert utm_crs_for(-122.3, 37.8) == "EPSG:32610"
    assert utm_crs_for(151.2, -33.9) == "EPSG:32756"
    site = load_site(write(tmp_path, fc(feat(lonlat_box(0, 0, 1, 1)))), crs="EPSG:25832")
    assert site.crs == "EPSG:25832"
    back = site.to_lonlat(site.from_lonlat(np.array([[LON, LAT]])))
    assert np.allclose(back, [[LON, LAT]], atol=1e-9)


def test_invalid_polygon_is_repaired_and_reported(tmp_path):
    bowtie = {
        "type": "Polygon",
        "coordinates": [
            [[LON, LAT], [LON + D, LAT + D], [LON + D, LAT], [LON, LAT + D], [LON, LAT]]
        ],
    }
    data = fc({"type": "Feature", "properties": {"name": "bowtie"}, "geometry": bowtie})
    site = load_site(write(tmp_path, data))
    assert any("invalid polygon" in n and "repaired" in n for n in site.notes)
    assert len(site.buildings) == 2


@pytest.mark.parametrize(
    ("content", "error", "words"),
    [
        ("{not json", SiteFileError, "not valid JSON"),
        (json.dumps({"type": "Feature"}), SiteFileError, "not a GeoJSON FeatureCollection"),
        (json.dumps([1, 2]), SiteFileError, "FeatureCollection"),
        (json.dumps(fc()), SiteGeometryError, "no building"),
        (json.dumps(fc(feat(box(0, 0, 1, 1), kind="house"))), SiteFileError, "kind 'house'"),
        (json.dumps(fc(feat(box(365000, 5620000, 365010, 5620010)))), CRSError, "WGS84"),
        (
            json.dumps(
                fc(
                    {
                        "type": "Feature",
                        "properties": {},
                        "geometry": {"type": "Polygon", "coordinates": "x"},
                    }
                )
            ),
            SiteFileError,
            "malformed",
        ),
        (
            json.dumps(fc(feat(box(LON, LAT, LON, LAT + D)))),
            SiteGeometryError,
            "degenerate",
        ),
    ],
)
def test_bad_geojson_gives_clear_errors(tmp_path, content, error, words):
    with pytest.raises(error, match=words):
        load_site(write(tmp_path, content))


def test_missing_file_and_unknown_format(tmp_path):
    with pytest.raises(SiteNotFoundError, match="does not exist"):
        load_site(tmp_path / "nope.geojson")
    p = tmp_path / "site.shp"
    p.write_text("x")
    with pytest.raises(SiteFileError, match="Cannot tell the format"):
        load_site(p)


def test_unknown_or_non_metric_crs(tmp_path):
    p = write(tmp_path, fc(feat(lonlat_box(0, 0, 1, 1))))
    with pytest.raises(CRSError, match="Unknown CRS"):
        load_site(p, crs="EPSG:999999")
    with pytest.raises(CRSError, match="not a projected CRS"):
        load_site(p, crs="EPSG:4326")


def test_bbox_errors(tmp_path):
    p = write(tmp_path, fc(feat(lonlat_box(0, 0, 1, 1))))
    with pytest.raises(SiteFileError, match="min < max"):
        load_site(p, bbox=(8, 50, 7, 51))
    with pytest.raises(SiteGeometryError, match="No building lies inside the boundary"):
        load_site(p, bbox=(8.0, 50.0, 8.01, 50.01))


def test_boundary_file_and_two_boundaries(tmp_path):
    b = write(tmp_path, fc(feat(lonlat_box(-2, -2, 3, 3))), "b.geojson")
    site = load_site(write(tmp_path, fc(feat(lonlat_box(0, 0, 1, 1)))), boundary=b)
    assert site.boundary.area > 0
    two = fc(
        feat(lonlat_box(0, 0, 1, 1)),
        feat(lonlat_box(-2, -2, 3, 3), kind="boundary"),
        feat(lonlat_box(-3, -3, 3, 3), kind="boundary"),
    )
    with pytest.raises(SiteGeometryError, match="boundary features"):
        load_site(write(tmp_path, two))


def test_site_from_geojson_text():
    site = site_from_geojson(json.dumps(fc(feat(lonlat_box(0, 0, 1, 1)))))
    assert len(site.walls) == 4
    with pytest.raises(PlannerError):
        site_from_geojson(b"\xff\xfe")


# --- real OpenStreetMap extracts ---------------------------------------------------------------


def test_osm_kirchberg_xml():
    p = data_path("osm", "osmnx_kirchberg_iller_planet_10.068_48.135_10.071_48.137.osm")
    site = load_site(p)
    assert site.crs == "EPSG:32632"
    assert len(site.buildings) >= 30
    assert site.walls.length.sum() > 500


def test_osm_bz2_with_bbox_helsinki():
    p = data_path("osm", "helsinki_centre_complete.osm.bz2")
    site = load_site(p, bbox=(24.9420, 60.1686, 24.9470, 60.1714))
    assert site.crs == "EPSG:32635"
    assert len(site.buildings) > 10
    assert site.walls.target.sum() > 50
    # inner rings (courtyards) are walls too
    assert len(set(site.walls.ring.tolist())) > len(site.buildings) // 2


def test_osm_bbox_that_misses_the_data():
    p = data_path("osm", "osmnx_west_oakland.osm.bz2")
    with pytest.raises(SiteGeometryError, match="does not meet any building"):
        load_site(p, bbox=(7.0, 50.0, 7.1, 50.1))


def test_osm_gz_and_corrupt_file(tmp_path):
    import bz2
    import gzip

    src = data_path("osm", "osmnx_west_oakland.osm.bz2")
    gz = tmp_path / "oakland.osm.gz"
    gz.write_bytes(gzip.compress(bz2.decompress(src.read_bytes())))
    site = load_site(gz)
    assert len(site.buildings) >= 20
    bad = tmp_path / "bad.osm.bz2"
    bad.write_bytes(b"this is not bzip2")
    with pytest.raises(SiteFileError, match="Cannot read the OpenStreetMap file"):
        load_site(bad)
