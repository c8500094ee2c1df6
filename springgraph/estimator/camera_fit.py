"""Stage one: the camera spline ``T_vo_c(t)`` fitted to the VO poses (VO frame, VO units).

- VO outlier pre-filter (:func:`coarse_inliers`): poses inconsistent with their
  neighbours, replaced by the nearest inlier for the initial fits.
- Smoothing choice (:func:`choose_camera_smoothing`): the acceleration penalty
  ``lambda`` by generalized cross-validation, per channel (rotation, position).
- Fit (:func:`fit_camera_spline`): Huber VO factors (GTSAM LM) or, when
  smoothed, a Huber smoothing spline; outlier / sigma rounds.
- :func:`fit_stage_one`: the above from a :class:`SolveConfig` (what
  :class:`~springgraph.estimator.problem.SpringProblem` runs first).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import gtsam
import numpy as np
from scipy.linalg import cho_solve_banded, cholesky_banded

from springgraph.estimator.config import SolveConfig
from springgraph.factors import C
from springgraph.factors.vo import vo_batch, vo_noise_model
from springgraph.lie import so3_exp, so3_log
from springgraph.lm import LMParams, levenberg_marquardt
from springgraph.spline import SplitPoseSpline, cumulative_basis, segment_index
from springgraph.spline_fit import basis_matrix, fit_pose_spline, fit_positions, second_difference
from springgraph.trajectory import Trajectory

__all__ = ["CameraFit", "fit_stage_one", "fit_camera_spline", "choose_camera_smoothing", "camera_smoothing_weight",
           "coarse_inliers", "spline_values", "spline_from_values", "vo_residuals"]


def _robust_sigma(x: np.ndarray, floor: float = 1e-9) -> float:
    """1.4826 * median absolute value (zero-mean residuals), at least ``floor``."""
    return max(1.4826 * float(np.median(np.abs(x))), floor)


def coarse_inliers(vo: Trajectory, k: float = 10.0) -> np.ndarray:
    """Mask of VO poses consistent with their neighbours; for the initial fit only.

    Deviation of each pose from its two neighbours interpolated to its stamp (position,
    and rotation angle to the interpolated rotation; the midpoint at uniform stamps); a
    pose is an outlier when its deviation exceeds ``k`` times the median deviation and is
    a local maximum. Each deviation is divided by ``h1 h2 / dt^2`` (``h1``, ``h2`` [s] to
    its neighbours, ``dt`` the median interval), the growth of the interpolation error with
    the intervals, so that a pose beside a gap in the stamps (dropped frames) is not taken
    for an outlier; at uniform stamps the factor is 1.
    """
    n = len(vo)
    if n < 7:
        return np.ones(n, bool)
    p = vo.positions
    R = vo.rotations
    h = np.diff(vo.t)
    dt = max(float(np.median(h)), 1e-12)
    h1, h2 = h[:-1], h[1:]
    w = h1 / (h1 + h2)  # 0.5 at uniform stamps
    norm = dt ** 2 / (h1 * h2)
    dev_p = np.zeros(n)
    dev_p[1:-1] = norm * np.linalg.norm(p[1:-1] - (p[:-2] + w[:, None] * (p[2:] - p[:-2])), axis=1)
    d = so3_log(np.swapaxes(R[:-2], -1, -2) @ R[2:])  # R_{i-1}^T R_{i+1}
    mid = R[:-2] @ so3_exp(w[:, None] * d)
    dev_r = np.zeros(n)
    dev_r[1:-1] = norm * np.linalg.norm(so3_log(np.swapaxes(mid, -1, -2) @ R[1:-1]), axis=1)
    bad = np.zeros(n, bool)
    for dev in (dev_p, dev_r):
        thr = k * max(float(np.median(dev[1:-1])), 1e-12)
        loc = np.ones(n, bool)
        loc[1:] &= dev[1:] >= dev[:-1]
        loc[:-1] &= dev[:-1] >= dev[1:]
        bad |= (dev > thr) & loc
    # the end poses: compare with the extrapolation of the next two (error ~ h_ij (h_ij + h_jl) / 2)
    t = vo.t
    for i, j, l in ((0, 1, 2), (n - 1, n - 2, n - 3)):
        r = (t[i] - t[j]) / (t[j] - t[l])  # 1 at uniform stamps: 2 p_j - p_l
        e = np.linalg.norm(p[i] - (p[j] + r * (p[j] - p[l])))
        h_ij, h_jl = abs(t[i] - t[j]), abs(t[j] - t[l])
        e *= 2 * dt ** 2 / (h_ij * (h_ij + h_jl))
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


def spline_values(spline: SplitPoseSpline, keyfn: Callable[[int], int]) -> gtsam.Values:
    """The spline's controls as ``Pose3`` values under ``keyfn(j)``."""
    v = gtsam.Values()
    for j, T in enumerate(spline.T_ctrl):
        v.insert(keyfn(j), gtsam.Pose3(T))
    return v


