"""Drawing the site, the coloured walls and a plan into a viser scene.

Coordinates: the scene shows the site in its metric CRS with z up, shifted by a round
``origin`` (the boundary's centre rounded to 10 m) so that the float32 the browser draws with
keeps millimetres (UTM northings of 5 600 000 m would lose half a metre). ``local = xy -
origin``; :meth:`Frame.to_site` goes back.

Node names are paths; each layer hangs under its own frame so one checkbox hides it:

``/site`` (``ground``, ``boundary``, ``buildings``, ``obstacles``, ``restricted``), ``/walls``
(``panels``), ``/candidates`` (``points``), ``/standpoints`` (``{i}`` markers with ``{i}/label``),
``/visibility`` (``{i}`` translucent ground polygons), ``/overlap`` (``edges``), ``/route``
(``path``, ``arrows``, ``start``), and ``/drag`` (the gizmo on the selected standpoint).

The geometry builders (:func:`extrude`, :func:`flat_mesh`, :func:`wall_panels`) are pure
functions of numpy/shapely input; the ``draw_*`` functions only send them to the scene.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
import viser
from numpy.typing import ArrayLike, NDArray
from shapely.geometry.base import BaseGeometry

from planner.site.model import Site
from planner.site.walls import Walls
from workbench.live import WallColouring

LAYERS = ("site", "walls", "candidates", "standpoints", "visibility", "overlap", "route")
BUILDING_RGB = (184, 172, 156)
OBSTACLE_RGB = (120, 96, 80)
GROUND_RGB = (226, 233, 219)
OUTER_GROUND_RGB = (196, 201, 190)
RESTRICTED_RGB = (235, 120, 40)
BOUNDARY_RGB = (40, 40, 40)
CANDIDATE_RGB = (90, 110, 140)
POCKET_RGB = (190, 150, 210)
STANDPOINT_RGB = (30, 90, 200)
PINNED_RGB = (240, 160, 20)
FLAGGED_RGB = (215, 25, 25)
SELECTED_RGB = (255, 230, 0)
OVERLAP_RGB = (255, 140, 0)
#: Overlap links whose shared walls are predicted to let ICP slide (planner.plan.links).
SLIDING_RGB = (220, 20, 60)
ROUTE_RGB = (20, 80, 235)
START_RGB = (20, 170, 60)
VIEWSHED_RGB = (60, 140, 255)
#: Height of the scanner head above the ground (markers and overlap edges), metres.
SCANNER_Z_M = 1.5
#: Wall panels stand this far (metres) in front of the facade and are this thick.
PANEL_OFFSET_M = 0.02
PANEL_THICKNESS_M = 0.12

# A unit box x in [0, 1] (along the wall), y in [-1, 0] (rotated onto the outward normal),
# z in [0, 1] (up), scaled per instance to (length, thickness, height).
_BOX_V = np.array(
    [[0, -1, 0], [1, -1, 0], [1, 0, 0], [0, 0, 0], [0, -1, 1], [1, -1, 1], [1, 0, 1], [0, 0, 1]],
    dtype=np.float32,
)
_BOX_F = np.array(
    [
        [0, 2, 1],
        [0, 3, 2],
        [4, 5, 6],
        [4, 6, 7],
        [0, 1, 5],
        [0, 5, 4],
        [1, 2, 6],
        [1, 6, 5],
        [2, 3, 7],
        [2, 7, 6],
        [3, 0, 4],
        [3, 4, 7],
    ],
    dtype=np.uint32,
)


@dataclass(frozen=True, slots=True)
class Frame:
    """The scene's origin in the site CRS (metres): ``local = site - origin``."""

    origin: tuple[float, float]

    @classmethod
    def for_site(cls, site: Site) -> Frame:
        c = site.boundary.centroid
        return cls((round(c.x / 10.0) * 10.0, round(c.y / 10.0) * 10.0))

    def to_local(self, xy: ArrayLike, z: float | NDArray[np.float64] = 0.0) -> NDArray[np.float64]:
        """Site ``(n, 2)`` -> scene ``(n, 3)`` float64 with the given height(s)."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        zz = np.broadcast_to(np.asarray(z, dtype=float), (len(xy),))
        return np.column_stack([xy[:, 0] - self.origin[0], xy[:, 1] - self.origin[1], zz])

    def to_site(self, local: NDArray[np.float64]) -> NDArray[np.float64]:
        """Scene ``(n, 2 or 3)`` -> site CRS ``(n, 2)``."""
        p = np.asarray(local, dtype=float).reshape(-1, np.shape(local)[-1])
        return p[:, :2] + np.asarray(self.origin)


# --------------------------------------------------------------------------------------------
# Pure geometry builders
# --------------------------------------------------------------------------------------------


def _polygons(geoms: Any) -> list[shapely.Polygon]:
    out: list[shapely.Polygon] = []
    for g in np.atleast_1d(np.asarray(geoms, dtype=object)):
        if g is None or g.is_empty:
            continue
        out.extend(p for p in shapely.get_parts(g) if p.geom_type == "Polygon" and p.area > 0)
    return out


def _triangulate(poly: shapely.Polygon) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Ear-cut triangulation of a polygon with holes: vertices (n, 2), CCW faces (m, 3)."""
    import mapbox_earcut

    rings = [np.asarray(poly.exterior.coords)[:-1]]
    rings += [np.asarray(r.coords)[:-1] for r in poly.interiors]
    verts = np.concatenate(rings)
    ends = np.cumsum([len(r) for r in rings]).astype(np.uint32)
    faces = mapbox_earcut.triangulate_float64(verts, ends).reshape(-1, 3).astype(np.int64)
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    u, w = b - a, c - a
    cw = u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0] < 0
    faces[cw] = faces[cw][:, ::-1]
    return verts, faces


