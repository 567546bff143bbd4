"""District plans in the workbench (issue 14): a tiled plan shown with level of detail.

A plan written by ``planner plan SITE --tiles auto|SIZE_M`` carries ``solver.tiles`` (one entry
per tile: ``id``, ``outline`` as a WGS84 ring, ``status``, ``objective``, ``bound``, ``seconds``
…, see README "District planning"). :class:`DistrictView` draws such a plan on a session's
scene with few nodes, whatever the number of standpoints:

* ``/district/tiles/<i>``: the outline of tile ``i`` (line segments), its label
  (``/district/tiles/<i>/label``: status, standpoints, gap) and a nearly transparent ground
  quad (``/district/tiles/<i>/pick``) that makes the tile clickable;
* ``/district/standpoints``: every standpoint in **one** point cloud;
* ``/district/walls``: every target wall in **one** line-segments node, coloured by the plan's
  coverage (scanned green, not scanned red, not visible grey, only from an enclosed yard
  purple: the plan's ``coverage.uncovered`` / ``unobservable`` / ``unreachable`` segments);
* clicking a tile (or :meth:`DistrictView.select_tile`) selects it: its standpoints as
  individual markers (``/district/selected/standpoints/<j>``), their overlap edges
  (``/district/selected/overlap``, exact visibility of those standpoints only) and the tile's
  numbers in the panel.

A standpoint belongs to the tile whose outline contains it (tile squares partition the site; a
standpoint on a shared border goes to the first).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import shapely
from numpy.typing import NDArray

from planner.errors import InputFileError
from planner.params import PlanParameters
from workbench import scene as sc
from workbench.live import overlap_edges, standpoint_visibility

if TYPE_CHECKING:
    from workbench.session import Session

TILE_RGB = (70, 70, 70)
TILE_SELECTED_RGB = (255, 170, 0)
SCANNED_RGB = (0, 105, 26)
UNSCANNED_RGB = (220, 38, 38)
UNOBSERVABLE_RGB = (128, 128, 128)
UNREACHABLE_RGB = (125, 105, 160)
#: Height of the tile outlines and labels above the ground, metres.
OUTLINE_Z_M = 0.3
LABEL_Z_M = 25.0


def is_district(plan: dict[str, Any] | None) -> bool:
    """Whether ``plan`` is a tiled (district) plan: ``solver.tiles`` is a non-empty list."""
    tiles = ((plan or {}).get("solver") or {}).get("tiles")
    return isinstance(tiles, list) and len(tiles) > 0


@dataclass(frozen=True, slots=True, eq=False)
class DistrictTiles:
    """The tiles of a district plan, in the site's CRS.

    Attributes
    ----------
    outlines : list of ndarray, each shape (m_i, 2)
        Closed outline ring of each tile (site CRS, metres).
    polygons : ndarray of shapely.Polygon, shape (t,)
    entries : list of dict
        The plan's ``solver.tiles`` entries, in the same order.
    standpoint_tile : ndarray, shape (k,), int64
        Index of the tile each plan standpoint lies in (-1: none).
    xy : ndarray, shape (k, 2)
        The plan's standpoints (site CRS, metres).
    """

    outlines: list[NDArray[np.float64]]
    polygons: NDArray[np.object_]
    entries: list[dict[str, Any]]
    standpoint_tile: NDArray[np.int64]
    xy: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.entries)

    def members(self, i: int) -> NDArray[np.int64]:
        """Indices of the standpoints in tile ``i``."""
        return np.flatnonzero(self.standpoint_tile == i)


def district_tiles(site: Any, plan: dict[str, Any]) -> DistrictTiles:
    """Read ``solver.tiles`` of ``plan`` (WGS84 outlines) into the site's CRS.

    Raises
    ------
    InputFileError
        When a tile has no usable outline (the plan was not written by ``--tiles``).
    """
    entries = list((plan.get("solver") or {}).get("tiles") or [])
    outlines, polys = [], []
    for k, t in enumerate(entries):
        ring = t.get("outline") if isinstance(t, dict) else None
        try:
            ll = np.asarray(ring, float).reshape(-1, 2)
        except (TypeError, ValueError):
            ll = np.zeros((0, 2))
        if len(ll) < 4 or not np.isfinite(ll).all():
            raise InputFileError(
                f"District plan: tile {k} has no outline (solver.tiles[{k}].outline must be a "
                "WGS84 ring of at least 4 [lon, lat] points): plan the site again tile by "
                "tile (planner plan with automatic tiles)."
            )
        xy = np.asarray(site.from_lonlat(ll), float).reshape(-1, 2)
        outlines.append(xy)
        polys.append(shapely.Polygon(xy))
    xy = np.array([[s["x"], s["y"]] for s in plan.get("standpoints", [])], float).reshape(-1, 2)
    arr = np.empty(len(polys), dtype=object)
    arr[:] = polys
    owner = np.full(len(xy), -1, np.int64)
    for i, p in enumerate(polys):
        free = owner < 0
        if not free.any():
            break
        inside = shapely.intersects_xy(p, xy[free, 0], xy[free, 1])
        owner[np.flatnonzero(free)[inside]] = i
    return DistrictTiles(outlines, arr, entries, owner, xy)


def _num(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None


def tile_label(entry: dict[str, Any], n_here: int) -> str:
    """The label of a tile: "tile 3 · optimal · 12 standpoints · gap 8 %"."""
    parts = [f"tile {entry.get('id', '?')}", str(entry.get("status", "?"))]
    parts.append(f"{n_here} standpoints")
    obj, bound = _num(entry.get("objective")), _num(entry.get("bound"))
    if obj and bound is not None:
        parts.append(f"gap {100 * (obj - bound) / obj:.0f} %")
    return " · ".join(parts)


def tile_details(entry: dict[str, Any], n_here: int, n_edges: int) -> str:
    """The panel text of a selected tile (Markdown)."""
    obj, bound = _num(entry.get("objective")), _num(entry.get("bound"))
    lines = [f"**Tile {entry.get('id', '?')}** — {entry.get('status', '?')}"]
    lines.append(f"**Standpoints here (stitched plan):** {n_here}")
    if obj is not None:
        g = f", gap {100 * (obj - bound) / obj:.0f} %" if obj and bound is not None else ""
        b = f"{bound:g}" if bound is not None else "—"
        lines.append(f"**Tile solve:** {obj:g} standpoints, at least {b}{g}")
    secs = _num(entry.get("seconds"))
    if secs is not None:
        lines.append(f"**Solve time:** {secs:.1f} s")
    for key, what in (("candidates", "candidates"), ("walls", "walls owned")):
        v = entry.get(key)
        if isinstance(v, int):
            lines.append(f"**{what.capitalize()}:** {v:,}")
    lines.append(f"**Overlap:** {n_edges} pairs of scans among these standpoints")
    if entry.get("in_global_bound"):
        lines.append("Counted in the district's lower bound.")
    if entry.get("message"):
        lines.append(str(entry["message"]))
    return "  \n".join(lines)


def district_summary(plan: dict[str, Any], tiles: DistrictTiles) -> str:
    """The metrics text of a district plan (Markdown)."""
    solver = plan.get("solver") or {}
    cov = plan.get("coverage") or {}
    k = len(tiles.xy)
    lines = [f"**District plan:** {len(tiles)} tiles, {k:,} standpoints"]
    bound, gap = _num(solver.get("bound")), _num(solver.get("gap"))
    if bound is not None:
        g = f" (this plan is within {100 * gap:.0f} % of that)" if gap else ""
        lines.append(f"**At least needed:** {bound:g} standpoints{g}")
    pct = _num(cov.get("coverage_pct"))
    if pct is not None:
        lines.append(f"**Walls scanned:** {pct:.1f} %")
    statuses: dict[str, int] = {}
    for e in tiles.entries:
        statuses[str(e.get("status"))] = statuses.get(str(e.get("status")), 0) + 1
    lines.append("**Tiles:** " + ", ".join(f"{n} {s}" for s, n in sorted(statuses.items())))
    if solver.get("message"):
        lines.append(str(solver["message"]))
    lines.append("*Click a tile to see its standpoints, overlap and numbers.*")
    return "  \n".join(lines)


def _segments(plan: dict[str, Any], key: str) -> NDArray[np.float64]:
    cov = plan.get("coverage") or {}
    try:
        return np.asarray(cov.get(key) or [], float).reshape(-1, 4)
    except (TypeError, ValueError):
        return np.zeros((0, 4))


def wall_segments(site: Any, plan: dict[str, Any]) -> tuple[NDArray[np.float64], NDArray[np.uint8]]:
    """Every target wall (scanned green), then the plan's not visible, enclosed-yard and not
    scanned stretches drawn over them: segments (n, 4) site CRS and colours (n, 3)."""
    w = site.walls
    base = np.hstack([w.start[w.target], w.end[w.target]]).reshape(-1, 4)
    parts = [(base, SCANNED_RGB)]
    for key, colour in (
        ("unobservable", UNOBSERVABLE_RGB),
        ("unreachable", UNREACHABLE_RGB),
        ("uncovered", UNSCANNED_RGB),
    ):
        parts.append((_segments(plan, key), colour))
    seg = np.vstack([p for p, _ in parts])
    rgb = np.vstack([np.tile(np.asarray(c, np.uint8), (len(p), 1)) for p, c in parts])
    return seg, rgb.astype(np.uint8)


def plan_params(plan: dict[str, Any], fallback: PlanParameters) -> PlanParameters:
    """The plan's parameters (``fallback`` when absent or unreadable)."""
    data = plan.get("parameters")
    if not isinstance(data, dict):
        return fallback
    try:
        return PlanParameters.from_json(data)
    except (ValueError, TypeError, KeyError):
        return fallback


