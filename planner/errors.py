"""Exception classes of the planner.

Every error raised at the public boundary subclasses a built-in exception, so callers may catch
``ValueError`` / ``FileNotFoundError`` / ``RuntimeError`` as usual, or :class:`PlannerError` to
catch everything the planner raises on purpose. Messages say what was wrong and what to do.
"""

from __future__ import annotations


class PlannerError(Exception):
    """Base class of all errors the planner raises deliberately."""


class InputFileError(PlannerError, ValueError):
    """An input file (site, boundary, standpoints, plan, cloud, mesh) is unreadable or malformed."""


#: The former name of :class:`InputFileError` (kept: existing code catches it).
SiteFileError = InputFileError


class InputNotFoundError(InputFileError, FileNotFoundError):
    """A file named on the command line or in a call does not exist."""


#: The former name of :class:`InputNotFoundError`.
SiteNotFoundError = InputNotFoundError


class InputTooLargeError(InputFileError):
    """An input holds more bytes (after decompression) than the limit allows."""


class OutputFileError(PlannerError, OSError):
    """An output file cannot be written (missing or read-only folder, not a file, disk full)."""


class SiteGeometryError(PlannerError, ValueError):
    """The site's geometry cannot be used (empty, degenerate, invalid, outside the boundary)."""


class GeometryTooComplexError(SiteGeometryError):
    """The site has more vertices or wall edges than the documented limits (``force=True``)."""


class CRSError(PlannerError, ValueError):
    """A coordinate reference system is unknown or unusable."""


class ParameterError(PlannerError, ValueError):
    """A planning or scanner parameter is out of its allowed range."""


class TooManyCandidatesError(ParameterError):
    """The candidate grid would exceed the documented limit (use ``force=True`` to override)."""


class InfeasibleError(PlannerError, RuntimeError):
    """The requested plan cannot exist (e.g. connectivity impossible at ``min_overlap_m``)."""


class UnreachableError(PlannerError, RuntimeError):
    """A standpoint cannot be reached on the walking graph from the others."""


class SolverError(PlannerError, RuntimeError):
    """An optimisation backend failed for a reason other than infeasibility."""
