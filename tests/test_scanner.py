"""Simulated panoramic scans: scanner model, ray casting, incidence convention, files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from planner.cli.main import main
from planner.errors import ParameterError
from planner.params import PlanParameters
from planner.rehearsal.clouds import apply_transform
from planner.rehearsal.mesh3d import KIND_GROUND, KIND_WALL, extrude_site
from planner.rehearsal.registration import load_scan_dir, pose_difference
from planner.rehearsal.scanner import ScannerModel, simulate_scans, write_simulation
from planner.site.model import load_site

ROOT = Path(__file__).resolve().parents[1]
CAMPUS_PLAN = ROOT / "tests" / "data" / "campus_plan.json"


@pytest.fixture(scope="module")
def campus_mesh(samples: Path):  # type: ignore[no-untyped-def]
    return extrude_site(load_site(samples / "campus.geojson"))


def test_scanner_model_grid_and_validation() -> None:
    s = ScannerModel(angular_step_deg=1.0, elevation_min_deg=-60, elevation_max_deg=90)
    az, el = s.angles_deg()
    assert len(az) == 360 and len(el) == 150 and s.n_rays == 54_000
    assert el[0] == -60 and el[-1] < 90  # no repeated zenith ray
    d = s.ray_directions()
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    p = ScannerModel.from_parameters(PlanParameters(max_range_m=40, max_incidence_deg=60))
    assert (p.max_range_m, p.max_incidence_deg) == (40.0, 60.0)
    for bad in (
        {"angular_step_deg": 0},
        {"elevation_min_deg": 10, "elevation_max_deg": 5},
        {"max_incidence_deg": 95},
        {"range_noise_mm": -1},
        {"instrument_height_m": 0},
        {"min_range_m": 60},
    ):
        with pytest.raises(ParameterError):
            ScannerModel(**bad)


def test_points_lie_on_the_scene_within_range_and_incidence(campus_mesh) -> None:  # type: ignore[no-untyped-def]
    import open3d as o3d

    scanner = ScannerModel(angular_step_deg=1.0, range_noise_mm=0.0)
    xy = np.array([[365_230.0, 5_621_020.0]])
    sim = simulate_scans(campus_mesh, xy, scanner=scanner)
    scan = sim.scans[0]
    assert len(scan.points) > 10_000
    rng = np.linalg.norm(scan.points, axis=1)
    assert rng.min() >= scanner.min_range_m - 1e-6 and rng.max() <= scanner.max_range_m + 1e-6
    world = apply_transform(scan.true_pose, scan.points)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(campus_mesh.vertices.astype(np.float32)),
        o3d.core.Tensor(campus_mesh.faces.astype(np.uint32)),
    )
    d = scene.compute_distance(o3d.core.Tensor(world.astype(np.float32))).numpy()
    assert np.percentile(d, 99.9) < 2e-3  # on the surfaces (float32 ray casting)
    # The scanner stands at its instrument height above the standpoint.
    np.testing.assert_allclose(
        scan.true_pose[:3, 3] + campus_mesh.origin, [365_230.0, 5_621_020.0, 1.5], atol=1e-9
    )
    walls = scan.face_kind == KIND_WALL
    ground = scan.face_kind == KIND_GROUND
    assert walls.any() and ground.any()
    assert scan.incidence_deg[walls].max() <= 70.0 + 1e-3
    assert scan.incidence_deg[ground].max() <= 85.0 + 1e-3


def test_incidence_is_measured_from_the_normal(campus_mesh) -> None:  # type: ignore[no-untyped-def]
    """Planner convention: <= max_incidence_deg from the wall normal (0 = head-on).

    In front of the 90 m north facade, the wall returns must reach out to ~70 deg off the
    normal (they would stop near 20 deg under the other reading) and never beyond it.
    """
    xy = np.array([[365_220.0, 5_621_030.0]])  # 10 m south of the north wing's facade (y = 40)
    for limit in (70.0, 45.0):
        scanner = ScannerModel(angular_step_deg=0.5, range_noise_mm=0.0, max_incidence_deg=limit)
        scan = simulate_scans(campus_mesh, xy, scanner=scanner).scans[0]
        world = apply_transform(scan.true_pose, scan.points) + campus_mesh.origin
        on_facade = (scan.face_kind == KIND_WALL) & (np.abs(world[:, 1] - 5_621_040.0) < 0.05)
        inc = scan.incidence_deg[on_facade]
        assert inc.max() <= limit + 1e-3
        assert inc.max() > limit - 2.0
        # Geometry: the horizontal reach along the facade at scanner height is d tan(limit).
        near_height = on_facade & (np.abs(world[:, 2] - 1.5) < 0.3)
        reach = np.abs(world[near_height, 0] - 365_220.0).max()
        assert reach == pytest.approx(10.0 * math.tan(math.radians(limit)), abs=0.5)


def test_initial_pose_errors_have_the_requested_size(campus_mesh) -> None:  # type: ignore[no-untyped-def]
    xy = np.array([[365_210.0, 5_621_010.0], [365_240.0, 5_621_020.0], [365_250.0, 5_621_005.0]])
    sim = simulate_scans(
        campus_mesh,
        xy,
        scanner=ScannerModel(angular_step_deg=2.0),
        translation_error_m=0.3,
        rotation_error_deg=2.0,
        seed=7,
    )
    for s in sim.scans:
        dt, da = pose_difference(s.true_pose, s.initial_pose)
        assert dt == pytest.approx(0.3, abs=1e-9) and da == pytest.approx(2.0, abs=1e-9)
        assert s.true_pose[2, 3] == s.initial_pose[2, 3]  # levelled: no height error
    again = simulate_scans(campus_mesh, xy, scanner=ScannerModel(angular_step_deg=2.0), seed=7)
    for a, b in zip(sim.scans, again.scans, strict=True):
        np.testing.assert_array_equal(a.points, b.points)
    with pytest.raises(ParameterError):
        simulate_scans(campus_mesh, np.zeros((2, 3)))
    with pytest.raises(ParameterError):
        simulate_scans(campus_mesh, xy[:2], station_ids=[1, 1])


def test_written_scans_read_back(tmp_path: Path, campus_mesh) -> None:  # type: ignore[no-untyped-def]
    xy = np.array([[365_210.0, 5_621_010.0], [365_240.0, 5_621_020.0]])
    sim = simulate_scans(
        campus_mesh, xy, station_ids=[4, 9], scanner=ScannerModel(angular_step_deg=2.0)
    )
    write_simulation(sim, tmp_path, mesh=campus_mesh)
    doc = json.loads((tmp_path / "poses.json").read_text())
    assert doc["format"] == "scanplan.scans/1" and doc["crs"] == "EPSG:32632"
    assert [s["file"] for s in doc["stations"]] == ["station_004.ply", "station_009.ply"]
    assert (tmp_path / "scene.glb").is_file() and (tmp_path / "scene.ply").is_file()
    back = load_scan_dir(tmp_path)
    assert back.station_ids.tolist() == [4, 9]
    for s, c in zip(sim.scans, back.clouds, strict=True):
        np.testing.assert_allclose(c, s.points, atol=1e-5)  # float32 in the station frame
    np.testing.assert_allclose(back.true_poses[1], sim.scans[1].true_pose, atol=1e-9)
    np.testing.assert_allclose(back.origin, campus_mesh.origin)


def test_cli_simulate(tmp_path: Path, samples: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "scans"
    code = main(
        [
            "simulate",
            str(CAMPUS_PLAN),
            str(samples / "campus.geojson"),
            "--out",
            str(out),
            "--angular-step-deg",
            "2",
            "--pose-error-m",
            "0.5",
        ]
    )
    assert code == 0
    n = len(json.loads(CAMPUS_PLAN.read_text())["standpoints"])
    assert f"{n} stations simulated" in capsys.readouterr().out
    doc = json.loads((out / "poses.json").read_text())
    assert len(doc["stations"]) == n and doc["pose_error"]["translation_m"] == 0.5
    assert doc["scanner"]["max_incidence_deg"] == 70.0  # from the plan's parameters
