"""The base spline's outputs as a linearisation waist of the physics factor.

The physics residual depends on the base controls ``B(i..i+k-1)``, ``log s`` and ``R_w_vo`` only through
the base spline's pose, body rate and velocity at the sample (and directly through ``log s`` and ``R_w_vo``).
:func:`base_waist` evaluates the spline without autograd, returns it re-attached to a zero tangent leaf
``z = [rho, pi, om, nu]`` (N, 12)::

    R_w_b = R (I + [rho]x),   p_w_b = p + pi,   omega_b = omega + om,   v_w_b = v + nu

and the analytic Jacobian ``dz / d delta`` (N, 12, D) over the batch's tangent ``delta``
(:mod:`springgraph.spline_jacobian` for the controls; the world controls are ``T_w_bk = A_k(s, R_w_vo) B_k``,
:func:`springgraph.factors.physics.compose_controls`):

- ``B_k`` perturbed on the right is ``T_w_bk`` perturbed on the right by the same tangent;
- ``log s``: ``d p_w_bk / d log s = p_A,k`` (the anchor's world position ``s R_w_vo p_vo_a``), the rotations
  do not move;
- ``R_w_vo (I + [phi]x)`` turns every control, hence the spline, about the world origin by ``psi = R_w_vo phi``
  (the spline is left-equivariant): ``rho = R^T R_w_vo phi``, ``pi = -[p]x R_w_vo phi``, ``nu = -[v]x R_w_vo phi``,
  the body rate unchanged.

:class:`springgraph.factors.batch.TorchFactorBatch` then differentiates the rest of the residual by
autograd w.r.t. ``delta`` and ``z`` and chains: ``J = dr/d delta + dr/dz dz/d delta``. Same values and,
to rounding, the same Jacobians as differentiating the spline itself (``tests/test_factors.py``).
"""

from __future__ import annotations

import torch

from springgraph import lie_torch as LT
from springgraph.spline_jacobian import position_weights, rotation_spline_jacobians
from springgraph.spline_torch import spline_positions

__all__ = ["base_waist"]

Tensor = torch.Tensor


def base_waist(
    R_c: Tensor, p_c: Tensor, p_A: Tensor, basis: Tensor, R_w_vo: Tensor,
    scale_cols: list[tuple[int, Tensor | float]], rot_col: int, D: int,
) -> tuple[tuple[Tensor, Tensor, Tensor, Tensor], Tensor, Tensor]:
    """The base spline at the samples, attached to a tangent leaf, and the leaf's Jacobian.

    The k base controls' slots are the tangent's first ``6 k`` columns (``[w, v]`` each, in order).

    Args:
        R_c, p_c: (N, k, 3, 3), (N, k, 3) [m] world control rotations and positions (values, no graph).
        p_A: (N, k, 3) [m] the controls' anchor world positions ``s R_w_vo p_vo_a`` (``d p_c / d log s``).
        basis: (N, 3, k) cumulative basis and its first two time derivatives [1, 1/s, 1/s^2].
        R_w_vo: (N, 3, 3) the alignment's value.
        scale_cols: ``(column, weight)`` of each log-scale slot (``d log s / d slot``, (N, 1) or a number).
        rot_col: first column of the ``R_w_vo`` slot (3 columns).
        D: total tangent size.

    Returns:
        ``(R_w_b, p_w_b, omega_b, v_w_b)`` (differentiable w.r.t. the leaf), the leaf ``z`` (N, 12) and
        ``dz / d delta`` (N, 12, D).
    """
    lam, dlam, _ = basis.unbind(1)
    with torch.no_grad():
        R, omega, J_rho, J_om = rotation_spline_jacobians(R_c, lam, dlam)  # J: (N, 3, 3k)
        p, v, _ = spline_positions(p_c, lam, dlam)
        b, db = position_weights(lam), position_weights(dlam)  # (N, k)
        N, k = R_c.shape[:2]
        C = torch.zeros(N, 12, D, dtype=R.dtype)
        Cb = C[:, :, : 6 * k].unflatten(-1, (k, 6))  # (N, 12, k, [w, v]): a view of the base controls' columns
        Cb[:, 0:3, :, 0:3] = J_rho.unflatten(-1, (k, 3))
        Cb[:, 6:9, :, 0:3] = J_om.unflatten(-1, (k, 3))
        Cb[:, 3:6, :, 3:6] = (b[:, :, None, None] * R_c).transpose(1, 2)
        Cb[:, 9:12, :, 3:6] = (db[:, :, None, None] * R_c).transpose(1, 2)
        dp_ds = (b[..., None] * p_A).sum(1)  # (N, 3)
        dv_ds = (db[..., None] * p_A).sum(1)
        for c, w in scale_cols:
            C[:, 3:6, c] += w * dp_ds
            C[:, 9:12, c] += w * dv_ds
        C[:, 0:3, rot_col: rot_col + 3] = R.transpose(-1, -2) @ R_w_vo
        C[:, 3:6, rot_col: rot_col + 3] = -LT.hat(p) @ R_w_vo
        C[:, 9:12, rot_col: rot_col + 3] = -LT.hat(v) @ R_w_vo
    z = torch.zeros(N, 12, dtype=R.dtype, requires_grad=True)
    rho, pi, om, nu = z.split(3, -1)
    return (LT.so3_exp_first_order(R, rho), p + pi, omega + om, v + nu), z, C
