"""Exact (analytic) spring model: the rig's physics as a differentiable ``y = N(D)``.

The stand-in for the learned DFN with the same interface (``forward(D) -> (N, 6)``,
``predict``). For a camera at rest relative to nothing in particular, Newton-Euler
with the spring wrench of :mod:`springgraph.simulator` gives, in the camera frame::

    xi      = Log(T_b_root^-1 D T_c_tip),  e = xi - e0,   D = T_w_b^-1 T_w_c
    W_tip   = -J_r(xi)^-T dU/de                            (elastic part only)
    f_c     = R_c_tip f_tip / m                            (gravity cancels: f_c = R^T (a - g))
    alpha_c = J^-1 (R_c_tip tau_tip + p_c_tip x R_c_tip f_tip - omega_c x J omega_c)

so ``y = [f_c; alpha_c]`` depends on ``D`` alone when damping, friction and air drag
are off, the optical centre is at the COM (no ``com_offset``) and ``J`` is isotropic
(``omega x J omega = 0``) or ``omega_c`` is passed. Conservative effects of the rig
(``cubic_stiffness``, ``coupling``, ``preload``) are included; the others are ignored.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from springgraph import lie_torch as LT
from springgraph.rig import Rig

__all__ = ["ExactSpringModel"]

_IGNORED = ("damping", "coulomb_friction", "air_drag", "com_offset", "time_offset")


class ExactSpringModel(nn.Module):
    """``forward(D (N,4,4) float64[, omega_c (N,3)]) -> (N,6) [f_c (m/s^2); alpha_c (rad/s^2)]``."""

    def __init__(self, rig: Rig) -> None:
        super().__init__()
        from springgraph.simulator import resolve_effects

        phys = resolve_effects(rig.replace(beta=0.0), {})
        dt = torch.float64
        self.register_buffer("T_root_b", torch.tensor(np.linalg.inv(phys.T_b_root), dtype=dt))
        self.register_buffer("T_c_tip", torch.tensor(phys.T_k_tip, dtype=dt))
        self.register_buffer("e0", torch.tensor(phys.e0, dtype=dt))
        self.register_buffer("K6", torch.tensor(phys.K6, dtype=dt))
        self.register_buffer("kd", torch.tensor(phys.cubic * np.diag(phys.K6)[:3], dtype=dt))
        self.register_buffer("J", torch.tensor(phys.J, dtype=dt))
        self.register_buffer("J_inv", torch.tensor(np.linalg.inv(phys.J), dtype=dt))
        self.mass = float(phys.mass)
        self.preload = float(phys.preload)
        self.isotropic_J = bool(np.allclose(phys.J, phys.J[0, 0] * np.eye(3), rtol=1e-9, atol=0))
        self.rig_fingerprint = rig.fingerprint()
        self.ignored_effects = sorted(k for k in rig.effects if k in _IGNORED) + (["damping (rig beta)"] if rig.beta else [])
        self.metadata = {
            "kind": "exact",
            "inputs": "D = T_w_b^-1 T_w_c (N,4,4)",
            "outputs": "[f_c (m/s^2), alpha_c (rad/s^2)] camera frame",
            "gravity": float(rig.gravity),
            "rig_fingerprint": self.rig_fingerprint,
            "ignored": self.ignored_effects,
        }

    def forward(self, D: torch.Tensor, omega_c: torch.Tensor | None = None) -> torch.Tensor:
        """``y = [f_c; alpha_c]`` (N,6) for deformations ``D`` (N,4,4) (differentiable)."""
        D = D.to(self.K6.dtype)
        T_rt = self.T_root_b @ D @ self.T_c_tip
        xi = LT.se3_log(T_rt)
        e = xi - self.e0
        g = e @ self.K6.T
        cubic = torch.cat([self.kd * e[..., :3] ** 3, torch.zeros_like(e[..., 3:])], -1)
        pre = torch.zeros_like(e)
        pre[..., 5] = self.preload
        g = g + cubic - pre
        Jri = LT.se3_right_jacobian_inv(xi)
        W = -(Jri.transpose(-1, -2) @ g[..., None])[..., 0]
        R, p = self.T_c_tip[:3, :3], self.T_c_tip[:3, 3]
        F = W[..., 3:] @ R.T
        tau = W[..., :3] @ R.T + torch.linalg.cross(p.expand_as(F), F, dim=-1)
        if omega_c is not None:
            omega_c = omega_c.to(tau.dtype)
            tau = tau - torch.linalg.cross(omega_c, omega_c @ self.J.T, dim=-1)
        return torch.cat([F / self.mass, tau @ self.J_inv.T], -1)

    def predict(self, D, omega_c=None) -> np.ndarray:
        """Numpy (or torch) in, numpy out: ``(N,6)`` float64, no gradient."""
        with torch.no_grad():
            Dt = torch.as_tensor(np.asarray(D) if not torch.is_tensor(D) else D, dtype=torch.float64)
            w = None if omega_c is None else torch.as_tensor(np.asarray(omega_c) if not torch.is_tensor(omega_c) else omega_c, dtype=torch.float64)
            squeeze = Dt.ndim == 2
            y = self(Dt[None] if squeeze else Dt, None if w is None else (w[None] if squeeze else w))
        y = y.numpy()
        return y[0] if squeeze else y
