"""Benchmark of the pose-graph back ends (issue 13): our own LM against open3d's pose graph.

Run: ``.venv/bin/python bench/bench_posegraph.py [--seeds 5] [--step 0.5]``. Prints Markdown
tables (paste into the README's "Rehearsal" section).

The ICP along the plan's edges runs once per scene and seed; every back end then solves the
same network from the same edge fits (``solve_network``: components, pose graph, (R4') loop
pruning), so the table compares only the pose graph. Variants:

- ``open3d (default)``: open3d's ``global_optimization`` (LM), information moved into open3d's
  residual frame plus the 1e-9 ridge, every edge certain, then (R4').
- ``open3d-loops``: the same with the edges off the start tree as uncertain loop closures
  (open3d's line process at ``max_graph_residual_m``), then (R4').
- ``open3d, info as-is``: our a-frame information passed unchanged (a naive port; wrong by
  the edge's adjoint). ``open3d, no ridge``: without the ridge.
- ``lm``: our own Levenberg-Marquardt with its weak prior, then (R4').
- ``... no R4'``: a single solve, no loop pruning of ours (open3d-loops: its line process only).

Scenes: the shipped campus plan (7 standpoints, 10 edges, loops), the weak-bridge plan (one
straight shared facade joins two groups: a weakly constrained slide), the campus with station
5 started 5 m / 35 deg off (beyond the ICP basin: its edges converge wrongly), and the campus
with one loop edge's ICP result shifted 0.3 m (an injected wrong loop closure).
Errors are against the true poses with the anchor at its true pose (millimetres, degrees).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import time
from collections.abc import Callable

import numpy as np
from _common import ROOT, SAMPLES, table

from planner.params import PlanParameters
from planner.rehearsal.mesh3d import extrude_site
from planner.rehearsal.registration import (
    RegistrationOptions,
    ScanSet,
    edges_from_plan,
    scan_set_from_simulation,
    standpoints_from_plan,
)
from planner.rehearsal.registration.assess import true_errors
from planner.rehearsal.registration.edges import EdgeFit, fit_edges
from planner.rehearsal.registration.network import solve_network
from planner.rehearsal.registration.register import _edge_indices
from planner.rehearsal.scanner import ScannerModel, simulate_scans, yaw_pose
from planner.site.model import load_site

CAMPUS = ROOT / "tests" / "data" / "campus_plan.json"
WEAK = ROOT / "tests" / "data" / "campus_plan_overlap20_range30.json"

Scene = Callable[[ScanSet, list[EdgeFit], np.ndarray, np.ndarray], tuple[ScanSet, list[EdgeFit]]]


def _as_is(scans: ScanSet, fits: list[EdgeFit], ia: np.ndarray, ib: np.ndarray):  # type: ignore[no-untyped-def]
    return scans, fits


def _inject(scans: ScanSet, fits: list[EdgeFit], ia: np.ndarray, ib: np.ndarray):  # type: ignore[no-untyped-def]
    """Shift the ICP result of the last edge (a loop edge of the campus) by 0.3 m."""
    j = len(fits) - 1
    bad = dataclasses.replace(fits[j], transform=fits[j].transform @ yaw_pose(0.3, 0.0, 0.0, 0.0))
    return scans, [*fits[:j], bad]


def _variants(opts: RegistrationOptions) -> list[tuple[str, RegistrationOptions, str]]:
    off = dataclasses.replace(opts, max_graph_residual_m=1e9)
    o3d, loops = "open3d", "open3d-loops"
    return [
        ("open3d (default)", dataclasses.replace(opts, pose_graph=o3d), "b"),
        ("open3d-loops", dataclasses.replace(opts, pose_graph=loops), "b"),
        ("open3d, info as-is", dataclasses.replace(opts, pose_graph=o3d), "a"),
        ("open3d, no ridge", dataclasses.replace(opts, pose_graph=o3d), "noridge"),
        ("lm", dataclasses.replace(opts, pose_graph="lm"), "b"),
        ("lm, no R4'", dataclasses.replace(off, pose_graph="lm"), "b"),
        ("open3d-loops, no R4' (line process only)", dataclasses.replace(off, pose_graph=loops),
         "b"),
    ]  # fmt: skip


def _solve(scans, ia, ib, fits, opts, frame):  # type: ignore[no-untyped-def]
    """solve_network; the open3d line-process-only variant keeps its 2 cm prune scale."""
    from planner.rehearsal.registration import posegraph

    orig = posegraph.optimise_pose_graph_open3d
    ridge = posegraph.OPEN3D_RIDGE
    prune = 0.02 if opts.max_graph_residual_m > 1 else opts.max_graph_residual_m

    def patched(*a, **k):  # type: ignore[no-untyped-def]
        k["prune_distance_m"] = prune
        k["frame"] = "a" if frame == "a" else "b"
        posegraph.OPEN3D_RIDGE = 0.0 if frame == "noridge" else ridge
        out = orig(*a, **k)
        patched.pruned += int((~out[1]).sum())  # type: ignore[attr-defined]
        return out

    patched.pruned = 0  # type: ignore[attr-defined]
    posegraph.optimise_pose_graph_open3d = patched
    try:
        t0 = time.perf_counter()
        net = solve_network(scans, ia, ib, fits, anchor_id=None, anchor_pose="true", opts=opts)
        dt = time.perf_counter() - t0
    finally:
        posegraph.optimise_pose_graph_open3d = orig
        posegraph.OPEN3D_RIDGE = ridge
    return net, dt, patched.pruned  # type: ignore[attr-defined]


def _grid_scene(
    seed: int, wrong: int, free_y: bool, wrong_fitness: float = 0.5
) -> tuple[ScanSet, list[EdgeFit], np.ndarray]:
    """A synthetic 3 x 4 grid of stations 25 m apart (random headings), edges to the 4- and
    diagonal neighbours (many loops); each edge's information from 3000 matched points on
    walls facing +-x and +-y (world) and the ground, in a's frame. Measured edges: the truth
    with 0.5 mm / 0.001 deg noise; ``wrong`` loop edges shifted by 0.3 m (fitness
    ``wrong_fitness``, the others 0.5: below 0.5 keeps them off the start tree); ``free_y``: no wall
    faces y (a global slide no edge fixes), the measured y taken from the start poses (what a
    degeneracy-aware ICP returns)."""
    from planner.rehearsal.registration.se3 import _exp, _information

    rng = np.random.default_rng(seed)
    xy = np.array([(25.0 * i, 25.0 * j) for j in range(3) for i in range(4)])
    k = len(xy)
    true = np.stack([yaw_pose(x, y, 1.5, rng.uniform(0, 2 * math.pi)) for x, y in xy])
    init = np.stack(
        [t @ yaw_pose(*(0.3 * rng.normal(size=2) / math.sqrt(2)), 0.0, math.radians(2.0))
         for t in true]
    )  # fmt: skip
    init[0] = true[0]
    pairs = [(a, b) for a in range(k) for b in range(a + 1, k)
             if np.linalg.norm(xy[a] - xy[b]) < 36.0]  # fmt: skip
    fits = []
    wrong_left = wrong
    for n, (a, b) in enumerate(pairs):
        mid = 0.5 * (xy[a] + xy[b])
        u = rng.uniform(-1, 1, (3000, 2))
        face = rng.integers(0, 5 if not free_y else 3, 3000)  # 0,1: x walls 2: ground 3,4: y
        pw = np.empty((3000, 3))
        nw = np.zeros((3000, 3))
        for f, (axis, off) in enumerate([(0, 12.0), (0, -12.0), (2, -1.5), (1, 12.0), (1, -12.0)]):
            m = face == f
            other = [c for c in range(3) if c != axis]
            pw[m, axis] = off + (mid[axis] if axis < 2 else 0.0)
            pw[m, other[0]] = 10 * u[m, 0] + (mid[other[0]] if other[0] < 2 else 0.0)
            pw[m, other[1]] = 10 * u[m, 1] + (mid[other[1]] if other[1] < 2 else 1.5)
            nw[m, axis] = -np.sign(off)
        pa = (pw - true[a][:3, 3]) @ true[a][:3, :3]
        na = nw @ true[a][:3, :3]
        info = _information(pa, na, np.ones(3000))
        t_ab = np.linalg.solve(true[a], true[b])
        noise = np.concatenate([rng.normal(0, math.radians(0.001), 3), rng.normal(0, 5e-4, 3)])
        meas = t_ab @ _exp(noise)
        start = np.linalg.solve(init[a], init[b])
        if free_y:  # world y of b in a's world placement: taken from the start
            pb_meas = true[a] @ meas
            pb_start = true[a] @ start
            pb_meas[1, 3] = pb_start[1, 3]
            meas = np.linalg.solve(true[a], pb_meas)
        fit = 0.5
        if wrong_left and n % 4 == 3:  # a chord, never the only edge to a station
            meas = meas @ yaw_pose(0.3, 0.0, 0.0, 0.0)
            wrong_left -= 1
            fit = wrong_fitness
        z3, z6 = np.zeros(3), np.zeros(6)
        fits.append(EdgeFit("poses", start, meas, fit, 0.002, 3000, z6, z6, z3, z3, z3, z3,
                            np.zeros(2), z3, info, 3000.0, 0.0))  # fmt: skip
    clouds = tuple(np.zeros((1, 3)) for _ in range(k))
    scans = ScanSet(np.arange(k), clouds, init, true)
    return scans, fits, np.array(pairs, dtype=np.int64)


def run_synthetic(args: argparse.Namespace) -> list[tuple[str, ...]]:
    """The synthetic grid scenes through the same ``solve_network``."""
    rows = []
    opts = RegistrationOptions()
    for name, wrong, free_y, wfit in (
        ("grid 12, clean", 0, False, 0.5),
        ("grid 12, 1 wrong loop edge (+0.3 m)", 1, False, 0.5),
        ("grid 12, 1 wrong edge, off the start tree", 1, False, 0.3),
        ("grid 12, 3 wrong loop edges", 3, False, 0.5),
        ("grid 12, 3 wrong edges, off the start tree", 3, False, 0.3),
        ("grid 12, y free on every edge", 0, True, 0.5),
    ):
        acc: dict[str, list[tuple[float, ...]]] = {}
        for seed in range(args.synthetic_seeds):
            scans, fits, ab = _grid_scene(seed, wrong, free_y, wfit)
            for label, o, frame in _variants(opts):
                net, dt, pruned = _solve(scans, ab[:, 0], ab[:, 1], fits, o, frame)
                err_m, err_deg, _, _ = true_errors(scans, net)
                yerr = max(
                    abs(float(net.poses[i][1, 3] - scans.true_poses[i][1, 3])) for i in range(12)
                )
                finite = float(np.isfinite(net.poses).all())
                acc.setdefault(label, []).append(
                    (float(np.nanmax(err_m)) * 1e3, float(np.nanmax(err_deg)), dt,
                     float(net.inconsistent.sum()), float(pruned), finite, 1e3 * yerr)
                )  # fmt: skip
        y0 = max(
            abs(float(scans.initial_poses[i][1, 3] - scans.true_poses[i][1, 3])) for i in range(12)
        )
        for label, vals in acc.items():
            worst_y = f"{np.max([v[6] for v in vals]):.0f} (start {1e3 * y0:.0f})"
            rows.append((*_row(name, label, vals), worst_y))
    return rows


def _row(name: str, label: str, vals: list[tuple[float, ...]]) -> tuple[str, ...]:
    a = np.array([v[:5] for v in vals], dtype=float)
    return (
        name,
        label,
        f"{np.median(a[:, 0]):.3f} / {a[:, 0].max():.3f}",
        f"{np.median(a[:, 1]):.4f} / {a[:, 1].max():.4f}",
        f"{1e3 * np.median(a[:, 2]):.0f}",
        f"{int(a[:, 3].sum())}",
        f"{int(a[:, 4].sum())}",
        "yes" if all(v[5] for v in vals) else "NO",
    )


def run(args: argparse.Namespace) -> None:
    import open3d  # noqa: F401  (imported before any timing)

    if args.synthetic_only:
        head = ["scene", "back end", "max error mm, median / worst",
                "max error deg, median / worst", "solve ms (median)", "edges dropped by R4'",
                "pruned by open3d", "finite", "max world-y error mm"]  # fmt: skip
        print(table(head, run_synthetic(args)))
        return
    site = load_site(SAMPLES / "campus.geojson")
    mesh = extrude_site(site)
    scenes: list[tuple[str, dict, float, Scene, Callable[[ScanSet], ScanSet]]] = []  # type: ignore[type-arg]
    campus, weak = json.loads(CAMPUS.read_text()), json.loads(WEAK.read_text())

    def beyond(s: ScanSet) -> ScanSet:
        init = s.initial_poses.copy()
        i = s.index_of(5)
        init[i] = s.true_poses[i] @ yaw_pose(4.0, -3.0, 0.0, math.radians(35.0))
        return ScanSet(s.station_ids, s.clouds, init, s.true_poses, s.origin, s.crs)

    scenes.append(("campus", campus, args.step, _as_is, lambda s: s))
    scenes.append(("weak bridge (20/30)", weak, 1.0, _as_is, lambda s: s))
    scenes.append(("campus, station 5 beyond basin", campus, args.step, _as_is, beyond))
    scenes.append(("campus, one loop edge +0.3 m", campus, args.step, _inject, lambda s: s))
    opts = RegistrationOptions()
    rows = []
    for name, plan, step, alter, start in scenes:
        ids, xy = standpoints_from_plan(plan)
        edges, ov = edges_from_plan(plan)
        sc = ScannerModel.from_parameters(
            PlanParameters.from_json(plan["parameters"]), angular_step_deg=step
        )
        acc: dict[str, list[tuple[float, ...]]] = {}
        for seed in range(args.seeds):
            sim = simulate_scans(mesh, xy, station_ids=ids, scanner=sc, seed=seed)
            scans = start(scan_set_from_simulation(sim))
            _, ia, ib, _ = _edge_indices(scans, edges, ov)
            fits = fit_edges(scans, ia, ib, opts)
            scans, fits = alter(scans, fits, ia, ib)
            for label, o, frame in _variants(opts):
                net, dt, pruned = _solve(scans, ia, ib, fits, o, frame)
                err_m, err_deg, _, _ = true_errors(scans, net)
                main = net.component == 0
                finite = float(np.isfinite(net.poses[main]).all())
                acc.setdefault(label, []).append(
                    (float(np.nanmax(err_m)) * 1e3, float(np.nanmax(err_deg)), dt,
                     float(net.inconsistent.sum()), float(pruned), finite, float(main.sum()))
                )  # fmt: skip
            print(name, seed, {k: v[-1][:2] for k, v in acc.items()}, flush=True)
        for label, vals in acc.items():
            rows.append(_row(name, label, vals) + (f"{int(np.median([v[6] for v in vals]))}",))
    print()
    load = os.getloadavg()
    print(
        f"{args.seeds} seeds per scene; campus at {args.step} deg, weak bridge at 1 deg; "
        f"load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}\n"
    )
    head = ["scene", "back end", "max error mm, median / worst", "max error deg, median / worst",
            "solve ms (median)", "edges dropped by R4'", "pruned by open3d", "finite"]  # fmt: skip
    print(table([*head, "stations in network"], rows))
    print()
    print(table([*head, "max world-y error mm"], run_synthetic(args)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--step", type=float, default=0.5, help="campus scanner step, deg")
    ap.add_argument("--synthetic-seeds", type=int, default=3)
    ap.add_argument("--synthetic-only", action="store_true", help="only the synthetic grids")
    run(ap.parse_args())


if __name__ == "__main__":
    main()