class DistrictView:
    """A district plan drawn on a session's scene (see the module docstring).

    Public state: ``plan``, ``tiles`` (:class:`DistrictTiles`), ``selected`` (tile index or
    ``None``), ``selected_edges`` (overlap pairs of the selected tile, indices into its
    members), ``draw_seconds`` (server time of the last :meth:`show`).
    """

    def __init__(self, session: Session) -> None:
        self.s = session
        self.plan: dict[str, Any] | None = None
        self.tiles: DistrictTiles | None = None
        self.selected: int | None = None
        self.selected_edges = np.zeros((0, 2), np.int64)
        self.draw_seconds = 0.0
        self._outlines: list[Any] = []

    @property
    def active(self) -> bool:
        return self.plan is not None

    def show(self, plan: dict[str, Any]) -> DistrictTiles:
        """Draw the district plan (replacing any earlier one); returns its tiles."""
        import time

        t0 = time.perf_counter()
        s = self.s
        tiles = district_tiles(s.site, plan)
        scene = s.target.scene
        frame = s.frame
        with s.target.atomic():
            scene.remove_by_name("/district")
            scene.add_frame("/district", show_axes=False)
            self._outlines = []
            for i, ring in enumerate(tiles.outlines):
                self._outlines.append(self._draw_tile(i, ring, tiles))
            k = len(tiles.xy)
            if k:
                scene.add_point_cloud(
                    "/district/standpoints",
                    points=frame.to_local(tiles.xy, sc.SCANNER_Z_M).astype(np.float32),
                    colors=np.tile(np.asarray(sc.STANDPOINT_RGB, np.uint8), (k, 1)),
                    point_size=1.6,
                    point_shape="circle",
                    precision="float32",
                )
            seg, rgb = wall_segments(s.site, plan)
            if len(seg):
                a = frame.to_local(seg[:, :2], 0.5)
                b = frame.to_local(seg[:, 2:], 0.5)
                lift = np.zeros((len(seg), 1))
                lift[len(seg) - _overlay_count(plan) :] = 0.05  # problems drawn on top
                a[:, 2:] += lift
                b[:, 2:] += lift
                scene.add_line_segments(
                    "/district/walls",
                    points=np.stack([a, b], axis=1).astype(np.float32),
                    colors=np.repeat(rgb[:, None, :], 2, axis=1),
                    thickness=3.0,
                    thickness_units="screen",
                )
        self.plan, self.tiles, self.selected = plan, tiles, None
        self.selected_edges = np.zeros((0, 2), np.int64)
        self.draw_seconds = time.perf_counter() - t0
        return tiles

    def _draw_tile(self, i: int, ring: NDArray[np.float64], tiles: DistrictTiles) -> Any:
        s = self.s
        scene, frame = s.target.scene, s.frame
        p = frame.to_local(ring, OUTLINE_Z_M)
        line = scene.add_line_segments(
            f"/district/tiles/{i}",
            points=np.stack([p[:-1], p[1:]], axis=1).astype(np.float32),
            colors=TILE_RGB,
            thickness=2.5,
            thickness_units="screen",
        )
        poly = tiles.polygons[i]
        c = np.asarray(poly.representative_point().coords, float).reshape(1, 2)
        scene.add_label(
            f"/district/tiles/{i}/label",
            tile_label(tiles.entries[i], len(tiles.members(i))),
            position=tuple(frame.to_local(c, LABEL_Z_M)[0]),
            anchor="bottom-center",
            font_screen_scale=0.8,
        )
        v, f = sc.flat_mesh(poly, frame, 0.02)
        if len(f):
            pick = scene.add_mesh_simple(
                f"/district/tiles/{i}/pick",
                v,
                f,
                color=TILE_SELECTED_RGB,
                opacity=0.04,
                side="double",
                cast_shadow=False,
                receive_shadow=False,
            )
            pick.on_click(functools.partial(_tile_clicked, self, i))
        return line

    def select_tile(self, i: int | None) -> None:
        """Select tile ``i`` (``None``: none): its standpoints, overlap edges and numbers."""
        s = self.s
        tiles = self.tiles
        if tiles is None or self.plan is None:
            return
        if i is not None and not 0 <= i < len(tiles):
            i = None
        scene, frame = s.target.scene, s.frame
        params = plan_params(self.plan, s.params)
        with s._lock:
            edges = np.zeros((0, 2), np.int64)
            members = tiles.members(i) if i is not None else np.zeros(0, np.int64)
            xy = tiles.xy[members]
            if len(xy) >= 2:
                vis = standpoint_visibility(s.site, xy, params)
                edges, _ = overlap_edges(vis, params.min_overlap_m)
            with s.target.atomic():
                scene.remove_by_name("/district/selected")
                for j, line in enumerate(self._outlines):
                    rgb = TILE_SELECTED_RGB if j == i else TILE_RGB
                    n = len(line.points)
                    line.colors = np.tile(np.asarray(rgb, np.uint8), (n, 2, 1))
                if i is not None:
                    scene.add_frame("/district/selected", show_axes=False)
                    for j, q in enumerate(xy):
                        scene.add_icosphere(
                            f"/district/selected/standpoints/{j}",
                            radius=0.9,
                            color=sc.SELECTED_RGB,
                            position=tuple(frame.to_local(q, sc.SCANNER_Z_M)[0]),
                            subdivisions=2,
                        )
                    if len(edges):
                        p = frame.to_local(xy, sc.SCANNER_Z_M)
                        scene.add_line_segments(
                            "/district/selected/overlap",
                            np.stack([p[edges[:, 0]], p[edges[:, 1]]], axis=1).astype(np.float32),
                            sc.OVERLAP_RGB,
                            thickness=0.25,
                        )
            self.selected, self.selected_edges = i, edges
            s.gui.tile_info.content = (
                "" if i is None else tile_details(tiles.entries[i], len(xy), len(edges))
            )

    def clear(self) -> None:
        """Remove the district layer (a new site or plan replaces it)."""
        if self.plan is None:
            return
        self.s.target.scene.remove_by_name("/district")
        self.plan = self.tiles = self.selected = None
        self._outlines = []
        self.s.gui.tile_info.content = ""


def _overlay_count(plan: dict[str, Any]) -> int:
    return sum(len(_segments(plan, k)) for k in ("unobservable", "unreachable", "uncovered"))


def _tile_clicked(view: DistrictView, i: int, _event: Any) -> None:
    """Click on tile ``i``'s ground quad: select it (a second click deselects it)."""
    view.select_tile(None if view.selected == i else i)
