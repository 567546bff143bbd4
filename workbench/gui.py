"""The workbench's control panel: widget layout, the legend and the metrics text.

:func:`build_gui` lays the widgets out on one viser GUI (a tab's own ``client.gui``, or the
server's in shared mode) and wires them to a :class:`workbench.session.Session`. Widget handles
are collected in :class:`Gui` (attribute names are stable; tests drive them).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import viser
from numpy.typing import NDArray

from planner.params import NUMERIC_PARAMETERS, PlanParameters
from workbench import scene as sc
from workbench.live import WallColouring
from workbench.messages import metres
from workbench.survey import OBJECTIVE_LABELS

if TYPE_CHECKING:
    from workbench.session import Session

EXPORT_KINDS = ("plan.json", "geojson", "csv", "gpx")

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
#: Parameters chosen from a list: name -> (label, {option shown: value}).
CHOICES: dict[str, tuple[str, dict[str, str]]] = {
    "objective": ("Optimise for", OBJECTIVE_LABELS),
    "walk_model": (
        "Walking paths",
        {"Any direction (free space)": "free", "Along the candidate grid (paper)": "grid"},
    ),
    "registrability": (
        "Scans register when they share",
        {"Enough wall (min overlap)": "length", "Walls facing two ways": "geometry"},
    ),
}
#: Further numeric parameters typed in a number box: name -> (label, min, max, step).
NUMBERS: dict[str, tuple[str, float, float, float]] = {
    "scan_time_s": ("Scan time per station (s)", 1.0, 3600.0, 1.0),
    "walk_speed_mps": ("Walking speed (m/s)", 0.1, 5.0, 0.1),
    "min_constraint_m": ("Min wall in the weaker direction (m)", 0.0, 100.0, 0.5),
}
#: The same names in running text.
WORDS = {
    "grid_step_m": "grid step",
    "min_range_m": "min range",
    "max_range_m": "max range",
    "max_incidence_deg": "max incidence",
    "min_overlap_m": "min overlap",
    "clearance_m": "clearance",
}


def _swatch(rgb: tuple[int, int, int], glyph: str = "●") -> str:
    return f"<span style='color:rgb{tuple(rgb)}'>{glyph}</span>"


LEGEND_MARKDOWN = (
    "<small>"
    f"{_swatch(sc.STANDPOINT_RGB)} standpoint · {_swatch(sc.PINNED_RGB)} pinned (kept by "
    f"re-optimise) · {_swatch(sc.SELECTED_RGB)} selected (drag its arrows) · "
    f"{_swatch(sc.FLAGGED_RGB)} problem (too close to a building)<br>"
    "Numbers: visit order on the route. "
    f"Walls: {_swatch((220, 38, 38), '■')} not scanned {_swatch((0, 105, 26), '■')} scanned "
    f"(darker: more scans) {_swatch((128, 128, 128), '■')} not visible "
    f"{_swatch((125, 105, 160), '■')} enclosed yard<br>"
    f"{_swatch(sc.OVERLAP_RGB, '━')} overlap (scans that register) · "
    f"{_swatch(sc.SLIDING_RGB, '━')} overlap predicted to slide (walls facing one way) · "
    f"{_swatch(sc.ROUTE_RGB, '━')} route · {_swatch(sc.START_RGB)} start · N arrow, scale bar"
    "</small>"
)


@dataclass
class Gui:
    """Every GUI handle of a session (attribute names are stable; tests drive them)."""

    site_picker: Any = None
    upload: Any = None
    site_info: Any = None
    area: Any = None
    area_info: Any = None
    area_bbox: Any = None
    area_draw: Any = None
    area_boundary: Any = None
    area_plan: Any = None
    params: dict[str, Any] = field(default_factory=dict)
    choices: dict[str, Any] = field(default_factory=dict)
    numbers: dict[str, Any] = field(default_factory=dict)
    pending: Any = None
    reset: Any = None
    connectivity: Any = None
    closed_route: Any = None
    time_limit: Any = None
    progress: Any = None
    status: Any = None
    stop: Any = None
    legend: Any = None
    metrics: Any = None
    details: Any = None
    district: Any = None
    tile_info: Any = None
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

    def read_params(self, current: PlanParameters) -> PlanParameters:
        """The parameters the controls show; fields without a control (e.g. ``min_gap_m`` set
        from code) keep their value in ``current``. Raises ParameterError when invalid."""
        values: dict[str, Any] = {n: float(self.params[n].value) for n in NUMERIC_PARAMETERS}
        values |= {n: float(h.value) for n, h in self.numbers.items()}
        values |= {n: CHOICES[n][1][str(h.value)] for n, h in self.choices.items()}
        return current.replace(
            **values,
            connectivity=bool(self.connectivity.value),
            closed_route=bool(self.closed_route.value),
        )

    def show_params(self, params: PlanParameters) -> None:
        """Set every parameter control to ``params`` (ranges widened to fit; a control that
        already shows its value is not touched, so its callback does not run)."""
        for n, h in [*((n, self.params[n]) for n in NUMERIC_PARAMETERS), *self.numbers.items()]:
            v = float(getattr(params, n))
            if v < float(h.min) or v > float(h.max):  # each assignment is a message to the page
                h.min, h.max = min(float(h.min), v), max(float(h.max), v)
            if float(h.value) != v:
                h.value = v
        for n, h in self.choices.items():
            shown = option_of(n, getattr(params, n))
            if h.value != shown:
                h.value = shown
        for h, on in (
            (self.connectivity, params.connectivity),
            (self.closed_route, params.closed_route),
        ):
            if bool(h.value) != bool(on):
                h.value = bool(on)


def option_of(name: str, value: str) -> str:
    """The option the dropdown of parameter ``name`` shows for ``value``."""
    return next(k for k, v in CHOICES[name][1].items() if v == value)


def build_gui(s: Session) -> Gui:
    """Lay out the panel on ``s.target.gui`` and wire it to the session ``s``."""
    gui = s.target.gui
    g = Gui()
    gui.configure_theme(
        control_width="large", dark_mode=False, show_logo=False, show_share_button=False
    )
    gui.add_markdown("**Scan-planning workbench** — stop-and-go TLS")
    g.stop = gui.add_button(
        "Stop and keep best",
        icon=viser.Icon.PLAYER_STOP,
        color="orange",
        visible=False,
        hint="End the solver now and keep the best plan found so far (with its bound)",
    )
    g.stop.on_click(lambda _e: s.stop_solve())
    g.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
    g.status = gui.add_markdown("Ready.")
    with gui.add_folder("Legend", expand_by_default=True):
        g.legend = gui.add_markdown(LEGEND_MARKDOWN)
    with gui.add_folder("Metrics"):
        g.metrics = gui.add_markdown("")
    with gui.add_folder("Details", expand_by_default=False):
        g.details = gui.add_markdown("No messages.")
    g.district = gui.add_folder("District tile", visible=False)
    with g.district:
        g.tile_info = gui.add_markdown("")
    _site_folder(s, g)
    _parameter_folder(s, g)
    _edit_folder(s, g)
    with gui.add_folder("Layers", expand_by_default=False):
        defaults = {"candidates": False}
        for name in sc.LAYERS:
            h = gui.add_checkbox(name.capitalize(), defaults.get(name, True))
            h.on_update(_layer_toggle(s, name))
            g.layers[name] = h
            s.layers[name].visible = defaults.get(name, True)
        g.all_viewsheds = gui.add_checkbox("Viewsheds of all standpoints", False)
        g.all_viewsheds.on_update(lambda _e: s.redraw_viewsheds())
    with gui.add_folder("Export", expand_by_default=False):
        for kind in EXPORT_KINDS:
            b = gui.add_button(f"Download {kind}", icon=viser.Icon.DOWNLOAD)
            b.on_click(functools.partial(_export_clicked, s, kind))
            g.export[kind] = b
    return g


def _layer_toggle(s: Session, name: str) -> Callable[[Any], None]:
    """The callback of layer ``name``'s checkbox."""

    def toggled(event: Any) -> None:
        s.set_layer(name, bool(event.target.value))

    return toggled


