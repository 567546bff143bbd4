"""``python -m workbench [SITE] [--bbox ...] [--plan plan.json] [--port 8080] [--shared] ...``.

Serves the workbench for SITE (default: the campus sample) and prints its URL. Every browser
tab gets its own session unless ``--shared`` (one state for everyone). It binds to 127.0.0.1
unless ``--host`` says otherwise, and then warns that anyone who can reach that address can use
it. Bad options, an unusable address or port, and an unreadable site are one ``error:`` line
and exit code 2, never a traceback or a hang.
"""

from __future__ import annotations

import argparse
import ipaddress
import math
import signal
import socket
import sys
import time
from pathlib import Path
from typing import Any, NoReturn

from planner.cli.commands._common import bbox_arg as parse_bbox  # the planner's --bbox parser
from workbench.sites import SAMPLES_DIR

DEFAULT_SITE = SAMPLES_DIR / "campus.geojson"


def parse_port(text: str) -> int:
    """A TCP port 1..65535 (argparse type)."""
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"--port must be a number from 1 to 65535, got {text!r}")
    return port


def parse_seconds(text: str) -> float:
    """A positive, finite number of seconds (argparse type)."""
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(
            f"--time-limit-s must be a number of seconds > 0, got {text!r}"
        )
    return v


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"error: {message} (see python -m workbench --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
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
    p.add_argument("--port", type=parse_port, default=8080, help="HTTP port (default 8080)")
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to bind (default 127.0.0.1: this machine only)",
    )
    p.add_argument(
        "--time-limit-s",
        type=parse_seconds,
        default=20.0,
        help="initial network solver time limit, seconds (default 20)",
    )
    p.add_argument(
        "--shared",
        action="store_true",
        help="one state for everyone (e.g. a teacher projecting); default: every browser tab "
        "has its own site, parameters and plan",
    )
    p.add_argument(
        "--plan",
        default=None,
        help="open this plan.json instead of planning (a district plan from `planner plan "
        "SITE --tiles auto` opens tile by tile)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="planner processes shared by all tabs (default 2)",
    )
    return p


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_address(host: str, port: int) -> str | None:
    """Why ``host:port`` cannot be served (``None`` when it can be bound)."""
    if all(part.isdigit() for part in host.split(".")):  # looks numeric: no DNS look-up
        try:
            ipaddress.ip_address(host)
        except ValueError:
            return f"--host {host!r} is not an IP address (try 127.0.0.1 or 0.0.0.0)."
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError, ValueError):
        return f"--host {host!r} is not an address of this machine (try 127.0.0.1 or 0.0.0.0)."
    family, _, _, _, addr = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as s:
        try:
            s.bind(addr)
        except OSError as exc:
            if exc.errno in (98, 48):  # in use: viser moves on to the next free port
                return None
            return f"cannot listen on {host}:{port} ({exc.strerror or exc})."
    return None


def _read_plan(path: str | None, crs: str) -> tuple[dict[str, Any] | None, str | None]:
    """The ``--plan`` file (``None`` without one) and why it cannot be opened (or ``None``)."""
    if path is None:
        return None, None
    from planner.errors import PlannerError
    from planner.plan.planfile import read_plan

    try:
        plan = read_plan(path)
    except PlannerError as exc:
        return None, str(exc)
    if plan.crs != crs:
        return None, (
            f"the plan is in {plan.crs} but the site in {crs}: give the site the plan "
            "was made for (or its --crs)."
        )
    return plan.to_dict(), None  # the session keeps plans as the dicts make_plan returns


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from planner._stderr import filter_native_stderr
    from planner.errors import PlannerError
    from planner.site.model import load_site

    problem = check_address(args.host, args.port)
    if problem is not None:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    if args.workers is not None and args.workers < 1:
        print(f"error: --workers must be at least 1, got {args.workers}.", file=sys.stderr)
        return 2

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
    except Exception as exc:  # a malformed file the readers do not catch yet: still one line
        print(f"error: cannot read {args.site} as a site: {exc}", file=sys.stderr)
        return 2
    plan, why = _read_plan(args.plan, site.crs)
    if why is not None:
        print(f"error: {why}", file=sys.stderr)
        return 2
    filter_native_stderr()  # SCIP's harmless event-handler lines (workers inherit the filter)
    import viser

    from workbench.app import AppOptions, build_app
    from workbench.runner import DEFAULT_WORKERS

    try:
        server = viser.ViserServer(host=args.host, port=args.port, verbose=False)
    except (OSError, OverflowError, ValueError) as exc:
        print(
            f"error: cannot start the server on {args.host}:{args.port} ({exc}).", file=sys.stderr
        )
        return 2
    port = server.get_port()
    if port != args.port:
        print(f"note: port {args.port} is busy; using {port}.", file=sys.stderr)
    opts = AppOptions(
        time_limit_s=args.time_limit_s,
        shared=args.shared,
        workers=args.workers or DEFAULT_WORKERS,
        plan_on_start=plan is None,
    )
    try:
        app = build_app(server, site, options=opts, plan=plan)
    except PlannerError as exc:
        server.stop()
        print(f"error: {exc}", file=sys.stderr)
        return 2
    shown = "127.0.0.1" if args.host in ("0.0.0.0", "::") else args.host
    mode = "one shared session" if args.shared else "one session per browser tab"
    print(
        f"workbench: {site.name} ({len(site.buildings)} buildings, {site.crs}) ready in "
        f"{time.perf_counter() - t0:.1f} s; {mode}, {opts.workers} planner workers",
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
