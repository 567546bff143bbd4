"""Point-cloud files: read and write PLY, PCD, LAS/LAZ, E57, KITTI ``.bin`` and ASCII XYZ.

Every reader returns a :class:`~planner.rehearsal.clouds.PointCloud`: float64 coordinates in
metres (in the file's frame, e.g. a scanner's own frame or a map CRS) plus the per-point scalar
fields the file carries (``intensity``, ``red``/``green``/``blue``, ``classification``,
``station``, ...). Points whose coordinates are not finite (the "no return" cells of organised
PCD/E57 scans) are dropped.

Formats
-------
- **PLY** (ascii, binary little/big endian) through plyfile (:mod:`planner.rehearsal.ply`):
  the ``vertex`` element's scalar properties; a ``comment crs EPSG:xxxx`` header line (written
  by :func:`write_cloud`) gives the CRS. CloudCompare's ``scalar_`` prefix is removed
  (``scalar_intensity`` -> ``intensity``).
- **PCD** v0.7: ``DATA ascii`` and ``binary`` by :mod:`planner.rehearsal.pcd` (numpy, the
  header-described records in one block), ``binary_compressed`` through open3d's tensor I/O;
  packed ``rgb`` comes back as ``red``/``green``/``blue``, normals as ``normal_x``/``_y``/``_z``;
  written as ``DATA binary`` by :mod:`planner.rehearsal.pcd`.
- **LAS/LAZ** through laspy (LAZ with the lazrs backend); the CRS from the header's WKT/GeoTIFF
  keys when present.
- **E57** through pye57: every scan, each transformed by its pose into the file's frame.
- **KITTI** ``.bin``: raw float32 records ``x, y, z, intensity``.
- **XYZ** (``.xyz``, ``.txt``, ``.csv``): whitespace or comma separated ``x y z [more...]``.

Large map coordinates (UTM, RD) are kept in float64 everywhere here; PLY/PCD are written as
``double`` when any coordinate exceeds :data:`FLOAT32_SAFE_M`, so nothing loses precision.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner._files import write_with
from planner.errors import ParameterError, SiteFileError, SiteNotFoundError
from planner.rehearsal.clouds import PointCloud
from planner.rehearsal.pcd import pcd_fields, read_pcd_header, read_pcd_records, write_pcd_binary
from planner.rehearsal.ply import read_ply, storable, write_ply

#: Coordinates up to this magnitude (metres) are written as float32 (about 0.5 mm resolution at
#: 4 km); beyond it PLY/PCD coordinates are written as float64.
FLOAT32_SAFE_M = 4096.0
#: File suffixes :func:`read_cloud` understands.
CLOUD_SUFFIXES = (".ply", ".pcd", ".las", ".laz", ".e57", ".bin", ".xyz", ".txt", ".csv")

__all__ = [
    "CLOUD_SUFFIXES",
    "FLOAT32_SAFE_M",
    "read_cloud",
    "read_ply",
    "write_cloud",
    "write_ply",
]


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------


def read_cloud(path: str | Path, *, crs: str | None = None) -> PointCloud:
    """Read a point cloud file (format from the suffix, see the module docstring).

    Parameters
    ----------
    path : str or Path
    crs : str, optional
        CRS to assume when the file does not state one (e.g. ``"EPSG:28992"`` for Dutch RD).

    Raises
    ------
    SiteNotFoundError
        The file does not exist.
    SiteFileError
        Unknown suffix, or the file is malformed.
    """
    path = Path(path)
    if not path.is_file():
        raise SiteNotFoundError(f"Point cloud file {str(path)!r} does not exist. Check the path.")
    suffix = path.suffix.lower()
    readers: dict[str, Callable[[Path], PointCloud]] = {
        ".ply": _read_ply_cloud,
        ".pcd": _read_pcd,
        ".las": _read_las,
        ".laz": _read_las,
        ".e57": _read_e57,
        ".bin": _read_kitti,
        ".xyz": _read_xyz,
        ".txt": _read_xyz,
        ".csv": _read_xyz,
    }
    if suffix not in readers:
        raise SiteFileError(
            f"Cannot read point cloud {str(path)!r}: unknown suffix {suffix!r}. Use one of "
            f"{', '.join(CLOUD_SUFFIXES)}."
        )
    try:
        cloud = readers[suffix](path)
    except (SiteFileError, ParameterError):
        raise
    except (OSError, ValueError, KeyError, IndexError) as exc:
        raise SiteFileError(
            f"Cannot read point cloud {str(path)!r}: {type(exc).__name__}: {exc}."
        ) from None
    finite = np.isfinite(cloud.xyz).all(axis=1)
    if not finite.all():
        cloud = cloud.subset(finite)
    if cloud.crs is None and crs is not None:
        cloud = PointCloud(cloud.xyz, cloud.fields, crs=crs, source=cloud.source)
    return cloud


def _crs_from_comments(comments: list[str]) -> str | None:
    for c in comments:
        m = re.match(r"^\s*crs\s+(\S+)\s*$", c)
        if m:
            return m.group(1)
    return None


def _read_ply_cloud(path: Path) -> PointCloud:
    elements, comments = read_ply(path)
    if "vertex" not in elements:
        raise SiteFileError(f"{str(path)!r}: the PLY file has no 'vertex' element.")
    v = elements["vertex"]
    for axis in "xyz":
        if axis not in v:
            raise SiteFileError(f"{str(path)!r}: the PLY vertices have no {axis!r} property.")
    xyz = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)
    fields = {}
    for name, arr in v.items():
        if name in ("x", "y", "z") or arr.ndim != 1:
            continue
        key = name[len("scalar_") :] if name.startswith("scalar_") else name
        fields[key] = arr
    return PointCloud(xyz, fields, crs=_crs_from_comments(comments), source=str(path))


def _read_pcd(path: Path) -> PointCloud:
    header = read_pcd_header(path)
    if header.data != "binary_compressed":
        xyz, fields = pcd_fields(read_pcd_records(path, header))
        return PointCloud(xyz, fields, source=str(path))
    return _read_pcd_open3d(path)


def _read_pcd_open3d(path: Path) -> PointCloud:
    """``DATA binary_compressed`` (LZF) PCD through open3d's tensor reader."""
    import open3d as o3d

    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        pcd = o3d.t.io.read_point_cloud(str(path))
    if "positions" not in pcd.point:
        raise SiteFileError(
            f"{str(path)!r} is not a readable PCD file (open3d could not parse its header or "
            "data: malformed, truncated, or without points). Check the file."
        )
    xyz = pcd.point.positions.numpy().astype(np.float64)
    fields: dict[str, NDArray[Any]] = {}
    for key in pcd.point:
        arr = pcd.point[key].numpy()
        if key == "positions":
            continue
        if key == "normals" and arr.ndim == 2 and arr.shape[1] == 3:
            for i, c in enumerate(("normal_x", "normal_y", "normal_z")):
                fields[c] = arr[:, i].copy()
        elif key == "colors" and arr.ndim == 2 and arr.shape[1] == 3:
            scale = 255.0 if arr.dtype.kind == "f" else 1.0
            for i, c in enumerate(("red", "green", "blue")):
                fields[c] = np.clip(arr[:, i] * scale, 0, 255).astype(np.uint8)
        elif arr.ndim == 2 and arr.shape[1] == 1:
            fields[key] = arr[:, 0].copy()
    return PointCloud(xyz, fields, source=str(path))


