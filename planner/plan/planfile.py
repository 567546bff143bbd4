"""The plan format (``scanplan.plan/1``, see ``shared/spec/plan-format.md``) and standpoint files.

:func:`plan_dict` assembles a plan document (a dict) from its parts, :func:`write_plan` /
:func:`read_plan` store and load it (:func:`read_plan` returns the typed, validated
:class:`~planner.plan.model.Plan`), :func:`read_standpoints` reads standpoints from CSV
(``x,y`` in the site CRS or ``lon,lat``), GeoJSON points or a plan.json.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner._files import MAX_INPUT_BYTES, read_limited, write_json
from planner._validate import (
    check_lonlat,
    check_metric,
    coords_array,
    expect_dict,
    loads_json,
    read_json,
)
from planner.errors import InputFileError, InputNotFoundError
from planner.params import PlanParameters
from planner.plan.evaluate import Evaluation
from planner.plan.model import FORMAT, Plan
from planner.site.model import Site

__all__ = [
    "FORMAT",
    "Plan",
    "coverage_json",
    "plan_dict",
    "read_plan",
    "read_standpoints",
    "write_plan",
]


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
    network: dict[str, Any] = {
        "connected": ev.connected,
        "components": [c.tolist() for c in ev.components],
        "clearance_violations": [{"id": int(i), "reason": r} for i, r in ev.clearance_violations],
    }
    lg = ev.links
    if lg is not None:  # each link's shared-wall geometry (planner.plan.links)
        for j, e in enumerate(edges):
            e["constraint_m"] = _r(lg.constraint_m[j], 2)
            e["rotation_m"] = _r(lg.rotation_m[j], 2)
            e["ground_m2"] = _r(lg.ground_m2[j], 1)
            e["slide_bearing_deg"] = _r(lg.slide_bearing_deg[j], 1)
            e["pose_fixed"] = bool(lg.pose_fixed[j])
        network["rigid_groups"] = [g.tolist() for g in lg.rigid_groups]
    out: dict[str, Any] = {
        "format": FORMAT,
        "crs": site.crs,
        "site": {"name": site.name, "source": site.source, "notes": list(site.notes)},
        "parameters": params.to_json(),
        "standpoints": standpoints,
        "overlap_edges": edges,
        "route": route,
        "coverage": coverage_json(ev),
        "network": network,
        "solver": solver,
        "timings_s": {k: _r(v, 3) for k, v in (timings_s or {}).items()},
    }
    if extra:
        out.update(extra)
    return out


def write_plan(plan: Plan | dict[str, Any], path: str | Path) -> Path:
    """Write a plan (a :class:`Plan` or a plan dict) as strict JSON (UTF-8, indented),
    atomically; creates parent folders. A :class:`Plan` is written as :meth:`Plan.to_dict`.

    Raises
    ------
    OutputFileError
        The path cannot be written, or the plan holds a NaN/infinite number (nothing written).
    """
    doc = plan.to_dict() if isinstance(plan, Plan) else plan
    return write_json(path, doc, what="plan file")


def read_plan(path: str | Path, *, max_input_bytes: int = MAX_INPUT_BYTES) -> Plan:
    """Read and validate a plan.json: the one plan reader of check, export, simulate, register,
    the HTML page, the workbench and the notebooks.

    Strict JSON, then :meth:`Plan.from_dict` (the validation rules are listed there).

    Raises
    ------
    InputNotFoundError, InputFileError, InputTooLargeError
    """
    p = Path(path)
    if not p.exists():
        raise InputNotFoundError(f"Plan file {str(p)!r} does not exist. Check the path.")
    data = read_json(p, what="plan file", max_bytes=max_input_bytes)
    return Plan.from_dict(data, f"Plan {str(p)!r}")


def read_standpoints(
    path: str | Path, site: Site, *, max_input_bytes: int = MAX_INPUT_BYTES
) -> NDArray[np.float64]:
    """Standpoints from CSV, GeoJSON points or a plan.json, as site-CRS ``(k, 2)`` metres
    (:func:`read_standpoint_source` without the plan)."""
    return read_standpoint_source(path, site, max_input_bytes=max_input_bytes)[0]


def read_standpoint_source(
    path: str | Path, site: Site, *, max_input_bytes: int = MAX_INPUT_BYTES
) -> tuple[NDArray[np.float64], Plan | None]:
    """Standpoints from CSV, GeoJSON points or a plan.json, as site-CRS ``(k, 2)`` metres, and
    the :class:`Plan` when the file is one (else ``None``).

    CSV needs a header with ``x,y`` (site CRS metres) or ``lon,lat`` (WGS84). GeoJSON points are
    WGS84 (RFC 7946). A plan.json must be in the site's CRS (or its lon/lat are used). Every
    coordinate must be a finite number (WGS84 ones in range).

    Raises
    ------
    InputNotFoundError, InputFileError, InputTooLargeError, CRSError
    """
    p = Path(path)
    if not p.exists():
        raise InputNotFoundError(f"Standpoint file {str(p)!r} does not exist. Check the path.")
    raw = read_limited(p, max_bytes=max_input_bytes, what="standpoint file")
    where = f"Standpoint file {str(p)!r}"
    plan = None
    if p.name.lower().endswith((".json", ".geojson")):
        data = loads_json(raw, where)
        if isinstance(data, dict) and "format" in data:  # a plan (from_dict says if not ours)
            plan = Plan.from_dict(data, where)
            xy = _plan_xy(plan, site)
        else:
            xy = _standpoints_geojson(data, where, site)
    else:
        try:
            text = raw.decode("utf-8-sig")
        except UnicodeDecodeError as exc:
            raise InputFileError(f"{where} is not UTF-8 text ({exc.reason}).") from None
        xy = _standpoints_csv(text, where, site)
    return check_metric(xy, where), plan


def _plan_xy(plan: Plan, site: Site) -> NDArray[np.float64]:
    """The plan's standpoints in the site's CRS (through ``lon, lat`` from another CRS)."""
    if plan.crs == site.crs or not plan.n_standpoints:
        return np.array(plan.xy)
    return site.from_lonlat(np.array(plan.lonlat))


def _standpoints_geojson(data: Any, where: str, site: Site) -> NDArray[np.float64]:
    if isinstance(data, dict) and data.get("type") == "FeatureCollection":
        feats = data.get("features")
        if not isinstance(feats, list):
            raise InputFileError(f"{where}: 'features' must be a list.")
        pts: list[NDArray[np.float64]] = []
        for i, f in enumerate(feats):
            at = f"{where}: feature {i}"
            g = expect_dict(expect_dict(f, at).get("geometry"), f"{at} geometry")
            if g.get("type") == "Point":
                pts.append(coords_array([g.get("coordinates")], f"{at} Point"))
            elif g.get("type") == "MultiPoint":
                pts.append(coords_array(g.get("coordinates"), f"{at} MultiPoint"))
        if not pts or not sum(len(a) for a in pts):
            raise InputFileError(f"{where} has no Point features.")
        ll = check_lonlat(np.concatenate(pts), where)
        return site.from_lonlat(ll)
    raise InputFileError(
        f"{where} is neither a plan.json nor a GeoJSON FeatureCollection of points."
    )


def _standpoints_csv(text: str, where: str, site: Site) -> NDArray[np.float64]:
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
        raise InputFileError(
            f"{where}: a standpoint CSV needs a header with x,y (site CRS {site.crs}, "
            f"metres) or lon,lat (WGS84); found {fields[:10] or 'no header'}."
        )
    rows = []
    try:
        for n, row in enumerate(reader, start=2):
            try:
                a, b = float(row[keys[0]]), float(row[keys[1]])
            except (TypeError, ValueError):
                raise InputFileError(
                    f"{where} line {n}: {keys[0]},{keys[1]} must be numbers, got "
                    f"{str(row.get(keys[0]))[:40]!r},{str(row.get(keys[1]))[:40]!r}."
                ) from None
            if not (math.isfinite(a) and math.isfinite(b)):
                raise InputFileError(f"{where} line {n}: coordinates must be finite.")
            rows.append((a, b))
    except csv.Error as exc:
        raise InputFileError(f"{where} is not a readable CSV file ({exc}).") from None
    if not rows:
        raise InputFileError(f"{where} lists no standpoint.")
    arr = np.array(rows, float)
    if is_ll:
        return site.from_lonlat(check_lonlat(arr, where))
    return arr
