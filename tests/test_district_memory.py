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
