"""Helpers shared by the benchmark scripts (sites, timing, table printing)."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from planner._stderr import filter_native_stderr

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
SAMPLES = ROOT / "sample_sites"
filter_native_stderr()  # SCIP's two harmless native ERROR lines per solve

#: 300 m x 300 m around Helsinki's Kamppi/Kluuvi blocks (WGS84), the benchmark's large site.
HELSINKI = DATA / "osm" / "helsinki_centre_complete.osm.bz2"


def helsinki_bbox(size_m: float = 300.0) -> tuple[float, float, float, float]:
    import math

    lon, lat = 24.9445, 60.1700
    dlat = size_m / 2 / 111_320.0
    dlon = size_m / 2 / (111_320.0 * math.cos(math.radians(lat)))
    return (lon - dlon, lat - dlat, lon + dlon, lat + dlat)


def timed(fn: Callable[[], Any], repeat: int = 1) -> tuple[Any, float]:
    """Best wall-clock seconds of ``repeat`` runs, and the last result."""
    best = float("inf")
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return out, best


def table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A Markdown table (pastes straight into the README)."""

    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.3f}" if abs(v) < 100 else f"{v:.1f}"
        return str(v)

    cells = [[fmt(v) for v in r] for r in rows]
    widths = [max(len(h), *(len(c[i]) for c in cells)) for i, h in enumerate(headers)]
    line = lambda vals: "| " + " | ".join(v.ljust(w) for v, w in zip(vals, widths)) + " |"  # noqa: E731
    out = [line(headers), "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
    out += [line(c) for c in cells]
    return "\n".join(out)
