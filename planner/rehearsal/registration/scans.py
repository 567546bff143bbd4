"""Input of the registration: station scans with poses, and the plan's edges."""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.errors import ParameterError, SiteFileError, SiteNotFoundError
from planner.plan.model import Plan
from planner.rehearsal.clouds import CLOUD_SUFFIXES, read_cloud


@dataclass(frozen=True, slots=True, eq=False)
class ScanSet:
    """Station scans, each in its own frame, with optional initial and true poses.

    Attributes
    ----------
    station_ids : ndarray, shape (k,), int64
    clouds : tuple of ndarray, each shape (n_i, 3), float64
        Points in each station's frame, metres.
    initial_poses : ndarray, shape (k, 4, 4)
        Station -> world initial guesses; all-NaN where unknown (-> global initialisation).
    true_poses : ndarray, shape (k, 4, 4)
        Station -> world ground truth (simulation); all-NaN where unknown.
    origin : ndarray, shape (3,)
        CRS coordinates of the world frame's origin, metres.
    crs : str or None
    source : str
    """

    station_ids: NDArray[np.int64]
    clouds: tuple[NDArray[np.float64], ...]
    initial_poses: NDArray[np.float64]
    true_poses: NDArray[np.float64]
    origin: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    crs: str | None = None
    source: str = ""

    def __post_init__(self) -> None:
        ids = np.asarray(self.station_ids, dtype=np.int64)
        k = len(ids)
        if len(np.unique(ids)) != k:
            raise ParameterError("station_ids must be distinct.")
        clouds = tuple(np.asarray(c, dtype=np.float64) for c in self.clouds)
        if len(clouds) != k or any(c.ndim != 2 or c.shape[1] != 3 for c in clouds):
            raise ParameterError("Give one (n, 3) point array per station.")
        for name in ("initial_poses", "true_poses"):
            poses = np.asarray(getattr(self, name), dtype=np.float64)
            if poses.shape != (k, 4, 4):
                raise ParameterError(f"{name} must have shape ({k}, 4, 4), got {poses.shape}.")
            object.__setattr__(self, name, poses)
        object.__setattr__(self, "station_ids", ids)
        object.__setattr__(self, "clouds", clouds)
        object.__setattr__(self, "origin", np.asarray(self.origin, dtype=np.float64).reshape(3))

    @property
    def has_initial(self) -> NDArray[np.bool_]:
        """Which stations have an initial pose, shape (k,)."""
        return np.asarray(np.isfinite(self.initial_poses).all(axis=(1, 2)), dtype=bool)

    @property
    def has_true(self) -> NDArray[np.bool_]:
        """Which stations have a true pose, shape (k,)."""
        return np.asarray(np.isfinite(self.true_poses).all(axis=(1, 2)), dtype=bool)

    def index_of(self, station_id: int) -> int:
        """Position of a station id in this set."""
        hits = np.flatnonzero(self.station_ids == station_id)
        if len(hits) == 0:
            raise ParameterError(
                f"Station {station_id} is not in the scan set (it has {self.station_ids.tolist()})."
            )
        return int(hits[0])


def scan_set_from_simulation(sim: Any) -> ScanSet:
    """The :class:`ScanSet` of a :class:`planner.rehearsal.scanner.Simulation` (true + initial
    poses)."""
    return ScanSet(
        station_ids=sim.station_ids,
        clouds=tuple(s.points for s in sim.scans),
        initial_poses=np.stack([s.initial_pose for s in sim.scans]),
        true_poses=np.stack([s.true_pose for s in sim.scans]),
        origin=sim.origin,
        crs=sim.crs,
        source="simulation",
    )


def _pose_or_nan(value: Any, where: str) -> NDArray[np.float64]:
    if value is None:
        return np.full((4, 4), np.nan)
    m = np.asarray(value, dtype=np.float64)
    if m.shape != (4, 4):
        raise SiteFileError(f"{where}: a pose must be a 4x4 matrix, got shape {m.shape}.")
    return m


