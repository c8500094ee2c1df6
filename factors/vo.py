"""VO factors: camera-spline poses against VO camera poses, with a robust Huber loss.

For a VO pose ``T_vo_c^meas(t_i)`` and the camera spline ``T_vo_c(t)`` over
controls ``C(j..j+k-1)`` (Pose3, VO frame, VO units)::

    r_i = [vee(E - E^T) / 2;  p_vo_c(t_i) - p_meas]      [rad; VO units],   E = R_meas^T R_vo_c(t_i)

(``vee(E - E^T)/2 = sin(theta) axis`` equals ``Log(E)`` to first order and stays
bounded and smooth for gross outliers, where ``Log`` is singular near pi)

whitened by ``sigmas = [sigma_rot x3, sigma_trans x3]`` and wrapped in
``noiseModel.Robust(Huber(k))`` (``k`` in whitened units: a pose whose whitened
norm exceeds ``k`` gets weight ``k / |r|``). One factor per VO pose, so each
outlier is down-weighted on its own.
"""

from __future__ import annotations

import gtsam
import numpy as np
import torch

from springgraph import lie_torch as LT
from springgraph.spline import segment_index
from springgraph.spline_torch import split_spline_eval
from springgraph.trajectory import Trajectory
from springgraph.factors.batch import TorchFactorBatch, VarKind

__all__ = ["vo_batch", "vo_noise_model"]


def vo_noise_model(sigma_rot: float, sigma_trans: float, huber_k: float | None) -> gtsam.noiseModel.Base:
    """Diagonal ``[sigma_rot x3 (rad), sigma_trans x3 (VO units)]``, Huber-robust unless ``huber_k`` is None."""
    base = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_rot] * 3 + [sigma_trans] * 3, dtype=float))
    if huber_k is None:
        return base
    return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(float(huber_k)), base)


def vo_batch(vo: Trajectory, cam_t0: float, cam_dt: float, cam_keys: np.ndarray, order: int = 4) -> TorchFactorBatch:
    """Batch of VO residuals (one per pose of ``vo``, group ``"sample"``); slots ``C(j..j+k-1)``."""
    i, u = segment_index(vo.t, cam_t0, cam_dt, len(cam_keys), order)
    keys = np.asarray(cam_keys)[i[:, None] + np.arange(order)]
    data = dict(u=u, R_meas=vo.rotations, p_meas=vo.positions)

    def fn(X, d):
        T = torch.stack(X, -3)
        R, p = split_spline_eval(T[..., :3, :3], T[..., :3, 3], d["u"], cam_dt, order)[:2]
        E = d["R_meas"].transpose(-1, -2) @ R
        r_rot = 0.5 * LT.vee(E - E.transpose(-1, -2))
        return torch.cat([r_rot, p - d["p_meas"]], -1)

    return TorchFactorBatch(fn, [VarKind.POSE3] * order, keys, data, 6, group="sample")
