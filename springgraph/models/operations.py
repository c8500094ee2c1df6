"""Operations every spring model supports, written once: forward, at-rest response,
Jacobian, static equilibrium and inversion.

A spring model maps the deformation ``D = T_w_b^-1 T_w_c`` (and, for viscous
models, its rate ``xi_D = vee(D^-1 dD/dt)`` [rad/s; m/s]) to the camera's
specific force and angular acceleration ``y = [f_c; alpha_c]`` in the camera
frame (docs/conventions.md). Tangent order ``[omega, v]`` (GTSAM ``Pose3``).
"""

from __future__ import annotations

import numpy as np
import torch

from springgraph import lie_torch as LT
from springgraph.constants import GRAVITY
from springgraph.models.protocol import SpringModel

__all__ = ["uses_rate", "model_forward", "elastic_forward", "nominal_deflection", "model_jacobian",
           "invert_model", "equilibrium_deflection"]


def uses_rate(model: SpringModel) -> bool:
    """True for damping-aware models ``N(D, xi_D)``."""
    return bool(model.uses_deformation_rate)


def model_forward(model: SpringModel, D: torch.Tensor, xi_D: torch.Tensor | None = None) -> torch.Tensor:
    """``N(D[, xi_D])`` (N, 6) float64 for float64 ``D`` (N, 4, 4), in the model's own dtype.

    ``xi_D`` (N, 6) [rad/s; m/s] is required by damping-aware models and ignored by the others.
    """
    dtype = model.dtype
    if uses_rate(model):
        if xi_D is None:
            raise ValueError("this spring model needs the deformation rate xi_D (use elastic_forward for the at-rest response)")
        return model(D.to(dtype), xi_D.to(dtype)).to(torch.float64)
    return model(D.to(dtype)).to(torch.float64)


def elastic_forward(model: SpringModel, D: torch.Tensor) -> torch.Tensor:
    """The at-rest response ``N(D, xi_D = 0)`` (statics, modes, initialisation); ``N(D)`` for D-only models."""
    xi0 = torch.zeros(D.shape[:-2] + (6,), dtype=torch.float64) if uses_rate(model) else None
    return model_forward(model, D, xi0)


def nominal_deflection(model: SpringModel) -> np.ndarray:
    """A typical deflection ``D`` (4, 4) for ``model`` (:meth:`SpringModel.nominal_deflection`:
    the rig's unloaded spring for the exact model, the training input mean for a network)."""
    return np.asarray(model.nominal_deflection(), float)


def model_jacobian(model: SpringModel, D: torch.Tensor) -> np.ndarray:
    """``d N(D Exp(delta)) / d delta`` at 0, (N, 6, 6), tangent ``[omega, v]`` (at-rest response, ``xi_D = 0``)."""
    J, _ = _jac_and_value(model, D)
    return J.numpy()


