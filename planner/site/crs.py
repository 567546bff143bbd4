"""Coordinate reference systems of a site: the UTM zone, checks of a given CRS, transformers.

A site works in a projected CRS in metres: by default the UTM zone of the (repaired) buildings'
centroid. A CRS given by the user is checked to be projected and metric, and its point scale
factor at the site is compared with 1: far from the CRS's area of use (``EPSG:32601`` for a
site at 7 deg E) distances are distorted, which :func:`crs_distortion_note` reports.
"""

from __future__ import annotations

import functools
import math

import pyproj

from planner.errors import CRSError

#: A CRS whose point scale factor at the site differs from 1 by more than this gets a warning
#: (a UTM zone stays within 0.1 % of 1 inside its zone; 1 % is about 9 deg of longitude off).
MAX_SCALE_ERROR = 0.01
#: A site farther than this outside the CRS's area of use gets a warning, degrees.
MAX_OUTSIDE_DEG = 3.0


@functools.lru_cache(maxsize=32)
def transformer(src: str, dst: str) -> pyproj.Transformer:
    """A cached ``always_xy`` transformer from ``src`` to ``dst``."""
    return pyproj.Transformer.from_crs(src, dst, always_xy=True)


def utm_crs_for(lon: float, lat: float) -> str:
    """EPSG code of the UTM zone containing ``(lon, lat)`` (WGS84 degrees)."""
    if not (math.isfinite(lon) and math.isfinite(lat)):
        raise CRSError(f"Cannot pick a UTM zone for a non-finite position ({lon}, {lat}).")
    zone = int(math.floor((lon + 180.0) / 6.0)) % 60 + 1
    return f"EPSG:{32600 + zone if lat >= 0 else 32700 + zone}"


def check_crs(crs: str) -> str:
    """Normalise a user-given CRS to ``AUTH:CODE``; it must be projected and in metres.

    Raises
    ------
    CRSError
    """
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


def scale_factor(crs: str, lon: float, lat: float) -> float:
    """Point scale factor of ``crs`` at ``(lon, lat)`` (1 = true distances; inf if unusable)."""
    try:
        factors = pyproj.Proj(pyproj.CRS.from_user_input(crs)).get_factors(lon, lat)
        k = max(factors.meridional_scale, factors.parallel_scale)
    except (pyproj.exceptions.CRSError, pyproj.exceptions.ProjError, RuntimeError):
        return math.inf
    return float(k) if math.isfinite(k) and k > 0 else math.inf


def outside_area_of_use(crs: str, lon: float, lat: float) -> float:
    """Degrees by which ``(lon, lat)`` lies outside the CRS's area of use (0 inside or unknown)."""
    try:
        area = pyproj.CRS.from_user_input(crs).area_of_use
    except pyproj.exceptions.CRSError:
        return 0.0
    if area is None:
        return 0.0
    west, south, east, north = area.bounds
    if west <= east:
        dlon = max(west - lon, lon - east, 0.0)
    else:  # the area crosses the antimeridian
        dlon = 0.0 if lon >= west or lon <= east else min(west - lon, lon - east)
    dlon = min(dlon, 360.0 - dlon)
    dlat = max(south - lat, lat - north, 0.0)
    return float(max(dlon, dlat))


def crs_distortion_note(crs: str, lon: float, lat: float) -> str | None:
    """A warning when ``crs`` does not suit a site at ``(lon, lat)``, else None.

    Warned: a point scale factor off 1 by more than :data:`MAX_SCALE_ERROR`, or a site more
    than :data:`MAX_OUTSIDE_DEG` outside the CRS's area of use (e.g. UTM zone 1 for a site at
    7 deg E: the transverse Mercator is locally true there, but the coordinates are far out of
    the zone and no longer what anyone else uses).
    """
    k = scale_factor(crs, lon, lat)
    off = outside_area_of_use(crs, lon, lat)
    if abs(k - 1.0) <= MAX_SCALE_ERROR and off <= MAX_OUTSIDE_DEG:
        return None
    utm = utm_crs_for(lon, lat)
    if not math.isfinite(k):
        how = "cannot represent the site"
    elif abs(k - 1.0) > MAX_SCALE_ERROR:
        how = f"scales distances by {k:.4f}"
    else:
        how = f"is meant for an area {off:.0f} deg away"
    return (
        f"warning: the CRS {crs} {how} at the site ({lon:.4f}, {lat:.4f}); lengths, ranges and "
        f"overlaps may be wrong. Use the site's UTM zone {utm} (the default) or a "
        "national grid for the area."
    )
