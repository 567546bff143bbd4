"""Stage 1 — the site: buildings, obstacles, restricted areas and boundary in a metric CRS.

:mod:`planner.site.model` holds the :class:`Site` and builds it from footprints;
:mod:`planner.site.readers` reads GeoJSON and OpenStreetMap (validated, within a byte limit);
:mod:`planner.site.crs` picks and checks the metric CRS; :mod:`planner.site.walls` turns
footprints into the target walls with outward normals.
"""

from planner.site.crs import utm_crs_for
from planner.site.model import (
    DEFAULT_HEIGHT_M,
    MAX_POLYGON_VERTICES,
    MAX_SITE_EDGES,
    Site,
    build_site,
    site_from_metric,
)
from planner.site.readers import (
    boundary_lonlat,
    load_site,
    read_polygons_lonlat,
    site_from_geojson,
)

__all__ = [
    "DEFAULT_HEIGHT_M",
    "MAX_POLYGON_VERTICES",
    "MAX_SITE_EDGES",
    "Site",
    "boundary_lonlat",
    "build_site",
    "load_site",
    "read_polygons_lonlat",
    "site_from_geojson",
    "site_from_metric",
    "utm_crs_for",
]
