"""Benchmark: walking distances and the exact stop-and-go route against two baselines.

Run: ``.venv/bin/python bench/bench_route.py [--ortools-s 2] [--network-s 60]
[--walk-models-only]``. Prints Markdown tables.

Walk-model table (first): for 60 seeded random reachable candidates on Munich Altstadt 150 m and
Helsinki 300 m (OSM), the walking-distance matrix seconds of the ``free`` model (reduced
visibility graph of the continuous free space, built in that time) and of the ``grid`` model
(octilinear 1.5 m grid), and the exact closed-loop length of each (``free`` / ``grid``).

Rows: the campus plan (paper parameters) and the block plan (its largest connectable
``min_overlap_m``, since 50 m is infeasible there), both from :func:`planner.pipeline.make_plan`
(the network's best standpoints within ``--network-s``); and 20, 40, 60 and 100 synthetic
standpoints (seeded random reachable candidates) on Helsinki 300 m x 300 m (OSM, when
``../shared/data`` is present).

Table 1 (closed loop, the default): standpoints, walking-distance matrix seconds (graph + one
Dijkstra per standpoint), exact TSP seconds (DFJ, SCIP), optimal length, nearest-neighbour and
OR-Tools routing (guided local search, ``--ortools-s``) lengths and their ratios to the optimum.
Table 2: the same for the open path, solved exactly, against dropping the longest leg of the
optimal loop. Table 3: all-pairs A* (Python) against one Dijkstra per standpoint (SciPy); for
more than 40 standpoints A* is timed on 200 random pairs and scaled to all pairs (``est.``).

Targets: distance matrix for 60 standpoints <= 1 s; exact TSP for 60 standpoints <= 5 s; the
exact tour is never longer than a baseline (checked, the script fails otherwise).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _common import HELSINKI, SAMPLES, helsinki_bbox, table, timed

from planner.coverage.grid import Candidates, build_candidates
from planner.params import PlanParameters
from planner.route.tsp import nearest_neighbour_tour, ortools_routing_tour, solve_tsp
from planner.route.walking import astar_distance, walking_distances, walking_graph
from planner.site.model import load_site


def plan_standpoints(name: str, network_s: float) -> tuple[str, Candidates, np.ndarray]:
    """Candidates and the network's standpoints of a sample site (via the pipeline)."""
    from planner.pipeline import make_plan

    site = load_site(SAMPLES / f"{name}.geojson")
    params = PlanParameters()
    res = make_plan(site, params, route=False, time_limit_s=network_s)
    label = f"{name} plan"
    if res.network.status == "infeasible":
        ov = float(np.floor(res.network.max_connectable_overlap_m))
        params = params.replace(min_overlap_m=ov)
        res = make_plan(site, params, route=False, time_limit_s=network_s)
        label = f"{name} plan (min_overlap_m {ov:g})"
    xy = res.problem.xy[res.network.chosen]
    return f"{label}, network {res.network.status}", res.prepared.candidates, xy


