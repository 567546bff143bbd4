"""Square tiles over a site, each owning whole buildings (no building is cut).

The site is split into square tiles of side ``size_m`` anchored at multiples of ``size_m`` in
the site CRS. Every **building** is assigned to exactly one tile, the one holding its
representative point (:func:`shapely.point_on_surface`); a wall edge belongs to the building
whose footprint is nearest to the wall's midpoint (it lies on that footprint's boundary), so
all walls of a building are owned by the same tile and every wall by exactly one tile.

A tile's *region* is where its candidate standpoints come from: the convex hull of the tile
square and its owned walls, grown by the halo ``max_range_m``. Every candidate that can scan
a point of an owned wall lies within ``max_range_m`` of it, hence inside the region: the
tile problem holds **every** global candidate that can serve its walls (this is what makes
the tile bounds valid, see :mod:`planner.district.bound`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import Polygon, box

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
        Tile grid indices: the square is ``[ix*s, (ix+1)*s] x [iy*s, (iy+1)*s]``, metres.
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


def auto_tile_size(site: Site, params: PlanParameters, n_candidates: int) -> float:
    """Tile side for ``--tiles auto``, metres.

    About :data:`AUTO_TILE_CANDIDATES` candidates per square at the site's free-space density,
    at least ``AUTO_MIN_SIDE_RANGES * max_range_m``, rounded up to a multiple of 10 m.
    """
    minx, miny, maxx, maxy = site.boundary.bounds
    density = n_candidates / max(site.boundary.area, 1.0)  # candidates per m^2
    side = math.sqrt(AUTO_TILE_CANDIDATES / max(density, 1e-12))
    side = max(side, AUTO_MIN_SIDE_RANGES * params.max_range_m)
    side = min(side, max(maxx - minx, maxy - miny) + 1.0)  # never more than one tile's worth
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
    rep = shapely.get_coordinates(shapely.point_on_surface(site.buildings))
    b_tile = np.floor(rep / s).astype(np.int64)  # (nb, 2): ix, iy of each building
    w_tile = b_tile[wall_building(site)]
    walls = site.walls
    tiles: list[Tile] = []
    target = np.flatnonzero(walls.target)
    keys = np.unique(w_tile[target], axis=0)
    order = np.lexsort((keys[:, 0], keys[:, 1]))
    for ix, iy in keys[order]:
        own = target[(w_tile[target, 0] == ix) & (w_tile[target, 1] == iy)]
        square = box(ix * s, iy * s, (ix + 1) * s, (iy + 1) * s)
        pts = np.concatenate(
            [shapely.get_coordinates(square), walls.start[own], walls.end[own]]
        )  # fmt: skip
        hull = shapely.convex_hull(shapely.multipoints(pts))
        region = shapely.buffer(hull, params.max_range_m, quad_segs=8)
        tiles.append(Tile(len(tiles), int(ix), int(iy), square, own.astype(np.int64), region))
    return tiles
