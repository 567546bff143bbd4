"""Workbench background jobs: what a planner worker is asked to do, and what it answers.

* :class:`PlanJob` -> :class:`PlanOutcome`: ``prepare`` + ``make_plan`` (:func:`run_job`; the
  geometry is cached per site, geometry parameters and pins);
* :class:`SiteJob` -> :class:`SiteOutcome`: reading an uploaded site file
  (:func:`run_site_job`), so that a slow or hostile file never blocks the server.

Jobs and outcomes are frozen and picklable (they cross the process boundary).
"""

from __future__ import annotations

import dataclasses
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from planner.coverage.visibility import Visibility
from planner.errors import ParameterError, PlannerError
from planner.params import PlanParameters
from planner.pipeline import Prepared
from planner.site.model import Site

#: Parameters that change the geometry (candidates, visibility); the others only the solve.
GEOMETRY_FIELDS = ("grid_step_m", "min_range_m", "max_range_m", "max_incidence_deg", "clearance_m")
BACKENDS = ("process", "thread")
#: Planner workers shared by all sessions of one app (the machine's cores, at most 2 by default:
#: each worker process holds a site's geometry, a few hundred MB on a town block).
DEFAULT_WORKERS = 2


@dataclass(frozen=True, slots=True, eq=False)
class PlanJob:
    """One planning request.

    Attributes
    ----------
    site : Site
    site_token : int
        Identifies the site (the worker caches geometry per token and parameters).
    params : PlanParameters
    pins_xy : ndarray, shape (k, 2)
        Standpoints the user pinned (site CRS, metres); ``k`` may be 0.
    time_limit_s : float
        Network solver time limit, seconds.
    """

    site: Site
    site_token: int
    params: PlanParameters
    pins_xy: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))
    time_limit_s: float = 20.0


@dataclass(frozen=True, slots=True, eq=False)
class PlanOutcome:
    """What a job produced: a plan (possibly infeasible) or an error message.

    Attributes
    ----------
    plan : dict or None
        The plan in the public format (``solver.status`` may be ``"infeasible"``).
    prepared : Prepared or None
        :func:`display_copy` of the geometry the plan was solved on.
    error : str or None
        Human message when the job failed (the planner's own message when it raised).
    error_type : str or None
        Exception class name.
    seconds : float
        Wall-clock seconds of the job.
    two_stage : dict or None
        For a ``survey-time`` plan: the two-stage (``count``) plan of the same parameters,
        re-planned in the same job for comparison, as
        :func:`workbench.survey.two_stage_summary` (``None`` otherwise or if it failed).
    """

    plan: dict[str, Any] | None
    prepared: Prepared | None
    error: str | None = None
    error_type: str | None = None
    seconds: float = 0.0
    two_stage: dict[str, Any] | None = None

    @property
    def ok(self) -> bool:
        """A plan with standpoints (not an error, not infeasible)."""
        return (
            self.error is None
            and self.plan is not None
            and self.plan.get("solver", {}).get("status") != "infeasible"
        )


@dataclass(frozen=True, slots=True, eq=False)
class SiteJob:
    """Reading an uploaded site file in the worker (see :func:`workbench.sites.read_site`).

    Attributes
    ----------
    name : str
        The file name as uploaded (its suffix picks the reader).
    content : bytes
        The file.
    bbox : tuple of 4 float or None
        Area to keep, WGS84 ``minlon, minlat, maxlon, maxlat``.
    boundary : bytes or None
        A boundary GeoJSON (its first polygon bounds the site).
    max_range_m : float
        Scanner range (the site's margin around the buildings), metres.
    limit_bytes : int
        Largest accepted file, bytes.
    time_limit_s : float
        Wall-clock limit of the reading, seconds (the worker is stopped beyond it).
    purpose : str
        What the app does with the result (``"preview"`` or ``"site"``).
    """

    name: str
    content: bytes
    bbox: tuple[float, float, float, float] | None = None
    boundary: bytes | None = None
    max_range_m: float = 50.0
    limit_bytes: int = 50 * 2**20
    time_limit_s: float = 60.0
    purpose: str = "site"


@dataclass(frozen=True, slots=True, eq=False)
class SiteOutcome:
    """The site read by a :class:`SiteJob`, or the reason it could not be read."""

    site: Site | None
    error: str | None = None
    seconds: float = 0.0


class Cancelled(Exception):
    """Raised inside a thread-backend job whose generation is no longer the newest."""


def display_copy(prep: Prepared) -> Prepared:
    """``prep`` without the coverage matrix and the candidates' intervals (the large parts).

    The copy keeps the candidates and every raw piece array, which is all that wall colouring,
    :func:`planner.pipeline.check` and :func:`planner.route.route.plan_route` read; it must not be
    passed to :func:`planner.pipeline.make_plan` (which needs ``scan``).
    """
    cov = prep.coverage
    n = len(cov.xy)
    z = np.zeros(0)
    zi = np.zeros(0, np.int64)
    empty_vis = Visibility(zi, zi, z, z, np.zeros(n + 1, np.int64))
    slim = dataclasses.replace(
        cov, scan=sp.csr_matrix(np.zeros((n, 0), dtype=bool)), visibility=empty_vis
    )
    return dataclasses.replace(prep, coverage=slim)


