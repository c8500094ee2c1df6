"""SO(3) and SE(3) in numpy, batched over leading dimensions.

Conventions: SE(3) tangent vectors are ``xi = [omega, v]`` (GTSAM ``Pose3``
order); ``se3_exp(xi)`` equals ``gtsam.Pose3.Expmap(xi)``, so
``T @ se3_exp(xi)`` is ``Pose3.retract(xi)``. Right Jacobians satisfy
``Exp(phi + dphi) ~= Exp(phi) Exp(J_r(phi) dphi)`` and left Jacobians
``Exp(phi + dphi) ~= Exp(J_l(phi) dphi) Exp(phi)`` (Barfoot, State
Estimation for Robotics, Sec. 7.1.5 / 7.2.5, with the block order swapped to
``[omega, v]``).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

_SMALL = 1e-8


def hat(w: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix ``[w]x`` of (..., 3) vectors -> (..., 3, 3)."""
    w = np.asarray(w, dtype=float)
    W = np.zeros(w.shape[:-1] + (3, 3))
    W[..., 0, 1] = -w[..., 2]
    W[..., 0, 2] = w[..., 1]
    W[..., 1, 0] = w[..., 2]
    W[..., 1, 2] = -w[..., 0]
    W[..., 2, 0] = -w[..., 1]
    W[..., 2, 1] = w[..., 0]
    return W


