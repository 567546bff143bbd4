"""The plan format (``scanplan.plan/1``, see ``shared/spec/plan-format.md``) and standpoint files.

:func:`plan_dict` assembles a plan from its parts, :func:`write_plan` / :func:`read_plan` store
and load it, :func:`read_standpoints` reads standpoints from CSV (``x,y`` in the site CRS or
``lon,lat``), GeoJSON points or a plan.json.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.errors import SiteFileError, SiteNotFoundError
from planner.params import PlanParameters
from planner.plan.evaluate import Evaluation
from planner.site.model import Site

FORMAT = "scanplan.plan/1"


def _r(x: float, nd: int = 3) -> float:
    return round(float(x), nd)


def coverage_json(ev: Evaluation) -> dict[str, Any]:
    """The plan's ``coverage`` object (plus ``coverage_pct``, ``coverage_pct_ignoring_slivers``
    and ``observable_length_m``)."""
    return {
        "wall_length_m": _r(ev.wall_length_m),
        "unobservable_length_m": _r(ev.unobservable_length_m),
        "unreachable_length_m": _r(ev.unreachable_length_m),
        "observable_length_m": _r(ev.observable_length_m),
        "covered_length_m": _r(ev.covered_length_m),
        "coverage_pct": _r(ev.coverage_pct, 2),
        "coverage_pct_ignoring_slivers": _r(ev.coverage_pct_ignoring_slivers, 2),
        "uncovered": [[_r(v) for v in row] for row in ev.uncovered],
        "ignored_slivers": {
            "count": int(ev.sliver_count),
            "length_m": _r(ev.sliver_length_m, 4),
            "segments": [[_r(v) for v in row] for row in ev.slivers],
        },
        "unobservable": [[_r(v) for v in row] for row in ev.unobservable],
        "unreachable": [[_r(v) for v in row] for row in ev.unreachable],
    }


def plan_dict(
    site: Site,
    params: PlanParameters,
    ev: Evaluation,
    *,
    solver: dict[str, Any],
    route: dict[str, Any] | None = None,
    timings_s: dict[str, float] | None = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Assemble a plan dict in the public format from an :class:`Evaluation` of its standpoints.

    ``overlap_edges`` and ``coverage`` come from the evaluation (the independent re-check), not
    from the solver.
    """
    lonlat = site.to_lonlat(ev.xy) if len(ev.xy) else np.zeros((0, 2))
    standpoints = [
        {
            "id": i,
            "x": _r(x),
            "y": _r(y),
            "lon": round(float(lon), 8),
            "lat": round(float(lat), 8),
        }
        for i, ((x, y), (lon, lat)) in enumerate(zip(ev.xy, lonlat, strict=True))
    ]
    edges = [
        {"a": int(a), "b": int(b), "overlap_m": _r(ev.overlap_m[a, b], 2)} for a, b in ev.edges
    ]
    out: dict[str, Any] = {
        "format": FORMAT,
        "crs": site.crs,
        "site": {"name": site.name, "source": site.source, "notes": list(site.notes)},
        "parameters": params.to_json(),
        "standpoints": standpoints,
        "overlap_edges": edges,
        "route": route,
        "coverage": coverage_json(ev),
        "network": {
            "connected": ev.connected,
            "components": [c.tolist() for c in ev.components],
            "clearance_violations": [
                {"id": int(i), "reason": r} for i, r in ev.clearance_violations
            ],
        },
        "solver": solver,
        "timings_s": {k: _r(v, 3) for k, v in (timings_s or {}).items()},
    }
    if extra:
        out.update(extra)
    return out


