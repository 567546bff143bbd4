"""Benchmark of the point-cloud file I/O (``planner.rehearsal.cloud_io``; issue 13).

Run: ``.venv/bin/python bench/bench_cloud_io.py [--points 2000000] [--ascii-points 100000]``.
Prints a Markdown table: format, points, read s (``read_cloud``), the library reader it
replaced (open3d's tensor PCD reader, plyfile for PLY), write s (``write_cloud``; ASCII files
are written by numpy / open3d, as write_cloud writes no ASCII). Best of ``--repeat`` runs
(the ASCII PLY's plyfile read: one run).

The cloud: uniform random points in a 40 m cube shifted to UTM-size coordinates (float64
coordinates), a float32 intensity and an int32 station field.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import numpy as np
from _common import table, timed

from planner.rehearsal.cloud_io import _read_pcd_open3d, read_cloud, write_cloud
from planner.rehearsal.clouds import PointCloud


def _cloud(n: int, big: bool) -> PointCloud:
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-20, 20, (n, 3)) + (np.array([365_200.0, 5_621_000.0, 50.0]) if big else 0)
    return PointCloud(
        xyz,
        {
            "intensity": rng.uniform(0, 1, n).astype(np.float32),
            "station": rng.integers(0, 7, n).astype(np.int32),
        },
    )


def _plyfile_read(path: Path) -> None:
    import plyfile

    plyfile.PlyData.read(str(path))["vertex"].data.copy()


def _write_ascii_ply(path: Path, cloud: PointCloud) -> None:
    """An ASCII PLY as plyfile would write it (plyfile's own text writer takes minutes)."""
    head = (
        f"ply\nformat ascii 1.0\ncomment bench\nelement vertex {len(cloud)}\nproperty double x\n"
        "property double y\nproperty double z\nproperty float intensity\nproperty int station\n"
        "end_header\n"
    )
    table_ = np.column_stack([cloud.xyz, cloud.fields["intensity"], cloud.fields["station"]])
    with open(path, "w") as fh:
        fh.write(head)
        np.savetxt(fh, table_, fmt=["%.17g", "%.17g", "%.17g", "%.9g", "%d"])


def _write_o3d_pcd(path: Path, cloud: PointCloud, *, ascii: bool, compressed: bool) -> None:
    import open3d as o3d

    pcd = o3d.t.geometry.PointCloud()
    pcd.point.positions = o3d.core.Tensor(np.ascontiguousarray(cloud.xyz))
    for k, v in cloud.fields.items():
        pcd.point[k] = o3d.core.Tensor(np.ascontiguousarray(v[:, None]))
    o3d.t.io.write_point_cloud(str(path), pcd, write_ascii=ascii, compressed=compressed)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=2_000_000, help="binary files")
    ap.add_argument("--ascii-points", type=int, default=100_000, help="ASCII files")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    big = _cloud(args.points, big=True)
    small = _cloud(args.ascii_points, big=True)
    rows = []
    r = args.repeat
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        for suffix in (".ply", ".pcd", ".laz", ".bin"):
            path = d / f"big{suffix}"
            _, t_w = timed(lambda p=path: write_cloud(p, big), r)
            back, t_r = timed(lambda p=path: read_cloud(p), r)
            assert len(back) == len(big)
            ref = "-"
            if suffix == ".pcd":
                o3d_back, t_ref = timed(lambda p=path: _read_pcd_open3d(p), r)
                assert np.array_equal(o3d_back.xyz, back.xyz)
                ref = f"{t_ref:.3f} (open3d)"
            if suffix == ".ply":
                _, t_ref = timed(lambda p=path: _plyfile_read(p), r)
                ref = f"{t_ref:.3f} (plyfile)"
            rows.append((f"{suffix[1:].upper()} binary", f"{len(big):,}", f"{t_r:.3f}", ref,
                         f"{t_w:.3f}"))  # fmt: skip
        path = d / "big_c.pcd"
        _, t_w = timed(lambda: _write_o3d_pcd(path, big, ascii=False, compressed=True), 1)
        back, t_r = timed(lambda: read_cloud(path), r)
        assert len(back) == len(big)
        rows.append(("PCD binary_compressed (open3d)", f"{len(big):,}", f"{t_r:.3f}", "same",
                     f"{t_w:.3f} (open3d)"))  # fmt: skip
        path = d / "a.ply"
        _, t_w = timed(lambda: _write_ascii_ply(path, small), 1)
        back, t_r = timed(lambda: read_cloud(path), r)
        np.testing.assert_allclose(back.xyz, small.xyz, rtol=1e-12)
        _, t_ref = timed(lambda: _plyfile_read(path), 1)
        rows.append(("PLY ascii", f"{len(small):,}", f"{t_r:.3f}", f"{t_ref:.3f} (plyfile)",
                     f"{t_w:.3f} (np.savetxt)"))  # fmt: skip
        path = d / "a.pcd"
        _, t_w = timed(lambda: _write_o3d_pcd(path, small, ascii=True, compressed=False), 1)
        back, t_r = timed(lambda: read_cloud(path), r)
        _, t_ref = timed(lambda: _read_pcd_open3d(path), r)
        rows.append(("PCD ascii", f"{len(small):,}", f"{t_r:.3f}", f"{t_ref:.3f} (open3d)",
                     f"{t_w:.3f} (open3d)"))  # fmt: skip
    load = os.getloadavg()
    print(f"best of {r}; load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}\n")
    print(table(["format", "points", "read s", "read s, library reader", "write s"], rows))


if __name__ == "__main__":
    main()
