"""The large-neighbourhood search in a second process, beside the MILP.

SCIP (through OR-Tools MathOpt) runs on one CPU. On a machine with two or more, the LNS
(:func:`planner.network.lns.improve_from_two_starts`) need not take its share of the time
limit away from the MILP: :class:`LnsWorker` runs it in a child interpreter
(``python -c`` calling :func:`_child`) on a pickled copy of the reduced problem, while the
calling process goes on with the plain-cover bound and the MILP. The caller drains the
worker's plans with :meth:`LnsWorker.poll` (from SCIP's callbacks) and ends it with
:meth:`LnsWorker.finish`.

Why a plain subprocess and not :mod:`multiprocessing`: its ``spawn`` start method re-imports
the caller's ``__main__`` (a user's script without an ``if __name__ == "__main__"`` guard
would run again in the child) and ``fork`` is unsafe from the multi-threaded callers this runs
in (the workbench, Jupyter). The child runs in its own session, so a Ctrl-C in the terminal
reaches only the parent, which ends the child; it also stops at its deadline, when its stdin
closes (:meth:`LnsWorker.finish`, or the parent's death) and on its own errors (reported on
stderr; the parent then just has no more plans).

Protocol: the job (a pickled dict) is read from the file named on the command line, or, for
a child started ahead of its job (:class:`SpareProcess`: Python's start-up and the imports then
overlap the caller's presolve), named on the child's stdin up to a newline; the child deletes
the file; messages go to the child's original stdout as 8-byte little-endian lengths
followed by pickles: ``("plan", chosen_local)`` after each strict improvement and
``("done", steps, improvements)`` at the end. (File descriptor 1 is pointed at stderr in the
child, so nothing else can write into that channel.)

Every plan the worker sends is a connected cover of the reduced problem by construction (an
LNS step's sub-MILP solution); the caller still offers it through its own checks, and
:func:`planner.network.check.check_solution` re-checks the final plan from the problem's
matrices.
"""

from __future__ import annotations

import os
import pickle
import queue
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from planner.network.presolve import Presolved

#: Seconds :meth:`LnsWorker.finish` waits for the child to end its current step before
#: killing it (a step's sub-MILP polls the stop flag in its callbacks).
JOIN_S = 5.0
_HEADER = struct.Struct("<Q")
_ROOT = Path(__file__).resolve().parents[2]  # the directory holding the planner package
_CHILD = (
    "import sys; from planner.network.lns_worker import _child; "
    "_child(sys.argv[1] if len(sys.argv) > 1 else None)"
)


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the platform has one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def can_run_beside() -> bool:
    """Whether an LNS process beside the MILP can help: two or more CPUs."""
    return usable_cpus() >= 2


@dataclass(frozen=True, slots=True)
class WorkerSummary:
    """What the worker did: LNS steps run and strict improvements (``None``: it never said)."""

    steps: int | None
    improvements: int | None


class _Child:
    """A child interpreter running :func:`_child`, its channel read into a queue by a thread.

    With ``path`` the job file is named on the command line; without it the child imports
    the LNS, loads its kernels and waits for the path on its stdin (:class:`SpareProcess`).
    """

    def __init__(self, path: str | None) -> None:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(_ROOT), env.get("PYTHONPATH", "")) if p)
        self.messages: queue.Queue = queue.Queue()
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _CHILD, *([] if path is None else [path])],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
            start_new_session=True,  # a terminal's Ctrl-C goes to the parent only
        )
        self.reader = threading.Thread(
            target=_read_messages, args=(self.proc.stdout, self.messages), daemon=True
        )
        self.reader.start()

    def send_job(self, path: str) -> bool:
        """Hand a waiting child its job file; ``False`` if it has died meanwhile."""
        if self.proc.poll() is not None or self.proc.stdin is None:
            return False
        try:
            self.proc.stdin.write(path.encode() + b"\n")
            self.proc.stdin.flush()
        except OSError:  # BrokenPipeError: it died just now
            return False
        return True

    def end(self, wait_s: float) -> None:
        """Close its stdin (the child's signal to stop), wait up to ``wait_s``, then kill."""
        if self.proc.stdin is not None:
            try:
                self.proc.stdin.close()  # the child's watcher sees EOF and stops the search
            except OSError:
                pass
        try:
            self.proc.wait(min(JOIN_S, max(0.0, wait_s)))
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.reader.join(JOIN_S)


