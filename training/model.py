"""The deformation-force network (DFN): an MLP ``y = N(D)`` or ``y = N(D, xi_D)`` in torch.

Inputs (``Architecture.inputs``):

- ``"D"`` (9 features, the default and the layout of every version-1 model
  file): the deformation ``D = T_w_b^-1 T_w_c`` (camera pose in the base
  frame), (..., 4, 4) -> translation ``p_b_c`` (m) and the continuous 6-D
  representation of ``R_b_c`` (first two columns, Zhou et al. 2019).
- ``"D+rate"`` (15 features): the same 9, then the deformation rate
  ``xi_D = vee(D^-1 dD/dt) = [omega_D (rad/s); v_D (m/s)]`` (..., 6), camera
  frame, tangent order ``[omega, v]``, as defined and computed (numpy and torch)
  by :mod:`springgraph.deformation` (``deformation_twist_np`` /
  ``deformation_twist``). A viscous spring's wrench depends on ``xi_D`` as well
  as on ``D`` (the simulator's ``C6 de/dt`` term), which a D-only network
  cannot represent; ``uses_deformation_rate`` is True for these models and
  ``forward(D)`` without ``xi_D`` raises ``ValueError``. A D-only model ignores
  an ``xi_D`` it is given.

Features are standardised with stored training statistics. Output: 6 numbers
de-standardised with stored statistics into physical units:

- ``target_frame == "camera"`` (the seed's normalisation, the default):
  ``y = [f_c; alpha_c]`` with ``f_c = R_w_c^T (a_w_c - g_w)`` (m/s^2) and
  ``alpha_c`` the camera's angular acceleration in the camera frame (rad/s^2).
- ``target_frame == "world"`` (the un-normalised "direct" variant, only for
  the ablation): ``y = [a_w_c - g_w; alpha_w]`` in the world frame. It needs
  ``R_w_c`` to be compared with (or used as) a camera-frame quantity.

``forward(D, xi_D=None)`` is a pure function of its inputs (no in-place ops,
no ``.item()``), so ``torch.func.vmap(torch.func.jacrev(model, argnums=(0, 1)))``
gives ``dN/dD`` and ``dN/dxi_D``; it runs in the module's dtype
(``model.double()`` for float64). :class:`DeformationForceNet` implements the
:class:`springgraph.models.protocol.SpringModel` protocol (docs/architecture.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum, StrEnum

import numpy as np
import torch
from torch import nn

from springgraph.config import config_to_mapping
from springgraph.constants import G_W
from springgraph.lie import make_T
from springgraph.lie_torch import rotation_6d

N_FEATURES = 9  # features of D
N_RATE_FEATURES = 6  # xi_D [rad/s; m/s]
N_OUTPUTS = 6
INPUT_REPRESENTATION = "translation_m+rotation_6d"
RATE_REPRESENTATION = "translation_m+rotation_6d+deformation_twist"


class TargetFrame(StrEnum):
    """Frame of the regression target (module docstring)."""

    CAMERA = "camera"  # normalised: [f_c; alpha_c]
    WORLD = "world"  # direct: [a_w - g_w; alpha_w]


class Activation(StrEnum):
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


class Inputs(StrEnum):
    """What the network is fed (module docstring)."""

    D = "D"  # deformation only: 9 features
    D_RATE = "D+rate"  # deformation and its rate xi_D: 9 + 6 features


_N_IN = {Inputs.D: N_FEATURES, Inputs.D_RATE: N_FEATURES + N_RATE_FEATURES}
_REPRESENTATION = {Inputs.D: INPUT_REPRESENTATION, Inputs.D_RATE: RATE_REPRESENTATION}


def enum_member(kind: type[Enum], value: object, what: str) -> Enum:
    """``kind(value)``; ``ValueError`` naming ``what`` and the allowed values otherwise."""
    try:
        return kind(value)
    except ValueError:
        raise ValueError(f"{what} must be one of {[m.value for m in kind]}, got {value!r}") from None


@dataclass(frozen=True)
class Architecture:
    """MLP shape: ``n_in -> hidden x depth -> n_out`` with a smooth activation.

    ``inputs``: ``"D"`` (9 features) or ``"D+rate"`` (15: D's, then ``xi_D``);
    ``n_in`` and ``input_representation`` follow from it (not set directly).
    """

    hidden: int = 128
    depth: int = 3
    activation: Activation = Activation.SILU
    n_out: int = N_OUTPUTS
    inputs: Inputs = Inputs.D
    n_in: int = field(init=False)
    input_representation: str = field(init=False)

    def __post_init__(self) -> None:
        kind = enum_member(Inputs, self.inputs, "inputs")
        object.__setattr__(self, "activation", enum_member(Activation, self.activation, "activation"))
        object.__setattr__(self, "inputs", kind)
        object.__setattr__(self, "n_in", _N_IN[kind])
        object.__setattr__(self, "input_representation", _REPRESENTATION[kind])

    @property
    def uses_deformation_rate(self) -> bool:
        return self.inputs is Inputs.D_RATE

    def to_dict(self) -> dict:
        """Plain-data mapping (``Enum`` fields as their values), as stored in model files."""
        return config_to_mapping(self)


def deformation_features(D: torch.Tensor) -> torch.Tensor:
    """(..., 4, 4) deformation -> (..., 9) features ``[p_b_c (m); rot6d(R_b_c)]``."""
    return torch.cat([D[..., :3, 3], rotation_6d(D[..., :3, :3])], -1)


def deformation_features_np(D: np.ndarray) -> np.ndarray:
    """Numpy twin of :func:`deformation_features` (for statistics)."""
    D = np.asarray(D, dtype=np.float64)
    return np.concatenate([D[..., :3, 3], D[..., :3, 0], D[..., :3, 1]], -1)


_NEEDS_RATE = "this spring model (inputs 'D+rate') needs the deformation rate xi_D (..., 6) [rad/s; m/s]"


def _check_rate_shape(D_shape, xi_shape) -> None:
    if tuple(xi_shape[-1:]) != (N_RATE_FEATURES,) or tuple(xi_shape[:-1]) != tuple(D_shape[:-2]):
        raise ValueError(
            f"xi_D must have shape D.shape[:-2] + (6,) = {tuple(D_shape[:-2]) + (6,)}, got {tuple(xi_shape)}"
        )


def input_features(D: torch.Tensor, xi_D: torch.Tensor | None, inputs: str) -> torch.Tensor:
    """Network features (un-standardised) for ``inputs`` "D" (..., 9) or "D+rate" (..., 15)."""
    f = deformation_features(D)
    if Inputs(inputs) is Inputs.D:
        return f
    if xi_D is None:
        raise ValueError(_NEEDS_RATE)
    _check_rate_shape(D.shape, xi_D.shape)
    return torch.cat([f, xi_D], -1)


def input_features_np(D: np.ndarray, xi_D: np.ndarray | None, inputs: str) -> np.ndarray:
    """Numpy twin of :func:`input_features` (for statistics and training arrays)."""
    f = deformation_features_np(D)
    if Inputs(inputs) is Inputs.D:
        return f
    if xi_D is None:
        raise ValueError(_NEEDS_RATE)
    xi_D = np.asarray(xi_D, dtype=np.float64)
    _check_rate_shape(np.shape(D), xi_D.shape)
    return np.concatenate([f, xi_D], -1)


class DeformationForceNet(nn.Module):
    """DFN ``N(D)`` or ``N(D, xi_D)``: standardise features, MLP, de-standardise outputs.

    A :class:`springgraph.models.protocol.SpringModel`. Attributes besides the
    weights: ``architecture``, ``target_frame``, ``gravity_w`` (m/s^2, world
    frame, the gravity its targets were defined with), ``meta`` (free dict: rig
    fingerprint, recordings, metrics; filled by training / loading).
    """

    def __init__(
        self,
        architecture: Architecture | None = None,
        input_mean: np.ndarray | torch.Tensor | None = None,
        input_std: np.ndarray | torch.Tensor | None = None,
        output_mean: np.ndarray | torch.Tensor | None = None,
        output_std: np.ndarray | torch.Tensor | None = None,
        target_frame: TargetFrame | str = TargetFrame.CAMERA,
        gravity_w: tuple[float, float, float] = G_W,
    ) -> None:
        super().__init__()
        arch = architecture or Architecture()
        self.architecture = arch
        self.target_frame = TargetFrame(target_frame)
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
        """Floating dtype of the weights and buffers (inputs are cast to it)."""
        return self.input_mean.dtype

    @property
    def gravity(self) -> float:
        """Gravity magnitude (m/s^2) of the targets: ``|gravity_w|`` (the model file's metadata)."""
        return float(np.linalg.norm(self.gravity_w))

    @property
    def inputs(self) -> Inputs:
        """``"D"`` or ``"D+rate"`` (module docstring)."""
        return self.architecture.inputs

    @property
    def uses_deformation_rate(self) -> bool:
        """True if the model takes ``xi_D`` (``inputs == "D+rate"``): call ``model(D, xi_D)``."""
        return self.architecture.uses_deformation_rate

    def nominal_deflection(self) -> np.ndarray:
        """The deformation ``D`` (4, 4) at the mean training input.

        ``p_b_c`` is the mean translation feature; ``R_b_c`` the Gram-Schmidt
        orthonormalisation of the mean 6-D rotation features.
        """
        m = self.input_mean.detach().cpu().numpy().astype(float).reshape(-1)[:N_FEATURES]
        a, b = m[3:6], m[6:9]
        x = a / np.linalg.norm(a)
        y = b - x * (x @ b)
        y /= np.linalg.norm(y)
        return make_T(np.stack([x, y, np.cross(x, y)], 1), m[:3])

    def forward_normalised(self, D: torch.Tensor, xi_D: torch.Tensor | None = None) -> torch.Tensor:
        """Standardised output (what the loss sees), (..., 6)."""
        x = (input_features(D, xi_D, self.architecture.inputs) - self.input_mean) / self.input_std
        return self.mlp(x)

    def forward(self, D: torch.Tensor, xi_D: torch.Tensor | None = None) -> torch.Tensor:
        """``N(D[, xi_D])``: (..., 4, 4) [and (..., 6) rad/s; m/s] in the module dtype -> (..., 6) physical units.

        Camera model: ``[f_c (m/s^2); alpha_c (rad/s^2)]``, camera frame.
        ``xi_D`` is required for ``"D+rate"`` models (``ValueError`` without
        it) and ignored by D-only models.
        """
        return self.forward_normalised(D, xi_D) * self.output_std + self.output_mean

    def predict(
        self, D: np.ndarray | torch.Tensor, xi_D: np.ndarray | torch.Tensor | None = None
    ) -> np.ndarray | torch.Tensor:
        """``N(D[, xi_D])`` for (N, 4, 4) or (4, 4) numpy or torch poses [and (N, 6) or (6,) rates].

        Numpy in -> float64 numpy out (no graph). Torch in -> torch out in the
        module dtype, differentiable with respect to ``D`` and ``xi_D``.
        """
        if not self.uses_deformation_rate:
            xi_D = None
        if isinstance(D, torch.Tensor):
            xi_t = None if xi_D is None else torch.as_tensor(xi_D).to(self.dtype)
            return self.forward(D.to(self.dtype), xi_t)
        with torch.no_grad():
            D_t = torch.as_tensor(np.asarray(D, dtype=np.float64), dtype=self.dtype)
            xi_t = None
            if xi_D is not None:
                xi_np = xi_D.detach().cpu().numpy() if isinstance(xi_D, torch.Tensor) else xi_D
                xi_t = torch.as_tensor(np.asarray(xi_np, dtype=np.float64), dtype=self.dtype)
            y = self.forward(D_t, xi_t)
        return y.detach().cpu().numpy().astype(np.float64)

    def to_camera_frame(self, y: np.ndarray, R_w_c: np.ndarray) -> np.ndarray:
        """Express predictions (N, 6) as ``[f_c; alpha_c]``; world-frame models need ``R_w_c``.

        This is how the direct (world-target) variant is compared with the
        normalised one: both in the camera frame, using the true ``R_w_c``.
        """
        y = np.asarray(y, dtype=np.float64)
        if self.target_frame is TargetFrame.CAMERA:
            return y
        return world_to_camera(y, R_w_c)


def world_to_camera(y_w: np.ndarray, R_w_c: np.ndarray) -> np.ndarray:
    """``[R_w_c^T y_lin; R_w_c^T y_ang]`` for (N, 6) world-frame vectors and (N, 3, 3) rotations."""
    Rt = np.swapaxes(np.asarray(R_w_c, dtype=np.float64), -1, -2)
    lin = np.einsum("nij,nj->ni", Rt, y_w[:, :3])
    ang = np.einsum("nij,nj->ni", Rt, y_w[:, 3:])
    return np.concatenate([lin, ang], -1)