def _export_clicked(s: Session, kind: str, event: Any) -> None:
    """The callback of the "Download ``kind``" button."""
    s.on_export(event, kind)


def _site_folder(s: Session, g: Gui) -> None:
    gui = s.target.gui
    with gui.add_folder("Site", expand_by_default=False):
        options = s.app.samples() or ["(none)"]
        name = s.site.name
        if name not in options:
            options = [name, *options]
        g.site_picker = gui.add_dropdown("Sample site", tuple(options), initial_value=name)
        g.site_picker.on_update(s.on_pick_site)
        limit_mb = s.app.options.upload_limit_bytes // 2**20
        g.upload = gui.add_upload_button(
            "Upload GeoJSON / OSM",
            icon=viser.Icon.UPLOAD,
            hint=f"A site file (.geojson, .osm, .osm.gz, .osm.bz2) up to {limit_mb} MB",
        )
        g.upload.on_upload(s.on_upload)
        s.app.guard.limit(g.upload, s.app.options.upload_limit_bytes)
        g.site_info = gui.add_markdown("")
    g.area = gui.add_folder("Choose the area to plan", visible=False)
    with g.area:
        g.area_info = gui.add_markdown("")
        g.area_bbox = gui.add_text(
            "Area (W, S, E, N)", "", hint="west lon, south lat, east lon, north lat"
        )
        g.area_draw = gui.add_button("Draw a box: click two corners", icon=viser.Icon.SQUARE)
        g.area_draw.on_click(lambda _e: s.area.start_drawing())
        g.area_boundary = gui.add_upload_button(
            "Or upload a boundary (GeoJSON)", icon=viser.Icon.FILE_UPLOAD
        )
        g.area_boundary.on_upload(s.area.on_boundary_upload)
        s.app.guard.limit(g.area_boundary, s.app.options.upload_limit_bytes)
        g.area_bbox.on_update(lambda _e: s.area.on_bbox_typed())
        g.area_plan = gui.add_button("Plan this area", icon=viser.Icon.PLAYER_PLAY, color="green")
        g.area_plan.on_click(lambda _e: s.area.confirm())


