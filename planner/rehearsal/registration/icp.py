"""Preprocessing (P1)-(P3) and the degeneracy-aware point-to-plane ICP (I1)-(I5)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.rehearsal.clouds import rotate
from planner.rehearsal.registration.options import (
    DEGENERATE_RATIO,
    MIN_KERNEL_M,
    NORMAL_AGREEMENT,
    PLANAR_RATIO,
    RegistrationOptions,
)
from planner.rehearsal.registration.se3 import _rotation


@dataclass(frozen=True, slots=True, eq=False)
class _Level:
    points: NDArray[np.float64]  # (n, 3)
    normals: NDArray[np.float64]  # (n, 3), unit, oriented towards the viewpoint
    tree: Any  # scipy cKDTree of points


@dataclass(frozen=True, slots=True, eq=False)
class _Prepared:
    levels: tuple[_Level, ...]  # one per RegistrationOptions.levels entry
    n_points: int


def _cell_planes(
    pts: NDArray[np.float64], cell: float
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """(P1)-(P2) for one cell size: per point the normal of its cell's points and whether the
    cell is planar (at least 6 points, eigenvalues l0 <= l1 <= l2 with l1 > PLANAR_RATIO l2 and
    l0 < PLANAR_RATIO l1). Vectorised with bincount sums: O(n)."""
    keys = np.floor(pts / cell).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, inv, count = np.unique(flat, return_inverse=True, return_counts=True)
    nc = len(count)
    local = pts - pts.mean(axis=0)
    mean = np.stack([np.bincount(inv, local[:, d], nc) for d in range(3)], axis=1) / count[:, None]
    cov = np.empty((nc, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            sij = np.bincount(inv, local[:, i] * local[:, j], nc) / count
            cov[:, i, j] = cov[:, j, i] = sij - mean[:, i] * mean[:, j]
    lam, vec = np.linalg.eigh(cov)
    planar = (
        (count >= 6)
        & (lam[:, 1] > PLANAR_RATIO * lam[:, 2])
        & (lam[:, 0] < PLANAR_RATIO * lam[:, 1])
    )
    return vec[:, :, 0][inv], planar[inv]


def _prepare(
    xyz: NDArray[np.float64],
    opts: RegistrationOptions,
    viewpoint: NDArray[np.float64] | None,
) -> _Prepared:
    """Steps (P1)-(P3) of the module docstring for one cloud."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    from planner.rehearsal.clouds import voxel_downsample_indices

    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.ascontiguousarray(xyz, dtype=np.float64))
    pts = np.asarray(pc.voxel_down_sample(opts.voxel_m).points)  # (P1)
    normals = np.zeros_like(pts)
    done = np.zeros(len(pts), dtype=bool)
    for cell in opts.normal_cells_m:  # finest planar cell wins
        if done.all():
            break
        n_c, ok_c = _cell_planes(pts, cell)
        new = ok_c & ~done
        normals[new] = n_c[new]
        done |= new
    pts, normals = pts[done], normals[done]  # (P2) planar neighbourhoods only
    if viewpoint is None:  # no scanner position: orient "up" (consistent for ground and roofs)
        towards = np.broadcast_to(np.array([0.0, 0.0, 1.0]), pts.shape)
    else:
        towards = viewpoint - pts
    flip = np.einsum("ij,ij->i", normals, towards) < 0
    normals[flip] *= -1.0
    levels = []
    for voxel, _ in opts.levels:  # (P3) one representative point per voxel, its own normal
        idx = voxel_downsample_indices(pts, voxel) if voxel > opts.voxel_m else slice(None)
        p, n = pts[idx], normals[idx]
        levels.append(_Level(p, n, cKDTree(p)))
    return _Prepared(tuple(levels), len(xyz))


@dataclass(frozen=True, slots=True, eq=False)
class _IcpOut:
    transform: NDArray[np.float64]
    fitness: float
    rmse: float
    points: NDArray[np.float64]  # matched source points in the target frame (finest level)
    normals: NDArray[np.float64]  # their target normals
    weights: NDArray[np.float64]


