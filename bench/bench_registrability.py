"""Benchmark: the ``--registrability geometry`` build (criteria (2)-(10) of
:mod:`planner.coverage.registrability`) on real candidate grids, fast kernels against the
implementation they replaced (``tests/_registrability_reference.py``).

Run: ``.venv/bin/python bench/bench_registrability.py [--sites campus:35,campus:50,block:35]
[--helsinki] [--no-reference] [--cold]``. Prints Markdown tables with the load average.

Main table, per site and range: candidates after the dominance reduction (the cover problem's,
as a plan sees them), intersecting interval pairs of the sweep, viewer pairs that share wall,
pairs passing (7), then warm-cache seconds (best of 3; the reference: one run) of the pair
geometry (2)-(6), of the shared ground (9)-(10) on the pairs passing (7), and of the whole
``registrable_overlap`` call, new and reference, and whether both give the same matrix (the
edges). ``--cold``: the numba compile time of the kernels each implementation runs (a
subprocess with an empty ``NUMBA_CACHE_DIR``), new against reference.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from typing import Any

import numpy as np
from _common import HELSINKI, ROOT, SAMPLES, helsinki_bbox, table, timed

from planner.coverage import registrability as reg
from planner.coverage.overlap import sweep_pairs
from planner.coverage.pieces import cover_problem
from planner.params import PlanParameters
from planner.pipeline import prepare
from planner.site.model import load_site

sys.path.insert(0, str(ROOT / "tests"))
import _registrability_reference as ref


def load() -> str:
    return "/".join(f"{v:.1f}" for v in os.getloadavg())


def build(
    mod: Any, site: Any, params: PlanParameters, problem: Any, vis: Any, repeat: int = 3
) -> tuple:
    """Best seconds of ``repeat`` runs of (2)-(6), of (9)-(10) and of the whole call, and the
    matrix."""
    r = params.max_range_m
    geo, t_geo = timed(lambda: mod.pair_geometry(vis, site.walls, max_range_m=r), repeat=repeat)
    ok = np.flatnonzero(geo.constrained(params.min_constraint_m))
    _, t_gr = timed(
        lambda: mod.shared_ground_m2(
            site, problem.xy, geo.a[ok], geo.b[ok], min_range_m=params.min_range_m,
            max_range_m=r, at_least_m2=params.min_ground_m2,
        ),
        repeat=repeat,
    )  # fmt: skip
    ground = (site, problem.xy, params.min_range_m, params.min_ground_m2)
    mat, t_all = timed(
        lambda: mod.registrable_overlap(
            problem.overlap_m, vis, site.walls, registrability="geometry",
            min_constraint_m=params.min_constraint_m, max_range_m=r, ground=ground,
        ),
        repeat=repeat,
    )  # fmt: skip
    return geo, ok, t_geo, t_gr, t_all, mat


def row(name: str, site: Any, max_range_m: float, reference: bool) -> list:
    params = PlanParameters(max_range_m=max_range_m, registrability="geometry")
    prep = prepare(site, params)
    problem = cover_problem(prep.coverage, params, n_walls=len(site.walls), walls=site.walls)
    vis = prep.coverage.visibility.subset(problem.candidate)
    order = np.lexsort((vis.t0, vis.wall))
    n_rows = len(sweep_pairs(vis.wall[order], vis.t0[order], vis.t1[order], vis.viewer[order])[0])
    # warm the kernels (cached on disk after the first run; --cold measures that)
    build(reg, site, params, problem, vis, repeat=1)
    geo, ok, t_geo, t_gr, t_all, mat = build(reg, site, params, problem, vis)
    out = [f"{name} {max_range_m:g} m", problem.n_candidates, n_rows, len(geo.a), len(ok)]
    out += [t_geo, t_gr, t_all]
    if reference:
        _, _, r_geo, r_gr, r_all, r_mat = build(ref, site, params, problem, vis, repeat=1)
        out += [r_geo, r_gr, r_all, "yes" if (mat != r_mat).nnz == 0 else "NO"]
    else:
        out += ["-", "-", "-", "-"]
    print(f"  {out}  (load {load()})", file=sys.stderr, flush=True)
    return out + [load()]


_COLD = """
import time, numpy as np
import {mod} as m
from shapely.geometry import box
from planner.coverage.overlap import pairwise_overlap
from planner.coverage.visibility import compute_visibility
from planner.params import PlanParameters
from planner.site.model import site_from_metric
site = site_from_metric([box(0, 0, 10, 10)], boundary=box(-30, -30, 40, 40))
xy = np.array([[14.0, -4.0], [16.0, -6.0]])
vis = compute_visibility(site, xy, PlanParameters(max_range_m=30.0))
ov = pairwise_overlap(vis)
t = time.perf_counter()  # only the registrability kernels from here
out = m.registrable_overlap(ov, vis, site.walls, registrability="geometry", min_constraint_m=0.1,
                            max_range_m=30.0, ground=(site, xy, 0.5, 1.0))
assert out[0, 1] > 0  # the pair passed (7) and (10): every kernel ran
print(time.perf_counter() - t)
"""


def cold_rows() -> list[list]:
    """Compile seconds of each implementation's kernels, from an empty numba cache."""
    rows = []
    for label, mod in (("new", "planner.coverage.registrability"),
                       ("reference", "_registrability_reference")):  # fmt: skip
        secs = []
        for cache in ("cold", "warm"):
            with tempfile.TemporaryDirectory() as tmp:
                env = {**os.environ, "NUMBA_CACHE_DIR": tmp,
                       "PYTHONPATH": f"{ROOT}:{ROOT / 'tests'}"}  # fmt: skip
                runs = 2 if cache == "warm" else 1
                for _ in range(runs):  # the second run of "warm" reads the cache the first wrote
                    res = subprocess.run(
                        [sys.executable, "-c", _COLD.format(mod=mod)], env=env, check=True,
                        capture_output=True, text=True,
                    )  # fmt: skip
                secs.append(float(res.stdout.split()[-1]))
        rows.append([label, secs[0], secs[1], load()])
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sites", default="campus:35,campus:50,block:35,block:50",
                    help="sample:range_m, comma separated")  # fmt: skip
    ap.add_argument("--helsinki", action="store_true", help="also Helsinki 300 m at range 30 m")
    ap.add_argument("--no-reference", action="store_true", help="skip the old implementation")
    ap.add_argument("--cold", action="store_true", help="also the numba compile times")
    args = ap.parse_args()
    t0 = time.perf_counter()
    rows = []
    for spec in args.sites.split(","):
        name, rng = spec.split(":")
        site = load_site(SAMPLES / f"{name}.geojson")
        rows.append(row(name, site, float(rng), not args.no_reference))
    if args.helsinki and HELSINKI.exists():
        site = load_site(HELSINKI, bbox=helsinki_bbox(300.0))
        rows.append(row("Helsinki 300 m", site, 30.0, not args.no_reference))
    head = ["site, range", "candidates", "sweep pairs", "pairs sharing wall", "pass (7)",
            "(2)-(6) s", "(9)-(10) s", "total s", "ref (2)-(6) s", "ref (9)-(10) s",
            "ref total s", "same edges", "load 1/5/15"]  # fmt: skip
    print(table(head, rows))
    if args.cold:
        print()
        print(table(["kernels", "cold-cache s", "warm-cache s", "load 1/5/15"], cold_rows()))
    print(f"\n{time.perf_counter() - t0:.0f} s in all", file=sys.stderr)


if __name__ == "__main__":
    main()
