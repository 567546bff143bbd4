"""Cloud-to-cloud / cloud-to-mesh distances, statistics, histogram, colours, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import data_path

from planner.cli.main import main
from planner.errors import ParameterError, SiteFileError
from planner.rehearsal.cloud_io import write_cloud
from planner.rehearsal.clouds import PointCloud, apply_transform
from planner.rehearsal.compare import (
    cloud_to_cloud,
    cloud_to_mesh,
    colour_by_distance,
    colour_by_station,
    compare,
    distance_stats,
    histogram_png,
    load_reference,
)
from planner.rehearsal.mesh3d import (
    KIND_GROUND,
    SceneMesh,
    concatenate_meshes,
    export_mesh,
    extrude_site,
)
from planner.rehearsal.scanner import ScannerModel, simulate_scans
from planner.site.model import load_site

ROOT = Path(__file__).resolve().parents[1]


def _box() -> SceneMesh:
    """Closed unit cube [0, 1]^3 at origin (10, 20, 0)."""
    import trimesh

    cube = trimesh.creation.box(extents=(1, 1, 1))
    v = np.asarray(cube.vertices) + 0.5
    return SceneMesh(
        v,
        np.asarray(cube.faces),
        np.full(len(cube.faces), 5),
        np.zeros(len(cube.faces)),
        ("cube",),
        np.array([10.0, 20.0, 0.0]),
        None,
    )


def test_cloud_to_cloud_matches_brute_force() -> None:
    rng = np.random.default_rng(0)
    ref = rng.uniform(0, 10, (400, 3)) + [119_300, 485_100, 0]
    pts = rng.uniform(0, 10, (300, 3)) + [119_300, 485_100, 0]
    brute = np.sqrt(((pts[:, None, :] - ref[None]) ** 2).sum(-1)).min(axis=1)
    np.testing.assert_allclose(cloud_to_cloud(pts, ref), brute, rtol=1e-9)
    capped = cloud_to_cloud(pts, ref, max_distance_m=0.5)
    assert np.all(np.isinf(capped[brute > 0.5])) and np.all(np.isfinite(capped[brute < 0.49]))


def test_cloud_to_mesh_exact_distances() -> None:
    box = _box()
    pts = np.array([[10.5, 20.5, 1.25], [12.0, 20.5, 0.5], [10.5, 20.5, 0.5], [9.0, 19.0, 0.0]])
    d, face = cloud_to_mesh(pts, box)
    np.testing.assert_allclose(d, [0.25, 1.0, 0.5, np.sqrt(2.0)], atol=1e-5)
    assert np.all(face >= 0)
    d, face = cloud_to_mesh(pts, box, max_distance_m=0.6)
    assert np.isinf(d[1]) and face[1] == -1


def test_statistics_and_colours() -> None:
    d = np.array([0.001, 0.004, 0.015, 0.03, np.inf])
    s = distance_stats(d, thresholds_m=(0.005, 0.02))
    assert s.n == 4 and s.fraction_within == (0.5, 0.75)
    assert s.median_m == pytest.approx(0.0095) and s.max_m == pytest.approx(0.03)
    assert distance_stats(np.array([np.inf])).n == 0
    rgb = colour_by_distance(np.array([0.0, 0.5, 1.0, 5.0, np.nan]), vmax_m=1.0)
    assert rgb.shape == (5, 3) and rgb.dtype == np.uint8
    np.testing.assert_array_equal(rgb[2], rgb[3])  # clipped at vmax
    np.testing.assert_array_equal(rgb[4], [128, 128, 128])
    with pytest.raises(ParameterError):
        colour_by_distance(d, colormap="no-such-map")
    st = colour_by_station(np.array([0, 1, 0, 11]))
    np.testing.assert_array_equal(st[0], st[2])
    assert not np.array_equal(st[0], st[1])


def test_simulated_scan_of_citygml_house_lies_on_the_model() -> None:
    """Cloud-to-mesh against a CityGML LoD2 model: a scan of the model itself is within the
    range noise of it (walls and roof), in the model's CRS."""
    from planner.rehearsal.citygml import load_city_model

    house = load_city_model(data_path("citygml", "FZK-House-LoD2-KIT-IAI-KHH-V2.gml"))
    ground = SceneMesh(
        np.array([[-40, -40, -0.2], [40, -40, -0.2], [40, 40, -0.2], [-40, 40, -0.2]], float),
        np.array([[0, 1, 2], [0, 2, 3]]),
        np.full(2, KIND_GROUND),
        np.full(2, -1),
        (),
        house.origin,
        house.crs,
    )
    scene = concatenate_meshes([house, ground])
    lo, hi = house.bounds_crs()
    station = np.array([[lo[0] - 8.0, 0.5 * (lo[1] + hi[1]) - 6.0]])
    sim = simulate_scans(
        scene,
        station,
        ground_z_m=-0.2,
        scanner=ScannerModel(angular_step_deg=0.5, range_noise_mm=2.0),
    )
    s = sim.scans[0]
    cloud = PointCloud(apply_transform(s.true_pose, s.points) + sim.origin, crs=sim.crs)
    on_house = s.face_part >= 0
    res = compare(cloud.subset(on_house), house)
    assert res.stats.n > 1000
    assert res.stats.median_m < 0.003 and res.stats.fraction_within[2] > 0.99  # <= 2 cm
    # The same cloud in another CRS is reprojected before comparing.
    import pyproj

    tr = pyproj.Transformer.from_crs("EPSG:25832", "EPSG:32632", always_xy=True)
    x, y = tr.transform(cloud.xyz[on_house, 0], cloud.xyz[on_house, 1])
    moved = PointCloud(np.column_stack([x, y, cloud.xyz[on_house, 2]]), crs="EPSG:32632")
    assert compare(moved, house).stats.median_m < 0.005