def _two_stage(
    job: PlanJob,
    prep: Prepared,
    plan: dict[str, Any],
    progress: Callable[[str, float | None], None],
    stop: Callable[[], bool] | None = None,
) -> dict[str, Any] | None:
    """For a feasible ``survey-time`` plan, re-plan with ``objective="count"`` on the same
    geometry (cached: only the network solve and the route run again) and summarise it; the
    screen shows both side by side. ``None`` for other plans or when that re-plan fails."""
    from planner.pipeline import make_plan
    from workbench.survey import two_stage_summary

    if job.params.objective != "survey-time" or plan.get("solver", {}).get("status") not in (
        "optimal",
        "feasible",
    ):
        return None
    count = job.params.replace(objective="count")
    pins = np.asarray(job.pins_xy, float).reshape(-1, 2)
    try:
        res = make_plan(
            job.site,
            count,
            pins_xy=pins if len(pins) else None,
            time_limit_s=job.time_limit_s,
            prepared=dataclasses.replace(prep, params=count),
            progress=progress,
            stop=stop,
        )
    except PlannerError:
        return None
    if res.plan.get("solver", {}).get("status") not in ("optimal", "feasible"):
        return None
    return two_stage_summary(res.plan)


def _geometry_key(job: PlanJob) -> tuple[Any, ...]:
    return (
        job.site_token,
        tuple(getattr(job.params, f) for f in GEOMETRY_FIELDS),
        np.round(np.asarray(job.pins_xy, float), 6).tobytes(),
    )


def run_site_job(job: SiteJob) -> SiteOutcome:
    """Read the uploaded site; never raises for a bad file (the message says what is wrong)."""
    from workbench.sites import read_site

    t0 = time.perf_counter()
    try:
        site = read_site(
            job.name,
            job.content,
            bbox=job.bbox,
            boundary=job.boundary,
            max_range_m=job.max_range_m,
            limit_bytes=job.limit_bytes,
        )
        return SiteOutcome(site, seconds=time.perf_counter() - t0)
    except PlannerError as exc:
        return SiteOutcome(None, str(exc), time.perf_counter() - t0)
    except RecursionError:
        return SiteOutcome(None, "The file is nested too deeply to be a site file.")
    except (ValueError, TypeError, KeyError, IndexError, AttributeError) as exc:
        return SiteOutcome(None, f"The file could not be read as a site ({exc}).")


def job_timeout_s(job: PlanJob | SiteJob) -> float:
    """Default wall-clock limit of a job, seconds: a site file's own limit; for a plan
    ``10 * time_limit_s + 120`` (the solver's limit bounds the MILP, not the geometry)."""
    if isinstance(job, SiteJob):
        return float(job.time_limit_s)
    return 10.0 * job.time_limit_s + 120.0


def run_job(
    job: PlanJob | SiteJob,
    cache: dict[tuple[Any, ...], Prepared],
    progress: Callable[[str, float | None], None],
    *,
    on_network: Callable[[Any], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> PlanOutcome | SiteOutcome:
    """Prepare (cached per site/geometry/pins) and solve, or read a site file; never raises for
    planner errors.

    ``on_network(report)`` receives first the :func:`display_copy` of the geometry (a
    :class:`~planner.pipeline.Prepared`: wall classes and candidates to draw the incumbents
    with), then the network solve's :class:`~planner.network.options.NetworkProgress` reports
    (the first plan, then each better plan and bound); ``stop() -> True`` ends the network
    search with the best plan so far (the job then finishes normally: route, evaluation, status
    ``feasible`` with its bound)."""
    from planner.pipeline import make_plan, prepare

    if isinstance(job, SiteJob):
        return run_site_job(job)
    t0 = time.perf_counter()
    pins = np.asarray(job.pins_xy, float).reshape(-1, 2)
    try:
        if job.time_limit_s <= 0:
            raise ParameterError(f"time limit must be > 0 s, got {job.time_limit_s}.")
        key = _geometry_key(job)
        prep = cache.get(key)
        if prep is None:
            prep = prepare(
                job.site, job.params, extra_xy=pins if len(pins) else None, progress=progress
            )
            cache.clear()
            cache[key] = prep
        elif prep.params != job.params:
            prep = dataclasses.replace(prep, params=job.params)
        if on_network is not None:  # the wall classes and candidates, to draw the incumbents
            on_network(display_copy(prep))
        res = make_plan(
            job.site,
            job.params,
            pins_xy=pins if len(pins) else None,
            time_limit_s=job.time_limit_s,
            prepared=prep,
            progress=progress,
            on_network_progress=on_network,
            stop=stop,
        )
        two = _two_stage(job, prep, res.plan, progress, stop)
        return PlanOutcome(
            res.plan, display_copy(prep), seconds=time.perf_counter() - t0, two_stage=two
        )
    except Cancelled:
        raise
    except PlannerError as exc:
        return PlanOutcome(None, None, str(exc), type(exc).__name__, time.perf_counter() - t0)
    except Exception as exc:  # a bug, not a user error: say so with the place it happened
        where = traceback.format_exception(exc)[-2].strip().splitlines()[0]
        return PlanOutcome(
            None,
            None,
            f"Unexpected {type(exc).__name__} in the planner: {exc} ({where}). Please report it.",
            type(exc).__name__,
            time.perf_counter() - t0,
        )
