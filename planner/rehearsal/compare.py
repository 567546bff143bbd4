"""Cloud-to-cloud and cloud-to-mesh distances, their statistics, a histogram and colours.

The paper checks its registered cloud against an authoritative LoD2 model and, cloud to
cloud, against an expert's cloud ("most points within 2 cm", its Figure 8). Here:

- :func:`cloud_to_cloud`: for every point, the distance to the nearest reference point
  (scipy kd-tree); a sparse reference inflates it by about half its point spacing.
- :func:`cloud_to_mesh`: for every point, the distance to the nearest triangle of a mesh
  (open3d ``RaycastingScene.compute_closest_points``), and that triangle's kind (wall, roof,
  ground, ...). Points are shifted by the mesh's local origin before going through float32.
- :func:`compare`: either of the two, with CRS alignment (a mesh or cloud in another CRS is
  reprojected into the cloud's) and an optional ``max_distance_m`` beyond which points are not
  counted (vegetation, cars, parts the reference does not model), and
  :class:`DistanceStats`.
- :func:`histogram_png` (matplotlib, Agg canvas, no global state): the histogram of absolute
  distances with the cumulative share, and a top view coloured by distance, like Figure 8.
- :func:`colour_by_distance` and :func:`colour_by_station`: RGB per point for a viewer.

All distances are unsigned, in metres.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.errors import CRSError, InputFileError, InputNotFoundError, ParameterError
from planner.rehearsal.cloud_io import CLOUD_SUFFIXES, read_cloud
from planner.rehearsal.clouds import PointCloud, display_indices
from planner.rehearsal.mesh3d import KIND_NAMES, MESH_SUFFIXES, SceneMesh

#: Default thresholds of the "share of points within" statistics, metres.
THRESHOLDS_M = (0.005, 0.01, 0.02, 0.05, 0.1)


@dataclass(frozen=True, slots=True)
class DistanceStats:
    """Summary of point distances (metres).

    Attributes
    ----------
    n : int
        Points counted.
    mean_m, median_m, rms_m, std_m, p90_m, p95_m, p99_m, max_m : float
    thresholds_m : tuple of float
    fraction_within : tuple of float
        Share of the counted points with a distance <= each threshold.
    """

    n: int
    mean_m: float
    median_m: float
    rms_m: float
    std_m: float
    p90_m: float
    p95_m: float
    p99_m: float
    max_m: float
    thresholds_m: tuple[float, ...]
    fraction_within: tuple[float, ...]

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict (millimetre-rounded metres)."""

        def r(x: float) -> float | None:
            return None if not np.isfinite(x) else round(float(x), 5)

        return {
            "n": self.n,
            "mean_m": r(self.mean_m),
            "median_m": r(self.median_m),
            "rms_m": r(self.rms_m),
            "std_m": r(self.std_m),
            "p90_m": r(self.p90_m),
            "p95_m": r(self.p95_m),
            "p99_m": r(self.p99_m),
            "max_m": r(self.max_m),
            "within": {
                f"{t:g}": round(f, 5)
                for t, f in zip(self.thresholds_m, self.fraction_within, strict=True)
            },
        }


def distance_stats(
    distances_m: NDArray[np.float64], *, thresholds_m: Sequence[float] = THRESHOLDS_M
) -> DistanceStats:
    """Statistics of the finite entries of ``distances_m`` (shape (n,), metres)."""
    d = np.asarray(distances_m, dtype=np.float64)
    d = d[np.isfinite(d)]
    th = tuple(float(t) for t in thresholds_m)
    if len(d) == 0:
        nan = float("nan")
        return DistanceStats(0, nan, nan, nan, nan, nan, nan, nan, nan, th, tuple(0.0 for _ in th))
    p50, p90, p95, p99 = np.percentile(d, [50, 90, 95, 99])
    return DistanceStats(
        n=int(len(d)),
        mean_m=float(d.mean()),
        median_m=float(p50),
        rms_m=float(np.sqrt(np.mean(d**2))),
        std_m=float(d.std()),
        p90_m=float(p90),
        p95_m=float(p95),
        p99_m=float(p99),
        max_m=float(d.max()),
        thresholds_m=th,
        fraction_within=tuple(float(np.mean(d <= t)) for t in th),
    )


