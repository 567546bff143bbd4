"""Benchmark: the paper's two stages (count) against the survey-time objective.

Run from the repository root: ``.venv/bin/python bench/bench_survey_time.py [--sites
square,campus,block,helsinki] [--time-limit-s 60] [--scan-time-s 120] [--walk-speed-mps 1]``.
Prints a Markdown table: stations, route length, survey time (scans + walking), the proven lower
bound on survey time, the gap and the seconds of each objective, on the same prepared geometry.

Rows: square at 10 m overlap (connected), campus with the paper's parameters (connected, 50 m),
block without connectivity (the paper's 50 m is infeasible there), Helsinki 300 m x 300 m
without connectivity (OSM, when ``../shared/data`` is present). The script fails if the
survey-time plan is ever slower than the two-stage plan.
"""

from __future__ import annotations

import argparse
import time

from _common import HELSINKI, SAMPLES, helsinki_bbox, table

from planner.params import PlanParameters
from planner.pipeline import make_plan, prepare
from planner.site.model import load_site

HEADERS = ("site", "objective", "stations", "route m", "survey min", "bound min", "gap %",
           "method", "seconds")  # fmt: skip

ROWS = {
    "square": ("square.geojson", {"min_overlap_m": 10.0}),
    "campus": ("campus.geojson", {}),
    "block": ("block.geojson", {"connectivity": False}),
    "helsinki": (None, {"connectivity": False}),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sites", default="square,campus,block,helsinki")
    ap.add_argument("--time-limit-s", type=float, default=60.0)
    ap.add_argument("--scan-time-s", type=float, default=120.0)
    ap.add_argument("--walk-speed-mps", type=float, default=1.0)
    args = ap.parse_args()
    rows = []
    for name in args.sites.split(","):
        fname, changes = ROWS[name]
        if fname is None:
            if not HELSINKI.exists():
                print(f"skipping {name}: {HELSINKI} not found")
                continue
            site = load_site(HELSINKI, bbox=helsinki_bbox(300.0))
        else:
            site = load_site(SAMPLES / fname)
        params = PlanParameters(
            scan_time_s=args.scan_time_s, walk_speed_mps=args.walk_speed_mps, **changes
        )
        prep = prepare(site, params)
        totals = {}
        for objective in ("count", "survey-time"):
            t = time.perf_counter()
            plan = make_plan(
                site, params.replace(objective=objective), prepared=prep,
                time_limit_s=args.time_limit_s,
            ).plan  # fmt: skip
            sec = time.perf_counter() - t
            st = plan["survey_time_s"]
            sv = plan["solver"].get("survey_time") or {}
            totals[objective] = st["total"]
            rows.append((
                name, objective, len(plan["standpoints"]), plan["route"]["length_m"],
                st["total"] / 60, sv["bound_s"] / 60 if sv else "",
                100 * sv["gap"] if sv else "", sv.get("method", "two-stage"), sec,
            ))  # fmt: skip
            print(table(HEADERS, rows[-1:]).splitlines()[-1], flush=True)
        if totals["survey-time"] > totals["count"] + 0.1:
            raise SystemExit(f"{name}: the survey-time plan is slower than the two-stage plan")
    print()
    print(table(HEADERS, rows))


if __name__ == "__main__":
    main()
