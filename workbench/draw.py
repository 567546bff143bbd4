"""Drawing a session's plan layers (a mixin of :class:`workbench.session.Session`).

Every method here runs with the session's lock held and inside ``target.atomic()`` when it
changes more than one node, so a tab never sees a mix of two plans.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from planner.coverage.viewshed import viewshed
from planner.plan.evaluate import clearance_violations
from planner.plan.links import LinkGeometry, link_geometry
from workbench import scene as sc
from workbench.edits import label_heights, visit_order
from workbench.gui import metrics_markdown, sliding_lines
from workbench.live import WallColouring, colour_walls, join_visibility, overlap_edges
from workbench.messages import plain
from workbench.survey import shown_figures, sliver_lines, survey_lines

#: Standpoints closer than this (metres) get stacked labels.
LABEL_SEPARATION_M = 6.0


class PlanDrawing:
    """Scene and metrics drawing of the session state (see :class:`workbench.session.Session`)."""

    #: Wall colours of the standpoints shown (``None`` before the first plan).
    colouring: WallColouring | None
    #: Each overlap edge's shared-wall geometry (``None`` while not rated, e.g. during a drag).
    links: LinkGeometry | None

    # ---- derived state ----------------------------------------------------------------------

    def _recolour(self: Any) -> None:
        vis = join_visibility(list(self.standpoints.vis))
        self.colouring = colour_walls(self._classes, vis)
        self.edges, self.edge_overlap_m = overlap_edges(vis, self.live_params.min_overlap_m)
        self.links = None  # rated on release (_rate_links): the ground term is too slow to drag
        self.flags = {}
        for i, why in clearance_violations(self.site, self.standpoints.xy, self.live_params):
            why = plain(why)
            self.flags[i] = why if i not in self.flags else f"{self.flags[i]}; {why}"

    def _rate_links(self: Any) -> None:
        """Rate each overlap link by its shared walls' geometry (:mod:`planner.plan.links`)."""
        if len(self.edges) == 0:
            self.links = None
            return
        vis = join_visibility(list(self.standpoints.vis))
        self.links = link_geometry(
            self.site, self.live_params, vis, self.standpoints.xy, self.edges
        )

    def _sliding(self: Any) -> np.ndarray | None:
        lg = self.links
        return None if lg is None or len(lg.pose_fixed) != len(self.edges) else ~lg.pose_fixed

    def _connected(self: Any) -> bool:
        k = len(self.standpoints)
        if k <= 1:
            return True
        import scipy.sparse as sp
        from scipy.sparse.csgraph import connected_components

        e = self.edges
        sliding = self._sliding()
        if self.live_params.registrability == "geometry" and sliding is not None:
            e = e[~sliding]  # under geometry a link must fix the pose (as the planner's)
        adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(k, k))
        return connected_components(adj, directed=False)[0] == 1

    def visit_numbers(self: Any) -> np.ndarray:
        """Place of each standpoint on the current route (1-based; 0 = not on it), shape (k,)."""
        return visit_order(self.route_json, len(self.standpoints))

    # ---- text -------------------------------------------------------------------------------

    def _shown_plan(self: Any) -> dict[str, Any] | None:
        """The plan dict the metrics describe: the planner's plan, or while an incumbent of the
        running solve is drawn, its bound, gap and time (status "improving…")."""
        r = self.provisional
        if r is None:
            return self.plan
        bound = float(r.bound) if r.bound is not None and np.isfinite(r.bound) else None
        gap = float(r.gap) if r.gap is not None and np.isfinite(r.gap) else None
        return {
            "solver": {
                "status": "improving… (provisional)",
                "bound": bound,
                "gap": gap,
                "seconds": float(r.seconds),
            }
        }

    def _draw_metrics(self: Any) -> None:
        self.gui.metrics.content = metrics_markdown(
            n=len(self.standpoints),
            n_pinned=int(self.standpoints.pinned.sum()),
            colouring=self.colouring,
            plan=self._shown_plan(),
            route_length_m=self.route_length_m,
            route_note=self.route_note,
            edited=self.edited,
            n_edges=len(self.edges),
            connected=self._connected(),
            sliding=sliding_lines(self.edges, self._sliding(), self.links, self.visit_numbers()),
            survey=survey_lines(
                shown_figures(len(self.standpoints), self.route_length_m, self.live_params),
                objective=self.live_params.objective,
                two_stage=self.two_stage,
                edited=self.edited,
                bound_s=((self.plan or {}).get("solver") or {})
                .get("survey_time", {})
                .get("bound_s"),
            ),
            slivers=()
            if self.edited
            else sliver_lines((self.plan or {}).get("coverage") or {}, self.live_params.min_gap_m),
        )

    def _label(self: Any, i: int, place: int | None = None) -> str:
        if place is None:
            place = int(self.visit_numbers()[i]) if i < len(self.standpoints) else 0
        text = str(place) if place > 0 else "·"
        if self.standpoints.pinned[i]:
            text += " 📌"
        if i in self.flags:
            text += f" ⚠ {self.flags[i]}"
        return text

    def _marker_colour(self: Any, i: int) -> tuple[int, int, int]:
        return sc.standpoint_colour(
            pinned=bool(self.standpoints.pinned[i]),
            flagged=i in self.flags,
            selected=i == self.selected,
        )

    # ---- scene ------------------------------------------------------------------------------

    def _draw_markers(self: Any) -> None:
        scene = self.target.scene
        k = len(self.standpoints)
        for i in [j for j in self._markers if j >= k]:
            scene.remove_by_name(f"/standpoints/{i}")
            self._markers.pop(i, None)
            self._labels.pop(i, None)
        places = self.visit_numbers()
        heights = label_heights(
            self.standpoints.xy, min_sep_m=LABEL_SEPARATION_M, base_m=1.3, step_m=1.6
        )
        for i in range(k):
            m, lab = sc.draw_standpoint(
                scene,
                i,
                self.standpoints.xy[i],
                self.frame,
                text=self._label(i, int(places[i])),
                colour=self._marker_colour(i),
                label_height_m=float(heights[i]),
            )
            m.on_click(functools.partial(_select_clicked, self, i))
            self._markers[i], self._labels[i] = m, lab

    def _update_marker(self: Any, i: int) -> None:
        m = self._markers.get(i)
        if m is None:
            return
        m.position = self.frame.to_local(self.standpoints.xy[i], sc.SCANNER_Z_M)[0]
        m.color = self._marker_colour(i)
        self._labels[i].text = self._label(i)

    def _draw_gizmo(self: Any) -> None:
        i = self.selected
        if i is None or i >= len(self.standpoints):
            self._gizmo.visible = False
            return
        self._gizmo.position = self.frame.to_local(self.standpoints.xy[i], 0.2)[0]
        self._gizmo.visible = True

    def _viewshed(self: Any, i: int) -> Any:
        q = (float(self.standpoints.xy[i, 0]), float(self.standpoints.xy[i, 1]))
        hit = self._viewsheds.get(i)
        if hit is not None and hit[0] == q:
            return hit[1]
        p = self.live_params
        poly = viewshed(
            self.site, q, max_range_m=p.max_range_m, min_range_m=p.min_range_m, index=self._occ
        )
        self._viewsheds[i] = (q, poly)
        return poly

    def redraw_viewsheds(self: Any) -> None:
        """Redraw the viewshed of the selected standpoint (or of all, when ticked)."""
        with self._lock, self.target.atomic():
            scene = self.target.scene
            scene.remove_by_name("/visibility")
            self.layers["visibility"] = scene.add_frame("/visibility", show_axes=False)
            self.layers["visibility"].visible = bool(self.gui.layers["visibility"].value)
            show = (
                range(len(self.standpoints))
                if self.gui.all_viewsheds.value
                else ([self.selected] if self.selected is not None else [])
            )
            for i in show:
                if i < len(self.standpoints):
                    sc.draw_viewshed(
                        scene, str(i), self._viewshed(i), self.frame, selected=i == self.selected
                    )

    def _draw_all_plan_layers(self: Any) -> None:
        scene = self.target.scene
        self.walls_handle = sc.draw_walls(scene, self.site.walls, self.colouring, self.frame)
        if self.prepared is not None:
            c = self.prepared.candidates
            sc.draw_candidates(scene, c.xy, c.reachable, self.frame)
        else:
            scene.remove_by_name("/candidates/points")
        self._draw_markers()
        self._rate_links()
        sc.draw_overlap(scene, self.standpoints.xy, self.edges, self.frame, self._sliding())
        sc.draw_route(scene, self.route_polyline, self.frame)
        self._draw_gizmo()
        self.redraw_viewsheds()
        self._draw_metrics()
        self._set_selected_widget()

    def _set_selected_widget(self: Any) -> None:
        v = -1 if self.selected is None else self.selected
        if int(self.gui.selected.value) != v:
            self.gui.selected.value = v

    def set_layer(self: Any, name: str, visible: bool) -> None:
        """Show or hide one layer (``scene.LAYERS``)."""
        from planner.errors import ParameterError

        if name not in self.layers:
            raise ParameterError(f"Unknown layer {name!r}; use one of {', '.join(sc.LAYERS)}.")
        self.layers[name].visible = visible


def _select_clicked(session: Any, i: int, _event: Any) -> None:
    """Click on standpoint ``i``'s marker: select it."""
    session.select(i)