def _read_las(path: Path) -> PointCloud:
    import laspy

    try:
        las = laspy.read(path)
    except laspy.errors.LaspyException as exc:
        raise SiteFileError(f"Cannot read LAS/LAZ file {str(path)!r}: {exc}.") from None
    xyz = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], axis=1)
    fields: dict[str, NDArray[Any]] = {}
    dims = set(las.point_format.dimension_names)
    for name in (
        "intensity",
        "classification",
        "return_number",
        "number_of_returns",
        "gps_time",
        "red",
        "green",
        "blue",
        "point_source_id",
    ):
        if name in dims:
            fields[name] = np.asarray(las[name])
    crs = None
    try:
        parsed = las.header.parse_crs()
    except Exception:
        parsed = None
    if parsed is not None:
        auth = parsed.to_authority()
        crs = f"{auth[0]}:{auth[1]}" if auth else parsed.to_string()
    return PointCloud(xyz, fields, crs=crs, source=str(path))


def _read_e57(path: Path) -> PointCloud:
    import pye57

    try:
        e57 = pye57.E57(str(path))
    except Exception as exc:
        raise SiteFileError(f"Cannot open E57 file {str(path)!r}: {exc}.") from None
    parts_xyz, parts_fields = [], []
    for i in range(e57.scan_count):
        header = e57.get_header(i)
        have = set(header.point_fields)
        data = e57.read_scan(
            i,
            intensity="intensity" in have,
            colors={"colorRed", "colorGreen", "colorBlue"} <= have,
            transform=True,
            ignore_missing_fields=True,
        )
        xyz = np.stack([data["cartesianX"], data["cartesianY"], data["cartesianZ"]], axis=1)
        f: dict[str, NDArray[Any]] = {"scan": np.full(len(xyz), i, dtype=np.int32)}
        if "intensity" in data:
            f["intensity"] = np.asarray(data["intensity"])
        for src, dst in (("colorRed", "red"), ("colorGreen", "green"), ("colorBlue", "blue")):
            if src in data:
                f[dst] = np.asarray(data[src])
        if "cartesianInvalidState" in data:
            valid = np.asarray(data["cartesianInvalidState"]) == 0
            xyz = xyz[valid]
            f = {k: v[valid] for k, v in f.items()}
        parts_xyz.append(np.asarray(xyz, dtype=np.float64))
        parts_fields.append(f)
    if not parts_xyz:
        raise SiteFileError(f"E57 file {str(path)!r} holds no scan.")
    common = set.intersection(*(set(f) for f in parts_fields))
    fields = {k: np.concatenate([f[k] for f in parts_fields]) for k in sorted(common)}
    return PointCloud(np.concatenate(parts_xyz), fields, source=str(path))


