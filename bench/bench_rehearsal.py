"""Benchmark of the 3D rehearsal: simulate and register the campus plan, compare to the model.

Run: ``.venv/bin/python bench/bench_rehearsal.py [--step 0.2] [--plan PLAN | --plan-live]``.
Prints Markdown tables (paste into the README). Target: simulate + register the campus plan at
0.2 deg in <= 60 s on the project's 2-core machines.

``--rates`` (issue 11) instead plans the sample sites at several ``min_overlap_m`` /
``max_range_m`` settings under both registrability criteria (and several ``min_constraint_m``
and ``min_ground_m2``), simulates and registers every plan over ``--seeds`` seeds (per
``--step`` / ``--noise-mm``), and reports the rate of stations more than 1 cm / 0.05 deg off
their true pose, how many of those are off in height (|dz| > 1 cm), how many of those the
per-station status flagged, and how many correct stations it flagged; and the same two
counts for the planning-time prediction (:mod:`planner.plan.links`: a station outside the
anchor's rigid group of pose-fixing links), which needs no scan at all.

Measured: ray-casting throughput (open3d ``cast_rays`` alone, and the whole simulation
including noise, incidence and range filtering), seconds to simulate every station, seconds to
register (ICP along the plan's overlap edges + pose graph; with poses from 0.3 m / 2 deg
odometry errors, and optionally without poses), final pose errors against the truth, and the
registered cloud's distances to the extruded site model (percentiles, share within 2 cm).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from _common import ROOT, SAMPLES, table

from planner.rehearsal.compare import compare
from planner.rehearsal.mesh3d import extrude_site
from planner.rehearsal.registration import (
    ScanSet,
    edges_from_plan,
    register_scans,
    registered_cloud,
    scan_set_from_simulation,
    standpoints_from_plan,
)
from planner.rehearsal.scanner import ScannerModel, simulate_scans
from planner.site.model import load_site

FIXTURE = ROOT / "tests" / "data" / "campus_plan.json"


def cast_throughput(mesh, n_rays: int = 2_000_000) -> float:  # type: ignore[no-untyped-def]
    """Rays per second of open3d's cast_rays alone on the campus scene (best of 3)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(mesh.vertices.astype(np.float32)),
        o3d.core.Tensor(mesh.faces.astype(np.uint32)),
    )
    d = ScannerModel(angular_step_deg=0.2).ray_directions()
    rays = np.zeros((n_rays, 6), np.float32)
    rays[:, 2] = 1.5
    rays[:, 3:] = np.resize(d, (n_rays, 3))
    t = o3d.core.Tensor(rays)
    scene.cast_rays(t)  # builds the BVH
    best = min(_timed(lambda: scene.cast_rays(t)) for _ in range(3))
    return n_rays / best


def _timed(fn) -> float:  # type: ignore[no-untyped-def]
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v]


