"""Rig-level physics: the equation-error accelerations, static equilibrium, modes
and energy of a :class:`~springgraph.rig.Rig` with effects (or of a resolved
:class:`~springgraph.physics.params.Physics`). Equations in
:mod:`springgraph.physics.dynamics` and docs/physics.md.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from springgraph.lie import make_T
from springgraph.motion import orientation_matrix
from springgraph.physics.dynamics import com_accelerations, offset_kinematics
from springgraph.physics.effects import as_physics
from springgraph.physics.modes import energy, equilibrium_pose, modes
from springgraph.physics.params import Physics, RigParameters


__all__ = ["camera_accelerations", "static_equilibrium", "rig_modes", "rig_energy"]


def camera_accelerations(
    rig: RigParameters | Physics,
    T_w_b: np.ndarray,
    omega_b: np.ndarray,
    v_w_b: np.ndarray,
    T_w_c: np.ndarray,
    omega_c: np.ndarray,
    v_w_c: np.ndarray,
    effects: dict | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Equation-error model: predicted camera specific force ``f_c`` and ``alpha_c`` (N,3), camera frame.

    ``T_w_b`` (N,4,4) base pose, ``omega_b`` (N,3) base body angular velocity [rad/s],
    ``v_w_b`` (N,3) world velocity of the base origin [m/s]; ``T_w_c``, ``omega_c``,
    ``v_w_c`` the same for the reported camera frame (optical centre). Effects as in
    :func:`springgraph.simulator.simulate`, except ``time_offset``, which the caller applies by shifting
    the camera stream. ``f_c = R_w_c^T (a_w_c - g_w)`` [m/s^2], ``alpha_c`` [rad/s^2].
    """
    phys = as_physics(rig, effects)
    T_w_c, omega_c, v_w_c = np.asarray(T_w_c, float), np.asarray(omega_c, float), np.asarray(v_w_c, float)
    r = phys.r_c
    T_w_k = T_w_c @ make_T(np.eye(3), -r)
    v_w_k = v_w_c - np.einsum("nij,nj->ni", T_w_c[:, :3, :3], np.cross(omega_c, np.broadcast_to(r, omega_c.shape)))
    acc = com_accelerations(phys, T_w_b, omega_b, v_w_b, T_w_k, v_w_k, omega_c)
    _, _, _, f_c = offset_kinematics(phys, T_w_k, v_w_k, omega_c, acc["a_w"], acc["alpha_k"])
    return f_c, acc["alpha_k"]


def static_equilibrium(rig: RigParameters | Physics, T_w_b: np.ndarray | None = None, effects: dict | None = None) -> np.ndarray:
    """COM pose ``T_w_k`` (4,4) at which spring wrench and gravity balance for a base at rest at ``T_w_b``.

    Solves ``tau_k = 0`` and ``R_w_k f_k + m g_w = 0`` (Newton / hybrid Powell on a right
    perturbation of the unloaded pose), to ~1e-12 relative.
    """
    return equilibrium_pose(as_physics(rig, effects), T_w_b)


def rig_modes(rig: RigParameters | Physics, orientation: str = "upright", effects: dict | None = None) -> dict[str, Any]:
    """Linearised modes about the static equilibrium of a base at rest in ``orientation``.

    Returns ``freq_hz`` (6,) undamped natural frequencies (ascending, gravity included,
    from ``K q = w^2 M q`` with ``M = blockdiag(J, m I)``), ``eigenvalues`` (12,) of the
    damped first-order system [1/s], ``zeta`` damping ratios of the oscillatory ones.
    """
    phys = as_physics(rig, effects)
    T_w_b = make_T(orientation_matrix(orientation), np.zeros(3))
    f, lam = modes(phys, T_w_b)
    osc = lam[np.imag(lam) > 1e-9]
    osc = osc[np.argsort(np.abs(osc))]
    return {"freq_hz": f, "eigenvalues": lam, "zeta": -np.real(osc) / np.abs(osc)}


def rig_energy(rig: RigParameters | Physics, T_w_b, T_w_k, v_w_k, omega_k, effects: dict | None = None) -> np.ndarray:
    """Total energy (N,) [J] of a camera on a base at rest: kinetic + elastic + gravity (z up)."""
    return energy(as_physics(rig, effects), T_w_b, T_w_k, v_w_k, omega_k)
