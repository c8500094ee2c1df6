"""Per-frame track counts and reprojection errors of a KLT-based VO run (``VOResult.info`` entries).

Frames: landmarks ``X_w`` in the VO's world, poses ``T_c_w`` (world -> OpenCV
optical camera), observations normalised image coordinates.
"""

from __future__ import annotations

import numpy as np

from springgraph.vo.window_ba import reprojection_errors_px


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
            X = np.array([X_w[i] for i in ids])
            x = np.array([at[i] for i in ids])
            e = reprojection_errors_px(K, T_c_w[s], X, x)
            reproj.append(round(float(np.median(e)), 4))
        else:
            reproj.append(0.0)
    return {"tracks_per_frame": tracks, "landmarks_per_frame": landmarks, "reproj_px_per_frame": reproj}
