"""Reading sites: GeoJSON (RFC 7946, WGS84) and OpenStreetMap XML (``.osm``, ``.bz2``, ``.gz``).

Every input is checked at this boundary (see :mod:`planner._validate`): strict JSON (no NaN /
Infinity, bounded nesting), the shape of every feature (an object with a ``geometry`` object
and ``properties`` object or null), coordinates that are numbers, finite and inside WGS84. A
file is read within ``max_input_bytes`` bytes *after decompression* (streamed, so a
decompression bomb is refused after reading at most that much; default
:data:`~planner._files.MAX_INPUT_BYTES`, 2 GiB; the workbench passes a smaller limit).
OpenStreetMap is read offline with osmnx (``.osm.gz`` and ``.osm.bz2`` are first inflated to a
temporary file within the limit).
"""

from __future__ import annotations

import math
import re
import tempfile
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import shapely
from shapely.geometry import MultiPolygon, Polygon, box
from shapely.geometry.base import BaseGeometry

from planner._files import MAX_INPUT_BYTES, check_max_bytes, inflate_to_file
from planner._validate import (
    check_lonlat,
    coords_array,
    expect_dict,
    expect_list,
    finite_number,
    loads_json,
    read_json,
)
from planner.errors import InputFileError, InputNotFoundError, ParameterError, SiteGeometryError
from planner.site.model import (
    KINDS,
    LEVEL_HEIGHT_M,
    OSM_NOT_BUILDINGS,
    Feature,
    Site,
    build_site,
)

#: Tallest building height accepted from a file, metres (the tallest building is 828 m).
MAX_HEIGHT_M = 1000.0
_SITE_SUFFIXES = (".geojson", ".json", ".osm.bz2", ".osm.gz", ".osm", ".xml")