def _parameter_folder(s: Session, g: Gui) -> None:
    gui = s.target.gui
    with gui.add_folder("Parameters"):
        g.pending = gui.add_markdown("")
        for name in NUMERIC_PARAMETERS:
            lo, hi, step = SLIDER_RANGES[name]
            v = float(getattr(s.params, name))
            h = gui.add_slider(
                LABELS[name], min=min(lo, v), max=max(hi, v), step=step, initial_value=v
            )
            h.on_update(s.on_param_widget)
            g.params[name] = h
        g.connectivity = gui.add_checkbox("Connected overlap graph", s.params.connectivity)
        g.connectivity.on_update(s.on_param_widget)
        g.closed_route = gui.add_checkbox("Closed route", s.params.closed_route)
        g.closed_route.on_update(s.on_param_widget)
        for name, (label, options) in CHOICES.items():
            shown = option_of(name, getattr(s.params, name))
            dropdown = gui.add_dropdown(label, tuple(options), initial_value=shown)
            dropdown.on_update(s.on_param_widget)
            g.choices[name] = dropdown
        for name, (label, lo, hi, step) in NUMBERS.items():
            v = float(getattr(s.params, name))
            box = gui.add_number(label, v, min=min(lo, v), max=max(hi, v), step=step)
            box.on_update(s.on_param_widget)
            g.numbers[name] = box
        g.time_limit = gui.add_number(
            "Time limit (s)", float(s.app.options.time_limit_s), min=1.0, max=3600.0, step=1.0
        )
        g.time_limit.on_update(s.on_param_widget)
        g.reset = gui.add_button("Reset to defaults", icon=viser.Icon.RESTORE)
        g.reset.on_click(lambda _e: s.reset_parameters())


def _edit_folder(s: Session, g: Gui) -> None:
    gui = s.target.gui
    with gui.add_folder("Edit"):
        g.add_mode = gui.add_checkbox("Add by clicking the ground", False)
        g.add_mode.on_update(s.on_add_mode)
        g.selected = gui.add_number("Selected standpoint", -1, min=-1, step=1)
        g.selected.on_update(s.on_selected_widget)
        g.pin = gui.add_button("Pin / unpin selected", icon=viser.Icon.PIN)
        g.pin.on_click(lambda _e: s.toggle_pin())
        g.remove = gui.add_button("Remove selected", icon=viser.Icon.TRASH, color="red")
        g.remove.on_click(lambda _e: s.remove_selected())
        g.upload_standpoints = gui.add_upload_button(
            "Load standpoints (CSV / GeoJSON / plan.json)",
            icon=viser.Icon.FILE_UPLOAD,
            hint="An expert's or an earlier plan: x,y (site CRS) or lon,lat columns",
        )
        g.upload_standpoints.on_upload(s.on_upload_standpoints)
        s.app.guard.limit(g.upload_standpoints, s.app.options.upload_limit_bytes)
        g.check = gui.add_button("Check my plan", icon=viser.Icon.CHECKLIST)
        g.check.on_click(s.on_check)
        g.reoptimise = gui.add_button("Re-optimise (keep pinned)", icon=viser.Icon.REFRESH)
        g.reoptimise.on_click(lambda _e: s.reoptimise())
        g.discard = gui.add_button("Discard edits", icon=viser.Icon.ARROW_BACK_UP)
        g.discard.on_click(lambda _e: s.discard_edits())
        g.check_report = gui.add_markdown("")


