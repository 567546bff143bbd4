"""Stage 4 — the optimal route: walking distances, exact TSP, route polylines.

:mod:`~planner.route.walking` (walking distances), :mod:`~planner.route.tour` (tour records,
validation, the independent checker), :mod:`~planner.route.tsp` (exact DFJ),
:mod:`~planner.route.heuristics` (baselines), :mod:`~planner.route.route` (route polylines).
"""
