"""Priors: the yaw gauge of ``R_w_vo``, an optional scale prior, a white-noise-on-jerk base prior.

- Yaw gauge: rotating the world about gravity (z) changes nothing observable.
  ``r = e_z^T vee(Log(R_w_vo R0^T))`` [rad] (world-frame yaw of ``G(0)``
  relative to ``R0``), sigma ``sigma_yaw``.
- Scale prior: on the log-scale ``S(0)``: ``r = S(0) - log(s0)``, sigma in
  relative units (``sigma_rel = sigma_s / s``).
- Base motion prior (white noise on jerk, the continuous-time Gaussian-process
  view as GTSAM's GP motion factors): for every four consecutive base controls
  ``B(j..j+3)`` (spacing ``h``)::

      r_j = [ d_{j+2} - 2 d_{j+1} + d_j ;  p_{j+3} - 3 p_{j+2} + 3 p_{j+1} - p_j ]

  ``d_j = Log(R_j^T R_{j+1})``. With jerk PSD ``q`` (m^2/s^5 for translation,
  rad^2/s^5 for rotation) a third difference of a thrice-integrated white
  noise has variance ``11/20 q h^5`` (quadratic B-spline kernel), the sigma used.
- Camera-control smoothness (collocation): the same third differences on the camera
  controls ``C(j..j+3)`` themselves (VO frame, VO units), a weak prior that only settles
  the directions neither the VO nor the physics determine (the controls near the ends).
"""

from __future__ import annotations

import gtsam
import numpy as np
import torch

from springgraph import lie_torch as LT
from springgraph.factors.batch import TorchFactorBatch, VarKind
from springgraph.factors.physics import compose_controls

__all__ = ["yaw_prior", "gravity_hold", "scale_prior", "jerk_prior_batch", "control_jerk_batch", "jerk_sigma"]


def yaw_prior(rot_key: int, R0: np.ndarray, sigma_yaw: float = 1e-3) -> tuple[TorchFactorBatch, gtsam.CustomFactor]:
    """Gauge prior fixing the yaw (about world z) of ``R_w_vo`` at ``R0``'s; returns (batch, factor)."""
    data = dict(R0=np.asarray(R0, float)[None])

    def fn(X, d):
        return LT.so3_log(X[0] @ d["R0"].transpose(-1, -2))[:, 2:3]

    batch = TorchFactorBatch(fn, [VarKind.ROT3], np.array([[rot_key]]), data, 1)
    return batch, batch.factors(lambda n: gtsam.noiseModel.Isotropic.Sigma(1, sigma_yaw))[0]


def gravity_hold(rot_key: int, R_w_vo: np.ndarray, sigma_rad: float) -> gtsam.NonlinearFactor:
    """A tight prior holding the alignment ``R_w_vo`` (3, 3) at ``rot_key``: isotropic ``sigma_rad`` [rad] on
    its tangent (gravity, and yaw with it), for re-solves given a gravity."""
    return gtsam.PriorFactorRot3(rot_key, gtsam.Rot3(np.asarray(R_w_vo, float)),
                                 gtsam.noiseModel.Isotropic.Sigma(3, float(sigma_rad)))


def scale_prior(scale_key: int, scale: float, sigma_rel: float) -> gtsam.NonlinearFactor:
    """Known-scale prior ``log s ~ N(log scale, sigma_rel^2)``; ``scale`` in metres per VO unit."""
    return gtsam.PriorFactorVector(scale_key, np.array([np.log(scale)]), gtsam.noiseModel.Isotropic.Sigma(1, sigma_rel))


def jerk_sigma(psd: float, h: float) -> float:
    """Sigma of one third difference of controls for jerk PSD ``psd`` and spacing ``h`` [s]."""
    return float(np.sqrt(11.0 / 20.0 * psd * h**5))


def jerk_prior_batch(base_keys: np.ndarray, anchors: np.ndarray, scale_key: int, rot_key: int) -> TorchFactorBatch:
    """White-noise-on-jerk residuals over consecutive world control quadruples (module docstring), 6 per quadruple.

    Controls are composed from the relative ``B(k)`` and their anchors as in
    :func:`springgraph.factors.physics.compose_controls`; slots ``B(j..j+3), S(0), G(0)``.
    """
    n = len(base_keys) - 3
    keys = np.concatenate([np.stack([np.asarray(base_keys)[j: j + 4] for j in range(n)]),
                           np.full((n, 1), scale_key), np.full((n, 1), rot_key)], 1)
    anc = np.stack([np.asarray(anchors)[j: j + 4] for j in range(n)])

    def fn(X, d):
        return _third_differences(compose_controls(torch.stack(X[:4], -3), d["anc"], X[4], X[5]))

    return TorchFactorBatch(fn, [VarKind.POSE3] * 4 + [VarKind.VECTOR, VarKind.ROT3], keys, dict(anc=anc), 6,
                            group="sample")


def _third_differences(T: torch.Tensor) -> torch.Tensor:
    """``[d_{j+2} - 2 d_{j+1} + d_j; p_{j+3} - 3 p_{j+2} + 3 p_{j+1} - p_j]`` (N, 6) of control quadruples T (N, 4, 4, 4)."""
    R, p = T[..., :3, :3], T[..., :3, 3]
    dR = LT.so3_log(R[:, :-1].transpose(-1, -2) @ R[:, 1:])  # (N, 3, 3)
    return torch.cat([dR[:, 2] - 2 * dR[:, 1] + dR[:, 0], p[:, 3] - 3 * p[:, 2] + 3 * p[:, 1] - p[:, 0]], -1)


def control_jerk_batch(keys: np.ndarray) -> TorchFactorBatch:
    """Third differences (module docstring) of consecutive Pose3 controls ``keys`` as they are (no anchors), 6 per quadruple."""
    n = len(keys) - 3
    qk = np.stack([np.asarray(keys)[j: j + 4] for j in range(n)])

    def fn(X, d):
        return _third_differences(torch.stack(X[:4], -3))

    return TorchFactorBatch(fn, [VarKind.POSE3] * 4, qk, {}, 6, group="sample")
