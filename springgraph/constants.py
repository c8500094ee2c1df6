"""Physical constants and conventions shared by every module (one home each).

World frame ``w``: gravity aligned, z up, ``g_w = [0, 0, -GRAVITY]`` m/s^2
(docs/conventions.md). A rig may set its own ``gravity`` magnitude
(:class:`springgraph.rig.Rig`); everything else defaults to :data:`GRAVITY`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["GRAVITY", "G_W", "gravity_w"]

GRAVITY: float = 9.81
"""Default magnitude of gravity, m/s^2."""

G_W: tuple[float, float, float] = (0.0, 0.0, -GRAVITY)
"""Default gravity vector in the world frame (z up), m/s^2."""


def gravity_w(magnitude: float = GRAVITY) -> np.ndarray:
    """Gravity vector ``[0, 0, -magnitude]`` (3,) in the world frame, m/s^2."""
    return np.array([0.0, 0.0, -float(magnitude)])
