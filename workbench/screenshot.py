"""Take the README screenshot: ``python -m workbench.screenshot [SITE] [--out PNG]``.

Serves the workbench for SITE (default: the campus sample), waits for the plan, points the
camera at the site, shows the selected standpoint's viewshed and takes a screenshot with
Debian's chromium (headless, software WebGL; flags from ``shared/notes/viser-testing.md``).
"""

from __future__ import annotations

import argparse
import contextlib
import tempfile
import time
from pathlib import Path

from workbench.app import SAMPLES_DIR

#: Debian's chromium, and the flags that give WebGL 2 through SwiftShader on these machines
#: (``shared/notes/viser-testing.md``); the e2e tests and the benchmark use them too.
CHROMIUM = Path("/usr/bin/chromium")
FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]


def take(
    site_path: Path,
    out: Path,
    *,
    width: int = 1400,
    height: int = 860,
    chromium: Path = Path("/usr/bin/chromium"),
    select: int = 0,
) -> Path:
    """Serve ``site_path``, wait for its plan and save a screenshot to ``out``."""
    import numpy as np
    from playwright.sync_api import sync_playwright

    from planner.site.model import load_site
    from workbench import scene as sc
    from workbench.app import AppOptions, running_app

    site = load_site(site_path)
    with running_app(site, options=AppOptions(time_limit_s=60.0)) as app:
        if not app.wait_idle(900) or app.plan is None:
            raise RuntimeError(f"no plan for {site_path}: {app.last_error}")
        app.select(min(select, len(app.standpoints) - 1))
        with sync_playwright() as pw, tempfile.TemporaryDirectory() as profile:
            ctx = pw.chromium.launch_persistent_context(
                profile,
                headless=True,
                executable_path=str(chromium),
                args=FLAGS,
                viewport={"width": width, "height": height},
            )
            page = ctx.new_page()
            page.goto(f"http://127.0.0.1:{app.server.get_port()}")
            page.get_by_text("Plan ready").first.wait_for(timeout=120_000)
            page.evaluate("() => 1")
            client = next(iter(app.server.get_clients().values()))
            eye, target = sc.camera_pose(app.site, app.frame)
            # shift the view left so the GUI panel on the right does not hide the site
            minx, _, maxx, _ = app.site.boundary.bounds
            shift = np.array([0.18 * (maxx - minx), 0.0, 0.0])
            client.camera.position = tuple(eye + shift)
            client.camera.look_at = tuple(target + shift)
            close = page.locator("button.mantine-Notification-closeButton")
            for _ in range(10):  # closing one notification re-indexes the rest
                if close.count() == 0:
                    break
                with contextlib.suppress(Exception):
                    close.first.click(timeout=5_000)
            time.sleep(4.0)
            page.evaluate(  # notifications shown meanwhile (e.g. the software-WebGL notice)
                "() => document.querySelectorAll('.mantine-Notification-root')"
                ".forEach(e => { e.style.display = 'none'; })"
            )
            page.evaluate("() => 1")
            out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(out))
            ctx.close()
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m workbench.screenshot", description=__doc__)
    p.add_argument("site", nargs="?", default=str(SAMPLES_DIR / "campus.geojson"))
    p.add_argument("--out", default="docs/screenshot.png")
    p.add_argument("--width", type=int, default=1400)
    p.add_argument("--height", type=int, default=860)
    args = p.parse_args(argv)
    path = take(Path(args.site), Path(args.out), width=args.width, height=args.height)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