def spline_from_values(values: gtsam.Values, keyfn: Callable[[int], int], K: int, t0: float, dt: float,
                       order: int) -> SplitPoseSpline:
    """Spline of ``K`` controls read from ``values`` under ``keyfn(j)`` (knots ``t0 + j dt``)."""
    T = np.stack([values.atPose3(keyfn(j)).matrix() for j in range(K)])
    return SplitPoseSpline(t0, dt, T[:, :3, :3], T[:, :3, 3], order)


def vo_residuals(spline: SplitPoseSpline, vo: Trajectory) -> np.ndarray:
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


def _banded_spd_solve(M: np.ndarray, rhs: np.ndarray, bw: int) -> np.ndarray:
    """``M^-1 rhs`` for a symmetric positive definite ``M`` (K, K) of half-bandwidth ``bw`` (banded Cholesky).

    Raises ``numpy.linalg.LinAlgError`` when ``M`` is not positive definite.
    """
    K = len(M)
    ab = np.zeros((bw + 1, K))  # LAPACK upper band storage: ab[bw + i - j, j] = M[i, j]
    for q in range(bw + 1):
        ab[bw - q, q:] = np.diagonal(M, q)
    return cho_solve_banded((cholesky_banded(ab), False), rhs)


def choose_camera_smoothing(vo: Trajectory, dt: float, order: int = 4, grid: np.ndarray | None = None,
                            max_samples: int = 600) -> tuple[float, dict]:
    """Smoothing weight ``lambda`` of the camera spline by generalized cross-validation (GCV).

    The camera spline minimises ``sum |B P - y|^2 + lambda |D2 P|^2`` (positions, VO
    units; rotations alike on the rotation increments, see
    :func:`springgraph.spline_fit.fit_pose_spline`): a smoothing spline whose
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
    grid = np.logspace(-4, 3, 29) if grid is None else np.asarray(grid, float)
    v = _cleaned(vo, coarse_inliers(vo))
    n = len(v)
    if n > max_samples:
        a = (n - max_samples) // 2
        v = v.subset(np.arange(a, a + max_samples))
    t = v.t
    t0 = float(t[0])
    K = max(1, int(np.ceil((t[-1] - t0) / dt - 1e-9))) + order - 1
    i, u = segment_index(t, t0, dt, K, order)
    lam_b = cumulative_basis(u, order, dt)[0]
    B = basis_matrix(i, lam_b, K)
    Bt = B.T.toarray()  # (K, N)
    D2 = second_difference(K)
    BtB, DtD = (B.T @ B).toarray(), (D2.T @ D2).toarray()
    N = len(t)
    ys = dict(pos=v.positions - v.positions.mean(0), rot=_unwrapped_rotvec(v.rotations))
    ys = {key: y - y.mean(0) for key, y in ys.items()}
    scores = {k: np.full(len(grid), np.inf) for k in ys}
    for g, lam in enumerate(grid):
        try:
            S = _banded_spd_solve(BtB + lam * DtD + 1e-10 * np.eye(K), Bt, max(order - 1, 2))  # (K, N)
        except np.linalg.LinAlgError:
            continue
        edf = float(np.sum(Bt * S))  # tr H, H = B S
        if N - edf < 1.0:
            continue
        for key, y in ys.items():
            rss = float(np.sum((y - B @ (S @ y)) ** 2))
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
                          huber_k: float | None, s_rot: float, s_tr: float, tol: float = 1e-10) -> SplitPoseSpline:
    """Huber smoothing spline through the VO poses (``keep`` only; the rest replaced by neighbours).

    ``lam``: one ``lambda`` (unweighted units) for rotation and position, or ``(lambda_rot,
    lambda_pos)``; with data weights ``1/sigma`` the penalty is ``lambda / sigma^2``
    (see :func:`choose_camera_smoothing`).
    """
    v = _cleaned(vo, keep)
    lam_rot, lam_pos = (lam, lam) if np.isscalar(lam) else lam
    rot = fit_pose_spline(v, dt, order, huber=huber_k, smoothness=lam_rot / s_rot ** 2, rot_weight=1.0 / s_rot,
                          pos_weight=1.0 / s_tr, max_nfev=50, tol=tol, positions=False)  # positions below
    t0 = float(v.t[0])
    K = rot.num_knots
    i, u = segment_index(v.t, t0, dt, K, order)
    B = basis_matrix(i, cumulative_basis(u, order, dt)[0], K)
    P = fit_positions(B, v.positions, 1.0 / s_tr, lam_pos / s_tr ** 2, huber_k, K)
    return SplitPoseSpline(t0, dt, rot.R_ctrl, P, order)


def _reweight(spline: SplitPoseSpline, vo: Trajectory, keep: np.ndarray, mask: np.ndarray, s_rot: float, s_tr: float,
              sigma_rot: float | None, sigma_trans: float | None,
              huber_k: float | None) -> tuple[float, float, np.ndarray, float]:
    """One outlier/sigma round of the camera fit: re-estimated sigmas (unless given), the poses kept, and the
    log-change of the sigmas. Gross outliers (whitened norm > 50 sqrt(6), far beyond Huber's linear zone)
    leave the fit."""
    r = vo_residuals(spline, vo)
    s_rot_new = sigma_rot or _robust_sigma(r[keep, :3])
    s_tr_new = sigma_trans or _robust_sigma(r[keep, 3:])
    change = max(abs(np.log(s_rot_new / s_rot)), abs(np.log(s_tr_new / s_tr)))
    w = np.sqrt(((r[:, :3] / s_rot_new) ** 2).sum(1) + ((r[:, 3:] / s_tr_new) ** 2).sum(1))
    new_keep = mask & (w < 50 * np.sqrt(6)) if huber_k is not None else keep
    return s_rot_new, s_tr_new, new_keep, change


def fit_camera_spline(
    vo: Trajectory, dt: float, order: int = 4, huber_k: float | None = 1.345,
    sigma_rot: float | None = None, sigma_trans: float | None = None, lm: LMParams | None = None,
    smoothness: float | tuple[float, float] | None = None, tol: float = 1e-10,
) -> tuple[SplitPoseSpline, dict]:
    """Stage one: camera spline ``T_vo_c(t)`` through the VO poses with Huber VO factors.

    Knots: ``t0 = vo.t[0]``, spacing ``dt`` [s] (as :func:`springgraph.spline_fit.fit_pose_spline`).
    Initial controls from a least-squares fit to the VO poses with coarse outliers
    replaced by neighbours; sigmas (if not given) by the median absolute residual.
    With Huber, poses whose whitened residual norm exceeds ``50 sqrt(6)`` (and the
    coarse outliers) are dropped and the fit repeated (at most three rounds).
    ``smoothness`` (``lambda`` of :func:`choose_camera_smoothing`, unweighted units, or per channel ``(rot, pos)``)
    > 0: a Huber smoothing spline instead (:func:`_fit_smoothing_spline`; sigmas
    re-estimated from its residuals, same outlier rounds, no GTSAM refinement).
    ``tol``: the rotation fits' tolerance (:func:`springgraph.spline_fit.fit_pose_spline`).
    Returns the spline and ``info`` (sigmas, LM report, inlier fraction).
    """
    mask = coarse_inliers(vo)
    if smoothness is not None and np.max(smoothness) > 0:
        keep = mask.copy() if huber_k is not None else np.ones(len(vo), bool)
        s_rot, s_tr = sigma_rot, sigma_trans
        if not (s_rot and s_tr):  # sigmas to estimate: from an initial fit
            init = fit_pose_spline(_cleaned(vo, mask) if huber_k is not None else vo, dt, order, max_nfev=10, tol=tol)
            r0 = vo_residuals(init, vo)[mask]
            # an interpolating fit leaves ~ no residual: start the sigmas from third differences instead
            s_rot = sigma_rot or max(_robust_sigma(r0[:, :3]), _diff3_sigma(_unwrapped_rotvec(vo.rotations[mask])))
            s_tr = sigma_trans or max(_robust_sigma(r0[:, 3:]), _diff3_sigma(vo.positions[mask]))
        for round_ in range(4):
            spline = _fit_smoothing_spline(vo, keep, dt, order, smoothness, huber_k, s_rot, s_tr, tol)
            s_rot, s_tr, new_keep, change = _reweight(spline, vo, keep, mask, s_rot, s_tr, sigma_rot, sigma_trans,
                                                      huber_k)
            if change < 0.1 and np.array_equal(new_keep, keep):
                break
            keep = new_keep
        return spline, dict(sigma_rot=s_rot, sigma_trans=s_tr, lm_iterations=0, lm_seconds=0.0, smoothness=smoothness,
                            outlier_fraction=float(np.mean(~keep)), coarse_outliers=int((~mask).sum()))
    init = fit_pose_spline(_cleaned(vo, mask) if huber_k is not None else vo, dt, order, max_nfev=10, tol=tol)
    r0 = vo_residuals(init, vo)[mask]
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
        values, rep = levenberg_marquardt(graph, spline_values(spline, C),
                                          lm or LMParams(max_iterations=30, diagonal_damping=True))
        spline = spline_from_values(values, C, K, init.t0, dt, order)
        s_rot, s_tr, new_keep, change = _reweight(spline, vo, keep, mask, s_rot, s_tr, sigma_rot, sigma_trans, huber_k)
        if change < 0.2 and np.array_equal(new_keep, keep):
            break
        keep = new_keep
    info.update(sigma_rot=s_rot, sigma_trans=s_tr, lm_iterations=rep.iterations, lm_seconds=rep.total_seconds,
                outlier_fraction=float(np.mean(~keep)), coarse_outliers=int((~mask).sum()))
    return spline, info


def camera_smoothing_weight(config: SolveConfig, vo: Trajectory, dt: float,
                            order: int) -> tuple[float | tuple[float, float] | None, dict | None]:
    """The camera spline's smoothing ``lambda`` from ``config``: None (interpolating fit), one weight, or
    ``(lambda_rot, lambda_pos)`` (``camera_smoothing: auto`` with ``camera_smoothing_per_channel``), and the
    GCV info (``None`` unless ``auto``).

    GCV weights at or below 1e-3 count as "no noise found" (0); the factor multiplies what is left.
    """
    lam = config.camera_smoothing
    gcv_info = None
    if isinstance(lam, str):  # "auto" (SolveConfig rejects any other string)
        lam, gcv_info = choose_camera_smoothing(vo, dt, order)
        if config.camera_smoothing_per_channel:  # (camera_smoothing_pos_factor: experimental, default 1)
            lam = (gcv_info["lambda_rot"], gcv_info["lambda_pos"] * config.camera_smoothing_pos_factor)
        lam = tuple(x if x > 1e-3 else 0.0 for x in lam) if isinstance(lam, tuple) else (lam if lam > 1e-3 else 0.0)
    if isinstance(lam, tuple):
        return (None if max(lam) == 0.0 else tuple(float(x) * config.camera_smoothing_factor for x in lam)), gcv_info
    return (float(lam) * config.camera_smoothing_factor if lam else None), gcv_info


@dataclass(frozen=True)
class CameraFit:
    """Stage one's outcome: the camera spline ``T_vo_c(t)``, the VO sigmas ``(rad, VO units)``, the
    smoothing weight used (the larger channel's; 0: interpolating fit) and ``info`` for the result."""

    spline: SplitPoseSpline
    vo_sigmas: tuple[float, float]
    smoothing: float
    info: dict[str, Any] = field(default_factory=dict)


def fit_stage_one(vo: Trajectory, config: SolveConfig, dt: float) -> CameraFit:
    """Camera spline through ``vo`` at knot spacing ``dt`` [s] as ``config`` asks (smoothing, Huber, sigmas)."""
    info: dict[str, Any] = {}
    lam, gcv_info = camera_smoothing_weight(config, vo, dt, config.camera_order)
    if gcv_info is not None:
        info["camera_smoothing_gcv"] = gcv_info
    smoothing = (max(lam) if isinstance(lam, tuple) else lam) or 0.0
    spline, cam_info = fit_camera_spline(vo, dt, config.camera_order, config.huber_k, config.vo_sigma_rot,
                                         config.vo_sigma_trans, smoothness=lam)
    info["camera_fit"] = cam_info
    return CameraFit(spline, (cam_info["sigma_rot"], cam_info["sigma_trans"]), smoothing, info)
