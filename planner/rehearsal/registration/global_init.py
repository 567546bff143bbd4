"""(G) Global initialisation without poses: FPFH + RANSAC and the levelled search."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.rehearsal.clouds import apply_transform
from planner.rehearsal.registration.icp import _Level, _Prepared
from planner.rehearsal.registration.options import RegistrationOptions


def _fpfh(
    xyz: NDArray[np.float64],
    voxel: float,
    viewpoint: NDArray[np.float64] | None,
    *,
    max_abs_nz: float | None = None,
) -> tuple[Any, Any]:
    """Down-sampled open3d cloud with normals and its FPFH features (radius 6 voxels);
    with ``max_abs_nz``, points on near-horizontal surfaces are dropped first."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.ascontiguousarray(xyz, dtype=np.float64))
    down = pc.voxel_down_sample(voxel)
    down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * voxel, max_nn=30))
    if viewpoint is not None:
        down.orient_normals_towards_camera_location(viewpoint)
    if max_abs_nz is not None:
        keep = np.flatnonzero(np.abs(np.asarray(down.normals)[:, 2]) < max_abs_nz)
        down = down.select_by_index(keep.tolist())
    feat = o3d.pipelines.registration.compute_fpfh_feature(
        down, o3d.geometry.KDTreeSearchParamHybrid(radius=6.0 * voxel, max_nn=100)
    )
    return down, feat


