"""Stage 2 — candidates and what they see.

:mod:`~planner.coverage.grid` (candidate grid, free space, walking graph),
:mod:`~planner.coverage.visibility` (exact visible wall intervals per candidate),
:mod:`~planner.coverage.pieces` (critical-point wall pieces and the cover matrix),
:mod:`~planner.coverage.overlap` (pairwise shared wall length, dominance),
:mod:`~planner.coverage.viewshed` (visibility polygons for display),
:mod:`~planner.coverage.reference` (brute-force visibility: a slow test oracle, never used to
plan).
"""
