"""Exact (analytic) spring model: the rig's physics as a differentiable ``y = N(D)``.

The stand-in for the learned DFN with the same interface (``forward(D) -> (N, 6)``,
``predict``). For a camera at rest relative to nothing in particular, Newton-Euler
with the spring wrench of :mod:`springgraph.physics.dynamics` gives, in the camera frame::

    xi      = Log(T_b_root^-1 D T_c_tip),  e = xi - e0,   D = T_w_b^-1 T_w_c
    W_tip   = -J_r(xi)^-T dU/de                            (elastic part only)
    f_c     = R_c_tip f_tip / m                            (gravity cancels: f_c = R^T (a - g))
    alpha_c = J^-1 (R_c_tip tau_tip + p_c_tip x R_c_tip f_tip - omega_c x J omega_c)

so ``y = [f_c; alpha_c]`` depends on ``D`` alone when damping, friction and air drag
are off, the optical centre is at the COM (no ``com_offset``) and ``J`` is isotropic
(``omega x J omega = 0``) or ``omega_c`` is passed. Conservative effects of the rig
(``cubic_stiffness``, ``coupling``, ``preload``) are included.

``damping=True`` adds the rig's viscous term ``dU/de += C6 de/dt`` with
``de/dt = J_r(xi)^-1 V_rel`` and ``V_rel = Ad(T_c_tip^-1) xi_D``, the tip's body
twist relative to the root, from the deformation rate ``xi_D = vee(D^-1 dD/dt)``
(:mod:`springgraph.deformation`); the model then needs ``xi_D``
(``uses_deformation_rate``). Friction and air drag are always ignored.

Implements the :class:`springgraph.models.protocol.SpringModel` protocol.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from springgraph import lie_torch as LT
from springgraph.lie import inv_T, se3_adjoint, se3_exp
from springgraph.physics.effects import resolve_effects
from springgraph.rig import Rig

__all__ = ["ExactSpringModel"]

_IGNORED = ("damping", "coulomb_friction", "air_drag", "com_offset", "time_offset")


class ExactSpringModel(nn.Module):
    """``forward(D (N,4,4) float64[, xi_D (N,6)][, omega_c (N,3)]) -> (N,6) [f_c (m/s^2); alpha_c (rad/s^2)]``."""

    def __init__(self, rig: Rig, damping: bool = False) -> None:
        super().__init__()
        self.uses_deformation_rate = bool(damping and rig.beta > 0)
        self.target_frame = "camera"  # y = [f_c; alpha_c] in the camera frame
        phys = resolve_effects(rig if self.uses_deformation_rate else rig.replace(beta=0.0), {})
        dt = torch.float64
        self.register_buffer("T_root_b", torch.tensor(np.linalg.inv(phys.T_b_root), dtype=dt))
        self.register_buffer("T_c_tip", torch.tensor(phys.T_k_tip, dtype=dt))
        self.register_buffer("e0", torch.tensor(phys.e0, dtype=dt))
        self.register_buffer("K6", torch.tensor(phys.K6, dtype=dt))
        self.register_buffer("kd", torch.tensor(phys.cubic * np.diag(phys.K6)[:3], dtype=dt))
        self.register_buffer("kd6", torch.cat([self.kd, torch.zeros(3, dtype=dt)]))  # cubic gain per tangent row
        self.register_buffer("pre6", torch.tensor([0.0] * 5 + [float(phys.preload)], dtype=dt))  # axial preload [N]
        self.register_buffer("C6", torch.tensor(phys.C6, dtype=dt))
        self.register_buffer("Ad_tip_c", torch.tensor(se3_adjoint(np.linalg.inv(phys.T_k_tip)), dtype=dt))
        self.register_buffer("J", torch.tensor(phys.J, dtype=dt))
        self.register_buffer("J_inv", torch.tensor(np.linalg.inv(phys.J), dtype=dt))
        self.mass = float(phys.mass)
        self._gravity = float(rig.gravity)
        self.preload = float(phys.preload)
        self.isotropic_J = bool(np.allclose(phys.J, phys.J[0, 0] * np.eye(3), rtol=1e-9, atol=0))
        self.rig_fingerprint = rig.fingerprint()
        damped_ignored = ["damping (rig beta)"] if rig.beta and not self.uses_deformation_rate else []
        self.ignored_effects = sorted(k for k in rig.effects if k in _IGNORED) + damped_ignored
        self.metadata = {
            "kind": "exact",
            "inputs": "D = T_w_b^-1 T_w_c (N,4,4)" + (", xi_D = vee(D^-1 dD/dt) (N,6)" if self.uses_deformation_rate else ""),
            "outputs": "[f_c (m/s^2), alpha_c (rad/s^2)] camera frame",
            "gravity": float(rig.gravity),
            "rig_fingerprint": self.rig_fingerprint,
            "ignored": self.ignored_effects,
        }

    @property
    def dtype(self) -> torch.dtype:
        """The model computes in float64."""
        return self.K6.dtype

    @property
    def gravity(self) -> float:
        """The rig's gravity magnitude [m/s^2]."""
        return self._gravity

    def nominal_deflection(self) -> np.ndarray:
        """The unloaded spring's deflection ``D = T_b_root Exp(e0) T_c_tip^-1`` (4, 4)."""
        e0 = self.e0.detach().cpu().numpy().astype(float)
        T_b_root = inv_T(self.T_root_b.detach().cpu().numpy().astype(float))
        return T_b_root @ se3_exp(e0) @ inv_T(self.T_c_tip.detach().cpu().numpy().astype(float))

    def forward(self, D: torch.Tensor, xi_D: torch.Tensor | None = None,
                omega_c: torch.Tensor | None = None) -> torch.Tensor:
        """``y = [f_c; alpha_c]`` (N,6) for deformations ``D`` (N,4,4) and rates ``xi_D`` (N,6) (differentiable)."""
        if self.uses_deformation_rate and xi_D is None:
            raise ValueError("this damped spring model needs the deformation rate xi_D")
        D = D.to(self.K6.dtype)
        T_rt = self.T_root_b @ D @ self.T_c_tip
        R_rt, p_rt = T_rt[..., :3, :].split([3, 1], -1)  # rotation (..., 3, 3), translation (..., 3, 1)
        # xi = Log(T_rt) (lie_torch.se3_log, written out to keep J_l^-1(omega)), e = xi - e0
        omega = LT.so3_log(R_rt)
        Jli = LT.so3_left_jacobian_inv(omega)  # J_l^-1(omega); J_r^-1(omega) = Jli^T
        v = (Jli @ p_rt)[..., 0]
        e = torch.cat([omega, v], -1) - self.e0
        g = e @ self.K6.T + self.kd6 * e ** 3 - self.pre6  # elastic dU/de (cubic on the rotation part)
        # J_r^-1(xi) = [[Jli^T, 0], [-Jli^T Q' Jli^T, Jli^T]], Q' = Q(-omega, -v) (se3_right_jacobian_inv),
        # applied block-wise to vectors instead of built as a 6x6 matrix (fewer torch ops)
        Qn = LT.se3_Q(-omega, -v)
        # the viscous term; at rest (a zero rate that needs no gradient: elastic_forward) it is exactly zero
        if self.uses_deformation_rate and (xi_D.requires_grad or bool(torch.any(xi_D != 0))):
            JliT = Jli.transpose(-1, -2)
            V_w, V_v = (xi_D.to(self.K6.dtype) @ self.Ad_tip_c.T).split(3, -1)
            a = (JliT @ V_w[..., None])[..., 0]
            e_dot = torch.cat([a, (JliT @ (V_v - (Qn @ a[..., None])[..., 0])[..., None])[..., 0]], -1)
            g = g + e_dot @ self.C6.T
        # wrench at the tip W = [W_ang; W_lin] = -J_r^-1(xi)^T g
        g_w, g_v = g.split(3, -1)
        b = (Jli @ g_v[..., None])[..., 0]
        W_ang = -(Jli @ (g_w - (Qn.transpose(-1, -2) @ b[..., None])[..., 0])[..., None])[..., 0]
        R, p = self.T_c_tip[:3, :3], self.T_c_tip[:3, 3]
        F = -b @ R.T
        tau = W_ang @ R.T + torch.linalg.cross(p.expand_as(F), F, dim=-1)
        if omega_c is not None:
            omega_c = omega_c.to(tau.dtype)
            tau = tau - torch.linalg.cross(omega_c, omega_c @ self.J.T, dim=-1)
        return torch.cat([F / self.mass, tau @ self.J_inv.T], -1)

    def predict(self, D, xi_D=None, omega_c=None) -> np.ndarray:
        """Numpy (or torch) in, numpy out: ``(N,6)`` float64, no gradient."""
        def _t(x):
            if x is None:
                return None
            x = torch.as_tensor(np.asarray(x) if not torch.is_tensor(x) else x, dtype=torch.float64)
            return x[None] if squeeze else x

        with torch.no_grad():
            squeeze = np.ndim(D) == 2
            y = self(_t(D), _t(xi_D), _t(omega_c))
        y = y.numpy()
        return y[0] if squeeze else y
