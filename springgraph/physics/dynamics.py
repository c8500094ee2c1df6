"""Batched Newton-Euler dynamics of the camera on its spring (numpy, N samples).

Physics (docs/physics.md; frames and units in :mod:`springgraph.rig`)::

    xi     = Log(T_b_root^-1 T_w_b^-1 T_w_k T_k_tip),  e = xi - e0        tip deflection [rad, m]
    U(e)   = 1/2 e^T K6 e + cubic/4 sum_rot K6_ii e_i^4 - preload e_vz    elastic potential [J]
    de/dt  = J_r(xi)^-1 V_rel                                             V_rel: tip twist rel. root
    W_tip  = -J_r(xi)^-T (dU/de + C6 de/dt + mu tanh(de_rot/dt / eps))    [torque; force], tip frame
    f_k    = R_k_tip f_tip,  tau_k = R_k_tip tau_tip + p_k_tip x f_k      wrench about the COM
    m a_w  = R_w_k f_k - c_d |v_w| v_w + m g_w
    J dw/dt = tau_k - w x (J w)

``k`` is the COM frame (the rig's camera frame); the reported camera frame
``c`` is the optical centre, ``T_w_c = T_w_k (I, r_c)`` with ``r_c`` the
``com_offset`` effect (0 by default). With J_r(xi) (not J_r(e)) the wrench is
exactly ``-dU/d(tip perturbation)``, so the undamped rig conserves
``E = 1/2 m v^2 + 1/2 w.Jw + U - m g_w.p``. Outputs: the camera's specific
force ``f_c = R_w_c^T (a_w_c - g_w)`` (:func:`springgraph.kinematics.specific_force_c`),
``alpha_c``, ``omega_c`` (camera frame).
"""

from __future__ import annotations

import numpy as np

from springgraph.kinematics import specific_force_c
from springgraph.lie import inv_T, make_T, se3_log, se3_right_jacobian_inv
from springgraph.physics.params import COULOMB_RATE_SCALE, Physics

