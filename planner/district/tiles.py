"""Square tiles over a site, each owning whole buildings (no building is cut).

The site is split into square tiles of side ``size_m`` anchored at the lower-left corner of
the site boundary's bounding box (rounded down to a whole metre). Every **building** is
assigned to exactly one tile, the one holding its representative point
(:func:`shapely.point_on_surface`; a building across the site boundary goes to the nearest
tile over the boundary); a wall edge belongs to the building whose footprint is nearest to the
wall's midpoint (it lies on that footprint's boundary), so all walls of a building are owned by
the same tile and every wall by exactly one tile.

A tile's *region* is where its candidate standpoints come from: the convex hull of the tile
square and its owned walls, grown by the halo ``max_range_m``. Every candidate that can scan
a point of an owned wall lies within ``max_range_m`` of it, hence inside the region: the
tile problem holds **every** global candidate that can serve its walls (this is what makes
the tile bounds valid, see :mod:`planner.district.bound`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import Polygon, box
from shapely.geometry.base import BaseGeometry

from planner.errors import ParameterError
from planner.params import PlanParameters
from planner.site.model import Site

#: ``--tiles auto`` aims at about this many grid candidates per tile square.
AUTO_TILE_CANDIDATES = 6_000
#: Smallest tile side ``auto`` picks, in units of ``max_range_m`` (tiles two apart then have
#: disjoint regions, which the global bound needs).
AUTO_MIN_SIDE_RANGES = 2.0


@dataclass(frozen=True, slots=True, eq=False)
class Tile:
    """One tile of a district.

    Attributes
    ----------
    id : int
        Tile number (row-major over the tile grid, only tiles owning a target wall are kept).
    ix, iy : int
        Tile grid indices: the square is ``x0 + [ix*s, (ix+1)*s] x y0 + [iy*s, (iy+1)*s]``,
        metres, ``(x0, y0)`` = :func:`tile_origin`.
    square : Polygon
        The tile square (site CRS, metres).
    walls : ndarray, shape (k,), int64
        Global indices (into ``site.walls``) of the target walls the tile owns.
    region : Polygon
        Hull of the square and the owned walls grown by ``max_range_m``: where the tile's
        candidates come from (site CRS, metres).
    """

    id: int
    ix: int
    iy: int
    square: Polygon
    walls: NDArray[np.int64]
    region: Polygon


#: Segments per quarter circle of the polygonal buffers.
QUAD_SEGS = 8


def grow(geometry: BaseGeometry, distance_m: float) -> BaseGeometry:
    """Polygonal buffer that contains the exact buffer (circumscribed arcs, +1 mm)."""
    scale = 1.0 / math.cos(math.pi / (4 * QUAD_SEGS))  # chord -> tangent polygon
    return shapely.buffer(geometry, distance_m * scale + 1e-3, quad_segs=QUAD_SEGS)


def wall_building(site: Site) -> NDArray[np.int64]:
    """Index of the building (into ``site.buildings``) each wall belongs to, shape (n_walls,)."""
    walls = site.walls
    if len(walls) == 0:
        return np.zeros(0, np.int64)
    mid = shapely.points(0.5 * (walls.start + walls.end))
    tree = shapely.STRtree(site.buildings)
    idx = tree.query_nearest(mid, return_distance=False, all_matches=False)
    out = np.zeros(len(walls), np.int64)
    out[idx[0]] = idx[1]
    return out


def tile_origin(site: Site) -> tuple[float, float]:
    """Lower-left corner of the tile grid: the boundary's bounding box, floored to 1 m."""
    minx, miny, _, _ = site.boundary.bounds
    return float(math.floor(minx)), float(math.floor(miny))


def auto_tile_size(site: Site, params: PlanParameters, n_candidates: int) -> float:
    """Tile side for ``--tiles auto``, metres.

    Aim: about :data:`AUTO_TILE_CANDIDATES` candidates per square at the site's free-space
    density, at least ``AUTO_MIN_SIDE_RANGES * max_range_m``; then the boundary's extent is
    split into a whole number of tiles per axis (fewest seams), rounded up to 10 m.
    """
    minx, miny, maxx, maxy = site.boundary.bounds
    density = n_candidates / max(site.boundary.area, 1.0)  # candidates per m^2
    aim = math.sqrt(AUTO_TILE_CANDIDATES / max(density, 1e-12))
    aim = max(aim, AUTO_MIN_SIDE_RANGES * params.max_range_m)
    w, h = maxx - minx + 1.0, maxy - miny + 1.0
    side = max(w / max(1, round(w / aim)), h / max(1, round(h / aim)))
    return float(10.0 * math.ceil(side / 10.0))


def make_tiles(site: Site, params: PlanParameters, size_m: float) -> list[Tile]:
    """Split the site into square tiles that own whole buildings.

    Parameters
    ----------
    site, params
        Uses ``site.walls``, ``site.buildings`` and ``params.max_range_m`` (the halo).
    size_m : float
        Tile side, metres (> 0).

    Returns
    -------
    list of Tile
        Tiles that own at least one target wall, by increasing ``(iy, ix)``.
    """
    if not (isinstance(size_m, (int, float)) and math.isfinite(size_m) and size_m > 0):
        raise ParameterError(f"The tile size must be a positive number of metres, got {size_m!r}.")
    s = float(size_m)
    x0, y0 = tile_origin(site)
    rep = shapely.get_coordinates(shapely.point_on_surface(site.buildings)) - [x0, y0]
    b_tile = np.floor(rep / s).astype(np.int64)  # (nb, 2): ix, iy of each building
    # a building across the site boundary goes to the nearest tile of the grid over the boundary
    _, _, maxx, maxy = site.boundary.bounds
    n_xy = np.maximum(1, np.ceil((np.array([maxx, maxy]) - [x0, y0]) / s)).astype(np.int64)
    b_tile = np.clip(b_tile, 0, n_xy - 1)
    w_tile = b_tile[wall_building(site)]
    walls = site.walls
    tiles: list[Tile] = []
    target = np.flatnonzero(walls.target)
    keys = np.unique(w_tile[target], axis=0)
    order = np.lexsort((keys[:, 0], keys[:, 1]))
    for ix, iy in keys[order]:
        own = target[(w_tile[target, 0] == ix) & (w_tile[target, 1] == iy)]
        square = box(x0 + ix * s, y0 + iy * s, x0 + (ix + 1) * s, y0 + (iy + 1) * s)
        pts = np.concatenate(
            [shapely.get_coordinates(square), walls.start[own], walls.end[own]]
        )  # fmt: skip
        hull = shapely.convex_hull(shapely.multipoints(pts))
        region = cast(Polygon, grow(cast(BaseGeometry, hull), params.max_range_m))  # one polygon
        tiles.append(Tile(len(tiles), int(ix), int(iy), square, own.astype(np.int64), region))
    return tiles