def load_site(
    path: str | Path,
    *,
    bbox: Sequence[float] | None = None,
    boundary: str | Path | None = None,
    crs: str | None = None,
    max_range_m: float = 50.0,
    max_input_bytes: int = MAX_INPUT_BYTES,
    simplify_m: float = 0.0,
    force: bool = False,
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
        Metric CRS to work in (e.g. ``"EPSG:25832"``); default the UTM zone of the (repaired)
        buildings' centroid. A CRS that distorts distances at the site adds a warning note.
    max_range_m : float
        Scanner range, metres: the default boundary is the buildings' bounding box grown by
        half of it, and buildings up to this far outside the boundary are kept as occluders.
    max_input_bytes : int
        Largest size of the file (and of the boundary file) after decompression, bytes.
    simplify_m : float
        Simplify footprints with this tolerance, metres (0: keep every vertex).
    force : bool
        Accept a site above the geometry limits (``MAX_POLYGON_VERTICES``, ``MAX_SITE_EDGES``).

    Raises
    ------
    InputNotFoundError, InputFileError, InputTooLargeError, SiteGeometryError,
    GeometryTooComplexError, CRSError
    """
    path = Path(path)
    max_input_bytes = check_max_bytes(max_input_bytes)
    if not path.exists():
        raise InputNotFoundError(f"Site file {str(path)!r} does not exist. Check the path.")
    if not path.is_file():
        raise InputFileError(f"Site path {str(path)!r} is not a file.")
    name = path.name
    for suffix in _SITE_SUFFIXES:
        if name.lower().endswith(suffix):
            name = name[: -len(suffix)]
            break
    boundary_ll = boundary_lonlat(bbox, boundary, max_input_bytes=max_input_bytes)
    lower = path.name.lower()
    if lower.endswith((".geojson", ".json")):
        data = read_json(path, what="site file", max_bytes=max_input_bytes)
        features = features_from_geojson(data, str(path))
    elif lower.endswith((".osm", ".osm.bz2", ".osm.gz", ".xml")):
        features = _features_from_osm(path, boundary_ll, max_input_bytes)
    else:
        raise InputFileError(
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
        simplify_m=simplify_m,
        force=force,
    )


def site_from_geojson(
    data: dict[str, Any] | str | bytes,
    *,
    crs: str | None = None,
    max_range_m: float = 50.0,
    name: str = "uploaded",
    max_input_bytes: int = MAX_INPUT_BYTES,
    simplify_m: float = 0.0,
    force: bool = False,
) -> Site:
    """Build a site from a GeoJSON FeatureCollection given as a dict or as JSON text.

    JSON text longer than ``max_input_bytes`` bytes is refused before parsing
    (:class:`~planner.errors.InputTooLargeError`); see :func:`load_site` for the rest.
    """
    if isinstance(data, (str, bytes)):
        from planner._files import too_large_error

        size = len(data) if isinstance(data, bytes) else len(data.encode("utf-8"))
        if size > check_max_bytes(max_input_bytes):
            raise too_large_error(Path(name), max_input_bytes, "uploaded site")
        data = loads_json(data, f"The uploaded file {name!r}")
    features = features_from_geojson(data, name)
    return build_site(
        features,
        crs=crs,
        max_range_m=max_range_m,
        name=name,
        source=name,
        simplify_m=simplify_m,
        force=force,
    )


def parse_bbox(text: str, *, what: str = "--bbox") -> tuple[float, float, float, float]:
    """``"minlon,minlat,maxlon,maxlat"`` (commas and/or spaces) -> four finite floats.

    The one bbox parser of the command line (``--bbox``) and the workbench (its ``--bbox`` and
    the area box); the WGS84 range is checked by :func:`check_bbox`.

    Raises
    ------
    ParameterError
        Not four finite numbers.
    """
    parts = [p for p in str(text).replace(",", " ").split() if p]
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        vals = ()
    if len(vals) != 4 or not all(math.isfinite(v) for v in vals):
        raise ParameterError(
            f"{what} must be four numbers (finite): west longitude, south latitude, east "
            f"longitude, north latitude (minlon,minlat,maxlon,maxlat, e.g. 7.10,50.73,7.11,50.74); "
            f"got {str(text)[:80]!r}."
        )
    return vals  # type: ignore[return-value]


def check_bbox(
    bbox: Sequence[float], *, what: str = "bbox", error: type[Exception] = InputFileError
) -> tuple[float, float, float, float]:
    """``bbox`` as four floats, if it is a WGS84 box ``minlon, minlat, maxlon, maxlat`` with
    min < max; else ``error`` saying so."""
    try:
        minlon, minlat, maxlon, maxlat = (float(v) for v in bbox)
    except (TypeError, ValueError):
        raise error(
            f"{what} must be four numbers minlon,minlat,maxlon,maxlat; got {bbox!r}."
        ) from None
    if not (-180 <= minlon < maxlon <= 180 and -90 <= minlat < maxlat <= 90):
        raise error(
            f"{what} {tuple(bbox)} is not a WGS84 box minlon,minlat,maxlon,maxlat with "
            "min < max (west < east, longitudes in [-180, 180]; south < north, latitudes in "
            "[-90, 90])."
        )
    return minlon, minlat, maxlon, maxlat


def boundary_lonlat(
    bbox: Sequence[float] | None,
    boundary: str | Path | None,
    *,
    max_input_bytes: int = MAX_INPUT_BYTES,
) -> BaseGeometry | None:
    """The WGS84 boundary from a bbox or a GeoJSON polygon file (None when neither is given)."""
    if bbox is not None and boundary is not None:
        raise InputFileError("Give either a bbox or a boundary file, not both.")
    if bbox is not None:
        return box(*check_bbox(bbox))
    if boundary is not None:
        return read_polygons_lonlat(boundary, what="boundary file", max_input_bytes=max_input_bytes)
    return None


def read_polygons_lonlat(
    path: str | Path, *, what: str = "polygon file", max_input_bytes: int = MAX_INPUT_BYTES
) -> BaseGeometry:
    """The union of the (Multi)Polygon features of a WGS84 GeoJSON file (boundary, forbid).

    Raises
    ------
    InputNotFoundError, InputFileError, CRSError
    """
    p = Path(path)
    data = read_json(p, what=what, max_bytes=max_input_bytes)
    feats = features_from_geojson(data, str(p), default_kind="boundary")
    polys = [f.geometry for f in feats]
    if not polys:
        raise InputFileError(f"The {what} {str(p)!r} holds no polygon.")
    return shapely.union_all([shapely.make_valid(g) for g in polys])


def parse_height(value: Any, where: str = "height") -> float | None:
    """A height in metres from a number or text such as ``"12"``, ``"12.5 m"``; None if absent.

    Raises
    ------
    InputFileError
        The height is a number but not finite or above :data:`MAX_HEIGHT_M`.
    """
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return None
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        h = finite_number(value, where, error=InputFileError)
    else:
        m = re.match(r"^\s*([0-9]+(?:[.,][0-9]+)?)\s*(m|meters|metres)?\s*$", str(value)[:100])
        if not m:
            return None
        h = float(m.group(1).replace(",", "."))
    if h > MAX_HEIGHT_M:
        raise InputFileError(f"{where} is {h} m, more than {MAX_HEIGHT_M:g} m: not a building.")
    return h if h > 0 else None


def _polygon(coords: Any, where: str) -> Polygon:
    if not isinstance(coords, list) or not coords:
        raise InputFileError(
            f"{where} has malformed coordinates: a Polygon's coordinates are a non-empty list "
            f"of rings, got {str(coords)[:60]!r}."
        )
    rings = [coords_array(r, f"{where} ring {j}") for j, r in enumerate(coords)]
    for j, ring in enumerate(rings):
        check_lonlat(ring, f"{where} ring {j}")
        if len(ring) < 4:
            raise InputFileError(
                f"{where} ring {j} has {len(ring)} vertices; a closed ring needs at least 4."
            )
    try:
        return Polygon(rings[0], rings[1:])
    except (ValueError, TypeError, shapely.errors.ShapelyError) as exc:
        raise InputFileError(f"{where}: malformed polygon ({exc}).") from None


def _geometry(geom: dict[str, Any], where: str) -> BaseGeometry | None:
    gtype = geom.get("type")
    if gtype == "Polygon":
        return _polygon(geom.get("coordinates"), where)
    if gtype == "MultiPolygon":
        parts = geom.get("coordinates")
        if not isinstance(parts, list):
            raise InputFileError(f"{where} has malformed coordinates (not a list of polygons).")
        return MultiPolygon([_polygon(c, f"{where} part {k}") for k, c in enumerate(parts)])
    if gtype in ("Point", "MultiPoint", "LineString", "MultiLineString"):
        return None  # points and lines carry no footprint; ignored (documented)
    raise InputFileError(f"{where} has unsupported geometry {str(gtype)[:40]!r}.")


def features_from_geojson(
    data: Any, where: str, *, default_kind: str = "building"
) -> list[Feature]:
    """The footprints of a GeoJSON FeatureCollection (WGS84), every element checked."""
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection":
        got = data.get("type") if isinstance(data, dict) else type(data).__name__
        raise InputFileError(
            f"{where!r} is not a GeoJSON FeatureCollection (its type is {str(got)[:40]!r}). A "
            "site file is a FeatureCollection of Polygon features with properties.kind = "
            "building, obstacle, restricted or boundary."
        )
    raw = expect_list(data.get("features"), f"{where!r}: 'features'")
    out: list[Feature] = []
    for i, feat in enumerate(raw):
        at = f"{where!r}: feature {i}"
        if not isinstance(feat, dict) or not isinstance(feat.get("geometry"), dict):
            raise InputFileError(f"{at} must be an object with a geometry object.")
        props = feat.get("properties")
        props = {} if props is None else expect_dict(props, f"{at} properties")
        kind = props.get("kind", default_kind)
        if not isinstance(kind, str) or kind not in KINDS:
            raise InputFileError(
                f"{at} has kind {str(kind)[:40]!r}; use one of {', '.join(KINDS)}."
            )
        geom = _geometry(feat["geometry"], at)
        if geom is None:
            continue
        label = props.get("name", props.get("id", f"feature {i}"))
        label = str(label)[:80] if isinstance(label, (str, int, float)) else f"feature {i}"
        out.append(
            Feature(kind, geom, parse_height(props.get("height_m"), f"{at} height_m"), label)
        )
    return out


def _features_from_osm(
    path: Path, boundary_ll: BaseGeometry | None, max_input_bytes: int
) -> list[Feature]:
    lower = path.name.lower()
    tmp: tempfile.TemporaryDirectory[str] | None = None
    read_path = path
    try:
        if lower.endswith((".gz", ".bz2")):
            tmp = tempfile.TemporaryDirectory()
            read_path = inflate_to_file(
                path,
                Path(tmp.name) / "site.osm",
                max_bytes=max_input_bytes,
                what="OpenStreetMap file",
            )
        elif path.stat().st_size > max_input_bytes:
            from planner._files import too_large_error

            raise too_large_error(path, max_input_bytes, "OpenStreetMap file")
        import osmnx  # imported lazily (slow), after the size check

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gdf = osmnx.features.features_from_xml(read_path, tags={"building": True})
    except InputFileError:
        raise
    except (OSError, EOFError) as exc:
        raise InputFileError(f"Cannot read OpenStreetMap file {str(path)!r}: {exc}.") from None
    except Exception as exc:
        if type(exc).__name__ == "InsufficientResponseError":
            raise SiteGeometryError(
                f"{str(path)!r} contains no OpenStreetMap building (no element tagged building=*)."
            ) from None
        raise InputFileError(
            f"osmnx could not read {str(path)!r} as OpenStreetMap XML ({type(exc).__name__}: "
            f"{str(exc)[:200]}). Is it complete (every way's nodes present)?"
        ) from None
    finally:
        if tmp is not None:
            tmp.cleanup()
    return _osm_buildings(gdf, path, boundary_ll)


def _osm_buildings(gdf: Any, path: Path, boundary_ll: BaseGeometry | None) -> list[Feature]:
    out: list[Feature] = []
    cols = set(gdf.columns)
    for _, row in gdf.iterrows():
        geom = row.geometry
        if geom is None or geom.geom_type not in ("Polygon", "MultiPolygon"):
            continue
        tag = str(row.get("building", "yes"))
        if tag in OSM_NOT_BUILDINGS:
            continue
        label = str(row.get("name", "")) or "building"
        check_lonlat(shapely.get_coordinates(geom), f"{str(path)!r}: building {label!r}")
        try:
            h = parse_height(row.get("height")) if "height" in cols else None
            if h is None and "building:levels" in cols:
                levels = parse_height(row.get("building:levels"))
                h = levels * LEVEL_HEIGHT_M if levels else None
        except InputFileError:
            h = None  # an absurd OSM height tag is ignored like an unreadable one
        out.append(Feature("building", geom, h, label))
    if boundary_ll is not None and out and not any(f.geometry.intersects(boundary_ll) for f in out):
        minx, miny, maxx, maxy = shapely.total_bounds([f.geometry for f in out])
        raise SiteGeometryError(
            f"The boundary does not meet any building of {str(path)!r}: its buildings lie in "
            f"lon {minx:.5f}..{maxx:.5f}, lat {miny:.5f}..{maxy:.5f}. Pick a bbox inside that."
        )
    return out
