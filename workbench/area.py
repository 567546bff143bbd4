"""Reading an uploaded site and, for an OpenStreetMap extract, choosing the area to plan.

An upload is read in a planner worker with a time limit (:class:`workbench.runner.SiteJob`).
A GeoJSON site is planned at once. An OSM extract is only *shown* (its footprints), and the
"Choose the area to plan" panel opens: the user types a bbox, draws one (two clicks on the
ground) or uploads a boundary GeoJSON, sees about how many candidate standpoints that area
means (a warning when it is large, :data:`workbench.sites.LARGE_AREA_CANDIDATES`), and presses
"Plan this area": the extract is read again, cut to the area, and planned.
"""

from __future__ import annotations

import contextlib
import json
import threading
from typing import TYPE_CHECKING, Any

import numpy as np
import shapely
from shapely.geometry import shape
from shapely.geometry.base import BaseGeometry

from planner.errors import ParameterError, SiteFileError
from workbench.messages import plain
from workbench.runner import SiteJob, SiteOutcome
from workbench.sites import (
    LARGE_AREA_CANDIDATES,
    bbox_of_xy,
    candidate_estimate,
    lonlat_of,
    parse_bbox_text,
    site_xy_of,
)

if TYPE_CHECKING:
    from planner.site.model import Site
    from workbench.session import Session

AREA_RGB = (200, 30, 160)


def boundary_polygon(content: bytes) -> BaseGeometry:
    """The (WGS84) polygon of a boundary GeoJSON: a Polygon/MultiPolygon, a Feature or a
    FeatureCollection (the union of its polygons).

    Raises
    ------
    SiteFileError
        Not JSON, or no polygon in it.
    """
    try:
        data = json.loads(content)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        raise SiteFileError("The boundary file is not valid GeoJSON.") from None
    geoms: list[Any] = []
    feats = data.get("features") if isinstance(data, dict) else None
    items = feats if isinstance(feats, list) else [data]
    for item in items:
        g = item.get("geometry", item) if isinstance(item, dict) else None
        if isinstance(g, dict) and g.get("type") in ("Polygon", "MultiPolygon"):
            with contextlib.suppress(Exception):
                geoms.append(shape(g))
    poly = shapely.union_all(geoms) if geoms else None
    if poly is None or poly.is_empty or not np.isfinite(poly.bounds).all():
        raise SiteFileError("The boundary file holds no polygon (GeoJSON Polygon or MultiPolygon).")
    return poly


