"""Point-cloud files (cloud_io): PLY (plyfile; ASCII vectorised), PCD (numpy; compressed through
open3d), LAS/LAZ, E57, KITTI, XYZ; real files from ../shared/data and hand-made ones."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import data_path

from planner.errors import SiteFileError, SiteNotFoundError
from planner.rehearsal.cloud_io import read_cloud, read_ply, write_cloud
from planner.rehearsal.clouds import PointCloud


def _cloud(n: int = 500, big: bool = False, seed: int = 1) -> PointCloud:
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-20, 20, (n, 3))
    if big:
        xyz += [365_200.0, 5_621_000.0, 50.0]
    return PointCloud(
        xyz,
        {
            "intensity": rng.uniform(0, 1, n).astype(np.float32),
            "station": rng.integers(0, 7, n).astype(np.int32),
        },
        crs="EPSG:32632",
    )


def test_ply_and_pcd_copies_of_the_same_scan_read_identically() -> None:
    pairs = [
        ("small_gicp_target.ply", "fast_gicp_251370668.pcd"),
        ("small_gicp_source.ply", "fast_gicp_251371071.pcd"),
    ]
    for ply_name, pcd_name in pairs:
        ply = read_cloud(data_path("pointclouds", ply_name))
        pcd = read_cloud(data_path("pointclouds", pcd_name))
        assert len(ply) == len(pcd) > 60_000
        np.testing.assert_array_equal(ply.xyz, pcd.xyz)
        # CloudCompare's "scalar_intensity" is read as "intensity".
        np.testing.assert_array_equal(ply.fields["intensity"], pcd.fields["intensity"])
    assert len(read_cloud(data_path("pointclouds", "small_gicp_source.ply"))) == 69792


def test_laz_real_mobile_scan() -> None:
    c = read_cloud(data_path("pointclouds", "amsterdam_mls_run1_sidewalk_2386_9702.laz"))
    assert len(c) == 445_942
    assert c.crs is None  # the header has no CRS (documented in SOURCES.md)
    lo, hi = c.xyz.min(axis=0), c.xyz.max(axis=0)
    assert lo[0] > 119_299 and hi[0] < 119_351 and lo[1] > 485_099 and hi[1] < 485_151
    assert (
        read_cloud(
            data_path("pointclouds", "amsterdam_ahn3_als_2386_9702.laz"), crs="EPSG:28992"
        ).crs
        == "EPSG:28992"
    )


def test_e57_and_kitti_real_files() -> None:
    e = read_cloud(data_path("pointclouds", "pye57_pumpAVisualReferenceImage.e57"))
    assert len(e) == 155_201
    assert np.all(np.ptp(e.xyz, axis=0) < [5.0, 5.0, 4.0])
    k = read_cloud(data_path("pointclouds", "kitti_000008_mmdet3d.bin"))
    assert len(k) == 17_238
    assert 2.8 < k.xyz[:, 0].min() < 3.0 and 76.7 < k.xyz[:, 0].max() < 76.9
    assert "intensity" in k.fields


@pytest.mark.parametrize("suffix", [".ply", ".pcd", ".laz", ".las", ".e57", ".bin"])
def test_round_trip_keeps_map_coordinates(tmp_path: Path, suffix: str) -> None:
    c = _cloud(big=True)
    back = read_cloud(write_cloud(tmp_path / f"c{suffix}", c))
    assert len(back) == len(c)
    tol = {".laz": 1e-4, ".las": 1e-4, ".bin": 0.5}.get(suffix, 1e-9)  # .bin is float32
    np.testing.assert_allclose(back.xyz, c.xyz, atol=tol)
    if suffix in (".ply", ".pcd"):
        np.testing.assert_array_equal(back.fields["station"], c.fields["station"])
    if suffix == ".ply":
        assert back.crs == "EPSG:32632"


def test_small_coordinates_are_written_as_float32(tmp_path: Path) -> None:
    path = write_cloud(tmp_path / "s.ply", _cloud())
    elements, comments = read_ply(path)
    assert elements["vertex"]["x"].dtype == np.float32
    assert "crs EPSG:32632" in comments


def test_ascii_ply_and_pcd_and_xyz(tmp_path: Path) -> None:
    (tmp_path / "a.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
        "property float z\nproperty uchar red\nelement face 1\n"
        "property list uchar int vertex_indices\nend_header\n1 2 3 255\n4 5 6 0\n3 0 1 1\n"
    )
    a = read_cloud(tmp_path / "a.ply")
    np.testing.assert_allclose(a.xyz, [[1, 2, 3], [4, 5, 6]])
    assert a.fields["red"].tolist() == [255, 0]
    (tmp_path / "b.pcd").write_text(
        "VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
        "WIDTH 3\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 3\nDATA ascii\n"
        "1 2 3 9\nnan nan nan 0\n7 8 9 5\n"
    )
    b = read_cloud(tmp_path / "b.pcd")
    np.testing.assert_allclose(b.xyz, [[1, 2, 3], [7, 8, 9]])  # the no-return row is dropped
    (tmp_path / "c.xyz").write_text("x y z i\n1,2,3,4\n5,6,7,8\n")
    c = read_cloud(tmp_path / "c.xyz")
    np.testing.assert_allclose(c.xyz, [[1, 2, 3], [5, 6, 7]])


def test_errors_say_what_is_wrong(tmp_path: Path) -> None:
    with pytest.raises(SiteNotFoundError):
        read_cloud(tmp_path / "missing.ply")
    (tmp_path / "x.foo").write_text("1 2 3\n")
    with pytest.raises(SiteFileError, match="unknown suffix"):
        read_cloud(tmp_path / "x.foo")
    (tmp_path / "bad.ply").write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 9\n"
        b"property float x\nend_header\n\x00\x00"
    )
    with pytest.raises(SiteFileError):
        read_cloud(tmp_path / "bad.ply")
    (tmp_path / "odd.bin").write_bytes(b"\x00" * 10)
    with pytest.raises(SiteFileError, match="multiple of 16"):
        read_cloud(tmp_path / "odd.bin")


def test_pcd_colours_normals_and_field_types(tmp_path: Path) -> None:
    (tmp_path / "rgb.pcd").write_text(
        "VERSION 0.7\nFIELDS x y z rgb normal_x normal_y normal_z\nSIZE 4 4 4 4 4 4 4\n"
        "TYPE F F F U F F F\nCOUNT 1 1 1 1 1 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n"
        f"1 2 3 {(255 << 16) | (128 << 8) | 7} 0 0 1\n"
    )
    c = read_cloud(tmp_path / "rgb.pcd")
    assert (c.fields["red"][0], c.fields["green"][0], c.fields["blue"][0]) == (255, 128, 7)
    assert c.fields["normal_z"].tolist() == [1.0]
    mixed = PointCloud(
        np.arange(12.0).reshape(4, 3),
        {"flag": np.array([True, False, True, True]), "n": np.arange(4, dtype=np.int64)},
    )
    for suffix in (".ply", ".pcd"):
        back = read_cloud(write_cloud(tmp_path / f"mixed{suffix}", mixed))
        assert back.fields["flag"].tolist() == [1, 0, 1, 1]  # booleans are stored as uint8
        assert back.fields["n"].tolist() == [0, 1, 2, 3]
        np.testing.assert_array_equal(back.xyz, mixed.xyz)


def test_pcd_errors(tmp_path: Path) -> None:
    (tmp_path / "t.pcd").write_bytes(
        b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 9\nHEIGHT 1\n"
        b"POINTS 9\nDATA binary\n" + b"\x00" * 20
    )
    with pytest.raises(SiteFileError, match="not a readable PCD"):
        read_cloud(tmp_path / "t.pcd")
    # An empty cloud is written and read back as PCD (open3d wrote none) and as PLY.
    for suffix in (".pcd", ".ply"):
        empty = read_cloud(write_cloud(tmp_path / f"e{suffix}", PointCloud(np.zeros((0, 3)))))
        assert empty.xyz.shape == (0, 3)