def rates(args: argparse.Namespace) -> None:
    """The ``--rates`` table (module docstring)."""
    from planner.params import PlanParameters
    from planner.pipeline import make_plan

    rows = []
    for site_name in args.sites.split(","):
        site = load_site(SAMPLES / f"{site_name}.geojson")
        mesh = extrude_site(site)
        for overlap in _floats(args.overlaps):
            for rng in _floats(args.ranges):
                settings = [("length", 0.0, 0.0)] * ("length" in args.criteria) + [
                    ("geometry", c, g)
                    for c in _floats(args.constraints)
                    for g in _floats(args.grounds)
                ] * ("geometry" in args.criteria)
                for crit, mc, mg in settings:
                    p = PlanParameters(min_overlap_m=overlap, max_range_m=rng,
                                       registrability=crit, min_constraint_m=mc or 5.0,
                                       min_ground_m2=mg)  # fmt: skip
                    t0 = time.perf_counter()
                    plan = make_plan(site, p, time_limit_s=args.time_limit, route=False).plan
                    t_plan = time.perf_counter() - t0
                    ids, xy = standpoints_from_plan(plan)
                    edges, ov = edges_from_plan(plan)
                    label = f"{site_name} {overlap:g}/{rng:g} {crit}" + (
                        f" {mc:g} m, {mg:g} m²" if crit == "geometry" else ""
                    )
                    if len(ids) < 2 or len(edges) == 0:
                        rows.append((label, plan["solver"]["status"], len(ids), "-", "-", "-",
                                     "-", "-", "-", "-", "-", f"{t_plan:.0f}"))  # fmt: skip
                        print(rows[-1], flush=True)
                        continue
                    for step in _floats(args.steps):
                        for noise in _floats(args.noise_mm):
                            sc = ScannerModel.from_parameters(
                                p, angular_step_deg=step, range_noise_mm=noise
                            )
                            n = bad = caught = false_flag = not_reg = off_z = 0
                            pred_caught = pred_false = 0
                            groups = plan["network"].get("rigid_groups") or []
                            for seed in range(args.seeds):
                                sim = simulate_scans(mesh, xy, station_ids=ids, scanner=sc,
                                                     seed=seed)  # fmt: skip
                                res = register_scans(scan_set_from_simulation(sim), edges,
                                                     overlap_m=ov, anchor_pose="true")  # fmt: skip
                                st = res.stations
                                off = ~((st.error_m <= 0.01) & (st.error_deg <= 0.05))
                                flagged = np.array([s != "registered" for s in st.status])
                                z_of = {sc_.station_id: sc_.true_pose[2, 3] for sc_ in sim.scans}
                                true_z = np.array([z_of[int(i)] for i in st.station_id])
                                dz = np.abs(st.pose[:, 2, 3] - true_z)
                                off_z += int((off & (dz > 0.01)).sum())
                                n += len(off)
                                bad += int(off.sum())
                                caught += int((off & flagged).sum())
                                # flagged although the pose is right -- by the conditioning
                                # alone (the truth check cannot fire on a correct pose)
                                false_flag += int((~off & flagged).sum())
                                not_reg += int((~st.registered).sum())
                                # planning-time prediction (planner.plan.links): a station
                                # outside the anchor's rigid group rests on a sliding link
                                row = {int(v): r for r, v in enumerate(ids)}
                                rigid = next((g for g in groups if row.get(res.anchor_id) in g), [])
                                pred = np.array([row[int(i)] not in rigid for i in st.station_id])
                                pred_caught += int((off & pred).sum())
                                pred_false += int((~off & pred).sum())
                            rows.append((
                                label, plan["solver"]["status"], len(ids), f"{step:g}",
                                f"{noise:g}", f"{bad}/{n} ({100 * bad / n:.1f} %)",
                                f"{off_z}", f"{caught}/{bad}", f"{false_flag}",
                                f"{pred_caught}/{bad}", f"{pred_false}", f"{t_plan:.0f}",
                            ))  # fmt: skip
                            print(rows[-1], flush=True)
    print()
    print(
        table(
            ["site overlap/range criterion [min_constraint_m, min_ground_m2]", "plan",
             "standpoints", "step deg", "noise mm", "stations > 1 cm", "of those |dz| > 1 cm",
             "flagged of those", "correct but flagged", "predicted at planning of those",
             "correct but predicted", "plan s"],
            rows,
        )
    )  # fmt: skip
    print(f"\n{args.seeds} seeds per row")


