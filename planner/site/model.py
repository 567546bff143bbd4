"""Sites: buildings, obstacles, restricted areas and a boundary in a local metric CRS.

This module holds the :class:`Site` and its construction from footprints (:func:`build_site`
from WGS84 features, :func:`site_from_metric` from metric polygons), with the geometry limits
(:data:`MAX_POLYGON_VERTICES`, :data:`MAX_SITE_EDGES`). The readers (GeoJSON, OpenStreetMap)
live in :mod:`planner.site.readers` and the CRS helpers in :mod:`planner.site.crs`; their
public names stay importable from here. A site is projected to the UTM zone of its repaired
buildings' centroid unless ``crs`` is given. See ``shared/spec/plan-format.md``.

Building heights come from ``height_m`` (GeoJSON), OSM ``height`` or ``building:levels`` x 3 m;
otherwise :data:`DEFAULT_HEIGHT_M`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import MultiPolygon, Polygon, box
from shapely.geometry.base import BaseGeometry

from planner._validate import check_metric, finite_number
from planner.errors import GeometryTooComplexError, ParameterError, SiteGeometryError
from planner.site.crs import check_crs, crs_distortion_note, utm_crs_for
from planner.site.crs import transformer as _transformer
from planner.site.walls import Segments, Walls, extract_walls, polygon_edges

#: Height given to a building without ``height_m`` / ``height`` / ``building:levels``, metres.
DEFAULT_HEIGHT_M = 10.0
#: Storey height used with OSM ``building:levels``, metres.
LEVEL_HEIGHT_M = 3.0
#: Footprints are snapped to this grid (metres) before the union, so that OSM buildings that
#: share nodes lose their shared walls exactly.
PRECISION_M = 1e-3
#: OSM ``building=*`` values that are not buildings with walls.
OSM_NOT_BUILDINGS = frozenset({"no", "roof", "collapsed", "destroyed"})
KINDS = ("building", "obstacle", "restricted", "boundary")
#: Most vertices one building or obstacle polygon may have without ``force``.
MAX_POLYGON_VERTICES = 5_000
#: Most building and obstacle vertices (about the wall edges) a site may have without ``force``.
MAX_SITE_EDGES = 50_000
#: Names that moved to :mod:`planner.site.readers` / :mod:`planner.site.crs` and are still
#: importable from here.
_MOVED = {
    "load_site": "planner.site.readers",
    "site_from_geojson": "planner.site.readers",
    "boundary_lonlat": "planner.site.readers",
    "read_polygons_lonlat": "planner.site.readers",
    "features_from_geojson": "planner.site.readers",
    "_boundary_lonlat": "planner.site.readers:boundary_lonlat",
    "_features_from_geojson": "planner.site.readers:features_from_geojson",
    "_parse_height": "planner.site.readers:parse_height",
    "_check_crs": "planner.site.crs:check_crs",
}


def __getattr__(name: str) -> Any:
    """Keep ``from planner.site.model import load_site`` (and older private names) working."""
    import importlib

    if name not in _MOVED:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module, _, attr = _MOVED[name].partition(":")
    return getattr(importlib.import_module(module), attr or name)


@dataclass(frozen=True, slots=True, eq=False)
class Site:
    """A site in a local metric CRS.

    Attributes
    ----------
    crs : str
        The metric CRS of every coordinate here, e.g. ``"EPSG:32632"``.
    buildings : ndarray of shapely Polygon, shape (nb,)
        Building footprints (opaque; their outer walls are targets), metres.
    building_heights_m : ndarray, shape (nb,)
        Building heights, metres.
    obstacles : ndarray of shapely Polygon, shape (no,)
        Opaque obstacles that are not scanned (pillars, walls, vans), metres.
    obstacle_heights_m : ndarray, shape (no,)
    restricted : ndarray of shapely Polygon, shape (nr,)
        Areas where no standpoint and no route may go (do not block sight).
    boundary : shapely Polygon
        Where standpoints may be placed and the robot may walk.
    walls : Walls
        Edges of the union of the buildings, with outward normals and target flags.
    occluders : Segments
        Every edge of the union of buildings and obstacles (what blocks sight).
    blocked_geometry : shapely geometry
        That union itself (the polygons the occluders are the edges of).
    name : str
        A short human name (file stem).
    source : str
        Where the site was read from.
    notes : tuple of str
        What the loader repaired or assumed (reported to the user).
    """

    crs: str
    buildings: NDArray[np.object_]
    building_heights_m: NDArray[np.float64]
    obstacles: NDArray[np.object_]
    obstacle_heights_m: NDArray[np.float64]
    restricted: NDArray[np.object_]
    boundary: Polygon
    walls: Walls
    occluders: Segments
    blocked_geometry: BaseGeometry
    name: str = "site"
    source: str = ""
    notes: tuple[str, ...] = field(default_factory=tuple)

    def blocked(self) -> BaseGeometry:
        """Union of buildings and obstacles (opaque, not walkable), prepared."""
        shapely.prepare(self.blocked_geometry)
        return self.blocked_geometry

    def to_lonlat(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """Site CRS metres -> WGS84 ``(lon, lat)`` degrees; shape (n, 2) in and out."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        lon, lat = _transformer(self.crs, "EPSG:4326").transform(xy[:, 0], xy[:, 1])
        return np.stack([lon, lat], axis=1)

    def from_lonlat(self, lonlat: NDArray[np.float64]) -> NDArray[np.float64]:
        """WGS84 ``(lon, lat)`` degrees -> site CRS metres; shape (n, 2) in and out."""
        ll = np.atleast_2d(np.asarray(lonlat, dtype=float))
        x, y = _transformer("EPSG:4326", self.crs).transform(ll[:, 0], ll[:, 1])
        return np.stack([x, y], axis=1)