class SpareProcess:
    """A child interpreter started ahead of its job, so that :class:`LnsWorker` need not wait
    for one.

    Python's start-up and the imports of OR-Tools, NumPy, SciPy and numba (and loading the
    LNS's compiled kernels) take the child 1.5–2.5 s; started before presolve, they run on the
    second CPU while presolve runs on the first (on a large site presolve takes longer), and the
    worker's search gets those seconds. Hand it to :class:`LnsWorker` (``spare=``), or
    :meth:`close` it when no worker is needed (e.g. the exact search proved the plan optimal);
    an unused spare exits on its own when the parent dies (its stdin closes).
    """

    def __init__(self) -> None:
        self._child: _Child | None = _Child(None)

    def take(self) -> _Child | None:
        """The waiting child (once), or ``None`` if it was taken, closed or has died."""
        child, self._child = self._child, None
        if child is not None and child.proc.poll() is not None:
            child.end(0.0)
            return None
        return child

    def close(self) -> None:
        """End the child if no worker took it (at once: it has no work to finish)."""
        child, self._child = self._child, None
        if child is not None:
            child.end(0.0)


class LnsWorker:
    """:func:`~planner.network.lns.improve_from_two_starts` from ``start`` in a child process.

    Parameters
    ----------
    pre : Presolved
        The reduced connected problem (``adjacency`` set); pickled to the child.
    xy : ndarray, shape (m, 2)
        Coordinates of the reduced candidates, metres.
    start : ndarray, shape (k,), int64
        A connected cover of ``pre`` (local indices).
    seconds : float
        Longest run, seconds from now (a new child's start-up, about 1.5–2.5 s, included).
    seed : int
        The LNS's seed.
    neighbour_rows : bool
        Whether the rows (5) are valid (no one-node solution).
    heuristics : sequence of ndarray of int64, optional
        The greedy heuristics' connected covers (local indices), for the second chain of
        :func:`~planner.network.lns.improve_from_two_starts`; without them the child runs
        the greedy again.
    spare : SpareProcess, optional
        A child started earlier; the job goes to it unless it has died (then a new child
        starts).
    """

    def __init__(
        self,
        pre: Presolved,
        xy: NDArray[np.float64],
        start: NDArray[np.int64],
        *,
        seconds: float,
        seed: int,
        neighbour_rows: bool,
        heuristics: Sequence[NDArray[np.int64]] | None = None,
        spare: SpareProcess | None = None,
    ) -> None:
        job = {
            "pre": pre,
            "xy": np.asarray(xy, np.float64),
            "start": np.asarray(start, np.int64),
            "until": time.time() + seconds,  # wall clock: the child's perf_counter is its own
            "seed": int(seed),
            "neighbour_rows": bool(neighbour_rows),
            "heuristics": None
            if heuristics is None
            else [np.asarray(p, np.int64) for p in heuristics],
        }
        fd, path = tempfile.mkstemp(prefix="scanplan-lns-", suffix=".pickle")
        with os.fdopen(fd, "wb") as f:
            pickle.dump(job, f, protocol=pickle.HIGHEST_PROTOCOL)
        self._path = path
        self._summary = WorkerSummary(None, None)
        #: Whether the job went to a child started earlier (``spare``).
        self.reused = False
        try:
            child = spare.take() if spare is not None else None
            if child is not None and not child.send_job(path):
                child.end(0.0)
                child = None
            self.reused = child is not None
            self._child = child if child is not None else _Child(path)
        except BaseException:
            os.unlink(path)
            raise
        self._proc = self._child.proc

    def poll(self) -> list[NDArray[np.int64]]:
        """Plans (local indices, each smaller than the one before) sent since the last call."""
        plans: list[NDArray[np.int64]] = []
        while True:
            try:
                msg = self._child.messages.get_nowait()
            except queue.Empty:
                return plans
            if msg[0] == "plan":
                plans.append(np.asarray(msg[1], np.int64))
            elif msg[0] == "done":
                self._summary = WorkerSummary(int(msg[1]), int(msg[2]))

    def finish(self, *, wait_s: float = JOIN_S) -> tuple[list[NDArray[np.int64]], WorkerSummary]:
        """Stop the child and return its last plans.

        The child may end its current step and send its summary for ``wait_s`` seconds (at most
        ``JOIN_S``), then it is killed: every plan it found was sent when found, so a kill
        loses only the summary's step counts. ``wait_s=0`` kills it at once (e.g. once the
        MILP has proven the optimum, when its plans cannot help).
        """
        self._child.end(wait_s)
        try:
            os.unlink(self._path)  # the child deletes it once read; not if it died before
        except FileNotFoundError:
            pass
        return self.poll(), self._summary


