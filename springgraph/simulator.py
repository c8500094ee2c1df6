"""Rig simulator: 6-DoF Newton-Euler camera on a flexible spring driven by a prescribed base.

Physics (DESIGN.md section 4; frames and units in :mod:`springgraph.rig`)::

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
``E = 1/2 m v^2 + 1/2 w.Jw + U - m g_w.p``. Output: the camera's specific
force ``f_c = R_w_c^T (a_w_c - g_w)``, ``alpha_c``, ``omega_c`` (camera frame).

Integration: classical RK4 on (unit quaternion, p, v, w) at ``rate_hz *
substeps`` (>= 1080 Hz; substeps chosen from the linearised rig's fastest
eigenvalue), quaternion renormalised each step. The right-hand side is plain
Python float arithmetic (a 3-vector numpy call costs more than the maths);
base kinematics and all outputs are evaluated vectorised in numpy.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Callable

import numpy as np

from springgraph.errors import ConfigError
from springgraph.lie import (
    R_to_quat_xyzw,
    hat,
    inv_T,
    make_T,
    quat_xyzw_to_R,
    se3_exp,
    se3_log,
    se3_right_jacobian_inv,
    so3_exp,
    so3_log,
)
from springgraph.motion import BaseMotion, BaseState, make_base_motion
from springgraph.rig import Rig
from springgraph.trajectory import Trajectory

__all__ = [
    "Effect",
    "EFFECTS",
    "Physics",
    "resolve_effects",
    "SimResult",
    "CameraSim",
    "simulate",
    "simulate_camera",
    "write_simulation",
    "camera_accelerations",
    "com_accelerations",
    "spring_wrench",
    "static_equilibrium",
    "rig_modes",
    "rig_energy",
    "auto_substeps",
    "equilibrium_state",
    "state_from_pose",
]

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


# ====================================================================== parameters


@dataclass(frozen=True)
class Physics:
    """Resolved numeric parameters of a rig with its effects (what the dynamics uses)."""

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
        return self.beta * self.K6

    def replace(self, **changes: Any) -> "Physics":
        """Copy with parameters changed (e.g. while fitting a grey-box model)."""
        from dataclasses import replace

        return replace(self, **changes)

    @property
    def rate_dependent(self) -> bool:
        return self.beta > 0 or self.coulomb > 0


def _float_param(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"effect {name!r}: parameter must be a number, got {value!r}") from None
    if not np.isfinite(v):
        raise ConfigError(f"effect {name!r}: parameter must be finite")
    return v


def _physics(rig: Rig, **over: Any) -> Physics:
    base = dict(
        mass=rig.mass, J=rig.J, T_b_root=rig.T_b_root, T_k_tip=rig.T_c_tip, e0=rig.e0, K6=rig.K6, beta=rig.beta,
        cubic=rig.cubic, preload=0.0, coulomb=0.0, air_drag=0.0, r_c=np.zeros(3), time_offset=0.0, g_w=rig.g_w,
    )
    base.update(over)
    return Physics(**base)


def resolve_effects(rig: Rig, effects: dict | None = None) -> Physics:
    """Numeric parameters of ``rig`` with its own effects and ``effects`` (argument wins) applied.

    Raises :class:`ConfigError` on an unknown effect name or an invalid parameter.
    """
    merged = dict(rig.effects)
    merged.update(effects or {})
    over: dict[str, Any] = {}
    record: dict[str, Any] = {}
    zeta = None
    for name, value in merged.items():
        if name not in EFFECTS:
            raise ConfigError(f"unknown effect {name!r} (choose from {', '.join(EFFECTS)})")
        if name == "com_offset":
            arr = np.atleast_1d(np.asarray(value, dtype=float)) if not isinstance(value, str) else None
            if arr is None or arr.shape not in ((1,), (3,)) or not np.all(np.isfinite(arr)):
                raise ConfigError(f"effect 'com_offset': need metres as a float or 3 numbers, got {value!r}")
            over["r_c"] = np.array([0.0, 0.0, arr[0]]) if arr.shape == (1,) else arr
            record[name] = float(arr[0]) if arr.shape == (1,) else arr.tolist()
            continue
        v = _float_param(name, value)
        record[name] = v
        if name == "damping":
            if v < 0:
                raise ConfigError(f"effect 'damping': ratio must be >= 0, got {v}")
            zeta = v
        elif name == "cubic_stiffness":
            if v < 0:
                raise ConfigError(f"effect 'cubic_stiffness': must be >= 0 (1/rad^2), got {v}")
            over["cubic"] = v
        elif name == "coupling":
            K = rig.K6.copy()
            k = v * math.sqrt(K[2, 2] * K[5, 5])
            K[2, 5] += k
            K[5, 2] += k
            if np.linalg.eigvalsh(K).min() <= 0:
                raise ConfigError(f"effect 'coupling': rho = {v} makes K6 indefinite (need |rho| < 1 here)")
            over["K6"] = K
        elif name == "time_offset":
            over["time_offset"] = v
        elif name in ("coulomb_friction", "air_drag"):
            if v < 0:
                raise ConfigError(f"effect {name!r}: must be >= 0, got {v}")
            over["coulomb" if name == "coulomb_friction" else "air_drag"] = v
        elif name == "preload":
            over["preload"] = v
    if zeta is not None:
        over["beta"] = 0.0
        undamped = _physics(rig, **over)
        w1 = 2 * np.pi * _modes(undamped)[0][0]
        over["beta"] = 2.0 * zeta / w1 if zeta > 0 else 0.0
    phys = _physics(rig, **over)
    return Physics(**{**phys.__dict__, "effects": record})


def _as_physics(rig: Rig | Physics, effects: dict | None) -> Physics:
    if isinstance(rig, Physics):
        if effects:
            raise ConfigError("pass effects with a Rig, not with resolved Physics")
        return rig
    return resolve_effects(rig, effects)


# ================================================================ batched dynamics


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.cross(a, b)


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
    f_k = np.einsum("nji,nj->ni", R_w_k, a_w - phys.g_w)
    return {"a_w": a_w, "alpha_k": alpha_k, "f_k": f_k, "e": e, "e_dot": e_dot, "W_tip": W}


def _offset_kinematics(phys: Physics, T_w_k, v_w_k, omega_k, a_w_k, alpha_k):
    """Optical-centre pose, velocity, acceleration and specific force from the COM's."""
    r = phys.r_c
    R = T_w_k[:, :3, :3]
    T_w_c = T_w_k @ make_T(np.eye(3), r)
    wr = _cross(omega_k, np.broadcast_to(r, omega_k.shape))
    v_w_c = v_w_k + np.einsum("nij,nj->ni", R, wr)
    a_body = _cross(alpha_k, np.broadcast_to(r, omega_k.shape)) + _cross(omega_k, wr)
    a_w_c = a_w_k + np.einsum("nij,nj->ni", R, a_body)
    f_c = np.einsum("nji,nj->ni", R, a_w_c - phys.g_w)
    return T_w_c, v_w_c, a_w_c, f_c


