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

Jobs (:mod:`workbench.jobs`) are :class:`PlanJob` (``prepare`` + ``make_plan``,
:func:`run_job`) or :class:`SiteJob` (reading an uploaded site file, so that a slow or hostile
file never blocks the server; bounded by its own time limit). Two backends
(:mod:`workbench.workers`) run them:

* ``"process"`` (the app's default): one warm worker process (``spawn`` context, so nothing of
  the server's threads is forked). Cancelling **terminates** the worker, whatever it is doing
  (a MILP, a long presolve), and starts a fresh one; a run that exceeds a hard wall-clock limit
  is terminated the same way and reported. The server process never does the heavy work, so
  the page never freezes.
* ``"thread"`` (tests, notebooks): the job runs in a daemon thread of this process; a stale run
  is abandoned (its progress callback raises at the next report) and its result dropped.

While the network solve of the newest job runs, each of its reports (the first plan, every
better plan and bound: :class:`planner.network.options.NetworkProgress`) goes to
``on_network``; :meth:`PlanRunner.stop` asks that solve to stop and keep its best plan (the job
then finishes normally and is delivered to ``on_done`` like any other).

All state is guarded by one lock; callbacks are called from the runner's dispatcher thread
without that lock held.
"""

from __future__ import annotations

import threading
import time
import traceback
from collections.abc import Callable
from typing import Any

from planner.errors import ParameterError
from workbench.jobs import (
    BACKENDS,
    DEFAULT_WORKERS,
    GEOMETRY_FIELDS,
    Cancelled,
    PlanJob,
    PlanOutcome,
    SiteJob,
    SiteOutcome,
    display_copy,
    job_timeout_s,
    run_job,
    run_site_job,
)
from workbench.workers import WorkerPool, _ProcessBackend, _ThreadBackend

__all__ = [
    "BACKENDS",
    "DEFAULT_WORKERS",
    "GEOMETRY_FIELDS",
    "Cancelled",
    "PlanJob",
    "PlanOutcome",
    "PlanRunner",
    "SiteJob",
    "SiteOutcome",
    "WorkerPool",
    "display_copy",
    "job_timeout_s",
    "run_job",
    "run_site_job",
]


DoneFn = Callable[[int, Any, Any], None]
ProgressFn = Callable[[int, str, "float | None"], None]
NetworkFn = Callable[[int, Any], None]


class PlanRunner:
    """Debounced, cancellable background planning (see the module docstring).

    Parameters
    ----------
    on_done : callable(generation, job, outcome)
        Called (from the dispatcher thread) with the newest job's outcome only.
    on_progress : callable(generation, message, fraction), optional
        Progress of the running job (fraction in [0, 1] or None).
    on_network : callable(generation, report), optional
        The running job's network-solve reports (newest generation only), from the dispatcher
        thread.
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
        on_network: NetworkFn | None = None,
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
        self._on_network = on_network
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

    def stop(self, generation: int | None = None) -> bool:
        """Stop the running job's network search; it finishes with the best plan so far.

        Only when that job is the newest (``generation``, if given, must be it) and no newer
        request is waiting; returns whether a stop was sent. Cooperative: the solver polls the
        flag between stages and in its callbacks (the geometry stage before it is not cut
        short, the network search then returns its first plan at once).
        """
        with self._lock:
            run = self._running
            if run is None or self._pending is not None or run[0] != self._generation:
                return False
            if generation is not None and generation != run[0]:
                return False
            worker = self._worker
        if worker is None:
            return False
        worker.stop()
        return True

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
        elif kind == "network":
            _, gen, report = msg
            if gen == self.generation and gen == running[0] and self._on_network is not None:
                try:
                    self._on_network(gen, report)
                except Exception:  # the app's handler must not kill the dispatcher
                    traceback.print_exc()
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
