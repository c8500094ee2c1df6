"""The deformation-force network (DFN): an MLP ``y = N(D)`` in torch.

Input: the deformation ``D = T_w_b^-1 T_w_c`` (camera pose in the base frame),
(..., 4, 4). Features: translation ``p_b_c`` (m) and the continuous 6-D
representation of ``R_b_c`` (first two columns, Zhou et al. 2019), 9 numbers,
standardised with stored training statistics. Output: 6 numbers
de-standardised with stored statistics into physical units:

- ``target_frame == "camera"`` (the seed's normalisation, the default):
  ``y = [f_c; alpha_c]`` with ``f_c = R_w_c^T (a_w_c - g_w)`` (m/s^2) and
  ``alpha_c`` the camera's angular acceleration in the camera frame (rad/s^2).
- ``target_frame == "world"`` (the un-normalised "direct" variant, only for
  the ablation): ``y = [a_w_c - g_w; alpha_w]`` in the world frame. It needs
  ``R_w_c`` to be compared with (or used as) a camera-frame quantity.

``forward`` is a pure function of ``D`` (no in-place ops on inputs, no
``.item()``), so ``torch.func.vmap(torch.func.jacrev(model))`` works; it runs
in the module's dtype (``model.double()`` for float64).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from enum import Enum

import numpy as np
import torch
from torch import nn

from springgraph.lie_torch import rotation_6d

N_FEATURES = 9
N_OUTPUTS = 6
INPUT_REPRESENTATION = "translation_m+rotation_6d"
GRAVITY_W = (0.0, 0.0, -9.81)


class TargetFrame(str, Enum):
    """Frame of the regression target (DESIGN.md section 5)."""

    CAMERA = "camera"  # normalised: [f_c; alpha_c]
    WORLD = "world"  # direct: [a_w - g_w; alpha_w]


class Activation(str, Enum):
    """Smooth activations only: the estimator differentiates the network."""

    SILU = "silu"
    TANH = "tanh"
    GELU = "gelu"
    SOFTPLUS = "softplus"


_ACTIVATIONS = {
    Activation.SILU: nn.SiLU,
    Activation.TANH: nn.Tanh,
    Activation.GELU: nn.GELU,
    Activation.SOFTPLUS: nn.Softplus,
}


@dataclass(frozen=True)
class Architecture:
    """MLP shape: ``n_in -> hidden x depth -> n_out`` with a smooth activation."""

    hidden: int = 128
    depth: int = 3
    activation: str = Activation.SILU.value
    n_in: int = N_FEATURES
    n_out: int = N_OUTPUTS
    input_representation: str = INPUT_REPRESENTATION

    def to_dict(self) -> dict:
        return asdict(self)


def deformation_features(D: torch.Tensor) -> torch.Tensor:
    """(..., 4, 4) deformation -> (..., 9) features ``[p_b_c (m); rot6d(R_b_c)]``."""
    return torch.cat([D[..., :3, 3], rotation_6d(D[..., :3, :3])], -1)


def deformation_features_np(D: np.ndarray) -> np.ndarray:
    """Numpy twin of :func:`deformation_features` (for statistics)."""
    D = np.asarray(D, dtype=np.float64)
    return np.concatenate([D[..., :3, 3], D[..., :3, 0], D[..., :3, 1]], -1)


class SpringModel(nn.Module):
    """DFN ``N(D)``: standardise features, MLP, de-standardise outputs.

    Attributes besides the weights: ``architecture``, ``target_frame``,
    ``gravity_w`` (m/s^2), ``meta`` (free dict: rig fingerprint, recordings,
    metrics; filled by training / loading).
    """

    def __init__(
        self,
        architecture: Architecture | None = None,
        input_mean: np.ndarray | torch.Tensor | None = None,
        input_std: np.ndarray | torch.Tensor | None = None,
        output_mean: np.ndarray | torch.Tensor | None = None,
        output_std: np.ndarray | torch.Tensor | None = None,
        target_frame: str = TargetFrame.CAMERA.value,
        gravity_w: tuple[float, float, float] = GRAVITY_W,
    ) -> None:
        super().__init__()
        arch = architecture or Architecture()
        self.architecture = arch
        self.target_frame = TargetFrame(target_frame).value
        self.gravity_w = tuple(float(g) for g in gravity_w)
        self.meta: dict = {}
        act = _ACTIVATIONS[Activation(arch.activation)]
        layers: list[nn.Module] = []
        width_in = arch.n_in
        for _ in range(arch.depth):
            layers += [nn.Linear(width_in, arch.hidden), act()]
            width_in = arch.hidden
        layers.append(nn.Linear(width_in, arch.n_out))
        self.mlp = nn.Sequential(*layers)

        def _buf(x, n, fill):
            if x is None:
                return torch.full((n,), fill, dtype=torch.float32)
            return torch.as_tensor(np.asarray(x, dtype=np.float64), dtype=torch.float32).reshape(n)

        self.register_buffer("input_mean", _buf(input_mean, arch.n_in, 0.0))
        self.register_buffer("input_std", _buf(input_std, arch.n_in, 1.0))
        self.register_buffer("output_mean", _buf(output_mean, arch.n_out, 0.0))
        self.register_buffer("output_std", _buf(output_std, arch.n_out, 1.0))

    @property
    def dtype(self) -> torch.dtype:
        return self.input_mean.dtype

    def forward_normalised(self, D: torch.Tensor) -> torch.Tensor:
        """Standardised output (what the loss sees), (..., 6)."""
        x = (deformation_features(D) - self.input_mean) / self.input_std
        return self.mlp(x)

    def forward(self, D: torch.Tensor) -> torch.Tensor:
        """``N(D)``: (..., 4, 4) in the module dtype -> (..., 6) physical units.

        Camera model: ``[f_c (m/s^2); alpha_c (rad/s^2)]``, camera frame.
        """
        return self.forward_normalised(D) * self.output_std + self.output_mean

    def predict(self, D: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """``N(D)`` for (N, 4, 4) or (4, 4) numpy or torch poses.

        Numpy in -> float64 numpy out (no graph). Torch in -> torch out in the
        module dtype, differentiable with respect to ``D``.
        """
        if isinstance(D, torch.Tensor):
            return self.forward(D.to(self.dtype))
        with torch.no_grad():
            y = self.forward(torch.as_tensor(np.asarray(D, dtype=np.float64), dtype=self.dtype))
        return y.detach().cpu().numpy().astype(np.float64)

    def to_camera_frame(self, y: np.ndarray, R_w_c: np.ndarray) -> np.ndarray:
        """Express predictions (N, 6) as ``[f_c; alpha_c]``; world-frame models need ``R_w_c``.

        This is how the direct (world-target) variant is compared with the
        normalised one: both in the camera frame, using the true ``R_w_c``.
        """
        y = np.asarray(y, dtype=np.float64)
        if self.target_frame == TargetFrame.CAMERA.value:
            return y
        return world_to_camera(y, R_w_c)


def world_to_camera(y_w: np.ndarray, R_w_c: np.ndarray) -> np.ndarray:
    """``[R_w_c^T y_lin; R_w_c^T y_ang]`` for (N, 6) world-frame vectors and (N, 3, 3) rotations."""
    Rt = np.swapaxes(np.asarray(R_w_c, dtype=np.float64), -1, -2)
    lin = np.einsum("nij,nj->ni", Rt, y_w[:, :3])
    ang = np.einsum("nij,nj->ni", Rt, y_w[:, 3:])
    return np.concatenate([lin, ang], -1)