def load_scan_dir(path: str | Path, *, use_initial_poses: bool = True) -> ScanSet:
    """Read station scans from a folder.

    With a ``poses.json`` (written by ``python -m planner simulate``): its stations, files,
    origin, CRS and poses. Without one: every point-cloud file in the folder
    (:data:`planner.rehearsal.clouds.CLOUD_SUFFIXES`), the station id taken from the last number
    in the
    file name (else the file's position in name order), and no poses (-> FPFH + RANSAC).

    Parameters
    ----------
    use_initial_poses : bool
        False drops the initial poses (to test the global initialisation).

    Raises
    ------
    SiteNotFoundError, SiteFileError
    """
    folder = Path(path)
    if not folder.is_dir():
        raise SiteNotFoundError(f"Scan folder {str(folder)!r} does not exist or is not a folder.")
    poses_path = folder / "poses.json"
    if poses_path.is_file():
        try:
            doc = json.loads(poses_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise SiteFileError(f"Cannot read {str(poses_path)!r}: {exc}.") from None
        stations = doc.get("stations")
        if not isinstance(stations, list) or not stations:
            raise SiteFileError(f"{str(poses_path)!r} lists no stations.")
        ids, clouds, init, true = [], [], [], []
        for i, st in enumerate(stations):
            where = f"{poses_path} station {i}"
            try:
                ids.append(int(st["id"]))
                clouds.append(read_cloud(folder / st["file"]).xyz)
            except (KeyError, TypeError, ValueError) as exc:
                raise SiteFileError(f"{where}: needs 'id' and 'file' ({exc}).") from None
            init.append(_pose_or_nan(st.get("initial_pose") if use_initial_poses else None, where))
            true.append(_pose_or_nan(st.get("true_pose"), where))
        return ScanSet(
            np.array(ids),
            tuple(clouds),
            np.stack(init),
            np.stack(true),
            np.asarray(doc.get("origin", [0, 0, 0]), dtype=np.float64),
            doc.get("crs"),
            str(folder),
        )
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in CLOUD_SUFFIXES)
    files = [p for p in files if not p.name.startswith(("scene.", "registered"))]
    if not files:
        raise SiteFileError(
            f"{str(folder)!r} holds no poses.json and no point cloud file "
            f"({', '.join(CLOUD_SUFFIXES)})."
        )
    ids = []
    for i, p in enumerate(files):
        nums = re.findall(r"\d+", p.stem)
        ids.append(int(nums[-1]) if nums else i)
    if len(set(ids)) != len(ids):
        ids = list(range(len(files)))
    read = [read_cloud(p) for p in files]
    crs = next((c.crs for c in read if c.crs), None)
    nan = np.full((len(files), 4, 4), np.nan)
    return ScanSet(
        np.array(ids), tuple(c.xyz for c in read), nan, nan.copy(), np.zeros(3), crs, str(folder)
    )


def edges_from_plan(
    plan: Plan | Mapping[str, Any],
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """The overlap edges of a :class:`~planner.plan.model.Plan` or plan dict (``plan-format.md``).

    Returns
    -------
    edges : ndarray, shape (E, 2), int64
        Standpoint id pairs ``(a, b)``.
    overlap_m : ndarray, shape (E,)
        Their shared scanned wall length, metres.

    Raises
    ------
    SiteFileError
        Malformed ``overlap_edges``.
    """
    if isinstance(plan, Plan):
        return plan.edge_ids(), np.array(plan.overlap_m)
    raw = plan.get("overlap_edges") or []
    if not isinstance(raw, list):
        raise SiteFileError("The plan's 'overlap_edges' must be a list of {a, b, overlap_m}.")
    try:
        edges = np.array([[int(e["a"]), int(e["b"])] for e in raw], dtype=np.int64).reshape(-1, 2)
        overlap = np.array([float(e.get("overlap_m", np.nan)) for e in raw], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise SiteFileError(f"Malformed overlap edge in the plan ({exc}).") from None
    return edges, overlap


def standpoints_from_plan(
    plan: Plan | Mapping[str, Any],
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Standpoint ids (k,) and ``x, y`` (k, 2) in the plan's CRS, metres (a Plan or plan dict)."""
    if isinstance(plan, Plan):
        return np.array(plan.ids), np.array(plan.xy)
    raw = plan.get("standpoints") or []
    try:
        ids = np.array([int(s["id"]) for s in raw], dtype=np.int64)
        xy = np.array([[float(s["x"]), float(s["y"])] for s in raw], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise SiteFileError(f"Malformed standpoint in the plan ({exc}).") from None
    return ids, xy.reshape(-1, 2)
