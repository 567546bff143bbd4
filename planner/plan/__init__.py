"""Stage 5 — the plan: the plan file (``scanplan.plan/1``), its independent evaluation, exports.

:class:`Plan` (:mod:`~planner.plan.model`) is the typed, validated plan; :func:`read_plan` and
:func:`write_plan` (:mod:`~planner.plan.planfile`) load and store it;
:mod:`~planner.plan.evaluate` re-checks standpoints; :mod:`~planner.plan.export` writes files
for the field.
"""

from planner.plan.model import Plan
from planner.plan.planfile import read_plan, write_plan

__all__ = ["Plan", "read_plan", "write_plan"]
