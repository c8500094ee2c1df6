"""springgraph: metric, gravity-aligned monocular state estimation on spring-mounted cameras.

Conventions (see DESIGN.md section 3): world frame ``w`` is gravity aligned, z up,
``g_w = [0, 0, -9.81]`` m/s^2; poses are ``T_a_b`` (maps b coordinates into a);
SE(3) tangent vectors are ordered ``[omega, v]`` as GTSAM's ``Pose3``; time is
float64 seconds everywhere.
"""

__version__ = "0.1.0"

GRAVITY = 9.81
"""Magnitude of gravity used everywhere, m/s^2."""
