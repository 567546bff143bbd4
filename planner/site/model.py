"""Sites: buildings, obstacles, restricted areas and a boundary in a local metric CRS.

A site is read from GeoJSON (RFC 7946, WGS84) or OpenStreetMap XML (``.osm``, ``.osm.bz2``,
``.osm.gz``, read offline with osmnx) and projected to a metric CRS: the UTM zone of the site's
centroid unless ``crs`` is given. See ``shared/spec/plan-format.md`` (the public contract).

Building heights come from ``height_m`` (GeoJSON), OSM ``height`` or ``building:levels`` x 3 m;
otherwise :data:`DEFAULT_HEIGHT_M`.
"""

from __future__ import annotations

import bz2
import functools
import gzip
import json
import math
import re
import tempfile
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyproj
import shapely
from numpy.typing import NDArray
from shapely.geometry import Polygon, box, shape
from shapely.geometry.base import BaseGeometry

from planner.errors import CRSError, SiteFileError, SiteGeometryError, SiteNotFoundError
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


@functools.lru_cache(maxsize=32)
def _transformer(src: str, dst: str) -> pyproj.Transformer:
    return pyproj.Transformer.from_crs(src, dst, always_xy=True)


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


# --------------------------------------------------------------------------------------------
# Public loaders
# --------------------------------------------------------------------------------------------


def load_site(
    path: str | Path,
    *,
    bbox: Sequence[float] | None = None,
    boundary: str | Path | None = None,
    crs: str | None = None,
    max_range_m: float = 50.0,
) -> Site:
    """Read a site from GeoJSON or OpenStreetMap XML.

    Parameters
    ----------
    path : str or Path
        ``.geojson`` / ``.json``, or ``.osm`` / ``.osm.bz2`` / ``.osm.gz``.
    bbox : (minlon, minlat, maxlon, maxlat), optional
        WGS84 box used as the site boundary (overrides a boundary feature).
    boundary : path, optional
        GeoJSON file whose (single) polygon is the boundary.
    crs : str, optional
        Metric CRS to work in (e.g. ``"EPSG:25832"``); default the UTM zone of the centroid.
    max_range_m : float
        Scanner range, metres: the default boundary is the buildings' bounding box grown by
        half of it, and buildings up to this far outside the boundary are kept as occluders.

    Raises
    ------
    SiteNotFoundError, SiteFileError, SiteGeometryError, CRSError
    """
    path = Path(path)
    if not path.exists():
        raise SiteNotFoundError(f"Site file {str(path)!r} does not exist. Check the path.")
    if not path.is_file():
        raise SiteFileError(f"Site path {str(path)!r} is not a file.")
    name = path.name
    for suffix in (".geojson", ".json", ".osm.bz2", ".osm.gz", ".osm", ".xml"):
        if name.lower().endswith(suffix):
            name = name[: -len(suffix)]
            break
    boundary_ll = _boundary_lonlat(bbox, boundary)
    lower = path.name.lower()
    if lower.endswith((".geojson", ".json")):
        data = _read_json(path)
        features = _features_from_geojson(data, str(path))
    elif lower.endswith((".osm", ".osm.bz2", ".osm.gz", ".xml")):
        features = _features_from_osm(path, boundary_ll)
    else:
        raise SiteFileError(
            f"Cannot tell the format of {str(path)!r}: use a .geojson file or OpenStreetMap XML "
            "(.osm, .osm.bz2, .osm.gz). (.pbf is not supported: convert it with `osmium cat`.)"
        )
    return build_site(
        features,
        boundary_lonlat=boundary_ll,
        crs=crs,
        max_range_m=max_range_m,
        name=name,
        source=str(path),
    )


def site_from_geojson(
    data: dict[str, Any] | str | bytes,
    *,
    crs: str | None = None,
    max_range_m: float = 50.0,
    name: str = "uploaded",
) -> Site:
    """Build a site from a GeoJSON FeatureCollection given as a dict or as JSON text."""
    if isinstance(data, (str, bytes)):
        try:
            data = json.loads(data)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise SiteFileError(f"The uploaded file is not valid JSON: {exc}.") from None
    features = _features_from_geojson(data, name)
    return build_site(features, crs=crs, max_range_m=max_range_m, name=name, source=name)


@dataclass(frozen=True, slots=True)
class _Feature:
    kind: str
    geometry: BaseGeometry  # WGS84
    height_m: float | None
    label: str