@dataclass(frozen=True, slots=True)
class Feature:
    """One footprint read from a file, before projection.

    Attributes
    ----------
    kind : str
        One of :data:`KINDS`.
    geometry : shapely Polygon or MultiPolygon
        WGS84 ``(lon, lat)`` degrees (checked finite and in range by the reader).
    height_m : float or None
        Height, metres (None: :data:`DEFAULT_HEIGHT_M` for buildings).
    label : str
        Name used in notes and messages.
    """

    kind: str
    geometry: BaseGeometry
    height_m: float | None
    label: str


_Feature = Feature  # the former private name


def check_complexity(polygons: Sequence[BaseGeometry], *, force: bool = False) -> None:
    """Refuse a site above :data:`MAX_POLYGON_VERTICES` per polygon or :data:`MAX_SITE_EDGES`.

    Visibility costs grow with the number of wall edges within range of every candidate, so a
    1e5-vertex footprint takes minutes. ``force=True`` accepts it anyway; ``simplify_m``
    (``--simplify-m``) removes vertices that change the footprint by less than that.

    Raises
    ------
    GeometryTooComplexError
    """
    if force or not len(polygons):
        return
    counts = shapely.get_num_coordinates(np.asarray(polygons, dtype=object))
    worst = int(np.argmax(counts))
    if counts[worst] > MAX_POLYGON_VERTICES:
        raise GeometryTooComplexError(
            f"Polygon {worst} has {int(counts[worst]):,} vertices, more than the limit "
            f"{MAX_POLYGON_VERTICES:,}: visibility would take very long. Simplify it (CLI "
            "--simplify-m 0.05, i.e. 5 cm) or accept it with --force."
        )
    if counts.sum() > MAX_SITE_EDGES:
        raise GeometryTooComplexError(
            f"The site has {int(counts.sum()):,} building and obstacle vertices, more than the "
            f"limit {MAX_SITE_EDGES:,}: crop it with --bbox, simplify it (--simplify-m 0.05) or "
            "accept it with --force."
        )


def _clean_polygons(
    geoms: list[BaseGeometry], labels: list[str], kind: str, notes: list[str]
) -> list[Polygon]:
    """Repair invalid polygons with make_valid (and say so); drop degenerate ones."""
    out: list[Polygon] = []
    for geom, label in zip(geoms, labels, strict=True):
        if not geom.is_valid:
            reason = shapely.is_valid_reason(geom)
            geom = shapely.make_valid(geom)
            notes.append(f"{kind} {label!r} was an invalid polygon ({reason}); repaired it.")
        parts = [p for p in shapely.get_parts(geom) if p.geom_type == "Polygon" and p.area > 1e-4]
        if not parts:
            notes.append(f"{kind} {label!r} has no area (degenerate polygon); ignored it.")
        out.extend(parts)
    return out


