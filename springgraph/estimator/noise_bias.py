"""The VO-noise (errors-in-variables) part of the scale bias by simulation-extrapolation (SIMEX; docs/estimator.md,
"Noise-induced scale bias", E21, E22). A diagnostic: the solver does not call it (``benchmarks/bench_noise_bias.py``).

The two-stage solve puts the noisy stage-one camera spline into both sides of the physics residual
(E2): the deflection ``D`` (pose) and the acceleration ``s a_vo``. Least squares with a noisy regressor
shrinks its coefficient: the scale comes out low. SIMEX (Cook & Stefanski, JASA 1994) measures that
trend: ``B`` re-solves on the VO with *extra* white noise of variance ``zeta sigma_vo^2`` added
(``sigma_vo`` per channel, :func:`vo_noise_sigmas`, E21), the stage-one smoothing held at the original's,
warm-started at the original solution; the log-scale is then extrapolated linearly to zero noise,
``zeta = -1`` (E22). With the smoothing held, the estimator is one fixed function of the data, whose
first-order noise bias grows linearly with the noise variance: the linear extrapolant is the first-order
correction. What it cannot see is the other part of the bias: the smoothing's own distortion of the
camera's motion, which does not grow with the noise at a fixed smoothing (measured in docs/BENCH.md,
"Noise-induced scale bias").
"""

from __future__ import annotations


import numpy as np

from springgraph.estimator.camera_fit import CameraFit, coarse_inliers, fit_camera_spline
from springgraph.estimator.config import SolveResult
from springgraph.estimator.problem import SpringProblem
from springgraph.lie import make_T, so3_exp
from springgraph.spline import cumulative_basis, segment_index
from springgraph.spline_fit import basis_matrix, second_difference
from springgraph.trajectory import Trajectory

__all__ = ["smoother_edf", "vo_noise_sigmas", "add_vo_noise", "simex_extrapolate", "simex_scale"]


def smoother_edf(t: np.ndarray, t0: float, dt: float, order: int, lam: float) -> float:
    """Effective degrees of freedom ``tr H`` of the smoothing spline ``min |B P - y|^2 + lam |D2 P|^2``.

    ``H = B (B^T B + lam D2^T D2)^-1 B^T``; knots ``t0 + j dt`` [s], samples ``t`` [s] (one channel
    component; the same for each). ``lam`` in the unweighted units of
    :func:`~springgraph.estimator.camera_fit.choose_camera_smoothing`.
    """
    K = max(1, int(np.ceil((t[-1] - t0) / dt - 1e-9))) + order - 1
    i, u = segment_index(t, t0, dt, K, order)
    B = basis_matrix(i, cumulative_basis(u, order, dt)[0], K)
    D2 = second_difference(K)
    M = (B.T @ B + lam * (D2.T @ D2)).toarray() + 1e-10 * np.eye(K)
    BtB = (B.T @ B).toarray()
    return float(np.trace(np.linalg.solve(M, BtB)))


def vo_noise_sigmas(vo: Trajectory, camera_fit: CameraFit, dt: float, order: int) -> tuple[float, float]:
    """White VO noise sigmas per component ``(rad, VO units)`` from the stage-one fit's residuals (E21).

    The robust residual sigma of each channel (the fit's own ``sigma_rot``, ``sigma_trans``) understates the
    noise by the smoother's degrees of freedom: ``sigma^2 = RSS / (N - tr H)``, so each is scaled by
    ``sqrt(N / (N - tr H))`` (:func:`smoother_edf` at the channel's ``lambda``; rotations linearised).
    """
    lam = camera_fit.info.get("camera_fit", {}).get("smoothness")
    s_rot, s_tr = camera_fit.vo_sigmas
    if lam is None:
        return s_rot, s_tr
    lam_rot, lam_pos = (lam, lam) if np.isscalar(lam) else lam
    keep = coarse_inliers(vo)
    t = vo.t[keep]
    n = len(t)
    out = []
    for sigma, l in ((s_rot, lam_rot), (s_tr, lam_pos)):
        edf = smoother_edf(t, float(vo.t[0]), dt, order, float(l))
        out.append(sigma * np.sqrt(n / max(n - edf, 1.0)))
    return float(out[0]), float(out[1])