def _boundary_lonlat(
    bbox: Sequence[float] | None, boundary: str | Path | None
) -> BaseGeometry | None:
    if bbox is not None and boundary is not None:
        raise SiteFileError("Give either a bbox or a boundary file, not both.")
    if bbox is not None:
        try:
            minlon, minlat, maxlon, maxlat = (float(v) for v in bbox)
        except (TypeError, ValueError):
            raise SiteFileError(
                f"bbox must be four numbers minlon,minlat,maxlon,maxlat; got {bbox!r}."
            ) from None
        if not (-180 <= minlon < maxlon <= 180 and -90 <= minlat < maxlat <= 90):
            raise SiteFileError(
                f"bbox {tuple(bbox)} is not a WGS84 box minlon,minlat,maxlon,maxlat with "
                "min < max (longitudes in [-180, 180], latitudes in [-90, 90])."
            )
        return box(minlon, minlat, maxlon, maxlat)
    if boundary is not None:
        bpath = Path(boundary)
        if not bpath.exists():
            raise SiteNotFoundError(f"Boundary file {str(bpath)!r} does not exist.")
        feats = _features_from_geojson(_read_json(bpath), str(bpath), default_kind="boundary")
        polys = [f.geometry for f in feats]
        if not polys:
            raise SiteFileError(f"Boundary file {str(bpath)!r} holds no polygon.")
        return shapely.union_all(polys)
    return None


def _read_json(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SiteFileError(f"Cannot read {str(path)!r}: {exc}.") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise SiteFileError(
            f"{str(path)!r} is not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})."
        ) from None


def _parse_height(value: Any) -> float | None:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return None
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value) if value > 0 else None
    m = re.match(r"^\s*([0-9]+(?:[.,][0-9]+)?)\s*(m|meters|metres)?\s*$", str(value))
    if m:
        h = float(m.group(1).replace(",", "."))
        return h if h > 0 else None
    return None


def _features_from_geojson(
    data: Any, where: str, *, default_kind: str = "building"
) -> list[_Feature]:
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection":
        got = data.get("type") if isinstance(data, dict) else type(data).__name__
        raise SiteFileError(
            f"{where!r} is not a GeoJSON FeatureCollection (its type is {got!r}). A site file "
            "is a FeatureCollection of Polygon features with properties.kind = building, "
            "obstacle, restricted or boundary."
        )
    raw = data.get("features")
    if not isinstance(raw, list):
        raise SiteFileError(f"{where!r}: 'features' must be a list.")
    out: list[_Feature] = []
    for i, feat in enumerate(raw):
        if not isinstance(feat, dict) or not isinstance(feat.get("geometry"), dict):
            raise SiteFileError(f"{where!r}: feature {i} has no geometry object.")
        props = feat.get("properties") or {}
        kind = props.get("kind", default_kind)
        if kind not in KINDS:
            raise SiteFileError(
                f"{where!r}: feature {i} has kind {kind!r}; use one of {', '.join(KINDS)}."
            )
        gtype = feat["geometry"].get("type")
        if gtype not in ("Polygon", "MultiPolygon"):
            if gtype in ("Point", "MultiPoint", "LineString", "MultiLineString"):
                continue  # points and lines carry no footprint; ignored (documented)
            raise SiteFileError(f"{where!r}: feature {i} has unsupported geometry {gtype!r}.")
        try:
            geom = shape(feat["geometry"])
        except Exception as exc:  # shapely raises several types for malformed coordinates
            raise SiteFileError(
                f"{where!r}: feature {i} has malformed coordinates ({exc})."
            ) from None
        coords = shapely.get_coordinates(geom)
        if len(coords) and (np.abs(coords[:, 0]).max() > 180 or np.abs(coords[:, 1]).max() > 90):
            raise CRSError(
                f"{where!r}: feature {i} has coordinates outside WGS84 lon/lat "
                f"(e.g. {coords[0].tolist()}). GeoJSON must be in WGS84 (RFC 7946); "
                "reproject it first."
            )
        label = str(props.get("name", props.get("id", f"feature {i}")))
        out.append(_Feature(kind, geom, _parse_height(props.get("height_m")), label))
    return out


