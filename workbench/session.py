"""One user's workbench: site, parameters, plan, edits and inspect state of one browser tab.

A :class:`Session` draws on a *target*: a tab's own ``client`` (the default: every tab has its
own session) or the whole server (``--shared``: one session everyone sees). All its state lives
on the instance, guarded by one re-entrant lock; every change is applied to the scene inside
``target.atomic()`` while the lock is held, so a tab never sees a mix of two plans.

State flow:

* parameter widgets -> :meth:`Session.request_plan` -> the session's
  :class:`~workbench.runner.PlanRunner` (debounced; a newer request cancels the session's own
  older one; workers from the app's shared :class:`~workbench.runner.WorkerPool`) ->
  :meth:`Session._apply_outcome` (newest result only);
* **one source of truth**: the controls show the parameters of the plan drawn, or say
  "pending" while a re-plan runs; an infeasible or failed run puts the controls back to the
  plan drawn and says why (with the largest feasible overlap in words); a hand-edited plan
  says "edited by hand — check or re-optimise"; a simulated cloud is marked stale as soon as
  the standpoints it was simulated from change;
* **streaming** (issue 10): while the network solve runs, each better plan it finds
  (:class:`planner.network.options.NetworkProgress` with ``xy``) is drawn at once, marked
  provisional ("improving… 28 standpoints, bound 18, gap 36 %, 12 s"), and each better bound
  updates that line and the metrics; **Stop and keep best** (:meth:`Session.stop_solve`) ends
  the search and the job finishes with the best plan so far (connected, with its bound). A
  report reaches only the session whose runner ran the job, and only while that job is the
  newest; a hand edit made meanwhile is not overwritten by the next incumbent (only by the
  final plan, as before);
* edits: :mod:`workbench.editing`; drawing: :mod:`workbench.draw`; the OSM area picker:
  :mod:`workbench.area`; sites and their default parameters: :mod:`workbench.sites`.
"""

from __future__ import annotations

import contextlib
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import viser
from numpy.typing import NDArray

from planner.coverage.viewshed import OccluderIndex, occluder_index
from planner.errors import ParameterError, PlannerError
from planner.params import PlanParameters
from planner.pipeline import Prepared
from planner.plan.links import LinkGeometry
from planner.plan.model import Plan
from planner.site.model import Site
from workbench import scene as sc
from workbench.area import AreaPicker
from workbench.district import DistrictView, district_summary, is_district
from workbench.drag import DragCoalescer, gizmo_scale_m
from workbench.draw import PlanDrawing
from workbench.editing import Editing
from workbench.edits import Standpoints, empty_standpoints, keep_numbering, renumber_plan
from workbench.gui import build_gui
from workbench.inspect import CLOUD_UPLOAD_LIMIT_BYTES, InspectInput, InspectPanel
from workbench.live import WallClasses, WallColouring, wall_classes
from workbench.messages import plain
from workbench.runner import PlanJob, PlanOutcome, PlanRunner, SiteJob
from workbench.sites import defaults_for, is_osm

if TYPE_CHECKING:
    from workbench.app import App


#: Shortest time between two progress texts shown (seconds).
PROGRESS_EVERY_S = 0.5


