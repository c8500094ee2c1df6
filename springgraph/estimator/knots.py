"""The base spline's knot grid, and its spacing chosen from the spring's lowest mode.

The base spline must stay slower than the spring's natural modes, so that it
cannot absorb the ringing that carries scale (docs/estimator.md): the spacing
is ``dt_b = factor / f_min`` with ``f_min`` the lowest natural frequency of the
camera on the spring, base held fixed upright (:func:`choose_base_knot_spacing`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from springgraph.constants import G_W
from springgraph.lie import hat
from springgraph.models.operations import elastic_forward, equilibrium_deflection, model_jacobian

__all__ = ["KnotGrid", "choose_base_knot_spacing"]


@dataclass(frozen=True)
class KnotGrid:
    """Uniform spline knots: first knot ``t0`` [s], spacing ``dt`` [s], ``count`` controls, spline ``order``."""

    t0: float
    dt: float
    count: int
    order: int

    @classmethod
    def covering(cls, t: np.ndarray, dt: float, order: int) -> "KnotGrid":
        """The grid from ``t[0]`` with spacing ``dt`` whose valid range covers the times ``t`` [s]."""
        t0 = float(t[0])
        n_seg = max(1, int(np.ceil((t[-1] - t0) / dt - 1e-9)))
        return cls(t0, dt, n_seg + order - 1, order)

    def control_times(self) -> np.ndarray:
        """(count,) s: the centre time of each control's support (where its basis function peaks)."""
        return self.t0 + (np.arange(self.count) + 1 - self.order / 2) * self.dt


def choose_base_knot_spacing(model: nn.Module, factor: float = 0.30, lo: float = 0.05,
                             hi: float = 0.4) -> tuple[float, float]:
    """Base knot spacing ``dt_b = factor / f_min`` [s], clipped to ``[lo, hi]``; returns ``(dt_b, f_min)``.

    ``f_min`` [Hz] is the lowest natural frequency of the camera on the spring
    (base held fixed, upright) at the model's static equilibrium, from the linearised
    dynamics ``d^2/dt^2 [dtheta; dv] = M [dtheta; dv]`` with
    ``M = [[d alpha_c/dD]; [d f_c/dD + [-f_c0]x E_theta]]`` (rows: angular then
    linear acceleration; the ``[-f_c0]x`` term is gravity rotating with the
    camera, since ``R_c^T a = f_c + R_c^T g``); ``omega^2 = eig(-M)``.

    The equilibrium is that of a base at rest upright (``up_b = [0, 0, 1]``,
    :func:`springgraph.models.operations.equilibrium_deflection`), a unique point, so
    ``f_min`` equals :func:`springgraph.simulator.rig_modes` for the exact model. Falls
    back to the min-norm equilibrium (``|f_c| = |g|`` only) if the upright solve does not
    converge (a model that cannot hang upright); ``(clip(0.1), nan)`` without a positive mode.
    """
    up_b = np.array([0.0, 0.0, 1.0])
    D = equilibrium_deflection(model, up_b=up_b)
    D_t = torch.as_tensor(D[None])
    with torch.no_grad():
        y0 = elastic_forward(model, D_t)[0].numpy()
    res = np.r_[(y0[:3] - D[:3, :3].T @ up_b * float(-G_W[2])) / float(-G_W[2]), y0[3:] / 10.0]
    if not np.all(np.isfinite(res)) or np.linalg.norm(res) > 1e-4:
        D = equilibrium_deflection(model)
        D_t = torch.as_tensor(D[None])
    J = model_jacobian(model, D_t)[0]
    with torch.no_grad():
        f0 = elastic_forward(model, D_t)[0, :3].numpy()
    M = np.vstack([J[3:], J[:3]])
    M[3:, :3] += hat(-f0)
    w2 = np.real(np.linalg.eigvals(-M))
    w2 = w2[w2 > 1e-6]
    if len(w2) == 0:
        return float(np.clip(0.1, lo, hi)), float("nan")
    f_min = float(np.sqrt(w2.min()) / (2 * np.pi))
    return float(np.clip(factor / f_min, lo, hi)), f_min
