"""SO(3) and SE(3) in torch, batched over leading dimensions, differentiable.

Mirror of :mod:`springgraph.lie` (same names, same conventions: tangent
``[omega, v]``, ``se3_exp == gtsam.Pose3.Expmap``). Works in float32 and
float64; small-angle branches use Taylor series so autograd stays finite at
zero rotation.
"""

from __future__ import annotations

from functools import lru_cache

import torch

Tensor = torch.Tensor


@lru_cache(maxsize=8)
def _hat_generators(dtype: torch.dtype, device: torch.device) -> tuple[Tensor, Tensor]:
    """Constant 0/+-1 matrices ``G`` (3, 9) with ``hat(w).flatten() = w @ G`` and ``Gv`` (9, 3) with
    ``vee(W) = W.flatten() @ Gv`` (one nonzero per output: the products are exact)."""
    G = torch.zeros(3, 3, 3, dtype=dtype, device=device)
    for k, (i, j) in enumerate(((2, 1), (0, 2), (1, 0))):  # w_k sits at (i, j), -w_k at (j, i)
        G[k, i, j], G[k, j, i] = 1.0, -1.0
    Gv = torch.zeros(3, 3, 3, dtype=dtype, device=device)
    for k, (i, j) in enumerate(((2, 1), (0, 2), (1, 0))):
        Gv[i, j, k] = 1.0
    return G.reshape(3, 9), Gv.reshape(9, 3)


def hat(w: Tensor) -> Tensor:
    """Skew-symmetric matrix of (..., 3) -> (..., 3, 3).

    One matmul with a constant 0/+-1 generator (exact, the same values as stacking the entries), not a
    dozen select / neg / stack ops: reverse-mode Jacobians of these small tensors are bound by the op count.
    """
    G, _ = _hat_generators(w.dtype, w.device)
    return (w @ G).unflatten(-1, (3, 3))


def hat_sq(w: Tensor) -> Tensor:
    """``hat(w) @ hat(w) = w w^T - |w|^2 I`` (..., 3, 3) from (..., 3), elementwise: no batched matmul (whose
    backward dominates reverse-mode Jacobians of these small tensors); equal to the product to rounding."""
    t2 = (w * w).sum(-1)
    eye = torch.eye(3, dtype=w.dtype, device=w.device)
    return w[..., :, None] * w[..., None, :] - t2[..., None, None] * eye


def vee(W: Tensor) -> Tensor:
    """Inverse of :func:`hat`: ``[W21, W02, W10]`` (one exact matmul with a constant selector)."""
    _, Gv = _hat_generators(W.dtype, W.device)
    return W.flatten(-2) @ Gv


def _coeffs(phi: Tensor):
    """A=sin t/t, B=(1-cos t)/t^2, C=(t-sin t)/t^3, safe (and differentiable) at t=0."""
    t2 = (phi * phi).sum(-1)
    small = t2 < 1e-8
    t2s = torch.where(small, torch.ones_like(t2), t2)
    t = torch.sqrt(t2s)
    A = torch.where(small, 1 - t2 / 6 + t2 * t2 / 120, torch.sin(t) / t)
    B = torch.where(small, 0.5 - t2 / 24 + t2 * t2 / 720, (1 - torch.cos(t)) / t2s)
    C = torch.where(small, 1.0 / 6 - t2 / 120 + t2 * t2 / 5040, (t - torch.sin(t)) / (t2s * t))
    return A, B, C


def so3_exp(phi: Tensor) -> Tensor:
    """Rotation vector (..., 3) -> rotation matrix (..., 3, 3)."""
    A, B, _ = _coeffs(phi)
    W = hat(phi)
    eye = torch.eye(3, dtype=phi.dtype, device=phi.device)
    return eye + A[..., None, None] * W + B[..., None, None] * hat_sq(phi)


def so3_log(R: Tensor) -> Tensor:
    """Rotation matrix (..., 3, 3) -> rotation vector (..., 3).

    Uses ``theta / (2 sin theta) * vee(R - R^T)`` with ``theta = atan2(sin, cos)``;
    accurate (~1e-12) for angles up to about pi - 1e-3 (the spring deflections
    and spline increments this is used on are far below).
    Near pi use :func:`springgraph.lie.so3_log` (numpy) instead.
    """
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    cos_t = (tr - 1) / 2
    w = vee(R - R.transpose(-1, -2)) / 2  # sin(theta) * axis
    s2 = (w * w).sum(-1)
    small = s2 < 1e-10
    # atan2(sin, cos) is well conditioned (acos loses ~1e-8 near 0 and pi); safe sqrt keeps grads finite
    sin_safe = torch.sqrt(torch.where(small, torch.ones_like(s2), s2))
    theta = torch.atan2(sin_safe, cos_t)
    # small angle: theta/sin(theta) ~ 1 + s^2/6 with s = |w| ~ sin(theta)
    factor = torch.where(small, 1 + s2 / 6, theta / sin_safe)
    return factor[..., None] * w


