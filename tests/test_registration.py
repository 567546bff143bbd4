"""Registration along overlap edges: ICP, constraint strength, pose graph, real scans."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import data_path

from planner.cli.main import main
from planner.errors import ParameterError
from planner.params import PlanParameters
from planner.rehearsal.clouds import apply_transform, read_cloud
from planner.rehearsal.compare import cloud_to_cloud
from planner.rehearsal.mesh3d import extrude_site
from planner.rehearsal.registration import (
    EDGE_OK,
    EDGE_WEAK,
    STATION_REGISTERED,
    STATION_WEAK,
    RegistrationOptions,
    ScanSet,
    constraint_matrix,
    edges_from_plan,
    horizontal_spread,
    optimise_pose_graph,
    optimise_pose_graph_open3d,
    pose_difference,
    register_pair,
    register_scans,
    registered_cloud,
    rotation_constraint,
    scan_set_from_simulation,
    standpoints_from_plan,
)
from planner.rehearsal.scanner import ScannerModel, simulate_scans, yaw_pose
from planner.site.model import load_site

ROOT = Path(__file__).resolve().parents[1]
#: `python -m planner plan sample_sites/campus.geojson` (7 standpoints, connected, 10 edges);
#: shipped because planning the connected network takes minutes.
CAMPUS_PLAN = ROOT / "tests" / "data" / "campus_plan.json"
STEP = 0.5  # degrees: coarse enough for fast tests (the benchmark uses 0.2)


def _simulate(site_path: Path, plan: dict, step: float = STEP):  # type: ignore[no-untyped-def]
    site = load_site(site_path)
    ids, xy = standpoints_from_plan(plan)
    sim = simulate_scans(
        extrude_site(site), xy, station_ids=ids, scanner=ScannerModel(angular_step_deg=step)
    )
    return site, sim


@pytest.fixture(scope="module")
def campus(samples: Path):  # type: ignore[no-untyped-def]
    plan = json.loads(CAMPUS_PLAN.read_text())
    site, sim = _simulate(samples / "campus.geojson", plan)
    return plan, site, sim


@pytest.fixture(scope="module")
def square_plans(samples: Path):  # type: ignore[no-untyped-def]
    from planner.pipeline import make_plan

    site = load_site(samples / "square.geojson")
    plain = make_plan(site, PlanParameters(connectivity=False), time_limit_s=30).plan
    linked = make_plan(site, PlanParameters(min_overlap_m=15.0), time_limit_s=30).plan
    return site, plain, linked


def test_campus_plan_registers_every_station_to_1_cm(campus) -> None:  # type: ignore[no-untyped-def]
    """The paper's point: a connected plan registers from 0.3 m / 2 deg odometry errors."""
    plan, _, sim = campus
    edges, overlap = edges_from_plan(plan)
    scans = scan_set_from_simulation(sim)
    res = register_scans(scans, edges, overlap_m=overlap, anchor_pose="true")
    st = res.stations
    assert res.registrable and st.registered.all()
    np.testing.assert_allclose(st.initial_error_m, 0.3, atol=1e-9)
    np.testing.assert_allclose(st.initial_error_deg, 2.0, atol=1e-9)
    assert st.error_m.max() < 0.01 and st.error_deg.max() < 0.1
    e = res.edges
    assert set(e.status) <= {EDGE_OK, EDGE_WEAK}
    assert np.all(e.inlier_rmse_m < 0.006)  # paper: 3-6 mm residuals
    # Every planned edge shares walls facing several ways: the horizontal slide is fixed.
    assert np.all(e.horizontal_eigenvalues[:, 0] > 0.1)
    assert np.all(e.graph_residual_m < 0.005)
    cloud = registered_cloud(scans, res)
    assert len(cloud) == sum(len(c) for c in scans.clouds)
    assert cloud.crs == "EPSG:32632" and cloud.xyz[:, 0].min() > 365_000