def synthetic(c: Candidates, k: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return c.xy[rng.choice(np.flatnonzero(c.reachable), k, replace=False)]


def astar_seconds(c: Candidates, pts: np.ndarray, sample: int = 200) -> tuple[float, bool]:
    """Seconds for all-pairs A* (exact for <= 40 points, else scaled from a sample)."""
    graph, gxy, node, _ = walking_graph(c, pts)
    k = len(pts)
    pairs = [(a, b) for a in range(k) for b in range(a + 1, k)]
    estimated = k > 40
    if estimated:
        rng = np.random.default_rng(1)
        pick = rng.choice(len(pairs), size=min(sample, len(pairs)), replace=False)
        todo = [pairs[i] for i in pick]
    else:
        todo = pairs
    t = time.perf_counter()
    for a, b in todo:
        astar_distance(graph, gxy, int(node[a]), int(node[b]))
    sec = time.perf_counter() - t
    return sec * len(pairs) / max(len(todo), 1), estimated


def run(name: str, c: Candidates, pts: np.ndarray, ortools_s: float) -> tuple[list, list, list]:
    wd = walking_distances(c, pts)
    m = wd.matrix
    if not np.isfinite(m).all():
        keep = wd.groups()[0]
        print(f"  {name}: {len(pts) - len(keep)} unreachable standpoints left out")
        pts, m = pts[keep], m[np.ix_(keep, keep)]
    k = len(pts)
    rows = []
    for closed in (True, False):
        exact = solve_tsp(m, closed=closed)
        nn = nearest_neighbour_tour(m, closed=closed)
        ort = ortools_routing_tour(m, closed=closed, time_limit_s=ortools_s)
        if exact.length > min(nn.length, ort.length) + 1e-6:
            raise SystemExit(f"FAIL {name}: the exact tour is longer than a baseline")
        rows.append((exact, nn, ort))
    (loop, nn, ort), (path, pnn, port) = rows
    legs = m[loop.order, np.roll(loop.order, -1)]
    dropped = loop.length - legs.max()
    t1 = [
        name,
        k,
        wd.seconds,
        loop.seconds,
        loop.status,
        loop.length,
        nn.length,
        nn.length / loop.length,
        ort.length,
        ort.length / loop.length,
    ]
    t2 = [
        name,
        k,
        path.seconds,
        path.status,
        path.length,
        dropped,
        dropped / path.length,
        pnn.length / path.length,
        port.length / path.length,
    ]
    a_s, est = astar_seconds(c, pts)
    t3 = [name, k, a_s, "est." if est else "all pairs", wd.seconds, a_s / wd.seconds]
    return t1, t2, t3


def walk_model_row(name: str, c: Candidates, pts: np.ndarray) -> list:
    """Distance-matrix seconds and exact loop length, free vs grid walk model, over the points
    the grid graph joins (the grid can cut narrow streets off; the free model never does)."""
    walking_distances(c, pts[:2], walk_model="free")  # numba warm-up (cached on disk)
    runs = {}
    for model in ("free", "grid"):
        runs[model] = timed(lambda m=model: walking_distances(c, pts, walk_model=m))
    keep = runs["grid"][0].groups()[0]
    out: list = [name, f"{len(keep)} of {len(pts)}"]
    lengths = []
    for model in ("free", "grid"):
        wd, sec = runs[model]
        tour = solve_tsp(wd.matrix[np.ix_(keep, keep)], closed=True, time_limit_s=30.0)
        out += [sec, tour.length, tour.status]
        lengths.append(tour.length)
    out.append(lengths[0] / lengths[1])
    return out


def walk_models_table() -> None:
    from bench_visibility import MUNICH, MUNICH_CENTRE, box_lonlat

    rows = []
    sites = []
    if MUNICH.exists():
        sites.append(("Munich Altstadt 150 m", MUNICH, box_lonlat(*MUNICH_CENTRE, 150.0)))
    if HELSINKI.exists():
        sites.append(("Helsinki 300 m", HELSINKI, helsinki_bbox(300.0)))
    for name, path, bbox in sites:
        c = build_candidates(load_site(path, bbox=bbox), PlanParameters())
        rows.append(walk_model_row(f"{name}, 60 random", c, synthetic(c, 60)))
    print("\nWalk models: free space (any angle) vs octilinear grid\n")
    print(table(
        ["instance", "standpoints (grid-joined)", "free distances s", "free loop m", "status",
         "grid distances s", "grid loop m", "status", "free/grid"],
        rows,
    ))  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ortools-s", type=float, default=2.0, help="OR-Tools GLS time limit")
    ap.add_argument("--network-s", type=float, default=60.0, help="network time limit")
    ap.add_argument("--walk-models-only", action="store_true", help="only the walk-model table")
    args = ap.parse_args()
    walk_models_table()
    if args.walk_models_only:
        return

    instances: list[tuple[str, Candidates, np.ndarray]] = []
    for name in ("campus", "block"):
        t = time.perf_counter()
        instances.append(plan_standpoints(name, args.network_s))
        print(
            f"  {instances[-1][0]}: {len(instances[-1][2])} standpoints "
            f"({time.perf_counter() - t:.0f} s to plan)"
        )
    if HELSINKI.exists():
        site = load_site(HELSINKI, bbox=helsinki_bbox(300.0))
        c = build_candidates(site, PlanParameters())
        print(
            f"  Helsinki 300 m: {len(site.buildings)} buildings, {len(c):,} candidates "
            f"({int(c.reachable.sum()):,} reachable)"
        )
        for k in (20, 40, 60, 100):
            instances.append((f"Helsinki 300 m, {k} random", c, synthetic(c, k)))
    else:
        print(f"  {HELSINKI} not found: Helsinki rows skipped")

    t1, t2, t3 = [], [], []
    for name, c, pts in instances:
        a, b, d = run(name, c, pts, args.ortools_s)
        t1.append(a)
        t2.append(b)
        t3.append(d)
        print(f"  done: {name}", flush=True)

    print("\nClosed loop (default)\n")
    print(
        table(
            [
                "instance",
                "standpoints",
                "distances s",
                "exact TSP s",
                "status",
                "optimal m",
                "NN m",
                "NN/opt",
                f"OR-Tools GLS {args.ortools_s:g}s m",
                "GLS/opt",
            ],
            t1,
        )
    )
    print("\nOpen path, solved exactly\n")
    print(
        table(
            [
                "instance",
                "standpoints",
                "exact s",
                "status",
                "optimal m",
                "loop minus longest leg m",
                "that/opt",
                "NN/opt",
                "GLS/opt",
            ],
            t2,
        )
    )
    print("\nWalking distances: A* per pair (Python) vs one Dijkstra per standpoint (SciPy)\n")
    print(table(["instance", "standpoints", "A* s", "A* timing", "Dijkstra s", "A*/Dijkstra"], t3))
    for row in t1:
        if row[1] == 60:
            ok_d, ok_t = row[2] <= 1.0, row[3] <= 5.0
            print(
                f"\ntargets at 60 standpoints: distances {row[2]:.2f} s (<= 1 s: "
                f"{'yes' if ok_d else 'NO'}), exact TSP {row[3]:.2f} s (<= 5 s: "
                f"{'yes' if ok_t else 'NO'}); exact never longer than a baseline: yes"
            )


if __name__ == "__main__":
    main()
