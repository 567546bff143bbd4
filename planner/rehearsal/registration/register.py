"""Registration of one pair and of a network of station scans (R1)-(R5)."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from planner.errors import ParameterError
from planner.rehearsal.clouds import PointCloud, apply_transform
from planner.rehearsal.registration.global_init import (
    _Features,
    _global_init,
    _levelled_global_init,
    _levelled_search,
    _station_features,
)
from planner.rehearsal.registration.icp import _icp, _prepare, _Prepared
from planner.rehearsal.registration.options import (
    EDGE_FAILED,
    EDGE_INCONSISTENT,
    EDGE_OK,
    EDGE_WEAK,
    RegistrationOptions,
)
from planner.rehearsal.registration.posegraph import _components, _optimise_component
from planner.rehearsal.registration.results import (
    EdgeResults,
    PairResult,
    RegistrationResult,
    StationResults,
)
from planner.rehearsal.registration.scans import ScanSet
from planner.rehearsal.registration.se3 import (
    _edge_residual,
    _information,
    constraint_matrix,
    horizontal_spread,
    pose_difference,
)


def register_pair(
    source: NDArray[np.float64] | PointCloud,
    target: NDArray[np.float64] | PointCloud,
    *,
    init: NDArray[np.float64] | str = "identity",
    options: RegistrationOptions | None = None,
) -> PairResult:
    """Register one cloud onto another (point-to-plane ICP, optional FPFH + RANSAC start).

    Both clouds are shifted by a common offset (the target's rounded centroid) first, so map
    coordinates (UTM, RD) keep their precision; the result is in the input coordinates.
    Without a scanner position, normals are compared without their sign.

    Parameters
    ----------
    source, target : ndarray (n, 3) or PointCloud
        Metres, any common frame.
    init : ndarray (4, 4), "identity" or "features"
        Starting source -> target transform, or FPFH + RANSAC.
    options : RegistrationOptions, optional

    Returns
    -------
    PairResult
    """
    import open3d as o3d

    t0 = time.perf_counter()
    opts = options or RegistrationOptions()
    s = np.asarray(source.xyz if isinstance(source, PointCloud) else source, dtype=np.float64)
    t = np.asarray(target.xyz if isinstance(target, PointCloud) else target, dtype=np.float64)
    for name, arr in (("source", s), ("target", t)):
        if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) < 10:
            raise ParameterError(f"The {name} cloud needs at least 10 points of shape (n, 3).")
    offset = np.round(t.mean(axis=0))
    shift, unshift = np.eye(4), np.eye(4)
    shift[:3, 3] = -offset
    unshift[:3, 3] = offset
    s_loc, t_loc = s - offset, t - offset
    if isinstance(init, str):
        if init not in ("identity", "features"):
            raise ParameterError(
                f"init must be a 4x4 matrix, 'identity' or 'features', got {init!r}."
            )
        how = init
    else:
        m = np.asarray(init, dtype=np.float64)
        if m.shape != (4, 4) or not np.isfinite(m).all():
            raise ParameterError(f"init must be a finite 4x4 matrix, got shape {m.shape}.")
        how = "given"
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        if how == "identity":
            start = np.eye(4)
        elif how == "features":
            start = _global_init(s_loc, t_loc, opts)
        else:
            start = shift @ m @ unshift
        out = _icp(
            _prepare(s_loc, opts, None), _prepare(t_loc, opts, None), start, opts, signed=False
        )
    w, v, wt, vt = constraint_matrix(out.points, out.normals)
    wh, vh = horizontal_spread(out.normals)
    return PairResult(
        transform=unshift @ out.transform @ shift,
        fitness=out.fitness,
        inlier_rmse_m=out.rmse,
        correspondences=len(out.points),
        eigenvalues=w,
        weak_direction=v[:, 0],
        translation_eigenvalues=wt,
        weak_translation=vt[:, 0],
        horizontal_eigenvalues=wh,
        weak_horizontal=vh,
        init=how,
        seconds=time.perf_counter() - t0,
    )


def _anchor_pose(
    scans: ScanSet, anchor: int, anchor_pose: NDArray[np.float64] | str
) -> NDArray[np.float64]:
    """Where the anchor station is placed in the world (see :func:`register_scans`)."""
    if isinstance(anchor_pose, str):
        if anchor_pose == "initial":
            return scans.initial_poses[anchor] if scans.has_initial[anchor] else np.eye(4)
        if anchor_pose == "true":
            if not scans.has_true[anchor]:
                raise ParameterError(
                    f"anchor_pose='true' needs the true pose of station "
                    f"{int(scans.station_ids[anchor])}, which is unknown (only simulated scans "
                    "have one); use 'initial'."
                )
            return scans.true_poses[anchor]
        raise ParameterError(
            f"anchor_pose must be 'initial', 'true' or a 4x4 matrix, got {anchor_pose!r}."
        )
    p0 = np.asarray(anchor_pose, dtype=np.float64)
    if p0.shape != (4, 4) or not np.isfinite(p0).all():
        raise ParameterError(f"anchor_pose must be a finite 4x4 matrix, got shape {p0.shape}.")
    return p0


def register_scans(
    scans: ScanSet,
    edges: NDArray[np.int64] | Sequence[Sequence[int]],
    *,
    overlap_m: NDArray[np.float64] | Sequence[float] | None = None,
    anchor_id: int | None = None,
    anchor_pose: NDArray[np.float64] | str = "initial",
    options: RegistrationOptions | None = None,
) -> RegistrationResult:
    """Register station scans along overlap edges, then optimise a pose graph.

    Parameters
    ----------
    scans : ScanSet
    edges : array, shape (E, 2)
        Station id pairs (the plan's ``overlap_edges``); ids not in ``scans`` are an error.
    overlap_m : array, shape (E,), optional
        The plan's overlap length per edge (reported only).
    anchor_id : int, optional
        Station held fixed; default the lowest id of the largest component.
    anchor_pose : ndarray (4, 4), "initial" or "true"
        Where the anchor is placed in the world: its initial pose (identity if unknown), its
        true pose (simulation: as if georeferenced by targets, the paper's two extra
        standpoints), or an explicit pose.
    options : RegistrationOptions, optional

    Returns
    -------
    RegistrationResult

    Raises
    ------
    ParameterError
        Unknown station ids, self-loops, or an unusable anchor.
    """
    import open3d as o3d

    t_start = time.perf_counter()
    opts = options or RegistrationOptions()
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    k = len(scans.station_ids)
    pos = {int(sid): i for i, sid in enumerate(scans.station_ids)}
    for a, b in e:
        if int(a) not in pos or int(b) not in pos:
            missing = [int(x) for x in (a, b) if int(x) not in pos]
            raise ParameterError(
                f"Overlap edge ({a}, {b}) names station(s) {missing} that have no scan; the "
                f"scans are {scans.station_ids.tolist()}."
            )
        if a == b:
            raise ParameterError(f"Overlap edge ({a}, {b}) joins a station to itself.")
    ov = (
        np.full(len(e), np.nan)
        if overlap_m is None
        else np.asarray(overlap_m, dtype=np.float64).reshape(-1)
    )
    if ov.shape != (len(e),):
        raise ParameterError("overlap_m needs one value per edge.")
    ia = np.array([pos[int(a)] for a in e[:, 0]], dtype=np.int64)
    ib = np.array([pos[int(b)] for b in e[:, 1]], dtype=np.int64)
    has_init = scans.has_initial
    messages: list[str] = []

    # (R1) Preprocess each station that takes part in an edge (in its own frame: the scanner
    # sits at the origin, so normals are oriented towards it).
    used = np.unique(np.concatenate([ia, ib])) if len(e) else np.zeros(0, np.int64)
    prepared: dict[int, _Prepared] = {}
    features: dict[int, _Features] = {}
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        for i in used:
            prepared[int(i)] = _prepare(scans.clouds[i], opts, np.zeros(3))
        for j in range(len(e)):
            if not (has_init[ia[j]] and has_init[ib[j]]):
                for i in (int(ia[j]), int(ib[j])):
                    if i not in features:
                        features[i] = _station_features(scans.clouds[i], opts)

        # (R2) Pairwise ICP along the edges: b (source) onto a (target).
        ne = len(e)
        tr = np.tile(np.eye(4), (ne, 1, 1))
        start_tr = np.tile(np.eye(4), (ne, 1, 1))
        fitness = np.zeros(ne)
        rmse = np.full(ne, np.nan)
        ncorr = np.zeros(ne, dtype=np.int64)
        eig = np.zeros((ne, 6))
        weak6 = np.zeros((ne, 6))
        eig_t = np.zeros((ne, 3))
        weak_t = np.zeros((ne, 3))
        eig_h = np.zeros((ne, 2))
        weak_h = np.zeros((ne, 3))
        init_kind: list[str] = []
        secs = np.zeros(ne)
        info: list[NDArray[np.float64]] = []
        wsum = np.zeros(ne)
        for j in range(ne):
            t0 = time.perf_counter()
            a, b = int(ia[j]), int(ib[j])
            if has_init[a] and has_init[b]:
                start = np.linalg.solve(scans.initial_poses[a], scans.initial_poses[b])
                init_kind.append("poses")
                out = _icp(prepared[b], prepared[a], start, opts, signed=True)
            else:
                # (G) candidates: FPFH + RANSAC, and the exhaustive levelled search; keep the
                # one whose ICP ends with the highest fitness.
                cands = [("features", _levelled_global_init(features[b], features[a], opts))]
                cands += [("search", t_) for t_ in _levelled_search(prepared[b], prepared[a], opts)]
                scored = [
                    (_icp(prepared[b], prepared[a], c_, opts, signed=True, n_levels=1).fitness, i_)
                    for i_, (_, c_) in enumerate(cands)
                ]
                pick = max(scored)[1]
                init_kind.append(cands[pick][0])
                start = cands[pick][1]
                out = _icp(prepared[b], prepared[a], start, opts, signed=True)
            start_tr[j] = start
            tr[j], fitness[j], rmse[j], ncorr[j] = (
                out.transform,
                out.fitness,
                out.rmse,
                len(out.points),
            )
            w, v, wt, vt = constraint_matrix(out.points, out.normals)
            eig[j], weak6[j], eig_t[j], weak_t[j] = w, v[:, 0], wt, vt[:, 0]
            eig_h[j], weak_h[j] = horizontal_spread(out.normals)
            info.append(_information(out.points, out.normals, out.weights))
            wsum[j] = float(out.weights.sum())
            secs[j] = time.perf_counter() - t0

    # (R3) Edge status; components of the usable edges.
    moved = np.array([pose_difference(start_tr[j], tr[j]) for j in range(ne)]).reshape(-1, 2)
    failed = (
        (fitness < opts.min_fitness)
        | ~(rmse <= opts.max_rmse_m)
        | (ncorr < 6)
        | (moved[:, 0] > opts.max_correction_m)
        | (moved[:, 1] > opts.max_correction_deg)
    )
    weak = ~failed & (eig_t[:, 0] < opts.weak_eigenvalue)
    status = tuple(
        EDGE_FAILED if f else EDGE_WEAK if w_ else EDGE_OK
        for f, w_ in zip(failed, weak, strict=True)
    )
    good = ~failed
    inconsistent = np.zeros(ne, dtype=bool)
    user_anchor = anchor_id
    while True:
        comp, anchor = _components(scans.station_ids, ia[good], ib[good], user_anchor)
        p0 = _anchor_pose(scans, anchor, anchor_pose)
        # (R4) Pose graph per component with at least one edge.
        poses = np.full((k, 4, 4), np.nan)
        graph_res_m = np.full(ne, np.nan)
        for c in range(int(comp.max()) + 1):
            members = np.flatnonzero(comp == c)
            root = anchor if c == 0 else int(members[np.argmin(scans.station_ids[members])])
            root_pose = (
                p0 if c == 0 else (scans.initial_poses[root] if has_init[root] else np.eye(4))
            )
            if len(members) == 1:
                if c == 0:
                    poses[root] = root_pose
                continue
            sel = np.flatnonzero(good & (comp[ia] == c))
            poses_c = _optimise_component(
                members,
                root,
                root_pose,
                ia[sel],
                ib[sel],
                tr[sel],
                fitness[sel],
                [info[j] for j in sel],
            )
            for i, p in poses_c.items():
                poses[i] = p
            for j in sel:
                r = _edge_residual(poses[ia[j]], poses[ib[j]], tr[j])
                graph_res_m[j] = math.sqrt(max(float(r @ info[j] @ r), 0.0) / max(wsum[j], 1e-12))
        # (R4') An edge the rest of the network contradicts converged to a wrong alignment
        # (e.g. rotated by 90 deg between orthogonal walls): drop the worst one and solve again.
        over = good & (graph_res_m > opts.max_graph_residual_m)
        if not over.any():
            break
        worst = int(np.argmax(np.where(over, graph_res_m, -np.inf)))
        good[worst] = False
        inconsistent[worst] = True
    status = tuple(EDGE_INCONSISTENT if inconsistent[j] else status[j] for j in range(ne))
    for j in np.flatnonzero(inconsistent):  # how far the final network contradicts them
        if comp[ia[j]] == comp[ib[j]] and np.isfinite(poses[ia[j]]).all():
            r = _edge_residual(poses[ia[j]], poses[ib[j]], tr[j])
            graph_res_m[j] = math.sqrt(max(float(r @ info[j] @ r), 0.0) / max(wsum[j], 1e-12))
    # (R5) Station results.
    registered = comp == 0
    err_m = np.full(k, np.nan)
    err_deg = np.full(k, np.nan)
    ini_m = np.full(k, np.nan)
    ini_deg = np.full(k, np.nan)
    has_true = scans.has_true
    if has_true[anchor]:
        gauge = scans.true_poses[anchor] @ np.linalg.inv(poses[anchor])
        for i in np.flatnonzero(registered & has_true):
            err_m[i], err_deg[i] = pose_difference(scans.true_poses[i], gauge @ poses[i])
    for i in np.flatnonzero(has_true & has_init):
        ini_m[i], ini_deg[i] = pose_difference(scans.true_poses[i], scans.initial_poses[i])

    # World directions of the weak slides (station a's rotation).
    rot_a = np.where(
        np.isfinite(poses[ia]).all(axis=(1, 2))[:, None, None],
        poses[ia],
        np.where(has_init[ia][:, None, None], scans.initial_poses[ia], np.eye(4)),
    )
    weak_world = np.einsum("eij,ej->ei", rot_a[:, :3, :3], weak_t) if ne else np.zeros((0, 3))

    ids = scans.station_ids
    for j in np.flatnonzero(failed):
        messages.append(
            f"edge {e[j, 0]}-{e[j, 1]} failed to register (fitness {fitness[j]:.3f}, inlier RMSE "
            f"{rmse[j] * 1000:.1f} mm); it was left out of the pose graph."
        )
    for j in np.flatnonzero(inconsistent):
        where = (
            f"by {graph_res_m[j] * 1000:.0f} mm"
            if np.isfinite(graph_res_m[j])
            else "(it would join otherwise separate stations)"
        )
        messages.append(
            f"edge {e[j, 0]}-{e[j, 1]} registered (fitness {fitness[j]:.3f}) but the rest of the "
            f"network contradicts it {where}: ICP converged to a wrong alignment; it was left "
            "out of the pose graph."
        )
    weak_h_world = np.einsum("eij,ej->ei", rot_a[:, :3, :3], weak_h) if ne else np.zeros((0, 3))
    for j in np.flatnonzero(weak & ~inconsistent):
        if eig_h[j, 0] < opts.weak_eigenvalue:
            d = weak_h_world[j]
            what = (
                f"the shared walls all face one way (horizontal spread {eig_h[j, 0]:.4f}): a "
                f"slide along ({d[0]:+.2f}, {d[1]:+.2f}) is barely fixed"
            )
        else:
            d = weak_world[j]
            what = (
                f"a slide along ({d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f}) is barely fixed "
                "(vertical: too little shared ground)"
                if abs(d[2]) > 0.9
                else f"a slide along ({d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f}) is barely fixed"
            )
        messages.append(
            f"edge {e[j, 0]}-{e[j, 1]} is weakly constrained (smallest translation eigenvalue "
            f"{eig_t[j, 0]:.4f}): {what}."
        )
    for c in range(1, int(comp.max()) + 1):
        members = ids[comp == c]
        in_c = comp[ia] == c
        to_main = (in_c & (comp[ib] == 0)) | ((comp[ib] == c) & (comp[ia] == 0))
        why = (
            "its overlap edges to the network failed to register"
            if to_main.any()
            else "the plan has no overlap edge linking it to the network"
        )
        messages.append(
            f"station(s) {members.tolist()} cannot be registered to the network of station "
            f"{int(ids[anchor])}: {why}; not merged into the registered cloud."
        )
    edges_out = EdgeResults(
        a=e[:, 0].copy(),
        b=e[:, 1].copy(),
        overlap_m=ov,
        init=tuple(init_kind),
        fitness=fitness,
        inlier_rmse_m=rmse,
        correspondences=ncorr,
        transform=tr,
        eigenvalues=eig,
        weak_direction=weak6,
        translation_eigenvalues=eig_t,
        weak_translation_world=weak_world,
        horizontal_eigenvalues=eig_h,
        weak_horizontal_world=weak_h_world,
        graph_residual_m=graph_res_m,
        status=status,
        seconds=secs,
    )
    stations_out = StationResults(
        station_id=ids.copy(),
        registered=registered,
        component=comp,
        pose=poses,
        error_m=err_m,
        error_deg=err_deg,
        initial_error_m=ini_m,
        initial_error_deg=ini_deg,
        n_points=np.array([len(c) for c in scans.clouds], dtype=np.int64),
    )
    return RegistrationResult(
        edges=edges_out,
        stations=stations_out,
        anchor_id=int(ids[anchor]),
        origin=scans.origin.copy(),
        crs=scans.crs,
        messages=tuple(messages),
        seconds=time.perf_counter() - t_start,
        options=opts,
    )


def registered_cloud(
    scans: ScanSet, result: RegistrationResult, *, include_unregistered: bool = False
) -> PointCloud:
    """The registered stations' points in the CRS (float64), with a ``station`` field.

    Only the anchor's component is included unless ``include_unregistered`` (then other
    components are placed with their own, unrelated, poses — for inspection only).
    """
    xyz, st = [], []
    for i, sid in enumerate(scans.station_ids):
        if not (result.stations.registered[i] or include_unregistered):
            continue
        pose = result.stations.pose[i]
        if not np.isfinite(pose).all():
            continue
        xyz.append(apply_transform(pose, scans.clouds[i]) + scans.origin)
        st.append(np.full(len(scans.clouds[i]), sid, dtype=np.int32))
    if not xyz:
        return PointCloud(np.zeros((0, 3)), {"station": np.zeros(0, np.int32)}, crs=scans.crs)
    return PointCloud(np.concatenate(xyz), {"station": np.concatenate(st)}, crs=scans.crs)


def write_report(path: str | Path, result: RegistrationResult) -> Path:
    """Write :meth:`RegistrationResult.to_json` to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result.to_json(), indent=1) + "\n", encoding="utf-8")
    return path
