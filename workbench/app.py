"""The workbench app: GUI and scene wiring around the planner (see ``workbench/__init__``).

:func:`build_app` takes a running :class:`viser.ViserServer` and a site and returns an
:class:`App` holding every GUI handle and the app state. All state lives on the instance
(guarded by one re-entrant lock): several browser tabs share one app, and every change is
applied to the scene inside ``server.atomic()`` while the lock is held, so a tab never sees a
mix of two plans.

State flow:

* parameter widgets -> :meth:`App.request_plan` -> :class:`~workbench.runner.PlanRunner`
  (debounced, cancels stale runs) -> :meth:`App._apply_outcome` (newest result only; an error
  or an infeasible plan is shown as a message and the previous plan stays);
* edits (drag, add, remove) change the *edited set* of standpoints: the moved standpoint's exact
  intervals are recomputed (:func:`planner.coverage.visibility.compute_visibility`), the walls
  re-coloured, the overlap edges and the viewshed redrawn at once; the route is recomputed on
  release (:func:`planner.route.route.plan_route`);
* "check my plan" runs :func:`planner.pipeline.check` on the edited set; "re-optimise" plans
  again with the pinned standpoints kept.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import viser
from numpy.typing import NDArray

from planner.coverage.viewshed import OccluderIndex, occluder_index, viewshed
from planner.coverage.visibility import Visibility
from planner.errors import ParameterError, PlannerError, SiteFileError
from planner.params import NUMERIC_PARAMETERS, PlanParameters
from planner.pipeline import Prepared
from planner.plan.evaluate import clearance_violations
from planner.site.model import Site, load_site, site_from_geojson
from workbench import scene as sc
from workbench.live import (
    WallClasses,
    WallColouring,
    colour_walls,
    join_visibility,
    overlap_edges,
    standpoint_visibility,
    wall_classes,
)
from workbench.runner import PlanJob, PlanOutcome, PlanRunner

SAMPLES_DIR = Path(__file__).resolve().parents[1] / "sample_sites"
#: Largest accepted upload, bytes.
UPLOAD_LIMIT_BYTES = 20 * 1024 * 1024
UPLOAD_SUFFIXES = (".geojson", ".json", ".osm", ".osm.gz", ".osm.bz2", ".xml")
EXPORT_KINDS = ("plan.json", "geojson", "csv", "gpx")
#: Size of the drag gizmo (length of its arrows), metres.
GIZMO_SCALE_M = 4.0

#: GUI range of each numeric parameter: (min, max, step).
SLIDER_RANGES: dict[str, tuple[float, float, float]] = {
    "grid_step_m": (0.5, 5.0, 0.25),
    "min_range_m": (0.0, 20.0, 0.5),
    "max_range_m": (5.0, 150.0, 1.0),
    "max_incidence_deg": (10.0, 89.0, 1.0),
    "min_overlap_m": (0.0, 200.0, 1.0),
    "clearance_m": (0.0, 5.0, 0.1),
}
LABELS = {
    "grid_step_m": "Grid step (m)",
    "min_range_m": "Min range (m)",
    "max_range_m": "Max range (m)",
    "max_incidence_deg": "Max incidence (°)",
    "min_overlap_m": "Min overlap (m)",
    "clearance_m": "Clearance (m)",
}


@dataclass(frozen=True, slots=True)
class AppOptions:
    """Options of :func:`build_app`.

    Attributes
    ----------
    backend : {"process", "thread"}
        Where plans are computed (see :mod:`workbench.runner`). The process backend starts
        its worker with multiprocessing's ``spawn``: a *script* that builds an app must keep
        its top-level code under ``if __name__ == "__main__":`` (``python -m workbench``,
        notebooks and pytest need nothing).
    debounce_s : float
        Quiet time after the last parameter change before re-planning, seconds.
    time_limit_s : float
        Initial network solver time limit, seconds.
    upload_limit_bytes : int
        Largest site upload accepted.
    samples_dir : Path
        Folder of the sample sites offered in the site picker.
    plan_on_start : bool
        Plan the initial site right away.
    """

    backend: str = "process"
    debounce_s: float = 0.25
    time_limit_s: float = 20.0
    upload_limit_bytes: int = UPLOAD_LIMIT_BYTES
    samples_dir: Path = SAMPLES_DIR
    plan_on_start: bool = True


@dataclass
class Gui:
    """Every GUI handle of the app (attribute names are stable; tests drive them)."""

    site_picker: Any = None
    upload: Any = None
    site_info: Any = None
    params: dict[str, Any] = field(default_factory=dict)
    connectivity: Any = None
    closed_route: Any = None
    time_limit: Any = None
    progress: Any = None
    status: Any = None
    metrics: Any = None
    details: Any = None
    add_mode: Any = None
    selected: Any = None
    pin: Any = None
    remove: Any = None
    upload_standpoints: Any = None
    check: Any = None
    reoptimise: Any = None
    discard: Any = None
    check_report: Any = None
    layers: dict[str, Any] = field(default_factory=dict)
    all_viewsheds: Any = None
    export: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True, eq=False)
class Standpoints:
    """The edited set of standpoints (replaced as a whole on every change).

    Attributes
    ----------
    xy : ndarray, shape (k, 2)
        Site CRS, metres.
    pinned : ndarray, shape (k,), bool
        Kept by "re-optimise" (every dragged or added standpoint is pinned).
    vis : tuple of Visibility
        Exact intervals of each standpoint (one viewer each).
    """

    xy: NDArray[np.float64]
    pinned: NDArray[np.bool_]
    vis: tuple[Visibility, ...]

    def __len__(self) -> int:
        return int(len(self.xy))


def _empty_standpoints() -> Standpoints:
    return Standpoints(np.zeros((0, 2)), np.zeros(0, bool), ())


def metrics_markdown(
    *,
    n: int,
    n_pinned: int,
    colouring: WallColouring | None,
    plan: dict[str, Any] | None,
    route_length_m: float | None,
    route_note: str,
    edited: bool,
    n_edges: int,
    connected: bool,
) -> str:
    """The metrics panel text (Markdown)."""
    lines = [f"**Standpoints:** {n}" + (f" ({n_pinned} pinned)" if n_pinned else "")]
    solver = (plan or {}).get("solver") or {}
    if solver:
        bound, gap = solver.get("bound"), solver.get("gap")
        b = "—" if bound is None else f"{bound:g}"
        g = "—" if gap is None else f"{100 * gap:.1f} %"
        lines.append(f"**Lower bound / gap:** {b} / {g}" + (" (planner's plan)" if edited else ""))
    cov = (plan or {}).get("coverage") or {}
    if colouring is not None:
        obs = colouring.observable_length_m
        uns = colouring.unscanned_length_m
        pct = 100.0 if obs <= 0 else 100.0 * (obs - uns) / obs
        lines.append(f"**Coverage of observable walls:** {pct:.1f} % of {obs:.1f} m")
        lines.append(f"**Unscanned:** {uns:.1f} m")
    if cov:
        lines.append(
            f"**Unobservable:** {cov.get('unobservable_length_m', 0):.1f} m, unreachable "
            f"{cov.get('unreachable_length_m', 0):.1f} m"
        )
    lines.append(
        f"**Overlap graph:** {n_edges} edges, " + ("connected" if connected else "NOT connected")
    )
    if route_length_m is None:
        lines.append(f"**Route:** — {route_note}".rstrip())
    else:
        lines.append(f"**Route length:** {route_length_m:.1f} m {route_note}".rstrip())
    if solver:
        secs = solver.get("seconds")
        lines.append(
            f"**Solve:** {secs if secs is not None else '—'} s ({solver.get('status', '?')})"
        )
    if edited:
        lines.append("*Edited by hand: coverage and overlap are live; press “Check my plan”.*")
    return "  \n".join(lines)


class App:
    """The running workbench (build it with :func:`build_app`).

    Public state (read it; change it through the methods):
    ``site``, ``params`` (requested), ``plan`` (the planner's last valid plan dict),
    ``standpoints`` (the edited set), ``selected``, ``colouring``, ``edges``,
    ``route_polyline``, ``flags`` (index -> reason), ``messages`` (every notification),
    ``last_error``, ``check_report``, ``plan_generation``.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        site: Site,
        *,
        params: PlanParameters | None = None,
        options: AppOptions | None = None,
    ) -> None:
        self.server = server
        self.options = options or AppOptions()
        self._lock = threading.RLock()
        self._tokens = itertools.count(1)
        self.site = site
        self.site_token = next(self._tokens)
        self.frame = sc.Frame.for_site(site)
        self._occ: OccluderIndex = occluder_index(site)
        self.params = params or PlanParameters()
        self.plan: dict[str, Any] | None = None
        self.plan_params: PlanParameters | None = None
        self.plan_generation = 0
        self.prepared: Prepared | None = None
        self._classes: WallClasses = wall_classes(site, None)
        self.standpoints = _empty_standpoints()
        self.selected: int | None = None
        self.edited = False
        self.colouring: WallColouring | None = None
        self.edges = np.zeros((0, 2), np.int64)
        self.edge_overlap_m = np.zeros(0)
        self.route_polyline: NDArray[np.float64] | None = None
        self.route_length_m: float | None = None
        self.route_note = ""
        self.route_json: dict[str, Any] | None = None
        self.flags: dict[int, str] = {}
        self.messages: list[tuple[str, str]] = []
        self.last_error: str | None = None
        self.check_report: dict[str, Any] | None = None
        self._edit_version = 0
        self._viewsheds: dict[int, tuple[tuple[float, float], Any]] = {}
        self._markers: dict[int, Any] = {}
        self._labels: dict[int, Any] = {}
        self._busy_notes: dict[int, Any] = {}
        self._drag_pending: tuple[int, NDArray[np.float64]] | None = None
        self._drag_busy = False
        self._drag_guard = threading.Lock()
        self._click_cb: Callable[..., None] | None = None
        self.drag_seconds: list[float] = []
        self.gui = Gui()
        self._closed = False
        self.site_handles: dict[str, Any] = {}
        self.walls_handle: Any = None

        self.layers = sc.add_layer_frames(server.scene)
        self._gizmo = server.scene.add_transform_controls(
            "/drag",
            scale=GIZMO_SCALE_M,
            line_width=3.0,
            disable_rotations=True,
            active_axes=(True, True, False),
            depth_test=False,
            visible=False,
        )
        self._gizmo.on_update(self._on_gizmo_event)
        self._build_gui()
        self._set_camera()
        server.on_client_connect(self._on_connect)
        with self._lock, self.server.atomic():
            self.site_handles = sc.draw_site(server.scene, site, self.frame)
            self._recolour()
            self._draw_all_plan_layers()
        self.runner = PlanRunner(
            on_done=self._apply_outcome,
            on_progress=self._on_progress,
            debounce_s=self.options.debounce_s,
            backend=self.options.backend,
        )
        if self.options.plan_on_start:
            self.request_plan(debounce_s=0.0)

    # ------------------------------------------------------------------------------------
    # GUI construction
    # ------------------------------------------------------------------------------------

    def _samples(self) -> list[str]:
        d = Path(self.options.samples_dir)
        return sorted(p.stem for p in d.glob("*.geojson")) if d.is_dir() else []

    def _build_gui(self) -> None:
        gui = self.server.gui
        g = self.gui
        gui.configure_theme(
            control_width="large", dark_mode=False, show_logo=False, show_share_button=False
        )
        gui.add_markdown("**Scan-planning workbench** — stop-and-go TLS")
        g.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        g.status = gui.add_markdown("Ready.")
        with gui.add_folder("Metrics"):
            g.metrics = gui.add_markdown("")
        with gui.add_folder("Details", expand_by_default=False):
            g.details = gui.add_markdown("No messages.")
        with gui.add_folder("Site", expand_by_default=False):
            options = self._samples() or ["(none)"]
            initial = self.site.name if self.site.name in options else options[0]
            if self.site.name not in options:
                options = [self.site.name, *options]
                initial = self.site.name
            g.site_picker = gui.add_dropdown("Sample site", tuple(options), initial_value=initial)
            g.site_picker.on_update(self._on_pick_site)
            g.upload = gui.add_upload_button(
                "Upload GeoJSON / OSM",
                icon=viser.Icon.UPLOAD,
                hint=f"A site file (.geojson, .osm, .osm.gz, .osm.bz2) up to "
                f"{self.options.upload_limit_bytes // 2**20} MB",
            )
            g.upload.on_upload(self._on_upload)
            g.site_info = gui.add_markdown(self._site_text())
        with gui.add_folder("Parameters"):
            for name in NUMERIC_PARAMETERS:
                lo, hi, step = SLIDER_RANGES[name]
                v = float(getattr(self.params, name))
                h = gui.add_slider(
                    LABELS[name], min=min(lo, v), max=max(hi, v), step=step, initial_value=v
                )
                h.on_update(self._on_param_widget)
                g.params[name] = h
            g.connectivity = gui.add_checkbox("Connected overlap graph", self.params.connectivity)
            g.connectivity.on_update(self._on_param_widget)
            g.closed_route = gui.add_checkbox("Closed route", self.params.closed_route)
            g.closed_route.on_update(self._on_param_widget)
            g.time_limit = gui.add_number(
                "Time limit (s)", float(self.options.time_limit_s), min=1.0, max=3600.0, step=1.0
            )
            g.time_limit.on_update(self._on_param_widget)
        with gui.add_folder("Edit"):
            g.add_mode = gui.add_checkbox("Add by clicking the ground", False)
            g.add_mode.on_update(self._on_add_mode)
            g.selected = gui.add_number("Selected standpoint", -1, min=-1, step=1)
            g.selected.on_update(self._on_selected_widget)
            g.pin = gui.add_button("Pin / unpin selected", icon=viser.Icon.PIN)
            g.pin.on_click(lambda _e: self.toggle_pin())
            g.remove = gui.add_button("Remove selected", icon=viser.Icon.TRASH, color="red")
            g.remove.on_click(lambda _e: self.remove_selected())
            g.upload_standpoints = gui.add_upload_button(
                "Load standpoints (CSV / GeoJSON / plan.json)",
                icon=viser.Icon.FILE_UPLOAD,
                hint="An expert's or an earlier plan: x,y (site CRS) or lon,lat columns",
            )
            g.upload_standpoints.on_upload(self._on_upload_standpoints)
            g.check = gui.add_button("Check my plan", icon=viser.Icon.CHECKLIST)
            g.check.on_click(self._on_check)
            g.reoptimise = gui.add_button("Re-optimise (keep pinned)", icon=viser.Icon.REFRESH)
            g.reoptimise.on_click(lambda _e: self.reoptimise())
            g.discard = gui.add_button("Discard edits", icon=viser.Icon.ARROW_BACK_UP)
            g.discard.on_click(lambda _e: self.discard_edits())
            g.check_report = gui.add_markdown("")
        with gui.add_folder("Layers", expand_by_default=False):
            defaults = {"candidates": False}
            for name in sc.LAYERS:
                h = gui.add_checkbox(name.capitalize(), defaults.get(name, True))
                h.on_update(lambda e, n=name: self.set_layer(n, bool(e.target.value)))
                g.layers[name] = h
                self.layers[name].visible = defaults.get(name, True)
            g.all_viewsheds = gui.add_checkbox("Viewsheds of all standpoints", False)
            g.all_viewsheds.on_update(lambda _e: self._redraw_viewsheds())
            gui.add_markdown(
                "Walls: <span style='color:#dc2626'>■</span> unscanned, "
                "<span style='color:#00691a'>■</span> scanned (darker = more standpoints), "
                "<span style='color:#808080'>■</span> unobservable, "
                "<span style='color:#7d69a0'>■</span> unreachable. "
                "<span style='color:#ff8c00'>━</span> overlap edges, "
                "<span style='color:#1450eb'>━</span> route."
            )
        with gui.add_folder("Export", expand_by_default=False):
            for kind in EXPORT_KINDS:
                h = gui.add_button(f"Download {kind}", icon=viser.Icon.DOWNLOAD)
                h.on_click(lambda e, k=kind: self._on_export(e, k))
                g.export[kind] = h
        from workbench.inspect import InspectPanel

        self.inspect = InspectPanel(self)

    def _site_text(self) -> str:
        s = self.site
        notes = "".join(f"  \n· {n}" for n in s.notes[:5])
        return (
            f"**{s.name}** ({s.crs}) — {len(s.buildings)} buildings, {len(s.obstacles)} "
            f"obstacles, {len(s.restricted)} restricted areas, "
            f"{float(s.walls.length[s.walls.target].sum()):.0f} m of target wall. Scene origin "
            f"= ({self.frame.origin[0]:.0f}, {self.frame.origin[1]:.0f}) in the site CRS." + notes
        )

    def _set_camera(self, client: Any | None = None) -> None:
        eye, target = sc.camera_pose(self.site, self.frame)
        self.server.initial_camera.position = tuple(eye)
        self.server.initial_camera.look_at = tuple(target)
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            with contextlib.suppress(Exception):
                c.camera.position = tuple(eye)
                c.camera.look_at = tuple(target)

    def _on_connect(self, client: viser.ClientHandle) -> None:
        self._set_camera(client)

    # ------------------------------------------------------------------------------------
    # Messages
    # ------------------------------------------------------------------------------------

    def notify(
        self, title: str, body: str, *, color: str | None = None, seconds: float = 8.0
    ) -> None:
        """Show a notification in every connected tab (and record it in ``messages``)."""
        self.messages.append((title, body))
        for client in list(self.server.get_clients().values()):
            with contextlib.suppress(Exception):
                client.add_notification(title, body, color=color, auto_close_seconds=seconds)

    def _error(self, title: str, body: str) -> None:
        self.last_error = f"{title}: {body}"
        self.gui.status.content = f"**{title}.** {body}"
        self.notify(title, body, color="red", seconds=15.0)

    def _on_progress(self, gen: int, message: str, fraction: float | None) -> None:
        self.gui.status.content = f"Planning… {message}"
        if fraction is not None:
            self.gui.progress.value = float(100 * fraction)
        for note in list(self._busy_notes.values()):
            with contextlib.suppress(Exception):
                note.body = message

    def _show_busy(self, text: str) -> None:
        self.gui.progress.visible = True
        self.gui.progress.value = 100.0
        self.gui.status.content = text
        for cid, client in list(self.server.get_clients().items()):
            if cid in self._busy_notes:
                continue
            with contextlib.suppress(Exception):
                self._busy_notes[cid] = client.add_notification(
                    "Planning", text, loading=True, with_close_button=False
                )

    def _hide_busy(self) -> None:
        self.gui.progress.visible = False
        for note in list(self._busy_notes.values()):
            with contextlib.suppress(Exception):
                note.remove()
        self._busy_notes.clear()

    # ------------------------------------------------------------------------------------
    # Planning
    # ------------------------------------------------------------------------------------

    def params_from_gui(self) -> PlanParameters:
        """The parameters the widgets show (raises ParameterError when they are invalid)."""
        g = self.gui
        values = {n: float(g.params[n].value) for n in NUMERIC_PARAMETERS}
        return PlanParameters(
            **values,
            connectivity=bool(g.connectivity.value),
            closed_route=bool(g.closed_route.value),
        )

    def _on_param_widget(self, _event: Any) -> None:
        try:
            params = self.params_from_gui()
            limit = float(self.gui.time_limit.value)
            if not limit > 0:
                raise ParameterError(f"The time limit must be > 0 s, got {limit}.")
        except ParameterError as exc:
            self._error("Invalid parameters", str(exc))
            return
        with self._lock:
            self.params = params
        self.request_plan()

    def request_plan(
        self, *, pins_xy: NDArray[np.float64] | None = None, debounce_s: float | None = None
    ) -> int:
        """Plan the current site with the current parameters in the background."""
        with self._lock:
            job = PlanJob(
                self.site,
                self.site_token,
                self.params,
                np.zeros((0, 2)) if pins_xy is None else np.asarray(pins_xy, float).reshape(-1, 2),
                float(self.gui.time_limit.value),
            )
            gen = self.runner.submit(job, debounce_s=debounce_s)
            self._show_busy(f"Planning {self.site.name}…")
        return gen

    def wait_idle(self, timeout: float = 120.0) -> bool:
        """Block until the newest plan request has been applied (tests, benchmarks)."""
        return self.runner.wait_idle(timeout)

    def _apply_outcome(self, gen: int, job: PlanJob, outcome: PlanOutcome) -> None:
        with self._lock:
            if self._closed:
                return
            if job.site_token != self.site_token:
                return  # planned for a site that has been replaced meanwhile
            self._hide_busy()
            if outcome.error is not None:
                self.gui.details.content = f"**Planner error**  \n{outcome.error}"
                self._error("Planning failed", outcome.error + " The previous plan is kept.")
                return
            plan = outcome.plan or {}
            solver = plan.get("solver", {})
            if solver.get("status") == "infeasible":
                message = str(solver.get("message", "The plan is infeasible."))
                extra = solver.get("max_connectable_overlap_m")
                short = message.split(": ")[0].split(". ")[0].rstrip(".") + "."
                hint = (
                    f" The largest min overlap that can be connected is {extra:.1f} m."
                    if extra is not None
                    else ""
                )
                self.gui.details.content = f"**Planner message**  \n{message}"
                self._error(
                    "No plan", f"{short}{hint} The previous plan is kept (details in “Details”)."
                )
                self.last_error += f" Full message: {message}"
                return
            self.last_error = None
            self.plan = plan
            self.plan_params = job.params
            self.plan_generation = gen
            self.prepared = outcome.prepared
            self._classes = wall_classes(
                self.site, outcome.prepared.coverage if outcome.prepared else None
            )
            xy = np.array([[s["x"], s["y"]] for s in plan.get("standpoints", [])], float).reshape(
                -1, 2
            )
            pins = np.asarray(job.pins_xy, float).reshape(-1, 2)
            pinned = np.zeros(len(xy), bool)
            if len(pins) and len(xy):
                d = np.hypot(*(xy[:, None, :] - pins[None, :, :]).transpose(2, 0, 1))
                pinned = d.min(axis=1) < 1e-2
            self.standpoints = Standpoints(xy, pinned, self._split_vis(xy, job.params))
            route = plan.get("route")
            self.route_json = route
            self._set_route_from_json(route)
            self.edited = False
            self.check_report = None
            self.selected = 0 if len(xy) else None
            self._viewsheds.clear()
            self._edit_version += 1
            with self.server.atomic():
                self._recolour()
                self._draw_all_plan_layers()
            s = solver.get("status", "?")
            self.gui.status.content = (
                f"Plan ready: {len(xy)} standpoints ({s}, {outcome.seconds:.1f} s)."
            )
            self.gui.check_report.content = ""

    def _split_vis(self, xy: NDArray[np.float64], params: PlanParameters) -> tuple[Visibility, ...]:
        if len(xy) == 0:
            return ()
        vis = standpoint_visibility(self.site, xy, params)
        return tuple(vis.subset(np.array([i])) for i in range(len(xy)))

    def _set_route_from_json(self, route: Any) -> None:
        if isinstance(route, dict) and route.get("polyline"):
            self.route_polyline = np.asarray(route["polyline"], float).reshape(-1, 2)
            self.route_length_m = float(route.get("length_m", 0.0))
            self.route_note = "(closed)" if route.get("closed") else "(open)"
        else:
            self.route_polyline = None
            self.route_length_m = None
            self.route_note = ""

    # ------------------------------------------------------------------------------------
    # Live evaluation and drawing
    # ------------------------------------------------------------------------------------

    @property
    def live_params(self) -> PlanParameters:
        """Parameters the shown plan (and its live evaluation) use."""
        return self.plan_params or self.params

    def _recolour(self) -> None:
        vis = join_visibility(list(self.standpoints.vis))
        self.colouring = colour_walls(self._classes, vis)
        self.edges, self.edge_overlap_m = overlap_edges(vis, self.live_params.min_overlap_m)
        self.flags = {}
        for i, why in clearance_violations(self.site, self.standpoints.xy, self.live_params):
            self.flags[i] = why if i not in self.flags else f"{self.flags[i]}; {why}"

    def _connected(self) -> bool:
        k = len(self.standpoints)
        if k <= 1:
            return True
        import scipy.sparse as sp
        from scipy.sparse.csgraph import connected_components

        e = self.edges
        adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(k, k))
        return connected_components(adj, directed=False)[0] == 1

    def _draw_metrics(self) -> None:
        self.gui.metrics.content = metrics_markdown(
            n=len(self.standpoints),
            n_pinned=int(self.standpoints.pinned.sum()),
            colouring=self.colouring,
            plan=self.plan,
            route_length_m=self.route_length_m,
            route_note=self.route_note,
            edited=self.edited,
            n_edges=len(self.edges),
            connected=self._connected(),
        )

    def _label(self, i: int) -> str:
        text = str(i) + (" (pinned)" if self.standpoints.pinned[i] else "")
        if i in self.flags:
            text += f" ⚠ {self.flags[i]}"
        return text

    def _marker_colour(self, i: int) -> tuple[int, int, int]:
        return sc.standpoint_colour(
            pinned=bool(self.standpoints.pinned[i]),
            flagged=i in self.flags,
            selected=i == self.selected,
        )

    def _draw_markers(self) -> None:
        scene = self.server.scene
        k = len(self.standpoints)
        for i in [j for j in self._markers if j >= k]:
            scene.remove_by_name(f"/standpoints/{i}")
            self._markers.pop(i, None)
            self._labels.pop(i, None)
        for i in range(k):
            m, lab = sc.draw_standpoint(
                scene,
                i,
                self.standpoints.xy[i],
                self.frame,
                text=self._label(i),
                colour=self._marker_colour(i),
            )
            m.on_click(lambda _e, j=i: self.select(j))
            self._markers[i], self._labels[i] = m, lab

    def _update_marker(self, i: int) -> None:
        m = self._markers.get(i)
        if m is None:
            return
        m.position = self.frame.to_local(self.standpoints.xy[i], sc.SCANNER_Z_M)[0]
        m.color = self._marker_colour(i)
        self._labels[i].text = self._label(i)

    def _draw_gizmo(self) -> None:
        i = self.selected
        if i is None or i >= len(self.standpoints):
            self._gizmo.visible = False
            return
        self._gizmo.position = self.frame.to_local(self.standpoints.xy[i], 0.2)[0]
        self._gizmo.visible = True

    def _viewshed(self, i: int) -> Any:
        q = tuple(float(v) for v in self.standpoints.xy[i])
        hit = self._viewsheds.get(i)
        if hit is not None and hit[0] == q:
            return hit[1]
        p = self.live_params
        poly = viewshed(
            self.site, q, max_range_m=p.max_range_m, min_range_m=p.min_range_m, index=self._occ
        )
        self._viewsheds[i] = (q, poly)
        return poly

    def _redraw_viewsheds(self) -> None:
        with self._lock, self.server.atomic():
            self.server.scene.remove_by_name("/visibility")
            self.layers["visibility"] = self.server.scene.add_frame("/visibility", show_axes=False)
            self.layers["visibility"].visible = bool(self.gui.layers["visibility"].value)
            show = (
                range(len(self.standpoints))
                if self.gui.all_viewsheds.value
                else ([self.selected] if self.selected is not None else [])
            )
            for i in show:
                if i < len(self.standpoints):
                    sc.draw_viewshed(
                        self.server.scene,
                        str(i),
                        self._viewshed(i),
                        self.frame,
                        selected=i == self.selected,
                    )

    def _draw_all_plan_layers(self) -> None:
        scene = self.server.scene
        self.walls_handle = sc.draw_walls(scene, self.site.walls, self.colouring, self.frame)
        if self.prepared is not None:
            c = self.prepared.candidates
            sc.draw_candidates(scene, c.xy, c.reachable, self.frame)
        else:
            scene.remove_by_name("/candidates/points")
        self._draw_markers()
        sc.draw_overlap(scene, self.standpoints.xy, self.edges, self.frame)
        sc.draw_route(scene, self.route_polyline, self.frame)
        self._draw_gizmo()
        self._redraw_viewsheds()
        self._draw_metrics()
        self.gui.selected.value = -1 if self.selected is None else self.selected

    def set_layer(self, name: str, visible: bool) -> None:
        """Show or hide one layer (``scene.LAYERS``)."""
        if name not in self.layers:
            raise ParameterError(f"Unknown layer {name!r}; use one of {', '.join(sc.LAYERS)}.")
        self.layers[name].visible = visible

    # ------------------------------------------------------------------------------------
    # Editing
    # ------------------------------------------------------------------------------------

    def select(self, i: int | None) -> None:
        """Select standpoint ``i`` (``None`` or -1: nothing); moves the drag gizmo onto it."""
        with self._lock:
            k = len(self.standpoints)
            new = None if i is None or i < 0 or i >= k else int(i)
            old, self.selected = self.selected, new
            with self.server.atomic():
                for j in {old, new} - {None}:
                    if j is not None and j < k:
                        self._update_marker(j)
                self._draw_gizmo()
                self._redraw_viewsheds()
                if int(self.gui.selected.value) != (-1 if new is None else new):
                    self.gui.selected.value = -1 if new is None else new

    def _on_selected_widget(self, event: Any) -> None:
        v = int(event.target.value)
        if v != (-1 if self.selected is None else self.selected):
            self.select(v)

    def _changed(self, sp_new: Standpoints) -> None:
        """Adopt a new edited set (lock held): recolour, flag, redraw the cheap layers."""
        self.standpoints = sp_new
        self.edited = True
        self._edit_version += 1
        self._recolour()

    def move_standpoint(self, i: int, xy: NDArray[np.float64] | tuple[float, float]) -> float:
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
            self.route_note = "(stale: release to recompute)"
            with self.server.atomic():
                self.walls_handle = sc.draw_walls(
                    self.server.scene,
                    self.site.walls,
                    self.colouring,
                    self.frame,
                    existing=self.walls_handle,
                )
                sc.draw_overlap(self.server.scene, new_xy, self.edges, self.frame)
                self._update_marker(i)
                if self.selected == i:
                    sc.draw_viewshed(
                        self.server.scene, str(i), self._viewshed(i), self.frame, selected=True
                    )
                self._draw_metrics()
        dt = time.perf_counter() - t0
        self.drag_seconds.append(dt)
        return dt

    def finish_move(self) -> None:
        """After a drag or an edit: flag, redraw markers and recompute the route."""
        with self._lock, self.server.atomic():
            self._draw_markers()
            self._draw_gizmo()
            self._draw_metrics()
        self.recompute_route()

    def _on_gizmo_event(self, event: Any) -> None:
        """Transform-controls callback: ``phase`` is "start", "update" or "end" (release)."""
        phase = getattr(event, "phase", "update")
        if phase == "end":
            self._on_gizmo_update(event)
            self._on_gizmo_release(event)
        elif phase == "update":
            self._on_gizmo_update(event)

    def _on_gizmo_update(self, event: Any) -> None:
        i = self.selected
        if i is None:
            return
        xy = self.frame.to_site(np.asarray(event.target.position, float))[0]
        with self._drag_guard:
            self._drag_pending = (i, xy)
            if self._drag_busy:
                return  # the running update picks up the newest position
            self._drag_busy = True
        try:
            while True:
                with self._drag_guard:
                    job, self._drag_pending = self._drag_pending, None
                    if job is None:
                        self._drag_busy = False
                        return
                self.move_standpoint(*job)
        except Exception:
            with self._drag_guard:
                self._drag_busy = False
            raise

    def _on_gizmo_release(self, _event: Any) -> None:
        # let a coalesced update finish first (it runs in another callback thread)
        for _ in range(200):
            with self._drag_guard:
                if not self._drag_busy:
                    break
            time.sleep(0.005)
        self.finish_move()

    def recompute_route(self) -> None:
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
                    with self.server.atomic():
                        sc.draw_route(self.server.scene, None, self.frame)
                        self._draw_metrics()
            return
        try:
            route = plan_route(prep.candidates, xy, closed=closed, time_limit_s=10.0)
            polyline, length, note, rjson = (
                route.polyline,
                route.length_m,
                ("(closed)" if closed else "(open)"),
                route.to_json(),
            )
        except PlannerError as exc:
            polyline, length, note, rjson = None, None, f"(not walkable: {exc})", None
        with self._lock:
            if version != self._edit_version:
                return  # the set changed meanwhile; a newer recompute follows
            self.route_polyline, self.route_length_m, self.route_note = polyline, length, note
            self.route_json = rjson
            with self.server.atomic():
                sc.draw_route(self.server.scene, polyline, self.frame)
                self._draw_metrics()

    def add_standpoint(self, xy: NDArray[np.float64] | tuple[float, float]) -> int:
        """Add a (pinned) standpoint at ``xy`` (site CRS); returns its index."""
        q = np.asarray(xy, dtype=float).reshape(1, 2)
        with self._lock:
            s = self.standpoints
            vis = standpoint_visibility(self.site, q, self.live_params)
            self._changed(Standpoints(np.vstack([s.xy, q]), np.r_[s.pinned, True], (*s.vis, vis)))
            i = len(self.standpoints) - 1
            self.selected = i
            with self.server.atomic():
                self._draw_all_plan_layers()
        self.recompute_route()
        return i

    def on_ground_click(
        self, ray_origin: tuple[float, float, float], ray_direction: tuple[float, float, float]
    ) -> int | None:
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

    def _on_add_mode(self, event: Any) -> None:
        scene = self.server.scene
        if event.target.value and self._click_cb is None:

            def cb(ev: Any) -> None:
                self.on_ground_click(ev.ray_origin, ev.ray_direction)

            self._click_cb = cb
            scene.on_click()(cb)
        elif not event.target.value and self._click_cb is not None:
            scene.remove_click_callback(self._click_cb)
            self._click_cb = None

    def remove_selected(self) -> None:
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
            with self.server.atomic():
                self._draw_all_plan_layers()
        self.recompute_route()

    def toggle_pin(self) -> None:
        """Pin or unpin the selected standpoint."""
        with self._lock:
            i = self.selected
            if i is None:
                return
            s = self.standpoints
            pinned = s.pinned.copy()
            pinned[i] = not pinned[i]
            self.standpoints = Standpoints(s.xy, pinned, s.vis)
            with self.server.atomic():
                self._update_marker(i)
                self._draw_metrics()

    def set_standpoints(
        self, xy: NDArray[np.float64], *, pinned: NDArray[np.bool_] | None = None
    ) -> None:
        """Replace the edited set (e.g. an expert's standpoints) and recompute the route."""
        q = np.asarray(xy, dtype=float).reshape(-1, 2)
        pin = np.zeros(len(q), bool) if pinned is None else np.asarray(pinned, bool).reshape(-1)
        if len(pin) != len(q):
            raise ParameterError(f"pinned has {len(pin)} entries for {len(q)} standpoints.")
        with self._lock:
            self._changed(Standpoints(q, pin, self._split_vis(q, self.live_params)))
            self._viewsheds.clear()
            self.selected = 0 if len(q) else None
            with self.server.atomic():
                self._draw_all_plan_layers()
        self.recompute_route()

    def load_standpoints(self, name: str, content: bytes) -> bool:
        """Load standpoints from an uploaded CSV / GeoJSON / plan.json (see ``planner check``)."""
        from planner.plan.planfile import read_standpoints

        try:
            if len(content) > self.options.upload_limit_bytes:
                raise SiteFileError(
                    f"The file is larger than the upload limit "
                    f"({self.options.upload_limit_bytes // 2**20} MB)."
                )
            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / (Path(name).name or "standpoints.csv")
                path.write_bytes(content)
                xy = read_standpoints(path, self.site)
            if len(xy) == 0:
                raise SiteFileError("The file lists no standpoint.")
        except PlannerError as exc:
            self._error("Standpoints rejected", f"{name}: {exc}")
            return False
        self.set_standpoints(xy)
        self.notify(
            "Standpoints loaded",
            f"{len(xy)} standpoints from {name}; press “Check my plan” to evaluate them.",
        )
        return True

    def _on_upload_standpoints(self, event: Any) -> None:
        f = event.target.value
        self.load_standpoints(f.name, f.content)

    def discard_edits(self) -> None:
        """Go back to the planner's last plan."""
        with self._lock:
            if self.plan is None:
                return
            xy = np.array([[s["x"], s["y"]] for s in self.plan["standpoints"]], float).reshape(
                -1, 2
            )
            self.standpoints = Standpoints(
                xy, np.zeros(len(xy), bool), self._split_vis(xy, self.live_params)
            )
            self._set_route_from_json(self.plan.get("route"))
            self.route_json = self.plan.get("route")
            self.edited = False
            self.selected = 0 if len(xy) else None
            self._viewsheds.clear()
            self._edit_version += 1
            with self.server.atomic():
                self._recolour()
                self._draw_all_plan_layers()

    def check_plan(self, *, announce: bool = True) -> dict[str, Any]:
        """``planner check`` on the edited set: the report (plan format, ``status: given``).

        The summary goes to the "Edit" panel and, with ``announce``, to a notification.
        """
        from planner.cli.commands.check import summary
        from planner.pipeline import check

        with self._lock:
            xy = self.standpoints.xy.copy()
            prep = self.prepared
            params = self.live_params
        if len(xy) == 0:
            raise ParameterError("There are no standpoints to check: add some first.")
        ev, report = check(self.site, params, xy, prepared=prep)
        text = summary(ev, self.site.crs).replace("\n", "  \n")
        with self._lock:
            self.check_report = report
            self.gui.check_report.content = "**Check of the edited plan**  \n" + text
        if announce:
            self.notify(
                "Check",
                f"coverage {ev.coverage_pct:.1f} %, {len(ev.components)} overlap "
                f"component(s), {len(ev.clearance_violations)} clearance problem(s)",
            )
        return report

    def _on_check(self, _event: Any) -> None:
        try:
            self.check_plan()
        except PlannerError as exc:
            self._error("Cannot check", str(exc))

    def reoptimise(self) -> int:
        """Plan again, keeping the pinned standpoints."""
        with self._lock:
            pins = self.standpoints.xy[self.standpoints.pinned]
        return self.request_plan(pins_xy=pins, debounce_s=0.0)

    # ------------------------------------------------------------------------------------
    # Sites
    # ------------------------------------------------------------------------------------

    def set_site(self, site: Site) -> None:
        """Replace the site: redraw everything and plan it."""
        with self._lock:
            self.site = site
            self.site_token = next(self._tokens)
            self.frame = sc.Frame.for_site(site)
            self._occ = occluder_index(site)
            self.plan = self.plan_params = self.prepared = None
            self._classes = wall_classes(site, None)
            self.standpoints = _empty_standpoints()
            self.selected = None
            self.edited = False
            self.route_polyline = self.route_length_m = self.route_json = None
            self.route_note = ""
            self.check_report = None
            self._viewsheds.clear()
            self._edit_version += 1
            self.inspect.clear()
            with self.server.atomic():
                self.server.scene.remove_by_name("/site")
                self.layers["site"] = self.server.scene.add_frame("/site", show_axes=False)
                self.layers["site"].visible = bool(self.gui.layers["site"].value)
                self.site_handles = sc.draw_site(self.server.scene, site, self.frame)
                self._recolour()
                self._draw_all_plan_layers()
            self.gui.site_info.content = self._site_text()
            self._set_camera()
        self.request_plan(debounce_s=0.0)

    def load_sample(self, name: str) -> None:
        """Load ``samples_dir/NAME.geojson``."""
        path = Path(self.options.samples_dir) / f"{name}.geojson"
        try:
            site = load_site(path, max_range_m=self.params.max_range_m)
        except PlannerError as exc:
            self._error("Cannot load the site", str(exc))
            return
        self.set_site(site)

    def _on_pick_site(self, event: Any) -> None:
        name = str(event.target.value)
        if name != self.site.name:
            self.load_sample(name)

    def load_upload(self, name: str, content: bytes) -> bool:
        """Load an uploaded site file; on any problem keep the current site and say why."""
        try:
            site = parse_upload(
                name,
                content,
                limit_bytes=self.options.upload_limit_bytes,
                max_range_m=self.params.max_range_m,
            )
        except PlannerError as exc:
            self._error("Upload rejected", f"{name}: {exc} The current site is kept.")
            return False
        self.set_site(site)
        picker = self.gui.site_picker
        if site.name not in picker.options:
            picker.options = (*picker.options, site.name)
        picker.value = site.name  # its callback sees the site is already loaded
        self.notify("Site loaded", f"{site.name}: {len(site.buildings)} buildings.")
        return True

    def _on_upload(self, event: Any) -> None:
        f = event.target.value
        self.load_upload(f.name, f.content)

    # ------------------------------------------------------------------------------------
    # Export
    # ------------------------------------------------------------------------------------

    def current_plan(self) -> dict[str, Any]:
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

    def export_bytes(self, kind: str) -> tuple[str, bytes]:
        """``(filename, content)`` of an export: ``plan.json``, ``geojson``, ``csv``, ``gpx``."""
        from planner.plan.export import plan_to_csv, plan_to_geojson, plan_to_gpx, plan_view

        if kind not in EXPORT_KINDS:
            raise ParameterError(f"Unknown export {kind!r}; use one of {', '.join(EXPORT_KINDS)}.")
        plan = self.current_plan()
        stem = f"{self.site.name}_plan"
        if kind == "plan.json":
            return f"{stem}.json", (json.dumps(plan, indent=1) + "\n").encode()
        view = plan_view(plan, name=stem)
        if kind == "geojson":
            return f"{stem}.geojson", (json.dumps(plan_to_geojson(view), indent=1) + "\n").encode()
        if kind == "csv":
            return f"{stem}.csv", plan_to_csv(view).encode()
        return f"{stem}.gpx", plan_to_gpx(view).encode()

    def _on_export(self, event: Any, kind: str) -> None:
        try:
            name, data = self.export_bytes(kind)
        except PlannerError as exc:
            self._error("Cannot export", str(exc))
            return
        if event.client is not None:
            event.client.send_file_download(name, data, save_immediately=True)

    # ------------------------------------------------------------------------------------

    def close(self) -> None:
        """Stop background planning (the server is the caller's to stop)."""
        with self._lock:
            self._closed = True
        self.runner.close()