@dataclass(frozen=True, slots=True, eq=False)
class Comparison:
    """Distances of a cloud to a reference.

    Attributes
    ----------
    distances_m : ndarray, shape (n,)
        Distance of every point to the reference, metres (``inf`` beyond ``max_distance_m``).
    counted : ndarray, shape (n,), bool
        Points within ``max_distance_m`` (all finite ones when no limit was given).
    stats : DistanceStats
        Over the counted points.
    reference : str
        ``"cloud"`` or ``"mesh"``.
    nearest_kind : ndarray, shape (n,), int8, or None
        For a mesh reference: kind of the nearest triangle
        (``planner.rehearsal.mesh3d.KIND_NAMES``).
    max_distance_m : float or None
    crs : str or None
        CRS of the compared coordinates.
    """

    distances_m: NDArray[np.float64]
    counted: NDArray[np.bool_]
    stats: DistanceStats
    reference: str
    nearest_kind: NDArray[np.int8] | None
    max_distance_m: float | None
    crs: str | None

    def stats_by_kind(self) -> dict[str, DistanceStats]:
        """Statistics per nearest-triangle kind (mesh references only; empty otherwise)."""
        if self.nearest_kind is None:
            return {}
        out = {}
        for k, name in enumerate(KIND_NAMES):
            sel = self.counted & (self.nearest_kind == k)
            if sel.any():
                out[name] = distance_stats(
                    self.distances_m[sel], thresholds_m=self.stats.thresholds_m
                )
        return out

    def to_json(self) -> dict[str, Any]:
        """JSON-ready summary (no per-point arrays)."""
        return {
            "format": "scanplan.comparison/1",
            "reference": self.reference,
            "crs": self.crs,
            "points": int(len(self.distances_m)),
            "counted": int(self.counted.sum()),
            "max_distance_m": self.max_distance_m,
            "stats": self.stats.to_json(),
            "by_kind": {k: v.to_json() for k, v in self.stats_by_kind().items()},
        }


def _check_points(points: NDArray[np.float64], what: str) -> NDArray[np.float64]:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ParameterError(f"{what} must be an (n, 3) array of points, got shape {p.shape}.")
    return p


def _check_max(max_distance_m: float | None) -> None:
    if max_distance_m is not None and not (np.isfinite(max_distance_m) and max_distance_m > 0):
        raise ParameterError(f"max_distance_m must be > 0 (or None), got {max_distance_m}.")


def cloud_to_cloud(
    points: NDArray[np.float64],
    reference: NDArray[np.float64],
    *,
    max_distance_m: float | None = None,
) -> NDArray[np.float64]:
    """Distance of every point to the nearest reference point.

    Parameters
    ----------
    points : ndarray, shape (n, 3), metres
    reference : ndarray, shape (m, 3), metres, same frame
    max_distance_m : float, optional
        Search radius; farther points get ``inf`` (faster on large clouds).

    Returns
    -------
    ndarray, shape (n,), metres
    """
    from scipy.spatial import cKDTree

    p = _check_points(points, "points")
    r = _check_points(reference, "reference")
    _check_max(max_distance_m)
    if len(r) == 0:
        raise ParameterError("The reference cloud is empty.")
    offset = np.round(r.mean(axis=0))  # keep map coordinates well conditioned
    tree = cKDTree(r - offset)
    bound = np.inf if max_distance_m is None else float(max_distance_m)
    d, _ = tree.query(p - offset, distance_upper_bound=bound, workers=-1)
    return np.asarray(d, dtype=np.float64)


