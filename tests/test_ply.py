"""PLY elements through plyfile (planner.rehearsal.ply): the mesh layout, comments, byte order
and polygons of varying length."""

from __future__ import annotations

from pathlib import Path

import numpy as np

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
