"""The integrator's state and the scalar Newton-Euler right-hand side.

State: 13 floats ``(q_xyzw, p_w_k, v_w_k, omega_k)``: the COM frame's unit
quaternion ``R_w_k``, position and world velocity [m, m/s], body angular
velocity [rad/s]. :func:`make_rhs` evaluates the dynamics of
:mod:`springgraph.physics.dynamics` on it for one base stage tuple
(:func:`base_stage_tuples`). It is plain Python float arithmetic: a 3-vector
numpy call costs more than the maths, and RK4 calls it four times a step.
:func:`make_rhs_batch` is the same body on arrays (many states and base stages
at once), for the planning library's batched sensitivities.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from springgraph.lie import R_to_quat_xyzw
from springgraph.motion import BaseState
from springgraph.physics.modes import equilibrium_pose
from springgraph.physics.params import COULOMB_RATE_SCALE, Physics

__all__ = ["make_rhs", "make_rhs_batch", "NearPiError", "base_stage_tuples", "base_stage_array", "equilibrium_state", "state_from_pose"]


def make_rhs(phys: Physics) -> Callable:
    """Right-hand side on 13 floats (q_xyzw, p_w, v_w, omega_k) for one base stage tuple."""
    return _make_rhs(phys, batched=False)


def make_rhs_batch(phys: Physics) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """The same right-hand side on arrays: ``rhs(x, B) -> dx/dt`` with ``x`` (13, N) states, ``B`` (18, N) base
    stages (the rows of :func:`base_stage_array`, transposed), result (13, N): one call evaluates thousands of
    (state, base) pairs (the batched finite differences of :mod:`springgraph.planning.tangent`). The small-angle
    branch of the SO(3) log is chosen per entry; :class:`NearPiError` when any deflection reaches 180 deg."""
    return _make_rhs(phys, batched=True)


def _log_coeffs(c: float) -> tuple[float, float, float, float, float]:
    """``(f, D, c2, c3, c4)`` of the SO(3) log at ``cos(theta) = c``: ``phi = f w`` (``w`` the skew part of R),
    ``J_r^-1 = I + 1/2 [phi] + D [phi]^2``, and the coefficients of Barfoot's Q; series below 1e-4 rad."""
    if c > 1.0:
        c = 1.0
    th = math.acos(c) if c > -1.0 else math.pi
    if th > math.pi - 1e-3:
        raise NearPiError()
    t2 = th * th
    if th < 1e-4:
        return (1.0 + t2 / 6.0, 1.0 / 12.0 + t2 / 720.0, 1.0 / 6.0 - t2 / 120.0, 1.0 / 24.0 - t2 / 720.0,
                1.0 / 120.0 - t2 / 2520.0)
    sn, cs = math.sin(th), math.cos(th)
    return (th / sn, (1.0 - th * sn / (2.0 * (1.0 - cs))) / t2, (th - sn) / (t2 * th),
            (t2 + 2.0 * cs - 2.0) / (2.0 * t2 * t2), (2.0 * th - 3.0 * sn + th * cs) / (2.0 * t2 * t2 * th))


def _log_coeffs_batch(c: np.ndarray) -> tuple[np.ndarray, ...]:
    """:func:`_log_coeffs` per entry of ``c`` (N,), the series where ``theta < 1e-4``."""
    th = np.arccos(np.clip(c, -1.0, 1.0))
    if np.any(th > math.pi - 1e-3):
        raise NearPiError()
    t2 = th * th
    small = th < 1e-4
    ths = np.where(small, 1.0, th)  # the closed forms at a harmless angle where the series is taken
    t2s = ths * ths
    sn, cs = np.sin(ths), np.cos(ths)
    return (np.where(small, 1.0 + t2 / 6.0, ths / sn),
            np.where(small, 1.0 / 12.0 + t2 / 720.0, (1.0 - ths * sn / (2.0 * (1.0 - cs))) / t2s),
            np.where(small, 1.0 / 6.0 - t2 / 120.0, (ths - sn) / (t2s * ths)),
            np.where(small, 1.0 / 24.0 - t2 / 720.0, (t2s + 2.0 * cs - 2.0) / (2.0 * t2s * t2s)),
            np.where(small, 1.0 / 120.0 - t2 / 2520.0, (2.0 * ths - 3.0 * sn + ths * cs) / (2.0 * t2s * t2s * ths)))