def test_load_reference_dispatch(tmp_path: Path, samples: Path) -> None:
    site_mesh = load_reference(samples / "campus.geojson")
    assert isinstance(site_mesh, SceneMesh) and site_mesh.crs == "EPSG:32632"
    gml = load_reference(data_path("citygml", "FZK-House-LoD2-KIT-IAI-KHH-V2.gml"))
    assert isinstance(gml, SceneMesh) and gml.crs == "EPSG:25832"
    cj = load_reference(data_path("citygml", "cityjson", "rotterdam_subset.json"), crs="EPSG:28992")
    assert isinstance(cj, SceneMesh) and cj.crs == "EPSG:28992"
    mesh_ply = export_mesh(extrude_site(load_site(samples / "square.geojson")), tmp_path / "m.ply")
    assert isinstance(load_reference(mesh_ply), SceneMesh)
    cloud_ply = write_cloud(tmp_path / "c.ply", PointCloud(np.zeros((5, 3))))
    assert isinstance(load_reference(cloud_ply), PointCloud)
    (tmp_path / "what.dat").write_text("?")
    with pytest.raises(SiteFileError, match="Cannot tell"):
        load_reference(tmp_path / "what.dat")


def test_histogram_png(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    pts = rng.uniform(0, 1, (5000, 3))
    ref = pts + rng.normal(0, 0.005, pts.shape)
    res = compare(pts, ref)
    path = histogram_png(res, tmp_path / "h.png", xy=pts[:, :2], title="test")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ParameterError):
        histogram_png(res, tmp_path / "x.png", xy=pts[:10, :2])


def test_cli_compare(tmp_path: Path, samples: Path, capsys: pytest.CaptureFixture[str]) -> None:
    site = load_site(samples / "square.geojson")
    mesh = extrude_site(site)
    sim = simulate_scans(
        mesh, np.array([[365_985.0, 5_621_985.0]]), scanner=ScannerModel(angular_step_deg=1.0)
    )
    cloud = sim.world_cloud()
    path = write_cloud(tmp_path / "scan.ply", cloud)
    png, report = tmp_path / "h.png", tmp_path / "r.json"
    code = main(
        [
            "compare",
            str(path),
            str(samples / "square.geojson"),
            "--histogram",
            str(png),
            "--report",
            str(report),
            "--coloured",
            str(tmp_path / "col.ply"),
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "| all |" in out and "| wall |" in out
    doc = json.loads(report.read_text())
    assert doc["stats"]["median_m"] < 0.003 and doc["points"] == len(cloud)
    assert png.is_file() and (tmp_path / "col.ply").is_file()
    # Cloud to cloud: the scan against itself.
    assert main(["compare", str(path), str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["stats"]["max_m"] == 0.0
