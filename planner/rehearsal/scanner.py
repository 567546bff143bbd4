"""Simulated panoramic laser scans of a 3D scene (ray casting with open3d).

For every standpoint a levelled panoramic scanner at ``instrument_height_m`` above the ground
casts one ray per (azimuth, elevation) cell of an ``angular_step_deg`` grid: azimuths
``0, s, 2s, ... < 360`` and elevations ``elevation_min_deg, +s, ... < elevation_max_deg``
(a zenith ray would repeat once per azimuth and is left out). A ray returns a point when

1. it hits the scene (open3d ``RaycastingScene``; CityGML closure surfaces are transparent),
2. the hit distance lies in ``[min_range_m, max_range_m]``, and
3. the beam's angle to the surface normal is at most ``max_incidence_deg`` (0 = head-on), the
   planner's convention (``plan-format.md``), on walls, roofs and obstacles, or at most
   ``ground_max_incidence_deg`` on the ground (a real scanner keeps ground returns far beyond
   the planner's facade cut-off; at 1.5 m height 85 deg reaches 17 m).

The measured range gets Gaussian noise of ``range_noise_mm`` (standard deviation) along the
beam. Points are given in the **station frame**: origin at the scanner's optical centre,
z up, x along the scanner's zero azimuth.

Poses are 4x4 matrices mapping station coordinates to **world** coordinates, where world =
the mesh CRS minus the mesh's local ``origin`` (metres). The *true* pose puts the scanner at
the standpoint, ``instrument_height_m`` above the ground, with a heading drawn uniformly at
random (a robot does not stop facing north). The *initial* pose is what odometry would report:
the true pose moved by exactly ``translation_error_m`` in a random horizontal direction and
turned by exactly ``rotation_error_deg`` about the vertical (random sign) — a levelled scanner
errs in x, y and heading, not in tilt.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner._validate import finite_fields
from planner.errors import ParameterError
from planner.rehearsal.cloud_io import write_cloud
from planner.rehearsal.clouds import PointCloud, apply_transform, rotate
from planner.rehearsal.mesh3d import KIND_CLOSURE, KIND_GROUND, SceneMesh

#: ``format`` value of the ``poses.json`` written next to simulated scans.
SCANS_FORMAT = "scanplan.scans/1"
#: Rays cast per open3d call (bounds the memory of one call to about 100 MB).
RAY_CHUNK = 4_000_000
#: Most rays per station a :class:`ScannerModel` may cast (a 0.05 deg step over the default
#: -60..90 deg of elevation is 21.6 M); finer steps would need tens of GiB (the ray
#: directions alone are 24 B a ray).
MAX_RAYS_PER_STATION = 30_000_000
#: Bytes per ray of the directions and the returned points (for the message of the limit).
RAY_BYTES = 64


@dataclass(frozen=True, slots=True)
class ScannerModel:
    """A levelled panoramic terrestrial laser scanner.

    Attributes
    ----------
    angular_step_deg : float
        Angular step between neighbouring rays, in azimuth and elevation, degrees (0 < s <= 10).
    elevation_min_deg, elevation_max_deg : float
        Vertical field of view, degrees above the horizon (-90 <= min < max <= 90); the
        default -60..90 is a typical 300 deg panoramic scanner.
    instrument_height_m : float
        Height of the optical centre above the ground, metres (> 0).
    min_range_m, max_range_m : float
        Returns closer or farther than this are dropped, metres (planner: 1 and 50).
    range_noise_mm : float
        Standard deviation of the Gaussian range noise, millimetres (>= 0).
    max_incidence_deg : float
        Largest angle between the beam and the normal of a wall, roof or obstacle, degrees
        (0 = head-on), as the planner's ``max_incidence_deg``.
    ground_max_incidence_deg : float
        The same limit on the ground, degrees.
    """

    angular_step_deg: float = 0.2
    elevation_min_deg: float = -60.0
    elevation_max_deg: float = 90.0
    instrument_height_m: float = 1.5
    min_range_m: float = 1.0
    max_range_m: float = 50.0
    range_noise_mm: float = 2.0
    max_incidence_deg: float = 70.0
    ground_max_incidence_deg: float = 85.0

    def __post_init__(self) -> None:
        finite_fields(self)
        if not 0 < self.angular_step_deg <= 10:
            raise ParameterError(
                f"angular_step_deg must lie in (0, 10] degrees, got {self.angular_step_deg} "
                "(0.2 is a fine scan, 1 a quick preview)."
            )
        if not -90 <= self.elevation_min_deg < self.elevation_max_deg <= 90:
            raise ParameterError(
                "The vertical field of view needs -90 <= elevation_min_deg < elevation_max_deg "
                f"<= 90, got {self.elevation_min_deg} .. {self.elevation_max_deg}."
            )
        fov = self.elevation_max_deg - self.elevation_min_deg
        rays = (360.0 / self.angular_step_deg) * (fov / self.angular_step_deg + 1)
        if rays > MAX_RAYS_PER_STATION:
            finest = math.sqrt(360.0 * fov / MAX_RAYS_PER_STATION)
            raise ParameterError(
                f"angular_step_deg {self.angular_step_deg} would cast {rays:.3g} rays per "
                f"station (about {rays * RAY_BYTES / 2**30:,.0f} GiB for the rays and points), "
                f"more than the limit {MAX_RAYS_PER_STATION:,}; use a step of at least "
                f"{math.ceil(finest * 1000) / 1000} deg for this field of view."
            )
        if self.instrument_height_m <= 0:
            raise ParameterError(
                f"instrument_height_m must be > 0 m, got {self.instrument_height_m}."
            )
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ParameterError(
                f"Need 0 <= min_range_m < max_range_m, got {self.min_range_m} and "
                f"{self.max_range_m}."
            )
        if self.range_noise_mm < 0:
            raise ParameterError(f"range_noise_mm must be >= 0, got {self.range_noise_mm}.")
        for name in ("max_incidence_deg", "ground_max_incidence_deg"):
            if not 0 < getattr(self, name) <= 90:
                raise ParameterError(
                    f"{name} must lie in (0, 90] degrees (0 = head-on), got {getattr(self, name)}."
                )

    @classmethod
    def from_parameters(cls, params: Any, **changes: Any) -> ScannerModel:
        """A scanner with the planner's range and incidence limits (``PlanParameters``)."""
        base = {
            "min_range_m": params.min_range_m,
            "max_range_m": params.max_range_m,
            "max_incidence_deg": params.max_incidence_deg,
        }
        base.update(changes)
        return cls(**base)

    def replace(self, **changes: Any) -> ScannerModel:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def to_json(self) -> dict[str, float]:
        """The fields as a JSON object."""
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ScannerModel:
        """Read :meth:`to_json` output; unknown keys are ignored."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})

    def angles_deg(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The azimuth and elevation grids, degrees, shapes (na,) and (ne,)."""
        s = self.angular_step_deg
        na = max(1, int(round(360.0 / s)))
        az = np.arange(na) * (360.0 / na)
        ne = int(math.floor((self.elevation_max_deg - self.elevation_min_deg) / s - 1e-9)) + 1
        el = self.elevation_min_deg + np.arange(ne) * s
        el = el[el < min(self.elevation_max_deg, 90.0 - 1e-9)]
        return np.asarray(az, np.float64), np.asarray(el, np.float64)

    @property
    def n_rays(self) -> int:
        """Rays per station."""
        az, el = self.angles_deg()
        return int(len(az) * len(el))

    def ray_directions(self) -> NDArray[np.float64]:
        """Unit ray directions in the station frame, shape (n_rays, 3), azimuth-major."""
        az, el = self.angles_deg()
        a = np.radians(az)[:, None]
        e = np.radians(el)[None, :]
        d = np.stack(
            np.broadcast_arrays(np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)), axis=-1
        )
        return d.reshape(-1, 3)


