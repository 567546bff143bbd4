"""Registration of one pair and of a network of station scans (R1)-(R5)."""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from planner.errors import ParameterError
from planner.rehearsal.clouds import PointCloud, apply_transform
from planner.rehearsal.mesh3d import SceneMesh
from planner.rehearsal.registration.assess import (
    cycle_checked,
    model_distances,
    network_conditioning,
    station_status,
    true_errors,
    weakly_held,
)
from planner.rehearsal.registration.edges import EdgeFit, barely_fixed, fit_edges
from planner.rehearsal.registration.global_init import _global_init
from planner.rehearsal.registration.icp import _icp, _prepare
from planner.rehearsal.registration.network import Network, solve_network
from planner.rehearsal.registration.options import (
    EDGE_FAILED,
    EDGE_INCONSISTENT,
    EDGE_OK,
    EDGE_WEAK,
    RegistrationOptions,
)
from planner.rehearsal.registration.report import edge_messages, station_messages
from planner.rehearsal.registration.results import (
    EdgeResults,
    PairResult,
    RegistrationResult,
    StationResults,
)
from planner.rehearsal.registration.scans import ScanSet
from planner.rehearsal.registration.se3 import (
    constraint_matrix,
    horizontal_spread,
    rotation_constraint,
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
    centred = s_loc - s_loc.mean(axis=0)
    radius = float(np.sqrt(np.mean(np.einsum("ij,ij->i", centred, centred))))
    wr, _ = rotation_constraint(out.points, out.normals, radius)
    failed = out.fitness < opts.min_fitness or not out.rmse <= opts.max_rmse_m
    weak = barely_fixed(wt, wr, opts)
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
        rotation_eigenvalues=wr,
        status=EDGE_FAILED if failed or len(out.points) < 6 else EDGE_WEAK if weak else EDGE_OK,
        init=how,
        seconds=time.perf_counter() - t0,
    )


