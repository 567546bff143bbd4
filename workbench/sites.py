"""Sites in the workbench: the samples and their parameters, reading uploads, choosing an area.

No viser here. Uploaded files are read by :func:`read_site`, which the app runs in a planner
worker process with a time limit (:class:`workbench.runner.SiteJob`), never in the server.

Sample sites open with their documented parameters (:data:`SAMPLE_DEFAULTS`): the paper's
defaults (:class:`planner.params.PlanParameters`) except where the sample's README says they
are infeasible: the square (one 20 m building) at 10 m of overlap, the town block at 34 m (its
largest connectable overlap is 34.5 m).
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from planner.errors import ParameterError, PlannerError, SiteFileError
from planner.params import PlanParameters
from planner.site.model import Site, load_site

SAMPLES_DIR = Path(__file__).resolve().parents[1] / "sample_sites"
#: Largest accepted site upload, bytes (checked before the file is buffered whole, see
#: :mod:`workbench.upload_guard`, and again on the inflated size by the planner's readers).
UPLOAD_LIMIT_BYTES = 50 * 1024 * 1024
UPLOAD_SUFFIXES = (".geojson", ".json", ".osm", ".osm.gz", ".osm.bz2", ".xml")
OSM_SUFFIXES = (".osm", ".osm.gz", ".osm.bz2", ".xml")
#: Per-sample parameter overrides of the defaults (documented in the README).
SAMPLE_DEFAULTS: dict[str, dict[str, float]] = {
    "square": {"min_overlap_m": 10.0},
    "block": {"min_overlap_m": 34.0},
}
#: Above this many candidate standpoints an area is "large" (planning takes minutes).
LARGE_AREA_CANDIDATES = 10_000
#: Wall-clock limit of reading an uploaded file, seconds.
READ_TIME_LIMIT_S = 60.0


def defaults_for(name: str) -> PlanParameters:
    """The parameters a site opens with: the sample's documented ones, else the defaults."""
    return PlanParameters().replace(**SAMPLE_DEFAULTS.get(name, {}))


def is_osm(name: str) -> bool:
    """An OpenStreetMap extract (its area is chosen before planning)."""
    return name.lower().endswith(OSM_SUFFIXES)


def upload_stem(name: str) -> str:
    """The file name without folders and site suffix (``"my town.osm.gz"`` -> ``"my town"``)."""
    stem = Path(name).name
    for suffix in sorted(UPLOAD_SUFFIXES, key=len, reverse=True):
        if stem.lower().endswith(suffix):
            return stem[: -len(suffix)] or "uploaded"
    return stem or "uploaded"


def read_site(
    name: str,
    content: bytes,
    *,
    bbox: tuple[float, float, float, float] | None = None,
    boundary: bytes | None = None,
    max_range_m: float = 50.0,
    limit_bytes: int = UPLOAD_LIMIT_BYTES,
) -> Site:
    """Read an uploaded GeoJSON or OSM XML site file, optionally cut to a bbox or boundary.

    Parameters
    ----------
    name : str
        The uploaded file's name (its suffix picks the reader; the site is named after it).
    content : bytes
    bbox : (minlon, minlat, maxlon, maxlat), optional
        WGS84 area to keep.
    boundary : bytes, optional
        A GeoJSON file whose polygon is the area to keep.
    max_range_m : float
        Scanner range, metres (the site's margin).
    limit_bytes : int
        Largest accepted file, bytes.

    Raises
    ------
    SiteFileError
        Too large, unknown type, unreadable (and every error of the site readers); messages
        name the uploaded file, never a temporary path.
    """
    if len(content) > limit_bytes:
        raise SiteFileError(
            f"The file is {len(content) / 2**20:.1f} MB; the limit is {limit_bytes / 2**20:.0f} "
            "MB. Cut the area down (for example with osmium extract) and upload again."
        )
    if not name.lower().endswith(UPLOAD_SUFFIXES):
        raise SiteFileError(
            f"Unknown file type {Path(name).name!r}: upload GeoJSON (.geojson, .json) or "
            "OpenStreetMap XML (.osm, .osm.gz, .osm.bz2)."
        )
    stem = upload_stem(name)
    suffix = next(
        s for s in sorted(UPLOAD_SUFFIXES, key=len, reverse=True) if name.lower().endswith(s)
    )
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{stem}{suffix}"
        path.write_bytes(content)
        bpath = None
        if boundary is not None:
            bpath = Path(tmp) / "boundary.geojson"
            bpath.write_bytes(boundary)
        try:
            site = load_site(path, bbox=bbox, boundary=bpath, max_range_m=max_range_m)
        except PlannerError as exc:
            text = str(exc).replace(str(path), Path(name).name)
            if bpath is not None:
                text = text.replace(str(bpath), "the boundary file")
            raise type(exc)(text.replace(tmp + "/", "")) from None
    return dataclasses.replace(site, source=Path(name).name)