def _site_lonlat(buildings: list[Feature]) -> tuple[float, float]:
    """Centroid of the *repaired* building footprints, WGS84 degrees (picks the UTM zone).

    The centroid of an invalid (self-intersecting) polygon can lie anywhere, even zones away;
    ``make_valid`` first gives the centroid of what is actually built.
    """
    valid = [shapely.make_valid(f.geometry) for f in buildings]
    centroid = shapely.union_all(valid).centroid
    if centroid.is_empty or not np.isfinite([centroid.x, centroid.y]).all():
        minx, miny, maxx, maxy = shapely.total_bounds([f.geometry for f in buildings])
        return (minx + maxx) / 2, (miny + maxy) / 2
    return float(centroid.x), float(centroid.y)


def _check_build_args(max_range_m: Any, simplify_m: Any) -> tuple[float, float]:
    """Validated ``(max_range_m, simplify_m)`` of :func:`build_site`, metres."""
    max_range_m = finite_number(max_range_m, "max_range_m", error=SiteGeometryError)
    simplify_m = finite_number(simplify_m, "simplify_m")
    if max_range_m <= 0:
        raise SiteGeometryError(f"max_range_m must be > 0, got {max_range_m}.")
    if simplify_m < 0:
        raise ParameterError(f"simplify_m must be >= 0 m, got {simplify_m}.")
    return max_range_m, simplify_m


def _metric_crs(crs: str | None, buildings: list[Feature], notes: list[str]) -> str:
    """The working CRS: ``crs`` checked (a distortion warning goes to ``notes``), else the UTM
    zone of the repaired buildings' centroid."""
    lon, lat = _site_lonlat(buildings)
    if not crs:
        return utm_crs_for(lon, lat)
    metric = check_crs(crs)
    warning = crs_distortion_note(metric, lon, lat)
    if warning:
        notes.append(warning)
    return metric


def build_site(
    features: list[Feature],
    *,
    boundary_lonlat: BaseGeometry | None = None,
    crs: str | None = None,
    max_range_m: float = 50.0,
    name: str = "site",
    source: str = "",
    simplify_m: float = 0.0,
    force: bool = False,
) -> Site:
    """Project features to the metric CRS and derive walls and occluders.

    Parameters
    ----------
    features : list of Feature
        WGS84 footprints (from :mod:`planner.site.readers`).
    boundary_lonlat : shapely geometry, optional
        WGS84 boundary (overrides a boundary feature).
    crs : str, optional
        Metric CRS; default the UTM zone of the repaired buildings' centroid. A CRS that
        distorts distances at the site adds a ``warning:`` note (:mod:`planner.site.crs`).
    max_range_m : float
        Scanner range, metres (default boundary margin and occluder reach).
    simplify_m : float
        Douglas-Peucker tolerance applied to every footprint in the metric CRS, metres
        (topology preserved; 0 keeps every vertex).
    force : bool
        Skip the geometry complexity limits (:func:`check_complexity`).
    """
    max_range_m, simplify_m = _check_build_args(max_range_m, simplify_m)
    by_kind: dict[str, list[Feature]] = {k: [] for k in KINDS}
    for f in features:
        by_kind[f.kind].append(f)
    if not by_kind["building"]:
        raise SiteGeometryError(
            f"{source or name!r} has no building: add Polygon features with "
            "properties.kind = 'building' (the default when kind is absent)."
        )
    if len(by_kind["boundary"]) > 1:
        raise SiteGeometryError(
            f"{source or name!r} has {len(by_kind['boundary'])} boundary features; at most one."
        )
    notes: list[str] = []
    metric = _metric_crs(crs, by_kind["building"], notes)
    fwd = _transformer("EPSG:4326", metric)

    def project(g: BaseGeometry) -> BaseGeometry:
        return shapely.transform(g, lambda c: np.stack(fwd.transform(c[:, 0], c[:, 1]), axis=1))

    n_before = n_after = 0

    def polys(kind: str) -> tuple[list[Polygon], list[float | None]]:
        nonlocal n_before, n_after
        out, hs = [], []
        for f in by_kind[kind]:
            g = project(f.geometry)
            if simplify_m > 0:
                n_before += int(shapely.get_num_coordinates(g))
                g = shapely.simplify(g, simplify_m, preserve_topology=True)
                n_after += int(shapely.get_num_coordinates(g))
            parts = _clean_polygons([g], [f.label], kind, notes)
            out.extend(parts)
            hs.extend([f.height_m] * len(parts))
        return out, hs

    buildings, b_heights = polys("building")
    obstacles, o_heights = polys("obstacle")
    restricted, _ = polys("restricted")
    if simplify_m > 0:
        notes.append(
            f"simplified the footprints with a {simplify_m} m tolerance: {n_before:,} -> "
            f"{n_after:,} vertices."
        )
    if not buildings:
        raise SiteGeometryError(f"{source or name!r}: every building polygon was degenerate.")

    # Boundary: explicit (CLI) > feature > default box.
    if boundary_lonlat is not None:
        boundary = project(boundary_lonlat)
    elif by_kind["boundary"]:
        bparts = _clean_polygons(
            [project(by_kind["boundary"][0].geometry)], ["boundary"], "boundary", notes
        )
        if not bparts:
            raise SiteGeometryError("The boundary polygon is degenerate (no area).")
        boundary = shapely.union_all(bparts)
    else:
        minx, miny, maxx, maxy = shapely.total_bounds(buildings)
        m = max_range_m / 2
        boundary = box(minx - m, miny - m, maxx + m, maxy + m)

    return site_from_metric(
        buildings,
        heights_m=b_heights,
        obstacles=obstacles,
        obstacle_heights_m=o_heights,
        restricted=restricted,
        boundary=boundary,
        crs=metric,
        max_range_m=max_range_m,
        name=name,
        source=source,
        notes=notes,
        force=force,
    )


