"""Background planning for the workbench: debounce, cancel stale runs, deliver only the newest.

Every :meth:`PlanRunner.submit` bumps a **generation** counter and (re)starts a debounce timer.
When the timer expires the job starts; if an older job is still running it is cancelled first.
A finished job is delivered to ``on_done`` only if its generation is still the newest one, so
the app never shows a result that a later request has superseded, and results are applied by
the app in one atomic scene update.

Workers come from a :class:`WorkerPool` shared by every session of the app: at most
``size`` jobs run at once (default :data:`DEFAULT_WORKERS`); a session whose job is due while
every worker is busy waits for one (its newer requests still replace the waiting one). A
runner keeps its worker while it has work and gives it back when idle or closed.

Jobs are :class:`PlanJob` (``prepare`` + ``make_plan``, :func:`run_job`) or :class:`SiteJob`
(reading an uploaded site file, so that a slow or hostile file never blocks the server;
bounded by its own time limit). Two backends run them:

* ``"process"`` (the app's default): one warm worker process (``spawn`` context, so nothing of
  the server's threads is forked). Cancelling **terminates** the worker, whatever it is doing
  (a MILP, a long presolve), and starts a fresh one; a run that exceeds a hard wall-clock limit
  is terminated the same way and reported. The server process never does the heavy work, so
  the page never freezes.
* ``"thread"`` (tests, notebooks): the job runs in a daemon thread of this process; a stale run
  is abandoned (its progress callback raises at the next report) and its result dropped.

All state is guarded by one lock; callbacks are called from the runner's dispatcher thread
without that lock held.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import queue
import threading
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
    """

    plan: dict[str, Any] | None
    prepared: Prepared | None
    error: str | None = None
    error_type: str | None = None
    seconds: float = 0.0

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
    slim = dataclasses.replace(cov, scan=sp.csr_matrix((n, 0), dtype=bool), visibility=empty_vis)
    return dataclasses.replace(prep, coverage=slim)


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
) -> PlanOutcome | SiteOutcome:
    """Prepare (cached per site/geometry/pins) and solve, or read a site file; never raises for
    planner errors."""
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
        res = make_plan(
            job.site,
            job.params,
            pins_xy=pins if len(pins) else None,
            time_limit_s=job.time_limit_s,
            prepared=prep,
            progress=progress,
        )
        return PlanOutcome(res.plan, display_copy(prep), seconds=time.perf_counter() - t0)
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


# --------------------------------------------------------------------------------------------
# Backends
# --------------------------------------------------------------------------------------------


def _worker_main(conn: Any) -> None:
    """Worker process loop: receive ``(generation, job)``, send progress and the outcome."""
    import numba

    from planner._stderr import filter_native_stderr

    filter_native_stderr()  # SCIP's harmless event-handler lines
    numba.set_num_threads(max(1, numba.config.NUMBA_NUM_THREADS))
    cache: dict[tuple[Any, ...], Prepared] = {}
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        gen, job = msg

        def progress(message: str, fraction: float | None = None, _gen: int = gen) -> None:
            conn.send(("progress", _gen, str(message), fraction))

        outcome = run_job(job, cache, progress)
        try:
            conn.send(("done", gen, outcome))
        except Exception as exc:  # an unpicklable result: report instead of dying silently
            conn.send(("done", gen, PlanOutcome(None, None, f"Cannot send the result: {exc}")))