def _jac_and_value(model: SpringModel, D: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    D = D.to(torch.float64)
    delta = torch.zeros(D.shape[0], 6, dtype=torch.float64, requires_grad=True)
    y = elastic_forward(model, LT.se3_exp_first_order(D, delta))  # value and Jacobian of D Exp(delta) at 0
    eye = torch.eye(6, dtype=torch.float64)[:, None, :].expand(6, D.shape[0], 6)
    try:
        (g,) = torch.autograd.grad(y, delta, grad_outputs=eye, is_grads_batched=True)
    except RuntimeError:
        g = torch.stack([torch.autograd.grad(y[:, i].sum(), delta, retain_graph=i < 5)[0] for i in range(6)], 0)
    return g.permute(1, 0, 2).detach(), y.detach()


def invert_model(model: SpringModel, y_target: np.ndarray, D_init: np.ndarray, iterations: int = 12,
                 max_step: float = 0.2, step_tol: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``N(D) = y_target`` (N, 6) per sample by damped Newton from ``D_init`` ((4,4) or (N,4,4)).

    Stops after ``iterations`` steps, or earlier once every sample has converged. A sample has
    converged when its step is below ``step_tol`` (tangent norm [rad; m]: Newton has converged to
    rounding, usually after 5-6 steps), or when its residual has reached the model's rounding floor:
    below ``sqrt(eps)`` of the model's dtype and no longer falling (more than a quarter of the last
    step's). A float64 model meets ``step_tol`` on the same step; a float32 network (the shipped DFN)
    never does (its outputs carry ~1e-6 of rounding, so its steps stay near 1e-7), and without the
    floor test it ran every sample to the ``iterations`` cap, 2-3x the Jacobians it needs.
    A converged sample is not iterated further (its later steps would be smaller still: Newton
    converges quadratically), so the Jacobians, about 11x a forward pass, are only computed for the
    samples still moving (in the initialisation's scoring often a quarter of them never converge:
    candidates the spring cannot produce), and once for the first step when all samples start at
    one ``D_init`` (4, 4).
    Returns ``D`` (N, 4, 4) and the final residual norm (N,) in the model's units
    (each row normalised: linear by |g|, angular by 10 rad/s^2).
    """
    y_t = torch.as_tensor(y_target, dtype=torch.float64)
    N = y_t.shape[0]
    D = torch.as_tensor(np.broadcast_to(D_init, (N, 4, 4)).copy(), dtype=torch.float64)
    w = torch.tensor([1 / GRAVITY] * 3 + [0.1] * 3, dtype=torch.float64)
    floor = float(np.sqrt(torch.finfo(model.dtype).eps))  # residuals below it are near rounding
    active = torch.arange(N)  # samples still moving
    r_last = torch.full((N,), np.inf, dtype=torch.float64)  # each sample's residual norm at its last step
    for it in range(iterations):
        if it == 0 and np.ndim(D_init) == 2:  # every sample starts at the same D_init: one Jacobian for all
            J, y = (x.expand((N,) + x.shape[1:]) for x in _jac_and_value(model, D[:1]))
        else:
            J, y = _jac_and_value(model, D[active])
        r = (y - y_t[active]) * w
        r_norm = r.norm(dim=-1)
        Jw = J * w[None, :, None]
        H = Jw.transpose(1, 2) @ Jw
        mu = 1e-12 * H.diagonal(dim1=1, dim2=2).mean(-1)[:, None, None] + 1e-12
        step = -torch.linalg.solve(H + mu * torch.eye(6, dtype=torch.float64), (Jw.transpose(1, 2) @ r[..., None]))[..., 0]
        n = step.norm(dim=-1, keepdim=True)
        step = step * torch.clamp(max_step / (n + 1e-300), max=1.0)
        D[active] = D[active] @ LT.se3_exp(step)
        at_floor = (r_norm < floor) & (r_norm > 0.25 * r_last[active])
        r_last[active] = r_norm
        active = active[(n[:, 0] >= step_tol) & ~at_floor]
        if len(active) == 0:
            break
    with torch.no_grad():
        r = ((elastic_forward(model, D) - y_t) * w).norm(dim=-1)
    return D.numpy(), r.numpy()


def equilibrium_deflection(model: SpringModel, iterations: int = 30, up_b: np.ndarray | None = None) -> np.ndarray:
    """Static-equilibrium deflection ``D`` (4, 4) of ``model`` (Gauss-Newton from :func:`nominal_deflection`).

    ``up_b`` None: the deflection closest to the nominal one with ``alpha_c = 0``
    and ``|f_c| = |g|`` (4 equations, min-norm steps: any equilibrium, the base's
    tilt is left free). ``up_b`` (3,) the world's up in the base frame (``[0, 0, 1]``
    for a base at rest upright): the equilibrium of that base pose,
    ``f_c = R_b_c^T up_b |g|`` and ``alpha_c = 0`` (6 equations in 6 unknowns, a
    unique point, independent of the nominal start within its basin).
    """
    D = torch.as_tensor(nominal_deflection(model)[None], dtype=torch.float64)
    up = None if up_b is None else torch.as_tensor(np.asarray(up_b, float) / np.linalg.norm(up_b), dtype=torch.float64)
    for _ in range(iterations):
        J, y = _jac_and_value(model, D)
        f = y[0, :3]
        if up is None:
            nf = f.norm()
            r = torch.cat([(nf - GRAVITY)[None] / GRAVITY, y[0, 3:] / 10.0])
            df = (f / (nf + 1e-12)) @ J[0, :3] if nf > 1e-9 else J[0, 2]
            A = torch.cat([df[None] / GRAVITY, J[0, 3:] / 10.0], 0)  # (4, 6)
        else:
            u = D[0, :3, :3].T @ up * GRAVITY  # specific force at rest, camera frame; d(R^T v)/d omega = [R^T v]x
            r = torch.cat([(f - u) / GRAVITY, y[0, 3:] / 10.0])
            Jf = J[0, :3].clone()
            Jf[:, :3] = Jf[:, :3] - LT.hat(u)
            A = torch.cat([Jf / GRAVITY, J[0, 3:] / 10.0], 0)  # (6, 6)
        step = -torch.linalg.pinv(A) @ r
        n = step.norm()
        if n > 0.2:
            step = step * 0.2 / n
        D = D @ LT.se3_exp(step[None])
        if r.norm() < 1e-10:
            break
    return D[0].numpy()
