"""Peak resident memory of a block (springgraph.memory), as ``bench timing`` reports it."""

from __future__ import annotations

import math
import sys
import time

import numpy as np
import pytest

from springgraph.memory import PeakRSS, rss_mb


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/status")
def test_peak_rss_sees_a_transient_allocation():
    """A 200 MiB array, filled and freed inside the block, shows as a peak rise of about 200 MiB."""
    before = rss_mb()
    with PeakRSS(interval=0.01) as peak:
        a = np.ones(200 * 2**20 // 8)  # 200 MiB, every page touched
        time.sleep(0.1)
        del a
    assert math.isfinite(before) and peak.start_mb == pytest.approx(before, abs=50.0)
    assert 150.0 < peak.delta_mb < 400.0, peak.delta_mb
    assert rss_mb() < peak.peak_mb - 100.0  # freed: the peak is a peak, not the level after


def test_peak_rss_without_work_stays_near_the_start():
    with PeakRSS(interval=0.01) as peak:
        time.sleep(0.05)
    assert not peak.delta_mb > 20.0  # NaN where /proc is missing: no false number either
