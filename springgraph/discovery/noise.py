"""Measurement-noise model of the discovery residual: mocap noise estimated from a recording, and its response.

Mocap noise model: white, independent per sample, on both streams (base and camera),
as the simulator writes it (:func:`springgraph.simulator.simulate`):
``p_meas = p + n_p`` (world frame, ``n_p ~ N(0, sigma_p^2 I)`` [m]) and
``R_meas = R Exp(n_r)`` (body frame, ``n_r ~ N(0, sigma_r^2 I)`` [rad]).

Estimate (:func:`mocap_noise_sigma`): at mocap rates (hundreds of Hz) the k-th
difference of a smooth trajectory is far below that of white noise, so

    sigma_p = 1.4826 MAD(Delta^4 p) / sqrt(C(8, 4))                         [m]
    sigma_r = 1.4826 MAD(Delta^3 Log(R_i^T R_{i+1})) / sqrt(C(8, 4))       [rad]

(the increments ``Log(R_i^T R_{i+1}) ~ omega h + n_{i+1} - n_i``; the median makes
it robust to jerks: footfalls, taps).

Noise response (:func:`noise_residuals`): the residual of the fitted model on a
recording with *fresh* noise of those sigmas added, minus its residual on the
recording as measured. The pipeline (spline fit, differentiation, filter, equation
error) is nearly linear in small noise, so this difference is a draw of the noise
part of the residual, with the recording's own motion, band and metric.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from math import comb

import numpy as np

from springgraph.discovery.data import RecordingKinematics, prepare_recording
from springgraph.discovery.greybox import GreyBoxModel
from springgraph.lie import so3_exp, so3_log
from springgraph.trajectory import Trajectory

_MAD_TO_SIGMA = 1.4826
_ORDER = 4


@dataclass(frozen=True)
class MocapNoise:
    """White mocap noise sigmas of one stream: ``position_m`` [m], ``rotation_rad`` [rad]."""

    position_m: float
    rotation_rad: float

    def to_dict(self) -> dict:
        return {"position_m": self.position_m, "rotation_deg": float(np.degrees(self.rotation_rad))}


def _robust_sigma(d: np.ndarray) -> float:
    """``1.4826 MAD`` of the entries of ``d``, divided by the white-noise gain ``sqrt(C(2k, k))`` of a k-th difference."""
    dev = np.abs(d - np.median(d, axis=0))
    return float(_MAD_TO_SIGMA * np.median(dev) / np.sqrt(comb(2 * _ORDER, _ORDER)))


def mocap_noise_sigma(traj: Trajectory) -> MocapNoise:
    """Robust white-noise sigmas of a pose stream from its 4th differences (module docstring)."""
    p = traj.T[:, :3, 3]
    R = traj.T[:, :3, :3]
    inc = so3_log(np.einsum("nji,njk->nik", R[:-1], R[1:]))  # Log(R_i^T R_{i+1}) (N-1, 3)
    return MocapNoise(_robust_sigma(np.diff(p, n=_ORDER, axis=0)), _robust_sigma(np.diff(inc, n=_ORDER - 1, axis=0)))


def add_noise(traj: Trajectory, noise: MocapNoise, rng: np.random.Generator) -> Trajectory:
    """``traj`` with fresh white noise: position world-additive, rotation right-multiplied ``R Exp(n_r)``."""
    T = traj.T.copy()
    n = len(T)
    T[:, :3, :3] = T[:, :3, :3] @ so3_exp(rng.normal(0.0, noise.rotation_rad, size=(n, 3)))
    T[:, :3, 3] = T[:, :3, 3] + rng.normal(0.0, noise.position_m, size=(n, 3))
    return Trajectory(traj.t, T, traj.name)


def recording_noise(rec: RecordingKinematics) -> tuple[MocapNoise, MocapNoise]:
    """``(base, camera)`` noise estimates of a recording's measured streams."""
    return mocap_noise_sigma(rec.base_traj), mocap_noise_sigma(rec.camera_traj)


def noise_residuals(
    model: GreyBoxModel, x: np.ndarray, recs: Sequence[RecordingKinematics], g_w: np.ndarray,
    n_rep: int = 3, seed: int = 0, noise: Sequence[tuple[MocapNoise, MocapNoise]] | None = None,
) -> list[list[np.ndarray]]:
    """``n_rep`` draws of the noise part of the residual (N_i, 6) per recording (``[rep][rec]``), same units as
    :meth:`GreyBoxModel.residuals` (m/s^2, rad/s^2).

    ``noise``: per recording ``(base, camera)`` sigmas (default: :func:`recording_noise`).
    """
    rng = np.random.default_rng([int(seed), 17])
    noise = [recording_noise(r) for r in recs] if noise is None else list(noise)
    r0 = model.residuals(recs, x)
    out: list[list[np.ndarray]] = []
    for _ in range(int(n_rep)):
        reps = []
        for rec, (nb, nc), res in zip(recs, noise, r0):
            noisy = prepare_recording(add_noise(rec.base_traj, nb, rng), add_noise(rec.camera_traj, nc, rng),
                                      g_w, rec.cfg, name=rec.name)
            reps.append(model.residuals([noisy], x)[0] - res)
        out.append(reps)
    return out
