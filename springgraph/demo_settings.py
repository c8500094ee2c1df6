"""The demo's knobs (:class:`DemoSettings`), apart from :mod:`springgraph.demo` so that the
``springgraph demo`` command can build its options without importing torch and GTSAM."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class DemoSettings:
    """Demo knobs: a short handheld clip, small enough for VO on two CPU cores."""

    pattern: str = "C"
    seconds: float = 12.0
    seed: int = 1
    handheld: float = 0.0  # smooth base: the regime the estimator handles today (README, issue notes)
    width: int = 320
    height: int = 240
    focal_px: float = 250.0
    fps: float = 30.0  # the bench's VO rate; at 20 fps the rig's ~9 Hz lateral-tilt modes sit at Nyquist
    vo_method: str = "colmap"
