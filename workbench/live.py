"""Fast evaluation of edited standpoints for the live scene (wall colours, overlap edges).

These functions are the drag path: they must run in a few milliseconds for a handful of
standpoints. They use the exact intervals of
:func:`planner.coverage.visibility.compute_visibility` and
the grid coverage's raw pieces (which wall is a target, observable, unobservable or reachable
only from pockets); the independent check of a whole plan stays :func:`planner.pipeline.check`.

Wall colouring: every wall is cut at the ends of its class runs and at the ends of every
standpoint's scanned intervals (one sorted sweep over a global arc-length coordinate,
``s = offset[wall] + t``), and each resulting stretch gets the number of standpoints that scan
it. Adjacent stretches of the same wall, class and count are merged.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from planner.coverage.overlap import pairwise_overlap
from planner.coverage.pieces import Coverage
from planner.coverage.visibility import Visibility, compute_visibility
from planner.params import PlanParameters
from planner.site.model import Site
from planner.site.walls import Walls

#: Wall class codes (``WallClasses.cls``).
OUTSIDE, UNOBSERVABLE, UNREACHABLE, OBSERVABLE = 0, 1, 2, 3
CLASS_NAMES = ("outside the boundary", "unobservable", "unreachable", "observable")
#: Colours (RGB 0-255): not a target, unobservable, unreachable, observable but unscanned.
OUTSIDE_RGB = (214, 214, 210)
UNOBSERVABLE_RGB = (128, 128, 128)
UNREACHABLE_RGB = (125, 105, 160)
UNSCANNED_RGB = (220, 38, 38)
#: Scanned walls go from light (1 standpoint) to dark green (``GREEN_SATURATE`` or more).
GREEN_LIGHT = np.array([170, 232, 160], dtype=float)
GREEN_DARK = np.array([0, 105, 25], dtype=float)
GREEN_SATURATE = 5
#: Gap (metres) between walls on the global arc-length axis, so runs never join across walls.
_WALL_GAP_M = 1.0


@contextlib.contextmanager
def single_numba_thread() -> Iterator[None]:
    """Run numba-parallel kernels in the calling thread only (restored afterwards).

    A parallel kernel on a handful of viewers costs a thread-pool barrier per call; on a busy
    2-core machine that barrier alone took ~100 ms where one thread needs 0.3 ms. The setting
    is thread-local in numba.
    """
    old = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(old)


@dataclass(frozen=True, slots=True, eq=False)
class WallClasses:
    """The site's walls cut into maximal runs of one class (from the grid coverage).

    Attributes
    ----------
    wall : ndarray, shape (r,), int64
        Wall index of each run.
    t0, t1 : ndarray, shape (r,)
        Run along the wall, metres of arc length; the runs of a wall tile ``[0, length]``.
    cls : ndarray, shape (r,), int8
        :data:`OUTSIDE`, :data:`UNOBSERVABLE`, :data:`UNREACHABLE` or :data:`OBSERVABLE`.
    offset : ndarray, shape (n_walls,)
        Start of each wall on the global arc-length axis, metres.
    """

    wall: NDArray[np.int64]
    t0: NDArray[np.float64]
    t1: NDArray[np.float64]
    cls: NDArray[np.int8]
    offset: NDArray[np.float64]


def wall_classes(site: Site, coverage: Coverage | None) -> WallClasses:
    """Class runs of every wall; without a coverage every target wall counts as observable."""
    walls = site.walls
    offset = np.concatenate([[0.0], np.cumsum(walls.length + _WALL_GAP_M)[:-1]])
    if coverage is None or len(coverage.piece_wall) == 0:
        n = len(walls)
        cls = np.where(walls.target, OBSERVABLE, OUTSIDE).astype(np.int8)
        return WallClasses(
            np.arange(n, dtype=np.int64), np.zeros(n), walls.length.copy(), cls, offset
        )
    cls = np.full(len(coverage.piece_wall), OBSERVABLE, np.int8)
    cls[~coverage.piece_reachable] = UNREACHABLE
    cls[coverage.piece_count == 0] = UNOBSERVABLE
    cls[~coverage.piece_target] = OUTSIDE
    w, a, b = coverage.piece_wall, coverage.piece_t0, coverage.piece_t1
    order = np.lexsort((a, w))
    w, a, b, cls = w[order], a[order], b[order], cls[order]
    new = np.r_[True, (w[1:] != w[:-1]) | (cls[1:] != cls[:-1]) | (a[1:] > b[:-1] + 1e-9)]
    start = np.flatnonzero(new)
    last = np.r_[start[1:] - 1, len(w) - 1]
    return WallClasses(w[start], a[start], b[last], cls[start], offset)


@dataclass(frozen=True, slots=True, eq=False)
class WallColouring:
    """Wall stretches with their class and the number of standpoints that scan them.

    Attributes
    ----------
    wall : ndarray, shape (m,), int64
    t0, t1 : ndarray, shape (m,)
        Stretch along the wall, metres.
    cls : ndarray, shape (m,), int8
        Class code (see :func:`wall_classes`).
    count : ndarray, shape (m,), int64
        Number of standpoints whose exact intervals cover the stretch.
    """

    wall: NDArray[np.int64]
    t0: NDArray[np.float64]
    t1: NDArray[np.float64]
    cls: NDArray[np.int8]
    count: NDArray[np.int64]

    def __len__(self) -> int:
        return int(len(self.wall))

    def length_where(self, mask: NDArray[np.bool_]) -> float:
        """Total length of the selected stretches, metres."""
        return float((self.t1 - self.t0)[mask].sum())

    @property
    def unscanned_length_m(self) -> float:
        """Observable target wall no standpoint scans, metres."""
        return self.length_where((self.cls == OBSERVABLE) & (self.count == 0))

    @property
    def observable_length_m(self) -> float:
        return self.length_where(self.cls == OBSERVABLE)

    def colours(self) -> NDArray[np.uint8]:
        """RGB per stretch, shape (m, 3): the paper's Figure 1b/6 scheme (see module doc)."""
        rgb = np.empty((len(self), 3))
        scanned = self.count > 0
        t = (np.clip(self.count, 1, GREEN_SATURATE) - 1) / (GREEN_SATURATE - 1)
        green = GREEN_LIGHT + t[:, None] * (GREEN_DARK - GREEN_LIGHT)
        rgb[:] = UNSCANNED_RGB
        rgb[self.cls == UNOBSERVABLE] = UNOBSERVABLE_RGB
        rgb[self.cls == UNREACHABLE] = UNREACHABLE_RGB
        rgb[scanned] = green[scanned]
        rgb[self.cls == OUTSIDE] = OUTSIDE_RGB
        return np.round(rgb).astype(np.uint8)

    def endpoints(self, walls: Walls) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Start and end point of every stretch, each shape (m, 2), site CRS metres."""
        return walls.point_at(self.wall, self.t0), walls.point_at(self.wall, self.t1)


def colour_walls(classes: WallClasses, vis: Visibility) -> WallColouring:
    """Cut the class runs at the standpoints' interval ends and count standpoints per stretch.

    Parameters
    ----------
    classes : WallClasses
    vis : Visibility
        Exact intervals of the standpoints (one viewer per standpoint).
    """
    off = classes.offset
    rs0 = off[classes.wall] + classes.t0
    rs1 = off[classes.wall] + classes.t1
    vs0 = off[vis.wall] + vis.t0
    vs1 = off[vis.wall] + vis.t1
    brk = np.unique(np.concatenate([rs0, rs1, vs0, vs1]))
    mid = 0.5 * (brk[1:] + brk[:-1])
    run = np.searchsorted(rs0, mid, side="right") - 1
    keep = (run >= 0) & (mid < rs1[np.maximum(run, 0)])
    delta = np.zeros(len(brk) + 1, np.int64)
    np.add.at(delta, np.searchsorted(brk, vs0), 1)
    np.add.at(delta, np.searchsorted(brk, vs1), -1)
    count = np.cumsum(delta)[: len(brk) - 1][keep]
    seg0, seg1, run = brk[:-1][keep], brk[1:][keep], run[keep]
    wall = classes.wall[run]
    cls = classes.cls[run]
    if len(wall) == 0:
        z = np.zeros(0)
        return WallColouring(np.zeros(0, np.int64), z, z, np.zeros(0, np.int8), np.zeros(0, int))
    new = np.r_[
        True,
        (wall[1:] != wall[:-1])
        | (cls[1:] != cls[:-1])
        | (count[1:] != count[:-1])
        | (seg0[1:] > seg1[:-1] + 1e-9),
    ]
    first = np.flatnonzero(new)
    last = np.r_[first[1:] - 1, len(wall) - 1]
    w = wall[first]
    return WallColouring(
        w, seg0[first] - off[w], seg1[last] - off[w], cls[first], count[first].astype(np.int64)
    )


def standpoint_visibility(
    site: Site, xy: NDArray[np.float64], params: PlanParameters
) -> Visibility:
    """Exact intervals of a few standpoints, computed in the calling thread only."""
    with single_numba_thread():
        return compute_visibility(site, np.asarray(xy, float).reshape(-1, 2), params)


def join_visibility(parts: list[Visibility]) -> Visibility:
    """Concatenate one-viewer :class:`Visibility` objects into one (viewer ``i`` = part ``i``)."""
    if not parts:
        z = np.zeros(0)
        zi = np.zeros(0, np.int64)
        return Visibility(zi, zi, z, z, np.zeros(1, np.int64))
    counts = np.array([len(p.wall) for p in parts], np.int64)
    return Visibility(
        np.repeat(np.arange(len(parts), dtype=np.int64), counts),
        np.concatenate([p.wall for p in parts]),
        np.concatenate([p.t0 for p in parts]),
        np.concatenate([p.t1 for p in parts]),
        np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
    )


def overlap_edges(
    vis: Visibility, min_overlap_m: float
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Pairs of standpoints sharing at least ``min_overlap_m`` of scanned wall.

    Returns
    -------
    edges : ndarray, shape (e, 2), int64
        ``a < b`` standpoint indices.
    overlap_m : ndarray, shape (e,)
        Shared scanned length of each pair (all walls), metres.
    """
    k = vis.n_viewers
    if k < 2:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    with single_numba_thread():
        ov = pairwise_overlap(vis).toarray()
    iu, ju = np.triu_indices(k, 1)
    keep = ov[iu, ju] >= min_overlap_m - 1e-9
    return np.stack([iu[keep], ju[keep]], axis=1).astype(np.int64), ov[iu, ju][keep]
