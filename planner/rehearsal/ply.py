"""PLY files through plyfile: every element and property, header comments, triangle meshes.

:func:`read_ply` and :func:`write_ply` are the PLY layer under the point clouds
(:mod:`planner.rehearsal.cloud_io`) and the meshes (:mod:`planner.rehearsal.mesh3d`, whose files
carry ``comment crs ...`` / ``origin`` / ``kinds`` lines and per-face ``kind``, ``part`` and
colour properties). plyfile parses and checks the header and reads the data (memory-mapped for
binary files; triangle lists in one block through its ``known_list_len``); writing, plyfile
builds the header and the records go out as one numpy block each, because plyfile's own list
writer goes row by row (3 s instead of 10 ms for 200 000 triangles). ASCII PLY is parsed by
plyfile row by row too: about 7 s per 100 000 points (binary: milliseconds).
"""

from __future__ import annotations

from collections.abc import Mapping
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