__all__ = ["spring_wrench", "com_accelerations", "offset_kinematics"]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` along the last axis (both (..., 3)), written out: ``np.cross`` computes the same products
    but spends most of its time moving axes on these small arrays."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def spring_wrench(phys: Physics, T_root_tip: np.ndarray, V_rel: np.ndarray | None = None):
    """Tip wrench ``W_tip = -J_r(xi)^-T (dU/de + C6 de/dt + friction)`` (N,6) [N m; N], tip frame.

    ``T_root_tip`` (N,4,4); ``V_rel`` (N,6) body twist of the tip relative to the root
    (tip frame, ``[omega, v]``), needed only for damping and friction. Returns
    ``(W_tip, e, e_dot)`` with ``e_dot`` zero when ``V_rel`` is None.
    """
    xi = se3_log(T_root_tip)
    e = xi - phys.e0
    g = e @ phys.K6.T
    if phys.cubic:
        g[:, :3] += phys.cubic * np.diag(phys.K6)[:3] * e[:, :3] ** 3
    g[:, 5] -= phys.preload
    Jri = se3_right_jacobian_inv(xi)
    e_dot = np.zeros_like(e)
    if V_rel is not None:
        e_dot = np.einsum("nij,nj->ni", Jri, V_rel)
        if phys.beta:
            g += e_dot @ phys.C6.T
        if phys.coulomb:
            g[:, :3] += phys.coulomb * np.tanh(e_dot[:, :3] / COULOMB_RATE_SCALE)
    W = -np.einsum("nji,nj->ni", Jri, g)
    return W, e, e_dot


def com_accelerations(
    phys: Physics,
    T_w_b: np.ndarray,
    omega_b: np.ndarray,
    v_w_b: np.ndarray,
    T_w_k: np.ndarray,
    v_w_k: np.ndarray,
    omega_k: np.ndarray,
) -> dict[str, np.ndarray]:
    """Newton-Euler accelerations of the COM frame ``k`` (batched, N samples).

    Inputs: base pose ``T_w_b`` (N,4,4), base body angular velocity ``omega_b`` and world
    velocity ``v_w_b`` of the base origin; COM pose ``T_w_k``, world COM velocity
    ``v_w_k`` [m/s] and body ``omega_k`` [rad/s]. Returns ``a_w`` (COM, world, m/s^2),
    ``alpha_k`` (body, rad/s^2), ``f_k`` (specific force at the COM, body), ``e``,
    ``e_dot``, ``W_tip``.
    """
    T_w_b, T_w_k = np.asarray(T_w_b, float), np.asarray(T_w_k, float)
    omega_b, v_w_b = np.asarray(omega_b, float), np.asarray(v_w_b, float)
    v_w_k, omega_k = np.asarray(v_w_k, float), np.asarray(omega_k, float)
    T_w_root = T_w_b @ phys.T_b_root
    T_w_tip = T_w_k @ phys.T_k_tip
    T_rt = inv_T(T_w_root) @ T_w_tip
    V_rel = None
    if phys.rate_dependent:
        R_w_b, R_w_root, R_w_k = T_w_b[:, :3, :3], T_w_root[:, :3, :3], T_w_k[:, :3, :3]
        # root body twist (root frame) and tip body twist (tip frame)
        w_w_b = np.einsum("nij,nj->ni", R_w_b, omega_b)
        v_w_root = v_w_b + _cross(w_w_b, T_w_root[:, :3, 3] - T_w_b[:, :3, 3])
        w_w_k = np.einsum("nij,nj->ni", R_w_k, omega_k)
        v_w_tip = v_w_k + _cross(w_w_k, T_w_tip[:, :3, 3] - T_w_k[:, :3, 3])
        R_rw = np.swapaxes(R_w_root, 1, 2)
        w_rel_w = w_w_k - w_w_b
        v_rel_root = np.einsum("nij,nj->ni", R_rw, v_w_tip - v_w_root - _cross(w_w_b, T_w_tip[:, :3, 3] - T_w_root[:, :3, 3]))
        R_tw = np.swapaxes(T_w_tip[:, :3, :3], 1, 2)
        V_rel = np.concatenate(
            [np.einsum("nij,nj->ni", R_tw, w_rel_w), np.einsum("nij,nj->ni", T_rt[:, :3, :3].swapaxes(1, 2), v_rel_root)], -1
        )
    W, e, e_dot = spring_wrench(phys, T_rt, V_rel)
    R_k_tip, p_k_tip = phys.T_k_tip[:3, :3], phys.T_k_tip[:3, 3]
    f_k_force = W[:, 3:] @ R_k_tip.T
    tau_k = W[:, :3] @ R_k_tip.T + _cross(np.broadcast_to(p_k_tip, f_k_force.shape), f_k_force)
    R_w_k = T_w_k[:, :3, :3]
    F_w = np.einsum("nij,nj->ni", R_w_k, f_k_force)
    if phys.air_drag:
        F_w = F_w - phys.air_drag * np.linalg.norm(v_w_k, axis=1, keepdims=True) * v_w_k
    a_w = F_w / phys.mass + phys.g_w
    Jw = omega_k @ phys.J.T
    alpha_k = (tau_k - _cross(omega_k, Jw)) @ np.linalg.inv(phys.J).T
    f_k = specific_force_c(R_w_k, a_w, phys.g_w)
    return {"a_w": a_w, "alpha_k": alpha_k, "f_k": f_k, "e": e, "e_dot": e_dot, "W_tip": W}


def offset_kinematics(phys: Physics, T_w_k, v_w_k, omega_k, a_w_k, alpha_k):
    """Optical-centre pose ``T_w_c``, world velocity ``v_w_c``, world acceleration ``a_w_c``
    and specific force ``f_c`` (camera frame) from the COM's (batched, N samples)."""
    r = phys.r_c
    R = T_w_k[:, :3, :3]
    T_w_c = T_w_k @ make_T(np.eye(3), r)
    wr = _cross(omega_k, np.broadcast_to(r, omega_k.shape))
    v_w_c = v_w_k + np.einsum("nij,nj->ni", R, wr)
    a_body = _cross(alpha_k, np.broadcast_to(r, omega_k.shape)) + _cross(omega_k, wr)
    a_w_c = a_w_k + np.einsum("nij,nj->ni", R, a_body)
    f_c = specific_force_c(R, a_w_c, phys.g_w)
    return T_w_c, v_w_c, a_w_c, f_c
