"""Point clouds in memory: PointCloud, rigid transforms, display down-sampling."""

from __future__ import annotations

import numpy as np
import pytest

from planner.errors import ParameterError
from planner.rehearsal.clouds import (
    PointCloud,
    apply_transform,
    display_indices,
    rotate,
    voxel_downsample_indices,
)


def test_point_cloud_validates_its_arrays() -> None:
    with pytest.raises(ParameterError, match="shape"):
        PointCloud(np.zeros((3, 2)))
    with pytest.raises(ParameterError, match="one value per point"):
        PointCloud(np.zeros((3, 3)), {"f": np.zeros(2)})
    c = PointCloud(np.arange(9.0).reshape(3, 3), {"i": np.array([1, 2, 3])}, crs="EPSG:32632")
    s = c.subset(np.array([True, False, True]))
    assert len(s) == 2 and s.fields["i"].tolist() == [1, 3] and s.crs == "EPSG:32632"
    with pytest.raises(TypeError):
        c.fields["j"] = np.zeros(3)  # type: ignore[index]  # the fields mapping is read-only


def test_voxel_downsample_keeps_one_point_per_occupied_voxel() -> None:
    rng = np.random.default_rng(3)
    xyz = rng.uniform(0, 10, (20_000, 3))
    idx = voxel_downsample_indices(xyz, 1.0)
    cells = np.floor((xyz - xyz.min(axis=0)) / 1.0).astype(int)
    n_cells = len(np.unique(cells, axis=0))
    assert len(idx) == n_cells
    assert len(np.unique(cells[idx], axis=0)) == n_cells  # one per voxel, every voxel
    assert np.all(np.diff(idx) > 0)
    with pytest.raises(ParameterError):
        voxel_downsample_indices(xyz, 0.0)


def test_display_indices_respects_the_budget() -> None:
    rng = np.random.default_rng(4)
    xyz = rng.uniform(0, 50, (200_000, 3))
    xyz[:, 2] = 0.0  # a surface, as scans are
    idx, voxel = display_indices(xyz, max_points=10_000)
    assert 0 < len(idx) <= 10_000 and voxel > 0
    small, v0 = display_indices(xyz[:100], max_points=10_000)
    assert len(small) == 100 and v0 == 0.0


def test_transforms() -> None:
    rng = np.random.default_rng(5)
    p = rng.normal(size=(50, 3))
    t = np.eye(4)
    c, s = np.cos(0.3), np.sin(0.3)
    t[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    t[:3, 3] = [1, 2, 3]
    np.testing.assert_allclose(apply_transform(t, p), p @ t[:3, :3].T + t[:3, 3])
    np.testing.assert_allclose(rotate(t[:3, :3], p), p @ t[:3, :3].T)
    with pytest.raises(ParameterError):
        apply_transform(np.eye(3), p)


def test_io_names_are_importable_from_clouds() -> None:
    from planner.rehearsal import cloud_io, clouds

    for name in ("read_cloud", "write_cloud", "read_ply", "write_ply", "CLOUD_SUFFIXES"):
        assert getattr(clouds, name) is getattr(cloud_io, name)
    with pytest.raises(AttributeError):
        _ = clouds.no_such_name  # type: ignore[attr-defined]