def so3_exp_and_right_jacobian(phi: Tensor) -> tuple[Tensor, Tensor]:
    """``(so3_exp(phi), so3_right_jacobian(phi))`` (..., 3, 3) each, sharing the coefficients (the same values)."""
    A, B, C = _coeffs(phi)
    W, W2 = hat(phi), hat_sq(phi)
    eye = torch.eye(3, dtype=phi.dtype, device=phi.device)
    return (eye + A[..., None, None] * W + B[..., None, None] * W2,
            eye - B[..., None, None] * W + C[..., None, None] * W2)


def so3_right_jacobian(phi: Tensor) -> Tensor:
    """``J_r(phi) = I - B [phi]x + C [phi]x^2``."""
    _, B, C = _coeffs(phi)
    W = hat(phi)
    eye = torch.eye(3, dtype=phi.dtype, device=phi.device)
    return eye - B[..., None, None] * W + C[..., None, None] * hat_sq(phi)


def so3_left_jacobian(phi: Tensor) -> Tensor:
    """``J_l(phi) = J_r(-phi)``."""
    return so3_right_jacobian(-phi)


def so3_right_jacobian_inv(phi: Tensor) -> Tensor:
    """``J_r^-1 = I + [phi]x/2 + (1/t^2 - (1+cos t)/(2 t sin t)) [phi]x^2``."""
    t2 = (phi * phi).sum(-1)
    small = t2 < 1e-8
    t2s = torch.where(small, torch.ones_like(t2), t2)
    t = torch.sqrt(t2s)
    D = torch.where(small, 1.0 / 12 + t2 / 720, 1 / t2s - (1 + torch.cos(t)) / (2 * t * torch.sin(t)))
    W = hat(phi)
    eye = torch.eye(3, dtype=phi.dtype, device=phi.device)
    return eye + 0.5 * W + D[..., None, None] * hat_sq(phi)


def so3_left_jacobian_inv(phi: Tensor) -> Tensor:
    """``J_l^-1(phi) = J_r^-1(-phi)``."""
    return so3_right_jacobian_inv(-phi)


def make_T(R: Tensor, p: Tensor) -> Tensor:
    """Homogeneous (..., 4, 4) from R (..., 3, 3) and p (..., 3)."""
    shape = torch.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    top = torch.cat([R.expand(shape + (3, 3)), p.expand(shape + (3,))[..., None]], -1)
    bottom = torch.zeros(shape + (1, 4), dtype=R.dtype, device=R.device)
    bottom[..., 0, 3] = 1
    return torch.cat([top, bottom], -2)


def inv_T(T: Tensor) -> Tensor:
    """Inverse of (..., 4, 4) transforms."""
    Rt = T[..., :3, :3].transpose(-1, -2)
    return make_T(Rt, -(Rt @ T[..., :3, 3:4])[..., 0])


def se3_Q(omega: Tensor, v: Tensor) -> Tensor:
    """Barfoot's Q block of the SE(3) left Jacobian (Eq. 7.86).

    ``Q = V/2 + c2 (WV + VW + WVW) + c3 (WWV + VWW - 3 WVW) + c4 (WVWW + WWVW)`` with ``W = [omega]x``,
    ``V = [v]x``, written with the skew identities ``WV = v omega^T - (omega.v) I``, ``WVW = -(omega.v) W``,
    ``WWV = (omega x v) omega^T - (omega.v) W`` (``VWW = -(WWV)^T``, ``WVWW = WWVW = -(omega.v) WW``)::

        Q = V/2 + c2 (v w^T + w v^T - 2 (w.v) I - (w.v) W) + c3 ((w x v) w^T - w (w x v)^T + (w.v) W)
            - 2 c4 (w.v) WW

    elementwise (outer products), no batched matmul; equal to the product form to rounding.
    """
    t2 = (omega * omega).sum(-1)
    small = t2 < 1e-6
    t2s = torch.where(small, torch.ones_like(t2), t2)
    t = torch.sqrt(t2s)
    s, c = torch.sin(t), torch.cos(t)
    c2 = torch.where(small, 1.0 / 6 - t2 / 120, (t - s) / (t2s * t))
    c3 = torch.where(small, 1.0 / 24 - t2 / 720, (t2s + 2 * c - 2) / (2 * t2s * t2s))
    c4 = torch.where(small, 1.0 / 120 - t2 / 2520, (2 * t - 3 * s + t * c) / (2 * t2s * t2s * t))
    Wp, V = hat(omega), hat(v)
    wv = (omega * v).sum(-1)[..., None, None]
    wxv = torch.linalg.cross(omega, v, dim=-1)
    c2, c3, c4 = c2[..., None, None], c3[..., None, None], c4[..., None, None]
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device)
    vw = v[..., :, None] * omega[..., None, :]
    xw = wxv[..., :, None] * omega[..., None, :]
    return (
        0.5 * V
        + c2 * (vw + vw.transpose(-1, -2) - wv * (2 * eye + Wp))
        + c3 * (xw - xw.transpose(-1, -2) + wv * Wp)
        - 2 * c4 * wv * hat_sq(omega)
    )


