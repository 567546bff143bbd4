"""Rigid-motion helpers and the constraint (normal-matrix) analysis of matched points."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray


def pose_difference(a: NDArray[np.float64], b: NDArray[np.float64]) -> tuple[float, float]:
    """Translation (metres) and rotation angle (degrees) of ``inv(a) @ b``."""
    d = np.linalg.solve(a, b)
    ang = math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(d[:3, :3])) - 1.0) / 2.0))))
    return float(np.linalg.norm(d[:3, 3])), ang


def constraint_matrix(
    points: NDArray[np.float64], normals: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Eigen-analysis of the normalised point-to-plane normal matrix (module docstring).

    Parameters
    ----------
    points : ndarray, shape (n, 3)
        Matched points in the target frame, metres.
    normals : ndarray, shape (n, 3)
        Unit normals of their target correspondences.

    Returns
    -------
    eigenvalues : ndarray, shape (6,)
        Ascending, of ``H = mean J^T J`` with ``J = [(p - c) x n / L, n]``.
    eigenvectors : ndarray, shape (6, 6)
        Columns match ``eigenvalues``.
    translation_eigenvalues : ndarray, shape (3,)
        Ascending, of ``mean n n^T``.
    translation_eigenvectors : ndarray, shape (3, 3)
    """
    p = np.asarray(points, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    if len(p) == 0:
        return np.zeros(6), np.eye(6), np.zeros(3), np.eye(3)
    q = p - p.mean(axis=0)
    scale = math.sqrt(max(float(np.mean(np.einsum("ij,ij->i", q, q))), 1e-12))
    jac = np.concatenate([np.cross(q, n) / scale, n], axis=1)
    h = jac.T @ jac / len(p)
    w, v = np.linalg.eigh(h)
    wt, vt = np.linalg.eigh(n.T @ n / len(p))
    return np.clip(w, 0.0, None), v, np.clip(wt, 0.0, None), vt


def horizontal_spread(
    normals: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Spread of horizontal normal directions: eigen-analysis of the (x, y) block of
    ``mean n n^T`` (z is up).

    Returns
    -------
    eigenvalues : ndarray, shape (2,)
        Ascending; the smaller is 0 when every shared wall faces the same way.
    weak : ndarray, shape (3,)
        Unit horizontal direction (z = 0) of the smaller one: the slide the walls do not fix.
    """
    n = np.asarray(normals, dtype=np.float64)
    if len(n) == 0:
        return np.zeros(2), np.array([1.0, 0.0, 0.0])
    w, v = np.linalg.eigh(n[:, :2].T @ n[:, :2] / len(n))
    return np.clip(w, 0.0, None), np.array([v[0, 0], v[1, 0], 0.0])


def _information(
    points: NDArray[np.float64], normals: NDArray[np.float64], weights: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Point-to-plane information matrix, open3d's (rotation, translation) order, target frame.

    ``sum_i w_i J_i^T J_i`` with ``J_i = [p_i x n_i, n_i]`` (uncentred: open3d linearises a
    pose about the target frame's origin), for residuals in metres.
    """
    jac = np.concatenate([np.cross(points, normals), normals], axis=1)
    return (jac * weights[:, None]).T @ jac


def _rotation(w: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrix of a rotation vector (Rodrigues), radians."""
    theta = float(np.linalg.norm(w))
    if theta < 1e-15:
        return np.eye(3)
    k = w / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * kx + (1.0 - math.cos(theta)) * (kx @ kx)


def _exp(xi: NDArray[np.float64]) -> NDArray[np.float64]:
    """4x4 transform of a 6-vector (rotation vector, translation)."""
    out = np.eye(4)
    out[:3, :3] = _rotation(xi[:3])
    out[:3, 3] = xi[3:]
    return out


def _log(t: NDArray[np.float64]) -> NDArray[np.float64]:
    """6-vector (rotation vector, translation) of a 4x4 rigid transform."""
    from scipy.spatial.transform import Rotation

    return np.concatenate([Rotation.from_matrix(t[:3, :3]).as_rotvec(), t[:3, 3]])


def _edge_residual(
    pa: NDArray[np.float64], pb: NDArray[np.float64], tab: NDArray[np.float64]
) -> NDArray[np.float64]:
    """log(inv(P_a) P_b inv(T_ab)): the small motion, in a's frame, from measured to estimated."""
    return _log(np.linalg.solve(pa, pb) @ np.linalg.inv(tab))


def rotation_constraint(
    points: NDArray[np.float64], normals: NDArray[np.float64], radius_m: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """How well matched planes fix the **rotation** once the translation is free.

    With ``H`` the normalised normal matrix of :func:`constraint_matrix` (rotation coordinates
    ``L * omega``, metres at the RMS lever arm ``L`` of the matches about their centroid), the
    rotation information with the translation eliminated is the Schur complement

    ``S = H_rr - H_rt H_tt^+ H_tr``                                                    (1)

    (``^+``: pseudo-inverse, so a free slide does not fake a rotation constraint). A rotation
    ``omega`` moves a point at distance ``R`` by ``R |omega|``; measured as the equivalent
    share of points that would fix a *translation* of that size,

    ``lambda_rot = eig(S) (L / R)^2``                                                  (2)

    which is comparable with the translation eigenvalues (both in [0, 1]). ``R`` is the scan's
    RMS range (``radius_m``): a yaw error of 2 deg moves points at 30 m by 1.05 m.

    Parameters
    ----------
    points : ndarray, shape (n, 3)
        Matched points, metres.
    normals : ndarray, shape (n, 3)
        Their unit plane normals.
    radius_m : float
        Lever arm at which a rotation error matters (the source scan's RMS range), metres.

    Returns
    -------
    eigenvalues : ndarray, shape (3,)
        Ascending ``lambda_rot`` (2).
    weak_axis : ndarray, shape (3,)
        Unit rotation axis of the smallest one (same frame as ``points``).
    """
    p = np.asarray(points, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    if len(p) == 0:
        return np.zeros(3), np.array([0.0, 0.0, 1.0])
    q = p - p.mean(axis=0)
    scale = math.sqrt(max(float(np.mean(np.einsum("ij,ij->i", q, q))), 1e-12))
    jac = np.concatenate([np.cross(q, n) / scale, n], axis=1)
    h = jac.T @ jac / len(p)
    schur = h[:3, :3] - h[:3, 3:] @ np.linalg.pinv(h[3:, 3:], rcond=1e-9) @ h[3:, :3]  # (1)
    w, v = np.linalg.eigh(0.5 * (schur + schur.T))
    factor = (scale / max(float(radius_m), 1e-9)) ** 2  # (2)
    return np.clip(w, 0.0, None) * factor, v[:, 0]
