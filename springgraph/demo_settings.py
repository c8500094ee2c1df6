"""The demo's knobs (:class:`DemoSettings`), apart from :mod:`springgraph.demo` so that the
``springgraph demo`` command can build its options without importing torch and GTSAM."""

from __future__ import annotations

from dataclasses import dataclass

from springgraph.ranges import Range, check_range

#: clip lengths the demo accepts: at least a solvable VO segment (min_vo_segment 2 s), at most what VO on two
#: CPU cores finishes in about an hour (COLMAP 1-2 frames/s at 30 fps)
DEMO_SECONDS = Range(2.0, 120.0, unit="s")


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
    vo_method: str = "klt_ba"  # the best front end of the VO bench (docs/BENCH.md, "VO pose jitter"), 40 frames/s
    dense_gravity: bool = True  # E12f: gravity from a dense base (docs/BENCH.md, "Dense-base gravity"): 12 -> 0.6 deg median

    def __post_init__(self) -> None:
        """Refuse a clip length outside :data:`DEMO_SECONDS` before anything is simulated (ConfigError)."""
        self.seconds = check_range(self.seconds, DEMO_SECONDS, "demo --seconds")
