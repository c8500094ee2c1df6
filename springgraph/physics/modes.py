"""Statics and small oscillations of a resolved rig (:class:`Physics`): static
equilibrium, the linearised stiffness and damping, mode frequencies and
eigenvalues, the integrator step count they imply, and the total energy.

Equilibrium and linearisation use :func:`springgraph.physics.dynamics.com_accelerations`
(docs/physics.md); the world is z up with gravity ``g_w``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import root

from springgraph.errors import ConfigError, fmt_num
from springgraph.lie import inv_T, se3_exp, se3_log
from springgraph.physics.dynamics import com_accelerations
from springgraph.physics.params import COULOMB_RATE_SCALE, Physics

__all__ = ["equilibrium_pose", "linearise", "modes", "auto_substeps", "MAX_RK4_STEPS", "check_step_budget", "energy"]


def _net_accel(phys: Physics, T_w_b: np.ndarray, T_w_k: np.ndarray) -> np.ndarray:
    """[alpha_k; a_w] (6,) of a camera at rest on a base at rest."""
    z = np.zeros((1, 3))
    acc = com_accelerations(phys, T_w_b[None], z, z, T_w_k[None], z, z)
    return np.concatenate([acc["alpha_k"][0], acc["a_w"][0]])


def equilibrium_pose(phys: Physics, T_w_b: np.ndarray | None = None) -> np.ndarray:
    """COM pose ``T_w_k`` (4,4) at which spring wrench and gravity balance for a base at rest at ``T_w_b``.

    Solves ``tau_k = 0`` and ``R_w_k f_k + m g_w = 0`` (Newton / hybrid Powell on a right
    perturbation of the unloaded pose), to ~1e-12 relative.
    """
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


def linearise(phys: Physics, T_w_b: np.ndarray):
    """Stiffness and damping (6x6) about the equilibrium, in body coordinates [dtheta; dp_body].

    Returns ``(K, C, M, T_eq)``: symmetric stiffness, damping, mass matrix
    ``blockdiag(J, m I)`` and the equilibrium COM pose (4,4).
    """
    T_eq = equilibrium_pose(phys, T_w_b)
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


def modes(phys: Physics, T_w_b: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Undamped natural frequencies (6,) [Hz] (ascending) and the damped system's eigenvalues (12,) [1/s].

    About the static equilibrium of a base at rest at ``T_w_b`` (default identity).
    """
    T_w_b = np.eye(4) if T_w_b is None else T_w_b
    K, C, M, _ = linearise(phys, T_w_b)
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


def auto_substeps(phys: Physics, rate_hz: float, min_rate_hz: float = 1000.0) -> int:
    """RK4 steps per output sample.

    At least ``min_rate_hz``; ``|lambda| h <= 1.5`` (stability) for every eigenvalue of
    the linearised rig and ``|lambda| h <= 0.25`` (RK4 amplitude error ~(|lambda| h)^6/144
    a step) for lightly damped modes (zeta < 0.2).
    """
    _, lam = modes(phys)
    mag = np.abs(lam)
    zeta = -np.real(lam) / np.maximum(mag, 1e-300)
    need = np.where(zeta < 0.2, mag / 0.25, mag / 1.5)
    return int(max(math.ceil(min_rate_hz / rate_hz), math.ceil(need.max() / rate_hz - 1e-9)))


MAX_RK4_STEPS = 2_000_000
"""Most RK4 steps one simulation may take (memory ~1 GB, a few minutes): checked before anything is allocated."""


def check_step_budget(n_out: int, substeps: int, rate_hz: float) -> None:
    """:class:`ConfigError` when ``n_out`` samples at ``rate_hz`` with ``substeps`` RK4 steps each exceed
    :data:`MAX_RK4_STEPS` (a stiff rig, e.g. a huge damping, or a very long recording), before any compute."""
    steps = max(n_out - 1, 0) * int(substeps)
    if steps > MAX_RK4_STEPS:
        raise ConfigError(
            f"the simulation would take {steps:.3g} RK4 steps ({n_out} samples at {fmt_num(rate_hz)} Hz x {substeps} "
            f"substeps; the substeps follow the rig's fastest, most damped mode), more than the allowed "
            f"{MAX_RK4_STEPS:.3g}: shorten --seconds, lower --rate, or soften the damping / friction / stiffness"
        )


def energy(phys: Physics, T_w_b, T_w_k, v_w_k, omega_k) -> np.ndarray:
    """Total energy (N,) [J] of a camera on a base at rest: kinetic + elastic + gravity (z up)."""
    T_w_k = np.asarray(T_w_k, float)
    T_rt = inv_T(np.asarray(T_w_b, float) @ phys.T_b_root) @ T_w_k @ phys.T_k_tip
    e = se3_log(T_rt) - phys.e0
    U = 0.5 * np.einsum("ni,ij,nj->n", e, phys.K6, e) + 0.25 * phys.cubic * (np.diag(phys.K6)[:3] * e[:, :3] ** 4).sum(1)
    U = U - phys.preload * e[:, 5]
    kin = 0.5 * phys.mass * (np.asarray(v_w_k) ** 2).sum(1) + 0.5 * np.einsum("ni,ij,nj->n", omega_k, phys.J, omega_k)
    return kin + U - phys.mass * T_w_k[:, :3, 3] @ phys.g_w