class AreaPicker:
    """Upload reading and the OSM area panel of one session (see the module docstring)."""

    def __init__(self, session: Session) -> None:
        self.s = session
        self.name: str | None = None
        self.content: bytes | None = None
        self.preview: Site | None = None
        self.bbox: tuple[float, float, float, float] | None = None
        self.boundary: bytes | None = None
        self._corners: list[np.ndarray] = []
        self._click_cb: Any = None
        self._done = threading.Event()
        self._accepted: bool | None = None

    # ---- reading ----------------------------------------------------------------------------

    def read(self, job: SiteJob, *, wait: bool) -> bool:
        """Read ``job`` in a worker; with ``wait``, block and say whether it was accepted."""
        s = self.s
        with s._lock:
            s._reading = True
            self._accepted = None
            self._done.clear()
            s._show_busy(f"Reading {job.name}…")
            s.runner.submit(job, debounce_s=0.0)
        if not wait:
            return True
        self._done.wait(job.time_limit_s + 60.0)
        return bool(self._accepted)

    def abandon(self) -> None:
        """The file being read will not be used (another site was chosen meanwhile)."""
        self._accepted = False
        self._done.set()

    def site_read(self, job: SiteJob, outcome: SiteOutcome) -> None:
        """The worker's answer (runner thread)."""
        s = self.s
        with s._lock:
            s._reading = False
            s._hide_busy()
        try:
            if outcome.site is None:
                s._error(
                    "Upload rejected",
                    f"{job.name}: {plain(outcome.error or 'unreadable')} The current site is kept.",
                )
                self._accepted = False
            elif job.purpose == "preview":
                self._show_preview(job, outcome.site)
                self._accepted = True
            else:
                self.hide()
                s.adopt_uploaded(outcome.site)
                self._accepted = True
        finally:
            self._done.set()

    # ---- the panel --------------------------------------------------------------------------

    def _show_preview(self, job: SiteJob, site: Site) -> None:
        s = self.s
        self.name, self.content, self.preview = job.name, job.content, site
        self.bbox = self.boundary = None
        s.set_site(site, plan=False)
        g = s.gui
        g.area.visible = True
        w, so, e, n = _bbox_of_site(site)
        g.area_bbox.value = f"{w:.5f}, {so:.5f}, {e:.5f}, {n:.5f}"  # runs on_bbox_typed
        s.gui.status.content = (
            f"**{site.name}**: {len(site.buildings)} buildings. Choose the area to plan in "
            "“Choose the area to plan”, then press “Plan this area”."
        )
        s.notify(
            "Choose the area",
            f"{site.name} has {len(site.buildings)} buildings. Type or draw the area to plan, "
            "or upload a boundary, then press “Plan this area”.",
        )

    def estimate_text(self) -> str:
        """The panel's text: the area and about how many candidates planning it means."""
        site = self.preview
        if site is None:
            return ""
        step = self.s.params.grid_step_m
        try:
            n = self.candidates()
        except (ParameterError, SiteFileError) as exc:
            return f"⚠ {plain(exc)}"
        area = "the boundary uploaded" if self.boundary is not None else "this area"
        text = f"Planning {area}: about {n:,} candidate standpoints at a {step:g} m grid."
        if n > LARGE_AREA_CANDIDATES:
            text += (
                f"  \n⚠ **Large area**: about {n:,} candidate standpoints; planning may take "
                "many minutes and several GB of memory. Choose a smaller area."
            )
        return text

    def candidates(self) -> int:
        """About how many candidate standpoints the chosen area has."""
        site = self.preview
        if site is None:
            return 0
        step = self.s.params.grid_step_m
        if self.boundary is not None:
            poly = boundary_polygon(self.boundary)
            w, so, e, n = poly.bounds
            return candidate_estimate(site, step, (w, so, e, n))
        return candidate_estimate(site, step, self.bbox)

    def on_bbox_typed(self) -> None:
        """The bbox text changed: parse it, draw it, update the estimate."""
        text = str(self.s.gui.area_bbox.value).strip()
        if self.preview is None:
            return
        if not text:
            self.bbox = None
        else:
            try:
                self.bbox = parse_bbox_text(text)
            except ParameterError as exc:
                self.s.gui.area_info.content = f"⚠ {exc}"
                return
            self.boundary = None
        self._draw_outline()
        self.s.gui.area_info.content = self.estimate_text()

    def start_drawing(self) -> None:
        """Next two clicks on the ground are the corners of the area."""
        s = self.s
        if self.preview is None:
            s.notify("No extract", "Upload an OpenStreetMap extract first.")
            return
        self._corners = []
        scene = s.target.scene
        if self._click_cb is None:

            def cb(ev: Any) -> None:
                self.corner_clicked(ev.ray_origin, ev.ray_direction)

            self._click_cb = cb
            scene.on_click()(cb)
        s.notify("Draw the area", "Click two opposite corners of the area on the ground.")

    def corner_clicked(self, ray_origin: Any, ray_direction: Any) -> None:
        """A click while drawing: the first or second corner."""
        from workbench.scene import ray_ground_hit

        s = self.s
        hit = ray_ground_hit(ray_origin, ray_direction)
        if hit is None or self.preview is None:
            return
        self._corners.append(s.frame.to_site(hit)[0])
        if len(self._corners) < 2:
            return
        a, b = self._corners[:2]
        self._stop_drawing()
        w, so, e, n = bbox_of_xy(self.preview, a, b)
        s.gui.area_bbox.value = f"{w:.5f}, {so:.5f}, {e:.5f}, {n:.5f}"  # runs on_bbox_typed

    def _stop_drawing(self) -> None:
        if self._click_cb is not None:
            with contextlib.suppress(Exception):
                self.s.target.scene.remove_click_callback(self._click_cb)
            self._click_cb = None
        self._corners = []

    def on_boundary_upload(self, event: Any) -> None:
        f = event.target.value
        self.s.app.guard.hide_upload_toast(getattr(event, "client", None), event.target)
        self.set_boundary(f.content)

    def set_boundary(self, content: bytes) -> bool:
        """Use a boundary GeoJSON as the area (instead of the bbox)."""
        try:
            boundary_polygon(content)
        except SiteFileError as exc:
            self.s._error("Boundary rejected", str(exc))
            return False
        self.boundary, self.bbox = bytes(content), None
        self._draw_outline()
        self.s.gui.area_info.content = self.estimate_text()
        return True

    def confirm(self, *, wait: bool = False) -> bool:
        """Plan the chosen area: read the extract again, cut to it, and plan."""
        s = self.s
        if self.preview is None or self.content is None or self.name is None:
            s.notify("No extract", "Upload an OpenStreetMap extract first.")
            return False
        n = self.candidates()
        if n > LARGE_AREA_CANDIDATES:
            s.notify(
                "Large area",
                f"About {n:,} candidate standpoints: planning may take many minutes.",
                color="yellow",
            )
        job = SiteJob(
            self.name,
            self.content,
            bbox=self.bbox,
            boundary=self.boundary,
            max_range_m=s.params.max_range_m,
            limit_bytes=s.options.upload_limit_bytes,
            time_limit_s=s.options.read_time_limit_s,
            purpose="site",
        )
        return self.read(job, wait=wait)

    def hide(self) -> None:
        """Close the panel and forget the extract."""
        self._stop_drawing()
        self.name = self.content = self.preview = None
        self.bbox = self.boundary = None
        with contextlib.suppress(Exception):
            self.s.gui.area.visible = False
        self.s.target.scene.remove_by_name("/area")

    def _draw_outline(self) -> None:
        s, site = self.s, self.preview
        if site is None:
            return
        if self.boundary is not None:
            bounds = tuple(boundary_polygon(self.boundary).bounds)
        elif self.bbox is not None:
            bounds = tuple(self.bbox)
        else:
            s.target.scene.remove_by_name("/area")
            return
        w, so, e, n = bounds
        ring = np.array([(w, so), (e, so), (e, n), (w, n), (w, so)])
        xy = site_xy_of(site, ring)
        p = s.frame.to_local(xy, 0.3).astype(np.float32)
        segs = np.stack([p[:-1], p[1:]], axis=1)
        s.target.scene.add_line_segments("/area/outline", segs, AREA_RGB, thickness=0.6)


def _bbox_of_site(site: Site) -> tuple[float, float, float, float]:
    minx, miny, maxx, maxy = site.boundary.bounds
    ll = lonlat_of(site, [(minx, miny), (maxx, maxy), (minx, maxy), (maxx, miny)])
    return (ll[:, 0].min(), ll[:, 1].min(), ll[:, 0].max(), ll[:, 1].max())
