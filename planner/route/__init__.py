"""Stage 4 — the optimal route: walking distances, exact TSP, route polylines.

:mod:`~planner.route.walking`, :mod:`~planner.route.tsp`, :mod:`~planner.route.route`.
"""
