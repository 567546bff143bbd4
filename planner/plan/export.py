"""Export a plan (``plan.json``) for the field: GeoJSON, CSV waypoints and GPX.

* **GeoJSON** (RFC 7946, WGS84): every standpoint as a Point numbered by its visit, the route as
  a LineString (the walkable polyline), and every overlap edge as a LineString.
* **CSV**: one row per waypoint in visiting order (``order`` is the 1-based visit number; a
  closed route ends with a row back at the start): ``order, id, lon, lat, x, y, leg_length_m,
  cumulative_m`` (lengths walked along the route polyline, metres), plus ``route`` (1-based part
  number, for plans with one route per reachable group).
* **GPX 1.1** (written with :mod:`xml.etree`): the standpoints as ``wpt``, the route as a ``rte``
  of those waypoints in visiting order (what field GPS apps navigate), and the walkable polyline
  as a ``trk`` so the app can draw the real path around the buildings.

The plan is read with :func:`planner.plan.planfile.read_plan` (the one plan reader: strict
JSON, ``"format": "scanplan.plan/1"`` required; ``shared/spec/plan-format.md``): ``crs``,
``standpoints`` (``id, x, y`` and optionally ``lon, lat``), ``overlap_edges`` (``a, b,
overlap_m``) and ``route`` (``order, closed, length_m, polyline``; may be ``null``; one route
per reachable group is either a list of such objects or an object with a ``groups`` list of
them). Site coordinates are converted to WGS84 with pyproj from the plan's ``crs``.
"""

from __future__ import annotations

import csv
import io
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyproj
from numpy.typing import NDArray

from planner._files import check_writable, dumps_json, write_text
from planner._validate import json_int
from planner.errors import CRSError, InputFileError
from planner.plan.planfile import check_plan, read_plan

GPX_NS = "http://www.topografix.com/GPX/1/1"
XSI_NS = "http://www.w3.org/2001/XMLSchema-instance"
GPX_SCHEMA = "http://www.topografix.com/GPX/1/1 http://www.topografix.com/GPX/1/1/gpx.xsd"
#: Decimal places of WGS84 degrees written (8 decimals is about 1 mm).
LONLAT_DECIMALS = 8
#: A route polyline passes through a standpoint when a vertex is this close (metres); plans
#: round coordinates to millimetres or centimetres.
VISIT_TOL_M = 0.02
CSV_COLUMNS = (
    "order",
    "id",
    "lon",
    "lat",
    "x",
    "y",
    "leg_length_m",
    "cumulative_m",
    "route",
)


@dataclass(frozen=True, slots=True, eq=False)
class RoutePart:
    """One route of a plan, resolved against its standpoints.

    Attributes
    ----------
    ids : ndarray, shape (w,), int64
        Standpoint id of each waypoint in visiting order (a closed route repeats the start).
    rows : ndarray, shape (w,), int64
        Index of each waypoint in the plan's ``standpoints`` list.
    cumulative_m : ndarray, shape (w,)
        Distance walked along the polyline when each waypoint is reached, metres.
    polyline_xy : ndarray, shape (m, 2)
        The walkable polyline, site CRS metres.
    closed : bool
    length_m : float
        The plan's ``route.length_m``.
    """

    ids: NDArray[np.int64]
    rows: NDArray[np.int64]
    cumulative_m: NDArray[np.float64]
    polyline_xy: NDArray[np.float64]
    closed: bool
    length_m: float


