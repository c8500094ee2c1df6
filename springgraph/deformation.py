"""The deformation ``D = T_w_b^-1 T_w_c`` and its rate, numpy and torch twins.

A viscous spring's wrench depends on how fast it deforms as well as on how
far, so a damping-aware spring model takes the deformation's body twist

    xi_D = vee(D^-1 dD/dt) = [omega_D; v_D]                  (tangent order [omega, v])
    omega_D = omega_c - R_D^T omega_b                         (rad/s, camera frame)
    v_D     = R_w_c^T (v_w_c - v_w_b) - R_D^T (omega_b x t_D)  (m/s, camera frame)

with ``R_D, t_D`` the rotation and translation of ``D``, ``omega_b, omega_c``
body angular velocities [rad/s] and ``v_w_b, v_w_c`` world velocities of the
frame origins [m/s]. Derivation: ``dR_D/dt = R_D [omega_D]x`` and
``dt_D/dt = R_w_b^T (v_w_c - v_w_b) - omega_b x t_D``; ``v_D = R_D^T dt_D/dt``.
Equivalently ``xi_D = xi_c - Ad(D^-1) xi_b`` for the body twists ``xi_x =
vee(T_w_x^-1 dT_w_x/dt)`` (checked in ``tests/test_deformation.py``).
"""

from __future__ import annotations

import numpy as np
import torch

from springgraph import lie_torch as LT
from springgraph.lie import inv_T

__all__ = ["deformation", "deformation_rt", "deformation_twist", "deformation_twist_rt", "deformation_np",
           "deformation_twist_np"]


def deformation_np(T_w_b: np.ndarray, T_w_c: np.ndarray) -> np.ndarray:
    """``D = T_w_b^-1 T_w_c`` (N, 4, 4) (camera pose in the base frame)."""
    return inv_T(np.asarray(T_w_b, float)) @ np.asarray(T_w_c, float)


def deformation_twist_np(T_w_b: np.ndarray, omega_b: np.ndarray, v_w_b: np.ndarray,
                         T_w_c: np.ndarray, omega_c: np.ndarray, v_w_c: np.ndarray) -> np.ndarray:
    """``xi_D`` (N, 6) [rad/s; m/s], camera frame (module docstring) from poses and velocities."""
    D = deformation_np(T_w_b, T_w_c)
    R_D, t_D = D[..., :3, :3], D[..., :3, 3]
    R_Dt = np.swapaxes(R_D, -1, -2)
    R_cw = np.swapaxes(np.asarray(T_w_c, float)[..., :3, :3], -1, -2)
    w_D = np.asarray(omega_c, float) - np.einsum("...ij,...j->...i", R_Dt, omega_b)
    v_D = (np.einsum("...ij,...j->...i", R_cw, np.asarray(v_w_c, float) - np.asarray(v_w_b, float))
           - np.einsum("...ij,...j->...i", R_Dt, np.cross(omega_b, t_D)))
    return np.concatenate([w_D, v_D], -1)


def deformation_rt(R_w_b: torch.Tensor, p_w_b: torch.Tensor, R_w_c: torch.Tensor,
                   p_w_c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Torch ``D``'s rotation ``R_D = R_w_b^T R_w_c`` (..., 3, 3) and translation ``t_D = R_w_b^T (p_w_c - p_w_b)``
    (..., 3) [m] (differentiable), without the 4x4 matrix."""
    R_b_w = R_w_b.transpose(-1, -2)
    return R_b_w @ R_w_c, (R_b_w @ (p_w_c - p_w_b)[..., None])[..., 0]


def deformation(R_w_b: torch.Tensor, p_w_b: torch.Tensor, R_w_c: torch.Tensor, p_w_c: torch.Tensor) -> torch.Tensor:
    """Torch ``D`` (..., 4, 4) from rotations (..., 3, 3) and positions (..., 3) [m] (differentiable)."""
    return LT.make_T(*deformation_rt(R_w_b, p_w_b, R_w_c, p_w_c))


def deformation_twist_rt(R_D: torch.Tensor, t_D: torch.Tensor, R_w_c: torch.Tensor, omega_b: torch.Tensor,
                         v_w_b: torch.Tensor, omega_c: torch.Tensor, v_w_c: torch.Tensor) -> torch.Tensor:
    """:func:`deformation_twist` from ``D``'s rotation (..., 3, 3) and translation (..., 3) [m]; the two
    products with ``R_D^T`` in one matmul."""
    Rw, Rv = (R_D.transpose(-1, -2) @ torch.stack([omega_b, torch.linalg.cross(omega_b, t_D, dim=-1)], -1)).unbind(-1)
    w_D = omega_c - Rw
    v_D = (R_w_c.transpose(-1, -2) @ (v_w_c - v_w_b)[..., None])[..., 0] - Rv
    return torch.cat([w_D, v_D], -1)


def deformation_twist(D: torch.Tensor, R_w_c: torch.Tensor, omega_b: torch.Tensor, v_w_b: torch.Tensor,
                      omega_c: torch.Tensor, v_w_c: torch.Tensor) -> torch.Tensor:
    """Torch ``xi_D`` (..., 6) from ``D`` (..., 4, 4), ``R_w_c`` and the velocities (module docstring)."""
    return deformation_twist_rt(D[..., :3, :3], D[..., :3, 3], R_w_c, omega_b, v_w_b, omega_c, v_w_c)