@dataclass(frozen=True, slots=True, eq=False)
class SimulatedScan:
    """One simulated station.

    Attributes
    ----------
    station_id : int
        The plan's standpoint id.
    points : ndarray, shape (n, 3), float64
        Measured points in the station frame, metres.
    true_pose, initial_pose : ndarray, shape (4, 4)
        Station -> world transforms (world = mesh CRS minus origin), true and perturbed.
    face_kind : ndarray, shape (n,), int8
        Kind of the surface each point lies on (:data:`planner.rehearsal.mesh3d.KIND_NAMES`).
    face_part : ndarray, shape (n,), int64
        Building/obstacle index of each point (-1: ground).
    incidence_deg : ndarray, shape (n,), float32
        Angle between the beam and the surface normal, degrees.
    """

    station_id: int
    points: NDArray[np.float64]
    true_pose: NDArray[np.float64]
    initial_pose: NDArray[np.float64]
    face_kind: NDArray[np.int8]
    face_part: NDArray[np.int64]
    incidence_deg: NDArray[np.float32]

    def cloud(self) -> PointCloud:
        """The scan as a :class:`PointCloud` in the station frame (kind, part, incidence)."""
        return PointCloud(
            self.points,
            {
                "kind": self.face_kind.astype(np.uint8),
                "part": self.face_part.astype(np.int32),
                "incidence": self.incidence_deg.astype(np.float32),
            },
        )