def cloud_to_mesh(
    points: NDArray[np.float64],
    mesh: SceneMesh,
    *,
    max_distance_m: float | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Distance of every point (CRS coordinates) to the nearest triangle of ``mesh``.

    Returns
    -------
    distances_m : ndarray, shape (n,)
        ``inf`` beyond ``max_distance_m``.
    face : ndarray, shape (n,), int64
        Index of the nearest triangle (-1 beyond ``max_distance_m``).
    """
    import open3d as o3d

    p = _check_points(points, "points") - mesh.origin
    _check_max(max_distance_m)
    if len(mesh.faces) == 0:
        raise ParameterError("The reference mesh has no triangles.")
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(mesh.vertices.astype(np.float32)),
        o3d.core.Tensor(mesh.faces.astype(np.uint32)),
    )
    d = np.empty(len(p))
    face = np.empty(len(p), dtype=np.int64)
    chunk = 2_000_000
    for c0 in range(0, len(p), chunk):
        q = p[c0 : c0 + chunk]
        ans = scene.compute_closest_points(o3d.core.Tensor(q.astype(np.float32)))
        closest = ans["points"].numpy().astype(np.float64)
        d[c0 : c0 + chunk] = np.linalg.norm(q - closest, axis=1)
        face[c0 : c0 + chunk] = ans["primitive_ids"].numpy().astype(np.int64)
    if max_distance_m is not None:
        far = d > max_distance_m
        d[far] = np.inf
        face[far] = -1
    return d, face


def _reproject_points(xyz: NDArray[np.float64], src: str, dst: str) -> NDArray[np.float64]:
    import pyproj

    try:
        tr = pyproj.Transformer.from_crs(src, dst, always_xy=True)
    except pyproj.exceptions.CRSError as exc:
        raise CRSError(f"Cannot transform from {src!r} to {dst!r}: {exc}.") from None
    x, y = tr.transform(xyz[:, 0], xyz[:, 1])
    return np.stack([x, y, xyz[:, 2]], axis=1)


def compare(
    cloud: PointCloud | NDArray[np.float64],
    reference: PointCloud | SceneMesh | NDArray[np.float64],
    *,
    max_distance_m: float | None = None,
    thresholds_m: Sequence[float] = THRESHOLDS_M,
) -> Comparison:
    """Distances of ``cloud`` to a reference cloud or mesh, with statistics.

    When both sides know their CRS and they differ, the reference is reprojected into the
    cloud's CRS (horizontally; heights unchanged). When only one side knows it, both are taken
    to be in that CRS.
    """
    pts = cloud.xyz if isinstance(cloud, PointCloud) else _check_points(cloud, "cloud")
    c_crs = cloud.crs if isinstance(cloud, PointCloud) else None
    r_crs = reference.crs if isinstance(reference, (PointCloud, SceneMesh)) else None
    crs = c_crs or r_crs
    nearest_kind = None
    if isinstance(reference, SceneMesh):
        mesh = reference
        if c_crs and r_crs and c_crs.upper() != r_crs.upper():
            mesh = reference.to_crs(c_crs)
        d, face = cloud_to_mesh(pts, mesh, max_distance_m=max_distance_m)
        nearest_kind = np.where(face >= 0, mesh.face_kind[np.maximum(face, 0)], -1).astype(np.int8)
        kind = "mesh"
    else:
        ref = reference.xyz if isinstance(reference, PointCloud) else reference
        ref = _check_points(ref, "reference")
        if c_crs and r_crs and c_crs.upper() != r_crs.upper():
            ref = _reproject_points(ref, r_crs, c_crs)
        d = cloud_to_cloud(pts, ref, max_distance_m=max_distance_m)
        kind = "cloud"
    counted = np.isfinite(d)
    return Comparison(
        distances_m=d,
        counted=counted,
        stats=distance_stats(d[counted], thresholds_m=thresholds_m),
        reference=kind,
        nearest_kind=nearest_kind,
        max_distance_m=max_distance_m,
        crs=crs,
    )


def colour_by_distance(
    distances_m: NDArray[np.float64],
    *,
    vmax_m: float | None = None,
    colormap: str = "viridis",
) -> NDArray[np.uint8]:
    """RGB colours (0-255) per point: 0 m -> the colormap's start, ``vmax_m`` and beyond ->
    its end; non-finite distances grey. ``vmax_m`` defaults to the 95th percentile.

    Returns
    -------
    ndarray, shape (n, 3), uint8
    """
    from matplotlib import colormaps

    d = np.asarray(distances_m, dtype=np.float64)
    finite = np.isfinite(d)
    if vmax_m is None:
        vmax_m = float(np.percentile(d[finite], 95)) if finite.any() else 1.0
    if not vmax_m > 0:
        raise ParameterError(f"vmax_m must be > 0, got {vmax_m}.")
    try:
        cmap = colormaps[colormap]
    except KeyError:
        raise ParameterError(f"Unknown colormap {colormap!r} (try 'viridis').") from None
    rgb = np.full((len(d), 3), 128, dtype=np.uint8)
    rgb[finite] = (cmap(np.clip(d[finite] / vmax_m, 0.0, 1.0))[:, :3] * 255).astype(np.uint8)
    return rgb


def colour_by_station(station: NDArray[np.int64], *, colormap: str = "tab10") -> NDArray[np.uint8]:
    """RGB colours (0-255) per point from its station id (a qualitative colormap, cycling).

    Returns
    -------
    ndarray, shape (n, 3), uint8
    """
    from matplotlib import colormaps

    try:
        cmap = colormaps[colormap]
    except KeyError:
        raise ParameterError(f"Unknown colormap {colormap!r} (try 'tab10').") from None
    ids = np.asarray(station, dtype=np.int64)
    n = getattr(cmap, "N", 10)
    return (cmap((ids % n) / max(n - 1, 1))[:, :3] * 255).astype(np.uint8)


def histogram_png(
    comparison: Comparison,
    path: str | Path,
    *,
    xy: NDArray[np.float64] | None = None,
    bins: int = 60,
    max_shown_m: float | None = None,
    title: str = "",
) -> Path:
    """Write a PNG like the paper's Figure 8: histogram of the absolute distances (share of
    points per bin, cumulative share on the right axis) and, with ``xy`` (shape (n, 2), the
    points' horizontal coordinates), a top view coloured by distance.

    ``max_shown_m`` bounds the histogram's x axis (default: the 99th percentile).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if bins < 1:
        raise ParameterError(f"bins must be >= 1, got {bins}.")
    d = comparison.distances_m[comparison.counted]
    top = max_shown_m or (float(np.percentile(d, 99)) if len(d) else 1.0)
    top = top if top > 0 else 1.0
    ncols = 2 if xy is not None else 1
    fig = Figure(figsize=(6.0 * ncols, 4.2), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, ncols, 1)
    shown = d[d <= top]
    weights = np.full(len(shown), 100.0 / max(len(d), 1))
    ax.hist(shown * 100.0, bins=bins, range=(0, top * 100.0), weights=weights, color="#3b7dd8")
    ax.set_xlabel("absolute distance [cm]")
    ax.set_ylabel("share of points per bin [%]")
    ax2 = ax.twinx()
    if len(d):
        xs = np.linspace(0, top, 200)
        ax2.plot(xs * 100.0, [100.0 * np.mean(d <= x) for x in xs], color="#d8563b")
    ax2.set_ylim(0, 100)
    ax2.set_ylabel("cumulative share [%]", color="#d8563b")
    s = comparison.stats
    within2 = dict(zip(s.thresholds_m, s.fraction_within, strict=True)).get(0.02)
    text = f"n = {s.n:,}\nmedian {s.median_m * 100:.2f} cm\np95 {s.p95_m * 100:.2f} cm"
    if within2 is not None:
        text += f"\n<= 2 cm: {within2 * 100:.1f} %"
    ax.text(
        0.97,
        0.55,
        text,
        transform=ax.transAxes,
        ha="right",
        va="top",
        fontsize=8,
        bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none"},
    )
    ax.set_title(title or f"distances to the reference {comparison.reference}")
    if xy is not None:
        xy = np.asarray(xy, dtype=np.float64)
        if xy.shape != (len(comparison.distances_m), 2):
            raise ParameterError("xy must have shape (n, 2), one row per compared point.")
        sel = np.flatnonzero(comparison.counted)
        keep, _ = display_indices(
            np.column_stack([xy[sel], np.zeros(len(sel))]), max_points=150_000
        )
        sel = sel[keep]
        ax3 = fig.add_subplot(1, 2, 2)
        offset = np.round(xy[sel].mean(axis=0)) if len(sel) else np.zeros(2)
        sc = ax3.scatter(
            xy[sel, 0] - offset[0],
            xy[sel, 1] - offset[1],
            c=np.minimum(comparison.distances_m[sel], top) * 100.0,
            s=0.3,
            cmap="viridis",
            vmin=0,
            vmax=top * 100.0,
            linewidths=0,
        )
        ax3.set_aspect("equal")
        ax3.set_xlabel(f"x - {offset[0]:.0f} [m]")
        ax3.set_ylabel(f"y - {offset[1]:.0f} [m]")
        fig.colorbar(sc, ax=ax3, label="distance [cm]")
        ax3.set_title("top view")
    fig.tight_layout()
    from planner._files import write_with

    fmt = Path(path).suffix.lower().lstrip(".") or "png"
    # Atomic (planner._files): the previous image stays if saving fails.
    return write_with(path, lambda tmp: fig.savefig(tmp, format=fmt), what="histogram")


def load_reference(
    path: str | Path, *, crs: str | None = None, lod: int = 2
) -> PointCloud | SceneMesh:
    """Read a comparison reference: a point cloud, a mesh, a site (extruded) or a city model.

    - CityGML (``.gml``; ``.xml`` holding a ``CityModel``) and CityJSON (``.json`` of type
      ``CityJSON``): :func:`planner.rehearsal.citygml.load_city_model`.
    - A site (``.geojson``, a ``.json`` FeatureCollection, OpenStreetMap ``.osm*``):
      :func:`planner.site.model.load_site` then :func:`planner.rehearsal.mesh3d.extrude_site`
      (``crs`` is the
      site's working CRS).
    - ``.ply`` with faces, ``.glb``, ``.gltf``, ``.obj``, ``.stl``, ``.off``: a mesh.
    - Any other point-cloud file: a cloud.
    """
    from planner.rehearsal.citygml import load_city_model
    from planner.rehearsal.mesh3d import extrude_site, load_mesh
    from planner.site.model import load_site

    p = Path(path)
    if not p.is_file():
        raise InputNotFoundError(f"Reference {str(p)!r} does not exist. Check the path.")
    name = p.name.lower()
    head = p.open("rb").read(4096)
    if name.endswith(".gml") or (name.endswith(".xml") and b"CityModel" in head):
        return load_city_model(p, lod=lod, crs=crs)
    if name.endswith(".json"):
        if b'"CityJSON"' in head or b"'CityJSON'" in head:
            return load_city_model(p, lod=lod, crs=crs)
        return extrude_site(load_site(p, crs=crs))
    if name.endswith((".geojson", ".osm", ".osm.bz2", ".osm.gz", ".xml")):
        return extrude_site(load_site(p, crs=crs))
    if name.endswith(".ply"):
        if b"element face" in head and not re.search(rb"element face 0\s", head):
            return load_mesh(p, crs=crs)
        return read_cloud(p, crs=crs)
    if name.endswith(MESH_SUFFIXES):
        return load_mesh(p, crs=crs)
    if name.endswith(CLOUD_SUFFIXES):
        return read_cloud(p, crs=crs)
    raise InputFileError(
        f"Cannot tell what {str(p)!r} is: give a point cloud ({', '.join(CLOUD_SUFFIXES)}), a "
        f"mesh ({', '.join(MESH_SUFFIXES)}), a site (.geojson, .osm) or a city model "
        "(.gml CityGML, .json CityJSON)."
    )
