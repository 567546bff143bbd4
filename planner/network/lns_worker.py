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

Protocol: the job (a pickled dict) is read from the file named on the command line, which the
child deletes; messages go to the child's original stdout as 8-byte little-endian lengths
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
_CHILD = "import sys; from planner.network.lns_worker import _child; _child(sys.argv[1])"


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
        Longest run, seconds from now (the child's start-up, about 1–3 s, included).
    seed : int
        The LNS's seed.
    neighbour_rows : bool
        Whether the rows (5) are valid (no one-node solution).
    heuristics : sequence of ndarray of int64, optional
        The greedy heuristics' connected covers (local indices), for the second chain of
        :func:`~planner.network.lns.improve_from_two_starts`; without them the child runs
        the greedy again.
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
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(_ROOT), env.get("PYTHONPATH", "")) if p)
        self._path = path
        self._messages: queue.Queue = queue.Queue()
        self._summary = WorkerSummary(None, None)
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-c", _CHILD, path],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                env=env,
                start_new_session=True,  # a terminal's Ctrl-C goes to the parent only
            )
        except BaseException:
            os.unlink(path)
            raise
        self._reader = threading.Thread(
            target=_read_messages, args=(self._proc.stdout, self._messages), daemon=True
        )
        self._reader.start()

    def poll(self) -> list[NDArray[np.int64]]:
        """Plans (local indices, each smaller than the one before) sent since the last call."""
        plans: list[NDArray[np.int64]] = []
        while True:
            try:
                msg = self._messages.get_nowait()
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
        if self._proc.stdin is not None:
            try:
                self._proc.stdin.close()  # the child's watcher sees EOF and stops the search
            except OSError:
                pass
        try:
            self._proc.wait(min(JOIN_S, max(0.0, wait_s)))
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._reader.join(JOIN_S)
        try:
            os.unlink(self._path)  # the child deletes it once read; not if it died before
        except FileNotFoundError:
            pass
        return self.poll(), self._summary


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


def _child(path: str) -> None:
    """The child's main (``_CHILD``): the LNS on the job in ``path``, plans to the channel."""
    import signal

    from planner.network.lns import LnsSettings, improve_from_two_starts

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and ends us
    channel = os.fdopen(os.dup(1), "wb", buffering=0)
    os.dup2(2, 1)  # anything else printed goes to stderr, not into the channel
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
