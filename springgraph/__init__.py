"""springgraph: metric, gravity-aligned monocular state estimation on spring-mounted cameras.

Conventions (docs/conventions.md): world frame ``w`` is gravity aligned, z up,
``g_w = [0, 0, -9.81]`` m/s^2 (:mod:`springgraph.constants`); poses are ``T_a_b``
(maps b coordinates into a); SE(3) tangent vectors are ordered ``[omega, v]`` as
GTSAM's ``Pose3``; time is float64 seconds everywhere.
"""

from springgraph.constants import GRAVITY

__version__ = "0.1.0"

__all__ = ["GRAVITY", "__version__"]
