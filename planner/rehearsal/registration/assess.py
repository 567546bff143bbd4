"""(R6) Per-station status: is each station's pose one the user can trust?

A station is, in this order of precedence:

``not registered``
    Not in the anchor's component of the working edges (no pose in the registered cloud).
``weakly constrained``
    Its pose is barely fixed by the network in some direction (a), or (a') every path of
    working edges from it to the anchor crosses an edge rated ``weak`` (whatever else is known).
``inconsistent``
    Well conditioned, but the evidence contradicts its pose: (b) a loop of edges through it
    disagreed and no verified loop remains, (c) its points lie off the model, or (d) in
    simulation it is off its true pose by more than ``max_error_m`` / ``max_error_deg``.
``registered``
    None of the above.

(a) Network conditioning. Every working edge ``e = (a, b)`` in the anchor's component adds its
information ``Lambda_e = I_e / s_e^2`` (``I_e`` the Cauchy-weighted point-to-plane normal matrix
of its inlier matches about a's origin, (rotation, translation); ``s_e`` its inlier RMSE, at
least 1 mm: the residual noise) to the pose-graph Hessian

``H = sum_e J_e^T Lambda_e J_e,   J_e = [-I (at a) ... Ad(T_ab) (at b)]``                  (1)

(right perturbations ``P_i exp(delta_i)``, ``Ad(R, t) = [[R, 0], [[t]x R, R]]``) with the
anchor held. A station's predicted pose covariance is its 6x6 block ``C_i`` of ``H^-1``:

``sigma_t = sqrt(lambda_max(C_i,tt))``, ``sigma_r = sqrt(lambda_max(C_i,rr))``             (2)

(metres, radians; the eigenvectors are the weakest slide and rotation axis, given in the
world frame). The station is ``weakly constrained`` when ``k sigma_t > max_error_m``, or
``k rho_i sigma_r > max_error_m`` (``rho_i`` the station's RMS range: what the rotation does
to its points), or ``k sigma_r > max_error_deg`` (``k = sigma_factor``, default 3). A chain
adds up its links' uncertainties, and a station held only through one shared flat facade gets
the facade's free slide: on the campus plan of ``tests/test_registration.py`` the predicted
sigmas (0.04-0.5 mm) match the true errors (0.1-0.6 mm); a station behind a one-facade bridge
is predicted 23 mm (and was 1.3 m off).

(a') The covariance (2) is a noise model: it assumes ICP found the right minimum. Along a slide
that an edge barely fixes, ICP can stop in a wrong one, and at the wrong pose the edge's own
information may look strong (measured: a weak bridge on the campus plan slid 0.67 m with a
predicted sigma of 0.6 mm). So a station is also ``weakly constrained`` when it is cut off from
the anchor by deleting the edges rated ``weak`` (R3) -- it has no chain of well-constrained
edges to the anchor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.rehearsal.registration.edges import EdgeFit
from planner.rehearsal.registration.network import Network
from planner.rehearsal.registration.options import (
    STATION_INCONSISTENT,
    STATION_NOT_REGISTERED,
    STATION_REGISTERED,
    STATION_WEAK,
    RegistrationOptions,
)
from planner.rehearsal.registration.scans import ScanSet
from planner.rehearsal.registration.se3 import pose_difference


@dataclass(frozen=True, slots=True, eq=False)
class Conditioning:
    """(a) per station (k), aligned with the scan set; 0 for the anchor, NaN off the network.

    Attributes
    ----------
    sigma_translation_m : ndarray, shape (k,)
        Eq. (2), metres (0 for the anchor).
    weak_translation_world : ndarray, shape (k, 3)
    sigma_rotation_deg : ndarray, shape (k,)
        Eq. (2), degrees.
    weak_rotation_axis_world : ndarray, shape (k, 3)
    range_m : ndarray, shape (k,)
        RMS range of the station's points, metres.
    """

    sigma_translation_m: NDArray[np.float64]
    weak_translation_world: NDArray[np.float64]
    sigma_rotation_deg: NDArray[np.float64]
    weak_rotation_axis_world: NDArray[np.float64]
    range_m: NDArray[np.float64]


def adjoint(t: NDArray[np.float64]) -> NDArray[np.float64]:
    """6x6 adjoint of a rigid transform, (rotation, translation) order."""
    r, p = t[:3, :3], t[:3, 3]
    px = np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])
    out = np.zeros((6, 6))
    out[:3, :3] = r
    out[3:, 3:] = r
    out[3:, :3] = px @ r
    return out


def scan_radius(xyz: NDArray[np.float64]) -> float:
    """RMS distance of a station's points from its scanner (station frame), metres."""
    if len(xyz) == 0:
        return 1.0
    sub = xyz[:: max(1, len(xyz) // 20_000)]
    return math.sqrt(max(float(np.mean(np.einsum("ij,ij->i", sub, sub))), 1e-12))


def network_conditioning(
    scans: ScanSet,
    ia: NDArray[np.int64],
    ib: NDArray[np.int64],
    fits: list[EdgeFit],
    net: Network,
) -> Conditioning:
    """(a) Predicted pose uncertainty of every station of the anchor's component, (1)-(2)."""
    k = len(scans.station_ids)
    sig_t, sig_r = np.full(k, np.nan), np.full(k, np.nan)
    dir_t, axis_r = np.full((k, 3), np.nan), np.full((k, 3), np.nan)
    rho = np.array([scan_radius(c) for c in scans.clouds])
    sig_t[net.anchor] = sig_r[net.anchor] = 0.0
    free = [i for i in np.flatnonzero(net.component == 0) if i != net.anchor]
    if not free:
        return Conditioning(sig_t, dir_t, sig_r, axis_r, rho)
    col = {int(i): 6 * n for n, i in enumerate(free)}
    h = np.zeros((6 * len(free), 6 * len(free)))
    for j in np.flatnonzero(net.in_graph & (net.component[ia] == 0)):
        a, b, fit = int(ia[j]), int(ib[j]), fits[j]
        lam = fit.information / max(fit.rmse_m, 1e-3) ** 2
        rel = np.linalg.solve(net.poses[a], net.poses[b])
        blocks = [(col[i], jac) for i, jac in ((a, -np.eye(6)), (b, adjoint(rel))) if i in col]
        for ci, ji in blocks:  # (1)
            for cj, jj in blocks:
                h[ci : ci + 6, cj : cj + 6] += ji.T @ lam @ jj
    h += 1e-9 * np.eye(len(h))  # a direction nothing fixes: huge (not infinite) variance
    cov = np.asarray(np.linalg.inv(h), dtype=np.float64)
    for i in free:
        k = col[int(i)]
        c = cov[k : k + 6, k : k + 6]
        rot = net.poses[i][:3, :3]
        wt, vt = np.linalg.eigh(c[3:, 3:])
        wr, vr = np.linalg.eigh(c[:3, :3])
        sig_t[i], dir_t[i] = math.sqrt(max(wt[-1], 0.0)), rot @ vt[:, -1]  # (2)
        sig_r[i], axis_r[i] = math.degrees(math.sqrt(max(wr[-1], 0.0))), rot @ vr[:, -1]
    return Conditioning(sig_t, dir_t, sig_r, axis_r, rho)


def weakly_held(
    k: int,
    ia: NDArray[np.int64],
    ib: NDArray[np.int64],
    in_graph: NDArray[np.bool_],
    weak_edge: NDArray[np.bool_],
    component: NDArray[np.int64],
    anchor: int,
) -> NDArray[np.bool_]:
    """(a') Stations of the anchor's component (``component == 0``) that the working edges not
    rated weak do not join to ``anchor``."""
    labels = _components(k, ia, ib, np.flatnonzero(in_graph & ~weak_edge))[1]
    return np.asarray((component == 0) & (labels != labels[anchor]), dtype=bool)


def _components(
    k: int, ia: NDArray[np.int64], ib: NDArray[np.int64], keep: NDArray[np.int64]
) -> tuple[int, NDArray[np.int32]]:
    """Connected components of the ``k`` stations joined by the edges ``keep``: their number
    and each station's label."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    adj = coo_matrix((np.ones(len(keep)), (ia[keep], ib[keep])), shape=(k, k))
    n, labels = connected_components(adj, directed=False)
    return int(n), labels


def cycle_checked(
    k: int, ia: NDArray[np.int64], ib: NDArray[np.int64], in_graph: NDArray[np.bool_]
) -> NDArray[np.bool_]:
    """(b) Stations on a loop of working edges: some edge of theirs is not a bridge."""
    sel = np.flatnonzero(in_graph)
    base = _components(k, ia, ib, sel)[0]
    out = np.zeros(k, dtype=bool)
    for j in sel:
        if _components(k, ia, ib, sel[sel != j])[0] == base:  # not a bridge: on a cycle
            out[ia[j]] = out[ib[j]] = True
    return out


def true_errors(
    scans: ScanSet, net: Network
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(d) Error against the true pose after holding the anchor at its true pose, and the
    initial pose's error (metres, degrees; NaN when unknown)."""
    k = len(scans.station_ids)
    err_m, err_deg, ini_m, ini_deg = (np.full(k, np.nan) for _ in range(4))
    has_true = scans.has_true
    if has_true[net.anchor]:
        gauge = scans.true_poses[net.anchor] @ np.linalg.inv(net.poses[net.anchor])
        for i in np.flatnonzero((net.component == 0) & has_true):
            err_m[i], err_deg[i] = pose_difference(scans.true_poses[i], gauge @ net.poses[i])
    for i in np.flatnonzero(has_true & scans.has_initial):
        ini_m[i], ini_deg[i] = pose_difference(scans.true_poses[i], scans.initial_poses[i])
    return err_m, err_deg, ini_m, ini_deg


def station_status(
    *,
    registered: NDArray[np.bool_],
    cond: Conditioning,
    loop_conflict: NDArray[np.bool_],
    weak_link: NDArray[np.bool_] | None = None,
    model_p95_m: NDArray[np.float64],
    error_m: NDArray[np.float64],
    error_deg: NDArray[np.float64],
    opts: RegistrationOptions,
) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Status and a one-line reason per station (module docstring's precedence)."""
    status, reasons = [], []
    held = np.zeros(len(registered), bool) if weak_link is None else weak_link
    for i in range(len(registered)):
        why: list[str] = []
        k_, st, sr = opts.sigma_factor, cond.sigma_translation_m[i], cond.sigma_rotation_deg[i]
        weak_t = k_ * st > opts.max_error_m
        at_range = k_ * cond.range_m[i] * np.radians(sr)
        weak_r = at_range > opts.max_error_m or k_ * sr > opts.max_error_deg
        weak = bool(registered[i] and (weak_t or weak_r or held[i]))
        if weak and weak_t:
            d = cond.weak_translation_world[i]
            why.append(
                f"slide along ({d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f}) barely fixed "
                f"(sigma {st * 1000:.1f} mm)"
            )
        if weak and weak_r:
            d = cond.weak_rotation_axis_world[i]
            why.append(
                f"rotation about ({d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f}) barely fixed (sigma "
                f"{sr:.4f} deg, {at_range / k_ * 1000:.1f} mm at its range)"
            )
        if registered[i] and held[i]:
            why.append("every path to the anchor crosses an edge rated weak (a')")
        if loop_conflict[i]:
            why.append("a loop through it disagreed and no consistent loop remains")
        if model_p95_m[i] > opts.model_tolerance_m:
            why.append(f"p95 distance to the model {model_p95_m[i] * 1000:.0f} mm")
        if error_m[i] > opts.max_error_m or error_deg[i] > opts.max_error_deg:
            why.append(f"off its true pose by {error_m[i] * 1000:.1f} mm / {error_deg[i]:.3f} deg")
        if not registered[i]:
            status.append(STATION_NOT_REGISTERED)
            why = ["no working overlap edge links it to the anchor's network"]
        elif weak:
            status.append(STATION_WEAK)
        elif why:
            status.append(STATION_INCONSISTENT)
        else:
            status.append(STATION_REGISTERED)
        reasons.append("; ".join(why))
    return tuple(status), tuple(reasons)


def model_distances(
    scans: ScanSet,
    poses: NDArray[np.float64],
    registered: NDArray[np.bool_],
    model: object,
    opts: RegistrationOptions,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(c) Median and 95th percentile of each registered station's point distances to the
    model (a :class:`~planner.rehearsal.mesh3d.SceneMesh` or a reference
    :class:`~planner.rehearsal.clouds.PointCloud` in the scans' CRS), metres; NaN without.

    Distances are capped at 10 m (a point farther than that from the model counts as 10 m).
    """
    from planner.rehearsal.clouds import PointCloud, apply_transform
    from planner.rehearsal.compare import cloud_to_cloud, cloud_to_mesh
    from planner.rehearsal.mesh3d import SceneMesh

    k = len(scans.station_ids)
    p50, p95 = np.full(k, np.nan), np.full(k, np.nan)
    if model is None:
        return p50, p95
    if not isinstance(model, (SceneMesh, PointCloud)):
        from planner.errors import ParameterError

        raise ParameterError(
            f"model must be a SceneMesh or a PointCloud in the scans' CRS, got {type(model)}."
        )
    for i in np.flatnonzero(registered):
        pts = scans.clouds[i]
        if len(pts) == 0 or not np.isfinite(poses[i]).all():
            continue
        sub = pts[np.linspace(0, len(pts) - 1, min(len(pts), opts.model_points)).astype(np.int64)]
        world = apply_transform(poses[i], sub) + scans.origin
        if isinstance(model, SceneMesh):
            d = cloud_to_mesh(world, model, max_distance_m=10.0)[0]
        else:
            d = cloud_to_cloud(world, model.xyz, max_distance_m=10.0)
        d = np.minimum(d, 10.0)
        p50[i], p95[i] = np.percentile(d, [50, 95])
    return p50, p95