@dataclass(frozen=True, slots=True, eq=False)
class Simulation:
    """All simulated stations of a plan.

    Attributes
    ----------
    scans : tuple of SimulatedScan
    scanner : ScannerModel
    origin : ndarray, shape (3,)
        CRS coordinates of the world frame's origin (the mesh's local origin), metres.
    crs : str or None
    translation_error_m, rotation_error_deg : float
        Magnitudes of the initial-pose errors.
    seed : int
    rays_cast : int
        Rays cast over all stations.
    cast_seconds : float
        Wall-clock seconds spent inside open3d's ``cast_rays``.
    seconds : float
        Wall-clock seconds of the whole simulation.
    """

    scans: tuple[SimulatedScan, ...]
    scanner: ScannerModel
    origin: NDArray[np.float64]
    crs: str | None
    translation_error_m: float
    rotation_error_deg: float
    seed: int
    rays_cast: int
    cast_seconds: float
    seconds: float

    @property
    def station_ids(self) -> NDArray[np.int64]:
        """Station ids in scan order, shape (k,)."""
        return np.array([s.station_id for s in self.scans], dtype=np.int64)

    def world_cloud(self, *, poses: str = "true") -> PointCloud:
        """All scans in the CRS (float64), with a ``station`` field.

        Parameters
        ----------
        poses : {"true", "initial"}
            Which poses to place the scans with ("initial" shows the odometry error).
        """
        if poses not in ("true", "initial"):
            raise ParameterError(f"poses must be 'true' or 'initial', got {poses!r}.")
        xyz, station, kind = [], [], []
        for s in self.scans:
            pose = s.true_pose if poses == "true" else s.initial_pose
            xyz.append(apply_transform(pose, s.points) + self.origin)
            station.append(np.full(len(s.points), s.station_id, dtype=np.int32))
            kind.append(s.face_kind.astype(np.uint8))
        return PointCloud(
            np.concatenate(xyz) if xyz else np.zeros((0, 3)),
            {
                "station": np.concatenate(station) if station else np.zeros(0, np.int32),
                "kind": np.concatenate(kind) if kind else np.zeros(0, np.uint8),
            },
            crs=self.crs,
        )