def _make_rhs(phys: Physics, batched: bool) -> Callable:
    """The right-hand side on floats (``batched`` False: plain Python arithmetic, the simulator's hot path) or on
    arrays of samples (True: numpy, the same operations in the same order)."""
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
    sqrt, tanh = (np.sqrt, np.tanh) if batched else (math.sqrt, math.tanh)
    log_coeffs = _log_coeffs_batch if batched else _log_coeffs
    eps = COULOMB_RATE_SCALE

    def q_apply(f0, f1, f2, r0, r1, r2, c2, c3, c4, x0, x1, x2):
        """Barfoot's Q(phi, rho) x (SE(3) left-Jacobian block), via cross products."""
        # the cross products written out (a call per product costs more than its arithmetic)
        a0 = f1 * x2 - f2 * x1; a1 = f2 * x0 - f0 * x2; a2 = f0 * x1 - f1 * x0  # phi x
        aa0 = f1 * a2 - f2 * a1; aa1 = f2 * a0 - f0 * a2; aa2 = f0 * a1 - f1 * a0  # phi phi x
        b0 = r1 * x2 - r2 * x1; b1 = r2 * x0 - r0 * x2; b2 = r0 * x1 - r1 * x0  # rho x
        ra0 = r1 * a2 - r2 * a1; ra1 = r2 * a0 - r0 * a2; ra2 = r0 * a1 - r1 * a0  # rho phi x
        raa0 = r1 * aa2 - r2 * aa1; raa1 = r2 * aa0 - r0 * aa2; raa2 = r0 * aa1 - r1 * aa0  # rho phi phi x
        fb0 = f1 * b2 - f2 * b1; fb1 = f2 * b0 - f0 * b2; fb2 = f0 * b1 - f1 * b0  # phi rho x
        ffb0 = f1 * fb2 - f2 * fb1; ffb1 = f2 * fb0 - f0 * fb2; ffb2 = f0 * fb1 - f1 * fb0  # phi phi rho x
        fra0 = f1 * ra2 - f2 * ra1; fra1 = f2 * ra0 - f0 * ra2; fra2 = f0 * ra1 - f1 * ra0  # phi rho phi x
        fraa0 = f1 * raa2 - f2 * raa1; fraa1 = f2 * raa0 - f0 * raa2; fraa2 = f0 * raa1 - f1 * raa0  # phi rho phi phi x
        ffra0 = f1 * fra2 - f2 * fra1; ffra1 = f2 * fra0 - f0 * fra2; ffra2 = f0 * fra1 - f1 * fra0  # phi phi rho phi x
        return (0.5 * b0 + c2 * (fb0 + ra0 + fra0) + c3 * (ffb0 + raa0 - 3.0 * fra0) + c4 * (fraa0 + ffra0),
                0.5 * b1 + c2 * (fb1 + ra1 + fra1) + c3 * (ffb1 + raa1 - 3.0 * fra1) + c4 * (fraa1 + ffra1),
                0.5 * b2 + c2 * (fb2 + ra2 + fra2) + c3 * (ffb2 + raa2 - 3.0 * fra2) + c4 * (fraa2 + ffra2))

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
        f, D, c2, c3, c4 = log_coeffs(0.5 * (R00 + R11 + R22 - 1.0))
        w0, w1, w2 = 0.5 * (R21 - R12), 0.5 * (R02 - R20), 0.5 * (R10 - R01)
        f0, f1, f2 = f * w0, f * w1, f * w2
        # rho = J_l^-1(phi) p = p - 1/2 phi x p + D phi x (phi x p)
        h0 = f1 * p2 - f2 * p1; h1 = f2 * p0 - f0 * p2; h2 = f0 * p1 - f1 * p0
        k0 = f1 * h2 - f2 * h1; k1 = f2 * h0 - f0 * h2; k2 = f0 * h1 - f1 * h0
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
            c0_ = wy * tz - wz * ty; c1_ = wz * tx - wx * tz; c2_ = wx * ty - wy * tx
            vb0 += c0_; vb1 += c1_; vb2 += c2_
            wt0 = a00 * wx + a10 * wy + a20 * wz; wt1 = a01 * wx + a11 * wy + a21 * wz; wt2 = a02 * wx + a12 * wy + a22 * wz
            vt0 = a00 * vb0 + a10 * vb1 + a20 * vb2; vt1 = a01 * vb0 + a11 * vb1 + a21 * vb2; vt2 = a02 * vb0 + a12 * vb1 + a22 * vb2
            o0 = oy * p2 - oz * p1; o1 = oz * p0 - ox * p2; o2 = ox * p1 - oy * p0
            o0 += ux; o1 += uy; o2 += uz
            V0 = wt0 - (R00 * ox + R10 * oy + R20 * oz)
            V1 = wt1 - (R01 * ox + R11 * oy + R21 * oz)
            V2 = wt2 - (R02 * ox + R12 * oy + R22 * oz)
            V3 = vt0 - (R00 * o0 + R10 * o1 + R20 * o2)
            V4 = vt1 - (R01 * o0 + R11 * o1 + R21 * o2)
            V5 = vt2 - (R02 * o0 + R12 * o1 + R22 * o2)
            # e_dot = J_r^-1(xi) V: A = J_r^-1(phi) = I + 1/2 [phi] + D [phi]^2
            h0 = f1 * V2 - f2 * V1; h1 = f2 * V0 - f0 * V2; h2 = f0 * V1 - f1 * V0
            k0 = f1 * h2 - f2 * h1; k1 = f2 * h0 - f0 * h2; k2 = f0 * h1 - f1 * h0
            d0, d1, d2 = V0 + 0.5 * h0 + D * k0, V1 + 0.5 * h1 + D * k1, V2 + 0.5 * h2 + D * k2
            # e_dot_v = A (V_v - Q^T e_dot_w), Q^T = Q(-phi, -rho)
            s0, s1, s2 = q_apply(-f0, -f1, -f2, -q0, -q1, -q2, c2, c3, c4, d0, d1, d2)
            y0, y1, y2 = V3 - s0, V4 - s1, V5 - s2
            h0 = f1 * y2 - f2 * y1; h1 = f2 * y0 - f0 * y2; h2 = f0 * y1 - f1 * y0
            k0 = f1 * h2 - f2 * h1; k1 = f2 * h0 - f0 * h2; k2 = f0 * h1 - f1 * h0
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
        h0 = f1 * g[5] - f2 * g[4]; h1 = f2 * g[3] - f0 * g[5]; h2 = f0 * g[4] - f1 * g[3]
        k0 = f1 * h2 - f2 * h1; k1 = f2 * h0 - f0 * h2; k2 = f0 * h1 - f1 * h0
        n0, n1, n2 = g[3] - 0.5 * h0 + D * k0, g[4] - 0.5 * h1 + D * k1, g[5] - 0.5 * h2 + D * k2
        s0, s1, s2 = q_apply(f0, f1, f2, q0, q1, q2, c2, c3, c4, n0, n1, n2)
        y0, y1, y2 = g[0] - s0, g[1] - s1, g[2] - s2
        h0 = f1 * y2 - f2 * y1; h1 = f2 * y0 - f0 * y2; h2 = f0 * y1 - f1 * y0
        k0 = f1 * h2 - f2 * h1; k1 = f2 * h0 - f0 * h2; k2 = f0 * h1 - f1 * h0
        Tw0, Tw1, Tw2 = -(y0 - 0.5 * h0 + D * k0), -(y1 - 0.5 * h1 + D * k1), -(y2 - 0.5 * h2 + D * k2)
        # to the COM: f_k = R_k_tip f_tip, tau_k = R_k_tip tau_tip + t x f_k
        fk0 = -(a00 * n0 + a01 * n1 + a02 * n2); fk1 = -(a10 * n0 + a11 * n1 + a12 * n2); fk2 = -(a20 * n0 + a21 * n1 + a22 * n2)
        c0_ = ty * fk2 - tz * fk1; c1_ = tz * fk0 - tx * fk2; c2_ = tx * fk1 - ty * fk0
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
        c0_ = wy * Jw2 - wz * Jw1; c1_ = wz * Jw0 - wx * Jw2; c2_ = wx * Jw1 - wy * Jw0
        u0, u1, u2 = tk0 - c0_, tk1 - c1_, tk2 - c2_
        out = (
            0.5 * (qw * wx + qy * wz - qz * wy),
            0.5 * (qw * wy + qz * wx - qx * wz),
            0.5 * (qw * wz + qx * wy - qy * wx),
            -0.5 * (qx * wx + qy * wy + qz * wz),
            vx, vy, vz,
            Fx * inv_m + gx, Fy * inv_m + gy, Fz * inv_m + gz,
            i00 * u0 + i01 * u1 + i02 * u2, i10 * u0 + i11 * u1 + i12 * u2, i20 * u0 + i21 * u1 + i22 * u2,
        )
        return np.stack(out) if batched else out

    return rhs