def site_from_metric(
    buildings: Sequence[Polygon],
    *,
    heights_m: Sequence[float | None] | None = None,
    obstacles: Sequence[Polygon] = (),
    obstacle_heights_m: Sequence[float | None] | None = None,
    restricted: Sequence[Polygon] = (),
    boundary: BaseGeometry | None = None,
    crs: str = "EPSG:32632",
    max_range_m: float = 50.0,
    name: str = "site",
    source: str = "",
    notes: Sequence[str] = (),
    force: bool = False,
) -> Site:
    """Build a site from polygons already in a metric CRS (tests, notebooks, generators).

    Parameters
    ----------
    buildings : sequence of Polygon
        Footprints in ``crs`` (metres).
    heights_m : sequence of float or None, optional
        Heights per building (None: :data:`DEFAULT_HEIGHT_M`).
    obstacles, restricted : sequence of Polygon
    boundary : Polygon, optional
        Default: the buildings' bounding box grown by ``max_range_m / 2``.
    crs : str
        The metric CRS the coordinates are in.
    force : bool
        Skip the geometry complexity limits (:func:`check_complexity`).

    Raises
    ------
    SiteGeometryError, GeometryTooComplexError
    """
    notes = list(notes)
    buildings = list(buildings)
    obstacles = list(obstacles)
    restricted = list(restricted)
    if not buildings:
        raise SiteGeometryError(f"{source or name!r} has no building.")
    check_metric(
        shapely.get_coordinates(np.asarray(buildings + obstacles + restricted, dtype=object)),
        f"{source or name!r}",
        error=SiteGeometryError,
    )
    b_heights = list(heights_m) if heights_m is not None else [None] * len(buildings)
    o_heights = (
        list(obstacle_heights_m) if obstacle_heights_m is not None else [None] * len(obstacles)
    )
    if len(b_heights) != len(buildings) or len(o_heights) != len(obstacles):
        raise SiteGeometryError("heights must give one value per building / obstacle.")
    if boundary is None:
        minx, miny, maxx, maxy = shapely.total_bounds(buildings)
        m = max_range_m / 2
        boundary = box(minx - m, miny - m, maxx + m, maxy + m)
    if isinstance(boundary, MultiPolygon):
        boundary = max(boundary.geoms, key=lambda p: p.area)
        notes.append("The boundary had several parts; kept the largest.")
    if not isinstance(boundary, Polygon) or boundary.area <= 0:
        raise SiteGeometryError("The boundary is not a polygon with area.")
    # Keep buildings/obstacles that can matter: within max_range of the boundary.
    reach = boundary.buffer(max_range_m)
    keep_b = [i for i, b in enumerate(buildings) if b.intersects(reach)]
    if not any(buildings[i].intersects(boundary) for i in keep_b):
        raise SiteGeometryError(
            "No building lies inside the boundary: nothing to scan. Check the bbox/boundary "
            "(it must overlap the buildings) and the file's coordinates."
        )
    buildings = [buildings[i] for i in keep_b]
    b_heights = [b_heights[i] for i in keep_b]
    keep_o = [i for i, o in enumerate(obstacles) if o.intersects(reach)]
    obstacles = [obstacles[i] for i in keep_o]
    o_heights = [o_heights[i] for i in keep_o]
    # The limits apply to what is kept (within range of the boundary): --bbox crops a big file.
    check_complexity(buildings + obstacles, force=force)
    n_default = sum(h is None for h in b_heights)
    if n_default:
        notes.append(
            f"{n_default} of {len(b_heights)} buildings have no height; used {DEFAULT_HEIGHT_M} m."
        )
    bh = np.array([DEFAULT_HEIGHT_M if h is None else h for h in b_heights], dtype=float)
    oh = np.array([2.0 if h is None else h for h in o_heights], dtype=float)

    b_arr = shapely.set_precision(np.array(buildings, dtype=object), PRECISION_M)
    o_arr = shapely.set_precision(np.array(obstacles, dtype=object), PRECISION_M)
    kb, ko = ~shapely.is_empty(b_arr), ~shapely.is_empty(o_arr)
    b_arr, bh, o_arr, oh = b_arr[kb], bh[kb], o_arr[ko], oh[ko]
    union_b = shapely.simplify(shapely.union_all(b_arr, grid_size=PRECISION_M), PRECISION_M)
    # Occluders are the edges of buildings + obstacles; built from the same simplified building
    # union so that every wall edge is exactly an occluder edge (no sub-mm mismatch).
    blocked = shapely.simplify(
        shapely.union_all(np.concatenate([[union_b], o_arr]), grid_size=PRECISION_M), 0.0
    )
    walls = extract_walls(union_b, boundary, b_arr, bh)
    if not walls.target.any():
        raise SiteGeometryError("No wall lies inside the boundary: nothing to scan.")
    occluders = polygon_edges(blocked)
    return Site(
        crs=crs,
        buildings=b_arr,
        building_heights_m=bh,
        obstacles=o_arr,
        obstacle_heights_m=oh,
        restricted=np.array(restricted, dtype=object),
        boundary=boundary,
        walls=walls,
        occluders=occluders,
        blocked_geometry=blocked,
        name=name,
        source=source,
        notes=tuple(notes),
    )


