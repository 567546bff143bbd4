"""Planner workers: a warm process (or a thread) running jobs, and the pool that lends them.

* :class:`WorkerPool` — at most ``size`` workers shared by all sessions of an app;
* ``_ProcessBackend`` — one warm worker process (``spawn`` context, so nothing of the
  server's threads is forked); cancelling **terminates** it, whatever it is doing, and starts a
  fresh one; :meth:`~_ProcessBackend.stop` sets a shared ``multiprocessing.Event`` that the
  network solver polls ("stop and keep the best": the job still finishes, with the best plan);
* ``_ThreadBackend`` — jobs in daemon threads of this process (tests, notebooks); a stale job is
  abandoned at its next progress report; :meth:`~_ThreadBackend.stop` sets the job's
  ``threading.Event``.

Messages from a worker: ``("progress", gen, text, fraction)``, ``("network", gen, report)``
(a :class:`planner.network.options.NetworkProgress`: each better plan and bound of the
network solve), ``("done", gen, outcome)``, ``("cancelled", gen)`` (thread backend) and
``("died",)``.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import threading
from collections.abc import Callable
from typing import Any

from planner.errors import ParameterError
from planner.pipeline import Prepared
from workbench.jobs import BACKENDS, DEFAULT_WORKERS, Cancelled, PlanJob, PlanOutcome, run_job


def _worker_main(conn: Any, stop_event: Any = None) -> None:
    """Worker process loop: receive ``(generation, job)``, send progress, the network solve's
    reports and the outcome; ``stop_event`` (set by the server, cleared before each job is
    sent) ends the network search with the best plan so far."""
    import numba

    from planner._stderr import filter_native_stderr

    filter_native_stderr()  # SCIP's harmless event-handler lines
    # numba.config sets its NUMBA_* names at run time from the environment (no static attribute)
    numba.set_num_threads(max(1, int(getattr(numba.config, "NUMBA_NUM_THREADS", 1))))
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

        def network(report: Any, _gen: int = gen) -> None:
            conn.send(("network", _gen, report))

        stop = None if stop_event is None else stop_event.is_set
        outcome = run_job(job, cache, progress, on_network=network, stop=stop)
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
        self._stop: Any = None
        self._spawn()

    def _spawn(self) -> None:
        parent, child = self._ctx.Pipe(duplex=True)
        self._stop = self._ctx.Event()
        proc = self._ctx.Process(
            target=_worker_main,
            args=(child, self._stop),
            daemon=True,
            name="workbench-planner",
        )
        proc.start()
        child.close()
        self._proc, self._conn = proc, parent

    def send(self, gen: int, job: PlanJob) -> None:
        if self._proc is None or not self._proc.is_alive():
            self._spawn()
        self._stop.clear()  # before the job is sent: a stop can only be meant for this job
        self._conn.send((gen, job))

    def stop(self) -> None:
        """Ask the running job's network search to stop and keep its best plan."""
        if self._stop is not None:
            self._stop.set()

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
        self._stop = threading.Event()

    def send(self, gen: int, job: PlanJob) -> None:
        stop = self._stop = threading.Event()  # this job's own: an old job's stop stays set

        def work() -> None:
            def progress(message: str, fraction: float | None = None) -> None:
                if self._latest() != gen:
                    raise Cancelled
                self._queue.put(("progress", gen, str(message), fraction))

            def network(report: Any) -> None:
                self._queue.put(("network", gen, report))

            try:
                with self._cache_lock:
                    outcome = run_job(
                        job, self._cache, progress, on_network=network, stop=stop.is_set
                    )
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

    def stop(self) -> None:
        """Ask the newest job's network search to stop and keep its best plan."""
        self._stop.set()

    def cancel(self) -> None:
        self._stop.set()  # ends a network search at once; the job's result is dropped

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
