"""Rigid-body kinematics shared by the simulator, the training data and discovery.

Frames as in docs/conventions.md: world ``w`` gravity aligned, z up; ``c``
the camera frame.
"""

from __future__ import annotations

import numpy as np

__all__ = ["specific_force_c"]


def specific_force_c(R_w_c: np.ndarray, a_w_c: np.ndarray, g_w: np.ndarray) -> np.ndarray:
    """Specific force ``f_c = R_w_c^T (a_w_c - g_w)`` (N, 3) [m/s^2], camera frame.

    ``R_w_c`` (N, 3, 3) camera orientation; ``a_w_c`` (N, 3) camera acceleration,
    world frame [m/s^2]; ``g_w`` (3,) gravity, world frame [m/s^2]. What an
    accelerometer on the camera measures (``f_c = 0`` in free fall).
    """
    return np.einsum("nji,nj->ni", R_w_c, a_w_c - g_w)
