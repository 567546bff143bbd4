"""Visibility polygon (viewshed) of a standpoint on the ground, for display.

The viewshed of a viewer ``p`` is the part of the plane that ``p`` sees within the scanner's
range: every point ``q`` with ``min_range_m <= |q - p| <= max_range_m`` such that the open
segment ``p -> q`` crosses no occluder edge of the site (buildings and obstacles; restricted
areas do not block sight). It is what the workbench draws as a translucent ground polygon; the
exact *wall* intervals used for planning come from :mod:`planner.coverage.visibility`.

Method (an angular ray cast that is exact up to the circular arcs):

1. the occluder edges within ``max_range_m`` of ``p`` are found with a shapely STRtree;
2. rays are cast at the union of
   a. a uniform fan every ``arc_step_deg`` (it draws the range circle as a polygon), and
   b. every critical angle where the visible boundary can change: each occluder end point at
      its angle and ``±ANGLE_EPS_RAD`` beside it (both sides of a corner), and each angle where
      an occluder edge crosses the range circle;
3. each ray stops at the nearest occluder edge it crosses or at ``max_range_m`` (a numba
   kernel, vectorised over rays and edges);
4. the ray ends, in angular order, form a star-shaped polygon around ``p``; the disk of radius
   ``min_range_m`` is subtracted.

Between two consecutive critical angles the nearest edge does not change, so the polygon's
edges along occluders are exact; only the arcs of the range circle are chords of at most
``arc_step_deg``. A viewer inside a building or obstacle sees nothing (empty polygon).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from planner.errors import ParameterError
from planner.site.model import Site

#: Rays beside an occluder end point are cast this far (radians) to either side of it
#: (5e-7 rad is 0.025 mm at 50 m).
ANGLE_EPS_RAD = 5e-7
#: Default angular step of the uniform fan, degrees (chord error 0.002 m per metre of range).
ARC_STEP_DEG = 1.0
_EMPTY = Polygon()
#: A viewer closer than this (metres) to an occluder edge stands on it.
_TOUCH_M = 1e-9


@dataclass(frozen=True, slots=True, eq=False)
class OccluderIndex:
    """The site's occluder edges with a spatial index, built once per site.

    Attributes
    ----------
    start, end : ndarray, shape (n, 2)
        Occluder edge end points, site CRS metres.
    tree : shapely.STRtree
        Index over the edges (as LineStrings).
    blocked : shapely geometry
        Union of buildings and obstacles (prepared): viewers inside it see nothing.
    """

    start: NDArray[np.float64]
    end: NDArray[np.float64]
    tree: shapely.STRtree
    blocked: BaseGeometry


def occluder_index(site: Site) -> OccluderIndex:
    """Build the :class:`OccluderIndex` of a site (about 1 ms per 10 000 edges)."""
    occ = site.occluders
    start = np.ascontiguousarray(occ.start, dtype=np.float64)
    end = np.ascontiguousarray(occ.end, dtype=np.float64)
    return OccluderIndex(start, end, shapely.STRtree(occ.lines()), site.blocked())


@numba.njit(cache=True, nogil=True)
def _ray_lengths(
    angles: NDArray[np.float64],
    ax: NDArray[np.float64],
    ay: NDArray[np.float64],
    ex: NDArray[np.float64],
    ey: NDArray[np.float64],
    rmax: float,
) -> NDArray[np.float64]:
    """Distance along each ray to the nearest edge it crosses, at most ``rmax``.

    Edges are ``a + s e``, ``s in [0, 1]``, in coordinates centred on the viewer. Edges through
    the viewer (``r < _TOUCH_M``) are ignored: a ray into the material then stops at the far
    side of the building, and :func:`viewshed` cuts the building out afterwards.
    """
    n = angles.shape[0]
    m = ax.shape[0]
    out = np.empty(n)
    for i in range(n):
        dx = math.cos(angles[i])
        dy = math.sin(angles[i])
        best = rmax
        for k in range(m):
            den = dx * ey[k] - dy * ex[k]
            if abs(den) < 1e-15:
                continue  # parallel: the ray cannot cross the edge's interior
            r = (ax[k] * ey[k] - ay[k] * ex[k]) / den
            if r < _TOUCH_M or r >= best:
                continue  # behind the viewer, or an edge through the viewer (see viewshed)
            s = (ax[k] * dy - ay[k] * dx) / den
            if -1e-12 <= s <= 1.0 + 1e-12:
                best = r
        out[i] = best
    return out


def _circle_crossings(
    a: NDArray[np.float64], e: NDArray[np.float64], r: float
) -> NDArray[np.float64]:
    """Angles (radians) at which edges ``a + s e`` (viewer at the origin) cross radius ``r``."""
    qa = np.einsum("ij,ij->i", e, e)
    qb = 2.0 * np.einsum("ij,ij->i", a, e)
    qc = np.einsum("ij,ij->i", a, a) - r * r
    disc = qb * qb - 4.0 * qa * qc
    ok = (disc >= 0) & (qa > 0)
    sq = np.sqrt(np.where(ok, disc, 0.0))
    qa_safe = np.where(qa > 0, qa, 1.0)
    s = np.concatenate([(-qb - sq) / (2 * qa_safe), (-qb + sq) / (2 * qa_safe)])
    keep = np.concatenate([ok, ok]) & (s >= 0.0) & (s <= 1.0)
    pts = np.concatenate([a, a]) + s[:, None] * np.concatenate([e, e])
    pts = pts[keep]
    return np.arctan2(pts[:, 1], pts[:, 0])


def viewshed(
    site: Site,
    xy: NDArray[np.float64] | tuple[float, float],
    *,
    max_range_m: float,
    min_range_m: float = 0.0,
    arc_step_deg: float = ARC_STEP_DEG,
    index: OccluderIndex | None = None,
) -> Polygon | MultiPolygon:
    """Visibility polygon of one viewer, clipped to the range annulus.

    Parameters
    ----------
    site : Site
    xy : array_like, shape (2,)
        Viewer position in the site CRS, metres.
    max_range_m, min_range_m : float
        Scanner range, metres (``0 <= min_range_m < max_range_m``).
    arc_step_deg : float
        Angular step of the uniform fan that draws the range circle, degrees, in (0, 45].
    index : OccluderIndex, optional
        Prebuilt :func:`occluder_index` of ``site`` (saves rebuilding the STRtree per call).

    Returns
    -------
    shapely Polygon or MultiPolygon
        In the site CRS; empty when the viewer stands inside a building or obstacle. With
        ``min_range_m > 0`` it has a hole (or a notch) around the viewer, and it is a
        MultiPolygon in the rare case where that disk cuts it apart (a viewer closer than
        ``min_range_m`` to an occluder on several sides).

    Raises
    ------
    ParameterError
        A range or the step is out of its allowed interval, or ``xy`` is not a finite point.
    """
    p = np.asarray(xy, dtype=np.float64).reshape(-1)
    if p.shape != (2,) or not np.isfinite(p).all():
        raise ParameterError(f"viewshed needs one finite (x, y) point, got {xy!r}.")
    if not (math.isfinite(max_range_m) and max_range_m > 0):
        raise ParameterError(f"max_range_m must be a positive number, got {max_range_m!r}.")
    if not (math.isfinite(min_range_m) and 0 <= min_range_m < max_range_m):
        raise ParameterError(
            f"min_range_m must lie in [0, max_range_m = {max_range_m}), got {min_range_m!r}."
        )
    if not (math.isfinite(arc_step_deg) and 0 < arc_step_deg <= 45):
        raise ParameterError(f"arc_step_deg must lie in (0, 45] degrees, got {arc_step_deg!r}.")
    idx = index if index is not None else occluder_index(site)
    if shapely.contains_xy(idx.blocked, p[0], p[1]):
        return _EMPTY
    near = idx.tree.query(shapely.Point(p[0], p[1]), predicate="dwithin", distance=max_range_m)
    a = idx.start[near] - p
    e = idx.end[near] - idx.start[near]
    n_fan = int(math.ceil(360.0 / arc_step_deg))
    fan = np.linspace(-math.pi, math.pi, n_fan, endpoint=False)
    ends = np.concatenate([a, a + e])
    ends = ends[np.einsum("ij,ij->i", ends, ends) < max_range_m * max_range_m]
    th = np.arctan2(ends[:, 1], ends[:, 0])
    crit = np.concatenate(
        [th, th - ANGLE_EPS_RAD, th + ANGLE_EPS_RAD, _circle_crossings(a, e, max_range_m)]
    )
    angles = np.unique(np.concatenate([fan, np.mod(crit + math.pi, 2 * math.pi) - math.pi]))
    r = _ray_lengths(
        angles,
        np.ascontiguousarray(a[:, 0]),
        np.ascontiguousarray(a[:, 1]),
        np.ascontiguousarray(e[:, 0]),
        np.ascontiguousarray(e[:, 1]),
        float(max_range_m),
    )
    ring = p + r[:, None] * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    geom: BaseGeometry = shapely.Polygon(ring)
    if not geom.is_valid:
        geom = shapely.make_valid(geom)
    touching = idx.tree.query(shapely.Point(p[0], p[1]), predicate="dwithin", distance=1e-6)
    if len(touching):
        # standing on a wall: the rays that went through the building are cut back to it
        geom = geom.difference(idx.blocked)
    poly: Polygon | MultiPolygon
    if isinstance(geom, Polygon):
        poly = geom
    else:
        parts = [g for g in shapely.get_parts(geom) if isinstance(g, Polygon) and g.area > 0]
        poly = max(parts, key=lambda g: g.area) if parts else _EMPTY
    if min_range_m > 0 and not poly.is_empty:
        hole = shapely.Point(p[0], p[1]).buffer(min_range_m, quad_segs=16)
        cut = poly.difference(hole)
        if isinstance(cut, (Polygon, MultiPolygon)):
            poly = cut
        else:
            parts = [g for g in shapely.get_parts(cut) if isinstance(g, Polygon)]
            poly = shapely.MultiPolygon(parts) if parts else _EMPTY
    return poly


def viewsheds(
    site: Site,
    points_xy: NDArray[np.float64],
    *,
    max_range_m: float,
    min_range_m: float = 0.0,
    arc_step_deg: float = ARC_STEP_DEG,
    index: OccluderIndex | None = None,
) -> list[Polygon | MultiPolygon]:
    """:func:`viewshed` of several viewers (``points_xy`` of shape (n, 2), site CRS metres)."""
    pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    idx = index if index is not None else occluder_index(site)
    return [
        viewshed(
            site,
            q,
            max_range_m=max_range_m,
            min_range_m=min_range_m,
            arc_step_deg=arc_step_deg,
            index=idx,
        )
        for q in pts
    ]