def parse_upload(
    name: str, content: bytes, *, limit_bytes: int = UPLOAD_LIMIT_BYTES, max_range_m: float = 50.0
) -> Site:
    """:func:`read_site` without an area (kept for callers of the earlier API)."""
    return read_site(name, content, limit_bytes=limit_bytes, max_range_m=max_range_m)


def parse_bbox_text(text: str) -> tuple[float, float, float, float]:
    """``"minlon, minlat, maxlon, maxlat"`` (commas or spaces) -> four floats.

    Raises
    ------
    ParameterError
        Not four finite numbers, or not a WGS84 box with min < max.
    """
    from planner.site.readers import check_bbox, parse_bbox

    return check_bbox(parse_bbox(text, what="The area"), what="The area", error=ParameterError)


def lonlat_of(site: Site, xy: Any) -> np.ndarray:
    """WGS84 lon/lat of site-CRS points, shape (n, 2)."""
    import pyproj

    t = pyproj.Transformer.from_crs(site.crs, "EPSG:4326", always_xy=True)
    p = np.asarray(xy, float).reshape(-1, 2)
    lon, lat = t.transform(p[:, 0], p[:, 1])
    return np.column_stack([lon, lat])


def site_xy_of(site: Site, lonlat: Any) -> np.ndarray:
    """Site-CRS points of WGS84 lon/lat, shape (n, 2)."""
    import pyproj

    t = pyproj.Transformer.from_crs("EPSG:4326", site.crs, always_xy=True)
    p = np.asarray(lonlat, float).reshape(-1, 2)
    x, y = t.transform(p[:, 0], p[:, 1])
    return np.column_stack([x, y])


def bbox_of_xy(site: Site, a: Any, b: Any) -> tuple[float, float, float, float]:
    """The WGS84 bbox of the rectangle with site-CRS corners ``a`` and ``b``."""
    ll = lonlat_of(site, np.array([a, b], float))
    w, e = sorted(ll[:, 0])
    s, n = sorted(ll[:, 1])
    return (float(w), float(s), float(e), float(n))


def candidate_estimate(
    site: Site, grid_step_m: float, bbox: tuple[float, float, float, float] | None = None
) -> int:
    """About how many candidate standpoints planning ``site`` (within ``bbox``) would use.

    The free ground (boundary or bbox minus buildings and obstacles) divided by the grid cell
    ``grid_step_m ** 2``; the planner's own grid differs by its clearance and pockets.
    """
    if not grid_step_m > 0:
        raise ParameterError(f"The grid step must be > 0 m, got {grid_step_m}.")
    area = site.boundary
    if bbox is not None:
        xy = site_xy_of(
            site, [(bbox[0], bbox[1]), (bbox[2], bbox[1]), (bbox[2], bbox[3]), (bbox[0], bbox[3])]
        )
        area = shapely.Polygon(xy)
    blocked = shapely.union_all([*site.buildings, *site.obstacles])
    free = area.difference(blocked) if not blocked.is_empty else area
    return int(free.area / grid_step_m**2)
