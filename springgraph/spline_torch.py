"""Uniform cumulative B-splines in torch: batched, float64, differentiable w.r.t. the controls.

Same maths and time convention as :mod:`springgraph.spline` (numpy); the two
agree to ~1e-12 in float64.

Time convention (basalt's): control ``i`` belongs to time ``t0 + i dt``; a
sample at ``t`` has ``s = (t - t0) / dt``, segment ``i = floor(s)`` and
``u = s - i`` in ``[0, 1)`` and depends on controls ``i .. i+k-1``. A spline
with ``K`` controls is valid on ``[t0, t0 + (K - k + 1) dt]`` (the last
instant is taken as ``i = K - k``, ``u = 1``).

Implemented equations (Sommer et al. 2020, "Efficient derivative computation
for cumulative B-splines on Lie groups"; seed Eq. 1-3):

    lambda(u) = M~ [1, u, ..., u^(k-1)]^T                        cumulative basis
    R(t) = R_i  prod_{j=1..k-1} A_j,   A_j = Exp(lambda_j d_j),   d_j = Log(R_{i+j-1}^T R_{i+j})
    omega_(j+1) = A_j^T omega_j + lambda_j' d_j                  body angular velocity
    alpha_(j+1) = A_j^T alpha_j + lambda_j'' d_j + lambda_j' omega_(j+1) x d_j
    p(t) = p_i + sum_j lambda_j (p_{i+j} - p_{i+j-1})            (and its time derivatives)
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch

from springgraph import lie_torch as L
from springgraph.spline import SplineError, cumulative_blending_matrix

Tensor = torch.Tensor

__all__ = ["cumulative_basis", "split_spline_eval", "spline_positions", "split_spline_eval_at", "segment_index"]


@lru_cache(maxsize=16)
def _blending_np(order: int) -> np.ndarray:
    return cumulative_blending_matrix(order)


def cumulative_basis(u: Tensor, order: int = 4, dt: float = 1.0) -> tuple[Tensor, Tensor, Tensor]:
    """Cumulative basis ``lambda`` (..., k) and its first/second time derivatives.

    ``u`` (...) in [0, 1]; derivatives are d/dt = (1/dt) d/du [1/s, 1/s^2]
    (``dt=1`` gives derivatives with respect to ``u``). ``lambda[..., 0] == 1``.
    """
    k = int(order)
    M = torch.as_tensor(_blending_np(k), dtype=u.dtype, device=u.device)
    n = torch.arange(k, dtype=u.dtype, device=u.device)
    uu = u[..., None]
    P = uu ** n
    dP = torch.zeros_like(P)
    ddP = torch.zeros_like(P)
    if k > 1:
        dP[..., 1:] = n[1:] * uu ** (n[1:] - 1)
    if k > 2:
        ddP[..., 2:] = n[2:] * (n[2:] - 1) * uu ** (n[2:] - 2)
    lam = P @ M.T
    dlam = (dP @ M.T) / dt
    ddlam = (ddP @ M.T) / (dt * dt)
    return lam, dlam, ddlam


def split_spline_eval(
    R_ctrl: Tensor, p_ctrl: Tensor, u: Tensor, dt: float, order: int = 4,
    basis: tuple[Tensor, Tensor, Tensor] | None = None, angular_acceleration: bool = True,
) -> tuple[Tensor, Tensor, Tensor, Tensor | None, Tensor, Tensor]:
    """Evaluate the split SO(3) x R^3 cumulative spline on its k local controls.

    Args:
        R_ctrl: (..., k, 3, 3) rotations ``R_w_i .. R_w_{i+k-1}``.
        p_ctrl: (..., k, 3) positions ``p_w_i ..`` [m].
        u: (...) normalised time in the segment, [0, 1].
        dt: knot spacing [s].
        order: spline order k (4 = cubic).

    Returns:
        ``R_w_x`` (..., 3, 3), ``p_w_x`` (..., 3) [m], ``omega_x`` (..., 3) body
        angular velocity [rad/s], ``alpha_x`` (..., 3) body angular acceleration
        [rad/s^2], ``v_w`` (..., 3) [m/s] and ``a_w`` (..., 3) [m/s^2] in the world frame.
        Differentiable w.r.t. ``R_ctrl``, ``p_ctrl`` (and ``u``).

    ``basis``: ``cumulative_basis(u, order, dt)`` when the caller has it already (constant sample times:
    computed once per factor batch, not per evaluation; ``u`` is then unused). ``angular_acceleration``
    False: ``alpha_x`` is returned as None and not computed (a caller that needs only the rate).
    """
    k = int(order)
    if R_ctrl.shape[-3] != k or p_ctrl.shape[-2] != k:
        raise SplineError(f"need {k} controls per sample, got R {tuple(R_ctrl.shape)} p {tuple(p_ctrl.shape)}")
    lam, dlam, ddlam = cumulative_basis(u, k, dt) if basis is None else basis
    # SO(3) part: deltas between consecutive controls, and all k-1 factors A_j = Exp(lambda_j d_j) in one
    # batched call (the recursion below only multiplies them: fewer torch ops for reverse-mode Jacobians)
    d = L.so3_log(R_ctrl[..., :-1, :, :].transpose(-1, -2) @ R_ctrl[..., 1:, :, :])  # (..., k-1, 3)
    A_all = L.so3_exp(lam[..., 1:, None] * d)  # (..., k-1, 3, 3)
    R = R_ctrl[..., 0, :, :]
    batch = torch.broadcast_shapes(R.shape[:-2], lam.shape[:-1])
    R = R.expand(batch + (3, 3))
    omega = alpha = None  # zero before the first factor
    for A, dj, lj1, lj2 in zip(A_all.unbind(-3), d.unbind(-2), dlam[..., 1:].unbind(-1), ddlam[..., 1:].unbind(-1)):
        R = R @ A
        At = A.transpose(-1, -2)
        w_inc = lj1[..., None] * dj
        omega = w_inc if omega is None else (At @ omega[..., None])[..., 0] + w_inc
        if angular_acceleration:
            a_inc = lj2[..., None] * dj + lj1[..., None] * torch.linalg.cross(omega, dj.expand_as(omega), dim=-1)
            alpha = a_inc if alpha is None else (At @ alpha[..., None])[..., 0] + a_inc
    if omega is None:  # order 1: a constant rotation
        omega = torch.zeros(batch + (3,), dtype=R.dtype, device=R.device)
        alpha = torch.zeros_like(omega) if angular_acceleration else None
    omega = omega.expand(batch + (3,))
    alpha = alpha.expand(batch + (3,)) if angular_acceleration else None
    p, v, a = spline_positions(p_ctrl, lam, dlam, ddlam)
    return R, p, omega, alpha, v, a


def spline_positions(p_ctrl: Tensor, lam: Tensor, dlam: Tensor, ddlam: Tensor | None = None
                     ) -> tuple[Tensor, Tensor, Tensor | None]:
    """The R^3 part of :func:`split_spline_eval`: position [m], velocity [m/s] and (with ``ddlam``)
    acceleration [m/s^2] (..., 3) from the k local controls ``p_ctrl`` (..., k, 3) and the basis (..., k)."""
    dp = p_ctrl[..., 1:, :] - p_ctrl[..., :-1, :]  # (..., k-1, 3)
    p = p_ctrl[..., 0, :] + (lam[..., 1:, None] * dp).sum(-2)
    v = (dlam[..., 1:, None] * dp).sum(-2)
    a = None if ddlam is None else (ddlam[..., 1:, None] * dp).sum(-2)
    return p, v, a


def segment_index(t: Tensor, t0: float, dt: float, num_knots: int, order: int = 4) -> tuple[Tensor, Tensor]:
    """Time (N,) [s] -> (segment index i (N,) int64, u (N,) in [0, 1]); see module docstring.

    Raises :class:`SplineError` outside ``[t0, t0 + (K - k + 1) dt]``.
    """
    n_seg = num_knots - order + 1
    if n_seg < 1:
        raise SplineError(f"spline of order {order} needs at least {order} controls, got {num_knots}")
    s = (t - t0) / dt
    eps = 1e-9
    if torch.any(s < -eps) or torch.any(s > n_seg + eps) or not torch.all(torch.isfinite(s)):
        t_max = t0 + n_seg * dt
        bad = t[(s < -eps) | (s > n_seg + eps) | ~torch.isfinite(s)]
        raise SplineError(
            f"sample time(s) outside the spline's valid range [{t0!r}, {t_max!r}] s, e.g. {bad[0].item()!r}"
        )
    s = s.clamp(0.0, float(n_seg))
    i = torch.floor(s).to(torch.int64).clamp(max=n_seg - 1)
    u = s - i.to(s.dtype)
    return i, u


def split_spline_eval_at(
    R_ctrl: Tensor, p_ctrl: Tensor, t: Tensor, t0: float, dt: float, order: int = 4
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Evaluate a full split spline (controls ``R_ctrl`` (K, 3, 3), ``p_ctrl`` (K, 3)) at times ``t`` (N,) [s].

    Gathers the k controls of each sample (:func:`segment_index`) and calls
    :func:`split_spline_eval`; differentiable w.r.t. all controls. Returns the
    same tuple, each with leading dimension N.
    """
    K = R_ctrl.shape[0]
    i, u = segment_index(t, t0, dt, K, order)
    idx = i[:, None] + torch.arange(order, device=i.device)[None, :]  # (N, k)
    return split_spline_eval(R_ctrl[idx], p_ctrl[idx], u, dt, order)
