"""CityGML / CityJSON import to triangle meshes with CRS."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import data_path

from planner.errors import CRSError, SiteFileError
from planner.rehearsal.citygml import load_city_model, parse_crs, triangulate_polygon
from planner.rehearsal.mesh3d import KIND_GROUND, KIND_ROOF, KIND_WALL


def _volume(mesh) -> float:  # type: ignore[no-untyped-def]
    tri = mesh.vertices[mesh.faces]
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)


def test_fzk_house() -> None:
    m = load_city_model(data_path("citygml", "FZK-House-LoD2-KIT-IAI-KHH-V2.gml"))
    assert m.crs == "EPSG:25832" and len(m.part_names) == 1
    lo, hi = m.bounds_crs()
    np.testing.assert_allclose(lo, [458_877.0, 5_438_353.0, -0.2], atol=1e-6)
    np.testing.assert_allclose(hi, [458_889.0, 5_438_363.0, 6.3177], atol=1e-4)
    areas = m.area_by_kind()
    assert areas["ground"] == pytest.approx(12.0 * 10.0, rel=1e-9)
    assert areas["roof"] > areas["ground"]  # a gable roof is larger than its footprint
    # Closed and wound outwards: positive volume between the eaves box and the ridge box.
    assert 120 * (3.43 + 0.2) < _volume(m) < 120 * (6.32 + 0.2)


def test_nrw_tile() -> None:
    m = load_city_model(data_path("citygml", "nrw_LoD2_32_364_5650_1_NW.gml"))
    assert (m.crs, m.vertical_crs) == ("EPSG:25832", "EPSG:7837")
    assert len(m.part_names) == 173 + 129  # buildings and building parts
    lo, hi = m.bounds_crs()
    assert lo[0] > 363_990 and hi[0] < 365_010 and lo[1] > 5_649_980 and hi[1] < 5_651_010
    assert lo[2] == pytest.approx(51.7, abs=0.1) and hi[2] == pytest.approx(95.1, abs=0.1)
    counts = np.bincount(m.face_kind, minlength=6)
    assert counts[KIND_WALL] > 0 and counts[KIND_ROOF] > 0 and counts[KIND_GROUND] > 0
    # Roofs cover about the ground surfaces' area (LoD2: roof area >= footprint).
    a = m.area_by_kind()
    assert a["roof"] >= 0.99 * a["ground"]


def test_cityjson() -> None:
    path = data_path("citygml", "cityjson", "rotterdam_subset.json")
    m = load_city_model(path, crs="EPSG:28992")
    assert m.crs == "EPSG:28992" and len(m.part_names) == 16
    lo, hi = m.bounds_crs()
    assert 90_450 < lo[0] < hi[0] < 91_010 and 435_610 < lo[1] < hi[1] < 436_050
    assert load_city_model(path).crs is None  # the file has no referenceSystem
    dh = load_city_model(data_path("citygml", "cityjson", "denhaag_DH_01_subs.city.json"))
    assert len(dh.part_names) == 12 and dh.area_by_kind()["wall"] > 0
    with pytest.raises(SiteFileError, match="LoD"):
        load_city_model(path, lod=3)


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("EPSG:25833", ("EPSG:25833", None)),
        ("urn:ogc:def:crs:EPSG::25832", ("EPSG:25832", None)),
        ("urn:ogc:def:crs,crs:EPSG::25832,crs:EPSG::7837", ("EPSG:25832", "EPSG:7837")),
        ("urn:adv:crs:ETRS89_UTM32*DE_DHHN2016_NH*GCG2016", ("EPSG:25832", "EPSG:7837")),
        ("urn:adv:crs:ETRS89_UTM32", ("EPSG:25832", None)),
        ("https://www.opengis.net/def/crs/EPSG/0/7415", ("EPSG:28992", "EPSG:5709")),
        (None, (None, None)),
    ],
)
def test_parse_crs(name: str | None, expected: tuple[str | None, str | None]) -> None:
    assert parse_crs(name) == expected


def test_parse_crs_rejects_unknown_names() -> None:
    for bad in ("urn:adv:crs:NOWHERE", "local grid"):
        with pytest.raises(CRSError):
            parse_crs(bad)


def test_triangulate_polygon_with_hole_in_3d() -> None:
    # A vertical 4 x 3 m wall with a 1 x 1 m window, in the plane x = 5.
    outer = np.array([[5, 0, 0], [5, 4, 0], [5, 4, 3], [5, 0, 3]], dtype=float)
    hole = np.array([[5, 1, 1], [5, 1, 2], [5, 2, 2], [5, 2, 1]], dtype=float)
    tri = triangulate_polygon([outer, hole])
    pts = np.concatenate([outer, hole])
    t = pts[tri]
    cross = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    assert 0.5 * np.linalg.norm(cross, axis=1).sum() == pytest.approx(12.0 - 1.0)
    assert np.all(cross[:, 0] > 0)  # wound like the exterior ring (normal +x)
    assert len(triangulate_polygon([outer[:2]])) == 0


def test_errors(tmp_path: Path) -> None:
    (tmp_path / "x.gml").write_text("<a><b/></a>")
    with pytest.raises(SiteFileError, match="Building"):
        load_city_model(tmp_path / "x.gml", crs="EPSG:25832")
    (tmp_path / "y.json").write_text('{"type": "FeatureCollection", "features": []}')
    with pytest.raises(SiteFileError, match="CityJSON"):
        load_city_model(tmp_path / "y.json")