class Session(Editing, PlanDrawing):
    """The state and controls of one tab (or of everyone, in shared mode).

    Public state (read it; change it through the methods): ``site``, ``params`` (the values the
    controls show), ``plan`` (the planner's last valid plan dict), ``plan_params`` (its
    parameters), ``pending`` (the controls differ from the plan drawn), ``standpoints`` (the
    edited set), ``selected``, ``edited``, ``colouring``, ``edges``, ``route_polyline``,
    ``flags`` (index -> reason), ``messages`` (every notification), ``last_error``,
    ``check_report``, ``plan_generation``.
    """

    def __init__(
        self,
        app: App,
        target: viser.ViserServer | viser.ClientHandle,
        site: Site,
        *,
        params: PlanParameters | None = None,
        plan_on_start: bool = True,
    ) -> None:
        self.app = app
        self.target = target
        self.options = app.options
        self._lock = threading.RLock()
        self.site = site
        self.site_token = app.token_for(site)
        self.frame = sc.Frame.for_site(site)
        self._occ: OccluderIndex = occluder_index(site)
        self.params = params or defaults_for(site.name)
        self.plan: dict[str, Any] | None = None
        self.plan_params: PlanParameters | None = None
        self.pending = False
        self.plan_generation = 0
        self.prepared: Prepared | None = None
        self._classes: WallClasses = wall_classes(site, None)
        self.standpoints: Standpoints = empty_standpoints()
        self.selected: int | None = None
        self.edited = False
        self.colouring: WallColouring | None = None
        self.edges = np.zeros((0, 2), np.int64)
        self.edge_overlap_m = np.zeros(0)
        self.links: LinkGeometry | None = None  # each edge's shared-wall geometry, if rated
        self.route_polyline: NDArray[np.float64] | None = None
        self.route_length_m: float | None = None
        self.route_note = ""
        self.route_json: dict[str, Any] | None = None
        self.flags: dict[int, str] = {}
        self.messages: list[tuple[str, str]] = []
        self.last_error: str | None = None
        self.check_report: dict[str, Any] | None = None
        #: With a survey-time plan: its two-stage (count) counterpart, see PlanOutcome.
        self.two_stage: dict[str, Any] | None = None
        #: While an incumbent of the running solve is drawn: its report (else ``None``).
        self.provisional: Any = None
        #: Network reports received for the newest job: (monotonic time, report, drawn?).
        self.stream_log: list[tuple[float, Any, bool]] = []
        #: The newest plan request's generation, parameters and pins (what incumbents belong to).
        self._stream_gen = 0
        self._stream_params: PlanParameters | None = None
        self._stream_version = -1
        self._stream_pins: NDArray[np.float64] = np.zeros((0, 2))
        self._provisional_params: PlanParameters = self.params
        self._stream_prepared: Prepared | None = None
        self._before_stream: tuple[Prepared | None, WallClasses] = (None, self._classes)
        self._before_stream_xy: NDArray[np.float64] = np.zeros((0, 2))
        self._stop_requested = False
        self._last_progress_s = 0.0
        self._edit_version = 0
        self._syncing = False
        self._reading = False
        self._viewsheds: dict[int, tuple[tuple[float, float], Any]] = {}
        self._markers: dict[int, Any] = {}
        self._labels: dict[int, Any] = {}
        self._busy_notes: dict[int, Any] = {}
        self._click_cb: Any = None
        self.drag_seconds: list[float] = []
        self._closed = False
        self.site_handles: dict[str, Any] = {}
        self.walls_handle: Any = None

        scene = target.scene
        self.layers = sc.add_layer_frames(scene)
        self._gizmo = scene.add_transform_controls(
            "/drag",
            scale=gizmo_scale_m(self._extent_m()),
            line_width=4.0,
            disable_rotations=True,
            active_axes=(True, True, False),
            depth_test=False,
            visible=False,
        )
        self._gizmo.on_update(self.on_gizmo_event)
        self.drag = DragCoalescer(self.move_standpoint, self.finish_move)
        self.area = AreaPicker(self)
        self.gui = build_gui(self)
        self.inspect = InspectPanel(self)
        self.district = DistrictView(self)
        app.guard.limit(self.inspect.upload, CLOUD_UPLOAD_LIMIT_BYTES)
        self.gui.site_info.content = self._site_text()
        self.set_camera()
        with self._lock, target.atomic():
            self._draw_site()
            self._recolour()
            self._draw_all_plan_layers()
        self.runner = PlanRunner(
            on_done=self._on_done,
            on_progress=self._on_progress,
            on_network=self._on_network,
            debounce_s=self.options.debounce_s,
            pool=app.pool,
        )
        plan = getattr(app, "initial_plan", None)
        if plan is not None:
            self.open_plan(plan)
        elif plan_on_start:
            self.request_plan(debounce_s=0.0)

    # ---- InspectHost ------------------------------------------------------------------------

    @property
    def server(self) -> Any:
        """Where the inspect panel draws (the tab, or the server in shared mode)."""
        return self.target

    def inspect_input(self) -> InspectInput:
        """A frozen snapshot of what the inspect panel simulates from."""
        with self._lock:
            return InspectInput(
                site=self.site,
                standpoints_xy=self.standpoints.xy.copy(),
                edges=self.edges.copy(),
                params=self.live_params,
                version=self._edit_version,
            )

    def _bump(self) -> None:
        """The standpoints changed: a new version; a simulated cloud is now stale."""
        self._edit_version += 1
        self.inspect.plan_changed(self._edit_version)

    # ---- site and camera --------------------------------------------------------------------

    def _extent_m(self) -> float:
        minx, miny, maxx, maxy = self.site.boundary.bounds
        return float(max(maxx - minx, maxy - miny, 20.0))

    def _draw_site(self) -> None:
        self.site_handles = sc.draw_site(self.target.scene, self.site, self.frame)
        self.site_handles.update(sc.draw_compass(self.target.scene, self.site, self.frame))

    def _site_text(self) -> str:
        s = self.site
        notes = "".join(f"  \n· {plain(n)}" for n in s.notes[:5])
        wall = float(s.walls.length[s.walls.target].sum())
        return (
            f"**{s.name}** — {len(s.buildings)} buildings, {len(s.obstacles)} obstacles, "
            f"{len(s.restricted)} restricted areas, {wall:.0f} m of wall to scan "
            f"(coordinates in {s.crs})." + notes
        )

    def set_camera(self) -> None:
        """Look at the whole site from the south-east."""
        eye, target = sc.camera_pose(self.site, self.frame)
        if isinstance(self.target, viser.ViserServer):
            self.target.initial_camera.position = tuple(eye)
            self.target.initial_camera.look_at = tuple(target)
            clients = list(self.target.get_clients().values())
        else:
            clients = [self.target]
        for c in clients:
            with contextlib.suppress(Exception):
                c.camera.position = tuple(eye)
                c.camera.look_at = tuple(target)

    def _clients(self) -> list[Any]:
        if isinstance(self.target, viser.ViserServer):
            return list(self.target.get_clients().values())
        return [self.target]

    # ---- messages ---------------------------------------------------------------------------

    def notify(
        self, title: str, body: str, *, color: str | None = None, seconds: float = 8.0
    ) -> None:
        """Show a notification in this session's tab(s) (and record it in ``messages``)."""
        body = plain(body)
        self.messages.append((title, body))
        for client in self._clients():
            with contextlib.suppress(Exception):
                client.add_notification(title, body, color=color, auto_close_seconds=seconds)

    def _error(self, title: str, body: str) -> None:
        body = plain(body)
        self.last_error = f"{title}: {body}"
        self.gui.status.content = f"**{title}.** {body}"
        self.notify(title, body, color="red", seconds=15.0)

    def _on_progress(self, gen: int, message: str, fraction: float | None) -> None:
        now = _now()
        if (
            fraction is None
            and not message.startswith("waiting")
            and now - self._last_progress_s < PROGRESS_EVERY_S
        ):
            return  # the solver reports many steps a second: the page needs two at most
        self._last_progress_s = now
        text = plain(message)
        with self._lock:
            shown = self.provisional
        if shown is not None:  # keep the provisional plan's line; the stage after it
            text = f"{improving_text(shown)} — {text}"
            if self._stop_requested:
                text = "Stopping — keeping the best plan… " + text
            self.gui.status.content = text
        else:
            self.gui.status.content = f"Working… {text}"
        if fraction is not None:
            self.gui.progress.value = float(100 * fraction)
        for note in list(self._busy_notes.values()):
            with contextlib.suppress(Exception):
                note.body = text

    # ---- streaming the network solve ---------------------------------------------------------

    def _on_network(self, gen: int, report: Any) -> None:
        """A report of the running solve: draw a better plan (provisional), or update the
        bound and gap in the status line and the metrics."""
        with self._lock:
            if self._closed or gen != self._stream_gen or gen != self.runner.generation:
                return
            if isinstance(report, Prepared):  # the job's geometry, sent before the solve
                self._stream_prepared = report
                return
            xy = getattr(report, "xy", None)
            draw = (
                xy is not None
                and len(xy) > 0
                and getattr(report, "stage", "") != "done"
                and (self.provisional is None or self._edit_version == self._stream_version)
            )
            self.stream_log.append((_now(), report, draw))
            if draw:
                self._draw_incumbent(np.asarray(xy, float).reshape(-1, 2), report)
            elif self.provisional is not None:
                self.provisional = _merged(self.provisional, report)
                self._draw_metrics()
            text = improving_text(report if self.provisional is None else self.provisional)
            if self._stop_requested:
                text = "Stopping — keeping the best plan… " + text
            self.gui.status.content = text
            for note in list(self._busy_notes.values()):
                with contextlib.suppress(Exception):
                    note.body = text

    def _draw_incumbent(self, xy: NDArray[np.float64], report: Any) -> None:
        """Show the solver's incumbent as the (provisional) standpoints (lock held)."""
        params = self._stream_params or self.params
        pins = np.asarray(self._stream_pins, float).reshape(-1, 2)
        if self.provisional is None:  # what to go back to if the run fails after all
            self._before_stream = (self.prepared, self._classes)
            self._before_stream_xy = self.standpoints.xy.copy()
        pinned = np.zeros(len(xy), bool)
        if len(pins):  # re-optimise: standpoints that stay keep their index, as in the plan
            xy = xy[keep_numbering(self._before_stream_xy, xy)]
            d = np.hypot(*(xy[:, None, :] - pins[None, :, :]).transpose(2, 0, 1))
            pinned = d.min(axis=1) < 1e-2
        prep = self._stream_prepared
        if prep is not None and prep is not self.prepared:
            self.prepared = prep
            self._classes = wall_classes(self.site, prep.coverage)
        self.provisional = report
        self._provisional_params = params
        self.standpoints = Standpoints(xy, pinned, self._split_vis(xy, params))
        self.route_polyline = self.route_length_m = self.route_json = None
        self.route_note = "(planned when the solver finishes)"
        self.edited = False
        self.selected = None
        self._viewsheds.clear()
        self._bump()
        self._stream_version = self._edit_version
        with self.target.atomic():
            self._recolour()
            self._draw_all_plan_layers()

    def stop_solve(self) -> bool:
        """**Stop and keep best**: end the running network search; the job finishes with the best
        plan found so far (a valid connected plan with its proven bound). Returns whether a
        running solve was asked to stop."""
        with self._lock:
            sent = self.runner.stop(self._stream_gen)
            if sent:
                self._stop_requested = True
                self.gui.status.content = "Stopping — keeping the best plan…"
                self.gui.stop.disabled = True
            return sent

    def _show_busy(self, text: str) -> None:
        self.gui.progress.visible = True
        self.gui.progress.value = 100.0
        self.gui.status.content = text
        for client in self._clients():
            if client.client_id in self._busy_notes:
                continue
            with contextlib.suppress(Exception):
                self._busy_notes[client.client_id] = client.add_notification(
                    "Working", text, loading=True, with_close_button=False
                )

    def _hide_busy(self) -> None:
        self.gui.progress.visible = False
        self.gui.stop.visible = False
        for note in list(self._busy_notes.values()):
            with contextlib.suppress(Exception):
                note.remove()
        self._busy_notes.clear()

    def _show_plan_status(self) -> None:
        if self.plan is None:
            self.gui.status.content = "No plan yet."
            return
        if self.edited:
            self.gui.status.content = "**Edited by hand — check or re-optimise.**"
            return
        status = (self.plan.get("solver") or {}).get("status", "")
        how = {"optimal": "fewest possible", "feasible": "best found in the time limit"}.get(
            status, status
        )
        self.gui.status.content = f"Plan ready: {len(self.standpoints)} standpoints ({how})"

    # ---- parameters -------------------------------------------------------------------------

    def params_from_gui(self) -> PlanParameters:
        """The parameters the widgets show (raises ParameterError when they are invalid).

        Fields without a control (e.g. ``min_gap_m`` set from code) keep their current value.
        """
        return self.gui.read_params(self.params)

    def sync_controls(self, params: PlanParameters) -> None:
        """Set the widgets to ``params`` without planning (their callbacks are ignored)."""
        with self._lock:
            self._syncing = True
            try:
                self.gui.show_params(params)
            finally:
                self._syncing = False
            self.params = params
            self._set_pending(self.plan_params is not None and params != self.plan_params)

    def _settle_controls(self, params: PlanParameters) -> None:
        """After the newest plan is adopted: the controls are planned, if they still show it.

        A request reads its parameters from the controls, so they show ``params`` unless a
        change is on its way: viser sets a widget's value before its callback runs. Then the
        controls are never written here (writing ``params`` back would overwrite the user's new
        value before its callback reads it); that callback plans the new value.
        """
        with self._lock:
            try:
                shown = self.params_from_gui()
            except ParameterError:
                return  # invalid values on their way: their callback says so
            if shown == params:  # nothing to write: only the "pending" note goes
                self.params = params
                self._set_pending(self.plan_params is not None and params != self.plan_params)

    def _set_pending(self, pending: bool, text: str | None = None) -> None:
        self.pending = pending
        if text is not None:
            self.gui.pending.content = text
        elif pending:
            self.gui.pending.content = (
                "⏳ **Pending** — the plan drawn uses other values; planning…"
            )
        else:
            self.gui.pending.content = ""

    def on_param_widget(self, _event: Any) -> None:
        with self._lock:  # a sync in another thread finishes first; its own callbacks are ignored
            if self._syncing:
                return
        try:
            params = self.params_from_gui()
            limit = float(self.gui.time_limit.value)
            if not limit > 0:
                raise ParameterError(f"The time limit must be more than 0 s, got {limit:g} s.")
        except ParameterError as exc:
            self._set_pending(True, "⚠ **Not planned** — these values are not valid (see above).")
            self._error("Invalid parameters", str(exc))
            return
        with self._lock:
            self.params = params
        self.request_plan()

    def reset_parameters(self) -> int:
        """Put the controls back to the site's documented defaults and plan again."""
        with self._lock:
            self.sync_controls(defaults_for(self.site.name))
            self._syncing = True
            try:
                self.gui.time_limit.value = float(self.options.time_limit_s)
            finally:
                self._syncing = False
        return self.request_plan(debounce_s=0.0)

    # ---- planning ---------------------------------------------------------------------------

    def request_plan(self, *, pins_xy: Any = None, debounce_s: float | None = None) -> int:
        """Plan the current site with the current parameters in the background."""
        with self._lock:
            if self._reading:
                self._set_pending(True, "⏳ **Pending** — the new site is still being read.")
                return self.runner.generation
            pins = np.zeros((0, 2)) if pins_xy is None else np.asarray(pins_xy, float)
            job = PlanJob(
                self.site,
                self.site_token,
                self.params,
                pins.reshape(-1, 2),
                float(self.gui.time_limit.value),
            )
            gen = self.runner.submit(job, debounce_s=debounce_s)
            self._stream_gen, self._stream_params, self._stream_pins = gen, job.params, job.pins_xy
            self._stop_requested = False
            self._stream_prepared = None
            self.stream_log = []
            self._set_pending(self.plan_params is None or self.params != self.plan_params)
            self._show_busy(f"Planning {self.site.name}…")
            self.gui.stop.visible = True
            self.gui.stop.disabled = False
        return gen

    def wait_idle(self, timeout: float = 120.0) -> bool:
        """Block until the newest request has been applied (tests, benchmarks)."""
        return self.runner.wait_idle(timeout)

    def _on_done(self, gen: int, job: Any, outcome: Any) -> None:
        if isinstance(job, SiteJob):
            self.area.site_read(job, outcome)
        else:
            self._apply_outcome(gen, job, outcome)

    def _revert_controls(self) -> str:
        """After a failed run: controls back to the plan drawn; the sentence saying so."""
        if self.plan_params is None:
            self._set_pending(True, "**Not planned** — no plan exists for these values yet.")
            return " There is no plan yet."
        self.sync_controls(self.plan_params)
        return " The controls are back at the values of the plan drawn."

    def _apply_outcome(self, gen: int, job: PlanJob, outcome: PlanOutcome) -> None:
        with self._lock:
            if self._closed or job.site_token != self.site_token:
                return  # closed, or planned for a site that has been replaced meanwhile
            self._hide_busy()
            streamed = self.provisional is not None
            if streamed and not outcome.ok:
                self._restore_drawn_plan()  # the incumbents shown are not a plan any more
            self.provisional = None
            if not streamed:  # the standpoints drawn are the ones numbered before the run
                self._before_stream_xy = self.standpoints.xy.copy()
            if outcome.error is not None:
                self.gui.details.content = f"**Planner message**  \n{plain(outcome.error)}"
                back = self._revert_controls()
                self._error("Planning failed", plain(outcome.error) + back)
                return
            plan = outcome.plan or {}
            solver = plan.get("solver", {})
            if solver.get("status") == "infeasible":
                self._infeasible(job, solver)
                return
            self._adopt_plan(gen, job, outcome, plan)

    def _restore_drawn_plan(self) -> None:
        """Back to the last plan adopted (after incumbents were shown for a failed run)."""
        self.provisional = None
        self.prepared, self._classes = self._before_stream
        plan = self.plan or {}
        xy = np.array([[s["x"], s["y"]] for s in plan.get("standpoints", [])], float)
        xy = xy.reshape(-1, 2)
        self.show_plan_standpoints(xy, np.zeros(len(xy), bool), plan.get("route"))

    def _infeasible(self, job: PlanJob, solver: dict[str, Any]) -> None:
        message = plain(str(solver.get("message", "The plan is infeasible.")))
        best = solver.get("max_connectable_overlap_m")
        asked = job.params.min_overlap_m
        geometry = (
            " and walls facing two ways (at least "
            f"{job.params.min_constraint_m:g} m in the weaker direction)"
            if job.params.registrability == "geometry"
            else ""
        )
        why = (
            f"No plan: with min overlap {asked:g} m{geometry} the scans cannot all be linked "
            "into one network."
            if job.params.connectivity
            else "No plan: these values cannot be met."
        )
        if best is not None:
            why += f" The largest min overlap that can be connected is {best:.1f} m."
        elif solver.get("single_standpoint_suffices"):
            why += " One standpoint would be enough here."
        self.gui.details.content = f"**Planner message**  \n{message}"
        back = self._revert_controls()
        self._error("No plan", why + back + " (More in “Details”.)")

    def _adopt_plan(self, gen: int, job: PlanJob, outcome: PlanOutcome, plan: dict) -> None:
        self.last_error = None
        old_xy = self._before_stream_xy
        xy = np.array(Plan.from_dict(plan).xy)
        route = plan.get("route")
        pins = np.asarray(job.pins_xy, float).reshape(-1, 2)
        if len(pins):  # re-optimise: standpoints that stayed keep their index
            perm = keep_numbering(old_xy, xy)
            plan = renumber_plan(plan, perm)
            xy, route = xy[perm], plan.get("route")
        pinned = np.zeros(len(xy), bool)
        if len(pins) and len(xy):
            d = np.hypot(*(xy[:, None, :] - pins[None, :, :]).transpose(2, 0, 1))
            pinned = d.min(axis=1) < 1e-2
        if self.district.active:
            self.district.clear()
            self.gui.district.visible = False
            self.layers["walls"].visible = bool(self.gui.layers["walls"].value)
        self.plan, self.plan_params, self.plan_generation = plan, job.params, gen
        self.two_stage = outcome.two_stage
        self.prepared = outcome.prepared
        self._classes = wall_classes(
            self.site, outcome.prepared.coverage if outcome.prepared else None
        )
        self.check_report = None
        self.show_plan_standpoints(xy, pinned, route, job.params)
        if gen == self.runner.generation:
            self._settle_controls(job.params)
        self._show_plan_status()
        self.gui.status.content += f", {outcome.seconds:.1f} s."
        if self._stop_requested and solver_status(plan) == "feasible":
            self.gui.status.content += " Stopped early: the best plan found is kept."
        self.gui.check_report.content = ""

    def open_plan(self, plan: dict[str, Any]) -> None:
        """Show a plan file: a district (tiled) plan in the district view, level of detail
        (:mod:`workbench.district`); any other plan as the standpoints to check and edit.

        Raises
        ------
        InputFileError
            When the plan's CRS is not the site's (it was planned for another site).
        """
        from planner.errors import InputFileError

        if plan.get("crs") != self.site.crs:
            raise InputFileError(
                f"The plan is in {plan.get('crs')!r} but the site {self.site.name!r} is in "
                f"{self.site.crs!r}: open the plan with the site it was planned for."
            )
        if not is_district(plan):
            xy = np.array([[q["x"], q["y"]] for q in plan.get("standpoints", [])], float)
            self.set_standpoints(xy.reshape(-1, 2))
            return
        with self._lock:
            self.provisional = None
            self.standpoints = empty_standpoints()
            self.selected = None
            self.route_polyline = self.route_length_m = self.route_json = None
            with self.target.atomic():
                self._recolour()
                self._draw_all_plan_layers()
                self.layers["walls"].visible = False  # the district draws its own walls
                tiles = self.district.show(plan)
            self.gui.metrics.content = district_summary(plan, tiles)
            self.gui.district.visible = True
            self.gui.tile_info.content = "Click a tile to see its standpoints and numbers."
            solver = plan.get("solver") or {}
            self.gui.status.content = (
                f"District plan: {len(tiles)} tiles, {len(tiles.xy):,} standpoints "
                f"({solver.get('status', '?')}), drawn in {self.district.draw_seconds:.1f} s."
            )

    def _set_route_from_json(self, route: Any) -> None:
        if isinstance(route, dict) and route.get("polyline"):
            self.route_polyline = np.asarray(route["polyline"], float).reshape(-1, 2)
            self.route_length_m = float(route.get("length_m", 0.0))
            self.route_note = "(closed)" if route.get("closed") else "(open)"
        else:
            self.route_polyline = None
            self.route_length_m = None
            self.route_note = ""

    @property
    def live_params(self) -> PlanParameters:
        """Parameters the shown plan (and its live evaluation) use."""
        if self.provisional is not None:
            return self._provisional_params
        return self.plan_params or self.params

    # ---- sites ------------------------------------------------------------------------------

    def set_site(
        self, site: Site, *, plan: bool = True, params: PlanParameters | None = None
    ) -> None:
        """Replace the site: redraw everything, open it with its default parameters, plan it."""
        with self._lock:
            if self._reading:  # a file being read is superseded by this site
                self._reading = False
                self.area.abandon()
            self.site = site
            self.site_token = self.app.token_for(site)
            self.frame = sc.Frame.for_site(site)
            self._occ = occluder_index(site)
            self.plan = self.plan_params = self.prepared = self.two_stage = None
            self.provisional = None
            if self.district.active:
                self.district.clear()
                self.gui.district.visible = False
                self.layers["walls"].visible = bool(self.gui.layers["walls"].value)
            self._classes = wall_classes(site, None)
            self.standpoints = empty_standpoints()
            self.selected = None
            self.edited = False
            self.route_polyline = self.route_length_m = self.route_json = None
            self.route_note = ""
            self.check_report = None
            self._viewsheds.clear()
            self._bump()
            self.inspect.clear()
            self._gizmo.scale = gizmo_scale_m(self._extent_m())
            scene = self.target.scene
            with self.target.atomic():
                scene.remove_by_name("/site")
                self.layers["site"] = scene.add_frame("/site", show_axes=False)
                self.layers["site"].visible = bool(self.gui.layers["site"].value)
                self._draw_site()
                self._recolour()
                self._draw_all_plan_layers()
            self.gui.site_info.content = self._site_text()
            self.sync_controls(params or defaults_for(site.name))
            self.set_camera()
            self._show_plan_status()
        if plan:
            self.request_plan(debounce_s=0.0)

    def load_sample(self, name: str) -> None:
        """Load ``samples_dir/NAME.geojson`` with its documented parameters."""
        try:
            site = self.app.sample(name)
        except PlannerError as exc:
            self._error("Cannot load the site", str(exc))
            return
        self.area.hide()
        self.set_site(site)

    def on_pick_site(self, event: Any) -> None:
        name = str(event.target.value)
        if name != self.site.name and not self._syncing:
            self.load_sample(name)

    def load_upload(self, name: str, content: bytes, *, wait: bool = True) -> bool:
        """Read an uploaded site file in a worker (bounded time); on any problem keep the current
        site and say why. An OSM extract is shown first and its area chosen before planning.

        With ``wait`` (tests, notebooks) it blocks until the file is read and returns whether
        it was accepted; from the GUI it returns at once (``True``).
        """
        job = SiteJob(
            Path(name).name,
            bytes(content),
            max_range_m=self.params.max_range_m,
            limit_bytes=self.options.upload_limit_bytes,
            time_limit_s=self.options.read_time_limit_s,
            purpose="preview" if is_osm(name) else "site",
        )
        return self.area.read(job, wait=wait)

    def on_upload(self, event: Any) -> None:
        f = event.target.value
        self.app.guard.hide_upload_toast(getattr(event, "client", None), event.target)
        self.load_upload(f.name, f.content, wait=False)

    def adopt_uploaded(self, site: Site) -> None:
        """Show an uploaded site (named after the file) and plan it."""
        self.set_site(site, params=PlanParameters())
        picker = self.gui.site_picker
        self._syncing = True
        try:
            if site.name not in picker.options:
                picker.options = (*picker.options, site.name)
            picker.value = site.name
        finally:
            self._syncing = False
        self.notify("Site loaded", f"{site.name}: {len(site.buildings)} buildings.")

    def close(self) -> None:
        """Stop this session's background work, give its worker back, forget its buttons."""
        with self._lock:
            self._closed = True
        self.runner.close()
        self.inspect.close()
        g = self.gui
        for h in (g.upload, g.upload_standpoints, g.area_boundary, self.inspect.upload):
            self.app.guard.unlimit(h)


