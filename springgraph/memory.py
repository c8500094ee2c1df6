"""Peak resident memory of a block of work, sampled (for benchmarks: ``springgraph bench timing``).

``with PeakRSS() as peak: ...`` samples the process's resident set size (``VmRSS`` of
``/proc/self/status``, Linux) every ``interval`` seconds on a daemon thread while the block runs;
``peak.peak_mb`` is the largest sample [MiB] and ``peak.delta_mb`` its rise above the first one.
This counts every allocator (numpy, torch, GTSAM's C++), unlike ``tracemalloc``; a spike shorter
than the interval can be missed. Where ``/proc`` is missing the values are NaN.
"""

from __future__ import annotations

import threading
from pathlib import Path

__all__ = ["rss_mb", "PeakRSS"]

_STATUS = Path("/proc/self/status")


def rss_mb() -> float:
    """The process's resident set size now [MiB]; NaN where ``/proc/self/status`` cannot be read."""
    try:
        for line in _STATUS.read_text().splitlines():
            if line.startswith("VmRSS:"):
                return float(line.split()[1]) / 1024.0  # kB -> MiB
    except OSError:
        pass
    return float("nan")


class PeakRSS:
    """Context manager: the peak resident memory [MiB] over the block (module docstring)."""

    def __init__(self, interval: float = 0.05) -> None:
        self.interval = float(interval)
        self.start_mb = float("nan")
        self.peak_mb = float("nan")
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _sample(self) -> None:
        while not self._stop.wait(self.interval):
            self.peak_mb = max(self.peak_mb, rss_mb())

    def __enter__(self) -> "PeakRSS":
        self.start_mb = self.peak_mb = rss_mb()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.peak_mb = max(self.peak_mb, rss_mb())

    @property
    def delta_mb(self) -> float:
        """Peak minus the resident size at the start [MiB]."""
        return self.peak_mb - self.start_mb
