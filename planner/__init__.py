"""Scan planning for stop-and-go terrestrial laser scanning (pure core library, no UI).

Pipeline: :func:`~planner.site.readers.load_site` -> :func:`~planner.coverage.grid.build_candidates`
->
:func:`~planner.coverage.visibility.compute_visibility` ->
:func:`~planner.coverage.pieces.build_coverage` ->
standpoint network (:mod:`planner.network.milp`) -> route (:mod:`planner.route.route`).
"""

from planner.errors import PlannerError
from planner.params import PlanParameters
from planner.site import Site, load_site, site_from_geojson

__all__ = ["PlanParameters", "PlannerError", "Site", "load_site", "site_from_geojson"]
__version__ = "0.1.0"