def sliding_lines(
    edges: NDArray[np.int64],
    sliding: NDArray[np.bool_] | None,
    links: Any,
    places: NDArray[np.int64],
) -> list[str]:
    """The metrics line about overlap links predicted to let ICP slide (red in the scene;
    :mod:`planner.plan.links`), or nothing while they are not rated (during a drag).
    Standpoints are named as their markers are: by their place on the route (``places``,
    1-based, 0 = not on it: then ``#index``)."""
    if sliding is None or not sliding.any():
        return []

    def name(i: int) -> str:
        return str(int(places[i])) if i < len(places) and places[i] > 0 else f"#{i}"

    names = [f"{name(a)}–{name(b)}" for a, b in edges[sliding][:6].tolist()]
    more = f" and {int(sliding.sum()) - 6} more" if sliding.sum() > 6 else ""
    groups = len(links.rigid_groups) if links is not None else 0
    return [
        f"**Predicted to slide:** {int(sliding.sum())} of {len(edges)} links (red: walls facing "
        f"one way or little shared ground): {', '.join(names)}{more}"
        + (f"; {groups} rigid groups" if groups > 1 else "")
    ]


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
    survey: Sequence[str] = (),
    slivers: Sequence[str] = (),
    sliding: Sequence[str] = (),
) -> str:
    """The metrics panel text (Markdown; plain words, lengths in metres); ``survey`` and
    ``slivers`` are extra lines (:mod:`workbench.survey`) after the route and the walls."""
    lines = [f"**Standpoints:** {n}" + (f" ({n_pinned} pinned)" if n_pinned else "")]
    solver = (plan or {}).get("solver") or {}
    if solver and not edited:
        bound, gap = solver.get("bound"), solver.get("gap")
        if bound is not None:
            g = "" if not gap else f" (this plan is within {100 * gap:.0f} % of that)"
            lines.append(f"**At least needed:** {bound:g} standpoints{g}")
    cov = (plan or {}).get("coverage") or {}
    if colouring is not None:
        obs = colouring.observable_length_m
        uns = colouring.unscanned_length_m
        pct = 100.0 if obs <= 0 else 100.0 * (obs - uns) / obs
        lines.append(f"**Walls scanned:** {pct:.1f} % of {metres(obs)}")
        lines.append(f"**Not scanned:** {metres(uns)}")
    if cov:
        lines.append(
            f"**Cannot be seen:** {metres(cov.get('unobservable_length_m', 0))}; only from an "
            f"enclosed yard: {metres(cov.get('unreachable_length_m', 0))}"
        )
    lines.extend(slivers)
    lines.append(
        f"**Overlap:** {n_edges} pairs of scans, "
        + (
            ("one network by shared wall length" if sliding else "all registrable as one network")
            if connected
            else "NOT one connected network"
        )
    )
    lines.extend(sliding)
    if route_length_m is None:
        lines.append(f"**Route:** — {route_note}".rstrip())
    else:
        lines.append(f"**Route length:** {metres(route_length_m)} {route_note}".rstrip())
    lines.extend(survey)
    if solver and not edited:
        secs = solver.get("seconds")
        status = {"optimal": "proven fewest", "feasible": "best found in the time limit"}.get(
            solver.get("status", ""), solver.get("status", "?")
        )
        t = f"{secs:.1f} s" if isinstance(secs, (int, float)) else "—"
        lines.append(f"**Solve:** {t}, {status}")
    if edited:
        lines.append("*Edited by hand — check or re-optimise.*")
    return "  \n".join(lines)