def write_plan(plan: dict[str, Any], path: str | Path) -> Path:
    """Write a plan as JSON (UTF-8, indented); creates parent folders."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(plan, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    return p


def read_plan(path: str | Path) -> dict[str, Any]:
    """Read and validate a plan.json (format, crs, standpoints)."""
    p = Path(path)
    if not p.exists():
        raise SiteNotFoundError(f"Plan file {str(p)!r} does not exist.")
    try:
        plan = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SiteFileError(f"Cannot read plan {str(p)!r}: {exc}.") from None
    if not isinstance(plan, dict) or plan.get("format") != FORMAT:
        raise SiteFileError(f'{str(p)!r} is not a plan file (expected "format": "{FORMAT}").')
    if not isinstance(plan.get("crs"), str) or not isinstance(plan.get("standpoints"), list):
        raise SiteFileError(f"{str(p)!r}: a plan needs 'crs' and a 'standpoints' list.")
    for i, s in enumerate(plan["standpoints"]):
        if not isinstance(s, dict) or not all(
            isinstance(s.get(k), (int, float)) for k in ("x", "y")
        ):
            raise SiteFileError(f"{str(p)!r}: standpoint {i} needs numeric 'x' and 'y'.")
    return plan


def _looks_lonlat(a: NDArray[np.float64]) -> bool:
    return bool(np.all(np.abs(a[:, 0]) <= 180) and np.all(np.abs(a[:, 1]) <= 90))


def read_standpoints(path: str | Path, site: Site) -> NDArray[np.float64]:
    """Standpoints from CSV, GeoJSON points or a plan.json, as site-CRS ``(k, 2)`` metres.

    CSV needs a header with ``x,y`` (site CRS metres) or ``lon,lat`` (WGS84). GeoJSON points are
    WGS84 (RFC 7946). A plan.json must be in the site's CRS (or its lon/lat are used).
    """
    p = Path(path)
    if not p.exists():
        raise SiteNotFoundError(f"Standpoint file {str(p)!r} does not exist.")
    try:
        text = p.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise SiteFileError(f"Cannot read {str(p)!r}: {exc}.") from None
    lower = p.name.lower()
    if lower.endswith((".json", ".geojson")):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise SiteFileError(f"{str(p)!r} is not valid JSON: {exc}.") from None
        if isinstance(data, dict) and data.get("format") == FORMAT:
            plan = read_plan(p)
            sps = plan["standpoints"]
            if plan["crs"] == site.crs or not sps:
                return np.array([[s["x"], s["y"]] for s in sps], float).reshape(-1, 2)
            if all("lon" in s and "lat" in s for s in sps):
                return site.from_lonlat(np.array([[s["lon"], s["lat"]] for s in sps], float))
            raise SiteFileError(
                f"{str(p)!r} is in {plan['crs']} but the site is in {site.crs}, and the plan has "
                "no lon/lat: re-plan with --crs or add lon/lat."
            )
        if isinstance(data, dict) and data.get("type") == "FeatureCollection":
            pts = []
            for i, f in enumerate(data.get("features") or []):
                g = (f or {}).get("geometry") or {}
                if g.get("type") == "Point":
                    pts.append(g.get("coordinates", [])[:2])
                elif g.get("type") == "MultiPoint":
                    pts.extend(c[:2] for c in g.get("coordinates", []))
                else:
                    continue
                if len(pts[-1]) != 2:
                    raise SiteFileError(f"{str(p)!r}: point feature {i} has bad coordinates.")
            if not pts:
                raise SiteFileError(f"{str(p)!r} has no Point features.")
            ll = np.array(pts, float)
            if not _looks_lonlat(ll):
                raise SiteFileError(f"{str(p)!r}: GeoJSON points must be WGS84 lon/lat (RFC 7946).")
            return site.from_lonlat(ll)
        raise SiteFileError(
            f"{str(p)!r} is neither a plan.json nor a GeoJSON FeatureCollection of points."
        )
    # CSV
    reader = csv.DictReader(io.StringIO(text))
    fields = [f.strip().lower() for f in (reader.fieldnames or [])]
    reader.fieldnames = fields
    if {"x", "y"} <= set(fields):
        keys, is_ll = ("x", "y"), False
    elif {"lon", "lat"} <= set(fields):
        keys, is_ll = ("lon", "lat"), True
    elif {"lng", "lat"} <= set(fields):
        keys, is_ll = ("lng", "lat"), True
    else:
        raise SiteFileError(
            f"{str(p)!r}: a standpoint CSV needs a header with x,y (site CRS {site.crs}, "
            f"metres) or lon,lat (WGS84); found {fields or 'no header'}."
        )
    rows = []
    for n, row in enumerate(reader, start=2):
        try:
            a, b = float(row[keys[0]]), float(row[keys[1]])
        except (TypeError, ValueError):
            raise SiteFileError(
                f"{str(p)!r} line {n}: {keys[0]},{keys[1]} must be numbers, got "
                f"{row.get(keys[0])!r},{row.get(keys[1])!r}."
            ) from None
        if not (math.isfinite(a) and math.isfinite(b)):
            raise SiteFileError(f"{str(p)!r} line {n}: coordinates must be finite.")
        rows.append((a, b))
    if not rows:
        raise SiteFileError(f"{str(p)!r} lists no standpoint.")
    arr = np.array(rows, float)
    if is_ll:
        if not _looks_lonlat(arr):
            raise SiteFileError(f"{str(p)!r}: lon/lat values out of range.")
        return site.from_lonlat(arr)
    return arr