def _global_init(
    source: NDArray[np.float64], target: NDArray[np.float64], opts: RegistrationOptions
) -> NDArray[np.float64]:
    """(G) FPFH features + RANSAC (open3d, 6 degrees of freedom): source -> target."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    v = opts.global_voxel_m
    o3d.utility.random.seed(int(opts.seed))
    src, fs = _fpfh(source, v, None)
    tgt, ft = _fpfh(target, v, None)
    result = reg.registration_ransac_based_on_feature_matching(
        src,
        tgt,
        fs,
        ft,
        True,
        1.5 * v,
        reg.TransformationEstimationPointToPoint(False),
        3,
        [
            reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
            reg.CorrespondenceCheckerBasedOnDistance(1.5 * v),
        ],
        reg.RANSACConvergenceCriteria(opts.ransac_iterations, 0.999),
    )
    return np.asarray(result.transformation)


@dataclass(frozen=True, slots=True, eq=False)
class _Features:
    points: NDArray[np.float64]  # (n, 3) keypoints (not on the ground), station frame
    features: NDArray[np.float64]  # (n, 33) FPFH
    tree: Any  # cKDTree of features


def _station_features(xyz: NDArray[np.float64], opts: RegistrationOptions) -> _Features:
    """FPFH keypoints of a levelled station scan: points off near-horizontal surfaces (the
    ground's features all look alike)."""
    from scipy.spatial import cKDTree

    down, feat = _fpfh(xyz, opts.global_voxel_m, np.zeros(3), max_abs_nz=0.7)
    f = np.asarray(feat.data).T
    return _Features(np.asarray(down.points), f, cKDTree(f))


def _occupancy(
    xy: NDArray[np.float64], origin: NDArray[np.float64], shape: tuple[int, int], cell: float
) -> NDArray[np.float64]:
    """Counts of points per cell of a 2D grid (cells outside the grid are dropped)."""
    ij = np.floor((xy - origin) / cell).astype(np.int64)
    ok = (ij[:, 0] >= 0) & (ij[:, 0] < shape[0]) & (ij[:, 1] >= 0) & (ij[:, 1] < shape[1])
    img = np.zeros(shape)
    np.add.at(img, (ij[ok, 0], ij[ok, 1]), 1.0)
    return img


def _levelled_search(
    src: _Prepared, tgt: _Prepared, opts: RegistrationOptions, n_best: int = 3
) -> list[NDArray[np.float64]]:
    """(G) Exhaustive search over heading and horizontal shift of two levelled scans.

    The wall points (normal within 60 deg of horizontal) of the coarsest level are projected
    to occupancy images. Stage 1: for every heading on a ``search_step_deg`` grid, the rotated
    source image (cells of ``2 * search_cell_m``) is cross-correlated with the blurred target
    image by FFT; the peak gives the shift and its height the score. Stage 2: around the best
    headings (at least ``3 * search_step_deg`` apart) the same at ``search_cell_m`` cells and
    a third of the step. The vertical offset comes from the ground (median height of the
    near-horizontal points). Returns up to ``n_best`` hypotheses, best first.
    """
    from scipy.ndimage import gaussian_filter

    s_lv, t_lv = src.levels[0], tgt.levels[0]
    s_wall = s_lv.points[np.abs(s_lv.normals[:, 2]) < 0.5, :2]
    t_wall = t_lv.points[np.abs(t_lv.normals[:, 2]) < 0.5, :2]
    if len(s_wall) < 10 or len(t_wall) < 10:
        return []

    def ground_z(lv: _Level) -> float:
        g = lv.points[np.abs(lv.normals[:, 2]) > 0.9, 2]
        return float(np.median(g)) if len(g) else 0.0

    tz = ground_z(t_lv) - ground_z(s_lv)
    radius = float(np.max(np.linalg.norm(s_wall, axis=1)))

    def sweep(
        cell: float, yaws: NDArray[np.float64]
    ) -> list[tuple[float, float, NDArray[np.float64]]]:
        t_min = t_wall.min(axis=0) - radius
        t_hi = np.ceil((t_wall.max(axis=0) + radius - t_min) / cell) + 1
        t_shape = (int(t_hi[0]), int(t_hi[1]))
        s_n = int(np.ceil(2 * radius / cell)) + 1
        pad = (t_shape[0] + s_n, t_shape[1] + s_n)  # linear (not circular) correlation
        target = gaussian_filter(np.minimum(_occupancy(t_wall, t_min, t_shape, cell), 1.0), 1.0)
        f_target = np.fft.rfft2(target, s=pad)
        s_origin = np.array([-radius, -radius])
        out = []
        for yaw in yaws:
            c, s_ = math.cos(yaw), math.sin(yaw)
            rxy = np.stack(
                [c * s_wall[:, 0] - s_ * s_wall[:, 1], s_ * s_wall[:, 0] + c * s_wall[:, 1]], 1
            )
            img = np.minimum(_occupancy(rxy, s_origin, (s_n, s_n), cell), 1.0)
            corr = np.fft.irfft2(f_target * np.conj(np.fft.rfft2(img, s=pad)), s=pad)
            di, dj = np.unravel_index(int(np.argmax(corr)), corr.shape)
            di = di - pad[0] if di > t_shape[0] else di  # negative shifts wrap around
            dj = dj - pad[1] if dj > t_shape[1] else dj
            out.append(
                (float(corr[di, dj]), float(yaw), t_min - s_origin + np.array([di, dj]) * cell)
            )
        return out

    step = math.radians(opts.search_step_deg)
    coarse = sweep(2.0 * opts.search_cell_m, np.arange(0.0, 2 * math.pi, step))
    coarse.sort(key=lambda r: -r[0])
    chosen: list[tuple[float, float, NDArray[np.float64]]] = []
    for r in coarse:
        if all(abs((r[1] - c[1] + math.pi) % (2 * math.pi) - math.pi) >= 3 * step for c in chosen):
            chosen.append(r)
        if len(chosen) == n_best:
            break
    refined = []
    for _, yaw0, _ in chosen:
        fine = sweep(opts.search_cell_m, yaw0 + np.linspace(-step, step, 7))
        refined.append(max(fine, key=lambda r: r[0]))
    refined.sort(key=lambda r: -r[0])
    hyps = []
    for _, yaw, shift in refined:
        t = np.eye(4)
        c, s_ = math.cos(yaw), math.sin(yaw)
        t[:3, :3] = [[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]]
        t[:3, 3] = [shift[0], shift[1], tz]
        hyps.append(t)
    return hyps


def _fit_levelled(p: NDArray[np.float64], q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Least-squares rotation about z plus translation with ``q ~ R p + t`` (4 dof)."""
    pc, qc = p.mean(axis=0), q.mean(axis=0)
    a, b = p[:, :2] - pc[:2], q[:, :2] - qc[:2]
    yaw = math.atan2(
        float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])),
        float(np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])),
    )
    c, s = math.cos(yaw), math.sin(yaw)
    out = np.eye(4)
    out[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    out[:3, 3] = qc - out[:3, :3] @ pc
    return out


def _levelled_global_init(
    src: _Features, tgt: _Features, opts: RegistrationOptions
) -> NDArray[np.float64]:
    """(G) For levelled scans: FPFH matches + 2-point RANSAC over (x, y, z, heading).

    Mutual nearest neighbours in feature space give correspondences; each hypothesis comes from
    two of them (heading from the horizontal directions, translation from the first, rejected
    when the two distances disagree by more than two voxels); the one with the most
    correspondences within two voxels wins and is refined by least squares on its inliers.
    """
    if len(src.points) < 3 or len(tgt.points) < 3:
        return np.eye(4)
    _, j = tgt.tree.query(src.features, workers=-1)
    _, i_back = src.tree.query(tgt.features, workers=-1)
    mutual = i_back[j] == np.arange(len(j))
    p, q = src.points[mutual], tgt.points[j[mutual]]
    m = len(p)
    if m < 3:
        return np.eye(4)
    tol = 2.0 * opts.global_voxel_m
    rng = np.random.default_rng(opts.seed)
    n_hyp = min(opts.ransac_iterations, 20_000)
    ia, ib = rng.integers(0, m, n_hyp), rng.integers(0, m, n_hyp)
    dp, dq = p[ib] - p[ia], q[ib] - q[ia]
    lp, lq = np.linalg.norm(dp, axis=1), np.linalg.norm(dq, axis=1)
    valid = (np.hypot(dp[:, 0], dp[:, 1]) > 4 * tol) & (np.abs(lp - lq) < tol)
    valid &= np.abs(dp[:, 2] - dq[:, 2]) < tol
    ia, ib, dp, dq = ia[valid], ib[valid], dp[valid], dq[valid]
    if len(ia) == 0:
        return np.eye(4)
    yaw = np.arctan2(dq[:, 1], dq[:, 0]) - np.arctan2(dp[:, 1], dp[:, 0])
    c, s = np.cos(yaw), np.sin(yaw)
    tx = q[ia, 0] - (c * p[ia, 0] - s * p[ia, 1])
    ty = q[ia, 1] - (s * p[ia, 0] + c * p[ia, 1])
    tz = q[ia, 2] - p[ia, 2]
    best, best_count = 0, -1
    for c0 in range(0, len(ia), 500):  # score in chunks: (chunk, m) distance tables
        sl = slice(c0, c0 + 500)
        x = c[sl, None] * p[None, :, 0] - s[sl, None] * p[None, :, 1] + tx[sl, None]
        y = s[sl, None] * p[None, :, 0] + c[sl, None] * p[None, :, 1] + ty[sl, None]
        z = p[None, :, 2] + tz[sl, None]
        d2 = (x - q[None, :, 0]) ** 2 + (y - q[None, :, 1]) ** 2 + (z - q[None, :, 2]) ** 2
        counts = np.sum(d2 < tol * tol, axis=1)
        k = int(np.argmax(counts))
        if counts[k] > best_count:
            best, best_count = c0 + k, int(counts[k])
    t = np.eye(4)
    t[:3, :3] = [[c[best], -s[best], 0.0], [s[best], c[best], 0.0], [0.0, 0.0, 1.0]]
    t[:3, 3] = [tx[best], ty[best], tz[best]]
    for _ in range(2):  # refine on the inliers
        inl = np.linalg.norm(apply_transform(t, p) - q, axis=1) < tol
        if inl.sum() < 3:
            break
        t = _fit_levelled(p[inl], q[inl])
    return t