def yaw_pose(x: float, y: float, z: float, yaw_rad: float) -> NDArray[np.float64]:
    """4x4 pose: rotation by ``yaw_rad`` about z, then translation to ``(x, y, z)`` metres."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    pose = np.eye(4)
    pose[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    pose[:3, 3] = [x, y, z]
    return pose


def simulate_scans(
    mesh: SceneMesh,
    standpoints_xy: NDArray[np.float64] | Sequence[Sequence[float]],
    *,
    station_ids: Sequence[int] | NDArray[np.int64] | None = None,
    scanner: ScannerModel | None = None,
    ground_z_m: float = 0.0,
    translation_error_m: float = 0.3,
    rotation_error_deg: float = 2.0,
    random_heading: bool = True,
    seed: int = 0,
) -> Simulation:
    """Ray-cast one panoramic scan per standpoint.

    Parameters
    ----------
    mesh : SceneMesh
        The scene (e.g. :func:`planner.rehearsal.mesh3d.extrude_site`); faces of kind ``closure``
        are
        transparent.
    standpoints_xy : array, shape (k, 2)
        Standpoints in the mesh's CRS (the plan's ``x``, ``y``), metres.
    station_ids : sequence of int, optional
        Id per standpoint (default 0..k-1).
    scanner : ScannerModel, optional
        Default :class:`ScannerModel` ().
    ground_z_m : float
        Ground height under the standpoints in the CRS, metres (the extruded site's is 0).
    translation_error_m : float
        Horizontal error of every initial pose, metres (>= 0).
    rotation_error_deg : float
        Heading error of every initial pose, degrees (>= 0).
    random_heading : bool
        Draw each true heading uniformly in [0, 360) deg (else 0: x east).
    seed : int
        Seed of the random headings, pose errors and range noise.

    Returns
    -------
    Simulation

    Raises
    ------
    ParameterError
        Bad standpoints, ids or error magnitudes.
    """
    import open3d as o3d

    t_start = time.perf_counter()
    scanner = scanner or ScannerModel()
    xy, ids = _check_standpoints(
        standpoints_xy, station_ids, translation_error_m, rotation_error_deg
    )
    solid = mesh.face_kind != KIND_CLOSURE
    faces = mesh.faces[solid]
    kinds = mesh.face_kind[solid]
    parts = mesh.face_part[solid]
    if len(faces) == 0:
        raise ParameterError("The mesh has no surface a scanner could hit.")
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(mesh.vertices.astype(np.float32)),
        o3d.core.Tensor(faces.astype(np.uint32)),
    )
    dirs = scanner.ray_directions()
    cos_wall = math.cos(math.radians(scanner.max_incidence_deg))
    cos_ground = math.cos(math.radians(scanner.ground_max_incidence_deg))
    limit_cos = np.where(kinds == KIND_GROUND, cos_ground, cos_wall)
    sigma = scanner.range_noise_mm / 1000.0
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(len(xy))]
    z_local = ground_z_m - mesh.origin[2] + scanner.instrument_height_m
    scans = []
    cast_seconds = 0.0
    for k in range(len(xy)):
        rng = rngs[k]
        heading = rng.uniform(0.0, 2.0 * math.pi) if random_heading else 0.0
        px, py = xy[k] - mesh.origin[:2]
        true_pose = yaw_pose(px, py, z_local, heading)
        phi = rng.uniform(0.0, 2.0 * math.pi)
        sign = 1.0 if rng.random() < 0.5 else -1.0
        initial_pose = yaw_pose(
            px + translation_error_m * math.cos(phi),
            py + translation_error_m * math.sin(phi),
            z_local,
            heading + sign * math.radians(rotation_error_deg),
        )
        world_dirs = rotate(true_pose[:3, :3], dirs).astype(np.float32)
        t_hit, prim, normals, secs = _cast(scene, true_pose[:3, 3], world_dirs)
        cast_seconds += secs
        hit = np.isfinite(t_hit) & (t_hit >= scanner.min_range_m) & (t_hit <= scanner.max_range_m)
        idx = np.flatnonzero(hit)
        p = prim[idx]
        cos_inc = np.abs(np.einsum("ij,ij->i", world_dirs[idx], normals[idx]))
        ok = cos_inc >= limit_cos[p]  # (3) incidence cut-off, planner convention
        idx, p, cos_inc = idx[ok], p[ok], cos_inc[ok]
        rng_m = t_hit[idx].astype(np.float64)
        if sigma > 0:
            rng_m = rng_m + rng.normal(0.0, sigma, size=len(rng_m))
        scans.append(
            SimulatedScan(
                station_id=int(ids[k]),
                points=dirs[idx] * rng_m[:, None],
                true_pose=true_pose,
                initial_pose=initial_pose,
                face_kind=kinds[p],
                face_part=parts[p],
                incidence_deg=np.degrees(np.arccos(np.clip(cos_inc, 0.0, 1.0))).astype(np.float32),
            )
        )
    return Simulation(
        scans=tuple(scans),
        scanner=scanner,
        origin=mesh.origin.copy(),
        crs=mesh.crs,
        translation_error_m=float(translation_error_m),
        rotation_error_deg=float(rotation_error_deg),
        seed=int(seed),
        rays_cast=int(len(dirs) * len(xy)),
        cast_seconds=cast_seconds,
        seconds=time.perf_counter() - t_start,
    )


def _check_standpoints(
    standpoints_xy: NDArray[np.float64] | Sequence[Sequence[float]],
    station_ids: Sequence[int] | NDArray[np.int64] | None,
    translation_error_m: float,
    rotation_error_deg: float,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Validated standpoints (k, 2) and station ids (k,) of :func:`simulate_scans`."""
    xy = np.asarray(standpoints_xy, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2 or not np.isfinite(xy).all():
        raise ParameterError(
            f"standpoints_xy must be a finite (k, 2) array of x, y metres, got shape {xy.shape}."
        )
    ids = np.arange(len(xy)) if station_ids is None else np.asarray(station_ids, dtype=np.int64)
    if ids.shape != (len(xy),) or len(np.unique(ids)) != len(ids):
        raise ParameterError("station_ids must give one distinct id per standpoint.")
    for name, value in (
        ("translation_error_m", translation_error_m),
        ("rotation_error_deg", rotation_error_deg),
    ):
        if not math.isfinite(value) or value < 0:
            raise ParameterError(f"{name} must be >= 0, got {value}.")
    return xy, ids.astype(np.int64)


def _cast(
    scene: Any, origin: NDArray[np.float64], world_dirs: NDArray[np.float32]
) -> tuple[NDArray[np.float32], NDArray[np.int64], NDArray[np.float32], float]:
    """Cast rays from ``origin`` (3,) along ``world_dirs`` (r, 3) in chunks of
    :data:`RAY_CHUNK`.

    Returns the hit distance (r,) (metres, inf for no hit), the triangle hit (r,), its normal
    (r, 3) and the seconds spent in open3d's ``cast_rays``.
    """
    import open3d as o3d

    n = len(world_dirs)
    t_hit = np.empty(n, np.float32)
    prim = np.empty(n, np.int64)
    normals = np.empty((n, 3), np.float32)
    o = np.asarray(origin, np.float32)
    seconds = 0.0
    for c0 in range(0, n, RAY_CHUNK):
        c1 = min(c0 + RAY_CHUNK, n)
        rays = np.empty((c1 - c0, 6), np.float32)
        rays[:, :3] = o
        rays[:, 3:] = world_dirs[c0:c1]
        t0 = time.perf_counter()
        ans = scene.cast_rays(o3d.core.Tensor(rays), nthreads=0)
        seconds += time.perf_counter() - t0
        t_hit[c0:c1] = ans["t_hit"].numpy()
        prim[c0:c1] = ans["primitive_ids"].numpy().astype(np.int64)
        normals[c0:c1] = ans["primitive_normals"].numpy()
    return t_hit, prim, normals, seconds


def write_simulation(
    sim: Simulation, out_dir: str | Path, *, mesh: SceneMesh | None = None
) -> Path:
    """Write one PLY per station (station frame) and ``poses.json``; optionally the scene.

    Files: ``station_<id>.ply`` (float32 x, y, z in the station frame, plus ``kind``,
    ``part``, ``incidence``), ``poses.json`` (format :data:`SCANS_FORMAT`: CRS, origin, scanner,
    pose errors, and per station ``id``, ``file``, ``points``, ``true_pose``, ``initial_pose``
    as 4x4 row-major station -> world matrices, world = CRS minus origin), and with ``mesh``
    ``scene.ply`` (CRS coordinates) and ``scene.glb`` (local, y-up).

    Returns
    -------
    Path
        The ``poses.json`` written.
    """
    from planner._files import check_writable_dir, write_json
    from planner.rehearsal.mesh3d import export_mesh

    out = check_writable_dir(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stations = []
    for s in sim.scans:
        name = f"station_{s.station_id:03d}.ply"
        write_cloud(out / name, s.cloud())
        stations.append(
            {
                "id": s.station_id,
                "file": name,
                "points": len(s.points),
                "true_pose": np.round(s.true_pose, 12).tolist(),
                "initial_pose": np.round(s.initial_pose, 12).tolist(),
            }
        )
    doc: dict[str, Any] = {
        "format": SCANS_FORMAT,
        "crs": sim.crs,
        "origin": [float(c) for c in sim.origin],
        "frame": (
            "poses map station coordinates (metres, scanner at the origin, z up) to world "
            "coordinates = crs coordinates minus origin"
        ),
        "scanner": sim.scanner.to_json(),
        "pose_error": {
            "translation_m": sim.translation_error_m,
            "rotation_deg": sim.rotation_error_deg,
            "seed": sim.seed,
        },
        "stations": stations,
    }
    if mesh is not None:
        export_mesh(mesh, out / "scene.ply")
        export_mesh(mesh, out / "scene.glb")
        doc["scene"] = {"ply": "scene.ply", "glb": "scene.glb"}
    return write_json(out / "poses.json", doc, what="poses file")