def extrude(
    polygons: Any, heights_m: NDArray[np.float64], frame: Frame
) -> tuple[NDArray[np.float32], NDArray[np.uint32]]:
    """Prisms of footprints (site CRS) to their heights, in scene coordinates.

    Faces are oriented outwards (roofs up, walls away from the material).

    Returns
    -------
    vertices : ndarray, shape (v, 3), float32
    faces : ndarray, shape (f, 3), uint32
    """
    verts, faces, base = [], [], 0
    heights = np.atleast_1d(np.asarray(heights_m, dtype=float))
    for geom, h in zip(np.atleast_1d(np.asarray(polygons, dtype=object)), heights, strict=True):
        h = float(max(h, 0.1))
        for poly in _polygons(geom):
            poly = shapely.orient_polygons(poly, exterior_cw=False)  # material on the left
            v2, f = _triangulate(poly)
            v2 = v2 - np.asarray(frame.origin)
            n = len(v2)
            top = np.column_stack([v2, np.full(n, h)])
            bottom = np.column_stack([v2, np.zeros(n)])
            # side quads: ring edges a -> b, vertices (a0, b0, b1, a1)
            lengths = [len(poly.exterior.coords) - 1] + [len(r.coords) - 1 for r in poly.interiors]
            starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
            a = np.concatenate([np.arange(s, s + m) for s, m in zip(starts, lengths, strict=True)])
            b = np.concatenate(
                [s + (np.arange(m) + 1) % m for s, m in zip(starts, lengths, strict=True)]
            )
            sides = np.concatenate(
                [np.stack([a + n, b + n, b], axis=1), np.stack([a + n, b, a], axis=1)]
            )  # bottom indices are 0..n-1 shifted by n; top 0..n-1
            verts.append(np.concatenate([top, bottom]))
            faces.append(np.concatenate([f, f[:, ::-1] + n, sides]) + base)
            base += 2 * n
    if not verts:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32)
    return np.concatenate(verts).astype(np.float32), np.concatenate(faces).astype(np.uint32)


def flat_mesh(
    geometry: BaseGeometry | Any, frame: Frame, z: float = 0.0
) -> tuple[NDArray[np.float32], NDArray[np.uint32]]:
    """Triangulated (multi)polygon(s) at height ``z``, scene coordinates, faces up."""
    verts, faces, base = [], [], 0
    for poly in _polygons(geometry):
        v2, f = _triangulate(poly)
        if len(f) == 0:
            continue
        v2 = v2 - np.asarray(frame.origin)
        verts.append(np.column_stack([v2, np.full(len(v2), z)]))
        faces.append(f + base)
        base += len(v2)
    if not verts:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32)
    return np.concatenate(verts).astype(np.float32), np.concatenate(faces).astype(np.uint32)


