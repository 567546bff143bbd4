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

Every writer takes a :class:`~planner.plan.model.Plan` (read and validated once by
:func:`planner.plan.planfile.read_plan` or :meth:`Plan.from_dict`; ``shared/spec/plan-format.md``):
its standpoints (ids, ``xy``, ``lonlat``), overlap edges and routes (none, one, or one per
reachable group). Route polylines are converted to WGS84 with pyproj from the plan's ``crs``.
"""

from __future__ import annotations

import csv
import io
import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner._files import check_writable, dumps_json, write_text
from planner.errors import InputFileError
from planner.plan.model import Plan
from planner.plan.planfile import read_plan

GPX_NS = "http://www.topografix.com/GPX/1/1"
XSI_NS = "http://www.w3.org/2001/XMLSchema-instance"
GPX_SCHEMA = "http://www.topografix.com/GPX/1/1 http://www.topografix.com/GPX/1/1/gpx.xsd"
#: Decimal places of WGS84 degrees written (8 decimals is about 1 mm).
LONLAT_DECIMALS = 8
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


# --------------------------------------------------------------------------------------------
# Writers
# --------------------------------------------------------------------------------------------


def _ll(p: NDArray[np.float64]) -> list[list[float]]:
    return np.round(np.atleast_2d(p), LONLAT_DECIMALS).tolist()


def plan_to_geojson(plan: Plan, *, name: str | None = None) -> dict[str, Any]:
    """GeoJSON FeatureCollection (WGS84): numbered standpoints, routes, overlap edges.

    ``name`` (default: the site's name) names the collection."""
    visit = plan.visit_of()
    feats: list[dict[str, Any]] = []
    for sid, (x, y), ll in zip(plan.ids.tolist(), plan.xy, plan.lonlat, strict=True):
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
    for j, part in enumerate(plan.routes):
        ll = plan.to_lonlat(part.polyline)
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
                    "order": part.waypoint_ids.tolist(),
                },
                "geometry": {"type": "LineString", "coordinates": _ll(ll)},
            }
        )
    for (ra, rb), ov in zip(plan.edges.tolist(), plan.overlap_m.tolist(), strict=True):
        a, b = int(plan.ids[ra]), int(plan.ids[rb])
        feats.append(
            {
                "type": "Feature",
                "properties": {
                    "kind": "overlap_edge",
                    "a": a,
                    "b": b,
                    "overlap_m": 0.0 if math.isnan(ov) else ov,
                },
                "geometry": {"type": "LineString", "coordinates": _ll(plan.lonlat[[ra, rb]])},
            }
        )
    return {"type": "FeatureCollection", "name": name or plan.name, "features": feats}


def plan_to_csv(plan: Plan) -> str:
    """CSV waypoints (see the module doc); without a route, the standpoints by id."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    if not plan.routes:
        for sid, (x, y), (lon, lat) in zip(plan.ids.tolist(), plan.xy, plan.lonlat, strict=True):
            w.writerow(["", sid, f"{lon:.8f}", f"{lat:.8f}", f"{x:.3f}", f"{y:.3f}", "", "", ""])
        return buf.getvalue()
    for j, part in enumerate(plan.routes):
        leg = np.diff(part.cumulative_m, prepend=0.0)
        pairs = zip(part.waypoint_ids.tolist(), part.waypoint_rows.tolist(), strict=True)
        for i, (sid, r) in enumerate(pairs):
            lon, lat = plan.lonlat[r]
            x, y = plan.xy[r]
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


def plan_to_gpx(plan: Plan, *, name: str | None = None) -> str:
    """GPX 1.1 document (UTF-8 text): waypoints, the route of waypoints, the walking track.

    ``name`` (default: the site's name) is the document's name."""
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
    _text(meta, "name", name or plan.name)
    _text(meta, "desc", f"{len(plan.ids)} standpoints; site CRS {plan.crs}")
    visit = plan.visit_of()
    order = sorted(range(len(plan.ids)), key=lambda r: (visit.get(int(plan.ids[r]), 10**9), r))
    for r in order:
        sid = int(plan.ids[r])
        wpt = _pt(root, "wpt", plan.lonlat[r])
        _text(wpt, "name", waypoint_name(sid, visit.get(sid)))
        _text(wpt, "desc", f"standpoint id {sid}, x {plan.xy[r, 0]:.3f}, y {plan.xy[r, 1]:.3f}")
        _text(wpt, "sym", "Flag")
        _text(wpt, "type", "standpoint")
    for j, part in enumerate(plan.routes):
        rte = ET.SubElement(root, f"{{{GPX_NS}}}rte")
        _text(rte, "name", f"Scan route {j + 1}" if len(plan.routes) > 1 else "Scan route")
        _text(rte, "desc", f"{'closed' if part.closed else 'open'}, {part.length_m:.1f} m walk")
        _text(rte, "number", str(j + 1))
        pairs = zip(part.waypoint_ids.tolist(), part.waypoint_rows.tolist(), strict=True)
        for i, (sid, r) in enumerate(pairs):
            rp = _pt(rte, "rtept", plan.lonlat[r])
            _text(rp, "name", waypoint_name(int(sid), visit.get(int(sid))))
            _text(rp, "desc", f"{part.cumulative_m[i]:.1f} m")
    for j, part in enumerate(plan.routes):
        trk = ET.SubElement(root, f"{{{GPX_NS}}}trk")
        _text(trk, "name", f"Walking path {j + 1}" if len(plan.routes) > 1 else "Walking path")
        _text(trk, "number", str(j + 1))
        seg = ET.SubElement(trk, f"{{{GPX_NS}}}trkseg")
        for ll in plan.to_lonlat(part.polyline):
            _pt(seg, "trkpt", ll)
    ET.indent(root, space=" ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def export_plan(
    plan: Plan | dict[str, Any] | str | Path,
    *,
    geojson: str | Path | None = None,
    csv_path: str | Path | None = None,
    gpx: str | Path | None = None,
) -> list[Path]:
    """Write the requested files; return their paths.

    Parameters
    ----------
    plan : Plan, dict or path
        A plan, a plan dict (validated with :meth:`Plan.from_dict`) or the path of
        ``plan.json``; files are named after the path's stem (else ``"plan"``).
    geojson, csv_path, gpx : path, optional
        Output files (at least one).

    Raises
    ------
    InputFileError, InputNotFoundError
    """
    if geojson is None and csv_path is None and gpx is None:
        raise InputFileError("Nothing to export: give a GeoJSON, CSV or GPX output path.")
    outputs = [(p, w) for p, w in ((geojson, "GeoJSON"), (csv_path, "CSV"), (gpx, "GPX")) if p]
    for path, what in outputs:  # before any work: an unwritable path fails at once
        check_writable(path, what=f"{what} file")
    name = "plan"
    if isinstance(plan, (str, Path)):
        name = Path(plan).stem
        plan = read_plan(plan)
    elif not isinstance(plan, Plan):
        plan = Plan.from_dict(plan)
    # Every text is built before the first file is replaced: a bad plan writes nothing.
    texts = {
        "GeoJSON": lambda: dumps_json(plan_to_geojson(plan, name=name), what="GeoJSON export"),
        "CSV": lambda: plan_to_csv(plan),
        "GPX": lambda: plan_to_gpx(plan, name=name),
    }
    built = [(Path(path), what, texts[what]()) for path, what in outputs]
    for out, what, text in built:
        write_text(out, text, what=f"{what} file")
    return [out for out, _, _ in built]