def camera_accelerations(
    rig: Rig | Physics,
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
    :func:`simulate`, except ``time_offset``, which the caller applies by shifting
    the camera stream. ``f_c = R_w_c^T (a_w_c - g_w)`` [m/s^2], ``alpha_c`` [rad/s^2].
    """
    phys = _as_physics(rig, effects)
    T_w_c, omega_c, v_w_c = np.asarray(T_w_c, float), np.asarray(omega_c, float), np.asarray(v_w_c, float)
    r = phys.r_c
    T_w_k = T_w_c @ make_T(np.eye(3), -r)
    v_w_k = v_w_c - np.einsum("nij,nj->ni", T_w_c[:, :3, :3], _cross(omega_c, np.broadcast_to(r, omega_c.shape)))
    acc = com_accelerations(phys, T_w_b, omega_b, v_w_b, T_w_k, v_w_k, omega_c)
    _, _, _, f_c = _offset_kinematics(phys, T_w_k, v_w_k, omega_c, acc["a_w"], acc["alpha_k"])
    return f_c, acc["alpha_k"]


# ============================================================== statics and modes


def _net_accel(phys: Physics, T_w_b: np.ndarray, T_w_k: np.ndarray) -> np.ndarray:
    """[alpha_k; a_w] (6,) of a camera at rest on a base at rest."""
    z = np.zeros((1, 3))
    acc = com_accelerations(phys, T_w_b[None], z, z, T_w_k[None], z, z)
    return np.concatenate([acc["alpha_k"][0], acc["a_w"][0]])


def static_equilibrium(rig: Rig | Physics, T_w_b: np.ndarray | None = None, effects: dict | None = None) -> np.ndarray:
    """COM pose ``T_w_k`` (4,4) at which spring wrench and gravity balance for a base at rest at ``T_w_b``.

    Solves ``tau_k = 0`` and ``R_w_k f_k + m g_w = 0`` (Newton / hybrid Powell on a right
    perturbation of the unloaded pose), to ~1e-12 relative.
    """
    from scipy.optimize import root

    phys = _as_physics(rig, effects)
    T_w_b = np.eye(4) if T_w_b is None else np.asarray(T_w_b, float)
    T0 = T_w_b @ phys.T_b_root @ se3_exp(phys.e0) @ inv_T(phys.T_k_tip)
    scale = np.concatenate([np.diag(phys.J), np.full(3, phys.mass)])

    def fun(d):
        return scale * _net_accel(phys, T_w_b, T0 @ se3_exp(d))

    sol = root(fun, np.zeros(6), method="hybr", options={"xtol": 1e-13})
    resid = np.abs(fun(sol.x)).max()
    if resid > 1e-8 * max(1.0, phys.mass * np.linalg.norm(phys.g_w)):
        raise ConfigError(f"no static equilibrium found (residual wrench {resid:.3g}); is the spring too soft?")
    return T0 @ se3_exp(sol.x)


def _linearise(phys: Physics, T_w_b: np.ndarray):
    """Stiffness and damping (6x6) about the equilibrium, in body coordinates [dtheta; dp_body]."""
    T_eq = static_equilibrium(phys, T_w_b)
    Mdiag = np.concatenate([np.ones(3), np.full(3, phys.mass)])

    def gen_force(d, V):
        T = T_eq @ se3_exp(d)
        R = T[:3, :3]
        z = np.zeros((1, 3))
        acc = com_accelerations(phys, T_w_b[None], z, z, T[None], (R @ V[3:])[None], V[None, :3])
        tau = phys.J @ acc["alpha_k"][0] + np.cross(V[:3], phys.J @ V[:3])
        f = phys.mass * (R.T @ acc["a_w"][0])
        return np.concatenate([tau, f])

    K = np.zeros((6, 6))
    C = np.zeros((6, 6))
    z6 = np.zeros(6)
    for i in range(6):
        h = 1e-6
        d = np.zeros(6)
        d[i] = h
        K[:, i] = -(gen_force(d, z6) - gen_force(-d, z6)) / (2 * h)
        hv = 1e-5 * (COULOMB_RATE_SCALE if phys.coulomb else 1.0)
        C[:, i] = -(gen_force(z6, d / h * hv) - gen_force(z6, -d / h * hv)) / (2 * hv)
    M = np.diag(Mdiag)
    M[:3, :3] = phys.J
    return 0.5 * (K + K.T), C, M, T_eq


def _modes(phys: Physics, T_w_b: np.ndarray | None = None):
    T_w_b = np.eye(4) if T_w_b is None else T_w_b
    K, C, M, _ = _linearise(phys, T_w_b)
    w2, _ = np.linalg.eig(np.linalg.solve(M, K))
    w2 = np.sort(np.real(w2))
    if w2.min() <= 0:
        raise ConfigError("rig is statically unstable at this orientation (negative stiffness mode)")
    A = np.zeros((12, 12))
    A[:6, 6:] = np.eye(6)
    A[6:, :6] = -np.linalg.solve(M, K)
    A[6:, 6:] = -np.linalg.solve(M, C)
    lam = np.linalg.eigvals(A)
    return np.sqrt(w2) / (2 * np.pi), lam


def rig_modes(rig: Rig | Physics, orientation: str = "upright", effects: dict | None = None) -> dict[str, Any]:
    """Linearised modes about the static equilibrium of a base at rest in ``orientation``.

    Returns ``freq_hz`` (6,) undamped natural frequencies (ascending, gravity included,
    from ``K q = w^2 M q`` with ``M = blockdiag(J, m I)``), ``eigenvalues`` (12,) of the
    damped first-order system [1/s], ``zeta`` damping ratios of the oscillatory ones.
    """
    from springgraph.motion import orientation_matrix

    phys = _as_physics(rig, effects)
    T_w_b = make_T(orientation_matrix(orientation), np.zeros(3))
    f, lam = _modes(phys, T_w_b)
    osc = lam[np.imag(lam) > 1e-9]
    osc = osc[np.argsort(np.abs(osc))]
    return {"freq_hz": f, "eigenvalues": lam, "zeta": -np.real(osc) / np.abs(osc)}


def auto_substeps(phys: Physics, rate_hz: float, min_rate_hz: float = 1000.0) -> int:
    """RK4 steps per output sample.

    At least ``min_rate_hz``; ``|lambda| h <= 1.5`` (stability) for every eigenvalue of
    the linearised rig and ``|lambda| h <= 0.25`` (RK4 amplitude error ~(|lambda| h)^6/144
    a step) for lightly damped modes (zeta < 0.2).
    """
    _, lam = _modes(phys)
    mag = np.abs(lam)
    zeta = -np.real(lam) / np.maximum(mag, 1e-300)
    need = np.where(zeta < 0.2, mag / 0.25, mag / 1.5)
    return int(max(math.ceil(min_rate_hz / rate_hz), math.ceil(need.max() / rate_hz - 1e-9)))


def rig_energy(rig: Rig | Physics, T_w_b, T_w_k, v_w_k, omega_k, effects: dict | None = None) -> np.ndarray:
    """Total energy (N,) [J] of a camera on a base at rest: kinetic + elastic + gravity (z up)."""
    phys = _as_physics(rig, effects)
    T_w_k = np.asarray(T_w_k, float)
    T_rt = inv_T(np.asarray(T_w_b, float) @ phys.T_b_root) @ T_w_k @ phys.T_k_tip
    e = se3_log(T_rt) - phys.e0
    U = 0.5 * np.einsum("ni,ij,nj->n", e, phys.K6, e) + 0.25 * phys.cubic * (np.diag(phys.K6)[:3] * e[:, :3] ** 4).sum(1)
    U = U - phys.preload * e[:, 5]
    kin = 0.5 * phys.mass * (np.asarray(v_w_k) ** 2).sum(1) + 0.5 * np.einsum("ni,ij,nj->n", omega_k, phys.J, omega_k)
    return kin + U - phys.mass * T_w_k[:, :3, 3] @ phys.g_w


# =========================================================== scalar RK4 integrator


def _make_rhs(phys: Physics) -> Callable:
    """Right-hand side on 13 floats (q_xyzw, p_w, v_w, omega_k) for one base stage tuple."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = phys.T_k_tip[:3, :3].tolist()  # R_k_tip
    tx, ty, tz = phys.T_k_tip[:3, 3].tolist()
    K = phys.K6.tolist()
    e0 = phys.e0.tolist()
    C = phys.C6.tolist()
    beta, coul, drag, cubic, pre = phys.beta, phys.coulomb, phys.air_drag, phys.cubic, phys.preload
    kd = [cubic * K[i][i] for i in range(3)]
    rate_dep = phys.rate_dependent
    inv_m = 1.0 / phys.mass
    gx, gy, gz = phys.g_w.tolist()
    (j00, j01, j02), (j10, j11, j12), (j20, j21, j22) = phys.J.tolist()
    (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = np.linalg.inv(phys.J).tolist()
    sqrt, acos, sin, cos, tanh = math.sqrt, math.acos, math.sin, math.cos, math.tanh
    eps = COULOMB_RATE_SCALE

    def cr(a0, a1, a2, b0, b1, b2):
        return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0

    def q_apply(f0, f1, f2, r0, r1, r2, c2, c3, c4, x0, x1, x2):
        """Barfoot's Q(phi, rho) x (SE(3) left-Jacobian block), via cross products."""
        a = cr(f0, f1, f2, x0, x1, x2)          # phi x
        aa = cr(f0, f1, f2, *a)                 # phi phi x
        b = cr(r0, r1, r2, x0, x1, x2)          # rho x
        ra = cr(r0, r1, r2, *a)                 # rho phi x
        raa = cr(r0, r1, r2, *aa)               # rho phi phi x
        fb = cr(f0, f1, f2, *b)                 # phi rho x
        ffb = cr(f0, f1, f2, *fb)               # phi phi rho x
        fra = cr(f0, f1, f2, *ra)               # phi rho phi x
        fraa = cr(f0, f1, f2, *raa)             # phi rho phi phi x
        ffra = cr(f0, f1, f2, *fra)             # phi phi rho phi x
        return tuple(
            0.5 * b[i] + c2 * (fb[i] + ra[i] + fra[i]) + c3 * (ffb[i] + raa[i] - 3.0 * fra[i]) + c4 * (fraa[i] + ffra[i])
            for i in range(3)
        )

    def rhs(x, B):
        qx, qy, qz, qw, px, py, pz, vx, vy, vz, wx, wy, wz = x
        (b00, b01, b02, b10, b11, b12, b20, b21, b22, rx, ry, rz, ox, oy, oz, ux, uy, uz) = B  # R_root_w, p_w_root, V_root
        s = 2.0 / (qx * qx + qy * qy + qz * qz + qw * qw)
        r00 = 1 - s * (qy * qy + qz * qz); r01 = s * (qx * qy - qz * qw); r02 = s * (qx * qz + qy * qw)
        r10 = s * (qx * qy + qz * qw); r11 = 1 - s * (qx * qx + qz * qz); r12 = s * (qy * qz - qx * qw)
        r20 = s * (qx * qz - qy * qw); r21 = s * (qy * qz + qx * qw); r22 = 1 - s * (qx * qx + qy * qy)
        # M = R_root_w R_w_k
        m00 = b00 * r00 + b01 * r10 + b02 * r20; m01 = b00 * r01 + b01 * r11 + b02 * r21; m02 = b00 * r02 + b01 * r12 + b02 * r22
        m10 = b10 * r00 + b11 * r10 + b12 * r20; m11 = b10 * r01 + b11 * r11 + b12 * r21; m12 = b10 * r02 + b11 * r12 + b12 * r22
        m20 = b20 * r00 + b21 * r10 + b22 * r20; m21 = b20 * r01 + b21 * r11 + b22 * r21; m22 = b20 * r02 + b21 * r12 + b22 * r22
        # R_rt = M R_k_tip ; p_rt = R_root_w (p - p_root) + M t
        R00 = m00 * a00 + m01 * a10 + m02 * a20; R01 = m00 * a01 + m01 * a11 + m02 * a21; R02 = m00 * a02 + m01 * a12 + m02 * a22
        R10 = m10 * a00 + m11 * a10 + m12 * a20; R11 = m10 * a01 + m11 * a11 + m12 * a21; R12 = m10 * a02 + m11 * a12 + m12 * a22
        R20 = m20 * a00 + m21 * a10 + m22 * a20; R21 = m20 * a01 + m21 * a11 + m22 * a21; R22 = m20 * a02 + m21 * a12 + m22 * a22
        dx, dy, dz = px - rx, py - ry, pz - rz
        p0 = b00 * dx + b01 * dy + b02 * dz + m00 * tx + m01 * ty + m02 * tz
        p1 = b10 * dx + b11 * dy + b12 * dz + m10 * tx + m11 * ty + m12 * tz
        p2 = b20 * dx + b21 * dy + b22 * dz + m20 * tx + m21 * ty + m22 * tz
        # SO(3) log
        c = 0.5 * (R00 + R11 + R22 - 1.0)
        if c > 1.0:
            c = 1.0
        th = acos(c) if c > -1.0 else math.pi
        if th > math.pi - 1e-3:
            raise _NearPi()
        w0, w1, w2 = 0.5 * (R21 - R12), 0.5 * (R02 - R20), 0.5 * (R10 - R01)
        t2 = th * th
        if th < 1e-4:
            f = 1.0 + t2 / 6.0
            D = 1.0 / 12.0 + t2 / 720.0
            c2 = 1.0 / 6.0 - t2 / 120.0
            c3 = 1.0 / 24.0 - t2 / 720.0
            c4 = 1.0 / 120.0 - t2 / 2520.0
        else:
            sn, cs = sin(th), cos(th)
            f = th / sn
            D = (1.0 - th * sn / (2.0 * (1.0 - cs))) / t2
            c2 = (th - sn) / (t2 * th)
            c3 = (t2 + 2.0 * cs - 2.0) / (2.0 * t2 * t2)
            c4 = (2.0 * th - 3.0 * sn + th * cs) / (2.0 * t2 * t2 * th)
        f0, f1, f2 = f * w0, f * w1, f * w2
        # rho = J_l^-1(phi) p = p - 1/2 phi x p + D phi x (phi x p)
        h0, h1, h2 = cr(f0, f1, f2, p0, p1, p2)
        k0, k1, k2 = cr(f0, f1, f2, h0, h1, h2)
        q0, q1, q2 = p0 - 0.5 * h0 + D * k0, p1 - 0.5 * h1 + D * k1, p2 - 0.5 * h2 + D * k2
        e = (f0 - e0[0], f1 - e0[1], f2 - e0[2], q0 - e0[3], q1 - e0[4], q2 - e0[5])
        g = [K[i][0] * e[0] + K[i][1] * e[1] + K[i][2] * e[2] + K[i][3] * e[3] + K[i][4] * e[4] + K[i][5] * e[5] for i in range(6)]
        if cubic:
            g[0] += kd[0] * e[0] ** 3
            g[1] += kd[1] * e[1] ** 3
            g[2] += kd[2] * e[2] ** 3
        g[5] -= pre
        if rate_dep:
            # tip twist (tip frame) relative to the root: V_tip - Ad(T_tip_root) V_root
            vb0 = r00 * vx + r10 * vy + r20 * vz
            vb1 = r01 * vx + r11 * vy + r21 * vz
            vb2 = r02 * vx + r12 * vy + r22 * vz
            c0_, c1_, c2_ = cr(wx, wy, wz, tx, ty, tz)
            vb0 += c0_; vb1 += c1_; vb2 += c2_
            wt0 = a00 * wx + a10 * wy + a20 * wz; wt1 = a01 * wx + a11 * wy + a21 * wz; wt2 = a02 * wx + a12 * wy + a22 * wz
            vt0 = a00 * vb0 + a10 * vb1 + a20 * vb2; vt1 = a01 * vb0 + a11 * vb1 + a21 * vb2; vt2 = a02 * vb0 + a12 * vb1 + a22 * vb2
            o0, o1, o2 = cr(ox, oy, oz, p0, p1, p2)
            o0 += ux; o1 += uy; o2 += uz
            V0 = wt0 - (R00 * ox + R10 * oy + R20 * oz)
            V1 = wt1 - (R01 * ox + R11 * oy + R21 * oz)
            V2 = wt2 - (R02 * ox + R12 * oy + R22 * oz)
            V3 = vt0 - (R00 * o0 + R10 * o1 + R20 * o2)
            V4 = vt1 - (R01 * o0 + R11 * o1 + R21 * o2)
            V5 = vt2 - (R02 * o0 + R12 * o1 + R22 * o2)
            # e_dot = J_r^-1(xi) V: A = J_r^-1(phi) = I + 1/2 [phi] + D [phi]^2
            h0, h1, h2 = cr(f0, f1, f2, V0, V1, V2)
            k0, k1, k2 = cr(f0, f1, f2, h0, h1, h2)
            d0, d1, d2 = V0 + 0.5 * h0 + D * k0, V1 + 0.5 * h1 + D * k1, V2 + 0.5 * h2 + D * k2
            # e_dot_v = A (V_v - Q^T e_dot_w), Q^T = Q(-phi, -rho)
            s0, s1, s2 = q_apply(-f0, -f1, -f2, -q0, -q1, -q2, c2, c3, c4, d0, d1, d2)
            y0, y1, y2 = V3 - s0, V4 - s1, V5 - s2
            h0, h1, h2 = cr(f0, f1, f2, y0, y1, y2)
            k0, k1, k2 = cr(f0, f1, f2, h0, h1, h2)
            ed = (d0, d1, d2, y0 + 0.5 * h0 + D * k0, y1 + 0.5 * h1 + D * k1, y2 + 0.5 * h2 + D * k2)
            if beta:
                for i in range(6):
                    Ci = C[i]
                    g[i] += Ci[0] * ed[0] + Ci[1] * ed[1] + Ci[2] * ed[2] + Ci[3] * ed[3] + Ci[4] * ed[4] + Ci[5] * ed[5]
            if coul:
                g[0] += coul * tanh(ed[0] / eps)
                g[1] += coul * tanh(ed[1] / eps)
                g[2] += coul * tanh(ed[2] / eps)
        # W = -J_r^-T g: W_v = -A^T g_v, W_w = -A^T (g_w - Q A^T g_v); A^T = I - 1/2 [phi] + D [phi]^2
        h0, h1, h2 = cr(f0, f1, f2, g[3], g[4], g[5])
        k0, k1, k2 = cr(f0, f1, f2, h0, h1, h2)
        n0, n1, n2 = g[3] - 0.5 * h0 + D * k0, g[4] - 0.5 * h1 + D * k1, g[5] - 0.5 * h2 + D * k2
        s0, s1, s2 = q_apply(f0, f1, f2, q0, q1, q2, c2, c3, c4, n0, n1, n2)
        y0, y1, y2 = g[0] - s0, g[1] - s1, g[2] - s2
        h0, h1, h2 = cr(f0, f1, f2, y0, y1, y2)
        k0, k1, k2 = cr(f0, f1, f2, h0, h1, h2)
        Tw0, Tw1, Tw2 = -(y0 - 0.5 * h0 + D * k0), -(y1 - 0.5 * h1 + D * k1), -(y2 - 0.5 * h2 + D * k2)
        # to the COM: f_k = R_k_tip f_tip, tau_k = R_k_tip tau_tip + t x f_k
        fk0 = -(a00 * n0 + a01 * n1 + a02 * n2); fk1 = -(a10 * n0 + a11 * n1 + a12 * n2); fk2 = -(a20 * n0 + a21 * n1 + a22 * n2)
        c0_, c1_, c2_ = cr(tx, ty, tz, fk0, fk1, fk2)
        tk0 = a00 * Tw0 + a01 * Tw1 + a02 * Tw2 + c0_
        tk1 = a10 * Tw0 + a11 * Tw1 + a12 * Tw2 + c1_
        tk2 = a20 * Tw0 + a21 * Tw1 + a22 * Tw2 + c2_
        Fx = r00 * fk0 + r01 * fk1 + r02 * fk2
        Fy = r10 * fk0 + r11 * fk1 + r12 * fk2
        Fz = r20 * fk0 + r21 * fk1 + r22 * fk2
        if drag:
            sp = drag * sqrt(vx * vx + vy * vy + vz * vz)
            Fx -= sp * vx; Fy -= sp * vy; Fz -= sp * vz
        # Euler: J dw = tau - w x J w
        Jw0 = j00 * wx + j01 * wy + j02 * wz; Jw1 = j10 * wx + j11 * wy + j12 * wz; Jw2 = j20 * wx + j21 * wy + j22 * wz
        c0_, c1_, c2_ = cr(wx, wy, wz, Jw0, Jw1, Jw2)
        u0, u1, u2 = tk0 - c0_, tk1 - c1_, tk2 - c2_
        return (
            0.5 * (qw * wx + qy * wz - qz * wy),
            0.5 * (qw * wy + qz * wx - qx * wz),
            0.5 * (qw * wz + qx * wy - qy * wx),
            -0.5 * (qx * wx + qy * wy + qz * wz),
            vx, vy, vz,
            Fx * inv_m + gx, Fy * inv_m + gy, Fz * inv_m + gz,
            i00 * u0 + i01 * u1 + i02 * u2, i10 * u0 + i11 * u1 + i12 * u2, i20 * u0 + i21 * u1 + i22 * u2,
        )

    return rhs


class _NearPi(ArithmeticError):
    pass


def _base_stage_tuples(phys: Physics, base: BaseState) -> list:
    """Per-time tuples (R_root_w (9), p_w_root (3), root body twist [omega (3), v (3)])."""
    T_w_root = base.T_w_b @ phys.T_b_root
    R_rw = np.swapaxes(T_w_root[:, :3, :3], 1, 2)
    R_root_b = phys.T_b_root[:3, :3].T
    w_root = base.omega_b @ R_root_b.T
    R_w_b = base.T_w_b[:, :3, :3]
    w_w = np.einsum("nij,nj->ni", R_w_b, base.omega_b)
    v_w_root = base.v_w + np.cross(w_w, T_w_root[:, :3, 3] - base.T_w_b[:, :3, 3])
    v_root = np.einsum("nij,nj->ni", R_rw, v_w_root)
    arr = np.concatenate([R_rw.reshape(-1, 9), T_w_root[:, :3, 3], w_root, v_root], axis=1)
    return [tuple(r) for r in arr.tolist()]


# ================================================================ driving the rig


def _evaluate_base(base: Any, t: np.ndarray) -> BaseState:
    """Base kinematics from a :class:`BaseMotion`, a spline (``evaluate(t)`` with ``T_w_x,
    omega_x, v_w``) or a callable ``t -> (T_w_b, omega_b, v_w)``."""
    if hasattr(base, "evaluate"):
        s = base.evaluate(t)
    elif callable(base):
        s = base(t)
    else:
        raise ConfigError("base motion must have evaluate(t) or be a callable t -> (T_w_b, omega_b, v_w)")
    if isinstance(s, BaseState):
        return s
    if isinstance(s, tuple):
        T, w, v = s[:3]
    else:
        T = getattr(s, "T_w_b", None)
        T = getattr(s, "T_w_x") if T is None else T
        w = getattr(s, "omega_b", None)
        w = getattr(s, "omega_x") if w is None else w
        v = s.v_w
    T, w, v = np.asarray(T, float), np.asarray(w, float), np.asarray(v, float)
    z = np.zeros_like(w)
    return BaseState(np.asarray(t, float), T, w, z, v, z)


@dataclass(frozen=True)
class CameraSim:
    """Camera driven by a base: values at output times ``t`` (N,) [s] (stamps of the camera
    stream; the physical time is ``t - time_offset``). ``T_w_c`` (N,4,4) optical centre;
    ``T_w_k`` COM; ``v_w_c``, ``a_w_c`` [m/s, m/s^2] world; ``omega_c``, ``alpha_c`` body;
    ``f_c`` specific force (camera frame); ``e``, ``e_dot`` tip deflection and rate;
    ``state`` (N,13) integrator state (q_xyzw, p_w_k, v_w_k, omega_k)."""

    t: np.ndarray
    T_w_c: np.ndarray
    T_w_k: np.ndarray
    v_w_c: np.ndarray
    a_w_c: np.ndarray
    omega_c: np.ndarray
    alpha_c: np.ndarray
    f_c: np.ndarray
    e: np.ndarray
    e_dot: np.ndarray
    state: np.ndarray
    substeps: int
    integration_rate_hz: float


def equilibrium_state(phys: Physics, base_state: BaseState, i: int = 0) -> np.ndarray:
    """Integrator state (13,) at static equilibrium on the base pose ``i``, moving rigidly with the base."""
    T_w_b = base_state.T_w_b[i]
    T_w_k = static_equilibrium(phys, T_w_b)
    w_w = T_w_b[:3, :3] @ base_state.omega_b[i]
    v = base_state.v_w[i] + np.cross(w_w, T_w_k[:3, 3] - T_w_b[:3, 3])
    omega_k = T_w_k[:3, :3].T @ w_w
    return np.concatenate([R_to_quat_xyzw(T_w_k[:3, :3]), T_w_k[:3, 3], v, omega_k])


def state_from_pose(T_w_k: np.ndarray, v_w_k=(0.0, 0.0, 0.0), omega_k=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Integrator state (13,) from a COM pose and velocities."""
    return np.concatenate([R_to_quat_xyzw(T_w_k[:3, :3]), T_w_k[:3, 3], np.asarray(v_w_k, float), np.asarray(omega_k, float)])


def simulate_camera(
    rig: Rig | Physics,
    base_motion: Any,
    t: np.ndarray,
    effects: dict | None = None,
    state0: np.ndarray | None = None,
    substeps: int | None = None,
    progress: Callable[[float], None] | None = None,
) -> CameraSim:
    """Drive the camera with a given base motion and return it at the uniform stamps ``t``.

    ``base_motion``: a :class:`BaseMotion`, a fitted spline (``evaluate(t)`` returning
    ``T_w_x, omega_x, v_w``, e.g. :class:`springgraph.spline.SplitPoseSpline` of measured
    base poses) or a callable ``t -> (T_w_b, omega_b, v_w)``; only pose and twist enter
    the physics. Integration starts at ``t[0] - time_offset`` from ``state0`` (13,)
    (default: static equilibrium moving rigidly with the base) with RK4 at
    ``substeps / dt``. ``progress(fraction)`` is called now and then.
    """
    phys = _as_physics(rig, effects)
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 1 or len(t) < 2:
        raise ConfigError("simulate_camera needs at least two output times")
    dt = float(t[1] - t[0])
    if dt <= 0 or not np.allclose(np.diff(t), dt, rtol=1e-9, atol=1e-12):
        raise ConfigError("output times must be uniformly spaced and increasing")
    n_sub = int(substeps) if substeps else auto_substeps(phys, 1.0 / dt)
    if n_sub < 1:
        raise ConfigError(f"substeps must be >= 1, got {substeps}")
    h = dt / n_sub
    n_out = len(t)
    n_steps = (n_out - 1) * n_sub
    s0 = t[0] - phys.time_offset
    t_half = s0 + 0.5 * h * np.arange(2 * n_steps + 1)
    base_all = _evaluate_base(base_motion, t_half)
    stages = _base_stage_tuples(phys, base_all)
    x = list(map(float, equilibrium_state(phys, base_all, 0) if state0 is None else np.asarray(state0, float)))
    rhs = _make_rhs(phys)
    out = np.empty((n_out, 13))
    out[0] = x
    hh, h6 = 0.5 * h, h / 6.0
    every = max(1, n_steps // 100)
    rng13 = range(13)
    for j in range(n_steps):
        B0, Bh, B1 = stages[2 * j], stages[2 * j + 1], stages[2 * j + 2]
        try:
            k1 = rhs(x, B0)
            k2 = rhs([x[i] + hh * k1[i] for i in rng13], Bh)
            k3 = rhs([x[i] + hh * k2[i] for i in rng13], Bh)
            k4 = rhs([x[i] + h * k3[i] for i in rng13], B1)
        except _NearPi:
            raise ConfigError(f"spring deflection reached 180 deg at t = {t_half[2 * j]:.3f} s (rig far too soft?)") from None
        x = [x[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]) for i in rng13]
        n = 1.0 / math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2] + x[3] * x[3])
        x[0] *= n; x[1] *= n; x[2] *= n; x[3] *= n
        if (j + 1) % n_sub == 0:
            out[(j + 1) // n_sub] = x
        if progress is not None and (j % every == 0):
            progress(j / n_steps)
    if not np.all(np.isfinite(out)):
        raise ConfigError("integration diverged (non-finite state); try more substeps")
    if progress is not None:
        progress(1.0)
    base_out = BaseState(*(getattr(base_all, f)[:: 2 * n_sub] for f in ("t", "T_w_b", "omega_b", "alpha_b", "v_w", "a_w")))
    return _camera_outputs(phys, t, out, base_out, n_sub, 1.0 / h)


def _camera_outputs(phys: Physics, t, states, base_out: BaseState, n_sub: int, rate: float) -> CameraSim:
    R_w_k = quat_xyzw_to_R(states[:, :4])
    T_w_k = make_T(R_w_k, states[:, 4:7])
    v_w_k, omega_k = states[:, 7:10], states[:, 10:13]
    acc = com_accelerations(phys, base_out.T_w_b, base_out.omega_b, base_out.v_w, T_w_k, v_w_k, omega_k)
    T_w_c, v_w_c, a_w_c, f_c = _offset_kinematics(phys, T_w_k, v_w_k, omega_k, acc["a_w"], acc["alpha_k"])
    return CameraSim(t, T_w_c, T_w_k, v_w_c, a_w_c, omega_k.copy(), acc["alpha_k"], f_c, acc["e"], acc["e_dot"], states, n_sub, rate)


# ======================================================================= simulate


@dataclass(frozen=True)
class SimResult:
    """A simulated recording. ``base``, ``camera`` as written (mocap noise included, world
    frame, 360 Hz by default); ``f_c``, ``alpha_c``, ``omega_c`` (N,3) true camera
    specific force [m/s^2], angular acceleration [rad/s^2], angular velocity [rad/s] in
    the camera frame at the camera stamps; ``truth`` JSON-able metadata; ``arrays``
    further true arrays (``e``, ``e_dot``, ``v_w_c``, ``a_w_c``, noise-free poses ...)."""

    base: Trajectory
    camera: Trajectory
    f_c: np.ndarray
    alpha_c: np.ndarray
    omega_c: np.ndarray
    truth: dict
    arrays: dict = field(default_factory=dict)

    @property
    def t(self) -> np.ndarray:
        return self.camera.t


def _add_mocap_noise(T: np.ndarray, rng: np.random.Generator, sigma_m: float, sigma_deg: float) -> np.ndarray:
    if sigma_m <= 0 and sigma_deg <= 0:
        return T
    n = len(T)
    out = T.copy()
    if sigma_deg > 0:
        out[:, :3, :3] = T[:, :3, :3] @ so3_exp(rng.normal(0.0, np.radians(sigma_deg), size=(n, 3)))
    if sigma_m > 0:
        out[:, :3, 3] = T[:, :3, 3] + rng.normal(0.0, sigma_m, size=(n, 3))
    return out


def _swing_stats(phys: Physics, T_w_b: np.ndarray, T_w_k: np.ndarray, orientation: str) -> dict:
    from springgraph.motion import orientation_matrix

    Tb0 = make_T(orientation_matrix(orientation), np.zeros(3))
    T_eq = static_equilibrium(phys, Tb0)
    D_eq = inv_T(Tb0) @ T_eq
    D = inv_T(T_w_b) @ T_w_k
    rel = inv_T(D_eq)[None] @ D
    ang = np.degrees(np.linalg.norm(so3_log(rel[:, :3, :3]), axis=1))
    disp = np.linalg.norm(D[:, :3, 3] - D_eq[:3, 3], axis=1) * 100
    unloaded = phys.T_b_root @ se3_exp(phys.e0) @ inv_T(phys.T_k_tip)
    sag = (unloaded[:3, 3] - D_eq[:3, 3]) @ (Tb0[:3, :3].T @ -phys.g_w / np.linalg.norm(phys.g_w))
    return {
        "swing_rms_deg": float(np.sqrt(np.mean(ang**2))),
        "swing_max_deg": float(ang.max()),
        "swing_rms_cm": float(np.sqrt(np.mean(disp**2))),
        "swing_max_cm": float(disp.max()),
        "static_sag_cm": float(sag * 100),
    }


def simulate(
    rig: Rig,
    pattern: str = "C",
    seconds: float = 30.0,
    seed: int = 1,
    orientation: str = "upright",
    intensity: float = 1.0,
    handheld: float = 1.0,
    effects: dict | None = None,
    rate_hz: float = 360.0,
    mocap_noise: tuple[float, float] = (0.0, 0.0),
    *,
    substeps: int | None = None,
    preroll: float = 1.0,
    progress: Callable[[float], None] | None = None,
    base_motion: BaseMotion | None = None,
) -> SimResult:
    """Simulate a recording: seeded base motion ``pattern`` (A-D, rest) and the camera on ``rig``.

    Streams at ``rate_hz`` with stamps ``k / rate_hz``, k = 0 .. round(seconds rate_hz) - 1.
    The base ramps up from rest during ``preroll`` s before t = 0; the camera starts there
    at static equilibrium, so the recording has no start-up transient. ``effects``:
    ``{name: parameter}`` (see :data:`EFFECTS`), merged over the rig's own.
    ``mocap_noise = (metres, degrees)``: white noise on both written streams.
    ``base_motion``: drive the rig with this base instead of the pattern's (any object
    with ``evaluate(t) -> BaseState`` and an ``info`` dict holding ``pattern`` and
    ``orientation``, e.g. a replayed recording); ``pattern``, ``intensity`` and
    ``handheld`` are then ignored.
    """
    phys = resolve_effects(rig, effects)
    sigma_m, sigma_deg = (float(v) for v in mocap_noise)
    if sigma_m < 0 or sigma_deg < 0:
        raise ConfigError("mocap_noise must be >= 0")
    if not (rate_hz > 0):
        raise ConfigError(f"rate_hz must be positive, got {rate_hz}")
    motion = base_motion if base_motion is not None else make_base_motion(
        pattern, seconds, seed, orientation, intensity, handheld, preroll=preroll)
    n = int(round(seconds * rate_hz))
    if n < 2:
        raise ConfigError("seconds * rate_hz must give at least two samples")
    n_pre = int(math.ceil(max(preroll - phys.time_offset, 0.0) * rate_hz - 1e-9))
    t_all = np.arange(-n_pre, n) / rate_hz
    sim = simulate_camera(phys, motion, t_all, state0=None, substeps=substeps, progress=progress)
    keep = slice(n_pre, None)
    t = t_all[keep]
    base_state = motion.evaluate(t)
    rng = np.random.default_rng([int(seed), 2])
    T_b_meas = _add_mocap_noise(base_state.T_w_b, rng, sigma_m, sigma_deg)
    T_c_meas = _add_mocap_noise(sim.T_w_c[keep], rng, sigma_m, sigma_deg)
    base = Trajectory(t, T_b_meas, name="base")
    camera = Trajectory(t, T_c_meas, name="camera")
    # base pose at the camera's physical time, for the deflection statistics
    base_phys = motion.evaluate(t - phys.time_offset)
    stats = _swing_stats(phys, base_phys.T_w_b, sim.T_w_k[keep], orientation)
    truth = {
        "format": "springgraph-simulation/1",
        "rig": rig.to_dict(),
        "rig_fingerprint": rig.fingerprint(),
        "effects": phys.effects,
        "effect_units": {k: EFFECTS[k][0] for k in phys.effects},
        "effective": {
            "beta_s": phys.beta, "cubic_per_rad2": phys.cubic, "K6": phys.K6.tolist(), "preload_N": phys.preload,
            "coulomb_Nm": phys.coulomb, "air_drag_kg_per_m": phys.air_drag, "com_offset_m": phys.r_c.tolist(),
            "time_offset_s": phys.time_offset,
        },
        "pattern": motion.info["pattern"],
        "orientation": motion.info["orientation"],
        "seconds": float(seconds),
        "seed": int(seed),
        "intensity": float(intensity),
        "handheld": float(handheld),
        "rate_hz": float(rate_hz),
        "mocap_noise": {"position_m": sigma_m, "rotation_deg": sigma_deg},
        "motion": motion.info,
        "integrator": {"method": "RK4 (quaternion, renormalised)", "rate_hz": round(sim.integration_rate_hz, 6), "substeps": sim.substeps},
        "conventions": {
            "world": "z up, g_w = [0, 0, -gravity]",
            "camera_frame": "optical centre (COM + com_offset), OpenCV axes",
            "f_c": "R_w_c^T (a_w_c - g_w), camera frame, m/s^2",
            "tangent_order": "[omega, v]",
            "time_offset": "camera stamp t shows the camera at true time t - time_offset; base stamps are true time",
        },
        "stats": stats,
        "files": {"base": "base.tum", "camera": "camera.tum", "arrays": "truth.npz"},
        "arrays": {
            "file": "truth.npz",
            "fields": {
                "t": "camera stamps [s] (N,)",
                "f_c": "true specific force, camera frame [m/s^2] (N,3)",
                "alpha_c": "true angular acceleration, camera frame [rad/s^2] (N,3)",
                "omega_c": "true angular velocity, camera frame [rad/s] (N,3)",
                "v_w_c": "optical-centre velocity, world [m/s] (N,3)",
                "a_w_c": "optical-centre acceleration, world [m/s^2] (N,3)",
                "e": "spring tip deflection [rad, m] (N,6), [omega, v]",
                "e_dot": "deflection rate [rad/s, m/s] (N,6)",
                "T_w_b": "noise-free base poses at the stamps (N,4,4)",
                "T_w_c": "noise-free camera poses at the stamps (N,4,4)",
            },
        },
    }
    arrays = {
        "t": t,
        "f_c": sim.f_c[keep],
        "alpha_c": sim.alpha_c[keep],
        "omega_c": sim.omega_c[keep],
        "v_w_c": sim.v_w_c[keep],
        "a_w_c": sim.a_w_c[keep],
        "e": sim.e[keep],
        "e_dot": sim.e_dot[keep],
        "T_w_b": base_state.T_w_b,
        "T_w_c": sim.T_w_c[keep],
    }
    return SimResult(base, camera, arrays["f_c"], arrays["alpha_c"], arrays["omega_c"], truth, arrays)


def write_simulation(result: SimResult, out_dir: str | os.PathLike) -> dict[str, str]:
    """Write ``DIR/base.tum``, ``DIR/camera.tum``, ``DIR/truth.json`` and ``DIR/truth.npz`` atomically.

    Returns the written paths by role. Nothing appears in ``out_dir`` if writing fails.
    """
    import json
    from pathlib import Path

    from springgraph.atomic import atomic_output_dir
    from springgraph.formats import write_tum

    tr = result.truth
    head = (
        f"springgraph simulate: pattern {tr['pattern']} orientation {tr['orientation']} seed {tr['seed']} "
        f"rig {tr['rig']['name']} ({tr['rig_fingerprint']})"
    )
    with atomic_output_dir(out_dir) as stage:
        write_tum(stage / "base.tum", result.base, header=f"{head}\nbase T_w_b, world frame z up\ntimestamp tx ty tz qx qy qz qw")
        write_tum(stage / "camera.tum", result.camera, header=f"{head}\ncamera T_w_c (optical centre), world frame z up\ntimestamp tx ty tz qx qy qz qw")
        with open(stage / "truth.npz", "wb") as fh:
            np.savez(fh, **result.arrays)
        (stage / "truth.json").write_text(json.dumps(tr, indent=2) + "\n", encoding="utf-8")
    out = Path(out_dir)
    return {k: str(out / f) for k, f in (("base", "base.tum"), ("camera", "camera.tum"), ("truth", "truth.json"), ("arrays", "truth.npz"))}
