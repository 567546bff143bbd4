"""Dragging a standpoint with viser's transform controls (the gizmo).

The browser sends many gizmo updates per second, each on one of viser's callback threads. A
live update (visibility, wall colours, overlap edges) takes tens of milliseconds, so updates
are **coalesced**: the newest position is kept, and one thread at a time applies positions until
none is pending; positions sent meanwhile are skipped, never queued. On release the running
update is waited for and the move is finished (markers redrawn, route recomputed).

The gizmo is sized to the site (:func:`gizmo_scale_m`) so that it is easy to grab at the
default zoom.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: Smallest drag gizmo (arrow length), metres.
GIZMO_SCALE_M = 4.0


def gizmo_scale_m(extent_m: float) -> float:
    """Arrow length of the drag gizmo for a site ``extent_m`` across: about 1/12 of the view,
    at least :data:`GIZMO_SCALE_M`, at most 25 m."""
    return float(min(25.0, max(GIZMO_SCALE_M, extent_m / 12.0)))


class DragCoalescer:
    """Apply the newest gizmo position, one at a time (see the module docstring).

    Parameters
    ----------
    move : callable(i, xy)
        Moves standpoint ``i`` to ``xy`` (site CRS) and updates the scene live.
    finish : callable()
        Finishes a move (on release).
    """

    def __init__(
        self,
        move: Callable[[int, NDArray[np.float64]], Any],
        finish: Callable[[], None],
    ) -> None:
        self._move = move
        self._finish = finish
        self._guard = threading.Lock()
        self._pending: tuple[int, NDArray[np.float64]] | None = None
        self._busy = False

    @property
    def busy(self) -> bool:
        """An update is being applied."""
        with self._guard:
            return self._busy

    def update(self, i: int, xy: NDArray[np.float64]) -> None:
        """A new position of standpoint ``i``: apply it now, or leave it for the running update."""
        with self._guard:
            self._pending = (i, xy)
            if self._busy:
                return  # the running update picks up the newest position
            self._busy = True
        try:
            while True:
                with self._guard:
                    job, self._pending = self._pending, None
                    if job is None:
                        self._busy = False
                        return
                self._move(*job)
        except Exception:
            with self._guard:
                self._busy = False
            raise

    def release(self, *, wait_s: float = 1.0) -> None:
        """The drag ended: let a running update finish (up to ``wait_s``), then finish."""
        end = time.monotonic() + wait_s
        while self.busy and time.monotonic() < end:
            time.sleep(0.005)
        self._finish()
