"""The estimator: one GTSAM factor graph for metric scale, gravity and the base trajectory.

Steps (:class:`SpringProblem`, keys in :mod:`springgraph.factors`):

1. Camera spline ``T_vo_c(t)`` fitted to the VO poses with Huber VO factors
   (stage one of the seed's two-stage formulation; in the joint variant its
   controls ``C(j)`` stay variables of the main graph with their VO factors).
2. Physics factors (:mod:`springgraph.factors.physics`) at the VO timestamps
   (one per sample by default, so the physics Huber loss acts per sample; or
   one per spline segment), all evaluated in one batched torch call per
   linearisation. Base controls are relative to camera anchors (see
   :mod:`springgraph.factors.physics`), which keeps scale and gravity movable.
3. Priors: yaw gauge of ``R_w_vo``; optional scale prior; optional
   white-noise-on-jerk base prior; any factor the user adds
   (:meth:`SpringProblem.add_factor`).
4. Initialisation without the answer (:mod:`springgraph.initialisation`):
   gravity from a grid of directions scored by how smooth the base implied by
   inverting the spring model is (quasi-static), scale over decades, several
   LM starts, the lowest cost kept.
5. Levenberg-Marquardt (:mod:`springgraph.lm`, GTSAM semantics).
6. Noise re-estimation (variance components of the physics residual) and a
   second solve; ``gtsam.Marginals`` for scale and gravity, inflated by the
   residuals' integrated autocorrelation time (samples of a spline fit are
   not independent).

Outputs (:class:`SolveResult`): base and camera trajectories (world frame,
metres) at the VO timestamps, ``scale`` [m per VO unit], ``R_w_vo``,
``gravity_vo`` (unit vector in the VO frame), their sigmas, cost, iterations,
convergence, knot spacings and warnings.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any, Callable

import gtsam
import numpy as np
import torch
from torch import nn

from springgraph.errors import ConfigError, EstimationError
from springgraph.factors import B, C, G, S
from springgraph.factors.physics import (
    compose_controls_np,
    physics_batch_joint,
    physics_batch_two_stage,
    relative_controls_np,
)
from springgraph.factors.priors import jerk_prior_batch, jerk_sigma, scale_prior, yaw_prior
from springgraph.factors.vo import vo_batch, vo_noise_model
from springgraph.jsonable import to_jsonable
from springgraph.lie import so3_exp, so3_log
from springgraph.lm import LMParams, LMReport, levenberg_marquardt
from springgraph.observability import (
    GRAVITY_SIGMA_WARN_DEG,
    SCALE_REL_SIGMA_WARN,
    observability_warnings,
    scale_gravity_sigmas,
)
from springgraph.spline import SplitPoseSpline, fit_pose_spline
from springgraph.trajectory import Trajectory

__all__ = ["Formulation", "SolveConfig", "SolveResult", "SpringProblem", "solve", "fit_camera_spline",
           "choose_base_knot_spacing", "choose_camera_smoothing"]


class Formulation(str, Enum):
    """Graph formulation."""

    TWO_STAGE = "two_stage"  # camera spline fitted to VO first (the seed's), then physics
    JOINT = "joint"  # camera-spline controls and VO factors in the physics graph


@dataclass
class SolveConfig:
    """Estimator settings (``configs/solve.yaml``); units in the comments."""

    formulation: str = Formulation.TWO_STAGE.value
    order: int = 6  # base spline order (6 quintic; 4 cubic); measured in configs/solve.yaml
    camera_order: int = 4  # camera spline order (fitted to VO)
    base_knot_spacing: float | None = None  # s; None: chosen from the spring modes (choose_base_knot_spacing)
    base_knot_factor: float = 0.30  # dt_b = factor / f_mode_min (upright equilibrium) when chosen from data (0.2 s on the default rig)
    base_knot_factor_noisy: float = 0.45  # the same when the VO is visibly noisy (GCV smooths the camera spline): 0.3 s
    knot_systematic: bool = True  # re-solve at knot_systematic_ratio x the spacing; the change is a systematic sigma
    knot_systematic_ratio: float = 1.25
    gravity_profile: bool = False  # gravity sigma from the profile likelihood (5 or more extra LM solves), never below the marginal
    gravity_profile_iterations: int = 30
    camera_knot_spacing: float | None = None  # s; None: the VO frame interval (median), see SpringProblem
    camera_smoothing: float | str | None = "auto"  # lambda (VO-units^0 ratio); "auto": GCV (choose_camera_smoothing); None/0: off
    camera_smoothing_factor: float = 1.0  # multiplies the chosen lambda
    camera_smoothing_per_channel: bool = True  # "auto": GCV's own lambda for rotation and for position
    huber_k: float | None = 1.345  # VO Huber threshold in whitened units; None: plain Gaussian
    vo_sigma_rot: float | None = None  # rad; None: estimated robustly from the stage-one residuals
    vo_sigma_trans: float | None = None  # VO units; None: estimated
    physics_huber_k: float | None = 1.345  # Huber on each physics factor (whitened units); None: Gaussian
    physics_sigma_lin: float = 0.3  # m/s^2 (initial; re-estimated when reweight)
    physics_sigma_ang: float = 3.0  # rad/s^2
    physics_noise: str = "diagonal"  # "diagonal" (sigmas above) or "deflection" (Sigma_i = J Sigma_D J^T + diag, per sample)
    deflection_sigma_rot: float = 1e-3  # rad, Sigma_D rotation part (base misfit / deflection uncertainty)
    deflection_sigma_trans: float = 2e-4  # m, Sigma_D translation part
    reweight: bool = True  # re-estimate physics sigmas from residuals and re-solve
    correlation_inflation: bool = True  # inflate marginals by the residual autocorrelation time
    jerk_psd_trans: float | None = None  # m^2/s^5; white-noise-on-jerk base prior (None: off)
    jerk_psd_rot: float | None = None  # rad^2/s^5
    scale_prior: float | None = None  # m per VO unit (None: off)
    scale_prior_sigma_rel: float = 0.01
    yaw_sigma: float = 1e-3  # rad, gauge prior on R_w_vo's yaw
    scale_min: float = 1e-3  # scale search range, m per VO unit
    scale_max: float = 1e3
    scale_grid: int = 13  # log-spaced scale candidates scored before the LM starts
    n_starts: int = 2  # LM starts (best scale candidates, at least a factor 3 apart)
    start_iterations: int = 6
    gravity_candidates: int = 24  # directions on the sphere for the gravity search
    init_rate_hz: float = 10.0  # sample rate of the initialisation scores
    max_iterations: int = 100
    backend: str = "python"  # "python" LM loop or "gtsam" C++ LevenbergMarquardtOptimizer
    factor_grouping: str = "sample"  # "sample" (one physics factor per sample: per-sample Huber) or "run" (per segment)
    edge_trim: float = 0.1  # s dropped at both ends (spline end effects)
    scale_rel_warn: float = SCALE_REL_SIGMA_WARN
    gravity_warn_deg: float = GRAVITY_SIGMA_WARN_DEG

    @classmethod
    def from_dict(cls, d: dict | None) -> "SolveConfig":
        d = dict(d or {})
        names = set(cls.__dataclass_fields__)
        bad = sorted(set(d) - names)
        if bad:
            raise ConfigError(f"unknown solve option(s): {', '.join(bad)}")
        cfg = cls(**d)
        try:
            Formulation(cfg.formulation)
        except ValueError:
            raise ConfigError(f"formulation must be one of {[f.value for f in Formulation]}, got {cfg.formulation!r}")
        if cfg.backend not in ("python", "gtsam"):
            raise ConfigError(f"backend must be 'python' or 'gtsam', got {cfg.backend!r}")
        if cfg.physics_noise not in ("diagonal", "deflection"):
            raise ConfigError(f"physics_noise must be 'diagonal' or 'deflection', got {cfg.physics_noise!r}")
        if cfg.factor_grouping not in ("run", "sample"):
            raise ConfigError(f"factor_grouping must be 'run' or 'sample', got {cfg.factor_grouping!r}")
        return cfg

    @classmethod
    def from_yaml(cls, path: str | Path) -> "SolveConfig":
        import yaml

        try:
            d = yaml.safe_load(Path(path).read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise ConfigError(f"{path}: {exc}") from exc
        if not isinstance(d, dict):
            raise ConfigError(f"{path}: expected a mapping of solve options")
        return cls.from_dict(d)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class SolveResult:
    """Everything the estimator reports. Frames: world ``w`` gravity-aligned (z up), VO frame ``vo``."""

    base: Trajectory  # T_w_b at the VO timestamps [m]
    camera: Trajectory  # T_w_c at the VO timestamps [m]
    scale: float  # m per VO unit
    scale_sigma: float  # m per VO unit, 1 sigma
    R_w_vo: np.ndarray  # (3, 3)
    gravity_vo: np.ndarray  # (3,) unit, direction of gravity in the VO frame
    gravity_sigma_deg: float  # deg, 1 sigma (observability module)
    cost: float  # final graph error (1/2 sum of squared whitened residuals, robust)
    iterations: int
    converged: bool
    warnings: list[str]
    knot_spacing: float  # base spline knot spacing [s]
    camera_knot_spacing: float  # s
    formulation: str
    sigma_inflation: float = 1.0  # sqrt(autocorrelation time) applied to the marginals
    physics_sigmas: tuple[float, float] = (0.0, 0.0)  # (m/s^2, rad/s^2) after re-estimation
    vo_sigmas: tuple[float, float] = (0.0, 0.0)  # (rad, VO units)
    timings: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    residual_t: np.ndarray | None = None  # (N,) s, physics sample times
    physics_residuals: np.ndarray | None = None  # (N, 6) [m/s^2, rad/s^2]
    vo_residuals: np.ndarray | None = None  # (M, 6) [rad, VO units] at the VO timestamps

    def to_dict(self) -> dict:
        """JSON-ready summary with stable field names (no trajectories or residual arrays)."""
        return dict(
            scale=float(self.scale), scale_sigma=float(self.scale_sigma),
            R_w_vo=np.asarray(self.R_w_vo).tolist(), gravity_vo=np.asarray(self.gravity_vo).tolist(),
            gravity_sigma_deg=float(self.gravity_sigma_deg), cost=float(self.cost),
            iterations=int(self.iterations), converged=bool(self.converged), warnings=list(self.warnings),
            knot_spacing=float(self.knot_spacing), camera_knot_spacing=float(self.camera_knot_spacing),
            formulation=self.formulation, sigma_inflation=float(self.sigma_inflation),
            physics_sigmas=[float(x) for x in self.physics_sigmas], vo_sigmas=[float(x) for x in self.vo_sigmas],
            timings={k: float(v) for k, v in self.timings.items()}, info=to_jsonable(self.info),
        )


def _robust_sigma(x: np.ndarray, floor: float = 1e-9) -> float:
    """1.4826 * median absolute value (zero-mean residuals), at least ``floor``."""
    return max(1.4826 * float(np.median(np.abs(x))), floor)


def _coarse_inliers(vo: Trajectory, k: float = 10.0) -> np.ndarray:
    """Mask of VO poses consistent with their neighbours; for the initial fit only.

    Deviation of each pose from the midpoint of its two neighbours (position,
    and rotation angle to the neighbours' midpoint); a pose is an outlier when
    its deviation exceeds ``k`` times the median deviation and is a local maximum.
    """
    n = len(vo)
    if n < 7:
        return np.ones(n, bool)
    p = vo.positions
    R = vo.rotations
    dev_p = np.zeros(n)
    dev_p[1:-1] = np.linalg.norm(p[1:-1] - 0.5 * (p[:-2] + p[2:]), axis=1)
    d = so3_log(np.swapaxes(R[:-2], -1, -2) @ R[2:])  # R_{i-1}^T R_{i+1}
    mid = R[:-2] @ so3_exp(0.5 * d)
    dev_r = np.zeros(n)
    dev_r[1:-1] = np.linalg.norm(so3_log(np.swapaxes(mid, -1, -2) @ R[1:-1]), axis=1)
    bad = np.zeros(n, bool)
    for dev in (dev_p, dev_r):
        thr = k * max(float(np.median(dev[1:-1])), 1e-12)
        loc = np.ones(n, bool)
        loc[1:] &= dev[1:] >= dev[:-1]
        loc[:-1] &= dev[:-1] >= dev[1:]
        bad |= (dev > thr) & loc
    # the end poses: compare with the extrapolation of the next two
    for i, j, l in ((0, 1, 2), (n - 1, n - 2, n - 3)):
        e = np.linalg.norm(p[i] - (2 * p[j] - p[l]))
        bad[i] |= e > 2 * k * max(float(np.median(dev_p[1:-1])), 1e-12)
    return ~bad


def _cleaned(vo: Trajectory, mask: np.ndarray) -> Trajectory:
    """Outliers replaced by the nearest inlier pose (keeps the timestamps)."""
    if mask.all() or not mask.any():
        return vo
    idx = np.nonzero(mask)[0]
    j = np.searchsorted(idx, np.arange(len(vo)))
    j0 = idx[np.clip(j - 1, 0, len(idx) - 1)]
    j1 = idx[np.clip(j, 0, len(idx) - 1)]
    near = np.where(np.abs(j0 - np.arange(len(vo))) <= np.abs(j1 - np.arange(len(vo))), j0, j1)
    near[mask] = np.nonzero(mask)[0]
    return Trajectory(vo.t, vo.T[near], vo.name)


def _spline_values(spline: SplitPoseSpline, keyfn: Callable[[int], int]) -> gtsam.Values:
    v = gtsam.Values()
    for j, T in enumerate(spline.T_ctrl):
        v.insert(keyfn(j), gtsam.Pose3(T))
    return v


def _spline_from_values(values: gtsam.Values, keyfn, K: int, t0: float, dt: float, order: int) -> SplitPoseSpline:
    T = np.stack([values.atPose3(keyfn(j)).matrix() for j in range(K)])
    return SplitPoseSpline(t0, dt, T[:, :3, :3], T[:, :3, 3], order)


def _vo_residuals(spline: SplitPoseSpline, vo: Trajectory) -> np.ndarray:
    """(N, 6) [rad (chordal), VO units] residuals of the spline at the VO poses (factors.vo convention)."""
    T = spline.pose(vo.t)
    E = np.swapaxes(vo.rotations, -1, -2) @ T[:, :3, :3]
    r_rot = 0.5 * np.stack([E[:, 2, 1] - E[:, 1, 2], E[:, 0, 2] - E[:, 2, 0], E[:, 1, 0] - E[:, 0, 1]], 1)
    return np.concatenate([r_rot, T[:, :3, 3] - vo.positions], 1)


def _diff3_sigma(x: np.ndarray) -> float:
    """White-noise sigma per component from third differences (var = 20 sigma^2), robust (MAD)."""
    if len(x) < 8:
        return 1e-9
    return _robust_sigma(np.diff(x, 3, axis=0)) / np.sqrt(20.0)


def _unwrapped_rotvec(R: np.ndarray) -> np.ndarray:
    """(N, 3) rad: cumulative sum of the body-frame increments ``Log(R_i^T R_{i+1})`` (for smoothing selection)."""
    inc = so3_log(np.swapaxes(R[:-1], -1, -2) @ R[1:])
    return np.concatenate([np.zeros((1, 3)), np.cumsum(inc, 0)], 0)


def choose_camera_smoothing(vo: Trajectory, dt: float, order: int = 4, grid: np.ndarray | None = None,
                            max_samples: int = 600) -> tuple[float, dict]:
    """Smoothing weight ``lambda`` of the camera spline by generalized cross-validation (GCV).

    The camera spline minimises ``sum |B P - y|^2 + lambda |D2 P|^2`` (positions, VO
    units; rotations alike on the rotation increments, see
    :func:`springgraph.spline.fit_pose_spline`): a smoothing spline whose
    penalty is a discrete acceleration prior, i.e. the MMSE estimate of the
    trajectory under that prior with ``lambda = sigma_noise^2 / sigma_prior^2``. GCV
    estimates that ratio from the data (no noise level needed); the MMSE
    estimate of a linear functional is the functional of the MMSE estimate, so
    the same ``lambda`` serves the accelerations that stage two uses. Scored on
    the positions and on the unwrapped rotation vectors (coarse outliers
    replaced by neighbours), ``GCV = N RSS / (N - tr H)^2`` each. Returns the
    ``lambda`` minimising the sum of both scores (each normalised by its minimum)
    and, in ``info``, each channel's own minimiser ``lambda_rot``, ``lambda_pos``
    (what the estimator uses by default: one shared weight is set by the cleaner
    channel and leaves the noisier one unsmoothed). At most ``max_samples``
    central VO poses are used. Returns ``(lambda, info)``.
    """
    from springgraph.spline import _basis_matrix, _second_difference, cumulative_basis, segment_index

    grid = np.logspace(-4, 3, 29) if grid is None else np.asarray(grid, float)
    v = _cleaned(vo, _coarse_inliers(vo))
    n = len(v)
    if n > max_samples:
        a = (n - max_samples) // 2
        v = v.subset(np.arange(a, a + max_samples))
    t = v.t
    t0 = float(t[0])
    K = max(1, int(np.ceil((t[-1] - t0) / dt - 1e-9))) + order - 1
    i, u = segment_index(t, t0, dt, K, order)
    lam_b = cumulative_basis(u, order, dt)[0]
    B = _basis_matrix(i, lam_b, K).toarray()
    D2 = _second_difference(K).toarray()
    BtB, DtD = B.T @ B, D2.T @ D2
    N = len(t)
    ys = dict(pos=v.positions - v.positions.mean(0), rot=_unwrapped_rotvec(v.rotations))
    scores = {k: np.full(len(grid), np.inf) for k in ys}
    for g, lam in enumerate(grid):
        M = BtB + lam * DtD + 1e-10 * np.eye(K)
        try:
            S = np.linalg.solve(M, B.T)  # (K, N)
        except np.linalg.LinAlgError:
            continue
        H = B @ S
        edf = float(np.trace(H))
        if N - edf < 1.0:
            continue
        for key, y in ys.items():
            y = y - y.mean(0)
            rss = float(np.sum((y - H @ y) ** 2))
            scores[key][g] = N * rss / (N - edf) ** 2
    total = np.zeros(len(grid))
    for key in ys:
        s = scores[key]
        m = np.min(s[np.isfinite(s) & (s > 0)]) if np.any(np.isfinite(s) & (s > 0)) else 1.0
        total += s / m
    best = int(np.argmin(total))
    per = {key: float(grid[int(np.argmin(scores[key]))]) for key in ys}
    return float(grid[best]), dict(lambda_gcv=float(grid[best]), lambda_pos=per["pos"], lambda_rot=per["rot"],
                                   gcv_samples=N)


def _fit_smoothing_spline(vo: Trajectory, keep: np.ndarray, dt: float, order: int, lam: float,
                          huber_k: float | None, s_rot: float, s_tr: float) -> SplitPoseSpline:
    """Huber smoothing spline through the VO poses (``keep`` only; the rest replaced by neighbours).

    ``lam``: one ``lambda`` (unweighted units) for rotation and position, or ``(lambda_rot,
    lambda_pos)``; with data weights ``1/sigma`` the penalty is ``lambda / sigma^2``
    (see :func:`choose_camera_smoothing`).
    """
    from springgraph.spline import _basis_matrix, _fit_positions, cumulative_basis, segment_index

    v = _cleaned(vo, keep)
    lam_rot, lam_pos = (lam, lam) if np.isscalar(lam) else lam
    rot = fit_pose_spline(v, dt, order, huber=huber_k, smoothness=lam_rot / s_rot ** 2, rot_weight=1.0 / s_rot,
                          pos_weight=1.0 / s_tr, max_nfev=50)
    t0 = float(v.t[0])
    K = rot.num_knots
    i, u = segment_index(v.t, t0, dt, K, order)
    B = _basis_matrix(i, cumulative_basis(u, order, dt)[0], K)
    P = _fit_positions(B, v.positions, 1.0 / s_tr, lam_pos / s_tr ** 2, huber_k, K)
    return SplitPoseSpline(t0, dt, rot.R_ctrl, P, order)


def _reweight(spline: SplitPoseSpline, vo: Trajectory, keep: np.ndarray, mask: np.ndarray, s_rot: float, s_tr: float,
              sigma_rot: float | None, sigma_trans: float | None, huber_k: float | None):
    """One outlier/sigma round of the camera fit: re-estimated sigmas (unless given), the poses kept, and the
    log-change of the sigmas. Gross outliers (whitened norm > 50 sqrt(6), far beyond Huber's linear zone)
    leave the fit."""
    r = _vo_residuals(spline, vo)
    s_rot_new = sigma_rot or _robust_sigma(r[keep, :3])
    s_tr_new = sigma_trans or _robust_sigma(r[keep, 3:])
    change = max(abs(np.log(s_rot_new / s_rot)), abs(np.log(s_tr_new / s_tr)))
    w = np.sqrt(((r[:, :3] / s_rot_new) ** 2).sum(1) + ((r[:, 3:] / s_tr_new) ** 2).sum(1))
    new_keep = mask & (w < 50 * np.sqrt(6)) if huber_k is not None else keep
    return s_rot_new, s_tr_new, new_keep, change


def fit_camera_spline(
    vo: Trajectory, dt: float, order: int = 4, huber_k: float | None = 1.345,
    sigma_rot: float | None = None, sigma_trans: float | None = None, lm: LMParams | None = None,
    smoothness: float | tuple[float, float] | None = None,
) -> tuple[SplitPoseSpline, dict]:
    """Stage one: camera spline ``T_vo_c(t)`` through the VO poses with Huber VO factors.

    Knots: ``t0 = vo.t[0]``, spacing ``dt`` [s] (as :func:`springgraph.spline.fit_pose_spline`).
    Initial controls from a least-squares fit to the VO poses with coarse outliers
    replaced by neighbours; sigmas (if not given) by the median absolute residual.
    With Huber, poses whose whitened residual norm exceeds ``50 sqrt(6)`` (and the
    coarse outliers) are dropped and the fit repeated (at most three rounds).
    ``smoothness`` (``lambda`` of :func:`choose_camera_smoothing`, unweighted units, or per channel ``(rot, pos)``)
    > 0: a Huber smoothing spline instead (:func:`_fit_smoothing_spline`; sigmas
    re-estimated from its residuals, same outlier rounds, no GTSAM refinement).
    Returns the spline and ``info`` (sigmas, LM report, inlier fraction).
    """
    mask = _coarse_inliers(vo)
    if smoothness is not None and np.max(smoothness) > 0:
        keep = mask.copy() if huber_k is not None else np.ones(len(vo), bool)
        init = fit_pose_spline(_cleaned(vo, mask) if huber_k is not None else vo, dt, order, max_nfev=10)
        r0 = _vo_residuals(init, vo)[mask]
        # an interpolating fit leaves ~ no residual: start the sigmas from third differences instead
        s_rot = sigma_rot or max(_robust_sigma(r0[:, :3]), _diff3_sigma(_unwrapped_rotvec(vo.rotations[mask])))
        s_tr = sigma_trans or max(_robust_sigma(r0[:, 3:]), _diff3_sigma(vo.positions[mask]))
        for round_ in range(4):
            spline = _fit_smoothing_spline(vo, keep, dt, order, smoothness, huber_k, s_rot, s_tr)
            s_rot, s_tr, new_keep, change = _reweight(spline, vo, keep, mask, s_rot, s_tr, sigma_rot, sigma_trans,
                                                      huber_k)
            if change < 0.1 and np.array_equal(new_keep, keep):
                break
            keep = new_keep
        return spline, dict(sigma_rot=s_rot, sigma_trans=s_tr, lm_iterations=0, lm_seconds=0.0, smoothness=smoothness,
                            outlier_fraction=float(np.mean(~keep)), coarse_outliers=int((~mask).sum()))
    init = fit_pose_spline(_cleaned(vo, mask) if huber_k is not None else vo, dt, order, max_nfev=10)
    r0 = _vo_residuals(init, vo)[mask]
    s_rot = sigma_rot or _robust_sigma(r0[:, :3])
    s_tr = sigma_trans or _robust_sigma(r0[:, 3:])
    K = init.num_knots
    keys = np.array([C(j) for j in range(K)])
    info: dict = {}
    spline = init
    keep = mask.copy() if huber_k is not None else np.ones(len(vo), bool)
    for round_ in range(3):
        batch = vo_batch(vo.subset(keep), init.t0, dt, keys, order)
        graph = gtsam.NonlinearFactorGraph()
        for f in batch.factors(lambda n: vo_noise_model(s_rot, s_tr, huber_k)):
            graph.add(f)
        values, rep = levenberg_marquardt(graph, _spline_values(spline, C),
                                          lm or LMParams(max_iterations=30, diagonal_damping=True))
        spline = _spline_from_values(values, C, K, init.t0, dt, order)
        s_rot, s_tr, new_keep, change = _reweight(spline, vo, keep, mask, s_rot, s_tr, sigma_rot, sigma_trans, huber_k)
        if change < 0.2 and np.array_equal(new_keep, keep):
            break
        keep = new_keep
    info.update(sigma_rot=s_rot, sigma_trans=s_tr, lm_iterations=rep.iterations, lm_seconds=rep.total_seconds,
                outlier_fraction=float(np.mean(~keep)), coarse_outliers=int((~mask).sum()))
    return spline, info


def choose_base_knot_spacing(model: nn.Module, factor: float = 0.30, lo: float = 0.05, hi: float = 0.4) -> tuple[float, float]:
    """Base knot spacing ``dt_b = factor / f_min`` [s], clipped to ``[lo, hi]``; returns ``(dt_b, f_min)``.

    ``f_min`` [Hz] is the lowest natural frequency of the camera on the spring
    (base held fixed, upright) at the model's static equilibrium, from the linearised
    dynamics ``d^2/dt^2 [dtheta; dv] = M [dtheta; dv]`` with
    ``M = [[d alpha_c/dD]; [d f_c/dD + [-f_c0]x E_theta]]`` (rows: angular then
    linear acceleration; the ``[-f_c0]x`` term is gravity rotating with the
    camera, since ``R_c^T a = f_c + R_c^T g``); ``omega^2 = eig(-M)``. The base
    spline must stay slower than the spring's modes so that it cannot absorb the
    ringing that carries scale (DESIGN.md section 4).

    The equilibrium is that of a base at rest upright (``up_b = [0, 0, 1]``,
    :func:`~springgraph.initialisation.equilibrium_deflection`), a unique point:
    ``f_min`` then equals :func:`springgraph.simulator.rig_modes` (1.514 Hz on the
    default rig, exact model; 1.516 Hz with the shipped DFN). The earlier
    min-norm equilibrium (``|f_c| = |g|`` only) depended on the nominal start:
    the exact model landed on a near-sideways equilibrium (1.81 Hz), the DFN
    (nominal = its input mean) on a 4-deg tilted one (1.52 Hz), so the same rig
    got 0.198 s vs 0.236 s knots and the DFN 18-24 deg gravity error on 10 s
    pattern-C runs (exact model with 0.236 s knots: the same 18-24 deg).
    ``factor`` 0.30 keeps the measured-best 0.198 s on the default rig
    (configs/solve.yaml). Falls back to the min-norm equilibrium if the upright
    solve does not converge (a model that cannot hang upright).
    """
    from springgraph.initialisation import equilibrium_deflection, model_jacobian
    from springgraph.factors.physics import G_W, elastic_forward
    from springgraph.lie import hat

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


def _autocorr_time(x: np.ndarray, max_lag: int = 50) -> float:
    """Integrated autocorrelation time ``1 + 2 sum rho_k`` (summed while rho_k > 0), per column, averaged."""
    taus = []
    for c in range(x.shape[1]):
        y = x[:, c] - x[:, c].mean()
        v = float(np.dot(y, y))
        if v <= 0 or len(y) < 4:
            continue
        tau = 1.0
        for k in range(1, min(max_lag, len(y) - 1)):
            rho = float(np.dot(y[:-k], y[k:])) / v
            if rho <= 0:
                break
            tau += 2 * rho
        taus.append(tau)
    return float(np.mean(taus)) if taus else 1.0


# ----------------------------------------------------------------------------- the problem
class SpringProblem:
    """The factor graph for one VO trajectory and one spring model.

    Build, optionally extend, solve::

        problem = SpringProblem(vo, model, SolveConfig())
        problem.add_factor(gtsam.PriorFactorVector(S(0), np.array([np.log(0.5)]), noise))
        result = problem.solve()

    Attributes: ``graph`` (all factors), ``config``, ``camera_spline`` (stage one,
    VO frame), ``base_t0``/``base_dt``/``base_K`` (base knots), ``t_samples``
    (physics sample times [s]), ``physics`` (the :class:`TorchFactorBatch`).
    """

    def __init__(self, vo: Trajectory, model: nn.Module, config: SolveConfig | None = None,
                 progress: Callable[[str], None] | None = None, camera_fit: "SpringProblem | None" = None) -> None:
        """``camera_fit``: another problem on the same VO and camera settings whose stage-one fit is reused."""
        self.config = cfg = config or SolveConfig()
        self.vo = vo
        self.model = model
        self._progress = progress or (lambda msg: None)
        self.timings: dict[str, float] = {}
        self.info: dict[str, Any] = {}
        if getattr(model, "target_frame", "camera") != "camera":
            raise EstimationError("the estimator needs a camera-frame spring model (target_frame 'camera')")
        if len(vo) < 10:
            raise EstimationError(f"need at least 10 VO poses, got {len(vo)}")
        duration = vo.t[-1] - vo.t[0]
        # Camera knots at the VO frame interval: measured on the coil rig (modes 1.5-9 Hz, 30 Hz VO,
        # pattern C) the camera spline's angular-acceleration error was 0.58 rad/s^2 RMS at 0.05 s
        # knots vs 0.15 at 1/30 s (smooth base); 233 vs 57 with handheld footfalls. Finer than the
        # frame interval is under-determined between frames (3.2 and 178 at 0.02 s).
        self.camera_dt = float(cfg.camera_knot_spacing or np.median(np.diff(vo.t)))
        if duration < 4 * max(self.camera_dt, 0.1):
            raise EstimationError(f"VO trajectory too short ({duration:.2f} s)")
        k = cfg.order
        kc = cfg.camera_order
        t_start = time.perf_counter()
        # 1. camera spline (stage one)
        self._progress("fitting the camera spline to VO")
        if camera_fit is not None:  # another problem's stage one on the same VO and camera settings
            self.camera_spline, self.vo_sigmas = camera_fit.camera_spline, camera_fit.vo_sigmas
            self.camera_smoothing = camera_fit.camera_smoothing
            self.info.update({k: camera_fit.info[k] for k in ("camera_smoothing_gcv", "camera_fit") if k in camera_fit.info})
        else:
            lam = self._camera_smoothing_weight(vo, kc)
            self.camera_smoothing = (max(lam) if isinstance(lam, tuple) else lam) or 0.0
            self.camera_spline, cam_info = fit_camera_spline(
                vo, self.camera_dt, kc, cfg.huber_k, cfg.vo_sigma_rot, cfg.vo_sigma_trans, smoothness=lam)
            self.vo_sigmas = (cam_info["sigma_rot"], cam_info["sigma_trans"])
            self.info["camera_fit"] = cam_info
        self.timings["camera_fit"] = time.perf_counter() - t_start
        # 2. knots and samples
        if cfg.base_knot_spacing is None:
            factor = cfg.base_knot_factor_noisy if self.camera_smoothing > 0 else cfg.base_knot_factor
            self.base_dt, f_min = choose_base_knot_spacing(model, factor)
            self.info["spring_f_min_hz"] = f_min
            self.info["knot_spacing_source"] = (f"{factor:g} / f_min ("
                                                f"{'noisy VO: camera spline smoothed' if self.camera_smoothing > 0 else 'clean VO'})")
        else:
            self.base_dt = float(cfg.base_knot_spacing)
            self.info["knot_spacing_source"] = "config"
        trim = cfg.edge_trim
        sel = (vo.t >= vo.t[0] + trim) & (vo.t <= vo.t[-1] - trim)
        self.t_samples = vo.t[sel]
        self.base_t0 = float(self.t_samples[0])
        n_seg = max(1, int(np.ceil((self.t_samples[-1] - self.base_t0) / self.base_dt - 1e-9)))
        self.base_K = n_seg + k - 1
        self.base_keys = np.array([B(j) for j in range(self.base_K)])
        self.cam_keys = np.array([C(j) for j in range(self.camera_spline.num_knots)])
        # anchors: camera-spline pose at each base control's centre time (VO frame; factors.physics)
        t_c = np.clip(self.base_t0 + (np.arange(self.base_K) + 1 - k / 2) * self.base_dt, *self.camera_spline.valid_range())
        self.anchors = self.camera_spline.pose(t_c)
        # 3. graph
        self.physics_sigmas = (cfg.physics_sigma_lin, cfg.physics_sigma_ang)
        self.user_factors: list[gtsam.NonlinearFactor] = []
        self.user_values = gtsam.Values()
        self._build_batches()
        self.graph = self._assemble()

    def _camera_smoothing_weight(self, vo: Trajectory, order: int) -> float | tuple[float, float] | None:
        """The camera spline's smoothing ``lambda`` from the config: None (interpolating fit), one weight, or
        ``(lambda_rot, lambda_pos)`` (``camera_smoothing: auto`` with ``camera_smoothing_per_channel``).

        GCV weights at or below 1e-3 count as "no noise found" (0); the factor multiplies what is left.
        """
        cfg = self.config
        lam = cfg.camera_smoothing
        if isinstance(lam, str):
            if lam != "auto":
                raise ConfigError(f"camera_smoothing must be a number, 'auto' or null, got {lam!r}")
            lam, gcv_info = choose_camera_smoothing(vo, self.camera_dt, order)
            self.info["camera_smoothing_gcv"] = gcv_info
            if cfg.camera_smoothing_per_channel:
                lam = (gcv_info["lambda_rot"], gcv_info["lambda_pos"])
            lam = tuple(x if x > 1e-3 else 0.0 for x in lam) if isinstance(lam, tuple) else (lam if lam > 1e-3 else 0.0)
        if isinstance(lam, tuple):
            return None if max(lam) == 0.0 else tuple(float(x) * cfg.camera_smoothing_factor for x in lam)
        return float(lam) * cfg.camera_smoothing_factor if lam else None

    # ------------------------------------------------------------------ graph
    def _build_batches(self) -> None:
        cfg = self.config
        k = cfg.order
        if cfg.formulation == Formulation.JOINT.value:
            cs = self.camera_spline
            self.physics = physics_batch_joint(self.model, self.t_samples, self.base_t0, self.base_dt, self.base_keys,
                                               self.anchors, cs.t0, cs.dt, self.cam_keys, S(0), G(0), k, cfg.factor_grouping,
                                               camera_order=cs.order)
            self.vo_batch = vo_batch(self.vo, cs.t0, cs.dt, self.cam_keys, cs.order)
        else:
            sample = self.camera_spline.evaluate(self.t_samples)
            self.physics = physics_batch_two_stage(self.model, self.t_samples, self.base_t0, self.base_dt,
                                                   self.base_keys, self.anchors, sample, S(0), G(0), k, cfg.factor_grouping,
                                                   whiten=getattr(self, "W", None))
            self.vo_batch = None
        self.jerk = None
        if cfg.jerk_psd_trans or cfg.jerk_psd_rot:
            self.jerk = jerk_prior_batch(self.base_keys, self.anchors, S(0), G(0))
        if not hasattr(self, "_yaw_R0"):
            self._yaw_R0 = np.eye(3)

    def _assemble(self, yaw_R0: np.ndarray | None = None) -> gtsam.NonlinearFactorGraph:
        cfg = self.config
        g = gtsam.NonlinearFactorGraph()
        sl, sa = self.physics_sigmas
        whitened = getattr(self, "W", None) is not None
        def phys_noise(n: int) -> gtsam.noiseModel.Base:
            if whitened:
                base = gtsam.noiseModel.Unit.Create(6 * n)
            else:
                base = gtsam.noiseModel.Diagonal.Sigmas(np.tile([sl] * 3 + [sa] * 3, n))
            if cfg.physics_huber_k is None:
                return base
            return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(cfg.physics_huber_k), base)

        for f in self.physics.factors(phys_noise):
            g.add(f)
        if self.vo_batch is not None:
            sr, st = self.vo_sigmas
            for f in self.vo_batch.factors(lambda n: vo_noise_model(sr, st, cfg.huber_k)):
                g.add(f)
        if self.jerk is not None:
            h = self.base_dt
            s_rot = jerk_sigma(cfg.jerk_psd_rot, h) if cfg.jerk_psd_rot else 1e3
            s_tr = jerk_sigma(cfg.jerk_psd_trans, h) if cfg.jerk_psd_trans else 1e3
            for f in self.jerk.factors(lambda n: gtsam.noiseModel.Diagonal.Sigmas(np.array([s_rot] * 3 + [s_tr] * 3))):
                g.add(f)
        if yaw_R0 is not None:
            self._yaw_R0 = yaw_R0
        self.yaw_batch, f_yaw = yaw_prior(G(0), self._yaw_R0, cfg.yaw_sigma)
        g.add(f_yaw)
        if cfg.scale_prior is not None:
            g.add(scale_prior(S(0), cfg.scale_prior, cfg.scale_prior_sigma_rel))
        for f in self.user_factors:
            g.add(f)
        return g

    def add_factor(self, factor: gtsam.NonlinearFactor, new_values: gtsam.Values | None = None) -> None:
        """Add a user factor (any gtsam factor over ``B(k)``, ``S(0)``, ``G(0)``, ``C(j)`` or new keys).

        ``new_values``: initial values of any new variables the factor introduces.
        The factor takes part in the initialisation's LM starts and in the solve.
        """
        self.user_factors.append(factor)
        self.graph.add(factor)
        if new_values is not None:
            self.user_values.insert(new_values)

    # ------------------------------------------------------------------ values
    def values_from(self, scale: float, R_w_vo: np.ndarray, base_T: np.ndarray) -> gtsam.Values:
        """Values for a start: ``scale`` [m/VO], ``R_w_vo`` (3, 3), world base controls ``T_w_bk`` (K_b, 4, 4)."""
        v = gtsam.Values()
        rel = relative_controls_np(base_T, self.anchors, scale, R_w_vo)
        for j in range(self.base_K):
            v.insert(B(j), gtsam.Pose3(rel[j]))
        v.insert(S(0), np.array([np.log(scale)]))
        v.insert(G(0), gtsam.Rot3(R_w_vo))
        if self.vo_batch is not None:
            v.insert(_spline_values(self.camera_spline, C))
        if self.user_values.size() > 0:
            v.insert(self.user_values)
        return v

    def base_spline(self, values: gtsam.Values) -> SplitPoseSpline:
        """Base spline ``T_w_b(t)`` from the ``B(k)``, ``S(0)``, ``G(0)`` in ``values`` (world controls ``A_k B_k``)."""
        rel = np.stack([values.atPose3(B(j)).matrix() for j in range(self.base_K)])
        T = compose_controls_np(rel, self.anchors, float(np.exp(values.atVector(S(0))[0])), values.atRot3(G(0)).matrix())
        return SplitPoseSpline(self.base_t0, self.base_dt, T[:, :3, :3], T[:, :3, 3], self.config.order)

    def camera_spline_vo(self, values: gtsam.Values) -> SplitPoseSpline:
        """Camera spline ``T_vo_c(t)`` (fixed in two-stage, from ``C(j)`` in joint)."""
        if self.vo_batch is None:
            return self.camera_spline
        cs = self.camera_spline
        return _spline_from_values(values, C, cs.num_knots, cs.t0, cs.dt, cs.order)

    # ------------------------------------------------------------------ solve
    def _lm(self, values: gtsam.Values, max_iterations: int) -> tuple[gtsam.Values, LMReport]:
        p = LMParams(max_iterations=max_iterations, backend=self.config.backend, diagonal_damping=True)
        return levenberg_marquardt(self.graph, values, p)

    def initial_values(self) -> gtsam.Values:
        """Multi-start initialisation (module docstring, step 4); the lowest-cost start after a few LM steps."""
        from springgraph.initialisation import initial_candidates

        cfg = self.config
        t0 = time.perf_counter()
        self._progress("initialising (gravity and scale search)")
        cands, init_info = initial_candidates(self)
        self.info["init"] = init_info
        best = None
        starts = []
        for c in cands:
            self._assemble_yaw(c["R_w_vo"])
            v = self.values_from(c["scale"], c["R_w_vo"], c["base_T"])
            v, rep = self._lm(v, cfg.start_iterations)
            starts.append(dict(scale0=c["scale"], scale=float(np.exp(v.atVector(S(0))[0])), cost=rep.final_error))
            if best is None or rep.final_error < best[0]:
                best = (rep.final_error, v, c["R_w_vo"])
        if best is None:
            raise EstimationError("initialisation found no start")
        self._assemble_yaw(best[2])
        self.info["starts"] = starts
        self.timings["initialisation"] = time.perf_counter() - t0
        return best[1]

    def _assemble_yaw(self, R_w_vo: np.ndarray) -> None:
        self.graph = self._assemble(yaw_R0=R_w_vo)

    def solve(self, initial: gtsam.Values | None = None) -> "SolveResult":
        """Initialise (unless ``initial`` is given), run LM, re-estimate noise, re-solve, marginals."""
        cfg = self.config
        t_all = time.perf_counter()
        values = initial if initial is not None else self.initial_values()
        self._progress("solving")
        t0 = time.perf_counter()
        deflection = cfg.physics_noise == "deflection"
        if deflection:
            self.update_whitening(values)
        values, rep = self._lm(values, cfg.max_iterations)
        reports = [rep]
        if deflection:  # re-linearise the noise model at the solution, rescale it (variance factor), re-solve
            for _ in range(2 if cfg.reweight else 1):
                r_w, _ = self.physics.evaluate(values, jacobians=False)
                c = float(np.sqrt(np.mean(r_w ** 2))) if cfg.reweight else 1.0
                self.update_whitening(values, c)
                values, rep = self._lm(values, cfg.max_iterations)
                reports.append(rep)
                if abs(np.log(c)) < 0.1:
                    break
        elif cfg.reweight:
            for _ in range(2):
                r = self.physics_residuals(values)
                sl = self.physics_sigmas[0] * np.sqrt(np.mean((r[:, :3] / self.physics_sigmas[0]) ** 2))
                sa = self.physics_sigmas[1] * np.sqrt(np.mean((r[:, 3:] / self.physics_sigmas[1]) ** 2))
                change = max(abs(np.log(sl / self.physics_sigmas[0])), abs(np.log(sa / self.physics_sigmas[1])))
                self.physics_sigmas = (float(sl), float(sa))
                self.graph = self._assemble()
                values, rep = self._lm(values, cfg.max_iterations)
                reports.append(rep)
                if change < 0.1:
                    break
        self.timings["solve"] = time.perf_counter() - t0
        result = self._result(values, reports, time.perf_counter() - t_all)
        if cfg.gravity_profile:
            self._add_gravity_profile(result)
        if cfg.knot_systematic:
            self._add_knot_systematic(result)
        return result

    def _variant(self, config: "SolveConfig") -> "SpringProblem":
        """This problem under ``config``: same VO, spring model, stage-one camera fit, user factors and values."""
        alt = SpringProblem(self.vo, self.model, config, camera_fit=self)
        for f in self.user_factors:
            alt.add_factor(f)
        if self.user_values.size() > 0:
            alt.user_values.insert(self.user_values)
        return alt

    def _set_sigmas(self, result: "SolveResult", scale_sigma: float, gravity_sigma_deg: float) -> None:
        """Replace ``result``'s sigmas and its observability warnings with those of the new sigmas (in place)."""
        cfg = self.config
        old = set(observability_warnings(result.scale, result.scale_sigma, result.gravity_sigma_deg,
                                         cfg.scale_rel_warn, cfg.gravity_warn_deg))
        result.scale_sigma, result.gravity_sigma_deg = float(scale_sigma), float(gravity_sigma_deg)
        rest = [w for w in result.warnings if w not in old]
        result.warnings = observability_warnings(result.scale, result.scale_sigma, result.gravity_sigma_deg,
                                                 cfg.scale_rel_warn, cfg.gravity_warn_deg) + rest

    def _record_stage(self, result: "SolveResult", name: str, t0: float) -> float:
        """Time of the post-solve stage ``name`` begun at ``t0`` into both timings, added to the total; returns it."""
        dt = time.perf_counter() - t0
        self.timings[name] = result.timings[name] = dt
        result.timings["total"] = result.timings.get("total", 0.0) + dt
        return dt

    @staticmethod
    def _profile_cost(alt: "SpringProblem", scorer, cam, scale: float, R_w_vo: np.ndarray) -> float:
        """Cost of ``alt`` re-optimised (base and scale) with gravity held at ``R_w_vo``'s (profile likelihood).

        The base starts from the model-implied base at that gravity and ``scale`` (as the
        initialisation builds it, ``scorer``: its ``_Scorer``; ``cam``: the camera spline at
        ``alt.t_samples``), so each point gets its own start, not the solution's base.
        """
        from springgraph.initialisation import align_up

        alt._assemble_yaw(R_w_vo)
        alt.graph.add(gtsam.PriorFactorRot3(G(0), gtsam.Rot3(R_w_vo), gtsam.noiseModel.Isotropic.Sigma(3, 1e-6)))
        u = R_w_vo.T @ np.array([0.0, 0.0, 1.0])
        T_b, _ = scorer.implied_base(u[None], np.array([scale]), cam.T_w_x[:, :3, :3], cam.T_w_x[:, :3, 3],
                                     cam.a_w, cam.alpha_x)
        A = R_w_vo @ align_up(u).T  # implied_base's world has R_w_vo = align_up(u): same up, other yaw
        T = T_b[0].copy()
        T[:, :3, :3] = A @ T[:, :3, :3]
        T[:, :3, 3] = T[:, :3, 3] @ A.T
        sp = fit_pose_spline(Trajectory(alt.t_samples, T), alt.base_dt, alt.config.order, max_nfev=5)
        values, rep = alt._lm(alt.values_from(scale, R_w_vo, sp.T_ctrl), alt.config.gravity_profile_iterations)
        return float(rep.final_error)

    def _add_gravity_profile(self, result: "SolveResult") -> None:
        """Widen the gravity sigma to the profile likelihood's where that is wider (in place).

        Under VO noise the physics cost is nearly flat in gravity and not quadratic, and the
        Hessian at the solution (the marginal) understates the spread: measured on the damped
        default rig at 3 % VO noise, a profile sigma of ~4.6 deg against 3.4 deg marginal
        (docs/BENCH.md). Along both principal tilt directions ``d_k`` of the marginal gravity
        covariance, the problem is re-solved with gravity held at ``0, +delta, -delta`` (``delta`` =
        2 marginal sigmas, clipped to [1, 10] deg), base and scale free, same noise model. A
        quadratic through the three costs ``C`` (half chi^2) gives ``sigma_k = delta / sqrt(C+ + C- -
        2 C0)`` and the offset of its minimum ``delta (C- - C+) / (2 (C+ + C- - 2 C0))``; the gravity
        sigma becomes ``max(marginal, infl * max_k hypot(sigma_k, offset_k))`` (``infl``: the residual
        autocorrelation inflation the marginal carries too). No positive curvature: ``delta``
        is doubled (twice at most, up to 30 deg); still none: infinite (gravity undetermined).
        """
        from dataclasses import replace as dc_replace

        from springgraph.initialisation import _Scorer

        cfg = self.config
        t0 = time.perf_counter()
        cfg_fixed = dc_replace(cfg, knot_systematic=False, gravity_profile=False, reweight=False,
                               physics_sigma_lin=result.physics_sigmas[0], physics_sigma_ang=result.physics_sigmas[1])
        alt = self._variant(cfg_fixed)  # one problem and one implied-base scorer for every profile point
        scorer, cam = _Scorer(alt), alt.camera_spline.evaluate(alt.t_samples)

        def cost_at(R_w_vo: np.ndarray) -> float:
            return self._profile_cost(alt, scorer, cam, result.scale, R_w_vo)

        g = result.gravity_vo
        P = np.asarray(self.info["gravity_cov_vo"], float)
        w, V = np.linalg.eigh(0.5 * (P + P.T))
        dirs = [V[:, j] for j in np.argsort(w)[::-1][:2]]  # the two tilt directions (the third is along g)
        delta = float(np.radians(np.clip(2.0 * result.gravity_sigma_deg, 1.0, 10.0)))
        c0 = cost_at(result.R_w_vo)
        axes = []
        for d in dirs:
            d = d - (d @ g) * g
            d /= np.linalg.norm(d)
            axis = np.cross(g, d)
            step = delta
            for _ in range(3):  # no curvature within +-step: the profile is flatter than that, probe twice as far
                costs = []
                for sign in (1.0, -1.0):
                    R_rot = so3_exp((sign * step * axis)[None])[0]  # VO frame: turns g towards +-d by step
                    costs.append(cost_at(result.R_w_vo @ R_rot.T))
                curv = costs[0] + costs[1] - 2.0 * c0
                if curv > 0 or step >= np.radians(30.0):
                    break
                step = min(2.0 * step, np.radians(30.0))
            if curv <= 0:
                sig, off = float("inf"), float("nan")
            else:
                sig = step / np.sqrt(curv)
                off = step * (costs[1] - costs[0]) / (2.0 * curv)
            axes.append(dict(direction_vo=d.tolist(), step_deg=float(np.degrees(step)), cost_plus=costs[0],
                             cost_minus=costs[1], sigma_deg=float(np.degrees(sig)), offset_deg=float(np.degrees(off)),
                             total_deg=float(np.degrees(np.hypot(sig, off))) if np.isfinite(sig) else float("inf")))
        # the profile is as sharpened by correlated residuals as the marginal: the same inflation applies
        prof = max(a["total_deg"] for a in axes) * result.sigma_inflation
        marginal = result.gravity_sigma_deg
        self._set_sigmas(result, result.scale_sigma, max(marginal, prof))
        seconds = self._record_stage(result, "gravity_profile", t0)
        result.info["gravity_profile"] = dict(delta_deg=float(np.degrees(delta)), cost_0=c0, axes=axes,
                                              marginal_sigma_deg=marginal, profile_sigma_deg=prof, seconds=seconds)

    def _add_knot_systematic(self, result: "SolveResult") -> None:
        """Fold the estimate's sensitivity to the base knot spacing into its sigmas (in place).

        The base knot spacing is a modelling choice (DESIGN.md section 4): measured on the
        damped default rig, scale and gravity move by about as much as their errors when it
        changes by 25 %, far beyond the statistical (marginal) sigmas. The problem is solved
        again at ``knot_systematic_ratio`` x the spacing, warm-started from this solution
        (no new initialisation), and the changes ``|ds|`` and ``angle(g, g')`` enter as
        systematic terms: ``sigma = sqrt(sigma_stat^2 + delta^2)`` (the usual quadrature
        sum of a statistical and a systematic uncertainty). Skipped, and said so in
        ``info``, when user factors reference base controls (their meaning changes with
        the spacing).
        """
        from dataclasses import replace as dc_replace

        cfg = self.config
        t0 = time.perf_counter()
        info = dict(scale_sigma_stat=result.scale_sigma, gravity_sigma_stat_deg=result.gravity_sigma_deg)
        b_chr = gtsam.Symbol(B(0)).chr()
        if any(gtsam.Symbol(k).chr() == b_chr for f in self.user_factors for k in f.keys()):
            info["skipped"] = "user factors on base controls"
            result.info["knot_systematic"] = info
            return
        dt_alt = self.base_dt * cfg.knot_systematic_ratio
        # same noise model as the final solve (no re-estimation rounds): only the knot spacing differs
        alt_cfg = dc_replace(cfg, base_knot_spacing=dt_alt, knot_systematic=False, reweight=False,
                             physics_sigma_lin=result.physics_sigmas[0], physics_sigma_ang=result.physics_sigmas[1])
        alt = self._variant(alt_cfg)
        base = result.base
        sel = (base.t >= alt.t_samples[0]) & (base.t <= alt.t_samples[-1])
        sp = fit_pose_spline(Trajectory(base.t[sel], base.T[sel]), alt.base_dt, cfg.order, max_nfev=5)
        alt._assemble_yaw(result.R_w_vo)
        r_alt = alt.solve(alt.values_from(result.scale, result.R_w_vo, sp.T_ctrl))
        d_s = abs(r_alt.scale - result.scale)
        d_g = float(np.degrees(np.arccos(np.clip(r_alt.gravity_vo @ result.gravity_vo, -1.0, 1.0))))
        self._set_sigmas(result, np.hypot(result.scale_sigma, d_s), np.hypot(result.gravity_sigma_deg, d_g))
        info.update(alt_knot_spacing=dt_alt, alt_scale=r_alt.scale, scale_delta=d_s, gravity_delta_deg=d_g,
                    alt_converged=r_alt.converged)
        result.info["knot_systematic"] = info
        self._record_stage(result, "knot_systematic", t0)

    def physics_residuals(self, values: gtsam.Values) -> np.ndarray:
        """Unwhitened physics residuals (N, 6) [m/s^2, rad/s^2] at ``values``."""
        r, _ = self.physics.evaluate(values, jacobians=False)
        W = getattr(self, "W", None)
        if W is not None:
            return np.linalg.solve(W, r[..., None])[..., 0]
        return r.copy()

    def deflections(self, values: gtsam.Values) -> tuple[np.ndarray, np.ndarray]:
        """Deflections ``D_i = T_w_b^-1 T_w_c`` (N, 4, 4) and ``R_w_c`` (N, 3, 3) at the physics samples."""
        from springgraph.lie import inv_T

        scale = float(np.exp(values.atVector(S(0))[0]))
        R_w_vo = values.atRot3(G(0)).matrix()
        T_b = self.base_spline(values).pose(self.t_samples)
        T_c = self.camera_spline_vo(values).pose(self.t_samples)
        T_w_c = T_c.copy()
        T_w_c[:, :3, :3] = R_w_vo @ T_c[:, :3, :3]
        T_w_c[:, :3, 3] = scale * T_c[:, :3, 3] @ R_w_vo.T
        return inv_T(T_b) @ T_w_c, T_w_c[:, :3, :3]

    def update_whitening(self, values: gtsam.Values, factor: float = 1.0) -> None:
        """Per-sample deflection-space noise (``physics_noise: deflection``) at ``values``; rebuilds the graph.

        ``factor`` scales all the standard deviations (variance-component re-estimation).
        """
        from springgraph.factors.physics import deflection_whitening

        cfg = self.config
        self._noise_factor = getattr(self, "_noise_factor", 1.0) * factor
        c = self._noise_factor
        D, R_w_c = self.deflections(values)
        self.W, _ = deflection_whitening(self.model, D, R_w_c,
                                         (c * cfg.deflection_sigma_rot, c * cfg.deflection_sigma_trans),
                                         (c * self.physics_sigmas[0], c * self.physics_sigmas[1]))
        self._build_batches()
        self.graph = self._assemble()

    def _result(self, values: gtsam.Values, reports: list[LMReport], total: float) -> SolveResult:
        cfg = self.config
        t0 = time.perf_counter()
        sig = scale_gravity_sigmas(self.graph, values, S(0), G(0))
        self.timings["marginals"] = time.perf_counter() - t0
        r_phys = self.physics_residuals(values)
        infl = np.sqrt(_autocorr_time(r_phys)) if cfg.correlation_inflation else 1.0
        scale = float(np.exp(values.atVector(S(0))[0]))
        R_w_vo = values.atRot3(G(0)).matrix()
        g_vo = R_w_vo.T @ np.array([0.0, 0.0, -1.0])
        scale_sigma = sig["scale_sigma"] * infl
        grav_sigma = sig["gravity_sigma_deg"] * infl
        warnings = observability_warnings(scale, scale_sigma, grav_sigma, cfg.scale_rel_warn, cfg.gravity_warn_deg)
        last = reports[-1]
        if not last.converged:
            warnings.append(f"LM did not converge in {last.iterations} iterations")
        # trajectories at the VO timestamps (base spline clamped to its valid range)
        base_sp = self.base_spline(values)
        lo, hi = base_sp.valid_range()
        t_vo = self.vo.t
        T_w_b = base_sp.pose(np.clip(t_vo, lo, hi))
        cam_sp = self.camera_spline_vo(values)
        T_vo_c = cam_sp.pose(np.clip(t_vo, *cam_sp.valid_range()))
        T_w_c = T_vo_c.copy()
        T_w_c[:, :3, :3] = R_w_vo @ T_vo_c[:, :3, :3]
        T_w_c[:, :3, 3] = scale * T_vo_c[:, :3, 3] @ R_w_vo.T
        lin_s = [r.linearize_seconds for r in reports]
        lin = [x for xs in lin_s for x in xs]
        its = [x for r in reports for x in r.iteration_seconds]
        self.timings.update(
            total=total, lm_seconds=sum(r.total_seconds for r in reports),
            linearize_mean=float(np.mean(lin)) if lin else float("nan"),
            iteration_mean=float(np.mean(its)) if its else float("nan"),
        )
        self.info.update(n_physics_factors=len(self.physics.factor_ranges), n_samples=len(self.t_samples),
                         n_base_knots=self.base_K, n_factors=int(self.graph.size()),
                         lm_iterations_per_round=[r.iterations for r in reports],
                         log_scale_sigma=sig["log_scale_sigma"] * infl,
                         gravity_cov_vo=sig["gravity_cov_vo"] * infl**2)
        return SolveResult(
            base=Trajectory(t_vo, T_w_b, "base"), camera=Trajectory(t_vo, T_w_c, "camera"),
            scale=scale, scale_sigma=float(scale_sigma), R_w_vo=R_w_vo, gravity_vo=g_vo,
            gravity_sigma_deg=float(grav_sigma), cost=float(last.final_error),
            iterations=int(sum(r.iterations for r in reports)), converged=bool(last.converged), warnings=warnings,
            knot_spacing=self.base_dt, camera_knot_spacing=self.camera_spline.dt, formulation=cfg.formulation,
            sigma_inflation=float(infl), physics_sigmas=self.physics_sigmas, vo_sigmas=self.vo_sigmas,
            timings=dict(self.timings), info=dict(self.info), residual_t=self.t_samples.copy(),
            physics_residuals=r_phys, vo_residuals=_vo_residuals(cam_sp, self.vo),
        )


def solve(vo: Trajectory, model: nn.Module, config: SolveConfig | None = None,
          progress: Callable[[str], None] | None = None) -> SolveResult:
    """Build the graph for ``vo`` (VO units, any frame) and ``model`` and solve it (library entry point)."""
    return SpringProblem(vo, model, config, progress).solve()
