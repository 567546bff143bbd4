"""PCD (Point Cloud Library) v0.7 files: a small vectorised reader and a binary writer.

open3d's tensor reader took 0.91 s for 2 million points where a numpy read of the records takes
about a tenth (README, "Rehearsal" benchmarks): the common layouts are read here, and only
``DATA binary_compressed`` (LZF, column-major) still goes through open3d.

Layout (https://pointclouds.org/documentation/tutorials/pcd_file_format.html): ASCII header
lines ``VERSION``, ``FIELDS``, ``SIZE``, ``TYPE``, ``COUNT`` (optional, default 1), ``WIDTH``,
``HEIGHT``, ``VIEWPOINT``, ``POINTS``, then ``DATA ascii|binary|binary_compressed``; ``#`` lines
are comments. ``binary`` data are packed little-endian records (one per point, the fields in
order, no padding); ``ascii`` data are whitespace-separated numbers, one point per line. Fields
named ``_`` are padding.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.errors import InputFileError

#: (TYPE, SIZE) -> numpy dtype (little endian).
_TYPES = {
    ("F", 4): "<f4",
    ("F", 8): "<f8",
    ("I", 1): "i1",
    ("I", 2): "<i2",
    ("I", 4): "<i4",
    ("I", 8): "<i8",
    ("U", 1): "u1",
    ("U", 2): "<u2",
    ("U", 4): "<u4",
    ("U", 8): "<u8",
}
_MAX_HEADER_LINES = 64


@dataclass(frozen=True, slots=True)
class PcdHeader:
    """A parsed PCD header.

    Attributes
    ----------
    fields : tuple of str
        Field names in record order.
    dtype : numpy.dtype
        One record (a point): the fields with their types and counts, little endian.
    points : int
        Number of points (``WIDTH * HEIGHT``).
    data : str
        ``"ascii"``, ``"binary"`` or ``"binary_compressed"``.
    offset : int
        Byte offset of the data (just after the ``DATA`` line).
    """

    fields: tuple[str, ...]
    dtype: np.dtype[Any]
    points: int
    data: str
    offset: int


def _bad(path: Path, what: str) -> InputFileError:
    return InputFileError(
        f"{str(path)!r} is not a readable PCD file: {what}. Check the file (PCD v0.7: FIELDS, "
        "SIZE, TYPE, COUNT, WIDTH, HEIGHT, POINTS, DATA ascii|binary|binary_compressed)."
    )


def _ints(path: Path, key: str, values: list[str]) -> list[int]:
    try:
        out = [int(v) for v in values]
    except ValueError:
        raise _bad(path, f"{key} must hold integers, got {' '.join(values)!r}") from None
    if any(v < 0 for v in out):
        raise _bad(path, f"{key} must not be negative, got {' '.join(values)!r}")
    return out


def _header_lines(path: Path) -> tuple[dict[str, list[str]], int]:
    """The header's ``KEY values`` up to and including ``DATA``, and the data's byte offset."""
    keys: dict[str, list[str]] = {}
    with open(path, "rb") as fh:
        for _ in range(_MAX_HEADER_LINES):
            raw = fh.readline()
            if not raw:
                break
            line = raw.decode("ascii", errors="replace").strip()
            if not line or line.startswith("#"):
                continue
            key, *values = line.split()
            keys[key.upper()] = values
            if key.upper() == "DATA":
                return keys, fh.tell()
    raise _bad(path, "no DATA line in the header (not a PCD file, or truncated)")


def read_pcd_header(path: Path) -> PcdHeader:
    """Parse and check a PCD header.

    Raises
    ------
    InputFileError
        A missing or inconsistent header line, an unknown TYPE/SIZE, no x/y/z field.
    """
    keys, offset = _header_lines(path)
    for key in ("FIELDS", "SIZE", "TYPE", "WIDTH", "HEIGHT"):
        if key not in keys:
            raise _bad(path, f"the header has no {key} line")
    fields = tuple(keys["FIELDS"])
    sizes = _ints(path, "SIZE", keys["SIZE"])
    types = [t.upper() for t in keys["TYPE"]]
    counts = _ints(path, "COUNT", keys["COUNT"]) if "COUNT" in keys else [1] * len(fields)
    if not (len(fields) == len(sizes) == len(types) == len(counts)) or not fields:
        raise _bad(
            path,
            f"FIELDS ({len(fields)}), SIZE ({len(sizes)}), TYPE ({len(types)}) and COUNT "
            f"({len(counts)}) must list the same number of fields",
        )
    for axis in "xyz":
        if axis not in fields:
            raise _bad(path, f"no {axis!r} field (FIELDS {' '.join(fields)})")
    parts: list[tuple[str, str, tuple[int, ...]]] = []
    for i, (name, t, s, c) in enumerate(zip(fields, types, sizes, counts, strict=True)):
        if (t, s) not in _TYPES or c < 1:
            raise _bad(path, f"field {name!r} has TYPE {t} SIZE {s} COUNT {c}")
        # padding fields ("_") may repeat: give them unique names
        parts.append((name if name != "_" else f"_pad{i}", _TYPES[(t, s)], (c,) if c > 1 else ()))
    width = _ints(path, "WIDTH", keys["WIDTH"][:1])
    height = _ints(path, "HEIGHT", keys["HEIGHT"][:1])
    if not width or not height:
        raise _bad(path, "WIDTH and HEIGHT need a value")
    n = width[0] * height[0]
    if "POINTS" in keys and _ints(path, "POINTS", keys["POINTS"][:1]) != [n]:
        raise _bad(path, f"POINTS {keys['POINTS']} differs from WIDTH x HEIGHT = {n}")
    data = (keys["DATA"] or [""])[0].lower()
    if data not in ("ascii", "binary", "binary_compressed"):
        raise _bad(path, f"DATA {data!r} (use ascii, binary or binary_compressed)")
    return PcdHeader(fields, np.dtype(parts), n, data, offset)


def read_pcd_records(path: Path, header: PcdHeader) -> NDArray[Any]:
    """The records (structured array, shape (points,)) of an ``ascii`` or ``binary`` PCD.

    Raises
    ------
    InputFileError
        Truncated data, or ASCII data that are not numbers or not one row per point.
    """
    dt = header.dtype
    n = header.points
    if header.data == "binary":
        with open(path, "rb") as fh:
            fh.seek(header.offset)
            rec = np.fromfile(fh, dtype=dt, count=n)
        if len(rec) != n:
            raise _bad(path, f"the binary data hold {len(rec)} of {n} points (truncated)")
        return rec
    if header.data != "ascii":
        raise ValueError(f"read_pcd_records reads ascii or binary PCD, not {header.data}")
    with open(path, "rb") as fh:
        fh.seek(header.offset)
        text = fh.read().decode("ascii", errors="replace")
    per_point = sum(int(np.prod(dt[name].shape)) or 1 for name in dt.names or ())
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy warns (and stops) at a token that is no number
        try:
            values = np.fromstring(text, dtype=np.float64, sep=" ")
        except (ValueError, DeprecationWarning):
            raise _bad(path, "the ASCII data hold something that is not a number") from None
    if values.size != n * per_point:
        raise _bad(
            path,
            f"the ASCII data hold {values.size} numbers, expected {n} points x {per_point} "
            "values (truncated, or rows of the wrong length)",
        )
    table = values.reshape(n, per_point)
    rec = np.empty(n, dtype=dt)
    col = 0
    for name in dt.names or ():
        width = int(np.prod(dt[name].shape)) or 1
        block = table[:, col : col + width]
        rec[name] = block.reshape(rec[name].shape).astype(dt[name].base)
        col += width
    return rec


def pcd_fields(rec: NDArray[Any]) -> tuple[NDArray[np.float64], dict[str, NDArray[Any]]]:
    """Coordinates (float64, (n, 3)) and per-point fields of PCD records.

    ``rgb`` / ``rgba`` (packed, PCL's 0x00RRGGBB in a float or an unsigned int) become
    ``red``/``green``/``blue`` (uint8); other single-value fields keep their names and types;
    padding and multi-value fields (e.g. FPFH histograms) are dropped.
    """
    names = rec.dtype.names or ()
    xyz = np.column_stack([rec["x"], rec["y"], rec["z"]]).astype(np.float64)
    fields: dict[str, NDArray[Any]] = {}
    for name in names:
        if name in ("x", "y", "z") or name.startswith("_pad") or rec.dtype[name].shape:
            continue
        col = rec[name]
        if name in ("rgb", "rgba") and col.dtype.itemsize == 4:
            packed = np.ascontiguousarray(col).view(np.uint32)
            fields["red"] = ((packed >> 16) & 255).astype(np.uint8)
            fields["green"] = ((packed >> 8) & 255).astype(np.uint8)
            fields["blue"] = (packed & 255).astype(np.uint8)
        else:
            fields[name] = np.ascontiguousarray(col).astype(col.dtype.newbyteorder("="))
    return xyz, fields


def write_pcd_binary(
    path: Path, xyz: NDArray[np.float64], fields: dict[str, NDArray[Any]], coord_dtype: str
) -> None:
    """Write a ``DATA binary`` PCD: x, y, z as ``coord_dtype`` ("f4"/"f8") then ``fields``
    (numeric, little endian, one value per point) in order; the records as one block."""
    cols: list[tuple[str, NDArray[Any]]] = [
        (axis, np.asarray(xyz[:, i], dtype="<" + coord_dtype)) for i, axis in enumerate("xyz")
    ]
    cols += [(k, v) for k, v in fields.items() if k not in ("x", "y", "z")]
    rec = np.empty(len(xyz), dtype=[(k, v.dtype) for k, v in cols])
    for k, v in cols:
        rec[k] = v
    kinds = {"f": "F", "i": "I", "u": "U"}
    header = "\n".join(
        [
            "# .PCD v0.7 - Point Cloud Data file format",
            "VERSION 0.7",
            "FIELDS " + " ".join(k for k, _ in cols),
            "SIZE " + " ".join(str(v.dtype.itemsize) for _, v in cols),
            "TYPE " + " ".join(kinds[v.dtype.kind] for _, v in cols),
            "COUNT " + " ".join("1" for _ in cols),
            f"WIDTH {len(xyz)}",
            "HEIGHT 1",
            "VIEWPOINT 0 0 0 1 0 0 0",
            f"POINTS {len(xyz)}",
            "DATA binary",
        ]
    )
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii") + b"\n")
        fh.write(rec.tobytes())