def ring_segments(geometry: BaseGeometry, frame: Frame, z: float) -> NDArray[np.float32]:
    """Every ring edge of a (multi)polygon as line segments, shape (n, 2, 3), scene coords."""
    segs = []
    for poly in _polygons(geometry):
        for ring in [poly.exterior, *poly.interiors]:
            c = np.asarray(ring.coords)
            segs.append(np.stack([frame.to_local(c[:-1], z), frame.to_local(c[1:], z)], axis=1))
    return np.concatenate(segs).astype(np.float32) if segs else np.zeros((0, 2, 3), np.float32)


@dataclass(frozen=True, slots=True, eq=False)
class Panels:
    """Instances of the unit wall box: one per coloured wall stretch (scene coordinates).

    Attributes
    ----------
    positions : ndarray, shape (m, 3), float32
    wxyzs : ndarray, shape (m, 4), float32
        Rotation about z onto the wall direction.
    scales : ndarray, shape (m, 3), float32
        (length, thickness, height), metres.
    colors : ndarray, shape (m, 3), uint8
    """

    positions: NDArray[np.float32]
    wxyzs: NDArray[np.float32]
    scales: NDArray[np.float32]
    colors: NDArray[np.uint8]


def wall_panels(walls: Walls, colouring: WallColouring, frame: Frame) -> Panels:
    """The coloured facade panels of a :class:`~workbench.live.WallColouring`."""
    p0, p1 = colouring.endpoints(walls)
    w = colouring.wall
    n = walls.normal[w]
    d = walls.direction[w]
    length = np.maximum(colouring.t1 - colouring.t0, 1e-3)
    pos = frame.to_local(p0 + n * PANEL_OFFSET_M, 0.0)
    theta = np.arctan2(d[:, 1], d[:, 0])
    wxyz = np.column_stack(
        [np.cos(theta / 2), np.zeros_like(theta), np.zeros_like(theta), np.sin(theta / 2)]
    )
    scales = np.column_stack(
        [length, np.full_like(length, PANEL_THICKNESS_M), walls.height_m[w] + 0.02]
    )
    del p1
    return Panels(
        pos.astype(np.float32),
        wxyz.astype(np.float32),
        scales.astype(np.float32),
        colouring.colours(),
    )


def polyline_segments(polyline_xy: NDArray[np.float64], frame: Frame, z: float) -> NDArray:
    """A polyline (site CRS, shape (m, 2)) as line segments (m-1, 2, 3) in the scene."""
    p = frame.to_local(polyline_xy, z)
    if len(p) < 2:
        return np.zeros((0, 2, 3), np.float32)
    return np.stack([p[:-1], p[1:]], axis=1).astype(np.float32)