class NearPiError(ArithmeticError):
    """The spring deflection reached 180 degrees (SO(3) log undefined)."""


def base_stage_tuples(phys: Physics, base: BaseState) -> list:
    """Per-time tuples (R_root_w (9), p_w_root (3), root body twist [omega (3), v (3)])."""
    return [tuple(r) for r in base_stage_array(phys, base).tolist()]


def base_stage_array(phys: Physics, base: BaseState) -> np.ndarray:
    """(N, 18): the entries of :func:`base_stage_tuples` as one array."""
    T_w_root = base.T_w_b @ phys.T_b_root
    R_rw = np.swapaxes(T_w_root[:, :3, :3], 1, 2)
    R_root_b = phys.T_b_root[:3, :3].T
    w_root = base.omega_b @ R_root_b.T
    R_w_b = base.T_w_b[:, :3, :3]
    w_w = np.einsum("nij,nj->ni", R_w_b, base.omega_b)
    v_w_root = base.v_w + np.cross(w_w, T_w_root[:, :3, 3] - base.T_w_b[:, :3, 3])
    v_root = np.einsum("nij,nj->ni", R_rw, v_w_root)
    return np.concatenate([R_rw.reshape(-1, 9), T_w_root[:, :3, 3], w_root, v_root], axis=1)


def equilibrium_state(phys: Physics, base_state: BaseState, i: int = 0) -> np.ndarray:
    """Integrator state (13,) at static equilibrium on the base pose ``i``, moving rigidly with the base."""
    T_w_b = base_state.T_w_b[i]
    T_w_k = equilibrium_pose(phys, T_w_b)
    w_w = T_w_b[:3, :3] @ base_state.omega_b[i]
    v = base_state.v_w[i] + np.cross(w_w, T_w_k[:3, 3] - T_w_b[:3, 3])
    omega_k = T_w_k[:3, :3].T @ w_w
    return np.concatenate([R_to_quat_xyzw(T_w_k[:3, :3]), T_w_k[:3, 3], v, omega_k])


def state_from_pose(T_w_k: np.ndarray, v_w_k=(0.0, 0.0, 0.0), omega_k=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Integrator state (13,) from a COM pose and velocities."""
    return np.concatenate([R_to_quat_xyzw(T_w_k[:3, :3]), T_w_k[:3, 3], np.asarray(v_w_k, float), np.asarray(omega_k, float)])
