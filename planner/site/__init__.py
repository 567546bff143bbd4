"""Stage 1 — the site: buildings, obstacles, restricted areas and boundary in a metric CRS.

:mod:`planner.site.model` reads GeoJSON and OpenStreetMap into a :class:`Site`;
:mod:`planner.site.walls` turns footprints into the target walls with outward normals.
"""