def _now() -> float:
    import time

    return time.monotonic()


def solver_status(plan: dict[str, Any] | None) -> str:
    """``plan["solver"]["status"]`` (``""`` when absent)."""
    return str(((plan or {}).get("solver") or {}).get("status", ""))


def _merged(shown: Any, report: Any) -> Any:
    """The incumbent shown with the newer bound, gap and time of a bound-only ``report``."""
    import dataclasses

    try:
        return dataclasses.replace(
            shown, bound=report.bound, gap=report.gap, seconds=report.seconds
        )
    except (TypeError, AttributeError):
        return shown


def improving_text(report: Any) -> str:
    """The provisional line: "Improving… 28 standpoints, bound 18, gap 36 %, 12 s"."""
    k = getattr(report, "objective", None)
    bound = float(getattr(report, "bound", 0.0) or 0.0)
    gap = getattr(report, "gap", None)
    secs = float(getattr(report, "seconds", 0.0) or 0.0)
    parts = [f"{k} standpoints" if k is not None else "no plan yet"]
    parts.append(f"bound {bound:.0f}" if np.isfinite(bound) else "bound —")
    if gap is not None and np.isfinite(gap):
        parts.append(f"gap {100 * gap:.0f} %")
    parts.append(f"{secs:.0f} s")
    return "Improving… " + ", ".join(parts) + " (provisional: the solver is still running)"
