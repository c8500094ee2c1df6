"""What a rendered clip's camera does beyond the pinhole: exposure, rolling-shutter readout, sensor noise, scene.

Time convention of a frame (stamp ``t_k``, the container time of frame ``k``
plus the clip's ``t0``): the stamp is the **mid-exposure of the middle row**.
Rows are read out top to bottom over ``readout_s``; row ``r`` of ``H`` (0 at
the top) is exposed during

    [t_r - exposure_s / 2, t_r + exposure_s / 2],   t_r = t_k + ((r + 0.5) / H - 0.5) * readout_s

(global shutter: ``readout_s = 0``, every row at ``t_k``). The image is the
box-filtered (time-averaged) radiance over each row's exposure, in linear DN
(:mod:`springgraph.render.sensor`). Ranges are checked at construction
(:class:`~springgraph.errors.ConfigError` with the allowed range) and, for the
bounds that depend on the frame rate, by :meth:`RenderSettings.check_for`.
"""

from __future__ import annotations

from dataclasses import dataclass

from springgraph.ranges import Range, check_range
from springgraph.render.scene import SceneKind
from springgraph.render.sensor import SensorNoise

__all__ = ["FPS_RANGE", "MAX_SUBFRAMES_RANGE", "ROW_BANDS_RANGE", "RenderSettings", "STAMP_CONVENTION"]

FPS_RANGE = Range(1.0, 240.0, unit="Hz")
MAX_SUBFRAMES_RANGE = Range(1, 256)
ROW_BANDS_RANGE = Range(1, 4096)
STAMP_CONVENTION = "mid-exposure of the middle row; row r at t + ((r + 0.5) / H - 0.5) * readout_s"


@dataclass(frozen=True)
class RenderSettings:
    """Exposure ``exposure_s`` [s] (0: sharp), readout ``readout_s`` [s] (0: global shutter), ``noise``
    (None: noise-free), texture ``scene``.

    ``max_subframes``: cap on the sub-frames that sample one exposure (their number
    is chosen per frame, :func:`springgraph.render.exposure.subframe_count`);
    ``row_bands``: rolling shutter renders this many row bands, each at its own time
    (:func:`springgraph.render.exposure.render_exposed`).
    """

    exposure_s: float = 0.0
    readout_s: float = 0.0
    noise: SensorNoise | None = None
    scene: SceneKind = SceneKind.RICH
    max_subframes: int = 32
    row_bands: int = 24

    def __post_init__(self) -> None:
        object.__setattr__(self, "exposure_s", check_range(self.exposure_s, Range(0.0, 1.0, unit="s"), "exposure"))
        object.__setattr__(self, "readout_s", check_range(self.readout_s, Range(0.0, 1.0, unit="s"), "rolling-shutter readout"))
        object.__setattr__(self, "max_subframes", int(check_range(self.max_subframes, MAX_SUBFRAMES_RANGE, "max sub-frames")))
        object.__setattr__(self, "row_bands", int(check_range(self.row_bands, ROW_BANDS_RANGE, "rolling-shutter row bands")))
        object.__setattr__(self, "scene", SceneKind(self.scene))

    @property
    def is_sharp(self) -> bool:
        """True for the plain render: zero exposure, global shutter, no noise."""
        return self.exposure_s == 0 and self.readout_s == 0 and self.noise is None

    def check_for(self, fps: float) -> None:
        """Raise :class:`~springgraph.errors.ConfigError` unless ``fps`` is in :data:`FPS_RANGE` and both the
        exposure and the readout fit in one frame period ``1 / fps``."""
        fps = check_range(fps, FPS_RANGE, "fps")
        period_ms = 1000.0 / fps
        frame = Range(0.0, period_ms, unit=f"ms (at most one frame period at {fps:g} fps)")
        check_range(1000.0 * self.exposure_s, frame, "blur exposure")
        check_range(1000.0 * self.readout_s, frame, "rolling-shutter readout")

    def to_dict(self) -> dict:
        """Stable JSON fields (the render sidecar and ``truth.json``)."""
        return {"exposure_ms": 1000.0 * self.exposure_s, "readout_ms": 1000.0 * self.readout_s,
                "noise": None if self.noise is None else self.noise.to_dict(), "scene": self.scene.value,
                "max_subframes": self.max_subframes, "row_bands": self.row_bands,
                "stamp": STAMP_CONVENTION, "intensity": "linear DN (no tone curve)"}
