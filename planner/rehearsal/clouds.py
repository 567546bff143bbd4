"""Point clouds in memory: :class:`PointCloud`, rigid transforms and display down-sampling.

A :class:`PointCloud` is float64 coordinates in metres (in the frame of its file: a scanner's
own frame or a map CRS) plus per-point scalar fields. Files are read and written by
:mod:`planner.rehearsal.cloud_io` (PLY, PCD, LAS/LAZ, E57, KITTI ``.bin``, XYZ); its names
(:func:`~planner.rehearsal.cloud_io.read_cloud`, ``write_cloud``, ``read_ply``, ``write_ply``,
``CLOUD_SUFFIXES``, ``FLOAT32_SAFE_M``) are also importable from here, loaded on first use.

For display, :func:`voxel_downsample_indices` and :func:`display_indices` pick one point per
voxel (the full cloud stays for computation).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.errors import ParameterError

if TYPE_CHECKING:
    from planner.rehearsal.cloud_io import (
        CLOUD_SUFFIXES,
        FLOAT32_SAFE_M,
        read_cloud,
        read_ply,
        write_cloud,
        write_ply,
    )

__all__ = [
    "CLOUD_SUFFIXES",
    "FLOAT32_SAFE_M",
    "PointCloud",
    "apply_transform",
    "display_indices",
    "read_cloud",
    "read_ply",
    "rotate",
    "voxel_downsample_indices",
    "write_cloud",
    "write_ply",
]

#: Names that live in :mod:`planner.rehearsal.cloud_io` (which imports this module, hence the
#: lazy look-up instead of an import at the top).
_IO_NAMES = frozenset(
    {"CLOUD_SUFFIXES", "FLOAT32_SAFE_M", "read_cloud", "read_ply", "write_cloud", "write_ply"}
)


def __getattr__(name: str) -> Any:
    if name in _IO_NAMES:
        from planner.rehearsal import cloud_io

        return getattr(cloud_io, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True, slots=True, eq=False)
class PointCloud:
    """A point cloud with per-point scalar fields.

    Attributes
    ----------
    xyz : ndarray, shape (n, 3), float64
        Coordinates, metres, in the frame of the file (a scanner frame or a map CRS).
    fields : mapping of str to ndarray, each shape (n,)
        Per-point scalar fields (read-only mapping), e.g. ``intensity``, ``red``, ``station``.
    crs : str or None
        The CRS of ``xyz`` when the file says (e.g. ``"EPSG:28992"``), else None.
    source : str
        The file it was read from ("" when built in memory).
    """

    xyz: NDArray[np.float64]
    fields: Mapping[str, NDArray[Any]] = field(default_factory=dict)
    crs: str | None = None
    source: str = ""

    def __post_init__(self) -> None:
        xyz = np.ascontiguousarray(np.asarray(self.xyz, dtype=np.float64))
        if xyz.ndim != 2 or xyz.shape[1] != 3:
            raise ParameterError(f"A point cloud needs xyz of shape (n, 3), got {xyz.shape}.")
        fields = {}
        for name, values in dict(self.fields).items():
            arr = np.asarray(values)
            if arr.shape != (len(xyz),):
                raise ParameterError(
                    f"Point field {name!r} has shape {arr.shape}; expected ({len(xyz)},), one "
                    "value per point."
                )
            fields[str(name)] = arr
        object.__setattr__(self, "xyz", xyz)
        object.__setattr__(self, "fields", MappingProxyType(fields))

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    def subset(self, index: ArrayLike) -> PointCloud:
        """The points selected by ``index`` (integer indices or a boolean mask), same fields."""
        idx = np.asarray(index)
        return PointCloud(
            self.xyz[idx],
            {k: v[idx] for k, v in self.fields.items()},
            crs=self.crs,
            source=self.source,
        )

    def transformed(self, transform: NDArray[np.float64]) -> PointCloud:
        """The cloud mapped by a 4x4 rigid transform (``p' = R p + t``), fields unchanged."""
        return PointCloud(
            apply_transform(transform, self.xyz), self.fields, crs=self.crs, source=self.source
        )


def apply_transform(
    transform: NDArray[np.float64], xyz: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Apply a 4x4 homogeneous transform to points.

    Parameters
    ----------
    transform : ndarray, shape (4, 4)
    xyz : ndarray, shape (n, 3), metres

    Returns
    -------
    ndarray, shape (n, 3), float64
    """
    t = np.asarray(transform, dtype=np.float64)
    if t.shape != (4, 4):
        raise ParameterError(f"A transform must be a 4x4 matrix, got shape {t.shape}.")
    p = np.asarray(xyz, dtype=np.float64)
    return rotate(t[:3, :3], p) + t[:3, 3]


def rotate(rotation: NDArray[np.float64], xyz: NDArray[np.float64]) -> NDArray[np.float64]:
    """``xyz @ rotation.T`` for (n, 3) points, computed as ``(rotation @ xyz.T).T``.

    (numpy's matmul with a transposed 3x3 right operand takes a slow path, about 60 times
    slower on a million points.)
    """
    return (np.asarray(rotation, dtype=np.float64) @ np.asarray(xyz, dtype=np.float64).T).T


# --------------------------------------------------------------------------------------------
# Downsampling for display
# --------------------------------------------------------------------------------------------


def voxel_downsample_indices(xyz: NDArray[np.float64], voxel_m: float) -> NDArray[np.int64]:
    """One point per occupied voxel (the first in file order), for display.

    Parameters
    ----------
    xyz : ndarray, shape (n, 3), metres
    voxel_m : float
        Voxel edge length, metres (> 0).

    Returns
    -------
    ndarray, shape (k,), int64
        Sorted indices into ``xyz`` of the kept points (k <= n); index the cloud's fields with
        them to keep colours and attributes aligned.
    """
    if not np.isfinite(voxel_m) or voxel_m <= 0:
        raise ParameterError(f"voxel_m must be a positive number of metres, got {voxel_m}.")
    p = np.asarray(xyz, dtype=np.float64)
    if len(p) == 0:
        return np.zeros(0, dtype=np.int64)
    cells = np.floor((p - p.min(axis=0)) / voxel_m).astype(np.int64)
    span = cells.max(axis=0) + 1
    if float(np.prod(span.astype(np.float64))) < 2.0**62:
        key = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]
        _, first = np.unique(key, return_index=True)
    else:
        _, first = np.unique(cells, axis=0, return_index=True)
    return np.sort(first).astype(np.int64)


def display_indices(
    xyz: NDArray[np.float64], *, max_points: int = 300_000, min_voxel_m: float = 0.01
) -> tuple[NDArray[np.int64], float]:
    """Indices of a voxel-downsampled subset with at most ``max_points`` points.

    The voxel grows by factors of 1.5 from ``min_voxel_m`` (or from an estimate based on the
    cloud's extent) until the subset is small enough. A cloud already small enough is kept whole.

    Returns
    -------
    index : ndarray, shape (k,), int64
        Sorted indices of the kept points, ``k <= max_points``.
    voxel_m : float
        The voxel size used (0.0 when nothing was removed).
    """
    if max_points < 1:
        raise ParameterError(f"max_points must be >= 1, got {max_points}.")
    p = np.asarray(xyz, dtype=np.float64)
    if len(p) <= max_points:
        return np.arange(len(p), dtype=np.int64), 0.0
    extent = np.ptp(p, axis=0)
    # Surfaces: about area / voxel^2 occupied voxels; start a little below that estimate.
    area = max(float(extent[0] * extent[1] + extent[1] * extent[2] + extent[0] * extent[2]), 1e-6)
    voxel = max(min_voxel_m, 0.5 * np.sqrt(area / max_points))
    while True:
        idx = voxel_downsample_indices(p, voxel)
        if len(idx) <= max_points:
            return idx, float(voxel)
        voxel *= 1.5
