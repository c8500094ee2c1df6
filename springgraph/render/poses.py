"""Camera poses between the samples of a trajectory: slerp on rotation, linear on position.

Frames: ``T_w_c`` camera-to-world (OpenCV optical camera frame, world ``w`` z up);
times in the trajectory's clock [s].
"""

from __future__ import annotations

import numpy as np

from springgraph.lie import make_T, so3_exp, so3_log
from springgraph.trajectory import Trajectory

__all__ = ["interpolate_poses", "clamp_times"]


def interpolate_poses(traj: Trajectory, t: np.ndarray) -> np.ndarray:
    """Poses (M, 4, 4) at times ``t`` (M,) [s]: ``R = R_i Exp(u Log(R_i^T R_{i+1}))``, ``p = (1-u) p_i + u p_{i+1}``.

    Raises ``ValueError`` for times outside ``[traj.t[0], traj.t[-1]]``.
    """
    t = np.atleast_1d(np.asarray(t, dtype=float))
    if len(traj) < 2:
        raise ValueError("need at least two poses to interpolate")
    eps = 1e-9
    if np.any(t < traj.t[0] - eps) or np.any(t > traj.t[-1] + eps):
        raise ValueError(f"times outside the trajectory range [{traj.t[0]}, {traj.t[-1]}] s")
    i = np.clip(np.searchsorted(traj.t, t, side="right") - 1, 0, len(traj) - 2)
    u = np.clip((t - traj.t[i]) / (traj.t[i + 1] - traj.t[i]), 0.0, 1.0)
    R0, R1 = traj.rotations[i], traj.rotations[i + 1]
    dphi = so3_log(np.swapaxes(R0, -1, -2) @ R1)
    R = R0 @ so3_exp(u[:, None] * dphi)
    p = (1 - u)[:, None] * traj.positions[i] + u[:, None] * traj.positions[i + 1]
    return make_T(R, p)


def clamp_times(traj: Trajectory, t: np.ndarray) -> np.ndarray:
    """``t`` [s] clipped into ``[traj.t[0], traj.t[-1]]`` (exposure and readout windows of the first and
    last frames reach past the simulated interval; there they see the end pose)."""
    return np.clip(np.asarray(t, dtype=float), traj.t[0], traj.t[-1])
