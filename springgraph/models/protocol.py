"""What a spring model is: the one interface the factors, the initialisation,
training and discovery rely on (no ``hasattr`` dispatch anywhere else).

Two implementations ship: the rig's analytic physics
(:class:`springgraph.models.exact.ExactSpringModel`) and the learned
deformation-force network (:class:`springgraph.training.model.DeformationForceNet`).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
import torch

__all__ = ["SpringModel"]


@runtime_checkable
class SpringModel(Protocol):
    """``y = [f_c; alpha_c] = N(D[, xi_D])`` (N, 6): specific force (m/s^2) and angular
    acceleration (rad/s^2) of the camera in the camera frame, for deformations
    ``D = T_w_b^-1 T_w_c`` (N, 4, 4) and, when ``uses_deformation_rate``, their rates
    ``xi_D = vee(D^-1 dD/dt)`` (N, 6) [rad/s; m/s] (docs/conventions.md)."""

    uses_deformation_rate: bool
    """True for viscous (damping-aware) models that need ``xi_D``."""

    target_frame: str
    """Frame of the predicted ``y``: ``"camera"`` (what the estimator uses) or ``"world"`` (the
    un-normalised training ablation)."""

    @property
    def dtype(self) -> torch.dtype:
        """Floating dtype the model computes in (inputs are cast to it)."""
        ...

    @property
    def gravity(self) -> float:
        """Gravity magnitude (m/s^2) the model's targets were defined with."""
        ...

    def __call__(self, D: torch.Tensor, xi_D: torch.Tensor | None = None) -> torch.Tensor:
        """Differentiable forward pass, (N, 6)."""
        ...

    def nominal_deflection(self) -> np.ndarray:
        """A typical deflection ``D`` (4, 4): the starting point of equilibrium and inversion searches."""
        ...
