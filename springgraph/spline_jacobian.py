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


def rotation_spline_jacobians(R_ctrl: Tensor, lam: Tensor, dlam: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The rotation spline ``R(t)`` (N, 3, 3), its body rate ``omega(t)`` (N, 3) [rad/s] and their Jacobians
    w.r.t. the control rotations' right tangents ``[w_0, .., w_{k-1}]`` (``R(t)``'s right tangent): two
    (N, 3, 3k) tensors [rad/rad; rad/s per rad].

    ``R_ctrl`` (N, k, 3, 3) world control rotations; ``lam``, ``dlam`` (N, k) the cumulative basis and its
    time derivative [1/s] (:func:`springgraph.spline_torch.cumulative_basis`). ``R(t)`` and ``omega(t)`` are
    computed by the same operations as :func:`springgraph.spline_torch.split_spline_eval` (the same values).
    No autograd graph is built.

    The recursion of the module docstring unrolled with the suffix products ``P_j = A_{j+1} .. A_{k-1}``
    (``P_{k-1} = I``): ``rho = P_0^T w_0 + sum_j P_j^T a_j`` and ``delta om = sum_j P_j^T (E_j a_j + lambda'_j
    delta d_j)`` with ``E_j = [A_j^T om_{j-1}]x``; ``a_j`` and ``delta d_j`` touch only ``w_{j-1}, w_j``, so
    each control's block is two batched products over j. ``J_l^-1(d) = J_r^-1(d)^T``.
    """
    with torch.no_grad():
        N, k = R_ctrl.shape[0], R_ctrl.shape[-3]
        dtype = R_ctrl.dtype
        eye = torch.eye(3, dtype=dtype).expand(N, 3, 3)
        if k == 1:
            return R_ctrl[:, 0], torch.zeros(N, 3, dtype=dtype), eye.clone(), torch.zeros(N, 3, 3, dtype=dtype)
        d = L.so3_log(R_ctrl[:, :-1].transpose(-1, -2) @ R_ctrl[:, 1:])  # (N, k-1, 3), d_1 .. d_{k-1}
        ld = lam[:, 1:, None] * d
        A, Jr = L.so3_exp_and_right_jacobian(ld)  # A_1 .. A_{k-1}
        At = A.transpose(-1, -2)
        lJr = lam[:, 1:, None, None] * Jr
        Jri = L.so3_right_jacobian_inv(d)
        Jli = Jri.transpose(-1, -2)
        M1, M2 = lJr @ Jri, -(lJr @ Jli)  # a_j = M1_j w_j + M2_j w_{j-1}
        # R(t) and the rates om_j after each factor (split_spline_eval's recursion)
        R = R_ctrl[:, 0]
        om = []
        for j in range(1, k):
            R = R @ A[:, j - 1]
            w_inc = dlam[:, j, None] * d[:, j - 1]
            om.append(w_inc if j == 1 else (At[:, j - 1] @ om[-1][..., None])[..., 0] + w_inc)
        # P_j^T for j = 0 .. k-1
        PT = [eye]
        for j in range(k - 1, 0, -1):
            PT.append(PT[-1] @ At[:, j - 1])  # P_{j-1}^T = P_j^T A_j^T
        PT = torch.stack(PT[::-1], 1)  # (N, k, 3, 3): P_0^T .. P_{k-1}^T
        om_before = torch.stack([torch.zeros(N, 3, dtype=dtype)] + om[:-1], 1)  # om_{j-1}, j = 1 .. k-1
        E = L.hat((At @ om_before[..., None])[..., 0])  # (N, k-1, 3, 3): [A_j^T om_{j-1}]x
        dl = dlam[:, 1:, None, None]
        PTj = PT[:, 1:]
        zero = torch.zeros(N, 1, 3, 3, dtype=dtype)
        rho_blocks = torch.cat([PT[:, :1], PTj @ M1], 1) + torch.cat([PTj @ M2, zero], 1)
        om_blocks = (torch.cat([zero, PTj @ (E @ M1 + dl * Jri)], 1)
                     + torch.cat([PTj @ (E @ M2 - dl * Jli), zero], 1))
    return (R, om[-1], rho_blocks.permute(0, 2, 1, 3).reshape(N, 3, 3 * k),
            om_blocks.permute(0, 2, 1, 3).reshape(N, 3, 3 * k))


def position_weights(lam: Tensor) -> Tensor:
    """Weights ``b_i = lambda_i - lambda_{i+1}`` (N, k) of the controls in ``p(t) = sum_i b_i p_i`` (``lambda_k = 0``;
    ``lam[:, 0] = 1`` for the cumulative basis itself, 0 for its time derivatives, which the same formula takes)."""
    return lam - torch.cat([lam[:, 1:], torch.zeros_like(lam[:, :1])], 1)
