"""PCD files (planner.rehearsal.pcd): the numpy reader against open3d's reader on files open3d
wrote (ascii, binary), header checks, padding and multi-value fields, the binary writer, and the
binary_compressed fallback."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from planner.errors import InputFileError
from planner.rehearsal.cloud_io import _read_pcd_open3d, read_cloud, write_cloud
from planner.rehearsal.clouds import PointCloud
from planner.rehearsal.pcd import read_pcd_header


def _o3d_write(path: Path, n: int, *, ascii: bool, compressed: bool = False) -> None:
    import open3d as o3d

    rng = np.random.default_rng(5)
    pcd = o3d.t.geometry.PointCloud()
    pcd.point.positions = o3d.core.Tensor(rng.uniform(-50, 50, (n, 3)).astype(np.float32))
    pcd.point.intensity = o3d.core.Tensor(rng.uniform(0, 1, (n, 1)).astype(np.float32))
    pcd.point.ring = o3d.core.Tensor(rng.integers(0, 64, (n, 1)).astype(np.uint16))
    normals = rng.normal(size=(n, 3))
    pcd.point.normals = o3d.core.Tensor(
        (normals / np.linalg.norm(normals, axis=1, keepdims=True)).astype(np.float32)
    )
    assert o3d.t.io.write_point_cloud(str(path), pcd, write_ascii=ascii, compressed=compressed)


@pytest.mark.parametrize("ascii", [False, True])
def test_reader_matches_open3d_on_files_open3d_wrote(tmp_path: Path, ascii: bool) -> None:
    path = tmp_path / "o.pcd"
    _o3d_write(path, 3000, ascii=ascii)
    assert read_pcd_header(path).data == ("ascii" if ascii else "binary")
    ours, ref = read_cloud(path), _read_pcd_open3d(path)
    np.testing.assert_array_equal(ours.xyz, ref.xyz)
    assert set(ours.fields) == set(ref.fields) == {
        "intensity", "ring", "normal_x", "normal_y", "normal_z"
    }  # fmt: skip
    for k in ref.fields:
        assert ours.fields[k].dtype == ref.fields[k].dtype, k
        np.testing.assert_array_equal(ours.fields[k], ref.fields[k])


def test_binary_compressed_goes_through_open3d(tmp_path: Path) -> None:
    path = tmp_path / "c.pcd"
    _o3d_write(path, 500, ascii=False, compressed=True)
    assert read_pcd_header(path).data == "binary_compressed"
    assert len(read_cloud(path)) == 500


def test_written_pcd_round_trips_fields_and_map_coordinates(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    xyz = rng.uniform(-20, 20, (400, 3)) + [365_200.0, 5_621_000.0, 50.0]
    cloud = PointCloud(
        xyz,
        {
            "intensity": rng.uniform(0, 1, 400).astype(np.float32),
            "class id": rng.integers(0, 9, 400).astype(np.uint8),
            "t": rng.uniform(0, 1, 400),
            "label": np.array(["a"] * 400),  # text: dropped
        },
    )
    path = write_cloud(tmp_path / "w.pcd", cloud)
    head = read_pcd_header(path)
    assert head.fields == ("x", "y", "z", "intensity", "class_id", "t")
    assert head.dtype["x"] == np.dtype("<f8")  # large coordinates are written as double
    back = read_cloud(path)
    np.testing.assert_array_equal(back.xyz, xyz)
    np.testing.assert_array_equal(back.fields["class_id"], cloud.fields["class id"])
    assert back.fields["intensity"].dtype == np.float32
    # open3d reads what we wrote
    np.testing.assert_array_equal(_read_pcd_open3d(path).xyz, xyz)


def test_padding_counts_and_packed_float_rgb(tmp_path: Path) -> None:
    # By hand: x y z, a 4-byte padding field, a 3-value descriptor, rgb packed in a float.
    rgb = struct.unpack("<f", struct.pack("<I", (10 << 16) | (20 << 8) | 30))[0]
    rec = np.zeros(2, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("_pad", "u1", (4,)),
                             ("desc", "<f4", (3,)), ("rgb", "<f4")])  # fmt: skip
    rec["x"], rec["y"], rec["z"] = [1, 4], [2, 5], [3, 6]
    rec["desc"] = 7.0
    rec["rgb"] = rgb
    (tmp_path / "p.pcd").write_bytes(
        b"# by hand\nVERSION 0.7\nFIELDS x y z _ desc rgb\nSIZE 4 4 4 1 4 4\nTYPE F F F U F F\n"
        b"COUNT 1 1 1 4 3 1\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA binary\n"
        + rec.tobytes()
    )
    c = read_cloud(tmp_path / "p.pcd")
    np.testing.assert_array_equal(c.xyz, [[1, 2, 3], [4, 5, 6]])
    assert sorted(c.fields) == ["blue", "green", "red"]  # padding and descriptor dropped
    assert (c.fields["red"][1], c.fields["green"][1], c.fields["blue"][1]) == (10, 20, 30)


HEAD = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\n"


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("VERSION 0.7\nFIELDS x y z\n", "no DATA line"),
        (HEAD.replace("SIZE 4 4 4", "SIZE 4 4") + "POINTS 2\nDATA ascii\n", "same number"),
        (HEAD.replace("TYPE F F F", "TYPE F F Q") + "POINTS 2\nDATA ascii\n", "TYPE Q"),
        (HEAD.replace("FIELDS x y z", "FIELDS x y w") + "POINTS 2\nDATA ascii\n", "no 'z'"),
        (HEAD + "POINTS 3\nDATA ascii\n1 2 3\n4 5 6\n", "differs from WIDTH"),
        (HEAD + "POINTS 2\nDATA lzma\n", "DATA 'lzma'"),
        (HEAD.replace("WIDTH 2", "WIDTH two") + "DATA ascii\n", "WIDTH must hold integers"),
        (HEAD + "POINTS 2\nDATA ascii\n1 2 3\n4 5\n", "5 numbers, expected 2 points x 3"),
        (HEAD + "POINTS 2\nDATA ascii\n1 2 3\n4 five 6\n", "not a number"),
    ],
)
def test_malformed_files_say_what_is_wrong(tmp_path: Path, text: str, match: str) -> None:
    (tmp_path / "bad.pcd").write_text(text)
    with pytest.raises(InputFileError, match=match):
        read_cloud(tmp_path / "bad.pcd")