def gicp_reference() -> None:
    """``--gicp``: how far open3d's generalized ICP lands from the small_gicp pair's published
    reference (and from fast_gicp's), over settings, started from our point-to-plane pose."""
    import open3d as o3d

    from planner.rehearsal.cloud_io import read_cloud
    from planner.rehearsal.registration import register_pair
    from planner.rehearsal.registration.se3 import pose_difference

    data = ROOT.parent / "shared" / "data" / "pointclouds"
    src = read_cloud(data / "small_gicp_source.ply").xyz
    tgt = read_cloud(data / "small_gicp_target.ply").xyz
    ref = np.loadtxt(data / "small_gicp_T_target_source.txt")
    ref2 = np.loadtxt(data / "fast_gicp_relative.txt")
    reg = o3d.pipelines.registration
    ours = register_pair(src, tgt).transform

    def cloud(x, voxel, knn):  # type: ignore[no-untyped-def]
        pc = o3d.geometry.PointCloud()
        pc.points = o3d.utility.Vector3dVector(x)
        pc = pc.voxel_down_sample(voxel)
        pc.estimate_covariances(o3d.geometry.KDTreeSearchParamKNN(knn))
        return pc

    def cells(t):  # type: ignore[no-untyped-def]
        a, b = pose_difference(ref, t), pose_difference(ref2, t)
        return f"{a[0] * 1000:.1f} / {a[1]:.3f}", f"{b[0] * 1000:.1f} / {b[1]:.3f}"

    rows = [("ours (point-to-plane ICP)", "-", *cells(ours), "-")]
    for voxel in (0.1, 0.25):
        for knn in (10, 20):
            for dmax in (0.5, 1.0):
                for kernel in ("none", "Tukey"):
                    est = reg.TransformationEstimationForGeneralizedICP(
                        *([reg.TukeyLoss(k=dmax / 2)] if kernel == "Tukey" else [])
                    )
                    t0 = time.perf_counter()
                    r = reg.registration_generalized_icp(
                        cloud(src, voxel, knn), cloud(tgt, voxel, knn), dmax, ours, est,
                        reg.ICPConvergenceCriteria(1e-8, 1e-8, 200),
                    )  # fmt: skip
                    rows.append((
                        f"GICP voxel {voxel} m, {knn} nn, {dmax} m, kernel {kernel}",
                        f"{r.fitness:.3f}", *cells(r.transformation),
                        f"{time.perf_counter() - t0:.1f}",
                    ))  # fmt: skip
                    print(rows[-1], flush=True)
    print(table(["estimate", "fitness", "vs small_gicp mm / deg", "vs fast_gicp mm / deg",
                 "s"], rows))  # fmt: skip
    dt, da = pose_difference(ref, ref2)
    print(f"published references differ by {dt * 1000:.1f} mm / {da:.3f} deg")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--step", type=float, default=0.2, help="angular step, deg (default 0.2)")
    ap.add_argument("--plan", type=Path, default=FIXTURE, help="campus plan.json")
    ap.add_argument("--plan-live", action="store_true", help="plan the campus now (minutes)")
    ap.add_argument("--no-poses", action="store_true", help="also register without poses")
    ap.add_argument("--rates", action="store_true", help="issue 11: failure rates (see top)")
    ap.add_argument("--gicp", action="store_true", help="open3d GICP vs the small_gicp reference")
    ap.add_argument(
        "--sites",
        default="square,campus",
        help="--rates: sample sites, comma-separated (add block: about 30 min more, loaded)",
    )
    ap.add_argument("--overlaps", default="10,20", help="--rates: min_overlap_m values")
    ap.add_argument("--ranges", default="35,50", help="--rates: max_range_m values")
    ap.add_argument("--constraints", default="5", help="--rates: min_constraint_m values")
    ap.add_argument("--grounds", default="10", help="--rates: min_ground_m2 values")
    ap.add_argument("--criteria", default="length,geometry", help="--rates: criteria to run")
    ap.add_argument("--steps", default="1.0", help="--rates: angular steps, deg")
    ap.add_argument("--noise-mm", default="2", help="--rates: range noise values, mm")
    ap.add_argument("--seeds", type=int, default=10, help="--rates: seeds per plan")
    ap.add_argument("--time-limit", type=float, default=20.0, help="--rates: MILP limit, s")
    args = ap.parse_args()
    if args.rates:
        rates(args)
        return
    if args.gicp:
        gicp_reference()
        return

    site = load_site(SAMPLES / "campus.geojson")
    if args.plan_live:
        from planner.params import PlanParameters
        from planner.pipeline import make_plan

        plan = make_plan(site, PlanParameters(), time_limit_s=300).plan
    else:
        plan = json.loads(args.plan.read_text())
    ids, xy = standpoints_from_plan(plan)
    edges, overlap = edges_from_plan(plan)
    mesh = extrude_site(site)
    rate_cast = cast_throughput(mesh)

    scanner = ScannerModel(angular_step_deg=args.step)
    t0 = time.perf_counter()
    sim = simulate_scans(mesh, xy, station_ids=ids, scanner=scanner)
    t_sim = time.perf_counter() - t0
    scans = scan_set_from_simulation(sim)
    t0 = time.perf_counter()
    res = register_scans(scans, edges, overlap_m=overlap, anchor_pose="true")
    t_reg = time.perf_counter() - t0
    cloud = registered_cloud(scans, res)
    rm = res.edges.inlier_rmse_m
    cmp_ = compare(cloud, mesh)
    s = cmp_.stats

    n_pts = sum(len(c) for c in scans.clouds)
    print(
        f"campus plan: {len(ids)} standpoints, {len(edges)} overlap edges; scanner "
        f"{args.step} deg, {scanner.n_rays:,} rays/station; {n_pts:,} points\n"
    )
    rows = [
        ("cast_rays alone [M rays/s]", rate_cast / 1e6),
        ("simulation incl. filtering [M rays/s]", sim.rays_cast / t_sim / 1e6),
        (f"simulate {len(ids)} stations [s]", t_sim),
        (f"register {len(edges)} edges + pose graph [s]", t_reg),
        ("simulate + register [s] (target <= 60)", t_sim + t_reg),
        ("max station error [mm]", float(np.nanmax(res.stations.error_m)) * 1000),
        ("mean station error [mm]", float(np.nanmean(res.stations.error_m)) * 1000),
        ("max station error [deg]", float(np.nanmax(res.stations.error_deg))),
        (
            "edge inlier RMSE, min..max [mm]",
            "{:.2f}..{:.2f}".format(*(1e3 * np.array([rm.min(), rm.max()]))),
        ),
        (
            "cloud-to-model p50 / p90 / p99 [mm]",
            f"{s.median_m * 1000:.2f} / {s.p90_m * 1000:.2f} / {s.p99_m * 1000:.2f}",
        ),
        (
            "cloud-to-model within 2 cm [%]",
            100 * dict(zip(s.thresholds_m, s.fraction_within, strict=True))[0.02],
        ),
    ]
    if args.no_poses:
        bare = ScanSet(
            scans.station_ids,
            scans.clouds,
            np.full_like(scans.initial_poses, np.nan),
            scans.true_poses,
            scans.origin,
            scans.crs,
        )
        t0 = time.perf_counter()
        r2 = register_scans(bare, edges, overlap_m=overlap, anchor_pose="true")
        rows.append(("register without poses (FPFH/search) [s]", time.perf_counter() - t0))
        rows.append(
            ("  max station error without poses [mm]", float(np.nanmax(r2.stations.error_m)) * 1000)
        )
    print(table(["measure", "value"], rows))
    print()
    e = res.edges
    print(
        table(
            ["edge", "overlap m", "status", "fitness", "RMSE mm", "min eig (t)", "horiz. spread"],
            [
                (
                    f"{e.a[j]}-{e.b[j]}",
                    float(e.overlap_m[j]),
                    e.status[j],
                    float(e.fitness[j]),
                    float(e.inlier_rmse_m[j] * 1000),
                    float(e.translation_eigenvalues[j, 0]),
                    float(e.horizontal_eigenvalues[j, 0]),
                )
                for j in range(len(e))
            ],
        )
    )


if __name__ == "__main__":
    main()
