"""The :class:`VOResult` of a KLT-based run (``klt``, ``klt_ba``): trajectory, per-frame track counts and
reprojection errors, diagnosis.

Frames: ``w`` is the first registered camera, scale arbitrary; landmarks ``X_w``; poses ``T_c_w`` (world ->
OpenCV optical camera) per frame slot, returned as ``T_w_c``; observations are normalised image coordinates.
Times are the container's, in seconds.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from springgraph.lie import inv_T
from springgraph.vo.result import VOResult, trajectory_from_stamps
from springgraph.vo.window_ba import reprojection_errors_px

if TYPE_CHECKING:  # type hints only (klt imports this module)
    from springgraph.trajectory import Trajectory
    from springgraph.vo.klt import KLTTracker


def frame_track_stats(K: np.ndarray, frame_obs: dict[int, dict[int, np.ndarray]], X_w: dict[int, np.ndarray],
                      T_c_w: dict[int, np.ndarray], slots: list[int]) -> dict[str, list]:
    """Per registered frame (``slots``, in trajectory order), the ``VOResult.info`` lists.

    ``tracks_per_frame``: features tracked (or detected) in the frame;
    ``landmarks_per_frame``: those with a landmark at the end of the run;
    ``reproj_px_per_frame``: median reprojection error [px] of those landmarks
    with the final pose (0 when the frame has none).
    """
    tracks, landmarks, reproj = [], [], []
    for s in slots:
        at = frame_obs.get(s, {})
        ids = [i for i in at if i in X_w]
        tracks.append(len(at))
        landmarks.append(len(ids))
        if ids:
            e = reprojection_errors_px(K, T_c_w[s], np.array([X_w[i] for i in ids]), np.array([at[i] for i in ids]))
            reproj.append(round(float(np.median(e)), 4))
        else:
            reproj.append(0.0)
    return {"tracks_per_frame": tracks, "landmarks_per_frame": landmarks, "reproj_px_per_frame": reproj}


def klt_trajectory(trk: KLTTracker, stamps: list[float], label: str, method: str = "klt_ba") -> Trajectory:
    """``T_w_c`` of the frames ``trk`` registered, at their ``stamps`` [s] (its own frame and scale)."""
    slots = sorted(trk.T_c_w)
    return trajectory_from_stamps([stamps[s] for s in slots], [inv_T(trk.T_c_w[s]) for s in slots],
                                  f"{label} ({method})")


def klt_result(trk: KLTTracker, stamps: list[float], timings: dict[str, float], failure: str | None,
               method: str, label: str, extra_info: dict | None = None) -> VOResult:
    """The result of a KLT-based run over ``len(stamps)`` frames (``settings`` left empty).

    ``info``: ``num_landmarks``, ``extra_info``, the per-frame lists of
    :func:`frame_track_stats`, ``diagnosis`` (``failure``, or no initial pair)
    and ``lost_at_frame`` where tracking was lost.
    """
    slots = sorted(trk.T_c_w)
    traj = klt_trajectory(trk, stamps, label, method)
    info: dict = {"num_landmarks": len(trk.X_w), **(extra_info or {}),
                  **frame_track_stats(trk.K, trk.frame_obs, trk.X_w, trk.T_c_w, slots)}
    if not trk.T_c_w and failure is None:
        failure = f"KLT found no initial pair with {trk.opts.init_min_angle_deg} deg median parallax"
    if failure:
        info["diagnosis"] = failure
    if trk.lost_at is not None:
        info["lost_at_frame"] = trk.lost_at
    n = len(stamps)
    return VOResult(trajectory=traj, registered_fraction=len(traj) / max(n, 1), num_frames=n, segments=[],
                    timings=timings, method=method, settings={}, info=info)