def se3_exp(xi: Tensor) -> Tensor:
    """Twist ``[omega, v]`` (..., 6) -> (..., 4, 4); equals ``Pose3.Expmap``."""
    omega, v = xi[..., :3], xi[..., 3:]
    R = so3_exp(omega)
    p = (so3_left_jacobian(omega) @ v[..., None])[..., 0]
    return make_T(R, p)


def se3_hat(xi: Tensor) -> Tensor:
    """Twist ``[omega, v]`` (..., 6) -> its (..., 4, 4) matrix ``[[omega]x, v; 0, 0]`` (the Lie algebra element)."""
    omega, v = xi.split(3, -1)
    top = torch.cat([hat(omega), v[..., None]], -1)
    return torch.cat([top, torch.zeros(xi.shape[:-1] + (1, 4), dtype=xi.dtype, device=xi.device)], -2)


def se3_exp_first_order(T: Tensor, xi: Tensor) -> Tensor:
    """``T (I + xi^)``: equals ``T Exp(xi)`` to first order in ``xi``, so its value and first derivatives
    at ``xi = 0`` are exactly those of the retraction (value ``T`` bitwise). For Jacobians at zero
    tangent: it costs a few ops where :func:`se3_exp` costs dozens, which matters when the graph is
    differentiated through in reverse mode once per residual row."""
    return T + T @ se3_hat(xi)


def so3_exp_first_order(R: Tensor, phi: Tensor) -> Tensor:
    """``R (I + [phi]x)``, the SO(3) twin of :func:`se3_exp_first_order`."""
    return R + R @ hat(phi)


def se3_log(T: Tensor) -> Tensor:
    """(..., 4, 4) -> twist ``[omega, v]`` (..., 6); equals ``Pose3.Logmap``."""
    omega = so3_log(T[..., :3, :3])
    v = (so3_left_jacobian_inv(omega) @ T[..., :3, 3:4])[..., 0]
    return torch.cat([omega, v], -1)


def se3_adjoint(T: Tensor) -> Tensor:
    """Adjoint (..., 6, 6), ``[omega, v]`` order: ``[[R, 0], [[p]x R, R]]``."""
    R, p = T[..., :3, :3], T[..., :3, 3]
    Z = torch.zeros_like(R)
    top = torch.cat([R, Z], -1)
    bot = torch.cat([hat(p) @ R, R], -1)
    return torch.cat([top, bot], -2)


def se3_left_jacobian(xi: Tensor) -> Tensor:
    """SE(3) left Jacobian ``[[J_l, 0], [Q, J_l]]``."""
    omega, v = xi[..., :3], xi[..., 3:]
    Jl = so3_left_jacobian(omega)
    Z = torch.zeros_like(Jl)
    return torch.cat([torch.cat([Jl, Z], -1), torch.cat([se3_Q(omega, v), Jl], -1)], -2)


def se3_right_jacobian(xi: Tensor) -> Tensor:
    """SE(3) right Jacobian ``J_l(-xi)``."""
    return se3_left_jacobian(-xi)


def se3_left_jacobian_inv(xi: Tensor) -> Tensor:
    """Inverse SE(3) left Jacobian."""
    omega, v = xi[..., :3], xi[..., 3:]
    Jli = so3_left_jacobian_inv(omega)
    Q = se3_Q(omega, v)
    Z = torch.zeros_like(Jli)
    return torch.cat([torch.cat([Jli, Z], -1), torch.cat([-Jli @ Q @ Jli, Jli], -1)], -2)


def se3_right_jacobian_inv(xi: Tensor) -> Tensor:
    """Inverse SE(3) right Jacobian."""
    return se3_left_jacobian_inv(-xi)


def rotation_6d(R: Tensor) -> Tensor:
    """Continuous 6-D rotation representation (first two columns, Zhou et al. 2019)."""
    return torch.cat([R[..., :, 0], R[..., :, 1]], -1)


