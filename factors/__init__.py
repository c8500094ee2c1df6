"""GTSAM factors of springgraph (installed as ``springgraph.factors``).

Variable keys (the one place they are defined; gtsam symbol shorthand):

====== ======== ================================================================
key    type     meaning
====== ======== ================================================================
B(k)   Pose3    base spline control k, ``T_w_b`` at knot ``t0_b + k dt_b`` (world, m)
C(j)   Pose3    camera spline control j in the VO frame (joint variant; VO units)
S(0)   Vector1  log-scale ``log s``, ``s`` in metres per VO unit
G(0)   Rot3     ``R_w_vo``: VO frame into the gravity-aligned world frame
====== ======== ================================================================

Modules: :mod:`.batch` (batched torch linearisation behind CustomFactors),
:mod:`.physics` (the seed's physics residual), :mod:`.sample_robust` (per-sample Huber inside a
factor of many samples), :mod:`.vo` (Huber VO factors),
:mod:`.priors` (yaw gauge, scale, white-noise-on-jerk).
"""

from gtsam.symbol_shorthand import B, C, G, S

__all__ = ["B", "C", "G", "S"]
