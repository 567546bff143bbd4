"""Point clouds: read and write PLY, PCD, LAS/LAZ, E57, KITTI ``.bin`` and ASCII XYZ.

Every reader returns a :class:`PointCloud`: float64 coordinates in metres (in the file's frame,
e.g. a scanner's own frame or a map CRS) plus the per-point scalar fields the file carries
(``intensity``, ``red``/``green``/``blue``, ``classification``, ``station``, ...). Points whose
coordinates are not finite (the "no return" cells of organised PCD/E57 scans) are dropped.

Formats
-------
- **PLY** (ascii, binary little/big endian): the ``vertex`` element's scalar properties; a
  ``comment crs EPSG:xxxx`` header line (written by :func:`write_cloud`) gives the CRS.
  CloudCompare's ``scalar_`` prefix is removed (``scalar_intensity`` -> ``intensity``).
- **PCD** v0.7 (ascii, binary, binary_compressed).
- **LAS/LAZ** through laspy (LAZ with the lazrs backend); the CRS from the header's WKT/GeoTIFF
  keys when present.
- **E57** through pye57: every scan, each transformed by its pose into the file's frame.
- **KITTI** ``.bin``: raw float32 records ``x, y, z, intensity``.
- **XYZ** (``.xyz``, ``.txt``, ``.csv``): whitespace or comma separated ``x y z [more...]``.

Large map coordinates (UTM, RD) are kept in float64 everywhere here; PLY/PCD are written as
``double`` when any coordinate exceeds :data:`FLOAT32_SAFE_M`, so nothing loses precision.

For display, :func:`voxel_downsample_indices` and :func:`display_indices` pick one point per
voxel (the full cloud stays for computation).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner._files import atomic_open, write_with
from planner.errors import ParameterError, SiteFileError, SiteNotFoundError

#: Coordinates up to this magnitude (metres) are written as float32 (about 0.5 mm resolution at
#: 4 km); beyond it PLY/PCD coordinates are written as float64.
FLOAT32_SAFE_M = 4096.0
#: File suffixes :func:`read_cloud` understands.
CLOUD_SUFFIXES = (".ply", ".pcd", ".las", ".laz", ".e57", ".bin", ".xyz", ".txt", ".csv")

_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
_PLY_NAMES = {
    np.dtype("i1"): "char",
    np.dtype("u1"): "uchar",
    np.dtype("i2"): "short",
    np.dtype("u2"): "ushort",
    np.dtype("i4"): "int",
    np.dtype("u4"): "uint",
    np.dtype("f4"): "float",
    np.dtype("f8"): "double",
}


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

    def subset(self, index: NDArray[Any]) -> PointCloud:
        """The points selected by ``index`` (integer indices or a boolean mask), same fields."""
        index = np.asarray(index)
        return PointCloud(
            self.xyz[index],
            {k: v[index] for k, v in self.fields.items()},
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
    readers = {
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


@dataclass(frozen=True, slots=True)
class _PlyElement:
    name: str
    count: int
    props: tuple[tuple[str, str, str | None], ...]  # (name, dtype, list count dtype or None)


def _parse_ply_header(data: bytes, where: str) -> tuple[str, list[_PlyElement], list[str], int]:
    if not data.startswith(b"ply"):
        raise SiteFileError(f"{where!r} is not a PLY file (it does not start with 'ply').")
    end = data.find(b"end_header")
    if end < 0:
        raise SiteFileError(f"{where!r}: PLY header has no end_header line.")
    nl = data.find(b"\n", end)
    body_start = len(data) if nl < 0 else nl + 1
    lines = data[:end].decode("ascii", errors="replace").splitlines()
    fmt = ""
    elements: list[_PlyElement] = []
    comments: list[str] = []
    current: list[Any] | None = None
    for line in lines[1:]:
        parts = line.split()
        if not parts:
            continue
        key = parts[0]
        if key == "format":
            fmt = parts[1]
        elif key in ("comment", "obj_info"):
            comments.append(line.partition(" ")[2])
        elif key == "element":
            current = [parts[1], int(parts[2]), []]
            elements.append(current)  # type: ignore[arg-type]
        elif key == "property":
            if current is None:
                raise SiteFileError(f"{where!r}: PLY property before any element.")
            if parts[1] == "list":
                current[2].append(
                    (parts[4], _ply_type(parts[3], where), _ply_type(parts[2], where))
                )
            else:
                current[2].append((parts[2], _ply_type(parts[1], where), None))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise SiteFileError(f"{where!r}: unknown PLY format {fmt!r}.")
    return (
        fmt,
        [_PlyElement(e[0], e[1], tuple(e[2])) for e in elements],  # type: ignore[index]
        comments,
        body_start,
    )


def _ply_type(name: str, where: str) -> str:
    if name not in _PLY_TYPES:
        raise SiteFileError(f"{where!r}: unknown PLY property type {name!r}.")
    return _PLY_TYPES[name]


def read_ply(path: str | Path) -> tuple[dict[str, dict[str, NDArray[Any]]], list[str]]:
    """Read every element of a PLY file.

    Returns
    -------
    elements : dict
        ``{element name: {property name: array}}``; scalar properties are arrays of shape
        (count,), list properties (e.g. ``face.vertex_indices``) are arrays of shape
        (count, k) when every list has the same length k (triangles), else object arrays.
    comments : list of str
        The header's comment lines.
    """
    path = Path(path)
    data = path.read_bytes()
    fmt, elements, comments, pos = _parse_ply_header(data, str(path))
    out: dict[str, dict[str, NDArray[Any]]] = {}
    if fmt == "ascii":
        text_lines = data[pos:].decode("ascii", errors="replace").splitlines()
        row = 0
        for el in elements:
            rows = text_lines[row : row + el.count]
            row += el.count
            out[el.name] = _ply_ascii_element(el, rows, str(path))
        return out, comments
    endian = "<" if fmt == "binary_little_endian" else ">"
    for el in elements:
        if all(p[2] is None for p in el.props):
            dt = np.dtype([(p[0], endian + p[1]) for p in el.props])
            nbytes = dt.itemsize * el.count
            if pos + nbytes > len(data):
                raise SiteFileError(f"{str(path)!r}: PLY element {el.name!r} is truncated.")
            arr = np.frombuffer(data, dtype=dt, count=el.count, offset=pos)
            pos += nbytes
            out[el.name] = {
                p[0]: arr[p[0]].astype(arr[p[0]].dtype.newbyteorder("=")) for p in el.props
            }
        else:
            values, pos = _ply_binary_list_element(el, data, pos, endian, str(path))
            out[el.name] = values
    return out, comments


def _ply_ascii_element(el: _PlyElement, rows: list[str], where: str) -> dict[str, NDArray[Any]]:
    if len(rows) < el.count:
        raise SiteFileError(f"{where!r}: PLY element {el.name!r} is truncated.")
    if all(p[2] is None for p in el.props):
        if el.count == 0:
            return {p[0]: np.zeros(0, dtype=p[1]) for p in el.props}
        table = np.array(" ".join(rows).split(), dtype=np.float64).reshape(el.count, -1)
        return {p[0]: table[:, i].astype(p[1]) for i, p in enumerate(el.props)}
    # Lists: parse row by row (faces of ascii PLY; not a hot path).
    cols: dict[str, list[Any]] = {p[0]: [] for p in el.props}
    for line in rows:
        tok = line.split()
        k = 0
        for name, dt, cdt in el.props:
            if cdt is None:
                cols[name].append(float(tok[k]))
                k += 1
            else:
                n = int(tok[k])
                cols[name].append(np.array(tok[k + 1 : k + 1 + n], dtype=dt))
                k += 1 + n
    return {
        name: _stack_lists(vals, dt, cdt)
        for (name, dt, cdt), vals in zip(el.props, cols.values(), strict=True)
    }


def _stack_lists(vals: list[Any], dt: str, cdt: str | None) -> NDArray[Any]:
    if cdt is None:
        return np.asarray(vals, dtype=dt)
    lengths = {len(v) for v in vals}
    if len(lengths) <= 1:
        k = lengths.pop() if lengths else 0
        return np.asarray(vals, dtype=dt).reshape(len(vals), k)
    return np.array(vals, dtype=object)


def _ply_binary_list_element(
    el: _PlyElement, data: bytes, pos: int, endian: str, where: str
) -> tuple[dict[str, NDArray[Any]], int]:
    # Fast path: every list has the length of the first record (triangle meshes).
    if el.count == 0:
        return {p[0]: np.zeros((0, 0) if p[2] else 0, dtype=p[1]) for p in el.props}, pos
    fields = []
    off = pos
    for name, dt, cdt in el.props:
        if cdt is None:
            fields.append((name, endian + dt))
            off += np.dtype(dt).itemsize
        else:
            k = int(np.frombuffer(data, dtype=endian + cdt, count=1, offset=off)[0])
            fields.append((name + "__n", endian + cdt))
            fields.append((name, endian + dt, (k,)))
            off += np.dtype(cdt).itemsize + k * np.dtype(dt).itemsize
    dt_rec = np.dtype(fields)
    nbytes = dt_rec.itemsize * el.count
    if pos + nbytes <= len(data):
        arr = np.frombuffer(data, dtype=dt_rec, count=el.count, offset=pos)
        k_ok = all(
            (arr[name + "__n"] == arr.dtype[name].shape[0]).all()
            for name, _, cdt in el.props
            if cdt is not None
        )
        if k_ok:
            out = {}
            for name, _, _ in el.props:
                a = arr[name]
                out[name] = a.astype(a.dtype.base.newbyteorder("="))
            return out, pos + nbytes
    # Slow path: lists of varying length (polygon meshes).
    cols: dict[str, list[Any]] = {p[0]: [] for p in el.props}
    for _ in range(el.count):
        for name, dt, cdt in el.props:
            if cdt is None:
                v = np.frombuffer(data, dtype=endian + dt, count=1, offset=pos)[0]
                pos += np.dtype(dt).itemsize
                cols[name].append(v)
            else:
                n = int(np.frombuffer(data, dtype=endian + cdt, count=1, offset=pos)[0])
                pos += np.dtype(cdt).itemsize
                cols[name].append(np.frombuffer(data, dtype=endian + dt, count=n, offset=pos))
                pos += n * np.dtype(dt).itemsize
    if pos > len(data):
        raise SiteFileError(f"{where!r}: PLY element {el.name!r} is truncated.")
    return {
        name: _stack_lists(vals, dt, cdt)
        for (name, dt, cdt), vals in zip(el.props, cols.values(), strict=True)
    }, pos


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


_PCD_TYPES = {
    ("F", 4): "f4",
    ("F", 8): "f8",
    ("I", 1): "i1",
    ("I", 2): "i2",
    ("I", 4): "i4",
    ("I", 8): "i8",
    ("U", 1): "u1",
    ("U", 2): "u2",
    ("U", 4): "u4",
    ("U", 8): "u8",
}


def _read_pcd(path: Path) -> PointCloud:
    data = path.read_bytes()
    header: dict[str, list[str]] = {}
    pos = 0
    while True:
        nl = data.find(b"\n", pos)
        if nl < 0:
            raise SiteFileError(f"{str(path)!r}: PCD header has no DATA line.")
        line = data[pos:nl].decode("ascii", errors="replace").strip()
        pos = nl + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            break
    try:
        names = header["FIELDS"]
        sizes = [int(s) for s in header["SIZE"]]
        types = header["TYPE"]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(names))]
        n = int(header.get("POINTS", [str(int(header["WIDTH"][0]) * int(header["HEIGHT"][0]))])[0])
        kind = header["DATA"][0].lower()
    except (KeyError, ValueError, IndexError) as exc:
        raise SiteFileError(f"{str(path)!r}: malformed PCD header ({exc}).") from None
    dts = []
    for name, s, t, c in zip(names, sizes, types, counts, strict=True):
        if (t.upper(), s) not in _PCD_TYPES:
            raise SiteFileError(f"{str(path)!r}: unsupported PCD field type {t}{s} for {name!r}.")
        dts.append((name, _PCD_TYPES[(t.upper(), s)], c))
    if kind == "ascii":
        table = np.array(data[pos:].decode("ascii").split(), dtype=np.float64)
        width = sum(c for _, _, c in dts)
        table = table[: n * width].reshape(n, width)
        cols: dict[str, NDArray[Any]] = {}
        k = 0
        for name, dt, c in dts:
            cols[name] = table[:, k].astype(dt)
            k += c
    elif kind == "binary":
        rec = np.dtype([(nm, "<" + dt, (c,)) if c > 1 else (nm, "<" + dt) for nm, dt, c in dts])
        arr = np.frombuffer(data, dtype=rec, count=n, offset=pos)
        cols = {nm: np.array(arr[nm] if c == 1 else arr[nm][:, 0]) for nm, _, c in dts}
    elif kind == "binary_compressed":
        return _read_pcd_compressed(path)
    else:
        raise SiteFileError(f"{str(path)!r}: unknown PCD DATA kind {kind!r}.")
    for axis in "xyz":
        if axis not in cols:
            raise SiteFileError(f"{str(path)!r}: the PCD file has no {axis!r} field.")
    xyz = np.stack([cols["x"], cols["y"], cols["z"]], axis=1).astype(np.float64)
    fields = {k: v for k, v in cols.items() if k not in ("x", "y", "z", "_")}
    if "rgb" in fields and fields["rgb"].dtype.itemsize == 4:
        packed = fields.pop("rgb").view(np.uint32)
        fields["red"] = ((packed >> 16) & 255).astype(np.uint8)
        fields["green"] = ((packed >> 8) & 255).astype(np.uint8)
        fields["blue"] = (packed & 255).astype(np.uint8)
    return PointCloud(xyz, fields, source=str(path))


def _read_pcd_compressed(path: Path) -> PointCloud:
    import open3d as o3d  # LZF-compressed PCD: open3d decodes it

    pcd = o3d.t.io.read_point_cloud(str(path))
    xyz = pcd.point.positions.numpy().astype(np.float64)
    fields = {}
    for key in pcd.point:
        if key in ("positions", "normals"):
            continue
        arr = pcd.point[key].numpy()
        if arr.ndim == 2 and arr.shape[1] == 1:
            fields[key] = arr[:, 0]
        elif key == "colors" and arr.ndim == 2:
            scale = 255.0 if arr.dtype.kind == "f" else 1.0
            for i, c in enumerate(("red", "green", "blue")):
                fields[c] = np.clip(arr[:, i] * scale, 0, 255).astype(np.uint8)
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
    format cannot carry (e.g. anything but intensity in KITTI ``.bin``) are dropped.

    Returns
    -------
    Path
        The path written.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    writers = {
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
    # Written to a temporary file with the same suffix, then renamed over ``path``: a failed or
    # interrupted write leaves the previous file untouched (planner._files).
    return write_with(path, lambda tmp: writers[suffix](tmp, cloud), what="point cloud")


def _coord_dtype(xyz: NDArray[np.float64]) -> str:
    if len(xyz) and float(np.abs(xyz).max()) > FLOAT32_SAFE_M:
        return "f8"
    return "f4"


def write_ply(
    path: str | Path,
    vertex: Mapping[str, NDArray[Any]],
    *,
    faces: NDArray[np.int64] | None = None,
    face_fields: Mapping[str, NDArray[Any]] | None = None,
    comments: tuple[str, ...] = (),
) -> Path:
    """Write a binary little-endian PLY with a vertex element and optional triangle faces.

    Parameters
    ----------
    vertex : mapping of str to ndarray, each shape (n,)
        Vertex properties in order (``x``, ``y``, ``z`` first), written with their dtypes.
    faces : ndarray, shape (m, 3), optional
        Triangle vertex indices (written as ``list uchar int vertex_indices``).
    face_fields : mapping of str to ndarray, each shape (m,), optional
        Extra per-face scalar properties (e.g. ``red``, ``green``, ``blue``, ``kind``).
    comments : tuple of str
        Header comment lines (e.g. ``"crs EPSG:32632"``).
    """
    path = Path(path)
    n = len(next(iter(vertex.values())))
    lines = ["ply", "format binary_little_endian 1.0"]
    lines += [f"comment {c}" for c in comments]
    lines.append(f"element vertex {n}")
    vcols = []
    for name, arr in vertex.items():
        a = np.ascontiguousarray(arr)
        if a.dtype == np.bool_:
            a = a.astype(np.uint8)
        if a.dtype.kind in "iu" and a.dtype.itemsize == 8:
            a = a.astype(np.int32 if a.dtype.kind == "i" else np.uint32)
        if a.dtype.newbyteorder("=") not in _PLY_NAMES:
            a = a.astype(np.float64)
        vcols.append((name, a))
        lines.append(f"property {_PLY_NAMES[a.dtype.newbyteorder('=')]} {name}")
    fcols = []
    if faces is not None:
        faces = np.asarray(faces)
        lines.append(f"element face {len(faces)}")
        lines.append("property list uchar int vertex_indices")
        for name, arr in (face_fields or {}).items():
            a = np.ascontiguousarray(arr)
            if a.dtype.newbyteorder("=") not in _PLY_NAMES:
                a = a.astype(np.int32 if a.dtype.kind in "iub" else np.float64)
            fcols.append((name, a))
            lines.append(f"property {_PLY_NAMES[a.dtype.newbyteorder('=')]} {name}")
    lines.append("end_header")
    vrec = np.empty(n, dtype=[(nm, "<" + a.dtype.str[1:]) for nm, a in vcols])
    for nm, a in vcols:
        vrec[nm] = a
    with atomic_open(path, "wb", what="PLY file") as fh:
        fh.write(("\n".join(lines) + "\n").encode("ascii"))
        fh.write(vrec.tobytes())
        if faces is not None:
            dt = [("n", "u1"), ("idx", "<i4", (3,))] + [
                (nm, "<" + a.dtype.str[1:]) for nm, a in fcols
            ]
            frec = np.empty(len(faces), dtype=dt)
            frec["n"] = 3
            frec["idx"] = faces
            for nm, a in fcols:
                frec[nm] = a
            fh.write(frec.tobytes())
    return path


def _write_ply_cloud(path: Path, cloud: PointCloud) -> None:
    dt = _coord_dtype(cloud.xyz)
    vertex = {
        "x": cloud.xyz[:, 0].astype(dt),
        "y": cloud.xyz[:, 1].astype(dt),
        "z": cloud.xyz[:, 2].astype(dt),
    }
    vertex.update(cloud.fields)
    comments = ("generated by planner (scan-planning workbench)",)
    if cloud.crs:
        comments += (f"crs {cloud.crs}",)
    write_ply(path, vertex, comments=comments)


def _write_pcd(path: Path, cloud: PointCloud) -> None:
    dt = _coord_dtype(cloud.xyz)
    cols = [
        ("x", cloud.xyz[:, 0].astype(dt)),
        ("y", cloud.xyz[:, 1].astype(dt)),
        ("z", cloud.xyz[:, 2].astype(dt)),
    ]
    for name, arr in cloud.fields.items():
        a = np.asarray(arr)
        if a.dtype == np.bool_:
            a = a.astype(np.uint8)
        cols.append((name, a))
    kinds = {"f": "F", "i": "I", "u": "U"}
    header = [
        "# .PCD v0.7 - Point Cloud Data file format",
        "VERSION 0.7",
        "FIELDS " + " ".join(nm for nm, _ in cols),
        "SIZE " + " ".join(str(a.dtype.itemsize) for _, a in cols),
        "TYPE " + " ".join(kinds[a.dtype.kind] for _, a in cols),
        "COUNT " + " ".join("1" for _ in cols),
        f"WIDTH {len(cloud)}",
        "HEIGHT 1",
        "VIEWPOINT 0 0 0 1 0 0 0",
        f"POINTS {len(cloud)}",
        "DATA binary",
    ]
    rec = np.empty(len(cloud), dtype=[(nm, "<" + a.dtype.str[1:]) for nm, a in cols])
    for nm, a in cols:
        rec[nm] = a
    with open(path, "wb") as fh:  # a temporary path: write_cloud replaces the target
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(rec.tobytes())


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
