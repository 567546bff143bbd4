"""The driver's memory per phase (planner.district.memory.PhaseMemory).

Known answers: a phase that touches a 256 MiB buffer peaks at least 256 MiB above the RSS it
started from; after the buffer is freed the next phase's peak starts again from the RSS (the
reset), and a repeated phase keeps its largest peak.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

from planner.district.memory import PhaseMemory, _status_mb

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="VmHWM / clear_refs are Linux only"
)
BUF_MB = 256


def _touch(mb: int) -> np.ndarray:
    a = np.empty(mb * 2**20, np.uint8)
    a[::4096] = 1  # every page resident
    return a


def test_phase_peak_follows_the_phase_not_the_run():
    mem = PhaseMemory.start()
    assert mem.enabled
    base = _status_mb("VmRSS")
    assert base is not None
    buf = _touch(BUF_MB)
    del buf
    mem.mark("big")
    mem.mark("small")  # nothing allocated: the peak was reset to the RSS at "big"'s end
    assert mem.peak_mb["big"] >= base + BUF_MB - 1
    assert mem.peak_mb["small"] < mem.peak_mb["big"] - BUF_MB / 2
    for phase in ("big", "small"):
        assert 0 < mem.rss_mb[phase] <= mem.peak_mb[phase]
    assert mem.peak == mem.peak_mb["big"]


def test_repeated_phase_keeps_its_largest_peak():
    mem = PhaseMemory.start()
    buf = _touch(BUF_MB)
    del buf
    mem.mark("round")
    first = mem.peak_mb["round"]
    mem.mark("round")  # a cheap repeat does not lower it
    assert mem.peak_mb["round"] == first


def test_dask_streams_do_not_keep_the_tasks_they_sent(tmp_path):
    """The client and LocalCluster of start_client keep at most LOG_LENGTH sent batches per
    stream: after 40 rounds of 3 window-sized inputs the driver holds far fewer than the 120
    inputs Dask's default log (1 000 batches) keeps (the scheduler's unpickled copies)."""
    import gc

    from district_sites import CRS, write_row

    from planner.district.dask_run import LOG_LENGTH, map_tasks, start_client
    from planner.district.seams import WindowInput
    from planner.params import PlanParameters
    from planner.site.model import load_site

    params = PlanParameters(grid_step_m=2.0, max_range_m=30.0)
    site = load_site(write_row(tmp_path / "row.geojson"), crs=CRS, max_range_m=30.0)
    client, cluster = start_client(None, 1)
    try:
        for r in range(40):
            inputs = [
                WindowInput(3 * r + i, site, np.zeros((0, 2)), np.zeros(0, bool),
                            np.zeros((0, 2)), 0, params)
                for i in range(3)
            ]  # fmt: skip
            assert len(map_tasks(client, id, inputs, "test-window")) == 3
        del inputs
        gc.collect()
        alive = sum(isinstance(o, WindowInput) for o in gc.get_objects())
    finally:
        client.close()
        cluster.close()
    assert alive <= 3 * LOG_LENGTH < 120
