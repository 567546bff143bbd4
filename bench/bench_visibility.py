"""Benchmark: exact visibility + coverage + overlap, and the speed-up over brute force.

Run: ``.venv/bin/python bench/bench_visibility.py``. Prints a Markdown table.
Rows: the campus sample at the paper's parameters; Helsinki 300 m x 300 m (OSM) when
``../shared/data`` is present. The brute-force reference (dense ray sampling with shapely at
1 cm, :mod:`planner.coverage.reference`) is timed on a random sample of campus candidates and
compared per candidate with the exact kernel.
"""

from __future__ import annotations

import numpy as np
from _common import HELSINKI, SAMPLES, helsinki_bbox, table, timed

from planner.coverage.grid import build_candidates
from planner.coverage.pieces import build_coverage, cover_problem
from planner.coverage.visibility import compute_visibility
from planner.params import PlanParameters
from planner.site.model import load_site


def run_site(name: str, site, params: PlanParameters) -> list:
    cands = build_candidates(site, params)
    compute_visibility(site, cands.xy[:2], params)  # JIT warm-up (cached after first run)
    vis, t_vis = timed(lambda: compute_visibility(site, cands.xy, params), repeat=3)
    cov, t_cov = timed(lambda: build_coverage(site, params, cands, visibility=vis))
    prob, t_ov = timed(lambda: cover_problem(cov, params, n_walls=len(site.walls)))
    return [
        name,
        len(cands),
        len(site.walls),
        len(cov.piece_wall),
        cov.scan.shape[1],
        prob.n_candidates,
        t_vis,
        t_cov,
        t_ov,
        t_vis + t_cov + t_ov,
    ]


def speedup(site, params: PlanParameters, n_sample: int = 12) -> tuple[float, float, float]:
    from planner.coverage.reference import sampled_visibility

    cands = build_candidates(site, params)
    rng = np.random.default_rng(0)
    pick = rng.choice(len(cands), size=n_sample, replace=False)
    _, t_exact = timed(lambda: compute_visibility(site, cands.xy, params), repeat=3)
    per_exact = t_exact / len(cands)
    _, t_brute = timed(
        lambda: [sampled_visibility(site, cands.xy[i], params, step_m=0.01) for i in pick]
    )
    per_brute = t_brute / n_sample
    return per_brute, per_exact, per_brute / per_exact


def main() -> None:
    params = PlanParameters()
    campus = load_site(SAMPLES / "campus.geojson")
    rows = [run_site("campus (paper parameters)", campus, params)]
    rows.append(run_site("block sample", load_site(SAMPLES / "block.geojson"), params))
    if HELSINKI.exists():
        hel = load_site(HELSINKI, bbox=helsinki_bbox(300.0), max_range_m=params.max_range_m)
        rows.append(run_site("Helsinki 300 m x 300 m (OSM)", hel, params))
    else:
        print(f"(skipping Helsinki: {HELSINKI} not found)")
    print(table(
        ["site", "candidates", "wall edges", "pieces", "merged pieces", "undominated",
         "visibility s", "coverage s", "reduce+overlap s", "total s"],
        rows,
    ))  # fmt: skip
    per_brute, per_exact, ratio = speedup(campus, params)
    print()
    print(table(
        ["campus, per candidate", "brute force (1 cm rays) ms", "exact kernel ms", "speed-up"],
        [["all walls", per_brute * 1e3, per_exact * 1e3, f"{ratio:,.0f}x"]],
    ))  # fmt: skip


if __name__ == "__main__":
    main()
