"""The driver's memory per phase of :func:`planner.district.plan.plan_district`.

:class:`PhaseMemory` reads this process's peak resident set (Linux ``VmHWM``) and current
resident set (``VmRSS``) at each phase boundary and then resets the peak
(``/proc/self/clear_refs``), so each phase's figure is that phase's own peak, not the run's so
far. The plan reports them as ``solver.driver_peak_mb`` and ``solver.driver_rss_mb`` (MiB, one
entry per phase; a phase that runs repeatedly, such as a seam-window round, keeps its largest
value). Elsewhere than Linux both are empty.
"""

from __future__ import annotations

from dataclasses import dataclass, field


def _status_mb(key: str) -> float | None:
    """``key`` (e.g. ``"VmHWM"``) of ``/proc/self/status``, MiB; None where unavailable."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    return None


def _reset_peak() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")  # VmHWM := VmRSS
    except OSError:
        return False
    return True


@dataclass(slots=True)
class PhaseMemory:
    """Per-phase peak and end-of-phase resident set of this process (one run's recorder).

    Attributes
    ----------
    peak_mb : dict of str to float
        Phase name -> peak RSS during the phase (``VmHWM`` since the previous boundary), MiB.
    rss_mb : dict of str to float
        Phase name -> RSS at the end of the phase (what the process still holds; max over
        repeats), MiB.
    enabled : bool
        False where ``VmHWM`` cannot be read and reset (then nothing is recorded).
    """

    peak_mb: dict[str, float] = field(default_factory=dict)
    rss_mb: dict[str, float] = field(default_factory=dict)
    enabled: bool = True

    @classmethod
    def start(cls) -> PhaseMemory:
        """A recorder whose first phase starts now (resets the peak)."""
        return cls(enabled=_reset_peak() and _status_mb("VmHWM") is not None)

    def mark(self, phase: str) -> None:
        """End ``phase``: record its peak (max over repeats) and the RSS now; reset the peak."""
        if not self.enabled:
            return
        peak, now = _status_mb("VmHWM"), _status_mb("VmRSS")
        if peak is None or now is None:
            return
        self.peak_mb[phase] = round(max(peak, self.peak_mb.get(phase, 0.0)), 1)
        self.rss_mb[phase] = round(max(now, self.rss_mb.get(phase, 0.0)), 1)
        _reset_peak()

    @property
    def peak(self) -> float:
        """The largest phase peak so far (the run's driver peak), MiB; 0 when not measured."""
        return max(self.peak_mb.values(), default=0.0)
