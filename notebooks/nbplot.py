"""Plotting helpers shared by the teaching notebooks (matplotlib, site coordinates - origin).

The notebooks run with ``notebooks/`` as their working directory, so ``import nbplot`` finds
this file; ``planner`` comes from the project's environment (``make setup`` makes the repository
importable). All coordinates are metres in the site's metric CRS, shifted by an ``origin``
(``(2,)`` array) so that axes show small local numbers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import shapely
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.patches import PathPatch
from matplotlib.path import Path as MplPath
from numpy.typing import NDArray

from planner.plan import Plan

#: The repository and its sample sites.
ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_sites"


def use_style() -> None:
    """The notebooks' figure defaults (size, resolution, no grid)."""
    plt.rcParams.update({"figure.figsize": (7, 5), "figure.dpi": 90, "axes.grid": False})


def polygon_patch(poly: Any, origin: NDArray[np.float64], **style: Any) -> PathPatch:
    """A matplotlib patch of a shapely (Multi)Polygon, holes included (coordinates - origin)."""
    verts, codes = [], []
    for part in shapely.get_parts(shapely.orient_polygons(poly)):
        for ring in [part.exterior, *part.interiors]:
            xy = np.asarray(ring.coords)[:, :2] - origin
            verts.append(xy)
            codes.append([MplPath.MOVETO] + [MplPath.LINETO] * (len(xy) - 2) + [MplPath.CLOSEPOLY])
    return PathPatch(MplPath(np.concatenate(verts), np.concatenate(codes)), **style)


def draw_site(
    ax: Axes,
    site: Any,
    origin: NDArray[np.float64],
    *,
    walls: bool = True,
    boundary: bool = True,
) -> None:
    """Buildings (grey), obstacles (dark), restricted areas (red hatch), boundary, target walls."""
    if boundary:
        ax.add_patch(polygon_patch(site.boundary, origin, fc="none", ec="0.55", ls="--", lw=1))
    for b in site.buildings:
        ax.add_patch(polygon_patch(b, origin, fc="0.82", ec="0.45", lw=0.6))
    for o in site.obstacles:
        ax.add_patch(polygon_patch(o, origin, fc="0.3", ec="0.2", lw=0.6))
    for r in site.restricted:
        ax.add_patch(polygon_patch(r, origin, fc="#f6d5d5", ec="#c00000", hatch="//", lw=0.6))
    if walls:
        w = site.walls
        segs = np.stack([w.start, w.end], axis=1) - origin
        ax.add_collection(LineCollection(segs[w.target], colors="k", linewidths=1.4))
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("x (m, local)")
    ax.set_ylabel("y (m, local)")


def wall_points(
    site: Any, wall: Any, t0: Any, t1: Any, origin: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Segments ``(k, 2, 2)`` of wall intervals ``[t0, t1]`` (metres along the wall) - origin."""
    w = site.walls
    a = w.point_at(np.asarray(wall), np.asarray(t0)) - origin
    b = w.point_at(np.asarray(wall), np.asarray(t1)) - origin
    return np.stack([a, b], axis=1)


def draw_network(
    ax: Axes,
    xy: NDArray[np.float64],
    edges: list[dict[str, Any]],
    origin: NDArray[np.float64],
    *,
    labels: bool = True,
) -> None:
    """Standpoints (numbered by row) and overlap edges (plan format ``{"a", "b", "overlap_m"}``)
    labelled with the shared wall length; ``a``/``b`` index the rows of ``xy``."""
    for e in edges:
        a, b = xy[e["a"]] - origin, xy[e["b"]] - origin
        ax.plot([a[0], b[0]], [a[1], b[1]], "-", color="tab:purple", lw=2, alpha=0.7)
        if labels:
            ax.annotate(
                f"{e['overlap_m']:.1f} m",
                (a + b) / 2,
                color="tab:purple",
                fontsize=9,
                ha="center",
                bbox={"fc": "w", "ec": "none", "alpha": 0.7},
            )
    ax.plot(*(xy - origin).T, "o", color="tab:red", ms=11, mec="k")
    for k, q in enumerate(xy - origin):
        ax.annotate(str(k), q, ha="center", va="center", color="w", fontsize=8)


def draw_plan(
    ax: Axes,
    site: Any,
    plan: Plan | dict[str, Any],
    origin: NDArray[np.float64],
    *,
    title: str = "",
) -> None:
    """A plan (a :class:`~planner.plan.Plan` or plan dict) over its site: routes (blue),
    overlap edges, standpoints numbered by their position in the plan, uncovered wall (red)."""
    draw_site(ax, site, origin)
    p = plan if isinstance(plan, Plan) else Plan.from_dict(plan)
    for route in p.routes:
        ax.plot(*(route.polyline - origin).T, "-", color="tab:blue", lw=1.8, alpha=0.8)
    edges = [
        {"a": int(a), "b": int(b), "overlap_m": float(ov)}
        for (a, b), ov in zip(p.edges, p.overlap_m, strict=True)
    ]
    draw_network(ax, p.xy, edges, origin, labels=False)
    cov = p.coverage
    unc = np.zeros((0, 2, 2)) if cov is None or cov.uncovered is None else cov.uncovered
    unc = unc.reshape(-1, 2, 2)
    if len(unc):
        ax.add_collection(LineCollection(unc - origin, colors="tab:red", linewidths=4))
    if title:
        ax.set_title(title)
