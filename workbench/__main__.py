"""``python -m workbench [SITE] [--bbox ...] [--port 8080] [--host 127.0.0.1]``.

Serves the workbench for SITE (default: the campus sample) and prints its URL. It binds to
127.0.0.1 unless ``--host`` says otherwise, and then warns that anyone who can reach that
address can use it.
"""

from __future__ import annotations

import argparse
import ipaddress
import signal
import sys
import time
from pathlib import Path

from workbench.app import SAMPLES_DIR

DEFAULT_SITE = SAMPLES_DIR / "campus.geojson"


def parse_bbox(text: str) -> tuple[float, float, float, float]:
    """``minlon,minlat,maxlon,maxlat`` -> four floats (argparse type)."""
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--bbox must be four numbers minlon,minlat,maxlon,maxlat, got {text!r}"
        ) from None
    if len(vals) != 4:
        raise argparse.ArgumentTypeError(
            f"--bbox must be four numbers minlon,minlat,maxlon,maxlat, got {text!r}"
        )
    return vals  # type: ignore[return-value]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m workbench",
        description="Interactive scan-planning workbench (opens in the browser).",
    )
    p.add_argument(
        "site",
        nargs="?",
        default=str(DEFAULT_SITE),
        help="site file: GeoJSON or OpenStreetMap XML (.osm/.osm.gz/.osm.bz2); "
        "default: the campus sample",
    )
    p.add_argument(
        "--bbox",
        type=parse_bbox,
        default=None,
        help="boundary as WGS84 minlon,minlat,maxlon,maxlat (OSM sites)",
    )
    p.add_argument("--boundary", default=None, help="GeoJSON file with the boundary polygon")
    p.add_argument("--crs", default=None, help="metric CRS (default: the UTM zone of the site)")
    p.add_argument("--port", type=int, default=8080, help="HTTP port (default 8080)")
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to bind (default 127.0.0.1: this machine only)",
    )
    p.add_argument(
        "--time-limit-s",
        type=float,
        default=20.0,
        help="initial network solver time limit, seconds (default 20)",
    )
    return p


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from planner.errors import PlannerError
    from planner.site.model import load_site

    if not _is_loopback(args.host):
        print(
            f"warning: binding to {args.host}: anyone who can reach this address on the network "
            "can use the workbench (upload files, run plans). Use --host 127.0.0.1 to keep it "
            "on this machine.",
            file=sys.stderr,
        )
    t0 = time.perf_counter()
    try:
        site = load_site(Path(args.site), bbox=args.bbox, boundary=args.boundary, crs=args.crs)
    except PlannerError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    import viser

    from workbench.app import AppOptions, build_app

    server = viser.ViserServer(host=args.host, port=args.port, verbose=False)
    port = server.get_port()
    if port != args.port:
        print(f"note: port {args.port} is busy; using {port}.", file=sys.stderr)
    app = build_app(server, site, options=AppOptions(time_limit_s=args.time_limit_s))
    shown = "127.0.0.1" if args.host in ("0.0.0.0", "::") else args.host
    print(
        f"workbench: {site.name} ({len(site.buildings)} buildings, {site.crs}) ready in "
        f"{time.perf_counter() - t0:.1f} s",
        flush=True,
    )
    print(f"open http://{shown}:{port}  (Ctrl+C to stop)", flush=True)

    def stop(_signum: int, _frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)  # `kill` ends it as cleanly as Ctrl+C
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        app.close()
        server.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