def parse_upload(
    name: str, content: bytes, *, limit_bytes: int = UPLOAD_LIMIT_BYTES, max_range_m: float = 50.0
) -> Site:
    """Read an uploaded GeoJSON or OSM XML site file.

    Raises
    ------
    SiteFileError
        Too large, unknown extension, unreadable (and every error of the site loaders).
    """
    lower = name.lower()
    if len(content) > limit_bytes:
        raise SiteFileError(
            f"The file is {len(content) / 2**20:.1f} MB; the limit is {limit_bytes / 2**20:.0f} "
            "MB. Cut the area down (e.g. with osmium extract --bbox) and upload again."
        )
    if not lower.endswith(UPLOAD_SUFFIXES):
        raise SiteFileError(
            f"Unknown file type {name!r}: upload GeoJSON (.geojson/.json) or OpenStreetMap XML "
            "(.osm, .osm.gz, .osm.bz2)."
        )
    stem = Path(name).name
    for suffix in sorted(UPLOAD_SUFFIXES, key=len, reverse=True):
        if stem.lower().endswith(suffix):
            stem = stem[: -len(suffix)]
            break
    if lower.endswith((".geojson", ".json")):
        return site_from_geojson(content, max_range_m=max_range_m, name=stem or "uploaded")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / Path(name).name
        path.write_bytes(content)
        return load_site(path, max_range_m=max_range_m)


def build_app(
    server: viser.ViserServer,
    site: Site,
    *,
    params: PlanParameters | None = None,
    options: AppOptions | None = None,
) -> App:
    """Build the workbench on ``server`` for ``site`` (plans it at once unless told not to)."""
    return App(server, site, params=params, options=options)


@contextlib.contextmanager
def running_app(
    site: Site,
    *,
    params: PlanParameters | None = None,
    options: AppOptions | None = None,
    host: str = "127.0.0.1",
    port: int = 0,
) -> Iterator[App]:
    """A server and app for tests and notebooks; both stopped on exit."""
    server = viser.ViserServer(host=host, port=port or _free_port(), verbose=False)
    app = build_app(server, site, params=params, options=options)
    try:
        yield app
    finally:
        app.close()
        server.stop()


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