def _read_kitti(path: Path) -> PointCloud:
    raw = np.fromfile(path, dtype="<f4")
    if raw.size % 4:
        raise SiteFileError(
            f"{str(path)!r} is not a KITTI velodyne .bin file: its size is not a multiple of 16 "
            "bytes (float32 x, y, z, intensity per point)."
        )
    pts = raw.reshape(-1, 4)
    return PointCloud(
        pts[:, :3].astype(np.float64), {"intensity": pts[:, 3].copy()}, source=str(path)
    )


def _read_xyz(path: Path) -> PointCloud:
    text = path.read_text(encoding="utf-8", errors="replace")
    lines = [
        ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith(("#", "//"))
    ]
    if lines and re.search(r"[A-DF-Za-df-z]", lines[0]):  # a header row (letters other than e/E)
        lines = lines[1:]
    if not lines:
        raise SiteFileError(f"{str(path)!r} holds no points.")
    table = np.array(" ".join(lines).replace(",", " ").replace(";", " ").split(), dtype=np.float64)
    ncol = len(lines[0].replace(",", " ").replace(";", " ").split())
    if ncol < 3 or table.size != ncol * len(lines):
        raise SiteFileError(
            f"{str(path)!r}: every line must hold the same number (>= 3) of values x y z ..."
        )
    table = table.reshape(len(lines), ncol)
    fields = {f"f{i}": table[:, i] for i in range(3, ncol)}
    return PointCloud(table[:, :3], fields, source=str(path))


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