class _ProcessBackend:
    """One warm worker process; cancel = terminate and replace it."""

    def __init__(self) -> None:
        self._ctx = mp.get_context("spawn")
        self._proc: Any = None
        self._conn: Any = None
        self._spawn()

    def _spawn(self) -> None:
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(
            target=_worker_main, args=(child,), daemon=True, name="workbench-planner"
        )
        proc.start()
        child.close()
        self._proc, self._conn = proc, parent

    def send(self, gen: int, job: PlanJob) -> None:
        if self._proc is None or not self._proc.is_alive():
            self._spawn()
        self._conn.send((gen, job))

    def poll(self, timeout: float) -> tuple[Any, ...] | None:
        try:
            if self._conn.poll(timeout):
                return self._conn.recv()
        except (EOFError, OSError):
            return ("died",)
        if self._proc is not None and not self._proc.is_alive():
            return ("died",)
        return None

    def cancel(self) -> None:
        self._kill()
        self._spawn()

    def _kill(self) -> None:
        if self._proc is not None:
            self._proc.terminate()
            self._proc.join(2.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(2.0)
        if self._conn is not None:
            self._conn.close()
        self._proc = self._conn = None

    def close(self) -> None:
        if self._conn is not None:
            try:
                self._conn.send(None)
            except (OSError, BrokenPipeError):
                pass
        self._kill()

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid


class _ThreadBackend:
    """Jobs in daemon threads; a stale job is abandoned at its next progress report."""

    def __init__(self, latest: Callable[[], int] | None = None) -> None:
        self._latest: Callable[[], int] = latest or (lambda: -1)
        self._queue: queue.Queue[tuple[Any, ...]] = queue.Queue()
        self._cache: dict[tuple[Any, ...], Prepared] = {}
        self._cache_lock = threading.Lock()

    def send(self, gen: int, job: PlanJob) -> None:
        def work() -> None:
            def progress(message: str, fraction: float | None = None) -> None:
                if self._latest() != gen:
                    raise Cancelled
                self._queue.put(("progress", gen, str(message), fraction))

            try:
                with self._cache_lock:
                    outcome = run_job(job, self._cache, progress)
            except Cancelled:
                self._queue.put(("cancelled", gen))
                return
            self._queue.put(("done", gen, outcome))

        threading.Thread(target=work, daemon=True, name=f"workbench-plan-{gen}").start()

    def poll(self, timeout: float) -> tuple[Any, ...] | None:
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def cancel(self) -> None:
        return None  # the job notices at its next progress report; its result is dropped

    def close(self) -> None:
        return None

    pid = None


class WorkerPool:
    """At most ``size`` planner workers, lent to the runners of an app's sessions.

    Workers are created on first use and kept warm (a process worker keeps its geometry cache)
    until :meth:`close`. :meth:`try_acquire` never blocks: a runner that gets nothing retries
    (its job waits, shown as "waiting for a free planner").

    Parameters
    ----------
    size : int
        Largest number of jobs running at once (>= 1).
    backend : {"process", "thread"}
    """

    def __init__(self, size: int = DEFAULT_WORKERS, *, backend: str = "process") -> None:
        if backend not in BACKENDS:
            raise ParameterError(f"backend must be one of {BACKENDS}, got {backend!r}.")
        if not (isinstance(size, int) and size >= 1):
            raise ParameterError(f"The worker pool needs at least one worker, got {size!r}.")
        self.size = size
        self.backend = backend
        self._lock = threading.Lock()
        self._idle: list[_ProcessBackend | _ThreadBackend] = []
        self._created = 0
        self._in_use = 0
        self._closed = False
        #: Most workers lent at the same time (diagnostics, tests).
        self.peak_in_use = 0

    @property
    def in_use(self) -> int:
        """Workers lent out now."""
        with self._lock:
            return self._in_use

    def try_acquire(self) -> _ProcessBackend | _ThreadBackend | None:
        """A worker, or ``None`` when all ``size`` are lent out (or the pool is closed)."""
        with self._lock:
            if self._closed:
                return None
            if self._idle:
                worker = self._idle.pop()
            elif self._created < self.size:
                self._created += 1
                worker = None
            else:
                return None
            self._in_use += 1
            self.peak_in_use = max(self.peak_in_use, self._in_use)
        if worker is None:
            try:
                worker = _ProcessBackend() if self.backend == "process" else _ThreadBackend()
            except Exception:
                with self._lock:
                    self._created -= 1
                    self._in_use -= 1
                raise
        return worker

    def release(self, worker: _ProcessBackend | _ThreadBackend) -> None:
        """Give a worker back (it must not be running a job)."""
        with self._lock:
            self._in_use -= 1
            if not self._closed:
                self._idle.append(worker)
                return
        worker.close()

    def close(self) -> None:
        """Stop the idle workers; lent ones stop when released."""
        with self._lock:
            self._closed = True
            idle, self._idle = self._idle, []
        for w in idle:
            w.close()


# --------------------------------------------------------------------------------------------
# The runner
# --------------------------------------------------------------------------------------------


DoneFn = Callable[[int, Any, Any], None]
ProgressFn = Callable[[int, str, "float | None"], None]


class PlanRunner:
    """Debounced, cancellable background planning (see the module docstring).

    Parameters
    ----------
    on_done : callable(generation, job, outcome)
        Called (from the dispatcher thread) with the newest job's outcome only.
    on_progress : callable(generation, message, fraction), optional
        Progress of the running job (fraction in [0, 1] or None).
    debounce_s : float
        Quiet time after the last :meth:`submit` before the job starts, seconds.
    backend : {"process", "thread"}
        Backend of the runner's own one-worker pool (when ``pool`` is not given).
    hard_timeout_s : callable(job) -> float, optional
        Wall-clock limit of a job (process backend), seconds; default :func:`job_timeout_s`.
    pool : WorkerPool, optional
        Workers shared with other runners (the app's sessions); the runner borrows one while
        it has work. Default: a private pool of one worker, closed with the runner.
    """

    def __init__(
        self,
        *,
        on_done: DoneFn,
        on_progress: ProgressFn | None = None,
        debounce_s: float = 0.35,
        backend: str = "process",
        hard_timeout_s: Callable[[Any], float] | None = None,
        pool: WorkerPool | None = None,
    ) -> None:
        if backend not in BACKENDS:
            raise ParameterError(f"backend must be one of {BACKENDS}, got {backend!r}.")
        if debounce_s < 0:
            raise ParameterError(f"debounce_s must be >= 0, got {debounce_s}.")
        self._on_done = on_done
        self._on_progress = on_progress
        self._debounce_s = float(debounce_s)
        self._timeout = hard_timeout_s or job_timeout_s
        self._lock = threading.Condition()
        self._generation = 0
        self._pending: tuple[int, Any, float] | None = None
        self._running: tuple[int, Any, float] | None = None
        self._delivered = 0
        self._closed = False
        self._waiting_note = 0
        self.cancelled_runs = 0
        self.started_runs = 0
        self._own_pool = pool is None
        self.pool = pool or WorkerPool(1, backend=backend)
        self._worker: _ProcessBackend | _ThreadBackend | None = None
        if self._own_pool:  # keep the old behaviour: the worker is warm before the first job
            self._borrow()
        self._thread = threading.Thread(target=self._loop, daemon=True, name="workbench-runner")
        self._thread.start()

    @property
    def generation(self) -> int:
        """The newest generation submitted."""
        with self._lock:
            return self._generation

    @property
    def busy(self) -> bool:
        """A job is pending or running."""
        with self._lock:
            return self._pending is not None or self._running is not None

    @property
    def worker_pid(self) -> int | None:
        """PID of the borrowed worker process (process backend), for diagnostics."""
        w = self._worker
        return None if w is None else w.pid

    def submit(self, job: PlanJob | SiteJob, *, debounce_s: float | None = None) -> int:
        """Queue ``job`` (replacing any pending one); returns its generation."""
        wait = self._debounce_s if debounce_s is None else max(0.0, debounce_s)
        with self._lock:
            if self._closed:
                raise RuntimeError("The planner runner is closed.")
            self._generation += 1
            self._pending = (self._generation, job, time.monotonic() + wait)
            self._lock.notify_all()
            return self._generation

    def wait_idle(self, timeout: float = 60.0) -> bool:
        """Block until nothing is pending or running (and the newest result was delivered)."""
        end = time.monotonic() + timeout
        with self._lock:
            while self._pending is not None or self._running is not None:
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._lock.wait(min(left, 0.1))
            return True

    def close(self) -> None:
        """Stop the dispatcher; a running job is stopped and the worker given back."""
        with self._lock:
            self._closed = True
            running = self._running is not None
            self._generation += 1  # a thread-backend job stops at its next progress report
            self._lock.notify_all()
        self._thread.join(5.0)
        w, self._worker = self._worker, None
        if w is not None:
            if running:
                w.cancel()
            self.pool.release(w)
        if self._own_pool:
            self.pool.close()

    # ---- dispatcher ----------------------------------------------------------------------

    def _borrow(self) -> bool:
        if self._worker is None:
            w = self.pool.try_acquire()
            if w is None:
                return False
            if isinstance(w, _ThreadBackend):
                w._latest = lambda: self.generation
            self._worker = w
        return True

    def _give_back(self) -> None:
        """Return the worker when there is nothing more to do (lock not held)."""
        with self._lock:
            idle = self._pending is None and self._running is None
        if idle and not self._own_pool and self._worker is not None:
            w, self._worker = self._worker, None
            self.pool.release(w)

    def _loop(self) -> None:
        while True:
            start: tuple[int, Any, float] | None = None
            cancel = False
            with self._lock:
                if self._closed:
                    return
                now = time.monotonic()
                due = self._pending is not None and now >= self._pending[2]
                if due and self._worker is None and not self._borrow():
                    self._lock.wait(0.1)  # every worker is busy: wait for one
                    self._note_waiting()
                    continue
                if due:
                    assert self._pending is not None  # for the type checker (branch above)
                    gen, job, _ = self._pending
                    self._pending = None
                    cancel = self._running is not None
                    self._running = (gen, job, now)
                    start = (gen, job, now)
                elif self._running is None:
                    wait = 0.5 if self._pending is None else max(0.0, self._pending[2] - now)
                    self._lock.wait(wait)
                    continue
                running = self._running
                worker = self._worker
            assert worker is not None  # a job runs or starts only with a borrowed worker
            if start is not None:
                if cancel:
                    self.cancelled_runs += 1
                    worker.cancel()
                self.started_runs += 1
                worker.send(start[0], start[1])
                continue
            assert running is not None  # for the type checker; guaranteed by the branch above
            self._poll_once(worker, running)

    def _note_waiting(self) -> None:
        """Tell the session once per job that it waits for a worker (lock held)."""
        if self._on_progress is None or self._waiting_note == self._generation:
            return
        self._waiting_note = self._generation
        gen = self._generation
        n = self.pool.size
        threading.Thread(
            target=self._on_progress,
            args=(gen, f"waiting for a free planner (all {n} are busy)", None),
            daemon=True,
        ).start()

    def _poll_once(self, worker: Any, running: tuple[int, Any, float]) -> None:
        msg = worker.poll(0.05)
        if msg is None:
            gen, job, t_start = running
            limit = self._timeout(job)
            if time.monotonic() - t_start > limit:
                worker.cancel()
                what = (
                    f"Reading the file took longer than {limit:.0f} s and was stopped. Cut the "
                    "area down and upload again."
                    if isinstance(job, SiteJob)
                    else f"The planner did not finish within {limit:.0f} s and was stopped. "
                    "Use a larger grid step or a shorter time limit."
                )
                self._finish(gen, job, self._failed(job, what, "Timeout", limit))
            return
        kind = msg[0]
        if kind == "progress":
            _, gen, text, frac = msg
            if gen == self.generation and self._on_progress is not None:
                self._on_progress(gen, text, frac)
        elif kind == "done":
            _, gen, outcome = msg
            if gen == running[0]:
                self._finish(gen, running[1], outcome)
        elif kind == "cancelled":
            if msg[1] == running[0]:
                with self._lock:
                    self._running = None
                    self._lock.notify_all()
                self._give_back()
        elif kind == "died":
            worker.cancel()
            self._finish(
                running[0],
                running[1],
                self._failed(
                    running[1],
                    "The planner process stopped unexpectedly (out of memory?).",
                    "WorkerDied",
                    0.0,
                ),
            )

    @staticmethod
    def _failed(job: Any, message: str, kind: str, seconds: float) -> PlanOutcome | SiteOutcome:
        if isinstance(job, SiteJob):
            return SiteOutcome(None, message, seconds)
        return PlanOutcome(None, None, message, kind, seconds)

    def _finish(self, gen: int, job: Any, outcome: Any) -> None:
        with self._lock:
            newest = gen == self._generation and self._pending is None
        if newest:
            try:
                self._on_done(gen, job, outcome)
            except Exception:  # the app's handler must not kill the dispatcher
                traceback.print_exc()
        with self._lock:
            if self._running is not None and self._running[0] == gen:
                self._running = None
            if newest:
                self._delivered = gen
            self._lock.notify_all()
        self._give_back()