def _read_line(fd: int) -> str:
    """Bytes from ``fd`` up to a newline (or EOF: then possibly ``""``), decoded."""
    got = bytearray()
    while True:
        byte = os.read(fd, 1)
        if not byte or byte == b"\n":
            return got.decode()
        got += byte


def _load_kernels() -> None:
    """Call the LNS's numba kernels once on a three-candidate chain, so that a spare child has
    loaded their machine code from the cache (or compiled it) before its job arrives."""
    from planner.network.greedy import is_connected
    from planner.network.moves import MoveArrays, improve_by_exchanges
    from planner.network.presolve import presolve
    from planner.network.problem import problem_from_matrix
    from planner.network.swaps import improve_by_swaps

    scan = np.array([[1, 1, 0, 0], [0, 1, 1, 0], [0, 0, 1, 1]], bool)
    chain = presolve(
        problem_from_matrix(scan, np.ones(4), min_overlap_m=0.5), connectivity=True, enabled=False
    )
    arrays = MoveArrays.of(chain)
    far = time.perf_counter() + 60.0
    improve_by_exchanges(arrays, np.arange(3), deadline=far)
    improve_by_swaps(arrays, np.arange(3), deadline=far, max_steps=1)
    is_connected(chain.graph(), np.arange(3))


def _read_messages(stream: IO[bytes] | None, out: queue.Queue) -> None:
    """Parent's reader thread: length-prefixed pickles from the child until EOF."""
    if stream is None:
        return
    try:
        while True:
            head = stream.read(_HEADER.size)
            if len(head) < _HEADER.size:
                return
            body = stream.read(_HEADER.unpack(head)[0])
            out.put(pickle.loads(body))
    except (OSError, EOFError, pickle.UnpicklingError, ValueError):
        return  # the child died mid-message: no more plans
    finally:
        stream.close()


def _child(path: str | None) -> None:
    """The child's main (``_CHILD``): the LNS on the job in ``path``, plans to the channel.

    Without ``path`` (a :class:`SpareProcess`) it loads the LNS's kernels, then reads the path
    from stdin up to a newline; at EOF instead it exits (the parent did not need it).
    """
    import signal

    from planner.network.lns import LnsSettings, improve_from_two_starts

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and ends us
    channel = os.fdopen(os.dup(1), "wb", buffering=0)
    os.dup2(2, 1)  # anything else printed goes to stderr, not into the channel
    if path is None:
        _load_kernels()
        path = _read_line(0)
        if not path:
            return
    with open(path, "rb") as f:
        job: dict[str, Any] = pickle.load(f)
    os.unlink(path)
    stop = threading.Event()

    def watch() -> None:
        # raw reads of fd 0 (no buffered stdin object whose lock a blocked daemon thread would
        # hold at interpreter shutdown); b"" is EOF: finish() or the parent's death
        try:
            while os.read(0, 4096):
                pass
        except OSError:
            pass
        stop.set()

    threading.Thread(target=watch, daemon=True).start()

    def send(msg: tuple) -> None:
        data = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
        channel.write(_HEADER.pack(len(data)) + data)

    res = improve_from_two_starts(
        job["pre"],
        job["xy"],
        job["start"],
        LnsSettings(
            deadline=time.perf_counter() + max(0.0, job["until"] - time.time()),
            seed=job["seed"],
            neighbour_rows=job["neighbour_rows"],
            should_stop=stop.is_set,
            on_improve=lambda chosen: send(("plan", np.asarray(chosen, np.int64))),
        ),
        heuristics=job["heuristics"],
    )
    send(("done", res.steps, res.improvements))
    channel.close()