@dataclass(frozen=True, slots=True, eq=False)
class PlanView:
    """What the exporters need from a plan, validated.

    Attributes
    ----------
    crs : str
    ids : ndarray, shape (k,), int64
    xy : ndarray, shape (k, 2)
        Standpoints, site CRS metres.
    lonlat : ndarray, shape (k, 2)
        Standpoints, WGS84 degrees.
    edges : list of (int, int, float)
        Overlap edges ``(a, b, overlap_m)`` by standpoint id.
    routes : list of RoutePart
    name : str
    transformer : pyproj.Transformer
        Site CRS -> WGS84 (``always_xy``).
    """

    crs: str
    ids: NDArray[np.int64]
    xy: NDArray[np.float64]
    lonlat: NDArray[np.float64]
    edges: list[tuple[int, int, float]]
    routes: list[RoutePart]
    name: str
    transformer: pyproj.Transformer

    def to_lonlat(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """Site CRS metres -> WGS84 ``(lon, lat)``; shape (n, 2) in and out."""
        return _transform(self.transformer, xy)

    def visit_of(self) -> dict[int, int]:
        """1-based visit number of each standpoint id (first route that visits it)."""
        out: dict[int, int] = {}
        for part in self.routes:
            n = len(part.ids) - (1 if part.closed and len(part.ids) > 1 else 0)
            for i, sid in enumerate(part.ids[:n].tolist()):
                out.setdefault(int(sid), i + 1)
        return out


def _transform(transformer: pyproj.Transformer, xy: NDArray[np.float64]) -> NDArray[np.float64]:
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if len(xy) == 0:
        return np.zeros((0, 2))
    lon, lat = transformer.transform(xy[:, 0], xy[:, 1])
    out = np.stack([lon, lat], axis=1)
    if not np.isfinite(out).all():
        raise CRSError("Some plan coordinates cannot be converted to WGS84: check the plan's crs.")
    return out


# --------------------------------------------------------------------------------------------
# Reading and validating the plan
# --------------------------------------------------------------------------------------------


def _num(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputFileError(f"Plan: {what} must be a finite number, got {value!r}.")
    return float(value)


def _xy_array(value: Any, what: str) -> NDArray[np.float64]:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputFileError(f"Plan: {what} must be a list of [x, y] pairs.") from None
    if a.ndim != 2 or a.shape[1] != 2 or not np.isfinite(a).all():
        raise InputFileError(f"Plan: {what} must be a list of finite [x, y] pairs.")
    return a


def plan_view(plan: dict[str, Any], *, name: str = "plan") -> PlanView:
    """Validate a plan dict and resolve its routes against the standpoints.

    Raises
    ------
    InputFileError
        A required field is missing or malformed, or a route polyline does not pass through
        the standpoints of its ``order``.
    CRSError
        ``crs`` is unknown.
    """
    for key in ("crs", "standpoints"):
        if key not in plan:
            raise InputFileError(f"Plan has no {key!r} field (see plan-format.md).")
    try:
        transformer = pyproj.Transformer.from_crs(str(plan["crs"]), "EPSG:4326", always_xy=True)
    except pyproj.exceptions.CRSError:
        raise CRSError(f"Plan crs {plan['crs']!r} is not a known CRS.") from None
    id_arr, xy_arr = _standpoints(plan["standpoints"])
    row_of = {int(sid): r for r, sid in enumerate(id_arr)}
    edges = _edges(plan.get("overlap_edges") or [], row_of)
    raw_routes = _raw_routes(plan.get("route"))
    lonlat = _transform(transformer, xy_arr)
    routes = [_route_part(r, j, row_of, xy_arr) for j, r in enumerate(raw_routes)]
    return PlanView(str(plan["crs"]), id_arr, xy_arr, lonlat, edges, routes, name, transformer)


def _standpoints(sps: Any) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Ids and coordinates of a plan's ``standpoints`` list (validated)."""
    if not isinstance(sps, list):
        raise InputFileError("Plan: 'standpoints' must be a list.")
    ids, xy = [], []
    for i, sp in enumerate(sps):
        if not isinstance(sp, dict) or not {"id", "x", "y"} <= set(sp):
            raise InputFileError(f"Plan: standpoint {i} must have 'id', 'x' and 'y'.")
        ids.append(json_int(sp["id"], f"Plan: standpoint {i} id"))
        xy.append((_num(sp["x"], f"standpoint {i} x"), _num(sp["y"], f"standpoint {i} y")))
    if len(set(ids)) != len(ids):
        raise InputFileError("Plan: standpoint ids must be unique.")
    return np.array(ids, dtype=np.int64), np.array(xy, dtype=float).reshape(-1, 2)


def _edges(raw_edges: Any, row_of: dict[int, int]) -> list[tuple[int, int, float]]:
    """A plan's ``overlap_edges`` as (a, b, overlap_m), both ends standpoint ids (validated)."""
    if not isinstance(raw_edges, list):
        raise InputFileError("Plan: 'overlap_edges' must be a list.")
    edges = []
    for j, e in enumerate(raw_edges):
        at = f"Plan: overlap edge {j}"
        if not isinstance(e, dict):
            raise InputFileError(f"{at} must be an object with 'a', 'b' and 'overlap_m'.")
        a, b = json_int(e.get("a"), f"{at} a"), json_int(e.get("b"), f"{at} b")
        if a not in row_of or b not in row_of:
            raise InputFileError(f"{at} ({a}-{b}) does not join two standpoint ids.")
        edges.append((a, b, _num(e.get("overlap_m", 0.0), "overlap_m")))
    return edges


def _raw_routes(raw: Any) -> list[Any]:
    """The route objects of a plan: none, one, or one per reachable group."""
    if raw is None:
        return []
    if isinstance(raw, list):
        return raw
    if isinstance(raw, dict) and isinstance(raw.get("groups"), list):
        return raw["groups"]  # one route per reachable group (--split-unreachable)
    return [raw]


def _route_part(route: Any, j: int, row_of: dict[int, int], xy: NDArray[np.float64]) -> RoutePart:
    where = f"route {j}" if j else "route"
    if not isinstance(route, dict) or not {"order", "closed", "polyline"} <= set(route):
        raise InputFileError(f"Plan: {where} must have 'order', 'closed' and 'polyline'.")
    order = route["order"]
    if not isinstance(order, list) or not order:
        raise InputFileError(f"Plan: {where}.order must be a non-empty list of standpoint ids.")
    order = [json_int(o, f"Plan: {where}.order[{k}]") for k, o in enumerate(order)]
    if any(o not in row_of for o in order):
        raise InputFileError(f"Plan: {where}.order names an id that is not a standpoint.")
    closed = route["closed"]
    if not isinstance(closed, bool):
        raise InputFileError(
            f"Plan: {where}.closed must be true or false (JSON booleans), got {closed!r}."
        )
    poly = _xy_array(route["polyline"], f"{where}.polyline")
    if len(poly) == 0:
        raise InputFileError(f"Plan: {where}.polyline is empty.")
    seq = list(order) + ([order[0]] if closed and len(order) > 1 else [])
    rows = np.array([row_of[o] for o in seq], dtype=np.int64)
    seg = np.hypot(*np.diff(poly, axis=0).T) if len(poly) > 1 else np.zeros(0)
    cum_vertex = np.concatenate([[0.0], np.cumsum(seg)])
    cum = np.zeros(len(rows))
    cur = 0
    for w, r in enumerate(rows):  # each waypoint is a polyline vertex at or after the last one
        d = np.hypot(*(poly[cur:] - xy[r]).T)
        hit = np.flatnonzero(d <= VISIT_TOL_M)
        if w == len(rows) - 1 and closed and len(rows) > 1:
            hit = hit[-1:]  # the return to the start is the polyline's end
        if len(hit) == 0:
            raise InputFileError(
                f"Plan: {where}.polyline does not pass through standpoint {seq[w]} at "
                f"({xy[r, 0]:.3f}, {xy[r, 1]:.3f}) after the previous waypoint (tolerance "
                f"{VISIT_TOL_M} m)."
            )
        cur += int(hit[0])
        cum[w] = cum_vertex[cur]
    length = _num(route.get("length_m", cum_vertex[-1]), f"{where}.length_m")
    return RoutePart(np.array(seq, dtype=np.int64), rows, cum, poly, closed, length)


# --------------------------------------------------------------------------------------------
# Writers
# --------------------------------------------------------------------------------------------


def _ll(p: NDArray[np.float64]) -> list[list[float]]:
    return np.round(np.atleast_2d(p), LONLAT_DECIMALS).tolist()


def plan_to_geojson(view: PlanView) -> dict[str, Any]:
    """GeoJSON FeatureCollection (WGS84): numbered standpoints, routes, overlap edges."""
    visit = view.visit_of()
    feats: list[dict[str, Any]] = []
    for sid, (x, y), ll in zip(view.ids.tolist(), view.xy, view.lonlat, strict=True):
        v = visit.get(int(sid))
        feats.append(
            {
                "type": "Feature",
                "properties": {
                    "kind": "standpoint",
                    "id": int(sid),
                    "visit": v,
                    "label": str(v if v is not None else sid),
                    "x": float(x),
                    "y": float(y),
                },
                "geometry": {"type": "Point", "coordinates": _ll(ll)[0]},
            }
        )
    for j, part in enumerate(view.routes):
        ll = view.to_lonlat(part.polyline_xy)
        if len(ll) == 1:
            ll = np.vstack([ll, ll])  # a one-standpoint route: a LineString needs 2 positions
        feats.append(
            {
                "type": "Feature",
                "properties": {
                    "kind": "route",
                    "part": j + 1,
                    "closed": part.closed,
                    "length_m": part.length_m,
                    "order": part.ids.tolist(),
                },
                "geometry": {"type": "LineString", "coordinates": _ll(ll)},
            }
        )
    row_of = {int(s): r for r, s in enumerate(view.ids.tolist())}
    for a, b, ov in view.edges:
        feats.append(
            {
                "type": "Feature",
                "properties": {"kind": "overlap_edge", "a": a, "b": b, "overlap_m": ov},
                "geometry": {
                    "type": "LineString",
                    "coordinates": _ll(view.lonlat[[row_of[a], row_of[b]]]),
                },
            }
        )
    return {"type": "FeatureCollection", "name": view.name, "features": feats}


def plan_to_csv(view: PlanView) -> str:
    """CSV waypoints (see the module doc); without a route, the standpoints by id."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    if not view.routes:
        for sid, (x, y), (lon, lat) in zip(view.ids.tolist(), view.xy, view.lonlat, strict=True):
            w.writerow(["", sid, f"{lon:.8f}", f"{lat:.8f}", f"{x:.3f}", f"{y:.3f}", "", "", ""])
        return buf.getvalue()
    for j, part in enumerate(view.routes):
        leg = np.diff(part.cumulative_m, prepend=0.0)
        for i, (sid, r) in enumerate(zip(part.ids.tolist(), part.rows.tolist(), strict=True)):
            lon, lat = view.lonlat[r]
            x, y = view.xy[r]
            w.writerow(
                [
                    i + 1,
                    sid,
                    f"{lon:.8f}",
                    f"{lat:.8f}",
                    f"{x:.3f}",
                    f"{y:.3f}",
                    f"{leg[i]:.3f}",
                    f"{part.cumulative_m[i]:.3f}",
                    j + 1,
                ]
            )
    return buf.getvalue()


def _pt(parent: ET.Element, tag: str, lonlat: NDArray[np.float64]) -> ET.Element:
    return ET.SubElement(
        parent,
        f"{{{GPX_NS}}}{tag}",
        {"lat": f"{lonlat[1]:.{LONLAT_DECIMALS}f}", "lon": f"{lonlat[0]:.{LONLAT_DECIMALS}f}"},
    )


def _text(parent: ET.Element, tag: str, text: str) -> ET.Element:
    el = ET.SubElement(parent, f"{{{GPX_NS}}}{tag}")
    el.text = text
    return el


def waypoint_name(sid: int, visit: int | None) -> str:
    """GPX/GPS name of a standpoint: ``"03 SP7"`` (visit 3, id 7), or ``"SP7"`` without route."""
    return f"{visit:02d} SP{sid}" if visit is not None else f"SP{sid}"


def plan_to_gpx(view: PlanView) -> str:
    """GPX 1.1 document (UTF-8 text): waypoints, the route of waypoints, the walking track."""
    ET.register_namespace("", GPX_NS)
    ET.register_namespace("xsi", XSI_NS)
    root = ET.Element(
        f"{{{GPX_NS}}}gpx",
        {
            "version": "1.1",
            "creator": "scanplan planner",
            f"{{{XSI_NS}}}schemaLocation": GPX_SCHEMA,
        },
    )
    meta = ET.SubElement(root, f"{{{GPX_NS}}}metadata")
    _text(meta, "name", view.name)
    _text(meta, "desc", f"{len(view.ids)} standpoints; site CRS {view.crs}")
    visit = view.visit_of()
    order = sorted(range(len(view.ids)), key=lambda r: (visit.get(int(view.ids[r]), 10**9), r))
    for r in order:
        sid = int(view.ids[r])
        wpt = _pt(root, "wpt", view.lonlat[r])
        _text(wpt, "name", waypoint_name(sid, visit.get(sid)))
        _text(wpt, "desc", f"standpoint id {sid}, x {view.xy[r, 0]:.3f}, y {view.xy[r, 1]:.3f}")
        _text(wpt, "sym", "Flag")
        _text(wpt, "type", "standpoint")
    for j, part in enumerate(view.routes):
        rte = ET.SubElement(root, f"{{{GPX_NS}}}rte")
        _text(rte, "name", f"Scan route {j + 1}" if len(view.routes) > 1 else "Scan route")
        _text(rte, "desc", f"{'closed' if part.closed else 'open'}, {part.length_m:.1f} m walk")
        _text(rte, "number", str(j + 1))
        for i, (sid, r) in enumerate(zip(part.ids.tolist(), part.rows.tolist(), strict=True)):
            rp = _pt(rte, "rtept", view.lonlat[r])
            _text(rp, "name", waypoint_name(int(sid), visit.get(int(sid))))
            _text(rp, "desc", f"{part.cumulative_m[i]:.1f} m")
    for j, part in enumerate(view.routes):
        trk = ET.SubElement(root, f"{{{GPX_NS}}}trk")
        _text(trk, "name", f"Walking path {j + 1}" if len(view.routes) > 1 else "Walking path")
        _text(trk, "number", str(j + 1))
        seg = ET.SubElement(trk, f"{{{GPX_NS}}}trkseg")
        for ll in view.to_lonlat(part.polyline_xy):
            _pt(seg, "trkpt", ll)
    ET.indent(root, space=" ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def export_plan(
    plan: dict[str, Any] | str | Path,
    *,
    geojson: str | Path | None = None,
    csv_path: str | Path | None = None,
    gpx: str | Path | None = None,
) -> list[Path]:
    """Write the requested files; return their paths.

    Parameters
    ----------
    plan : dict or path
        A plan dict or the path of ``plan.json``.
    geojson, csv_path, gpx : path, optional
        Output files (at least one).

    Raises
    ------
    InputFileError, InputNotFoundError, CRSError
    """
    if geojson is None and csv_path is None and gpx is None:
        raise InputFileError("Nothing to export: give a GeoJSON, CSV or GPX output path.")
    outputs = [(p, w) for p, w in ((geojson, "GeoJSON"), (csv_path, "CSV"), (gpx, "GPX")) if p]
    for path, what in outputs:  # before any work: an unwritable path fails at once
        check_writable(path, what=f"{what} file")
    name = "plan"
    if not isinstance(plan, dict):
        name = Path(plan).stem
        plan = read_plan(plan)
    else:
        plan = check_plan(plan)
    view = plan_view(plan, name=name)
    # Every text is built before the first file is replaced: a bad plan writes nothing.
    texts = {
        "GeoJSON": lambda: dumps_json(plan_to_geojson(view), what="GeoJSON export"),
        "CSV": lambda: plan_to_csv(view),
        "GPX": lambda: plan_to_gpx(view),
    }
    built = [(Path(path), what, texts[what]()) for path, what in outputs]
    for out, what, text in built:
        write_text(out, text, what=f"{what} file")
    return [out for out, _, _ in built]