def write_cloud(path: str | Path, cloud: PointCloud) -> Path:
    """Write a point cloud; the format follows the suffix (``.ply .pcd .las .laz .e57 .bin``).

    PLY and PCD are binary little endian, with float64 coordinates when any coordinate is
    larger than :data:`FLOAT32_SAFE_M` metres in magnitude; PLY records the CRS as a
    ``comment crs ...`` header line; LAS/LAZ as a WKT CRS record (LAS 1.4). Fields that a
    format cannot carry (e.g. anything but intensity in KITTI ``.bin``, non-numeric fields in
    PLY/PCD) are dropped.

    Returns
    -------
    Path
        The path written.

    Raises
    ------
    SiteFileError
        Unknown suffix.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    writers: dict[str, Callable[[Path, PointCloud], None]] = {
        ".ply": _write_ply_cloud,
        ".pcd": _write_pcd,
        ".las": _write_las,
        ".laz": _write_las,
        ".e57": _write_e57,
        ".bin": _write_kitti,
    }
    if suffix not in writers:
        raise SiteFileError(
            f"Cannot write point cloud {str(path)!r}: unknown suffix {suffix!r}; use one of "
            f"{', '.join(writers)}."
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    # atomic (planner._files): an interrupted write leaves the previous file untouched
    return write_with(path, lambda tmp: writers[suffix](tmp, cloud), what="point cloud")


def _coord_dtype(xyz: NDArray[np.float64]) -> str:
    if len(xyz) and float(np.abs(xyz).max()) > FLOAT32_SAFE_M:
        return "f8"
    return "f4"


def _write_ply_cloud(path: Path, cloud: PointCloud) -> None:
    dt = _coord_dtype(cloud.xyz)
    vertex = {
        "x": cloud.xyz[:, 0].astype(dt),
        "y": cloud.xyz[:, 1].astype(dt),
        "z": cloud.xyz[:, 2].astype(dt),
    }
    vertex.update(cloud.fields)
    comments: tuple[str, ...] = ("generated by planner (scan-planning workbench)",)
    if cloud.crs:
        comments += (f"crs {cloud.crs}",)
    write_ply(path, vertex, comments=comments)


def _write_pcd(path: Path, cloud: PointCloud) -> None:
    fields = {}
    for name, arr in cloud.fields.items():
        a = storable(arr)
        if a is not None and a.ndim == 1 and name not in ("x", "y", "z"):
            fields["_".join(name.split()) or "_"] = a  # a PCD field name is one word
    write_pcd_binary(path, cloud.xyz, fields, _coord_dtype(cloud.xyz))


def _write_las(path: Path, cloud: PointCloud) -> None:
    import laspy

    header = laspy.LasHeader(point_format=6, version="1.4")
    lo = cloud.xyz.min(axis=0) if len(cloud) else np.zeros(3)
    header.offsets = np.floor(lo)
    header.scales = np.array([0.0001, 0.0001, 0.0001])
    extra = []
    for name, arr in cloud.fields.items():
        if name in (
            "intensity",
            "classification",
            "gps_time",
            "return_number",
            "number_of_returns",
            "point_source_id",
        ):
            continue
        a = np.asarray(arr)
        if a.dtype.kind in "fiub":
            extra.append((name, a))
            header.add_extra_dim(laspy.ExtraBytesParams(name=name[:32], type=_las_type(a.dtype)))
    if cloud.crs:
        import pyproj

        try:
            header.add_crs(pyproj.CRS.from_user_input(cloud.crs))
        except pyproj.exceptions.CRSError:
            pass
    las = laspy.LasData(header)
    las.x, las.y, las.z = cloud.xyz[:, 0], cloud.xyz[:, 1], cloud.xyz[:, 2]
    f = cloud.fields
    if "intensity" in f:
        inten = np.asarray(f["intensity"], dtype=np.float64)
        if inten.size and inten.max() <= 1.0 and inten.dtype.kind == "f":
            inten = inten * 65535.0
        las.intensity = np.clip(inten, 0, 65535).astype(np.uint16)
    if "classification" in f:
        las.classification = np.asarray(f["classification"]).astype(np.uint8)
    if "gps_time" in f:
        las.gps_time = np.asarray(f["gps_time"], dtype=np.float64)
    for name, a in extra:
        las[name[:32]] = a.astype(np.uint8) if a.dtype == np.bool_ else a
    las.write(str(path))


def _las_type(dt: np.dtype[Any]) -> str:
    if dt == np.bool_:
        return "uint8"
    if dt.kind == "f":
        return "float64" if dt.itemsize == 8 else "float32"
    return f"{'int' if dt.kind == 'i' else 'uint'}{8 * dt.itemsize}"


def _write_e57(path: Path, cloud: PointCloud) -> None:
    import pye57

    data: dict[str, NDArray[Any]] = {
        "cartesianX": cloud.xyz[:, 0].copy(),
        "cartesianY": cloud.xyz[:, 1].copy(),
        "cartesianZ": cloud.xyz[:, 2].copy(),
    }
    if "intensity" in cloud.fields:
        data["intensity"] = np.asarray(cloud.fields["intensity"], dtype=np.float64)
    if all(c in cloud.fields for c in ("red", "green", "blue")):
        for src, dst in (("red", "colorRed"), ("green", "colorGreen"), ("blue", "colorBlue")):
            data[dst] = np.asarray(cloud.fields[src]).astype(np.uint8)
    e57 = pye57.E57(str(path), mode="w")
    try:
        e57.write_scan_raw(data, name=Path(cloud.source).stem or "scan")
    finally:
        e57.close()


def _write_kitti(path: Path, cloud: PointCloud) -> None:
    inten = np.asarray(cloud.fields.get("intensity", np.zeros(len(cloud))), dtype=np.float32)
    out = np.empty((len(cloud), 4), dtype="<f4")
    out[:, :3] = cloud.xyz
    out[:, 3] = inten
    out.tofile(path)
