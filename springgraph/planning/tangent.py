"""Tangent-linear RK4 of the rig: the Jacobians of every integration step of a nominal recording.

The simulator (:func:`springgraph.simulator.simulate_camera`) advances the 13-float state
``x = (q_xyzw, p_w_k, v_w_k, omega_k)`` with classical RK4 (quaternion renormalised)::

    k1 = f(x, B0)   k2 = f(x + h/2 k1, Bh)   k3 = f(x + h/2 k2, Bh)   k4 = f(x + h k3, B1)
    x+ = N(x + h/6 (k1 + 2 k2 + 2 k3 + k4)),   N(q) = q / |q| on the quaternion

with ``B0, Bh, B1`` the base at the step's start, middle and end. The base is perturbed by
the 12-vector ``d = [dtheta_b, dp_w, dtheta_b_dot, dp_w_dot]`` (body rotation [rad], world
position [m] and their time derivatives [rad/s, m/s]) at each stage time::

    R_w_b' = R_w_b Exp(dtheta_b),  p_w_b' = p_w_b + dp_w,
    omega_b' = Exp(dtheta_b)^T omega_b + J_r(dtheta_b) dtheta_b_dot,  v_w' = v_w + dp_w_dot

:func:`linearise` returns, for every step ``j``, ``Phi_j = dx+/dx`` (13, 13) and
``Gamma_j = dx+/d(d0, dh, d1)`` (13, 3, 12) at ``d = 0``: the chain rule through the four
stages, with the stage Jacobians ``df/dx``, ``df/dd`` from central differences of the
vectorised right-hand side (:func:`springgraph.physics.rhs.make_rhs_batch`, all stages of all steps in
one batch). The nominal states are :func:`simulate_camera`'s own (``substeps=1`` on the
step grid), so ``Phi``, ``Gamma`` are the tangent-linear model of exactly that simulation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from springgraph.lie import so3_exp, so3_right_jacobian
from springgraph.motion import BaseState
from springgraph.physics.params import Physics
from springgraph.physics.rhs import base_stage_array
from springgraph.physics.rhs import make_rhs_batch

__all__ = ["BASE_PERTURBATION_DIM", "StepJacobians", "perturb_base", "linearise", "STATE_STEP", "BASE_STEP"]

BASE_PERTURBATION_DIM = 12
"""Length of the base perturbation ``[dtheta_b, dp_w, dtheta_b_dot, dp_w_dot]`` at one stage time."""
STATE_STEP = 1e-6
"""Central-difference step on each state entry (quaternion, m, m/s, rad/s)."""
BASE_STEP = 1e-6
"""Central-difference step on each base perturbation entry (rad, m, rad/s, m/s)."""


@dataclass(frozen=True)
class StepJacobians:
    """Tangent-linear model of ``n`` RK4 steps of length ``h`` [s] from the times ``t`` (n,) [s].

    ``Phi`` (n, 13, 13): ``d x_{j+1} / d x_j``; ``Gamma`` (n, 13, 3, 12): ``d x_{j+1} / d d_j^s``
    for the stages ``s`` = start, half, end; ``states`` (n + 1, 13) the nominal states."""

    t: np.ndarray
    h: float
    Phi: np.ndarray
    Gamma: np.ndarray
    states: np.ndarray


def perturb_base(base: BaseState, d: np.ndarray) -> BaseState:
    """``base`` (N samples) with the perturbation ``d`` (N, 12) applied exactly (module docstring).

    Accelerations are not perturbed (the physics reads pose and twist only)."""
    d = np.asarray(d, float)
    E = so3_exp(d[:, :3])
    R_w_b = base.T_w_b[:, :3, :3] @ E
    T = base.T_w_b.copy()
    T[:, :3, :3] = R_w_b
    T[:, :3, 3] = base.T_w_b[:, :3, 3] + d[:, 3:6]
    w = np.einsum("nji,nj->ni", E, base.omega_b) + np.einsum("nij,nj->ni", so3_right_jacobian(d[:, :3]), d[:, 6:9])
    return BaseState(base.t, T, w, base.alpha_b, base.v_w + d[:, 9:12], base.a_w)


def _stage_jacobians(rhs, X: np.ndarray, B0: np.ndarray, Bp: np.ndarray, Bm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``df/dx`` (N, 13, 13) and ``df/dd`` (N, 13, 12) at the states ``X`` (N, 13) on the base stages ``B0``
    (18, N), with ``Bp``, ``Bm`` (12, 18, N) the stages under ``+-BASE_STEP`` of each perturbation entry."""
    n = len(X)
    A = np.empty((n, 13, 13))
    G = np.empty((n, 13, BASE_PERTURBATION_DIM))
    xs = X.T
    for i in range(13):
        dx = np.zeros((13, 1))
        dx[i] = STATE_STEP
        A[:, :, i] = ((rhs(xs + dx, B0) - rhs(xs - dx, B0)) / (2 * STATE_STEP)).T
    for i in range(BASE_PERTURBATION_DIM):
        G[:, :, i] = ((rhs(xs, Bp[i]) - rhs(xs, Bm[i])) / (2 * BASE_STEP)).T
    return A, G


