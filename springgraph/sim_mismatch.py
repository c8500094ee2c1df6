"""Rigs outside the discovery model class, for testing and benchmarking ``springgraph discover``.

The discovery grey box (:mod:`springgraph.discovery.greybox`) fits the rig's stiffness
scales ``K6 = D K6_rig D`` (diagonal ``D``: the translation-tilt coupling *ratio* is
frozen), five rest-deformation components, and the effects of the library
(:data:`springgraph.discovery.effects.LIBRARY`). The spring's attachment points
(``T_b_root``, ``T_c_tip``) are the rig's geometry and are never fitted. A
:class:`SpringMismatch` changes exactly what that model class cannot represent:

- ``tip_shift_c`` (3,) [m]: the spring acts at another point of the camera body,
  ``p_c_tip += tip_shift_c`` (camera frame). A shift along the tip's own axis
  (camera ``+y`` on the default rig) is an axial rest-length change, which the
  library's ``preload`` explains exactly; a lateral shift (camera ``x``, ``z``) is not
  explained by any library effect (it tilts the lever arm: the spring wrench's
  moment about the COM changes with the swing);
- ``tilt_coupling_scale`` [1]: the translation-tilt coupling entries of ``K6``
  (``K6[rot_x, trans_y]``, ``K6[rot_y, trans_x]`` and their transposes) scaled by this
  factor; ``D K6 D`` keeps the ratio of coupling to ``sqrt(K_rot K_trans)`` fixed, so a
  changed ratio is outside the fitted family (the library's ``coupling`` acts on the
  axial-torsion pair only).

Not an effect: the simulator's effect list (:data:`springgraph.physics.EFFECTS`) does
not know it and a rig file does not name it. Simulate with
``simulate(mismatched_rig(rig, m), ...)`` and analyse with the nominal ``rig``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from springgraph.rig import Rig

#: translation-tilt coupling entries of K6 (tangent order [rot; trans]) scaled by ``tilt_coupling_scale``
TILT_COUPLING_ENTRIES: tuple[tuple[int, int], ...] = ((0, 4), (4, 0), (1, 3), (3, 1))


@dataclass(frozen=True)
class SpringMismatch:
    """A structural change of the spring outside the discovery model class (see the module docstring).

    ``tip_shift_c`` [m] camera frame; ``tilt_coupling_scale`` [1] (1 = unchanged).
    """

    tip_shift_c: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tilt_coupling_scale: float = 1.0

    @property
    def is_null(self) -> bool:
        """True when the mismatch changes nothing."""
        return not np.any(np.asarray(self.tip_shift_c, float)) and self.tilt_coupling_scale == 1.0

    def to_dict(self) -> dict:
        return {"tip_shift_c_m": [float(v) for v in self.tip_shift_c], "tilt_coupling_scale": float(self.tilt_coupling_scale)}


def mismatched_rig(rig: Rig, mismatch: SpringMismatch) -> Rig:
    """``rig`` with the spring tip moved by ``mismatch.tip_shift_c`` and its tilt coupling rescaled.

    The rig's own validation raises :class:`~springgraph.errors.ConfigError` when the
    rescaled ``K6`` is not positive definite.
    """
    T = rig.T_c_tip.copy()
    T[:3, 3] = T[:3, 3] + np.asarray(mismatch.tip_shift_c, dtype=float)
    K = rig.K6.copy()
    for i, j in TILT_COUPLING_ENTRIES:
        K[i, j] *= float(mismatch.tilt_coupling_scale)
    spring = {"model": "matrix", "K6": K.tolist(), "mismatch": mismatch.to_dict()}
    return rig.replace(T_c_tip=T, K6=K, spring=spring, name=f"{rig.name}_mismatched")
