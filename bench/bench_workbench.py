"""Server-side speed of the workbench on the campus sample (prints a Markdown table).

Targets (issue 5): one drag update (visibility of the moved standpoint + wall colours + overlap
edges) <= 30 ms; a full re-plan after a slider change <= 3 s; first page shown <= 5 s after
start. Measured:

* **first page**: ``python -m workbench sample_sites/campus.geojson`` started as a subprocess;
  time until it prints its URL, until it answers HTTP, and (with Debian's chromium) until the
  GUI is visible in a headless browser (the browser is launched beforehand, not counted);
* **drag update**: :meth:`workbench.app.App.move_standpoint` on the planned standpoints (the
  exact intervals of the moved standpoint, wall colouring, overlap edges, its viewshed, and the
  scene messages), with no browser and with one browser connected;
* **re-plan**: setting a slider from Python (as a browser would) until the new plan is in the
  scene: debounce + worker process (prepare when the geometry changes, network, route) +
  applying the result;
* **viewshed**: :func:`planner.coverage.viewshed.viewshed` per standpoint.

Usage: ``.venv/bin/python bench/bench_workbench.py [--drags 200] [--no-browser]``
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import ROOT, SAMPLES, table, timed

from workbench.screenshot import CHROMIUM, FLAGS


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def first_page(site: Path, browser_ctx: object | None) -> dict[str, float]:
    """Seconds from process start to: URL printed, HTTP answered, GUI visible in chromium."""
    port = free_port()
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "workbench", str(site), "--port", str(port)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    out: dict[str, float] = {}
    try:
        line = ""
        while "open http" not in line:
            line = proc.stdout.readline()
            if not line and proc.poll() is not None:
                raise RuntimeError("python -m workbench exited before serving")
        out["url printed"] = time.perf_counter() - t0
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=30) as r:
            r.read()
        out["HTTP answered"] = time.perf_counter() - t0
        if browser_ctx is not None:
            page = browser_ctx.new_page()
            page.goto(f"http://127.0.0.1:{port}")
            page.get_by_text("Scan-planning workbench").wait_for(timeout=60_000)
            out["GUI visible in chromium"] = time.perf_counter() - t0
            page.get_by_text("Plan ready").first.wait_for(timeout=300_000)
            out["first plan shown in chromium"] = time.perf_counter() - t0
            page.close()
    finally:
        proc.terminate()
        proc.wait(10)
    return out


def drag_times(app, n: int, seed: int = 0) -> np.ndarray:
    """Seconds of ``n`` live drag updates of random standpoints by small random steps."""
    rng = np.random.default_rng(seed)
    base = app.standpoints.xy.copy()
    out = np.empty(n)
    for k in range(n):
        i = int(rng.integers(len(base)))
        out[k] = app.move_standpoint(i, base[i] + rng.uniform(-3, 3, 2))
    app.discard_edits()
    return out


def replan_seconds(app, name: str, value: float) -> float:
    t = time.perf_counter()
    if name in app.gui.params:
        app.gui.params[name].value = value
    else:
        getattr(app.gui, name).value = value
    time.sleep(0.05)
    if not app.wait_idle(600):
        raise RuntimeError(f"re-plan after {name} = {value} did not finish in 600 s")
    return time.perf_counter() - t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drags", type=int, default=200)
    ap.add_argument("--no-browser", action="store_true")
    args = ap.parse_args()

    from planner.coverage.viewshed import occluder_index, viewshed
    from planner.site.model import load_site
    from workbench.app import AppOptions, running_app

    site_path = SAMPLES / "campus.geojson"
    rows: list[list[object]] = []
    pw = ctx = None
    profile = tempfile.TemporaryDirectory()
    if CHROMIUM.exists() and not args.no_browser:
        from playwright.sync_api import sync_playwright

        pw = sync_playwright().start()
        ctx = pw.chromium.launch_persistent_context(
            profile.name,
            headless=True,
            executable_path=str(CHROMIUM),
            args=FLAGS,
            viewport={"width": 960, "height": 600},
        )
    try:
        for what, secs in first_page(site_path, ctx).items():
            target = "≤ 5 s" if what in ("GUI visible in chromium", "HTTP answered") else ""
            rows.append([f"first page: {what}", f"{secs:.2f} s", target])

        site = load_site(site_path)
        opts = AppOptions(backend="process", time_limit_s=20.0)
        t = time.perf_counter()
        with running_app(site, options=opts) as app:
            if not app.wait_idle(600):
                raise RuntimeError("the initial campus plan did not arrive within 600 s")
            rows.append(
                [
                    f"initial plan in the app ({len(app.standpoints)} standpoints)",
                    f"{time.perf_counter() - t:.2f} s",
                    "",
                ]
            )
            drag_times(app, 10)  # warm-up (numba dispatch, first messages)
            d = drag_times(app, args.drags) * 1000
            rows.append(
                [
                    f"drag update, no browser (median / p95 / max of {args.drags})",
                    f"{np.median(d):.1f} / {np.percentile(d, 95):.1f} / {d.max():.1f} ms",
                    "≤ 30 ms",
                ]
            )
            if ctx is not None:
                page = ctx.new_page()
                page.goto(f"http://127.0.0.1:{app.server.get_port()}")
                page.get_by_text("Scan-planning workbench").wait_for(timeout=60_000)
                page.evaluate("() => 1")
                d = drag_times(app, args.drags, seed=1) * 1000
                rows.append(
                    [
                        f"drag update, 1 browser (median / p95 / max of {args.drags})",
                        f"{np.median(d):.1f} / {np.percentile(d, 95):.1f} / {d.max():.1f} ms",
                        "≤ 30 ms",
                    ]
                )
                page.close()  # software WebGL would compete with the planner for the 2 cores
            for name, value, label in (
                ("min_overlap_m", 45.0, "min overlap 50 → 45 m (solve only)"),
                ("connectivity", False, "connectivity off"),
                ("connectivity", True, "connectivity on again"),
                ("min_overlap_m", 30.0, "min overlap 45 → 30 m (solve only)"),
                ("max_incidence_deg", 65.0, "max incidence 70 → 65° (new geometry)"),
                ("grid_step_m", 2.0, "grid step 1.5 → 2.0 m (new geometry)"),
            ):
                gen = app.plan_generation
                secs = replan_seconds(app, name, value)
                if app.plan_generation == gen:  # infeasible or failed: the message, shortened
                    note = (app.last_error or "no new plan").split(". ")[0]
                else:
                    tm = app.plan["timings_s"]
                    note = (
                        f"{app.plan['solver']['status']}, {len(app.standpoints)} standpoints; "
                        f"network solve {tm.get('network', 0):.2f} s"
                    )
                rows.append([f"re-plan after slider: {label} ({note})", f"{secs:.2f} s", "≤ 3 s"])
            idx = occluder_index(site)
            xy = app.standpoints.xy
            p = app.live_params
            _, secs = timed(
                lambda: [
                    viewshed(
                        site, q, max_range_m=p.max_range_m, min_range_m=p.min_range_m, index=idx
                    )
                    for q in xy
                ],
                repeat=5,
            )
            rows.append(["viewshed per standpoint", f"{1000 * secs / len(xy):.2f} ms", "< 5 ms"])
    finally:
        if ctx is not None:
            ctx.close()
        if pw is not None:
            pw.stop()
        profile.cleanup()
    print(table(["campus sample (server side)", "measured", "target"], rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