def _match(
    src: _Level, tgt: _Level, t: NDArray[np.float64], dmax: float, signed: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """(I1) nearest target point within dmax with a compatible normal."""
    p = rotate(t[:3, :3], src.points) + t[:3, 3]
    ns = rotate(t[:3, :3], src.normals)
    if len(tgt.points) == 0:
        return p[:0], p[:0], p[:0], np.zeros(len(p), bool)
    dist, idx = tgt.tree.query(p, distance_upper_bound=dmax, workers=-1)
    ok = np.isfinite(dist)
    nt = tgt.normals[idx[ok]]
    dots = np.einsum("ij,ij->i", ns[ok], nt)
    good = (dots if signed else np.abs(dots)) > NORMAL_AGREEMENT
    ok[ok] = good
    # Symmetric objective: the plane normal is the mean of both normals (sign-aligned).
    n = ns[ok] * np.where(dots[good] < 0, -1.0, 1.0)[:, None] + nt[good]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return p[ok], tgt.points[idx[ok]], n, ok


def _icp(
    src: _Prepared,
    tgt: _Prepared,
    init: NDArray[np.float64],
    opts: RegistrationOptions,
    *,
    signed: bool,
    n_levels: int | None = None,
) -> _IcpOut:
    """Coarse-to-fine, degeneracy-aware point-to-plane ICP, steps (I1)-(I5); ``n_levels``
    stops after that many levels (and evaluates there)."""
    t = np.asarray(init, dtype=np.float64).copy()
    last = len(opts.levels) if n_levels is None else max(1, min(n_levels, len(opts.levels)))
    for level, (_, dmax) in enumerate(opts.levels[:last]):
        s_lv, t_lv = src.levels[level], tgt.levels[level]
        if len(s_lv.points) > opts.max_icp_points:  # an evenly spread, deterministic subset
            sub = np.linspace(0, len(s_lv.points) - 1, opts.max_icp_points).astype(np.int64)
            s_lv = _Level(s_lv.points[sub], s_lv.normals[sub], None)
        kernel = dmax / 3.0
        for _ in range(opts.max_iterations):
            p, q, n, _ = _match(s_lv, t_lv, t, dmax, signed)
            if len(p) < 6:
                break
            r = np.einsum("ij,ij->i", p - q, n)  # point-to-plane residuals
            # (I2) Cauchy weights; scale: 3 robust standard deviations of the residuals, at
            # most a third of the correspondence distance, at least MIN_KERNEL_M.
            scale_r = 3.0 * 1.4826 * float(np.median(np.abs(r)))
            k_i = min(kernel, max(scale_r, MIN_KERNEL_M))
            w = 1.0 / (1.0 + (r / k_i) ** 2)
            c = p.mean(axis=0)
            scale = math.sqrt(max(float(np.mean(np.sum((p - c) ** 2, axis=1))), 1e-12))
            jac = np.concatenate([np.cross(p - c, n) / scale, n], axis=1)
            h = (jac * w[:, None]).T @ jac / len(p)
            g = (jac * w[:, None]).T @ r / len(p)
            lam, vec = np.linalg.eigh(h)
            # (I3) solve only in well-constrained directions; the others keep their prior.
            keep = lam > DEGENERATE_RATIO * max(float(lam[-1]), 1e-300)
            x = -(vec[:, keep] @ ((vec[:, keep].T @ g) / lam[keep]))
            omega, trans = x[:3] / scale, x[3:]
            rot = _rotation(omega)
            step = np.eye(4)
            step[:3, :3] = rot
            step[:3, 3] = c + trans - rot @ c  # rotate about the centroid, then translate
            t = step @ t  # (I4)
            if np.linalg.norm(omega) < 1e-7 and np.linalg.norm(trans) < 1e-5:
                break
    # (I5) final matches at the finest level; inliers within inlier_distance_m of the plane.
    dmax = opts.levels[last - 1][1]
    p, q, n, _ok = _match(src.levels[last - 1], tgt.levels[last - 1], t, dmax, signed)
    r = np.einsum("ij,ij->i", p - q, n)
    w = 1.0 / (1.0 + (r / (dmax / 3.0)) ** 2)
    inl = np.abs(r) <= (opts.inlier_distance_m if last == len(opts.levels) else dmax / 3.0)
    n_src = max(len(src.levels[last - 1].points), 1)
    return _IcpOut(
        transform=t,
        fitness=float(inl.sum() / n_src),
        rmse=float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else float("nan"),
        points=p[inl],
        normals=n[inl],
        weights=w[inl],
    )