def add_vo_noise(vo: Trajectory, sigmas: tuple[float, float], rng: np.random.Generator) -> Trajectory:
    """``vo`` with white noise added: rotations ``R Exp(n_r)``, positions ``p + n_p``, ``n ~ N(0, sigma^2 I3)``
    per pose with ``sigmas = (rad, VO units)`` (the noise model of :func:`springgraph.bench_sim.make_vo`)."""
    n = len(vo)
    R = vo.rotations @ so3_exp(rng.normal(size=(n, 3)) * sigmas[0])
    p = vo.positions + rng.normal(size=(n, 3)) * sigmas[1]
    return Trajectory(vo.t, make_T(R, p), vo.name)


def simex_extrapolate(x0: float, x_zeta: np.ndarray, zeta: float) -> tuple[float, float]:
    """Linear SIMEX extrapolation to zero noise (E22): ``x(-1) = x0 - (mean(x_zeta) - x0) / zeta``.

    ``x0``: the estimate on the data (noise variance ``sigma^2``); ``x_zeta`` (B,): estimates with extra noise
    of variance ``zeta sigma^2`` added. Returns the extrapolated value and the standard error of its
    correction term from the spread of the replicas, ``std(x_zeta) / (zeta sqrt(B))`` (0 for one replica).
    """
    x_zeta = np.asarray(x_zeta, float)
    se = float(np.std(x_zeta, ddof=1) / (zeta * np.sqrt(len(x_zeta)))) if len(x_zeta) > 1 else 0.0
    return float(x0 - (np.mean(x_zeta) - x0) / zeta), se


def simex_scale(problem: SpringProblem, result: SolveResult, replicas: int = 4, zeta: float = 1.0,
                seed: int = 0, sigmas: tuple[float, float] | None = None, from_fit: bool = False) -> dict:
    """SIMEX estimate of the log-scale's noise bias (E21, E22) for a solved two-stage ``problem``.

    ``replicas`` re-solves on ``problem.vo`` plus white noise of ``sqrt(zeta) sigmas`` (default
    :func:`vo_noise_sigmas`; seeded ``seed``), each with the stage-one smoothing held at ``problem``'s and
    warm-started at ``problem.solution``, without post-solve sigma terms or checks. ``from_fit``: the replicas'
    noise is added to the fitted camera spline's poses at the VO stamps instead of to the VO (a parametric
    bootstrap, ``zeta = 1``: ``2 log s - mean log s_b``; it would also see the smoothing's distortion, were the
    fitted spline as rough as the truth). Returns
    ``applied`` (False when stage one found no noise: the correction is then zero), ``scale`` [m per VO
    unit] extrapolated, ``log_scale_bias`` (``log s - log s_corrected``), ``bias_se`` (its standard error),
    the replicas' scales and the sigmas used.
    """
    if problem.camera_smoothing <= 0 or problem.solution is None:
        return dict(applied=False, scale=result.scale, log_scale_bias=0.0, bias_se=0.0)
    cfg = problem.config
    sig = sigmas or vo_noise_sigmas(problem.vo, problem.camera_fit, problem.camera_dt, cfg.camera_order)
    lam = problem.camera_fit.info["camera_fit"]["smoothness"]
    sub_cfg = cfg.without_post_solve(base_knot_spacing=problem.knots.dt)
    rng = np.random.default_rng(seed)
    scales = []
    source = problem.camera_spline.to_trajectory(problem.vo.t, "vo") if from_fit else problem.vo
    for _ in range(replicas):
        vo_b = add_vo_noise(source, (np.sqrt(zeta) * sig[0], np.sqrt(zeta) * sig[1]), rng)
        spline, info = fit_camera_spline(vo_b, problem.camera_dt, cfg.camera_order, cfg.huber_k, cfg.vo_sigma_rot,
                                         cfg.vo_sigma_trans, smoothness=lam)
        fit = CameraFit(spline, (info["sigma_rot"], info["sigma_trans"]), problem.camera_smoothing,
                        {"camera_fit": info})
        res_b = SpringProblem(vo_b, problem.model, sub_cfg, camera_fit=fit).solve(problem.solution)
        scales.append(res_b.scale)
    log_c, se = simex_extrapolate(np.log(result.scale), np.log(scales), zeta)
    return dict(applied=True, scale=float(np.exp(log_c)), log_scale_bias=float(np.log(result.scale) - log_c),
                bias_se=se, replica_scales=[float(x) for x in scales], sigmas=[float(x) for x in sig], zeta=zeta,
                replicas=replicas)
