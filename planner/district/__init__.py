"""District scale: square tiles that own whole buildings, solved on Dask and stitched.

See :mod:`planner.district.plan` (entry point :func:`plan_district`), ``tiles``, ``task``,
``edges`` (the overlap edges of every district network problem), ``cache``, ``dask_run``,
``stitch``, ``seams`` and ``bound`` (the proof of the global lower bound).
"""

from planner.district.plan import DistrictOptions, plan_district

__all__ = ["DistrictOptions", "plan_district"]
