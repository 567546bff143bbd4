"""PLY elements (planner.rehearsal.ply): the mesh layout, comments, byte order, polygons of
varying length, and the vectorised ASCII reader against plyfile's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planner.errors import SiteFileError
from planner.rehearsal.ply import read_ply, storable, write_ply


def test_mesh_ply_header_faces_and_big_endian_polygons(tmp_path: Path) -> None:
    # The mesh layout mesh3d writes: CRS comments, triangles, per-face properties.
    path = write_ply(
        tmp_path / "m.ply",
        {"x": np.array([0.0, 1.0, 0.0, 1.0]), "y": np.array([0.0, 0, 1, 1]), "z": np.zeros(4)},
        faces=np.array([[0, 1, 2], [1, 3, 2]]),
        face_fields={"kind": np.array([1, 2], dtype=np.uint8), "part": np.array([5, -1])},
        comments=("crs EPSG:32632", "origin 1.000 2.000 0.000"),
    )
    text = path.read_bytes().split(b"end_header")[0].decode()
    assert "property list uchar int vertex_indices" in text
    assert "property int part" in text  # 64-bit ints are written as 32-bit
    elements, comments = read_ply(path)
    assert comments == ["crs EPSG:32632", "origin 1.000 2.000 0.000"]
    assert elements["face"]["vertex_indices"].tolist() == [[0, 1, 2], [1, 3, 2]]
    assert elements["face"]["kind"].tolist() == [1, 2]
    assert elements["face"]["part"].tolist() == [5, -1]
    assert elements["vertex"]["x"].dtype == np.float64
    # A big-endian polygon mesh (a quad and a triangle): lists of varying length.
    (tmp_path / "q.ply").write_bytes(
        b"ply\nformat binary_big_endian 1.0\nobj_info made by hand\nelement vertex 4\n"
        b"property float x\nproperty float y\nproperty float z\nelement face 2\n"
        b"property list uchar int vertex_indices\nend_header\n"
        + np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=">f4").tobytes()
        + b"\x04"
        + np.array([0, 1, 2, 3], dtype=">i4").tobytes()
        + b"\x03"
        + np.array([0, 2, 3], dtype=">i4").tobytes()
    )
    q, qc = read_ply(tmp_path / "q.ply")
    assert qc == ["made by hand"]
    idx = q["face"]["vertex_indices"]
    assert idx.dtype == object and [list(f) for f in idx] == [[0, 1, 2, 3], [0, 2, 3]]
    assert all(f.dtype.isnative for f in idx)
    assert q["vertex"]["y"].tolist() == [0, 0, 1, 1] and q["vertex"]["y"].dtype.isnative


def test_storable_widens_what_ply_cannot_hold() -> None:
    assert storable(np.array([True, False])).dtype == np.uint8
    assert storable(np.array([1, 2], dtype=np.int64)).dtype == np.dtype("<i4")
    assert storable(np.array([1.0], dtype=np.float16)).dtype == np.dtype("<f8")
    assert storable(np.array(["a"])) is None  # text is dropped, not written


def _plyfile_reference(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """plyfile's own (row-by-row) reading of every element, lists stacked."""
    import plyfile

    ply = plyfile.PlyData.read(str(path))
    out = {}
    for el in ply.elements:
        cols = {}
        for p in el.properties:
            col = el.data[p.name]
            cols[p.name] = np.array([np.asarray(v) for v in col]) if col.dtype == object else col
        out[el.name] = cols
    return out


def test_ascii_ply_reads_like_plyfile(tmp_path: Path) -> None:
    """The vectorised ASCII reader against plyfile's row-by-row one: every PLY scalar type, a
    triangle list, comments and obj_info, large coordinates."""
    import plyfile

    rng = np.random.default_rng(4)
    n = 300
    types = ["i1", "u1", "i2", "u2", "i4", "u4", "f4", "f8"]
    vert = np.empty(n, dtype=[(f"p_{t}", t) for t in types])
    for t in types:
        if t[0] == "f":
            vert[f"p_{t}"] = rng.uniform(-1, 1, n) * (365_000.0 if t == "f8" else 10.0)
        else:
            info = np.iinfo(t)
            vert[f"p_{t}"] = rng.integers(info.min, info.max, n, endpoint=True, dtype=t)
    faces = np.empty(40, dtype=[("vertex_indices", "O"), ("kind", "u1")])
    faces["vertex_indices"] = [rng.integers(0, n, 3).astype("i4") for _ in range(40)]
    faces["kind"] = rng.integers(0, 5, 40)
    path = tmp_path / "a.ply"
    plyfile.PlyData(
        [plyfile.PlyElement.describe(vert, "vertex"), plyfile.PlyElement.describe(faces, "face")],
        text=True,
        comments=["crs EPSG:32632", "two  spaces"],
        obj_info=["made by a test"],
    ).write(str(path))
    elements, comments = read_ply(path)
    assert comments == ["crs EPSG:32632", "two  spaces", "made by a test"]
    ref = _plyfile_reference(path)
    assert elements.keys() == ref.keys()
    for el, cols in ref.items():
        assert list(elements[el]) == list(cols)
        for name, want in cols.items():
            got = elements[el][name]
            assert got.dtype == want.dtype.newbyteorder("="), (el, name)
            np.testing.assert_array_equal(got, want)
    assert elements["face"]["vertex_indices"].shape == (40, 3)


def test_ascii_polygons_of_varying_length_fall_back_to_plyfile(tmp_path: Path) -> None:
    (tmp_path / "q.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
        "property float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n3 0 2 3\n"
    )
    q, _ = read_ply(tmp_path / "q.ply")
    assert [list(f) for f in q["face"]["vertex_indices"]] == [[0, 1, 2, 3], [0, 2, 3]]


@pytest.mark.parametrize(
    ("body", "match"),
    [
        ("1 2 3\n4 5\n", "truncated"),
        ("1 2 3\n4 5 6\n7\n", "1 numbers after the last element"),
        ("1 2 3\n4 x 6\n", "not a number"),
        ("1 2 3.5\n4 5 6\n", "holds non-integers"),
    ],
)
def test_malformed_ascii_ply_says_what_is_wrong(tmp_path: Path, body: str, match: str) -> None:
    (tmp_path / "b.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
        "property int z\nend_header\n" + body
    )
    with pytest.raises(SiteFileError, match=match):
        read_ply(tmp_path / "b.ply")
