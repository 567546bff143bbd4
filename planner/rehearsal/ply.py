"""PLY files through plyfile: every element and property, header comments, triangle meshes.

:func:`read_ply` and :func:`write_ply` are the PLY layer under the point clouds
(:mod:`planner.rehearsal.cloud_io`) and the meshes (:mod:`planner.rehearsal.mesh3d`, whose files
carry ``comment crs ...`` / ``origin`` / ``kinds`` lines and per-face ``kind``, ``part`` and
colour properties). plyfile parses and checks the header and reads the data (memory-mapped for
binary files; triangle lists in one block through its ``known_list_len``); writing, plyfile
builds the header and the records go out as one numpy block each, because plyfile's own list
writer goes row by row (3 s instead of 10 ms for 200 000 triangles). ASCII PLY, which plyfile
parses row by row (6.7 s per 100 000 points), is read here in one vectorised pass
(:func:`_read_ascii`: the header by a small parser, the body by ``numpy.fromstring``, each
element a reshaped block); only ASCII lists of varying length (polygons) still go to plyfile.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import plyfile
from numpy.typing import NDArray

from planner._files import atomic_open
from planner.errors import SiteFileError

#: numpy dtypes PLY can store (everything else is widened to one of these when writing).
_PLY_KINDS = frozenset(["i1", "u1", "i2", "u2", "i4", "u4", "f4", "f8"])


#: Triangle meshes: face lists of length 3 are memory-mapped in one go (plyfile's
#: ``known_list_len``); other list lengths fall back to plyfile's row-by-row reader.
_TRIANGLES = {"face": {"vertex_indices": 3, "vertex_index": 3}}


def read_ply(path: str | Path) -> tuple[dict[str, dict[str, NDArray[Any]]], list[str]]:
    """Read every element of a PLY file (ascii or binary) with plyfile.

    Returns
    -------
    elements : dict
        ``{element name: {property name: array}}`` in native byte order; scalar properties are
        arrays of shape (count,), list properties (e.g. ``face.vertex_indices``) are arrays of
        shape (count, k) when every list has the same length k (triangles), else object arrays.
    comments : list of str
        The header's ``comment`` lines, then its ``obj_info`` lines (without the keyword).

    Raises
    ------
    SiteFileError
        The file is not a PLY file, or its header or data is malformed or truncated.
    """
    path = Path(path)
    header = _ascii_header(path)
    if header is not None:
        fast = _read_ascii(path, header)
        if fast is not None:
            return fast
    try:
        try:
            ply = plyfile.PlyData.read(str(path), mmap="c", known_list_len=_TRIANGLES)
        except plyfile.PlyElementParseError as exc:
            if "unexpected list length" not in str(exc):
                raise
            ply = plyfile.PlyData.read(str(path), mmap=False)  # polygons of varying length
    except (plyfile.PlyParseError, ValueError) as exc:
        raise SiteFileError(f"{str(path)!r} is not a readable PLY file: {exc}.") from None
    out: dict[str, dict[str, NDArray[Any]]] = {}
    for el in ply.elements:
        out[el.name] = {p.name: _native(el.data[p.name]) for p in el.properties}
    return out, [*ply.comments, *ply.obj_info]


#: PLY scalar type names -> numpy dtypes.
_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_MAX_HEADER_BYTES = 1 << 20


@dataclass(frozen=True, slots=True)
class _AsciiHeader:
    """An ASCII PLY header: ``elements`` as (name, count, properties), a property being
    ``(name, dtype, None)`` or, for a list, ``(name, value dtype, count dtype)``."""

    elements: tuple[tuple[str, int, tuple[tuple[str, str, str | None], ...]], ...]
    comments: tuple[str, ...]
    offset: int


def _ascii_header(path: Path) -> _AsciiHeader | None:
    """The header of an ASCII PLY file; None for binary PLY or anything unusual (plyfile then
    reads, or rejects, the file with its own checks)."""
    with open(path, "rb") as fh:
        head = fh.read(_MAX_HEADER_BYTES)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        return None
    stop = head.find(b"\n", end)
    if stop < 0:
        return None
    lines = head[:end].decode("ascii", errors="replace").splitlines()
    if len(lines) < 2 or lines[1].split()[:2] != ["format", "ascii"]:
        return None
    elements: list[tuple[str, int, list[tuple[str, str, str | None]]]] = []
    comments: list[str] = []
    info: list[str] = []
    for line in lines[2:]:
        words = line.split()
        if not words:
            continue
        if words[0] in ("comment", "obj_info"):
            text = line.split(None, 1)[1] if len(words) > 1 else ""
            (comments if words[0] == "comment" else info).append(text)
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements:
            if len(words) == 3 and words[1] in _PLY_TYPES:
                elements[-1][2].append((words[2], _PLY_TYPES[words[1]], None))
            elif (len(words) == 5 and words[1] == "list" and words[2] in _PLY_TYPES
                  and words[3] in _PLY_TYPES):  # fmt: skip
                elements[-1][2].append((words[4], _PLY_TYPES[words[3]], _PLY_TYPES[words[2]]))
            else:
                return None
        else:
            return None
    return _AsciiHeader(
        tuple((n, c, tuple(p)) for n, c, p in elements), (*comments, *info), stop + 1
    )


def _row_width(
    values: NDArray[np.float64], at: int, props: tuple[tuple[str, str, str | None], ...]
) -> int:
    """Numbers in the element row starting at ``values[at]`` (lists: count + items)."""
    w = 0
    for _, _, count_dtype in props:
        if count_dtype is None:
            w += 1
        else:
            if at + w >= len(values):
                return -1
            w += 1 + int(values[at + w])
    return w


def _read_ascii(
    path: Path, header: _AsciiHeader
) -> tuple[dict[str, dict[str, NDArray[Any]]], list[str]] | None:
    """Every element of an ASCII PLY in one vectorised pass; None when a list property varies
    in length (plyfile's row-by-row reader then).

    Raises
    ------
    SiteFileError
        Not a number in the body, too few or too many numbers, a non-integer where the header
        says integer.
    """

    def bad(what: str) -> SiteFileError:
        return SiteFileError(f"{str(path)!r} is not a readable PLY file: {what}.")

    with open(path, "rb") as fh:
        fh.seek(header.offset)
        text = fh.read().decode("ascii", errors="replace")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy warns (and stops) at a token that is no number
        try:
            values = np.fromstring(text, dtype=np.float64, sep=" ")
        except (ValueError, DeprecationWarning):
            raise bad("the ASCII data hold something that is not a number") from None
    out: dict[str, dict[str, NDArray[Any]]] = {}
    at = 0
    for name, count, props in header.elements:
        width = _row_width(values, at, props) if count else 0
        has_list = any(cd is not None for _, _, cd in props)
        if has_list and (width < 0 or at + count * width > len(values)):
            return None  # lists of varying length (or a truncated list): plyfile decides
        if width < 0 or at + count * width > len(values):
            raise bad(f"element {name!r} is truncated ({len(values) - at} numbers left for "
                      f"{count} rows)")  # fmt: skip
        block = values[at : at + count * width].reshape(count, width)
        at += count * width
        cols: dict[str, NDArray[Any]] = {}
        c = 0
        for pname, dtype, count_dtype in props:
            if count_dtype is None:
                col = block[:, c]
                c += 1
            else:
                k = int(block[0, c]) if count else 0
                if count and np.any(block[:, c] != k):
                    return None  # lists of varying length: plyfile
                col = block[:, c + 1 : c + 1 + k]
                c += 1 + k
            if dtype[0] in "iu" and np.any(col != np.round(col)):
                raise bad(f"{name}.{pname} is declared {dtype} but holds non-integers")
            cols[pname] = col.astype(dtype)
        out[name] = cols
    if at != len(values):
        raise bad(f"{len(values) - at} numbers after the last element (the header's counts "
                  "do not match the data)")  # fmt: skip
    return out, list(header.comments)


def _native(column: NDArray[Any]) -> NDArray[Any]:
    """A plyfile column as an owned array in native byte order; uniform lists as (count, k)."""
    if column.dtype == object:
        lengths = {len(v) for v in column}
        if len(lengths) > 1:  # polygons of varying length: an object array of native arrays
            lists = np.empty(len(column), dtype=object)
            for i, v in enumerate(column):
                lists[i] = np.asarray(v, dtype=v.dtype.newbyteorder("="))
            return lists
        k = lengths.pop() if lengths else 0
        base = column[0].dtype if len(column) else np.dtype(np.int32)
        column = np.array([np.asarray(v) for v in column], dtype=base).reshape(len(column), k)
    return np.array(column, dtype=column.dtype.newbyteorder("="))


def storable(arr: NDArray[Any], *, widen_int: str = "i4") -> NDArray[Any] | None:
    """``arr`` as a little-endian dtype PLY (and PCD) can store, or None for non-numeric data.

    Booleans become ``uint8``, 64-bit integers 32-bit ones, other unsupported numbers
    ``float64`` (floats) or ``widen_int`` (integers).
    """
    a = np.asarray(arr)
    if a.dtype == np.bool_:
        a = a.astype(np.uint8)
    if a.dtype.kind not in "iuf":
        return None
    if a.dtype.kind in "iu" and a.dtype.itemsize == 8:
        a = a.astype(np.int32 if a.dtype.kind == "i" else np.uint32)
    if a.dtype.newbyteorder("=").str[1:] not in _PLY_KINDS:
        a = a.astype(np.float64 if a.dtype.kind == "f" else widen_int)
    return a.astype(a.dtype.newbyteorder("<"), copy=False)


def _record(columns: list[tuple[str, NDArray[Any]]], n: int) -> NDArray[Any]:
    rec = np.empty(n, dtype=[(name, a.dtype, a.shape[1:]) for name, a in columns])
    for name, a in columns:
        rec[name] = a
    return rec


def write_ply(
    path: str | Path,
    vertex: Mapping[str, NDArray[Any]],
    *,
    faces: NDArray[np.int64] | None = None,
    face_fields: Mapping[str, NDArray[Any]] | None = None,
    comments: tuple[str, ...] = (),
) -> Path:
    """Write a binary little-endian PLY (plyfile) with a vertex element and optional triangles.

    Parameters
    ----------
    vertex : mapping of str to ndarray, each shape (n,)
        Vertex properties in order (``x``, ``y``, ``z`` first), written with their dtypes
        (booleans as ``uchar``, 64-bit integers as 32-bit; non-numeric ones are dropped).
    faces : ndarray, shape (m, 3), optional
        Triangle vertex indices (written as ``list uchar int vertex_indices``).
    face_fields : mapping of str to ndarray, each shape (m,), optional
        Extra per-face scalar properties (e.g. ``red``, ``green``, ``blue``, ``kind``).
    comments : tuple of str
        Header comment lines (e.g. ``"crs EPSG:32632"``), ASCII without newlines.

    Returns
    -------
    Path
        The path written.
    """
    path = Path(path)
    vcols = [(name, a) for name, arr in vertex.items() if (a := storable(arr)) is not None]
    n = len(vcols[0][1]) if vcols else 0
    vrec = _record(vcols, n)
    elements = [plyfile.PlyElement.describe(vrec, "vertex")]
    frec = None
    if faces is not None:
        tri = np.asarray(faces, dtype="<i4").reshape(-1, 3)
        fcols = [("vertex_indices\nlen", np.full(len(tri), 3, dtype="u1")), ("vertex_indices", tri)]
        fcols += [
            (k, a) for k, arr in (face_fields or {}).items() if (a := storable(arr)) is not None
        ]
        frec = _record(fcols, len(tri))
        props = [plyfile.PlyListProperty("vertex_indices", "u1", "i4")]
        props += [plyfile.PlyProperty(k, a.dtype.str[1:]) for k, a in fcols[2:]]
        elements.append(plyfile.PlyElement("face", props, len(tri)))
    ply = plyfile.PlyData(elements, text=False, byte_order="<", comments=list(comments))
    # plyfile builds and checks the header; the records go out in one block each (module doc)
    with atomic_open(path, "wb", what="PLY file") as fh:  # planner._files: atomic
        fh.write(ply.header.encode("ascii") + b"\n")
        fh.write(vrec.tobytes())
        if frec is not None:
            fh.write(frec.tobytes())
    return path
