"""The switchable physical effects and the resolved numeric parameters of a rig.

:class:`Physics` is what the dynamics uses: the rig's parameters
(:class:`springgraph.rig.Rig`, SI units) with its effects applied by
:func:`springgraph.physics.effects.resolve_effects`. Frames: ``k`` the COM
frame (the rig's camera frame), ``root`` / ``tip`` the spring's ends
(docs/physics.md).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Protocol

import numpy as np

from springgraph.ranges import Range

__all__ = ["COULOMB_RATE_SCALE", "Effect", "EFFECTS", "EFFECT_RANGES", "Physics", "RigParameters"]

COULOMB_RATE_SCALE = 0.05  # rad/s: tanh regularisation of Coulomb friction


class Effect(str, Enum):
    """Switchable physical effects (``effects={name: parameter}``)."""

    DAMPING = "damping"
    CUBIC_STIFFNESS = "cubic_stiffness"
    COUPLING = "coupling"
    COM_OFFSET = "com_offset"
    TIME_OFFSET = "time_offset"
    COULOMB_FRICTION = "coulomb_friction"
    AIR_DRAG = "air_drag"
    PRELOAD = "preload"


#: name -> (unit, meaning) for every effect parameter.
EFFECTS: dict[str, tuple[str, str]] = {
    "damping": ("1", "damping ratio zeta of the lowest (upright) swing mode: C6 = beta K6, beta = 2 zeta / omega_1 "
                "(replaces the rig's beta; 0 = undamped)"),
    "cubic_stiffness": ("1/rad^2", "rotational hardening kappa: U += kappa/4 sum_rot K6_ii e_i^4, "
                        "stiffness x (1 + kappa e^2) (replaces the rig's cubic)"),
    "coupling": ("1", "extra axial-torsion coupling rho: K6[rot_z, trans_z] += rho sqrt(K6_rz K6_tz) (K6 must stay SPD)"),
    "com_offset": ("m", "optical centre offset from the COM: a float along the camera's optical axis +z, "
                   "or a 3-vector in the camera frame"),
    "time_offset": ("s", "camera stream delay: camera.tum at stamp t shows the camera at true time t - tau"),
    "coulomb_friction": ("N m", "dry friction torque mu opposing each rotational deflection rate, "
                         f"mu tanh(de/dt / {COULOMB_RATE_SCALE} rad/s)"),
    "air_drag": ("kg/m", "quadratic drag on the COM in still air, F = -c |v| v (c = rho C_d A / 2)"),
    "preload": ("N", "axial spring force at zero deflection along the tip's +z (positive pushes the camera away "
                "from the spring root)"),
}


#: name -> allowed range of every effect parameter (com_offset: each component). Checked before any compute
#: (:func:`springgraph.physics.effects.resolve_effects`); the bounds keep the rig physical and the
#: RK4 integration affordable (a damping ratio of 1e9 would need TiB of substeps).
EFFECT_RANGES: dict[str, Range] = {
    "damping": Range(0.0, 10.0, unit="1"),  # 1 = critically damped lowest mode
    "cubic_stiffness": Range(0.0, 1e4, unit="1/rad^2"),
    "coupling": Range(-1.0, 1.0, lo_open=True, hi_open=True, unit="1"),  # K6 must stay SPD (checked too)
    "com_offset": Range(-0.5, 0.5, unit="m"),
    "time_offset": Range(-1.0, 1.0, unit="s"),
    "coulomb_friction": Range(0.0, 10.0, unit="N m"),
    "air_drag": Range(0.0, 100.0, unit="kg/m"),
    "preload": Range(-1e3, 1e3, unit="N"),
}


class RigParameters(Protocol):
    """What the physics reads from a rig: :class:`springgraph.rig.Rig` (units and frames there).

    A protocol so that this package needs no import of :mod:`springgraph.rig`, which
    imports :func:`~springgraph.physics.effects.resolve_effects` to validate effects.
    """

    mass: float
    J: np.ndarray
    T_b_root: np.ndarray
    T_c_tip: np.ndarray
    e0: np.ndarray
    K6: np.ndarray
    cubic: float
    beta: float
    effects: dict

    @property
    def g_w(self) -> np.ndarray:
        """Gravity in the world frame (3,) [m/s^2], z up."""
        ...


@dataclass(frozen=True)
class Physics:
    """Resolved numeric parameters of a rig with its effects (what the dynamics uses).

    ``mass`` [kg], ``J`` (3,3) inertia about the COM, COM frame [kg m^2]; ``T_b_root``,
    ``T_k_tip`` (4,4) spring root in the base frame, spring tip in the COM frame;
    ``e0`` (6,) rest deflection [rad, m]; ``K6`` (6,6) stiffness ``[rot; trans]``;
    ``beta`` [s] (``C6 = beta K6``); ``cubic`` [1/rad^2]; ``preload`` [N];
    ``coulomb`` [N m]; ``air_drag`` [kg/m]; ``r_c`` optical centre in the COM frame [m];
    ``time_offset`` [s]; ``g_w`` (3,) gravity, world frame [m/s^2]; ``effects`` the
    applied effects as given (JSON-able).
    """

    mass: float
    J: np.ndarray
    T_b_root: np.ndarray
    T_k_tip: np.ndarray
    e0: np.ndarray
    K6: np.ndarray
    beta: float
    cubic: float
    preload: float
    coulomb: float
    air_drag: float
    r_c: np.ndarray  # optical centre in the COM frame [m]
    time_offset: float
    g_w: np.ndarray
    effects: dict = field(default_factory=dict)

    @property
    def C6(self) -> np.ndarray:
        """Damping matrix ``beta K6`` [N m s/rad, N s/m]."""
        return self.beta * self.K6

    def replace(self, **changes: Any) -> "Physics":
        """Copy with parameters changed (e.g. while fitting a grey-box model)."""
        return dataclasses.replace(self, **changes)

    @property
    def rate_dependent(self) -> bool:
        """True when the spring wrench depends on the deflection rate (damping or friction)."""
        return self.beta > 0 or self.coulomb > 0