def _edge_indices(
    scans: ScanSet,
    edges: NDArray[np.int64] | Sequence[Sequence[int]],
    overlap_m: NDArray[np.float64] | Sequence[float] | None,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Validated edges (E, 2) of station ids, their station indices and overlap lengths."""
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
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
    return e, ia, ib, ov


def _edge_results(
    scans: ScanSet,
    e: NDArray[np.int64],
    ia: NDArray[np.int64],
    ov: NDArray[np.float64],
    fits: list[EdgeFit],
    net: Network,
    opts: RegistrationOptions,
) -> EdgeResults:
    """(R5) The columnar per-edge results; weak directions turned into the world frame."""
    ne = len(fits)
    rot_a = np.array(
        [
            net.poses[a][:3, :3]
            if np.isfinite(net.poses[a]).all()
            else (scans.initial_poses[a][:3, :3] if scans.has_initial[a] else np.eye(3))
            for a in ia
        ],
        dtype=np.float64,
    ).reshape(ne, 3, 3)

    def col(name: str, shape: tuple[int, ...]) -> NDArray[np.float64]:
        return np.array([getattr(f, name) for f in fits], dtype=np.float64).reshape(ne, *shape)

    def world(name: str) -> NDArray[np.float64]:
        return np.einsum("eij,ej->ei", rot_a, col(name, (3,)))

    status = tuple(
        EDGE_INCONSISTENT if net.inconsistent[j] else fits[j].status(opts) for j in range(ne)
    )
    return EdgeResults(
        a=e[:, 0].copy(),
        b=e[:, 1].copy(),
        overlap_m=ov,
        init=tuple(f.init for f in fits),
        fitness=col("fitness", ()),
        inlier_rmse_m=col("rmse_m", ()),
        correspondences=np.array([f.n_matches for f in fits], dtype=np.int64),
        transform=col("transform", (4, 4)),
        eigenvalues=col("eigenvalues", (6,)),
        weak_direction=col("weak_direction", (6,)),
        translation_eigenvalues=col("translation_eigenvalues", (3,)),
        weak_translation_world=world("weak_translation"),
        rotation_eigenvalues=col("rotation_eigenvalues", (3,)),
        weak_rotation_axis_world=world("weak_rotation"),
        horizontal_eigenvalues=col("horizontal_eigenvalues", (2,)),
        weak_horizontal_world=world("weak_horizontal"),
        graph_residual_m=net.graph_residual_m,
        status=status,
        seconds=col("seconds", ()),
    )


def _station_results(
    scans: ScanSet,
    ia: NDArray[np.int64],
    ib: NDArray[np.int64],
    fits: list[EdgeFit],
    net: Network,
    model: object,
    opts: RegistrationOptions,
) -> StationResults:
    """(R5)-(R6) Per-station poses, errors, conditioning, loop and model checks, status."""
    k = len(scans.station_ids)
    registered = (net.component == 0) & np.isfinite(net.poses).all(axis=(1, 2))
    err_m, err_deg, ini_m, ini_deg = true_errors(scans, net)
    cond = network_conditioning(scans, ia, ib, fits, net)
    loops = cycle_checked(k, ia, ib, net.in_graph)
    touched = np.zeros(k, dtype=bool)
    touched[ia[net.inconsistent]] = touched[ib[net.inconsistent]] = True
    p50, p95 = model_distances(scans, net.poses, registered, model, opts)
    status, reason = station_status(
        registered=registered,
        cond=cond,
        loop_conflict=touched & ~loops,
        weak_link=weakly_held(
            k,
            ia,
            ib,
            net.in_graph,
            np.array([f.weak(opts) for f in fits], dtype=bool),
            net.component,
            net.anchor,
        ),
        model_p95_m=p95,
        error_m=err_m,
        error_deg=err_deg,
        opts=opts,
    )
    return StationResults(
        station_id=scans.station_ids.copy(),
        status=status,
        reason=reason,
        registered=registered,
        component=net.component,
        pose=net.poses,
        error_m=err_m,
        error_deg=err_deg,
        initial_error_m=ini_m,
        initial_error_deg=ini_deg,
        n_points=np.array([len(c) for c in scans.clouds], dtype=np.int64),
        sigma_translation_m=cond.sigma_translation_m,
        weak_translation_world=cond.weak_translation_world,
        sigma_rotation_deg=cond.sigma_rotation_deg,
        weak_rotation_axis_world=cond.weak_rotation_axis_world,
        cycle_checked=loops,
        model_p50_m=p50,
        model_p95_m=p95,
    )


def _component_messages(
    ids: NDArray[np.int64], ia: NDArray[np.int64], ib: NDArray[np.int64], net: Network
) -> list[str]:
    comp = net.component
    out = []
    for c in range(1, int(comp.max()) + 1):
        members = ids[comp == c]
        to_main = ((comp[ia] == c) & (comp[ib] == 0)) | ((comp[ib] == c) & (comp[ia] == 0))
        why = (
            "its overlap edges to the network failed to register"
            if to_main.any()
            else "the plan has no overlap edge linking it to the network"
        )
        out.append(
            f"station(s) {members.tolist()} cannot be registered to the network of station "
            f"{int(ids[net.anchor])}: {why}; not merged into the registered cloud."
        )
    return out


def register_scans(
    scans: ScanSet,
    edges: NDArray[np.int64] | Sequence[Sequence[int]],
    *,
    overlap_m: NDArray[np.float64] | Sequence[float] | None = None,
    anchor_id: int | None = None,
    anchor_pose: NDArray[np.float64] | str = "initial",
    model: SceneMesh | PointCloud | None = None,
    options: RegistrationOptions | None = None,
) -> RegistrationResult:
    """Register station scans along overlap edges, optimise a pose graph, judge each station.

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
    model : SceneMesh or PointCloud, optional
        The site's model in the scans' CRS (extruded site, CityGML, a reference cloud): each
        station's distance percentiles to it are checked (R6c).
    options : RegistrationOptions, optional

    Returns
    -------
    RegistrationResult
        ``registrable`` (and the ``headline``) only when every station is ``registered``.

    Raises
    ------
    ParameterError
        Unknown station ids, self-loops, an unusable anchor or model.
    """
    t_start = time.perf_counter()
    opts = options or RegistrationOptions()
    e, ia, ib, ov = _edge_indices(scans, edges, overlap_m)
    fits = fit_edges(scans, ia, ib, opts)  # (R1)-(R2)
    net = solve_network(
        scans, ia, ib, fits, anchor_id=anchor_id, anchor_pose=anchor_pose, opts=opts
    )  # (R3)-(R4')
    edges_out = _edge_results(scans, e, ia, ov, fits, net, opts)
    stations_out = _station_results(scans, ia, ib, fits, net, model, opts)
    messages = edge_messages(edges_out, opts.weak_eigenvalue)
    messages += _component_messages(scans.station_ids, ia, ib, net)
    result = RegistrationResult(
        edges=edges_out,
        stations=stations_out,
        anchor_id=int(scans.station_ids[net.anchor]),
        origin=scans.origin.copy(),
        crs=scans.crs,
        messages=tuple(messages),
        seconds=0.0,
        options=opts,
    )
    return dataclasses.replace(
        result,
        messages=tuple(messages + station_messages(result)),
        seconds=time.perf_counter() - t_start,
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
