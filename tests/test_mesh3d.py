"""Extrusion of sites to 3D meshes and mesh files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely

from planner.errors import ParameterError
from planner.rehearsal.mesh3d import (
    KIND_GROUND,
    KIND_OBSTACLE,
    KIND_ROOF,
    KIND_WALL,
    export_mesh,
    extrude_site,
    load_mesh,
)
from planner.site.model import load_site


@pytest.fixture(scope="module")
def campus(samples: Path):  # type: ignore[no-untyped-def]
    return load_site(samples / "campus.geojson")


def _perimeter(poly: shapely.Polygon) -> float:
    return poly.exterior.length + sum(r.length for r in poly.interiors)


def test_areas_match_the_footprints_and_heights(campus) -> None:  # type: ignore[no-untyped-def]
    mesh = extrude_site(campus)
    areas = mesh.area_by_kind()
    walls = sum(_perimeter(b) * h for b, h in zip(campus.buildings, campus.building_heights_m))
    roofs = sum(b.area for b in campus.buildings)
    obstacles = sum(
        _perimeter(o) * h + o.area for o, h in zip(campus.obstacles, campus.obstacle_heights_m)
    )
    assert areas["wall"] == pytest.approx(walls, rel=1e-9)
    assert areas["roof"] == pytest.approx(roofs, rel=1e-9)
    assert areas["obstacle"] == pytest.approx(obstacles, rel=1e-9)
    assert mesh.crs == campus.crs
    # Roofs at the building heights, ground at 0, nothing below.
    roof_z = mesh.vertices[mesh.faces[mesh.face_kind == KIND_ROOF]][..., 2]
    assert set(np.round(np.unique(roof_z), 6)) <= set(campus.building_heights_m.tolist())
    assert mesh.vertices[:, 2].min() == 0.0


def test_ground_reaches_the_margin_and_walls_face_outwards(campus) -> None:  # type: ignore[no-untyped-def]
    mesh = extrude_site(campus, ground_margin_m=50.0)
    g = mesh.vertices_crs[np.unique(mesh.faces[mesh.face_kind == KIND_GROUND])]
    minx, miny, maxx, maxy = campus.boundary.bounds
    assert g[:, 0].min() <= minx - 50 and g[:, 0].max() >= maxx + 50
    assert g[:, 1].min() <= miny - 50 and g[:, 1].max() >= maxy + 50
    walls = mesh.face_kind == KIND_WALL
    tri = mesh.vertices_crs[mesh.faces[walls]]
    centre = tri.mean(axis=1)
    n = mesh.face_normals[walls]
    assert np.abs(n[:, 2]).max() < 1e-9  # vertical
    outside = shapely.points(centre[:, :2] + 0.05 * n[:, :2])
    inside = shapely.points(centre[:, :2] - 0.05 * n[:, :2])
    own = campus.buildings[mesh.face_part[walls]]  # each wall's own footprint
    assert not shapely.within(outside, own).any()
    assert shapely.within(inside, own).all()


def test_local_origin_avoids_float32_loss(campus) -> None:  # type: ignore[no-untyped-def]
    mesh = extrude_site(campus)
    assert np.abs(mesh.vertices).max() < 500  # local coordinates, not 5.6e6
    lo, hi = mesh.bounds_crs()
    assert 365_000 < lo[0] < hi[0] < 365_500 and 5_620_800 < lo[1] < hi[1] < 5_621_300
    moved = extrude_site(campus, origin=(365_000.0, 5_621_000.0))
    np.testing.assert_allclose(moved.bounds_crs(), mesh.bounds_crs())
    with pytest.raises(ParameterError):
        extrude_site(campus, ground_margin_m=-1.0)
    with pytest.raises(ParameterError):
        extrude_site(campus, origin=(1.0,))


@pytest.mark.parametrize("suffix", [".ply", ".glb"])
def test_mesh_files_round_trip(tmp_path: Path, campus, suffix: str) -> None:  # type: ignore[no-untyped-def]
    mesh = extrude_site(campus)
    back = load_mesh(export_mesh(mesh, tmp_path / f"scene{suffix}"))
    assert back.crs == mesh.crs
    np.testing.assert_allclose(back.bounds_crs(), mesh.bounds_crs(), atol=1e-4)
    for kind in (KIND_WALL, KIND_ROOF, KIND_GROUND, KIND_OBSTACLE):
        assert back.area_by_kind() == pytest.approx(mesh.area_by_kind(), rel=1e-5)
        assert np.sum(back.face_kind == kind) == np.sum(mesh.face_kind == kind)


def test_glb_is_y_up(tmp_path: Path, campus) -> None:  # type: ignore[no-untyped-def]
    import trimesh

    mesh = extrude_site(campus)
    path = export_mesh(mesh, tmp_path / "scene.glb")
    raw = trimesh.load(str(path), force="mesh")
    # Heights (planner z) are the file's y axis: 0 .. 18 m.
    assert raw.vertices[:, 1].min() == pytest.approx(0.0, abs=1e-4)
    assert raw.vertices[:, 1].max() == pytest.approx(18.0, abs=1e-4)


def test_reprojection(campus) -> None:  # type: ignore[no-untyped-def]
    mesh = extrude_site(campus)
    other = mesh.to_crs("EPSG:25832")
    assert other.crs == "EPSG:25832"
    # ETRS89 and WGS84 UTM 32 agree to well under a metre here; heights are unchanged.
    np.testing.assert_allclose(other.bounds_crs(), mesh.bounds_crs(), atol=1.0)
    assert other.area_by_kind()["wall"] == pytest.approx(mesh.area_by_kind()["wall"], rel=1e-3)