def _features_from_osm(path: Path, boundary_ll: BaseGeometry | None) -> list[_Feature]:
    import osmnx  # imported lazily: slow to import

    lower = path.name.lower()
    tmp: tempfile.TemporaryDirectory[str] | None = None
    read_path = path
    try:
        if lower.endswith(".gz"):
            tmp = tempfile.TemporaryDirectory()
            read_path = Path(tmp.name) / "site.osm"
            with gzip.open(path, "rb") as src:
                read_path.write_bytes(src.read())
        elif lower.endswith(".bz2"):
            with bz2.open(path, "rb") as src:  # check it really is bzip2 for a clear error
                src.read(16)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gdf = osmnx.features.features_from_xml(read_path, tags={"building": True})
    except (OSError, EOFError) as exc:
        raise SiteFileError(f"Cannot read OpenStreetMap file {str(path)!r}: {exc}.") from None
    except Exception as exc:
        if type(exc).__name__ == "InsufficientResponseError":
            raise SiteGeometryError(
                f"{str(path)!r} contains no OpenStreetMap building (no element tagged building=*)."
            ) from None
        raise SiteFileError(
            f"osmnx could not read {str(path)!r} as OpenStreetMap XML ({type(exc).__name__}: "
            f"{exc}). Is it complete (every way's nodes present)?"
        ) from None
    finally:
        if tmp is not None:
            tmp.cleanup()
    out: list[_Feature] = []
    cols = set(gdf.columns)
    for _, row in gdf.iterrows():
        geom = row.geometry
        if geom is None or geom.geom_type not in ("Polygon", "MultiPolygon"):
            continue
        tag = str(row.get("building", "yes"))
        if tag in OSM_NOT_BUILDINGS:
            continue
        h = _parse_height(row.get("height")) if "height" in cols else None
        if h is None and "building:levels" in cols:
            levels = _parse_height(row.get("building:levels"))
            h = levels * LEVEL_HEIGHT_M if levels else None
        out.append(_Feature("building", geom, h, str(row.get("name", "")) or "building"))
    if boundary_ll is not None and not any(f.geometry.intersects(boundary_ll) for f in out):
        minx, miny, maxx, maxy = shapely.total_bounds([f.geometry for f in out])
        raise SiteGeometryError(
            f"The boundary does not meet any building of {str(path)!r}: its buildings lie in "
            f"lon {minx:.5f}..{maxx:.5f}, lat {miny:.5f}..{maxy:.5f}. Pick a bbox inside that."
        )
    return out


def utm_crs_for(lon: float, lat: float) -> str:
    """EPSG code of the UTM zone containing ``(lon, lat)`` (WGS84 degrees)."""
    zone = int(math.floor((lon + 180.0) / 6.0)) % 60 + 1
    return f"EPSG:{32600 + zone if lat >= 0 else 32700 + zone}"


def _check_crs(crs: str) -> str:
    try:
        c = pyproj.CRS.from_user_input(crs)
    except pyproj.exceptions.CRSError:
        raise CRSError(f"Unknown CRS {crs!r}: give e.g. 'EPSG:25832'.") from None
    if not c.is_projected or c.axis_info[0].unit_name not in ("metre", "meter"):
        raise CRSError(
            f"CRS {crs!r} is not a projected CRS in metres; the planner needs metric coordinates "
            "(e.g. a UTM zone such as 'EPSG:32632')."
        )
    auth = c.to_authority()
    return f"{auth[0]}:{auth[1]}" if auth else c.to_string()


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


def build_site(
    features: list[_Feature],
    *,
    boundary_lonlat: BaseGeometry | None = None,
    crs: str | None = None,
    max_range_m: float = 50.0,
    name: str = "site",
    source: str = "",
) -> Site:
    """Project features to the metric CRS and derive walls and occluders."""
    if not math.isfinite(max_range_m) or max_range_m <= 0:
        raise SiteGeometryError(f"max_range_m must be > 0, got {max_range_m}.")
    by_kind: dict[str, list[_Feature]] = {k: [] for k in KINDS}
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
    centroid = shapely.union_all([f.geometry for f in by_kind["building"]]).centroid
    metric = _check_crs(crs) if crs else utm_crs_for(centroid.x, centroid.y)
    fwd = _transformer("EPSG:4326", metric)

    def project(g: BaseGeometry) -> BaseGeometry:
        return shapely.transform(g, lambda c: np.stack(fwd.transform(c[:, 0], c[:, 1]), axis=1))

    notes: list[str] = []

    def polys(kind: str) -> tuple[list[Polygon], list[float | None]]:
        geoms, labels, heights = [], [], []
        for f in by_kind[kind]:
            geoms.append(project(f.geometry))
            labels.append(f.label)
            heights.append(f.height_m)
        out, hs = [], []
        for g, lab, h in zip(geoms, labels, heights, strict=True):
            parts = _clean_polygons([g], [lab], kind, notes)
            out.extend(parts)
            hs.extend([h] * len(parts))
        return out, hs

    buildings, b_heights = polys("building")
    obstacles, o_heights = polys("obstacle")
    restricted, _ = polys("restricted")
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
    )


def site_from_metric(
    buildings: Sequence[Polygon],
    *,
    heights_m: Sequence[float | None] | None = None,
    obstacles: Sequence[Polygon] = (),
    obstacle_heights_m: Sequence[float | None] | None = None,
    restricted: Sequence[Polygon] = (),
    boundary: Polygon | None = None,
    crs: str = "EPSG:32632",
    max_range_m: float = 50.0,
    name: str = "site",
    source: str = "",
    notes: Sequence[str] = (),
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
    """
    notes = list(notes)
    buildings = list(buildings)
    obstacles = list(obstacles)
    restricted = list(restricted)
    if not buildings:
        raise SiteGeometryError(f"{source or name!r} has no building.")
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
    if boundary.geom_type == "MultiPolygon":
        boundary = max(boundary.geoms, key=lambda p: p.area)
        notes.append("The boundary had several parts; kept the largest.")
    if boundary.geom_type != "Polygon" or boundary.area <= 0:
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
