"""Editing a session's standpoints (a mixin of :class:`workbench.session.Session`).

Edits (drag, add, remove, load) replace the *edited set* (:class:`workbench.edits.Standpoints`):
the moved standpoint's exact intervals are recomputed
(:func:`planner.coverage.visibility.compute_visibility`), the walls re-coloured, the overlap
edges and the viewshed redrawn at once; the route is recomputed on release
(:func:`planner.route.route.plan_route`). "Check my plan" runs :func:`planner.pipeline.check`
on the edited set; "re-optimise" plans again with the pinned standpoints kept. Exports (plan.json,
GeoJSON, CSV, GPX) are of the plan as shown: the planner's, or the checked edited set.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.errors import ParameterError, PlannerError, SiteFileError
from planner.params import PlanParameters
from planner.plan.model import Plan
from workbench import scene as sc
from workbench.edits import Standpoints
from workbench.gui import EXPORT_KINDS
from workbench.live import standpoint_visibility
from workbench.messages import check_summary, plain
from workbench.sites import lonlat_of


class Editing:
    """Edit operations of the session (see the module docstring)."""

    #: The route drawn: polyline ``(m, 2)`` site CRS (m), its length (m) and plan-format
    #: ``route`` object; ``None`` when there is no route.
    route_polyline: NDArray[np.float64] | None
    route_length_m: float | None
    route_json: dict[str, Any] | None
    #: The last "Check plan" report (plan-format dict), ``None`` when stale or not run.
    check_report: dict[str, Any] | None

    def _split_vis(self: Any, xy: NDArray[np.float64], params: PlanParameters) -> tuple:
        if len(xy) == 0:
            return ()
        vis = standpoint_visibility(self.site, xy, params)
        return tuple(vis.subset(np.array([i])) for i in range(len(xy)))

    def _changed(self: Any, sp_new: Standpoints) -> None:
        """Adopt a new edited set (lock held): recolour, flag, mark the plan edited."""
        self.standpoints = sp_new
        if not self.edited:
            self.edited = True
            self.gui.status.content = "**Edited by hand — check or re-optimise.**"
        self._bump()
        self._recolour()

    def select(self: Any, i: int | None) -> None:
        """Select standpoint ``i`` (``None`` or -1: nothing); moves the drag gizmo onto it."""
        with self._lock:
            k = len(self.standpoints)
            new = None if i is None or i < 0 or i >= k else int(i)
            old, self.selected = self.selected, new
            with self.target.atomic():
                for j in {old, new} - {None}:
                    if j is not None and j < k:
                        self._update_marker(j)
                self._draw_gizmo()
                self.redraw_viewsheds()
                self._set_selected_widget()

    def on_selected_widget(self: Any, event: Any) -> None:
        v = int(event.target.value)
        if v != (-1 if self.selected is None else self.selected):
            self.select(v)

    def move_standpoint(self: Any, i: int, xy: Any) -> float:
        """Move standpoint ``i`` to ``xy`` (site CRS) and update the scene live.

        Returns the seconds the update took (visibility + walls + overlap + viewshed + draw).
        The route is not recomputed here (see :meth:`finish_move`).
        """
        t0 = time.perf_counter()
        q = np.asarray(xy, dtype=float).reshape(2)
        with self._lock:
            if not 0 <= i < len(self.standpoints):
                return 0.0
            s = self.standpoints
            new_xy = s.xy.copy()
            new_xy[i] = q
            pinned = s.pinned.copy()
            pinned[i] = True
            vis = list(s.vis)
            vis[i] = standpoint_visibility(self.site, q, self.live_params)
            self._changed(Standpoints(new_xy, pinned, tuple(vis)))
            self.route_note = "(out of date: release to recompute)"
            with self.target.atomic():
                self.walls_handle = sc.draw_walls(
                    self.target.scene,
                    self.site.walls,
                    self.colouring,
                    self.frame,
                    existing=self.walls_handle,
                )
                sc.draw_overlap(self.target.scene, new_xy, self.edges, self.frame)
                self._update_marker(i)
                if self.selected == i:
                    sc.draw_viewshed(
                        self.target.scene, str(i), self._viewshed(i), self.frame, selected=True
                    )
                self._draw_metrics()
        dt = time.perf_counter() - t0
        self.drag_seconds.append(dt)
        return dt

    def finish_move(self: Any) -> None:
        """After a drag or an edit: flag, redraw markers and recompute the route."""
        with self._lock, self.target.atomic():
            self._draw_markers()
            self._rate_links()
            sc.draw_overlap(
                self.target.scene, self.standpoints.xy, self.edges, self.frame, self._sliding()
            )
            self._draw_gizmo()
            self._draw_metrics()
        self.recompute_route()

    def on_gizmo_event(self: Any, event: Any) -> None:
        """Transform-controls callback: ``phase`` is "start", "update" or "end" (release)."""
        phase = getattr(event, "phase", "update")
        if phase in ("update", "end"):
            self._on_gizmo_update(event)
        if phase == "end":
            self._on_gizmo_release(event)

    def _on_gizmo_update(self: Any, event: Any) -> None:
        i = self.selected
        if i is None:
            return
        self.drag.update(i, self.frame.to_site(np.asarray(event.target.position, float))[0])

    def _on_gizmo_release(self: Any, _event: Any) -> None:
        self.drag.release()

    def recompute_route(self: Any) -> None:
        """Recompute the route through the edited set (exact TSP on walking distances)."""
        from planner.route.route import plan_route

        with self._lock:
            version = self._edit_version
            xy = self.standpoints.xy.copy()
            prep = self.prepared
            closed = self.live_params.closed_route
        if prep is None or len(xy) == 0:
            with self._lock:
                if version == self._edit_version:
                    self.route_polyline = self.route_length_m = self.route_json = None
                    self.route_note = "(no standpoints)" if len(xy) == 0 else "(no plan yet)"
                    with self.target.atomic():
                        sc.draw_route(self.target.scene, None, self.frame)
                        self._draw_markers()
                        self._draw_metrics()
            return
        try:
            route = plan_route(prep.candidates, xy, closed=closed, time_limit_s=10.0)
            if isinstance(route, list):  # only with split_unreachable, which is not asked for
                route = route[0]
            polyline, length, note, rjson = (
                route.polyline,
                route.length_m,
                ("(closed)" if closed else "(open)"),
                route.to_json(),
            )
        except PlannerError as exc:
            polyline, length, note, rjson = None, None, f"(not walkable: {plain(exc)})", None
        with self._lock:
            if version != self._edit_version:
                return  # the set changed meanwhile; a newer recompute follows
            self.route_polyline, self.route_length_m, self.route_note = polyline, length, note
            self.route_json = rjson
            with self.target.atomic():
                sc.draw_route(self.target.scene, polyline, self.frame)
                self._draw_markers()  # labels are the visit order
                self._draw_metrics()

    def add_standpoint(self: Any, xy: Any) -> int:
        """Add a (pinned) standpoint at ``xy`` (site CRS); returns its index."""
        q = np.asarray(xy, dtype=float).reshape(1, 2)
        with self._lock:
            s = self.standpoints
            vis = standpoint_visibility(self.site, q, self.live_params)
            self._changed(Standpoints(np.vstack([s.xy, q]), np.r_[s.pinned, True], (*s.vis, vis)))
            i = len(self.standpoints) - 1
            self.selected = i
            with self.target.atomic():
                self._draw_all_plan_layers()
        self.recompute_route()
        return i

    def on_ground_click(self: Any, ray_origin: Any, ray_direction: Any) -> int | None:
        """A click in the scene: in add mode, add a standpoint where the ray meets the ground."""
        if not self.gui.add_mode.value:
            return None
        hit = sc.ray_ground_hit(ray_origin, ray_direction)
        if hit is None:
            return None
        xy = self.frame.to_site(hit)[0]
        with self._lock:
            if len(self.standpoints) and np.hypot(*(self.standpoints.xy - xy).T).min() < 1.0:
                return None  # a click on a marker selects it; it does not add one on top
        return self.add_standpoint(xy)

    def on_add_mode(self: Any, event: Any) -> None:
        scene = self.target.scene
        if event.target.value and self._click_cb is None:

            def cb(ev: Any) -> None:
                self.on_ground_click(ev.ray_origin, ev.ray_direction)

            self._click_cb = cb
            scene.on_click()(cb)
        elif not event.target.value and self._click_cb is not None:
            scene.remove_click_callback(self._click_cb)
            self._click_cb = None

    def remove_selected(self: Any) -> None:
        """Remove the selected standpoint."""
        with self._lock:
            i = self.selected
            s = self.standpoints
            if i is None or i >= len(s):
                self.notify("Nothing selected", "Click a standpoint first.")
                return
            keep = np.arange(len(s)) != i
            self._changed(
                Standpoints(
                    s.xy[keep], s.pinned[keep], tuple(v for j, v in enumerate(s.vis) if j != i)
                )
            )
            self._viewsheds.clear()
            self.selected = min(i, len(self.standpoints) - 1) if len(self.standpoints) else None
            with self.target.atomic():
                self._draw_all_plan_layers()
        self.recompute_route()

    def toggle_pin(self: Any) -> None:
        """Pin or unpin the selected standpoint."""
        with self._lock:
            i = self.selected
            if i is None:
                return
            s = self.standpoints
            pinned = s.pinned.copy()
            pinned[i] = not pinned[i]
            self.standpoints = Standpoints(s.xy, pinned, s.vis)
            with self.target.atomic():
                self._update_marker(i)
                self._draw_metrics()

    def set_standpoints(self: Any, xy: Any, *, pinned: Any = None) -> None:
        """Replace the edited set (e.g. an expert's standpoints) and recompute the route."""
        q = np.asarray(xy, dtype=float).reshape(-1, 2)
        pin = np.zeros(len(q), bool) if pinned is None else np.asarray(pinned, bool).reshape(-1)
        if len(pin) != len(q):
            raise ParameterError(f"pinned has {len(pin)} entries for {len(q)} standpoints.")
        if not np.isfinite(q).all():
            raise ParameterError("Standpoint coordinates must be finite numbers.")
        with self._lock:
            self._changed(Standpoints(q, pin, self._split_vis(q, self.live_params)))
            self._viewsheds.clear()
            self.selected = 0 if len(q) else None
            with self.target.atomic():
                self._draw_all_plan_layers()
        self.recompute_route()

    def load_standpoints(self: Any, name: str, content: bytes) -> bool:
        """Load standpoints from an uploaded CSV / GeoJSON / plan.json (see ``planner check``)."""
        from planner.plan.planfile import read_standpoints

        shown = Path(name).name
        try:
            limit = self.options.upload_limit_bytes
            if len(content) > limit:
                raise SiteFileError(f"The file is larger than {limit // 2**20} MB.")
            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / (shown or "standpoints.csv")
                path.write_bytes(content)
                if self._open_if_district(path, shown):
                    return True
                try:
                    xy = read_standpoints(path, self.site)
                except PlannerError as exc:
                    raise SiteFileError(str(exc).replace(str(path), shown)) from None
                except (ValueError, TypeError, KeyError, IndexError, RecursionError) as exc:
                    raise SiteFileError(f"The file could not be read ({exc}).") from None
            if len(xy) == 0:
                raise SiteFileError("The file lists no standpoint.")
            self.set_standpoints(xy)
        except PlannerError as exc:
            self._error("Standpoints rejected", f"{shown}: {plain(exc)}")
            return False
        self.notify(
            "Standpoints loaded",
            f"{len(xy)} standpoints from {shown}; press “Check my plan” to evaluate them.",
        )
        return True

    def _open_if_district(self: Any, path: Path, shown: str) -> bool:
        """A district plan.json (``solver.tiles``) opens in the district view; anything else
        (or a file that is not a plan) is left to :func:`read_standpoints`."""
        from planner.plan.planfile import read_plan
        from workbench.district import is_district

        if not shown.lower().endswith(".json"):
            return False
        try:
            plan = read_plan(path, max_input_bytes=self.options.upload_limit_bytes).to_dict()
        except PlannerError:
            return False
        if not is_district(plan):
            return False
        self.open_plan(plan)
        self.notify("District plan opened", f"{shown}: click a tile to see its standpoints.")
        return True

    def on_upload_standpoints(self: Any, event: Any) -> None:
        f = event.target.value
        self.app.guard.hide_upload_toast(getattr(event, "client", None), event.target)
        self.load_standpoints(f.name, f.content)

    def show_plan_standpoints(
        self: Any,
        xy: NDArray[np.float64],
        pinned: NDArray[np.bool_],
        route: Any,
        params: PlanParameters | None = None,
    ) -> None:
        """Show ``xy`` (site CRS, metres; shape (n, 2)) with ``pinned`` and ``route`` (plan
        JSON) as the plan, unedited, and redraw every plan layer; visibility with ``params``
        (default: the controls' values)."""
        vis = self._split_vis(xy, self.live_params if params is None else params)
        self.standpoints = Standpoints(xy, pinned, vis)
        self.route_json = route
        self._set_route_from_json(route)
        self.edited = False
        self.selected = 0 if len(xy) else None
        self._viewsheds.clear()
        self._bump()
        with self.target.atomic():
            self._recolour()
            self._draw_all_plan_layers()

    def discard_edits(self: Any) -> None:
        """Go back to the planner's last plan."""
        with self._lock:
            if self.plan is None:
                return
            xy = np.array(Plan.from_dict(self.plan).xy)
            self.show_plan_standpoints(xy, np.zeros(len(xy), bool), self.plan.get("route"))
            self._show_plan_status()

    def check_plan(self: Any, *, announce: bool = True) -> dict[str, Any]:
        """``planner check`` on the edited set: the report (plan format, ``status: given``).

        The summary goes to the "Edit" panel and, with ``announce``, to a notification.
        """
        from planner.pipeline import check

        with self._lock:
            xy = self.standpoints.xy.copy()
            prep = self.prepared
            params = self.live_params
            places = self.visit_numbers()
        if len(xy) == 0:
            raise ParameterError("There are no standpoints to check: add some first.")
        ev, report = check(self.site, params, xy, prepared=prep)
        names = [f"standpoint {p}" if p else f"standpoint (id {i})" for i, p in enumerate(places)]
        text = check_summary(ev, lonlat=lambda p: lonlat_of(self.site, p), labels=names)
        with self._lock:
            self.check_report = report
            self.gui.check_report.content = "**Check of the edited plan**  \n" + text
        if announce:
            problems = len(ev.clearance_violations)
            self.notify(
                "Check",
                f"{ev.coverage_pct:.1f} % of the walls scanned; "
                + ("one connected network" if ev.connected else "NOT one connected network")
                + (f"; {problems} standpoint(s) too close to a building" if problems else ""),
            )
        return report

    def on_check(self: Any, _event: Any) -> None:
        try:
            self.check_plan()
        except PlannerError as exc:
            self._error("Cannot check", plain(exc))

    def reoptimise(self: Any) -> int:
        """Plan again, keeping the pinned standpoints."""
        with self._lock:
            pins = self.standpoints.xy[self.standpoints.pinned]
        return self.request_plan(pins_xy=pins, debounce_s=0.0)

    # ---- export -----------------------------------------------------------------------------

    def current_plan(self: Any) -> dict[str, Any]:
        """The plan as shown: the planner's plan, or the checked edited set with its route."""
        with self._lock:
            if self.plan is not None and not self.edited:
                return self.plan
        if len(self.standpoints) == 0:
            raise ParameterError("There is no plan to export yet.")
        report = dict(self.check_plan(announce=False))
        with self._lock:
            report["route"] = self.route_json
        return report

    def export_bytes(self: Any, kind: str) -> tuple[str, bytes]:
        """``(filename, content)`` of an export: ``plan.json``, ``geojson``, ``csv``, ``gpx``."""
        from planner.plan.export import plan_to_csv, plan_to_geojson, plan_to_gpx

        if kind not in EXPORT_KINDS:
            raise ParameterError(f"Unknown export {kind!r}; use one of {', '.join(EXPORT_KINDS)}.")
        plan = self.current_plan()
        stem = f"{self.site.name}_plan"
        if kind == "plan.json":
            text = json.dumps(plan, indent=1, allow_nan=False)
            return f"{stem}.json", (text + "\n").encode()
        model = Plan.from_dict(plan, f"Plan {stem!r}")
        if kind == "geojson":
            text = json.dumps(plan_to_geojson(model, name=stem), indent=1, allow_nan=False)
            return f"{stem}.geojson", (text + "\n").encode()
        if kind == "csv":
            return f"{stem}.csv", plan_to_csv(model).encode()
        return f"{stem}.gpx", plan_to_gpx(model, name=stem).encode()

    def on_export(self: Any, event: Any, kind: str) -> None:
        try:
            name, data = self.export_bytes(kind)
        except (PlannerError, ValueError) as exc:
            self._error("Cannot export", str(exc))
            return
        if getattr(event, "client", None) is not None:
            event.client.send_file_download(name, data, save_immediately=True)
