"""Plain-language messages for the GUI (no viser).

The planner's messages are written for the command line (``--min-overlap-m``, "see --out") and
sometimes carry internals (piece and group counts, temporary paths). :func:`plain` rewrites
them for the workbench: flags become the names of the controls, temporary paths and internal
counts are dropped. :func:`check_summary` words an evaluation for the "Edit" panel, places as
wall numbers with lon/lat and lengths in metres.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any

import numpy as np

#: Command-line flag -> the workbench control that sets it.
FLAG_NAMES = {
    "--grid-step-m": "Grid step",
    "--min-range-m": "Min range",
    "--max-range-m": "Max range",
    "--max-incidence-deg": "Max incidence",
    "--min-overlap-m": "Min overlap",
    "--clearance-m": "Clearance",
    "--time-limit-s": "Time limit",
    "--objective": "Optimise for",
    "--scan-time-s": "Scan time per station",
    "--walk-speed-mps": "Walking speed",
    "--walk-model": "Walking paths",
    "--registrability length": "“Enough wall (min overlap)” in “Scans register when they share”",
    "--registrability": "Scans register when they share",
    "--min-constraint-m": "Min wall in the weaker direction",
    "--no-connectivity": "untick “Connected overlap graph”",
    "--open-route": "untick “Closed route”",
    "--crs": "a matching coordinate system",
    "--bbox": "a smaller area",
    "--boundary": "a boundary file",
}
_PATH = re.compile(r"'?(/tmp|/var/folders|/private/var)/[^\s',)]*'?")
_PHRASES = (
    (re.compile(r"\s*\((?:see|use) --out[^)]*\)"), ""),
    (re.compile(r"\s*see --out( / --json)?"), ""),
    (re.compile(r"\s*\(\d[\d,]* (?:target )?(?:wall )?pieces?[^)]*\)"), ""),
    (re.compile(r"\b\d[\d,]* (?:target )?wall pieces?\b"), "the walls"),
    (re.compile(r"\b\d[\d,]* (?:wall )?groups?\b"), "some walls"),
    (re.compile(r"\bmin_overlap_m\b"), "Min overlap"),
    (re.compile(r"\bmax_range_m\b"), "Max range"),
    (re.compile(r"\bmin_range_m\b"), "Min range"),
    (re.compile(r"\bgrid_step_m\b"), "Grid step"),
    (re.compile(r"\bmax_incidence_deg\b"), "Max incidence"),
    (re.compile(r"\bclearance_m\b"), "Clearance"),
    (re.compile(r"\btime_limit_s\b"), "Time limit"),
    (re.compile(r"\bscan_time_s\b"), "Scan time per station"),
    (re.compile(r"\bwalk_speed_mps\b"), "Walking speed"),
    (re.compile(r"\bmin_constraint_m\b"), "Min wall in the weaker direction"),
    (re.compile(r"\bwalk_model\b"), "Walking paths"),
    (re.compile(r"(?<!-)\bregistrability 'geometry'"), "“Walls facing two ways”"),
    (re.compile(r"(?<!-)\bregistrability\b"), "Scans register when they share"),
    (re.compile(r"with `register`"), "in “Inspect” (simulate and register)"),
)
_FLAG = re.compile(r"--[a-z][a-z0-9-]*")


def plain(text: object) -> str:
    """``text`` for the GUI: no command-line flags, temporary paths or internal counts."""
    out = _PATH.sub("the file", str(text))
    for pattern, repl in _PHRASES:
        out = pattern.sub(repl, out)
    for flag, name in sorted(FLAG_NAMES.items(), key=lambda kv: -len(kv[0])):
        out = out.replace(flag, name)
    out = _FLAG.sub("a setting", out)
    return re.sub(r"\s{2,}", " ", out).strip()


def metres(x: float) -> str:
    """A length for people: ``4 cm``, ``2.3 m``, ``140.2 m``."""
    if x <= 0.0:
        return "0 m"
    if x < 1.0:
        return f"{100 * x:.0f} cm"
    return f"{x:.1f} m"


def lonlat_text(lon: float, lat: float) -> str:
    """``7.10312° E, 50.73120° N``."""
    return f"{abs(lon):.5f}° {'E' if lon >= 0 else 'W'}, {abs(lat):.5f}° {'N' if lat >= 0 else 'S'}"


def check_summary(
    ev: Any,
    *,
    lonlat: Callable[[Any], np.ndarray],
    labels: list[str] | None = None,
    max_stretches: int = 5,
) -> str:
    """An evaluation (:class:`planner.plan.evaluate.Evaluation`) in words (Markdown lines).

    Parameters
    ----------
    ev : Evaluation
    lonlat : callable
        Site-CRS points (n, 2) -> WGS84 lon/lat (n, 2).
    labels : list of str, optional
        Name of each standpoint (default ``"standpoint i"``).
    max_stretches : int
        Longest uncovered stretches listed.
    """
    name = labels or [f"standpoint {i}" for i in range(len(ev.xy))]
    lines = [
        f"{len(ev.xy)} standpoints scan {ev.coverage_pct:.1f} % of the observable walls "
        f"({metres(ev.covered_length_m)} of {metres(ev.observable_length_m)}).",
    ]
    unc = np.asarray(ev.uncovered, float).reshape(-1, 4)
    if len(unc):
        length = np.hypot(unc[:, 2] - unc[:, 0], unc[:, 3] - unc[:, 1])
        lines.append(f"Not scanned: {metres(float(length.sum()))} of wall in {len(unc)} stretches.")
        top = np.argsort(-length)[:max_stretches]
        mid = lonlat((unc[top, :2] + unc[top, 2:]) / 2)
        for j, (lon, lat) in zip(top.tolist(), mid, strict=True):
            lines.append(
                f"· {metres(float(length[j]))} of wall {int(ev.uncovered_wall[j])} near "
                f"{lonlat_text(lon, lat)}"
            )
        if len(unc) > max_stretches:
            lines.append(f"· and {len(unc) - max_stretches} shorter ones (in the downloaded plan)")
    if ev.connected:
        lines.append("Every scan can be registered to its neighbours (one connected network).")
    else:
        groups = "; ".join(", ".join(name[i] for i in c.tolist()) for c in ev.components[:4])
        lines.append(
            f"The scans fall apart into {len(ev.components)} groups that cannot be registered "
            f"to each other: {groups}."
        )
    for i, why in ev.clearance_violations:
        lines.append(f"{name[i].capitalize()}: {why}.")
    return "  \n".join(lines)
