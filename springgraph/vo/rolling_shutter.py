"""First-order rolling-shutter correction of landmark observations (``klt_ba`` with ``readout_s`` > 0).

Row ``r`` of a frame stamped ``t`` (mid-exposure of the middle row) is read at
``t + tau``, ``tau = ((r + 0.5) / H - 0.5) * readout_s``. With the camera's
twist ``xi`` over the frame (constant velocity, from the neighbouring frames'
poses), that row sees the world from ``T_c_w(tau) = exp(tau xi) T_c_w``. An
observation ``x`` of a landmark ``X_w`` becomes the global-shutter observation
``x + proj(T_c_w, X_w) - proj(T_c_w(tau), X_w)``, so a global-shutter bundle
adjustment of the corrected observations fits the rolling-shutter camera;
alternating the two converges when the readout skew is small.

Frames: ``w`` the VO's world, ``c`` the OpenCV optical camera frame; poses
``T_c_w`` (world -> camera); twists ``[omega, v]`` in ``c`` [rad/s, world
units/s], left-multiplied; observations normalised image coordinates.
"""

from __future__ import annotations

import numpy as np

from springgraph.lie import inv_T, se3_exp, se3_log


def frame_twists(T_c_w: dict[int, np.ndarray], frame_dt_s: float) -> dict[int, np.ndarray]:
    """Twist ``xi_k`` (6,) per registered slot from the central (or one-sided) difference of its neighbours,
    ``T_c_w[k+1] T_c_w[k-1]^-1 = exp(2 dt xi_k)``; zero for a slot without a registered neighbour."""
    out = {}
    for k in T_c_w:
        a = k - 1 if k - 1 in T_c_w else k
        b = k + 1 if k + 1 in T_c_w else k
        out[k] = np.zeros(6) if a == b else se3_log(T_c_w[b] @ inv_T(T_c_w[a])) / ((b - a) * frame_dt_s)
    return out


def _project(T: np.ndarray, X: np.ndarray) -> np.ndarray:
    Xc = np.einsum("mij,mj->mi", T[:, :3, :3], X) + T[:, :3, 3]
    return Xc[:, :2] / Xc[:, 2:3]


def unroll_observations(frame_obs: dict[int, dict[int, np.ndarray]], X_w: dict[int, np.ndarray],
                        T_c_w: dict[int, np.ndarray], twists: dict[int, np.ndarray], K: np.ndarray,
                        height_px: int, readout_s: float) -> dict[int, dict[int, np.ndarray]]:
    """``frame_obs`` (slot -> {landmark id: normalised xy}, as read) with the landmark observations of the
    registered slots corrected to global shutter (module docstring); other entries are copied."""
    out: dict[int, dict[int, np.ndarray]] = {}
    for s, at in frame_obs.items():
        ids = [i for i in at if i in X_w] if s in T_c_w else []
        new = dict(at)
        if ids:
            X = np.array([X_w[i] for i in ids])
            x = np.array([at[i] for i in ids])
            row = K[1, 1] * x[:, 1] + K[1, 2]
            tau = ((row + 0.5) / height_px - 0.5) * readout_s
            T_row = se3_exp(tau[:, None] * twists[s]) @ T_c_w[s]
            T_mid = np.broadcast_to(T_c_w[s], T_row.shape)
            with np.errstate(divide="ignore", invalid="ignore"):
                x_gs = x + _project(T_mid, X) - _project(T_row, X)
            for i, xi in zip(ids, x_gs):
                if np.all(np.isfinite(xi)):
                    new[i] = xi
        out[s] = new
    return out