def _perturbed_stages(phys: Physics, base: BaseState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Base stage arrays (18, N) of ``base`` and (12, 18, N) under ``+-BASE_STEP`` on each perturbation entry."""
    n = len(base.t)
    B0 = base_stage_array(phys, base).T
    Bp = np.empty((BASE_PERTURBATION_DIM, 18, n))
    Bm = np.empty_like(Bp)
    for i in range(BASE_PERTURBATION_DIM):
        d = np.zeros((n, BASE_PERTURBATION_DIM))
        d[:, i] = BASE_STEP
        Bp[i] = base_stage_array(phys, perturb_base(base, d)).T
        Bm[i] = base_stage_array(phys, perturb_base(base, -d)).T
    return B0, Bp, Bm


def _take(base: BaseState, idx: np.ndarray) -> BaseState:
    return BaseState(base.t[idx], base.T_w_b[idx], base.omega_b[idx], base.alpha_b[idx], base.v_w[idx], base.a_w[idx])


def linearise(phys: Physics, base_half: BaseState, states: np.ndarray, t: np.ndarray, h: float,
              chunk: int = 2048) -> StepJacobians:
    """Tangent-linear model of the RK4 steps from ``states[j]`` at ``t[j]`` (n + 1 states, n steps).

    ``base_half``: the nominal base at the ``2 n + 1`` half-step times ``t[0] + k h / 2``.
    Evaluated in chunks of ``chunk`` steps (memory ~ 50 chunk x 13 x 18 floats a stage).
    """
    rhs = make_rhs_batch(phys)
    n = len(states) - 1
    Phi = np.empty((n, 13, 13))
    Gamma = np.empty((n, 13, 3, BASE_PERTURBATION_DIM))
    I13 = np.eye(13)
    for a in range(0, n, chunk):
        b = min(n, a + chunk)
        x = states[a:b]
        # stages of steps a..b-1 are the half-step samples 2a .. 2b (start, half, end of each step)
        B0, Bp, Bm = _perturbed_stages(phys, _take(base_half, np.arange(2 * a, 2 * b + 1)))
        i0, ih, i1 = (2 * np.arange(b - a) + s for s in range(3))
        k1 = rhs(x.T, B0[:, i0]).T
        x2 = x + 0.5 * h * k1
        k2 = rhs(x2.T, B0[:, ih]).T
        x3 = x + 0.5 * h * k2
        k3 = rhs(x3.T, B0[:, ih]).T
        x4 = x + h * k3
        k4 = rhs(x4.T, B0[:, i1]).T
        A1, G1 = _stage_jacobians(rhs, x, B0[:, i0], Bp[:, :, i0], Bm[:, :, i0])
        A2, G2 = _stage_jacobians(rhs, x2, B0[:, ih], Bp[:, :, ih], Bm[:, :, ih])
        A3, G3 = _stage_jacobians(rhs, x3, B0[:, ih], Bp[:, :, ih], Bm[:, :, ih])
        A4, G4 = _stage_jacobians(rhs, x4, B0[:, i1], Bp[:, :, i1], Bm[:, :, i1])
        m = b - a
        Z = np.zeros((m, 13, 3, BASE_PERTURBATION_DIM))
        # stage tangents: dk = Kx dx + Kd [d0, dh, d1]
        K1x, K1d = A1, Z.copy()
        K1d[:, :, 0] = G1
        K2x = A2 + 0.5 * h * A2 @ K1x
        K2d = 0.5 * h * np.einsum("nij,njsk->nisk", A2, K1d)
        K2d[:, :, 1] += G2
        K3x = A3 + 0.5 * h * A3 @ K2x
        K3d = 0.5 * h * np.einsum("nij,njsk->nisk", A3, K2d)
        K3d[:, :, 1] += G3
        K4x = A4 + h * A4 @ K3x
        K4d = h * np.einsum("nij,njsk->nisk", A4, K3d)
        K4d[:, :, 2] += G4
        Yx = I13 + h / 6.0 * (K1x + 2.0 * (K2x + K3x) + K4x)
        Yd = h / 6.0 * (K1d + 2.0 * (K2d + K3d) + K4d)
        # quaternion renormalisation: dN = (I - u u^T) / |y_q|, u = y_q / |y_q|
        yq = x[:, :4] + h / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)[:, :4]
        nq = np.linalg.norm(yq, axis=1)
        u = yq / nq[:, None]
        Nq = (np.eye(4)[None] - u[:, :, None] * u[:, None, :]) / nq[:, None, None]
        Phi[a:b] = Yx
        Phi[a:b, :4] = Nq @ Yx[:, :4]
        Gamma[a:b] = Yd
        Gamma[a:b, :4] = np.einsum("nij,njsk->nisk", Nq, Yd[:, :4])
    return StepJacobians(np.asarray(t[:n], float), float(h), Phi, Gamma, np.asarray(states, float))
