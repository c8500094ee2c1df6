"""What goes into the estimator's factor graph (:class:`GraphSpec`) and the one function that builds it.

Order of the factors: physics (one per run of samples with the same keys), VO (joint formulation only), base
jerk prior, camera-control smoothness (collocation only), yaw gauge prior on ``R_w_vo``,
known-scale prior, extra (user) factors. Keys: :mod:`springgraph.factors`.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from springgraph.estimator.config import FactorGrouping, SolveConfig
from springgraph.factors import G, S
from springgraph.factors.batch import TorchFactorBatch
from springgraph.factors.priors import jerk_sigma, scale_prior, yaw_prior
from springgraph.factors.sample_robust import sample_robust_factors
from springgraph.factors.vo import vo_noise_model

__all__ = ["GraphSpec", "build_graph", "physics_factors", "physics_noise"]


@dataclass(frozen=True, eq=False)
class GraphSpec:
    """Everything that goes into the graph (:func:`build_graph`), in its order.

    ``physics``: the physics batch (whitened by ``whitening`` (N, 6, 6) when that is set:
    ``physics_noise: deflection``, unit noise then; else ``physics_sigmas`` (m/s^2, rad/s^2));
    ``vo``: the VO batch (joint formulation) with ``vo_sigmas`` (rad, VO units); ``jerk``: the
    base jerk prior batch, its PSDs ``jerk_psds`` (translation, rotation; the config's numbers, or the
    per-solve estimates of ``"auto"``); ``yaw_R0``: the ``R_w_vo`` whose yaw the gauge prior holds;
    ``extra_factors``: user factors, last. ``config`` supplies the Huber thresholds, the prior
    sigmas and the scale prior; ``base_dt`` [s] the jerk prior's spacing.
    """

    config: SolveConfig
    physics: TorchFactorBatch
    vo: TorchFactorBatch | None
    jerk: TorchFactorBatch | None
    physics_sigmas: tuple[float, float]
    whitening: np.ndarray | None
    vo_sigmas: tuple[float, float]
    base_dt: float
    yaw_R0: np.ndarray
    jerk_psds: tuple[float | None, float | None] = (None, None)  # (m^2/s^5, rad^2/s^5); None: that channel free
    camera_jerk: TorchFactorBatch | None = None  # collocation: weak smoothness of the camera controls
    camera_jerk_sigmas: tuple[float, float] = (1.0, 1.0)  # (rad, VO units) per third difference
    extra_factors: tuple[gtsam.NonlinearFactor, ...] = ()


def physics_noise(cfg: SolveConfig, sigmas: tuple[float, float], n: int, whitened: bool = False) -> gtsam.noiseModel.Base:
    """Noise model of a physics factor of ``n`` samples: sigmas ``(m/s^2, rad/s^2)`` per sample (unit noise when
    the residual is ``whitened``), in ``Robust(Huber(physics_huber_k))`` unless that is null."""
    if whitened:
        base = gtsam.noiseModel.Unit.Create(6 * n)
    else:
        sl, sa = sigmas
        base = gtsam.noiseModel.Diagonal.Sigmas(np.tile([sl] * 3 + [sa] * 3, n))
    if cfg.physics_huber_k is None:
        return base
    return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(cfg.physics_huber_k), base)


def physics_factors(spec: GraphSpec) -> list[gtsam.CustomFactor]:
    """The physics factors of ``spec``, one per factor range of its batch (a run of samples with the same keys).

    ``factor_grouping: sample``: each sample's own Huber, applied inside the factor with GTSAM's numbers
    (:mod:`springgraph.factors.sample_robust`: the cost and the linear system of one ``Robust`` factor per
    sample, fewer Python callbacks); ``run``: :func:`physics_noise` on the factor's whole residual.
    """
    cfg = spec.config
    whitened = spec.whitening is not None
    if cfg.factor_grouping is FactorGrouping.SAMPLE:
        sl, sa = spec.physics_sigmas
        sigmas = None if whitened else np.array([sl] * 3 + [sa] * 3)
        return sample_robust_factors(spec.physics, sigmas, cfg.physics_huber_k)
    return spec.physics.factors(lambda n: physics_noise(cfg, spec.physics_sigmas, n, whitened))


def build_graph(spec: GraphSpec) -> gtsam.NonlinearFactorGraph:
    """The factor graph of ``spec``: physics, VO (joint), jerk prior, yaw gauge, scale prior, extra factors."""
    cfg = spec.config
    g = gtsam.NonlinearFactorGraph()
    for f in physics_factors(spec):
        g.add(f)
    if spec.vo is not None:
        sr, st = spec.vo_sigmas
        for f in spec.vo.factors(lambda n: vo_noise_model(sr, st, cfg.huber_k)):
            g.add(f)
    if spec.jerk is not None:
        h = spec.base_dt
        q_tr, q_rot = spec.jerk_psds
        s_rot = jerk_sigma(q_rot, h) if q_rot else 1e3
        s_tr = jerk_sigma(q_tr, h) if q_tr else 1e3
        for f in spec.jerk.factors(lambda n: gtsam.noiseModel.Diagonal.Sigmas(np.array([s_rot] * 3 + [s_tr] * 3))):
            g.add(f)
    if spec.camera_jerk is not None:
        sr, st = spec.camera_jerk_sigmas
        for f in spec.camera_jerk.factors(lambda n: gtsam.noiseModel.Diagonal.Sigmas(np.array([sr] * 3 + [st] * 3))):
            g.add(f)
    _, f_yaw = yaw_prior(G(0), spec.yaw_R0, cfg.yaw_sigma)
    g.add(f_yaw)
    if cfg.scale_prior is not None:
        g.add(scale_prior(S(0), cfg.scale_prior, cfg.scale_prior_sigma_rel))
    for f in spec.extra_factors:
        g.add(f)
    return g
