"""Wall edges: the boundary of the union of building footprints, with outward normals.

A wall shared by two touching buildings is not a wall (it vanishes in the union); inner rings
(courtyards) are walls. Collinear vertices are merged so that a straight facade is one edge.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry

#: Edges shorter than this (metres) are dropped as numerical slivers.
MIN_EDGE_M = 1e-3


@dataclass(frozen=True, slots=True, eq=False)
class Segments:
    """Straight segments in the site CRS (metres).

    Attributes
    ----------
    start, end : ndarray, shape (n, 2), float64
        End points, metres.
    """

    start: NDArray[np.float64]
    end: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.start.shape[0])

    @property
    def length(self) -> NDArray[np.float64]:
        """Segment lengths, shape (n,), metres."""
        return np.hypot(*(self.end - self.start).T)

    @property
    def direction(self) -> NDArray[np.float64]:
        """Unit direction start -> end, shape (n, 2)."""
        v = self.end - self.start
        return v / np.maximum(np.hypot(*v.T), 1e-300)[:, None]

    def lines(self) -> NDArray[np.object_]:
        """The segments as an array of shapely LineStrings."""
        return np.asarray(shapely.linestrings(np.stack([self.start, self.end], axis=1)))


@dataclass(frozen=True, slots=True, eq=False)
class Walls(Segments):
    """Wall edges of the site (boundary of the union of the building footprints).

    Attributes
    ----------
    normal : ndarray, shape (n, 2)
        Outward unit normal (pointing away from the building material).
    target : ndarray, shape (n,), bool
        The edge lies inside the site boundary (it is to be scanned). Edges outside still count
        for overlap (ICP registers on any shared surface).
    height_m : ndarray, shape (n,)
        Height of the building the wall belongs to, metres.
    ring : ndarray, shape (n,), int
        Index of the ring (exterior or courtyard) the edge belongs to.
    """

    normal: NDArray[np.float64]
    target: NDArray[np.bool_]
    height_m: NDArray[np.float64]
    ring: NDArray[np.int64]

    def point_at(self, wall: NDArray[np.int64], t: NDArray[np.float64]) -> NDArray[np.float64]:
        """Points at arc length ``t`` (metres) along walls ``wall``; shape (k, 2)."""
        return self.start[wall] + self.direction[wall] * np.asarray(t, dtype=float)[..., None]


def _ring_edges(geometry: BaseGeometry) -> tuple[list[NDArray[np.float64]], list[int]]:
    """Oriented edge chains of every ring: exterior CCW, holes CW (material on the left)."""
    chains: list[NDArray[np.float64]] = []
    rings: list[int] = []
    polys = shapely.get_parts(geometry)
    ring_id = 0
    for poly in polys:
        if poly.is_empty or poly.geom_type != "Polygon":
            continue
        poly = shapely.orient_polygons(poly, exterior_cw=False)
        for ring in [poly.exterior, *poly.interiors]:
            coords = np.asarray(ring.coords, dtype=float)
            if len(coords) >= 4:
                chains.append(coords)
                rings.append(ring_id)
            ring_id += 1
    return chains, rings


def polygon_edges(geometry: BaseGeometry) -> Segments:
    """All edges of the rings of a (multi)polygon, oriented with the material on the left."""
    chains, _ = _ring_edges(geometry)
    if not chains:
        return Segments(np.zeros((0, 2)), np.zeros((0, 2)))
    start = np.concatenate([c[:-1] for c in chains])
    end = np.concatenate([c[1:] for c in chains])
    keep = np.hypot(*(end - start).T) > MIN_EDGE_M
    return Segments(start[keep], end[keep])


def extract_walls(
    union: BaseGeometry,
    boundary: BaseGeometry,
    footprints: NDArray[np.object_],
    heights_m: NDArray[np.float64],
) -> Walls:
    """Walls of a building union, split where they cross the site boundary.

    Parameters
    ----------
    union : shapely geometry
        Union of all building footprints, metric CRS, collinear vertices already removed.
    boundary : shapely Polygon
        Site boundary; wall parts inside it are targets.
    footprints : ndarray of Polygon
        The individual footprints (to look up each wall's height).
    heights_m : ndarray, shape (len(footprints),)
        Building heights, metres.
    """
    chains, ring_ids = _ring_edges(union)
    starts, ends, rings = [], [], []
    for coords, rid in zip(chains, ring_ids, strict=True):
        starts.append(coords[:-1])
        ends.append(coords[1:])
        rings.append(np.full(len(coords) - 1, rid))
    if not starts:
        empty = np.zeros((0, 2))
        return Walls(empty, empty, empty, np.zeros(0, bool), np.zeros(0), np.zeros(0, np.int64))
    start = np.concatenate(starts)
    end = np.concatenate(ends)
    ring = np.concatenate(rings).astype(np.int64)

    # Split edges at boundary crossings: cut points are where the boundary ring crosses an edge.
    b_ring = shapely.boundary(boundary)
    lines = np.asarray(shapely.linestrings(np.stack([start, end], axis=1)))
    crossing = shapely.intersects(lines, b_ring)
    out_s, out_e, out_r = [start[~crossing]], [end[~crossing]], [ring[~crossing]]
    for i in np.flatnonzero(crossing):
        hits = shapely.get_coordinates(shapely.intersection(lines[i], b_ring))
        d = end[i] - start[i]
        length = float(np.hypot(*d))
        ts = np.clip(((hits - start[i]) @ d) / length, 0.0, length) if len(hits) else []
        cuts = np.unique(np.concatenate([[0.0, length], ts]))
        u = d / length
        for t0, t1 in zip(cuts[:-1], cuts[1:], strict=True):
            if t1 - t0 > MIN_EDGE_M:
                out_s.append((start[i] + u * t0)[None])
                out_e.append((start[i] + u * t1)[None])
                out_r.append(np.array([ring[i]]))
    start = np.concatenate(out_s)
    end = np.concatenate(out_e)
    ring = np.concatenate(out_r)
    length = np.hypot(*(end - start).T)
    keep = length > MIN_EDGE_M
    start, end, ring, length = start[keep], end[keep], ring[keep], length[keep]
    d = (end - start) / length[:, None]
    normal = np.stack([d[:, 1], -d[:, 0]], axis=1)  # material on the left -> outward is right
    mid = 0.5 * (start + end)
    target = shapely.covers(boundary, shapely.points(mid))

    # Height: the footprint nearest to the wall's midpoint (it lies on that footprint's boundary).
    if len(footprints):
        tree = shapely.STRtree(footprints)
        idx = tree.query_nearest(shapely.points(mid), return_distance=False, all_matches=False)
        height = np.full(len(start), float(np.median(heights_m)))
        height[idx[0]] = heights_m[idx[1]]
    else:
        height = np.zeros(len(start))
    return Walls(start, end, normal, np.asarray(target, bool), height, ring)
