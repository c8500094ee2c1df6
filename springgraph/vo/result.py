"""VO output types: :class:`VOMethod`, :class:`VOResult` (JSON round trip for the cache).

Frames: ``w`` is the VO's own world, scale arbitrary; ``c`` the OpenCV optical
camera frame (x right, y down, z forward); ``T_w_c`` maps camera coordinates
into ``w``. Times are the container's, in seconds.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from springgraph.trajectory import Trajectory

CACHE_VERSION = 1
"""Version of the serialised :class:`VOResult` (part of the cache key)."""


class VOMethod(str, enum.Enum):
    """VO back ends."""

    COLMAP = "colmap"
    KLT = "klt"
    KLT_BA = "klt_ba"


@dataclass
class VOResult:
    """VO output.

    ``trajectory``: ``T_w_c`` of the registered frames of the main model
    (container times [s], arbitrary scale). ``registered_fraction``: its frames
    over ``num_frames`` (frames handed to VO after stride and ``max_frames``).
    ``segments``: the other models (each in its own frame and scale).
    ``timings``: seconds per stage. ``info``: method-specific facts (models
    found, frame where tracking was lost, ...); ``klt`` and ``klt_ba`` add,
    per trajectory frame, ``tracks_per_frame`` (features tracked),
    ``landmarks_per_frame`` (those with a landmark) and
    ``reproj_px_per_frame`` (their median reprojection error [px])
    (:mod:`springgraph.vo.klt_result`).
    """

    trajectory: Trajectory
    registered_fraction: float
    num_frames: int
    segments: list[Trajectory]
    timings: dict[str, float]
    method: str
    settings: dict
    info: dict = field(default_factory=dict)
    from_cache: bool = False

    def to_dict(self) -> dict:
        """JSON-ready dict (poses as nested lists, row-major 4x4)."""

        def traj(tr: Trajectory) -> dict:
            return {"t": tr.t.tolist(), "T_w_c": tr.T.tolist(), "name": tr.name}

        return {
            "version": CACHE_VERSION,
            "method": self.method,
            "settings": self.settings,
            "num_frames": self.num_frames,
            "registered_fraction": self.registered_fraction,
            "trajectory": traj(self.trajectory),
            "segments": [traj(s) for s in self.segments],
            "timings": self.timings,
            "info": self.info,
        }

    @classmethod
    def from_dict(cls, d: dict) -> VOResult:
        """Inverse of :meth:`to_dict`."""

        def traj(x: dict) -> Trajectory:
            return Trajectory(np.array(x["t"], float), np.array(x["T_w_c"], float).reshape(-1, 4, 4), x.get("name", ""))

        return cls(
            trajectory=traj(d["trajectory"]),
            registered_fraction=float(d["registered_fraction"]),
            num_frames=int(d["num_frames"]),
            segments=[traj(s) for s in d["segments"]],
            timings={k: float(v) for k, v in d["timings"].items()},
            method=d["method"],
            settings=d["settings"],
            info=d.get("info", {}),
        )


def trajectory_from_stamps(t: list[float], T_w_c: list[np.ndarray], name: str) -> Trajectory:
    """Poses ``T_w_c`` (4x4) at times ``t`` [s], sorted by time; empty lists give an empty trajectory."""
    if not t:
        return Trajectory(np.zeros(0), np.zeros((0, 4, 4)), name)
    order = np.argsort(t)
    return Trajectory(np.asarray(t)[order], np.asarray(T_w_c)[order], name)