def test_square_without_connectivity_is_not_registrable(square_plans, samples: Path) -> None:  # type: ignore[no-untyped-def]
    _, plain, _ = square_plans
    assert len(plain["standpoints"]) == 2 and plain["overlap_edges"] == []
    _, sim = _simulate(samples / "square.geojson", plain)
    scans = scan_set_from_simulation(sim)
    res = register_scans(scans, *edges_from_plan(plain)[:1], anchor_pose="true")
    assert not res.registrable
    assert res.stations.registered.sum() == 1
    lost = int(res.unregistered_ids[0])
    assert any(f"[{lost}]" in m and "cannot be registered" in m for m in res.messages)
    cloud = registered_cloud(scans, res)
    assert np.all(cloud.fields["station"] == res.anchor_id)  # not silently merged


def test_one_shared_facade_leaves_the_slide_along_it_free(square_plans, samples: Path) -> None:  # type: ignore[no-untyped-def]
    """The square's 3-standpoint plan: each edge shares a single flat facade (overlap 20 m)."""
    site, _, linked = square_plans
    assert len(linked["standpoints"]) == 3 and len(linked["overlap_edges"]) == 2
    _, sim = _simulate(samples / "square.geojson", linked)
    scans = scan_set_from_simulation(sim)
    edges, overlap = edges_from_plan(linked)
    res = register_scans(scans, edges, overlap_m=overlap, anchor_pose="true")
    e = res.edges
    assert res.connected and not res.registrable  # connected, but ...
    assert all(s == EDGE_WEAK for s in e.status)
    assert np.all(e.horizontal_eigenvalues[:, 0] < 0.01)  # one wall direction only
    # The weak slide is along the shared facade: perpendicular to its (horizontal) normal.
    walls = site.walls
    for j in range(len(e)):
        d = e.weak_horizontal_world[j]
        along = np.abs(walls.direction @ d[:2])
        assert along.max() > 0.99
    assert any("slide along" in m for m in res.messages)
    # ... and the slide is indeed not corrected: errors stay at the odometry's scale, along
    # the facades, while the campus plan gets below 1 cm.
    st = res.stations
    worst = int(np.nanargmax(st.error_m))
    assert st.error_m[worst] > 0.02
    i = worst
    anchor = scans.index_of(res.anchor_id)
    gauge = scans.true_poses[anchor] @ np.linalg.inv(st.pose[anchor])
    err = (gauge @ st.pose[i])[:3, 3] - scans.true_poses[i][:3, 3]
    facing = np.abs(walls.direction @ (err[:2] / np.linalg.norm(err[:2])))
    assert facing.max() > 0.95


def test_global_initialisation_without_poses(campus) -> None:  # type: ignore[no-untyped-def]
    _plan, _, sim = campus
    keep = [3, 4, 5]
    idx = [int(np.flatnonzero(sim.station_ids == k)[0]) for k in keep]
    base = scan_set_from_simulation(sim)
    scans = ScanSet(
        base.station_ids[idx],
        tuple(base.clouds[i] for i in idx),
        np.full((3, 4, 4), np.nan),
        base.true_poses[idx],
        base.origin,
        base.crs,
    )
    edges = np.array([[3, 4], [3, 5], [4, 5]])
    res = register_scans(scans, edges, anchor_pose="true")
    assert set(res.edges.init) <= {"features", "search"}
    assert res.registrable
    assert res.stations.error_m.max() < 0.01 and res.stations.error_deg.max() < 0.1