def vee(W: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hat`: (..., 3, 3) -> (..., 3)."""
    W = np.asarray(W, dtype=float)
    return np.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], axis=-1)


def _theta_coeffs(theta: np.ndarray):
    """Return A=sin/t, B=(1-cos)/t^2, C=(t-sin)/t^3 with Taylor series near 0."""
    t2 = theta * theta
    small = theta < 1e-4
    ts = np.where(small, 1.0, theta)
    A = np.where(small, 1 - t2 / 6 + t2 * t2 / 120, np.sin(ts) / ts)
    B = np.where(small, 0.5 - t2 / 24 + t2 * t2 / 720, (1 - np.cos(ts)) / ts**2)
    C = np.where(small, 1.0 / 6 - t2 / 120 + t2 * t2 / 5040, (ts - np.sin(ts)) / ts**3)
    return A, B, C


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector (..., 3) [rad] -> rotation matrix (..., 3, 3)."""
    phi = np.asarray(phi, dtype=float)
    theta = np.linalg.norm(phi, axis=-1)
    A, B, _ = _theta_coeffs(theta)
    W = hat(phi)
    I = np.broadcast_to(np.eye(3), W.shape)
    return I + A[..., None, None] * W + B[..., None, None] * (W @ W)


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation matrix (..., 3, 3) -> rotation vector (..., 3), angle in [0, pi].

    Stable near identity and near pi (uses the symmetric part there).
    """
    R = np.asarray(R, dtype=float)
    tr = np.trace(R, axis1=-2, axis2=-1)
    cos_t = np.clip((tr - 1.0) / 2.0, -1.0, 1.0)
    w = vee(R - np.swapaxes(R, -1, -2)) / 2.0  # sin(theta) * axis
    # atan2 of (sin, cos) is well conditioned everywhere (arccos alone loses ~1e-8 near 0 and pi)
    theta = np.arctan2(np.linalg.norm(w, axis=-1), cos_t)
    sin_t = np.sin(theta)
    out = np.empty(R.shape[:-2] + (3,))
    near_zero = theta < 1e-4
    near_pi = theta > np.pi - 1e-3
    regular = ~(near_zero | near_pi)
    if np.any(regular):
        out[regular] = (theta[regular] / sin_t[regular])[..., None] * w[regular]
    if np.any(near_zero):
        t2 = theta[near_zero] ** 2
        out[near_zero] = (1 + t2 / 6 + 7 * t2 * t2 / 360)[..., None] * w[near_zero]
    if np.any(near_pi):
        Rp = R[near_pi]
        th = theta[near_pi]
        # R + R^T = 2 cos I + 2 (1 - cos) a a^T  ->  a a^T = (S - 2 cos I) / (2 (1 - cos))
        S = (Rp + np.swapaxes(Rp, -1, -2)) / 2.0
        ct = np.cos(th)
        aaT = (S - ct[..., None, None] * np.eye(3)) / (1 - ct)[..., None, None]
        diag = np.diagonal(aaT, axis1=-2, axis2=-1)
        k = np.argmax(diag, axis=-1)
        idx = np.arange(len(k))
        a = aaT[idx, k, :] / np.sqrt(np.maximum(diag[idx, k], 1e-300))[..., None]
        # fix the sign with the antisymmetric part (sin(theta) * a)
        sgn = np.sign(np.einsum("...i,...i->...", a, w[near_pi]))
        sgn = np.where(sgn == 0, 1.0, sgn)
        out[near_pi] = (sgn * th)[..., None] * a
    return out


def so3_right_jacobian(phi: np.ndarray) -> np.ndarray:
    """``J_r(phi) = I - B [phi]x + C [phi]x^2`` (..., 3) -> (..., 3, 3)."""
    phi = np.asarray(phi, dtype=float)
    theta = np.linalg.norm(phi, axis=-1)
    _, B, C = _theta_coeffs(theta)
    W = hat(phi)
    return np.eye(3) - B[..., None, None] * W + C[..., None, None] * (W @ W)


def so3_left_jacobian(phi: np.ndarray) -> np.ndarray:
    """``J_l(phi) = J_r(-phi) = I + B [phi]x + C [phi]x^2``."""
    return so3_right_jacobian(-np.asarray(phi, dtype=float))


def so3_right_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """``J_r(phi)^-1 = I + [phi]x / 2 + (1/t^2 - (1+cos)/(2 t sin)) [phi]x^2``."""
    phi = np.asarray(phi, dtype=float)
    theta = np.linalg.norm(phi, axis=-1)
    small = theta < 1e-4
    ts = np.where(small, 1.0, theta)
    D = np.where(small, 1.0 / 12 + theta**2 / 720, 1 / ts**2 - (1 + np.cos(ts)) / (2 * ts * np.sin(ts)))
    W = hat(phi)
    return np.eye(3) + 0.5 * W + D[..., None, None] * (W @ W)


def so3_left_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """``J_l(phi)^-1 = J_r(-phi)^-1``."""
    return so3_right_jacobian_inv(-np.asarray(phi, dtype=float))


def make_T(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Homogeneous (..., 4, 4) from rotation (..., 3, 3) and translation (..., 3)."""
    R = np.asarray(R, dtype=float)
    p = np.asarray(p, dtype=float)
    shape = np.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T


def inv_T(T: np.ndarray) -> np.ndarray:
    """Inverse of homogeneous transforms (..., 4, 4)."""
    T = np.asarray(T, dtype=float)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_T(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def _se3_Q(omega: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Barfoot's Q(rho, phi) block of the SE(3) left Jacobian (Eq. 7.86)."""
    theta = np.linalg.norm(omega, axis=-1)
    small = theta < 1e-3
    ts = np.where(small, 1.0, theta)
    Wp = hat(omega)
    V = hat(v)
    c1 = 0.5
    c2 = np.where(small, 1.0 / 6 - theta**2 / 120, (ts - np.sin(ts)) / ts**3)
    c3 = np.where(small, 1.0 / 24 - theta**2 / 720, (ts**2 + 2 * np.cos(ts) - 2) / (2 * ts**4))
    c4 = np.where(
        small,
        1.0 / 120 - theta**2 / 2520,
        (2 * ts - 3 * np.sin(ts) + ts * np.cos(ts)) / (2 * ts**5),
    )
    c2, c3, c4 = c2[..., None, None], c3[..., None, None], c4[..., None, None]
    # each matrix product once (8 instead of 16; the same to rounding, ~1e-16)
    WV, VW, WW = Wp @ V, V @ Wp, Wp @ Wp
    WVW, WWV = WV @ Wp, WW @ V
    return (
        c1 * V
        + c2 * (WV + VW + WVW)
        + c3 * (WWV + VW @ Wp - 3 * WVW)
        + c4 * (WVW @ Wp + WWV @ Wp)
    )


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """Twist ``[omega, v]`` (..., 6) -> transform (..., 4, 4); equals ``Pose3.Expmap``."""
    xi = np.asarray(xi, dtype=float)
    omega, v = xi[..., :3], xi[..., 3:]
    R = so3_exp(omega)
    p = np.einsum("...ij,...j->...i", so3_left_jacobian(omega), v)
    return make_T(R, p)


def se3_log(T: np.ndarray) -> np.ndarray:
    """Transform (..., 4, 4) -> twist ``[omega, v]`` (..., 6); equals ``Pose3.Logmap``."""
    T = np.asarray(T, dtype=float)
    omega = so3_log(T[..., :3, :3])
    v = np.einsum("...ij,...j->...i", so3_left_jacobian_inv(omega), T[..., :3, 3])
    return np.concatenate([omega, v], axis=-1)


def se3_adjoint(T: np.ndarray) -> np.ndarray:
    """Adjoint (..., 6, 6) in ``[omega, v]`` order: ``Ad_T = [[R, 0], [[p]x R, R]]``.

    ``T Exp(xi) T^-1 = Exp(Ad_T xi)`` (equals ``Pose3.AdjointMap``).
    """
    T = np.asarray(T, dtype=float)
    R, p = T[..., :3, :3], T[..., :3, 3]
    Ad = np.zeros(T.shape[:-2] + (6, 6))
    Ad[..., :3, :3] = R
    Ad[..., 3:, 3:] = R
    Ad[..., 3:, :3] = hat(p) @ R
    return Ad


def se3_ad(xi: np.ndarray) -> np.ndarray:
    """Small adjoint ``ad_xi`` (..., 6, 6) in ``[omega, v]`` order."""
    xi = np.asarray(xi, dtype=float)
    ad = np.zeros(xi.shape[:-1] + (6, 6))
    Wo = hat(xi[..., :3])
    ad[..., :3, :3] = Wo
    ad[..., 3:, 3:] = Wo
    ad[..., 3:, :3] = hat(xi[..., 3:])
    return ad


def se3_left_jacobian(xi: np.ndarray) -> np.ndarray:
    """SE(3) left Jacobian (..., 6, 6), ``[omega, v]`` order: ``[[J_l, 0], [Q, J_l]]``."""
    xi = np.asarray(xi, dtype=float)
    omega, v = xi[..., :3], xi[..., 3:]
    Jl = so3_left_jacobian(omega)
    J = np.zeros(xi.shape[:-1] + (6, 6))
    J[..., :3, :3] = Jl
    J[..., 3:, 3:] = Jl
    J[..., 3:, :3] = _se3_Q(omega, v)
    return J


def se3_right_jacobian(xi: np.ndarray) -> np.ndarray:
    """SE(3) right Jacobian, ``J_r(xi) = J_l(-xi)``; ``Exp(xi + d) ~= Exp(xi) Exp(J_r d)``."""
    return se3_left_jacobian(-np.asarray(xi, dtype=float))


def se3_left_jacobian_inv(xi: np.ndarray) -> np.ndarray:
    """Inverse SE(3) left Jacobian: ``[[Jl^-1, 0], [-Jl^-1 Q Jl^-1, Jl^-1]]``."""
    xi = np.asarray(xi, dtype=float)
    omega, v = xi[..., :3], xi[..., 3:]
    Jli = so3_left_jacobian_inv(omega)
    Q = _se3_Q(omega, v)
    J = np.zeros(xi.shape[:-1] + (6, 6))
    J[..., :3, :3] = Jli
    J[..., 3:, 3:] = Jli
    J[..., 3:, :3] = -Jli @ Q @ Jli
    return J


def se3_right_jacobian_inv(xi: np.ndarray) -> np.ndarray:
    """Inverse SE(3) right Jacobian, ``J_l(-xi)^-1``."""
    return se3_left_jacobian_inv(-np.asarray(xi, dtype=float))


def quat_xyzw_to_R(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (..., 4) in ``[qx, qy, qz, qw]`` order -> rotation (..., 3, 3).

    The quaternion is normalised first.
    """
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def R_to_quat_xyzw(R: np.ndarray) -> np.ndarray:
    """Rotation (..., 3, 3) -> unit quaternion ``[qx, qy, qz, qw]`` with ``qw >= 0``."""
    R = np.asarray(R, dtype=float)
    flat = R.reshape(-1, 3, 3)
    q = Rotation.from_matrix(flat).as_quat()  # scipy: xyzw
    q = np.where(q[:, 3:4] < 0, -q, q)
    return q.reshape(R.shape[:-2] + (4,))


def project_to_so3(R: np.ndarray) -> np.ndarray:
    """Closest rotation (Frobenius) to each (..., 3, 3) matrix, via SVD."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=float))
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    return U @ Vt
