"""Stage 5 — the plan: the plan file (``scanplan.plan/1``), its independent evaluation, exports.

:mod:`~planner.plan.planfile`, :mod:`~planner.plan.evaluate`, :mod:`~planner.plan.export`.
"""