def _p2pl_median_m(src, tgt, transform) -> float:  # type: ignore[no-untyped-def]
    """Median |point-to-plane| distance of the transformed source to the target, with the
    target's normals from open3d's own k-NN estimate (independent of our ICP), metres."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(tgt))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.5, max_nn=30))
    n = np.asarray(pc.normals)
    p = apply_transform(transform, src)
    d, idx = cKDTree(tgt).query(p, distance_upper_bound=0.3)
    ok = np.isfinite(d)
    return float(np.median(np.abs(np.einsum("ij,ij->i", p[ok] - tgt[idx[ok]], n[idx[ok]]))))


def test_small_gicp_reference_transform() -> None:
    """The pair ships with two published estimates of the same transform (small_gicp's and
    fast_gicp's, both GICP) that differ by 0.23 deg / 19 mm -- more than this test's limits.
    Our ICP converges to the same pose from either start (identity: 0.5 deg / 0.71 m off;
    features), 0.184 deg from small_gicp's and 0.11 deg from fast_gicp's. The reference is
    their consensus (mean rotation and translation), held to the original 2 cm / 0.2 deg,
    as is small_gicp's reference file itself; and our pose must fit the target at least as
    well as either estimate (independent normals). open3d's generalized ICP started at our
    pose does not land closer to the reference (0.13-0.44 deg over the 14 of 16 settings that
    converged, ``bench_rehearsal.py --gicp``), and small_gicp's own tests hold its estimate
    to the file only within 0.05 rad / 5 cm (Python) and 2.5 deg / 0.2 m (C++): the file is
    an estimate, not ground truth."""
    from scipy.spatial.transform import Rotation

    src = read_cloud(data_path("pointclouds", "small_gicp_source.ply"))
    tgt = read_cloud(data_path("pointclouds", "small_gicp_target.ply"))
    refs = [
        np.loadtxt(data_path("pointclouds", "small_gicp_T_target_source.txt")),
        np.loadtxt(data_path("pointclouds", "fast_gicp_relative.txt")),
    ]
    assert pose_difference(*refs)[1] > 0.2  # the estimates disagree by more than the limit
    consensus = np.eye(4)
    consensus[:3, :3] = Rotation.from_matrix(np.stack([r[:3, :3] for r in refs])).mean().as_matrix()
    consensus[:3, 3] = np.mean([r[:3, 3] for r in refs], axis=0)
    worst_ref = max(_p2pl_median_m(src.xyz, tgt.xyz, r) for r in refs)
    for init in ("identity", "features"):
        r = register_pair(src, tgt, init=init)
        dt, da = pose_difference(consensus, r.transform)
        assert dt < 0.02 and da < 0.2, (init, dt, da)
        dt, da = pose_difference(refs[0], r.transform)  # the published file, directly
        assert dt < 0.02 and da < 0.2, (init, dt, da)
        assert _p2pl_median_m(src.xyz, tgt.xyz, r.transform) <= worst_ref
        assert r.fitness > 0.5 and r.inlier_rmse_m < 0.03 and r.status == EDGE_OK


def test_amsterdam_runs_register_and_report_distances() -> None:
    a = read_cloud(data_path("pointclouds", "amsterdam_mls_run1_sidewalk_2386_9702.laz"))
    b = read_cloud(data_path("pointclouds", "amsterdam_mls_run2_sidewalk_2386_9702.laz"))
    r = register_pair(b, a)
    # Per-pair status (same rules as a network edge): both slides and the heading are fixed by
    # the street's facades and kerbs (smallest eigenvalues measured 0.012 / 0.008).
    assert r.status == EDGE_OK
    assert r.translation_eigenvalues[0] > 0.005 and r.rotation_eigenvalues[0] > 0.005
    # Both runs are georeferenced: the correction is small at the tile.
    centre = a.xyz.mean(axis=0)
    moved = apply_transform(r.transform, centre[None])[0] - centre
    assert np.linalg.norm(moved) < 0.15
    assert math.degrees(math.acos(min(1.0, (np.trace(r.transform[:3, :3]) - 1) / 2))) < 0.5
    d = cloud_to_cloud(apply_transform(r.transform, b.xyz), a.xyz, max_distance_m=1.0)
    finite = d[np.isfinite(d)]
    assert len(finite) > 0.6 * len(b)
    assert np.median(finite) < 0.1


def test_constraint_analysis_of_simple_geometry() -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform(-5, 5, (3000, 3))
    one = np.tile([1.0, 0.0, 0.0], (3000, 1))  # a single wall facing x
    w, _, wt, _vt = constraint_matrix(pts, one)
    assert wt == pytest.approx([0, 0, 1], abs=1e-12) and w[:3] == pytest.approx(0, abs=1e-12)
    corner = np.repeat(np.eye(3), 1000, axis=0)  # two walls and the ground, equal shares
    _, _, wt, _ = constraint_matrix(pts, corner)
    assert wt == pytest.approx([1 / 3] * 3)
    h, d = horizontal_spread(one)
    assert h[0] == pytest.approx(0.0) and abs(d[1]) == pytest.approx(1.0)  # slide along y


def _open3d_poses(start, edges, tr, info, *, fixed):  # type: ignore[no-untyped-def]
    return optimise_pose_graph_open3d(start, edges, tr, info, fixed=fixed)[0]


@pytest.mark.parametrize("solve", [optimise_pose_graph, _open3d_poses], ids=["lm", "open3d"])
def test_pose_graph_recovers_a_consistent_network(solve) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(1)
    true = np.stack([yaw_pose(*rng.uniform(-20, 20, 2), 1.5, rng.uniform(0, 6)) for _ in range(5)])
    edges = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [4, 0], [0, 2]])
    tr = np.stack([np.linalg.solve(true[a], true[b]) for a, b in edges])
    info = np.stack([np.diag([1e4, 1e4, 1e4, 1e3, 1e3, 1e3])] * len(edges))
    start = true.copy()
    for i in range(1, 5):
        start[i] = true[i] @ yaw_pose(0.3, -0.2, 0.05, 0.03)
    out = solve(start, edges, tr, info, fixed=0)
    for i in range(5):
        dt, da = pose_difference(true[i], out[i])
        assert dt < 1e-6 and da < 1e-5
    # A direction no edge constrains (zero information in y) does not drift: the constrained
    # residual components vanish and the free one stays at the scale of the start error.
    from planner.rehearsal.registration.se3 import _edge_residual

    info_y = info.copy()
    info_y[:, 4, 4] = 0.0
    out = solve(start[:2], edges[:1], tr[:1], info_y[:1], fixed=0)
    r0 = _edge_residual(start[0], start[1], tr[0])
    r1 = _edge_residual(out[0], out[1], tr[0])
    assert np.abs(r1[[0, 1, 2, 3, 5]]).max() < 1e-6
    assert abs(r1[4]) < abs(r0[4]) + 0.5


def test_open3d_information_is_moved_by_the_adjoint() -> None:
    """open3d linearises inv(T_ab) inv(P_a) P_b (b's frame), ours log(inv(P_a) P_b inv(T_ab))
    (a's frame): the same motion, r_a = Ad(T_ab) r_b, so the costs agree to second order."""
    from planner.rehearsal.registration.posegraph import _adjoint, _open3d_information
    from planner.rehearsal.registration.se3 import _exp, _log

    rng = np.random.default_rng(7)
    t = yaw_pose(12.0, -30.0, 1.0, 1.1) @ _exp(np.r_[0.1, -0.2, 0.05, 0.0, 0.0, 0.0])
    xi = 1e-5 * rng.normal(size=6)  # first order: the second-order term is ~|xi|^2 |t| = 3e-9
    np.testing.assert_allclose(_log(t @ _exp(xi) @ np.linalg.inv(t)), _adjoint(t) @ xi, atol=1e-8)
    assert np.abs(_adjoint(t) @ xi - xi).max() > 1e-5  # the adjoint matters at 30 m
    a = rng.normal(size=(6, 6))
    lam_a = a @ a.T
    lam_b = _open3d_information(t, lam_a)
    r_a = _adjoint(t) @ xi
    assert float(xi @ lam_b @ xi) == pytest.approx(float(r_a @ lam_a @ r_a), rel=1e-12)


def test_open3d_and_lm_reach_the_same_optimum_on_anisotropic_graphs() -> None:
    """Independent re-check: both back ends minimise pose_graph_cost; on a ring with chords,
    anisotropic information and ICP-sized edge noise (1e-5 rad, 10 um) they end at the same
    poses. (They differ at second order in the residual -- open3d linearises the rotation as
    (R - R^T) / 2 -- so with 1e-3 rad noise they are 0.35 mm apart.)"""
    from planner.rehearsal.registration import pose_graph_cost
    from planner.rehearsal.registration.se3 import _exp

    rng = np.random.default_rng(3)
    k = 6
    true = np.stack([yaw_pose(*rng.uniform(-30, 30, 2), 1.5, rng.uniform(0, 6)) for _ in range(k)])
    edges = np.array([[i, (i + 1) % k] for i in range(k)] + [[0, 3], [1, 4]])
    tr = np.stack(
        [np.linalg.solve(true[a], true[b]) @ _exp(1e-5 * rng.normal(size=6)) for a, b in edges]
    )
    info = []
    for _ in edges:
        q = rng.normal(size=(6, 6))
        info.append(q @ np.diag([1e5, 1e5, 1e4, 1e4, 1e3, 1e2]) @ q.T)
    start = np.stack([t @ yaw_pose(0.2, -0.1, 0.0, 0.02) for t in true])
    start[0] = true[0]
    lm = optimise_pose_graph(start, edges, tr, np.stack(info), fixed=0)
    o3d_, kept = optimise_pose_graph_open3d(start, edges, tr, np.stack(info), fixed=0)
    assert kept.all()
    c_lm, c_o3d = (pose_graph_cost(p, edges, tr, np.stack(info)) for p in (lm, o3d_))
    assert c_o3d == pytest.approx(c_lm, rel=1e-4)
    for i in range(k):
        dt, da = pose_difference(lm[i], o3d_[i])
        assert dt < 5e-6 and da < 2e-5
    np.testing.assert_allclose(o3d_[0], start[0], atol=1e-12)  # the fixed node stays


def test_open3d_ridge_stops_drift_in_a_free_direction() -> None:
    """A 3 x 4 grid of stations (random headings, 2 deg / 0.3 m start errors) whose edges all
    leave world y free (walls facing x and the ground only; the measured y is the start's, as
    the degeneracy-aware ICP returns it): without the ridge open3d's LM moves stations
    tens of metres along y (177 m in the benchmark's grid); with it they stay at the start's
    scale."""
    from planner.rehearsal.registration import posegraph
    from planner.rehearsal.registration.se3 import _exp, _information

    rng = np.random.default_rng(0)
    xy = np.array([(25.0 * i, 25.0 * j) for j in range(3) for i in range(4)])
    true = np.stack([yaw_pose(x, y, 1.5, rng.uniform(0, 2 * math.pi)) for x, y in xy])
    start = np.stack([t @ yaw_pose(*rng.normal(0, 0.2, 2), 0.0, math.radians(2.0)) for t in true])
    start[0] = true[0]
    edges = np.array([(a, b) for a in range(12) for b in range(a + 1, 12)
                      if np.linalg.norm(xy[a] - xy[b]) < 36.0])  # fmt: skip
    tr, info = [], []
    for a, b in edges:
        mid = 0.5 * (xy[a] + xy[b])
        pw = np.column_stack([rng.choice([-12.0, 12.0], 3000) + mid[0],
                              rng.uniform(-10, 10, 3000) + mid[1],
                              rng.uniform(0, 5, 3000)])  # fmt: skip
        nw = np.tile([1.0, 0.0, 0.0], (3000, 1))
        ground = rng.uniform(size=3000) < 0.4
        pw[ground, 2] = 0.0
        nw[ground] = [0.0, 0.0, 1.0]
        info.append(_information((pw - true[a][:3, 3]) @ true[a][:3, :3], nw @ true[a][:3, :3],
                                 np.ones(3000)))  # fmt: skip
        noise = np.r_[rng.normal(0, 2e-5, 3), rng.normal(0, 5e-4, 3)]
        pb = true[a] @ np.linalg.solve(true[a], true[b]) @ _exp(noise)
        pb[1, 3] = (true[a] @ np.linalg.solve(start[a], start[b]))[1, 3]  # y: the start's
        tr.append(np.linalg.solve(true[a], pb))
    args = (start, edges, np.stack(tr), np.stack(info))
    ridge = posegraph.OPEN3D_RIDGE
    try:
        posegraph.OPEN3D_RIDGE = 0.0
        drift = optimise_pose_graph_open3d(*args, fixed=0)[0]
    finally:
        posegraph.OPEN3D_RIDGE = ridge
    kept = optimise_pose_graph_open3d(*args, fixed=0)[0]
    assert np.abs(drift[:, 1, 3] - true[:, 1, 3]).max() > 20.0
    # with the ridge: the y of the measured (start) relative poses, composed over up to five
    # edges with 2 deg heading errors at 25 m (measured 1.97 m)
    assert np.abs(kept[:, 1, 3] - true[:, 1, 3]).max() < 3.0
    np.testing.assert_allclose(kept[:, 0, 3], true[:, 0, 3], atol=0.01)  # x is measured


def test_open3d_line_process_prunes_a_wrong_loop_closure() -> None:
    rng = np.random.default_rng(1)
    true = np.stack([yaw_pose(*rng.uniform(-20, 20, 2), 1.5, rng.uniform(0, 6)) for _ in range(5)])
    edges = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [4, 0], [0, 2]])
    tr = np.stack([np.linalg.solve(true[a], true[b]) for a, b in edges])
    tr[5] = tr[5] @ yaw_pose(0.5, 0.0, 0.0, 0.09)  # the chord 0-2 converged 0.5 m / 5 deg off
    info = np.stack([np.diag([1e4, 1e4, 1e4, 1e3, 1e3, 1e3])] * len(edges))
    loops = np.array([False] * 4 + [True, True])
    out, kept = optimise_pose_graph_open3d(true, edges, tr, info, fixed=0, uncertain=loops)
    assert kept.tolist() == [True] * 5 + [False]
    assert max(pose_difference(true[i], out[i])[0] for i in range(5)) < 1e-6
    # Without the line process the chord pulls the ring off.
    out, kept = optimise_pose_graph_open3d(true, edges, tr, info, fixed=0)
    assert kept.all() and max(pose_difference(true[i], out[i])[0] for i in range(5)) > 0.05


def test_bad_edges_are_rejected(campus) -> None:  # type: ignore[no-untyped-def]
    _, _, sim = campus
    scans = scan_set_from_simulation(sim)
    with pytest.raises(ParameterError, match="no scan"):
        register_scans(scans, [[0, 99]])
    with pytest.raises(ParameterError, match="itself"):
        register_scans(scans, [[1, 1]])
    with pytest.raises(ParameterError, match="true pose"):
        register_scans(
            ScanSet(
                scans.station_ids,
                scans.clouds,
                scans.initial_poses,
                np.full_like(scans.true_poses, np.nan),
            ),
            [[0, 2]],
            anchor_pose="true",
        )


def test_cli_register(tmp_path: Path, samples: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "scans"
    assert (
        main(
            [
                "simulate",
                str(CAMPUS_PLAN),
                str(samples / "campus.geojson"),
                "--out",
                str(out),
                "--angular-step-deg",
                "1",
            ]
        )
        == 0
    )
    reg = tmp_path / "registered.ply"
    code = main(["register", str(out), "--plan", str(CAMPUS_PLAN), "--out", str(reg)])
    text = capsys.readouterr().out
    assert code in (0, 1)  # 1 only if a station is reported unregistrable
    assert "| edge |" in text and "| station |" in text
    report = json.loads(reg.with_suffix(".report.json").read_text())
    n_edges = len(json.loads(CAMPUS_PLAN.read_text())["overlap_edges"])
    assert report["format"] == "scanplan.registration/1" and len(report["edges"]) == n_edges
    assert read_cloud(reg).crs == "EPSG:32632"


# --------------------------------------------------------------------------------------------
# Issue 11: honest per-station status
# --------------------------------------------------------------------------------------------

#: The campus planned as a workbench user would after lowering the sliders (min_overlap_m 20,
#: max_range_m 30): 7 standpoints; the only edge between {0, 1, 2} and {3, 4, 5, 6} (2-3) shares
#: 20.8 m of one straight facade, so ICP slides the east group along it.
WEAK_BRIDGE_PLAN = ROOT / "tests" / "data" / "campus_plan_overlap20_range30.json"


def _assert_headline_matches_table(res) -> None:  # type: ignore[no-untyped-def]
    rows = res.station_table()
    assert [r["id"] for r in rows] == res.stations.station_id.tolist()
    bad = {r["id"]: r["status"] for r in rows if r["status"] != STATION_REGISTERED}
    assert res.registrable == (not bad)
    assert res.headline.startswith("registered") == (not bad)
    for status in set(bad.values()):
        ids = sorted(i for i, s in bad.items() if s == status)
        assert f"{status}: station(s) {ids}" in res.headline
    assert all(r["reason"] for r in rows if r["status"] != STATION_REGISTERED)
    assert res.to_json()["stations"][0]["status"] == rows[0]["status"]


def test_weak_bridge_slides_a_station_group_1_m_and_is_flagged(samples: Path) -> None:
    """The issue's 1 m case, reproduced: connected, every edge ok or weak, yet stations 3-6
    end 1.34 m off (seed 0). The status says so -- from the conditioning alone, and from the
    model and the truth as well."""
    plan = json.loads(WEAK_BRIDGE_PLAN.read_text())
    site = load_site(samples / "campus.geojson")
    ids, xy = standpoints_from_plan(plan)
    scanner = ScannerModel.from_parameters(
        PlanParameters.from_json(plan["parameters"]), angular_step_deg=1.0
    )
    sim = simulate_scans(extrude_site(site), xy, station_ids=ids, scanner=scanner, seed=0)
    scans = scan_set_from_simulation(sim)
    edges, overlap = edges_from_plan(plan)
    res = register_scans(
        scans, edges, overlap_m=overlap, anchor_pose="true", model=extrude_site(site)
    )
    st = res.stations
    assert res.connected and set(res.edges.status) <= {EDGE_OK, EDGE_WEAK}
    far = st.station_id[st.error_m > 0.10].tolist()
    assert far == [3, 4, 5, 6]  # the regression: > 10 cm off after `register`
    assert not res.registrable
    assert res.ids_with_status(STATION_WEAK) == far
    assert res.ids_with_status(STATION_REGISTERED) == [0, 1, 2]
    i3 = scans.index_of(3)
    assert st.sigma_translation_m[i3] > 0.01  # predicted: the slide is barely fixed ...
    assert abs(st.weak_translation_world[i3][0]) > 0.99  # ... along the facade (x)
    assert st.model_p95_m[i3] > 1.0 and st.model_p50_m[i3] < 0.01  # slid along itself
    assert "weakly constrained: station(s) [3, 4, 5, 6]" in res.headline
    assert any("station 3 is weakly constrained" in m and "add a standpoint near" in m
               for m in res.messages)  # fmt: skip
    _assert_headline_matches_table(res)
    # Without truth and model the conditioning alone flags the same stations.
    blind = ScanSet(scans.station_ids, scans.clouds, scans.initial_poses,
                    np.full_like(scans.true_poses, np.nan), scans.origin, scans.crs)  # fmt: skip
    res2 = register_scans(blind, edges, overlap_m=overlap)
    assert res2.ids_with_status(STATION_WEAK) == far


def test_station_beyond_the_icp_basin_is_never_registered(campus) -> None:  # type: ignore[no-untyped-def]
    _, _, sim = campus
    base = scan_set_from_simulation(sim)
    init = base.initial_poses.copy()
    i = base.index_of(5)
    init[i] = base.true_poses[i] @ yaw_pose(4.0, -3.0, 0.0, math.radians(35.0))
    scans = ScanSet(base.station_ids, base.clouds, init, base.true_poses, base.origin, base.crs)
    edges, overlap = edges_from_plan(json.loads(CAMPUS_PLAN.read_text()))
    res = register_scans(scans, edges, overlap_m=overlap, anchor_pose="true")
    row = {r["id"]: r for r in res.station_table()}[5]
    assert row["status"] != STATION_REGISTERED, row
    assert not res.registrable and "station(s) [5]" in res.headline
    _assert_headline_matches_table(res)


def test_rotation_weak_edges_are_flagged() -> None:
    """Two small perpendicular patches 25 m away fix both slides but barely the heading."""
    from planner.rehearsal.registration.edges import EdgeFit

    rng = np.random.default_rng(3)
    s = rng.uniform(0, 1.0, (2000, 2))
    wall_x = np.column_stack([np.full(1000, 25.0), s[:1000, 0], s[:1000, 1]])
    wall_y = np.column_stack([25.0 + s[1000:, 0], np.zeros(1000), s[1000:, 1]])
    pts = np.vstack([wall_x, wall_y])
    nrm = np.vstack([np.tile([1.0, 0, 0], (1000, 1)), np.tile([0, 1.0, 0], (1000, 1))])
    _, _, wt, _ = constraint_matrix(pts, nrm)
    wr, axis = rotation_constraint(pts, nrm, 25.0)
    assert wt[1] > 0.4  # x and y slides fixed (z is free: no ground here)
    # By hand: a rotation about a horizontal axis in the patches' plane is fixed by one patch
    # only (the other's normal is along that axis), through its 1 m height spread: mean square
    # lever arm 1/12 m^2 on half the points, S = 1/24 m^2; as a share at the 25 m range
    # (1/24) / 25^2 = 6.7e-5 -- far below weak_eigenvalue.
    assert abs(axis[2]) < 0.1
    assert wr[0] == pytest.approx((1 / 24) / 25.0**2, rel=0.05)
    opts = RegistrationOptions()
    fit = EdgeFit("poses", np.eye(4), np.eye(4), 0.5, 0.002, 2000, np.zeros(6), np.zeros(6),
                  np.array([0.3, 0.3, 0.4]), np.zeros(3), wr, axis, np.array([0.5, 0.5]),
                  np.zeros(3), np.eye(6), 2000.0, 0.0)  # fmt: skip
    assert not fit.failed(opts) and fit.weak(opts) and fit.status(opts) == EDGE_WEAK


def test_a_station_held_only_through_weak_edges_is_weakly_held() -> None:
    # Worked by hand: 0 (anchor) -ok- 1 -weak- 2 -ok- 3, and 4 joined to 0 both by a weak edge
    # and through 1 by an ok edge; 5 is off the network (component 1); edge 3-5 not in the graph.
    from planner.rehearsal.registration.assess import weakly_held

    ia = np.array([0, 1, 2, 0, 1, 3])
    ib = np.array([1, 2, 3, 4, 4, 5])
    in_graph = np.array([True, True, True, True, True, False])
    weak = np.array([False, True, False, True, False, False])
    component = np.array([0, 0, 0, 0, 0, 1])
    held = weakly_held(6, ia, ib, in_graph, weak, component, 0)
    assert held.tolist() == [False, False, True, True, False, False]
    # with no weak edge nothing is weakly held
    assert not weakly_held(6, ia, ib, in_graph, np.zeros(6, bool), component, 0).any()


def test_a_slid_weak_bridge_is_never_headlined_registered(samples: Path) -> None:
    """Found by bench/bench_posegraph.py: on the shipped campus plan with seed 2 the edge across
    the gap is rated weak and ICP stops 0.67 m along its slide, where the edge looks strong
    (predicted sigma under 1 mm). Without truth or model the old status said "registered: all
    6 stations"; rule (a') flags the stations behind the weak edge."""
    plan = json.loads(CAMPUS_PLAN.read_text())
    site = load_site(samples / "campus.geojson")
    ids, xy = standpoints_from_plan(plan)
    scanner = ScannerModel.from_parameters(
        PlanParameters.from_json(plan["parameters"]), angular_step_deg=STEP
    )
    sim = simulate_scans(extrude_site(site), xy, station_ids=ids, scanner=scanner, seed=2)
    scans = scan_set_from_simulation(sim)
    edges, overlap = edges_from_plan(plan)
    truth = register_scans(scans, edges, overlap_m=overlap, anchor_pose="true").stations
    far = truth.station_id[truth.error_m > 0.10].tolist()
    blind = ScanSet(scans.station_ids, scans.clouds, scans.initial_poses,
                    np.full_like(scans.true_poses, np.nan), scans.origin, scans.crs)  # fmt: skip
    res = register_scans(blind, edges, overlap_m=overlap)
    assert far, "the regression scene no longer slides: pick another seed"
    assert not res.registrable and "registered: all" not in res.headline
    assert set(far) <= set(res.ids_with_status(STATION_WEAK))
    _assert_headline_matches_table(res)