def route_arrows(
    polyline_xy: NDArray[np.float64], frame: Frame, z: float, *, spacing_m: float = 12.0
) -> NDArray[np.float32]:
    """Short arrows along a route every ``spacing_m`` of walking, shape (a, 2, 3)."""
    p = np.asarray(polyline_xy, dtype=float).reshape(-1, 2)
    if len(p) < 2:
        return np.zeros((0, 2, 3), np.float32)
    seg = np.hypot(*np.diff(p, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = cum[-1]
    if total <= 0:
        return np.zeros((0, 2, 3), np.float32)
    at = np.arange(spacing_m / 2, total, spacing_m)
    i = np.clip(np.searchsorted(cum, at, side="right") - 1, 0, len(seg) - 1)
    frac = (at - cum[i]) / np.maximum(seg[i], 1e-12)
    mid = p[i] + (p[i + 1] - p[i]) * frac[:, None]
    u = (p[i + 1] - p[i]) / np.maximum(seg[i], 1e-12)[:, None]
    a = frame.to_local(mid - u * 0.9, z)
    b = frame.to_local(mid + u * 0.9, z)
    return np.stack([a, b], axis=1).astype(np.float32)


# --------------------------------------------------------------------------------------------
# Drawing (thin wrappers that send the geometry)
# --------------------------------------------------------------------------------------------


def add_layer_frames(scene: viser.SceneApi) -> dict[str, viser.FrameHandle]:
    """One invisible-axes frame per layer (their ``visible`` flag hides the layer)."""
    return {name: scene.add_frame(f"/{name}", show_axes=False) for name in LAYERS}


def draw_site(scene: viser.SceneApi, site: Site, frame: Frame) -> dict[str, Any]:
    """Ground, boundary outline, extruded buildings and obstacles, restricted areas."""
    out: dict[str, Any] = {}
    minx, miny, maxx, maxy = site.boundary.bounds
    pad = 0.3 * max(maxx - minx, maxy - miny)
    outer = shapely.box(minx - pad, miny - pad, maxx + pad, maxy + pad)
    v, f = flat_mesh(outer, frame, -0.03)
    out["outer"] = scene.add_mesh_simple(
        "/site/outer", v, f, color=OUTER_GROUND_RGB, side="double", cast_shadow=False
    )
    v, f = flat_mesh(site.boundary, frame, -0.01)
    out["ground"] = scene.add_mesh_simple(
        "/site/ground", v, f, color=GROUND_RGB, side="double", cast_shadow=False
    )
    out["boundary"] = scene.add_line_segments(
        "/site/boundary",
        ring_segments(site.boundary, frame, 0.03),
        BOUNDARY_RGB,
        thickness=0.25,
    )
    v, f = extrude(site.buildings, site.building_heights_m, frame)
    out["buildings"] = scene.add_mesh_simple(
        "/site/buildings", v, f, color=BUILDING_RGB, flat_shading=True
    )
    if len(site.obstacles):
        v, f = extrude(site.obstacles, site.obstacle_heights_m, frame)
        out["obstacles"] = scene.add_mesh_simple(
            "/site/obstacles", v, f, color=OBSTACLE_RGB, flat_shading=True
        )
    else:
        scene.remove_by_name("/site/obstacles")
    if len(site.restricted):
        union = shapely.union_all(site.restricted)
        v, f = flat_mesh(union, frame, 0.02)
        out["restricted"] = scene.add_mesh_simple(
            "/site/restricted",
            v,
            f,
            color=RESTRICTED_RGB,
            opacity=0.45,
            side="double",
            cast_shadow=False,
        )
        out["restricted_outline"] = scene.add_line_segments(
            "/site/restricted_outline",
            ring_segments(union, frame, 0.04),
            RESTRICTED_RGB,
            thickness=0.2,
        )
    else:
        scene.remove_by_name("/site/restricted")
        scene.remove_by_name("/site/restricted_outline")
    return out


def draw_walls(
    scene: viser.SceneApi,
    walls: Walls,
    colouring: WallColouring,
    frame: Frame,
    *,
    existing: viser.BatchedMeshHandle | None = None,
) -> viser.BatchedMeshHandle:
    """The facade panels coloured by coverage (one batched mesh).

    With ``existing`` holding as many instances as needed, its arrays are updated in place
    (cheaper for the browser during a drag than replacing the node); otherwise it is replaced.
    """
    pan = wall_panels(walls, colouring, frame)
    if existing is not None and len(existing.batched_positions) == len(pan.positions):
        existing.batched_positions = pan.positions
        existing.batched_wxyzs = pan.wxyzs
        existing.batched_scales = pan.scales
        existing.batched_colors = pan.colors
        return existing
    return scene.add_batched_meshes_simple(
        "/walls/panels",
        _BOX_V,
        _BOX_F,
        batched_wxyzs=pan.wxyzs,
        batched_positions=pan.positions,
        batched_scales=pan.scales,
        batched_colors=pan.colors,
        lod="off",
        flat_shading=True,
        cast_shadow=False,
    )


def draw_candidates(
    scene: viser.SceneApi, xy: NDArray[np.float64], reachable: NDArray[np.bool_], frame: Frame
) -> viser.PointCloudHandle:
    """Candidate grid points on the ground (pocket candidates in a lighter colour)."""
    colors = np.where(np.asarray(reachable)[:, None], CANDIDATE_RGB, POCKET_RGB).astype(np.uint8)
    return scene.add_point_cloud(
        "/candidates/points",
        frame.to_local(xy, 0.06).astype(np.float32),
        colors.reshape(-1, 3),
        point_size=0.25,
        point_shape="circle",
        precision="float32",
    )


def standpoint_colour(*, pinned: bool, flagged: bool, selected: bool) -> tuple[int, int, int]:
    """Marker colour: flagged (red) > selected (yellow) > pinned (amber) > plain (blue)."""
    if flagged:
        return FLAGGED_RGB
    if selected:
        return SELECTED_RGB
    return PINNED_RGB if pinned else STANDPOINT_RGB


def draw_standpoint(
    scene: viser.SceneApi,
    i: int,
    xy: NDArray[np.float64],
    frame: Frame,
    *,
    text: str,
    colour: tuple[int, int, int],
    label_height_m: float = 1.3,
) -> tuple[viser.IcosphereHandle, viser.LabelHandle]:
    """Marker ``/standpoints/{i}`` at scanner height and its label ``label_height_m`` above."""
    pos = frame.to_local(xy, SCANNER_Z_M)[0]
    marker = scene.add_icosphere(
        f"/standpoints/{i}", radius=0.8, color=colour, position=pos, subdivisions=2
    )
    label = scene.add_label(
        f"/standpoints/{i}/label",
        text,
        position=(0.0, 0.0, float(label_height_m)),
        anchor="bottom-center",
        font_screen_scale=0.9,
    )
    return marker, label


def draw_viewshed(
    scene: viser.SceneApi, name: str, polygon: BaseGeometry, frame: Frame, *, selected: bool
) -> viser.MeshHandle | None:
    """A translucent ground polygon ``/visibility/{name}`` (removed when empty)."""
    v, f = flat_mesh(polygon, frame, 0.05 if selected else 0.04)
    if len(f) == 0:
        scene.remove_by_name(f"/visibility/{name}")
        return None
    return scene.add_mesh_simple(
        f"/visibility/{name}",
        v,
        f,
        color=VIEWSHED_RGB,
        opacity=0.35 if selected else 0.12,
        side="double",
        cast_shadow=False,
        receive_shadow=False,
    )


def draw_overlap(
    scene: viser.SceneApi,
    xy: NDArray[np.float64],
    edges: NDArray[np.int64],
    frame: Frame,
    sliding: NDArray[np.bool_] | None = None,
) -> viser.LineSegmentsHandle | None:
    """Overlap graph edges between the markers: orange (``/overlap/edges``), and the links
    predicted to slide (``sliding``, :mod:`planner.plan.links`) thin red
    (``/overlap/sliding``)."""
    slide = np.zeros(len(edges), bool) if sliding is None else np.asarray(sliding, bool)
    p = frame.to_local(xy, SCANNER_Z_M)
    pts = np.stack([p[edges[:, 0]], p[edges[:, 1]]], axis=1).astype(np.float32)
    if slide.any():
        scene.add_line_segments("/overlap/sliding", pts[slide], SLIDING_RGB, thickness=0.12)
    else:
        scene.remove_by_name("/overlap/sliding")
    if slide.all():
        scene.remove_by_name("/overlap/edges")
        return None
    return scene.add_line_segments("/overlap/edges", pts[~slide], OVERLAP_RGB, thickness=0.18)


def draw_route(
    scene: viser.SceneApi, polyline_xy: NDArray[np.float64] | None, frame: Frame
) -> dict[str, Any]:
    """Route path (blue), direction arrows and the start marker; removed when ``None``."""
    if polyline_xy is None or len(polyline_xy) == 0:
        for n in ("path", "arrows", "start", "start_label"):
            scene.remove_by_name(f"/route/{n}")
        return {}
    out: dict[str, Any] = {}
    segs = polyline_segments(polyline_xy, frame, 0.15)
    if len(segs):
        out["path"] = scene.add_line_segments("/route/path", segs, ROUTE_RGB, thickness=0.35)
    arrows = route_arrows(polyline_xy, frame, 0.3)
    if len(arrows):
        out["arrows"] = scene.add_arrows(
            "/route/arrows",
            arrows,
            ROUTE_RGB,
            shaft_radius=0.12,
            head_radius=0.45,
            head_length=0.8,
        )
    else:
        scene.remove_by_name("/route/arrows")
    start = frame.to_local(polyline_xy[:1], 0.2)[0]
    out["start"] = scene.add_cylinder(
        "/route/start", radius=1.0, height=0.25, color=START_RGB, position=start
    )
    out["start_label"] = scene.add_label(  # below the disc: the drag gizmo stays free
        "/route/start_label",
        "start",
        position=start + np.array([0.0, -1.4, 0.0]),
        anchor="top-center",
    )
    return out


def nice_length_m(extent_m: float) -> float:
    """A round scale-bar length, about a fifth of ``extent_m`` (1, 2 or 5 times a power of 10)."""
    target = max(extent_m / 5.0, 1.0)
    p = 10.0 ** math.floor(math.log10(target))
    return float(max(m * p for m in (1.0, 2.0, 5.0) if m * p <= target))


def draw_compass(scene: viser.SceneApi, site: Site, frame: Frame) -> dict[str, Any]:
    """A scale bar and a north arrow below the site's south-west corner (layer ``/site``).

    North is the site CRS's grid north (+y; in UTM within a degree or two of true north).
    """
    minx, miny, maxx, maxy = site.boundary.bounds
    extent = max(maxx - minx, maxy - miny, 20.0)
    length = nice_length_m(extent)
    x0, y0 = minx, miny - 0.06 * extent  # just outside the boundary: clear of standpoints
    z = 0.12
    bar = frame.to_local([[x0, y0], [x0 + length, y0]], z).astype(np.float32)
    ticks = frame.to_local(
        [
            [x0, y0 - 0.01 * extent],
            [x0, y0 + 0.01 * extent],
            [x0 + length, y0 - 0.01 * extent],
            [x0 + length, y0 + 0.01 * extent],
        ],
        z,
    ).astype(np.float32)
    segs = np.stack([bar, ticks[:2], ticks[2:]])
    out: dict[str, Any] = {
        "scale": scene.add_line_segments("/site/compass/scale", segs, (20, 20, 20), thickness=0.4),
        "scale_label": scene.add_label(
            "/site/compass/scale_label",
            f"{length:g} m",
            position=frame.to_local([[x0 + length / 2, y0 + 0.015 * extent]], z)[0],
            anchor="bottom-center",
        ),
    }
    arrow_len = 0.08 * extent
    ax, ay = x0 - 0.05 * extent, y0 - 0.03 * extent
    a = frame.to_local([[ax, ay], [ax, ay + arrow_len]], z).astype(np.float32)
    out["north"] = scene.add_arrows(
        "/site/compass/north",
        a[None, :, :],
        (20, 20, 20),
        shaft_radius=0.04 * arrow_len,
        head_radius=0.12 * arrow_len,
        head_length=0.3 * arrow_len,
    )
    out["north_label"] = scene.add_label(
        "/site/compass/north_label",
        "N",
        position=frame.to_local([[ax, ay + 1.08 * arrow_len]], z)[0],
        anchor="bottom-center",
    )
    return out


def camera_pose(site: Site, frame: Frame) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A camera position and look-at point that show the whole site from the south-east."""
    minx, miny, maxx, maxy = site.boundary.bounds
    c = frame.to_local([[(minx + maxx) / 2, (miny + maxy) / 2]], 0.0)[0]
    size = max(maxx - minx, maxy - miny, 20.0)
    eye = c + np.array([0.3 * size, -0.72 * size, 0.62 * size])
    return eye, c


def ray_ground_hit(
    origin: tuple[float, float, float], direction: tuple[float, float, float]
) -> NDArray[np.float64] | None:
    """Where a click ray (scene coordinates) meets the ground ``z = 0``; ``None`` if it misses."""
    o = np.asarray(origin, dtype=float)
    d = np.asarray(direction, dtype=float)
    if abs(d[2]) < 1e-9:
        return None
    s = -o[2] / d[2]
    if not math.isfinite(s) or s <= 0:
        return None
    return o + s * d
