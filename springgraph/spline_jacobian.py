"""Analytic first derivatives of the split SO(3) x R^3 cumulative spline w.r.t. its k local controls.

For the physics factor's Jacobians without differentiating the spline by autograd (reverse mode over
the spline's dozens of torch ops, once per residual row, cost about a third of a linearisation). Same
spline and conventions as :func:`springgraph.spline_torch.split_spline_eval`; controls perturbed on
the right as GTSAM's ``Pose3.retract`` does::

    R_i -> R_i Exp(w_i),   p_i -> p_i + R_i v_i                       (w_i [rad], v_i [m], body frame)

First-order perturbations, by the spline's recursion (``d_j = Log(R_{j-1}^T R_j)``, ``A_j = Exp(lambda_j d_j)``,
``j = 1..k-1``)::

    delta d_j   = J_r^-1(d_j) w_j - J_l^-1(d_j) w_{j-1}
    a_j         = lambda_j J_r(lambda_j d_j) delta d_j                  (right tangent of A_j)
    rho_j       = A_j^T rho_{j-1} + a_j,            rho_0 = w_0          (right tangent of R(t))
    delta om_j  = [A_j^T om_{j-1}]x a_j + A_j^T delta om_{j-1} + lambda'_j delta d_j,   delta om_0 = 0
    delta p     = sum_i b_i R_i v_i,   delta v = sum_i b'_i R_i v_i,   b_i = lambda_i - lambda_{i+1}

(``lambda_0 = 1``, ``lambda_k = 0``; ``om`` the body angular velocity). Checked against autograd in
``tests/test_spline.py``.
"""

from __future__ import annotations

import torch

from springgraph import lie_torch as L

Tensor = torch.Tensor

__all__ = ["rotation_spline_jacobians", "position_weights"]


def rotation_spline_jacobians(R_ctrl: Tensor, lam: Tensor, dlam: Tensor) -> tuple[Tensor, Tensor]:
    """Jacobians of ``R(t)`` (right tangent) and of the body rate ``omega(t)`` w.r.t. the control rotations'
    right tangents ``[w_0, .., w_{k-1}]``: two (N, 3, 3k) tensors [rad/rad; rad/s per rad].

    ``R_ctrl`` (N, k, 3, 3) world control rotations; ``lam``, ``dlam`` (N, k) the cumulative basis and its
    time derivative [1/s] (:func:`springgraph.spline_torch.cumulative_basis`). No autograd graph is built.
    """
    with torch.no_grad():
        N, k = R_ctrl.shape[0], R_ctrl.shape[-3]
        d = L.so3_log(R_ctrl[:, :-1].transpose(-1, -2) @ R_ctrl[:, 1:])  # (N, k-1, 3)
        ld = lam[:, 1:, None] * d
        A = L.so3_exp(ld)  # (N, k-1, 3, 3)
        Jr_ld = L.so3_right_jacobian(ld)
        Jri_d = L.so3_right_jacobian_inv(d)
        Jli_d = L.so3_left_jacobian_inv(d)
        dtype = R_ctrl.dtype
        rho = torch.zeros(N, 3, 3 * k, dtype=dtype)
        rho[:, :, :3] = torch.eye(3, dtype=dtype)
        dom = torch.zeros(N, 3, 3 * k, dtype=dtype)
        om = torch.zeros(N, 3, dtype=dtype)
        for j in range(1, k):
            Jd = torch.zeros(N, 3, 3 * k, dtype=dtype)
            Jd[:, :, 3 * j: 3 * j + 3] = Jri_d[:, j - 1]
            Jd[:, :, 3 * j - 3: 3 * j] = -Jli_d[:, j - 1]
            a = lam[:, j, None, None] * (Jr_ld[:, j - 1] @ Jd)
            At = A[:, j - 1].transpose(-1, -2)
            rho = At @ rho + a
            Atom = (At @ om[..., None])[..., 0]
            dom = L.hat(Atom) @ a + At @ dom + dlam[:, j, None, None] * Jd
            om = Atom + dlam[:, j, None] * d[:, j - 1]
    return rho, dom


def position_weights(lam: Tensor) -> Tensor:
    """Weights ``b_i = lambda_i - lambda_{i+1}`` (N, k) of the controls in ``p(t) = sum_i b_i p_i`` (``lambda_k = 0``;
    ``lam[:, 0] = 1`` for the cumulative basis itself, 0 for its time derivatives, which the same formula takes)."""
    return lam - torch.cat([lam[:, 1:], torch.zeros_like(lam[:, :1])], 1)