def check_site_point(site: Site, xy: Any, what: str = "point") -> NDArray[np.float64]:
    """Check a user-given point ``(x, y)`` (site CRS, metres) against the site.

    It must be finite, not inside a building or obstacle, and inside the boundary or at most
    the boundary's diameter away from it (a point 5000 km away is a wrong CRS or a typo).

    Raises
    ------
    ParameterError
    """
    p = np.asarray(xy, dtype=float).reshape(-1)
    if p.shape != (2,) or not np.isfinite(p).all():
        raise ParameterError(f"{what} must be finite x,y in the site CRS {site.crs}, got {xy!r}.")
    pt = shapely.Point(p)
    minx, miny, maxx, maxy = site.boundary.bounds
    reach = max(maxx - minx, maxy - miny)
    dist = float(site.boundary.distance(pt))
    if dist > reach:
        raise ParameterError(
            f"{what} ({p[0]:.1f}, {p[1]:.1f}) is {dist / 1000:,.1f} km from the site's boundary "
            f"(x {minx:.0f}..{maxx:.0f}, y {miny:.0f}..{maxy:.0f} in {site.crs}); give a point "
            "on the site, in the site's CRS (metres, not lon/lat)."
        )
    if site.blocked().contains(pt):
        raise ParameterError(
            f"{what} ({p[0]:.1f}, {p[1]:.1f}) lies inside a building or obstacle; give a point "
            "where the robot can stand."
        )
    return p
