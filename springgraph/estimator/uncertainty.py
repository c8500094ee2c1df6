"""Uncertainty of scale and gravity beyond the raw marginals (docs/estimator.md).

- :func:`autocorr_time`: the physics residuals of a spline fit are not independent;
  the marginals (:func:`springgraph.observability.scale_gravity_sigmas`) are inflated
  by the square root of their integrated autocorrelation time.
- :func:`add_gravity_profile` (``gravity_profile: true``): the gravity sigma from the
  profile likelihood, where that is wider than the marginal.
- :func:`add_knot_systematic` (``knot_systematic: true``): the change of scale and
  gravity when the base knot spacing changes, added to their sigmas in quadrature.

Both post-solve stages re-solve a variant of the problem (same VO, model, stage-one
fit and user factors) and update the result in place (sigmas, warnings, timings, info).
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import TYPE_CHECKING

import gtsam
import numpy as np

from springgraph.estimator.config import ScaleModel, SolveConfig, SolveResult
from springgraph.estimator.initialisation import ImpliedBaseScorer, align_up
from springgraph.estimator.graph import build_graph
from springgraph.estimator.post_solve import Deferred, PostSolvePool
from springgraph.factors import B, G
from springgraph.factors.priors import gravity_hold
from springgraph.lie import so3_exp
from springgraph.observability import UNRELIABLE_PREFIX, observability_warnings
from springgraph.progress import Progress, Stage
from springgraph.spline import PoseSplineSample
from springgraph.spline_fit import fit_pose_spline
from springgraph.trajectory import Trajectory

if TYPE_CHECKING:  # type hints only: problem.py imports the solver, which imports this module
    from concurrent.futures import Future

    from springgraph.estimator.problem import SpringProblem

__all__ = ["autocorr_time", "add_gravity_profile", "add_knot_systematic", "cold_knot_resolve_applies",
           "frozen_noise_config", "gravity_change_deg", "record_stage", "set_sigmas", "solution_jerk_psds",
           "start_cold_knot_resolve", "warm_resolve"]


def autocorr_time(x: np.ndarray, max_lag: int = 50) -> float:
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


def solution_jerk_psds(problem: "SpringProblem") -> dict:
    """Config overrides that hold the jerk prior at the solved problem's PSDs (``"auto"`` ones as estimated)."""
    if problem.spec.jerk is None:
        return {}
    q_tr, q_rot = problem.spec.jerk_psds
    return dict(jerk_psd_trans=q_tr, jerk_psd_rot=q_rot)


def set_sigmas(problem: "SpringProblem", result: SolveResult, scale_sigma: float, gravity_sigma_deg: float) -> None:
    """Replace ``result``'s sigmas and its observability warnings with those of the new sigmas (in place)."""
    cfg = problem.config
    old = set(observability_warnings(result.scale, result.scale_sigma, result.gravity_sigma_deg,
                                     cfg.scale_rel_warn, cfg.gravity_warn_deg))
    result.scale_sigma, result.gravity_sigma_deg = float(scale_sigma), float(gravity_sigma_deg)
    rest = [w for w in result.warnings if w not in old]
    reasons = [w for w in rest if w.startswith(UNRELIABLE_PREFIX)]  # the reasons of reliable: false stay first
    result.warnings = reasons + observability_warnings(result.scale, result.scale_sigma, result.gravity_sigma_deg,
                                                       cfg.scale_rel_warn, cfg.gravity_warn_deg) + \
        [w for w in rest if not w.startswith(UNRELIABLE_PREFIX)]


def frozen_noise_config(problem: "SpringProblem", result: SolveResult, **overrides) -> SolveConfig:
    """The config of a re-solve of ``problem`` that keeps ``result``'s noise model (physics sigmas, jerk PSDs;
    no re-estimation rounds) and runs no post-solve step of its own, with ``overrides`` (e.g. another knot
    spacing): what the systematic terms, the gravity profile and the gravity-mode check re-solve."""
    return problem.config.without_post_solve(reweight=False, scale_model=ScaleModel.CONSTANT,
                                             physics_sigma_lin=result.physics_sigmas[0],
                                             physics_sigma_ang=result.physics_sigmas[1],
                                             **{**solution_jerk_psds(problem), **overrides})


def warm_resolve(problem: "SpringProblem", result: SolveResult, alt_cfg: SolveConfig, reuse_camera_fit: bool = True,
                 progress: Progress | None = None) -> tuple["SpringProblem", SolveResult]:
    """``problem`` under ``alt_cfg`` (a new stage-one fit unless ``reuse_camera_fit``) solved from ``result``: its
    scale, gravity (and yaw reference) and its base refitted to the variant's knots; no marginals (only the
    estimates are read). Returns the variant and its answer; it reports to ``progress`` (default: the problem's)."""
    alt = problem.variant(alt_cfg, reuse_camera_fit=reuse_camera_fit, progress=progress)
    base = result.base
    sel = (base.t >= alt.t_samples[0]) & (base.t <= alt.t_samples[-1])
    sp = fit_pose_spline(Trajectory(base.t[sel], base.T[sel]), alt.knots.dt, problem.config.order, max_nfev=5)
    return alt, alt.solve(alt.values_from(result.scale, result.R_w_vo, sp.T_ctrl), marginals=False)


def gravity_change_deg(a: SolveResult, b: SolveResult) -> float:
    """Angle between two answers' gravity directions [deg] (the systematic terms' ``angle(g, g')``)."""
    return float(np.degrees(np.arccos(np.clip(a.gravity_vo @ b.gravity_vo, -1.0, 1.0))))


def record_stage(problem: "SpringProblem", result: SolveResult, name: str, t0: float) -> float:
    """Time of the post-solve stage ``name`` begun at ``t0`` into both timings, added to the total; returns it."""
    dt = time.perf_counter() - t0
    problem.timings[name] = result.timings[name] = dt
    result.timings["total"] = result.timings.get("total", 0.0) + dt
    return dt


def _profile_cost(alt: "SpringProblem", scorer: ImpliedBaseScorer, cam: PoseSplineSample, scale: float,
                  R_w_vo: np.ndarray) -> float:
    """Cost of ``alt`` re-optimised (base and scale) with gravity held at ``R_w_vo``'s (profile likelihood).

    The base starts from the model-implied base at that gravity and ``scale`` (as the
    initialisation builds it; ``cam``: the camera spline evaluated at ``alt.t_samples``), so each
    point gets its own start, not the solution's base. ``alt`` itself is left unchanged.
    """
    hold = gravity_hold(G(0), R_w_vo, 1e-6)
    graph = build_graph(replace(alt.spec, yaw_R0=R_w_vo, extra_factors=alt.spec.extra_factors + (hold,)))
    u = R_w_vo.T @ np.array([0.0, 0.0, 1.0])
    T_b, _ = scorer.implied_base(u[None], np.array([scale]), cam.T_w_x[:, :3, :3], cam.T_w_x[:, :3, 3],
                                 cam.a_w, cam.alpha_x)
    A = R_w_vo @ align_up(u).T  # implied_base's world has R_w_vo = align_up(u): same up, other yaw
    T = T_b[0].copy()
    T[:, :3, :3] = A @ T[:, :3, :3]
    T[:, :3, 3] = T[:, :3, 3] @ A.T
    sp = fit_pose_spline(Trajectory(alt.t_samples, T), alt.knots.dt, alt.config.order, max_nfev=5)
    values, rep = alt.lm(alt.values_from(scale, R_w_vo, sp.T_ctrl), alt.config.gravity_profile_iterations, graph,
                         label="profile point: LM")
    return float(rep.final_error)


def add_gravity_profile(problem: "SpringProblem", result: SolveResult) -> None:
    """Widen the gravity sigma to the profile likelihood's where that is wider (in place).

    Under VO noise the physics cost is nearly flat in gravity and not quadratic, and the
    Hessian at the solution (the marginal) can understate the spread (docs/BENCH.md). Along
    both principal tilt directions ``d_k`` of the marginal gravity covariance, the problem is
    re-solved with gravity held at ``0, +delta, -delta`` (``delta`` = 2 marginal sigmas, clipped
    to [1, 10] deg), base and scale free, same noise model. A quadratic through the three costs
    ``C`` (half chi^2) gives ``sigma_k = delta / sqrt(C+ + C- - 2 C0)`` and the offset of its
    minimum ``delta (C- - C+) / (2 (C+ + C- - 2 C0))``; the gravity sigma becomes ``max(marginal,
    infl * max_k hypot(sigma_k, offset_k))`` (``infl``: the residual autocorrelation inflation the
    marginal carries too). No positive curvature: ``delta`` is doubled (twice at most, up to 30
    deg); still none: infinite (gravity undetermined).
    """
    with problem.progress.stage("estimator: gravity profile", unit="point") as bar:
        _gravity_profile(problem, result, bar)


def _gravity_profile(problem: "SpringProblem", result: SolveResult, bar: Stage) -> None:
    """:func:`add_gravity_profile`'s work; ``bar`` counts the profile points."""
    cfg = problem.config
    t0 = time.perf_counter()
    cfg_fixed = frozen_noise_config(problem, result)
    alt = problem.variant(cfg_fixed)  # one problem and one implied-base scorer for every profile point
    scorer = ImpliedBaseScorer(alt.model, alt.camera_spline, alt.t_samples, alt.knots, alt.config)
    cam = alt.camera_spline.evaluate(alt.t_samples)

    def cost_at(R_w_vo: np.ndarray) -> float:
        c = _profile_cost(alt, scorer, cam, result.scale, R_w_vo)
        bar.update(1, f"cost {c:.6g}")
        return c

    g = result.gravity_vo
    P = np.asarray(problem.info.get("gravity_cov_vo", np.full((3, 3), np.nan)), float)
    if not np.all(np.isfinite(P)):  # no marginal covariance (singular marginals): no tilt directions to probe
        result.info["gravity_profile"] = dict(skipped="no finite marginal gravity covariance to take the tilt "
                                                      "directions from", marginal_sigma_deg=result.gravity_sigma_deg)
        return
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
    set_sigmas(problem, result, result.scale_sigma, max(marginal, prof))
    seconds = record_stage(problem, result, "gravity_profile", t0)
    result.info["gravity_profile"] = dict(delta_deg=float(np.degrees(delta)), cost_0=c0, axes=axes,
                                          marginal_sigma_deg=marginal, profile_sigma_deg=prof, seconds=seconds)


def add_knot_systematic(problem: "SpringProblem", result: SolveResult, pool: PostSolvePool | None = None,
                        cold: "Future[SolveResult] | Deferred | None" = None) -> None:
    """Fold the estimate's sensitivity to the base knot spacing into its sigmas (in place).

    The base knot spacing is a modelling choice (docs/estimator.md, "Systematic sigma terms") to
    which scale and gravity can be more sensitive than their statistical (marginal) sigmas say.
    The problem is solved again at ``knot_systematic_ratio`` x the spacing and, with
    ``knot_systematic_fine``, at ``1 / knot_systematic_ratio`` x (a base that can follow faster
    motion: on a broadband base this is the side that moves the answer), each warm-started from
    this solution (no new initialisation); on noisy VO with ``knot_systematic_cold`` the coarser
    spacing is also solved from scratch, initialisation and noise re-estimation included, because
    under VO noise the cost is flat in gravity and a warm start stays in this solution's basin
    (E12c; docs/estimator.md). The largest changes ``|ds|`` and ``angle(g, g')``
    enter as systematic terms: ``sigma = sqrt(sigma_stat^2 + delta^2)`` (the usual quadrature sum
    of a statistical and a systematic uncertainty). On noisy VO the finer side's scale change is left
    out of ``|ds|`` unless ``knot_systematic_fine_scale_noisy`` (E12d): a finer base follows the VO noise
    and its scale collapses, a bias of that base rather than a spread of this one; its gravity
    change still counts. Skipped, and said so in ``info``, when user
    factors reference base controls (their meaning changes with the spacing). The re-solves run on
    ``pool`` (estimator/post_solve.py; default: one after the other, here). ``cold``: the from-scratch
    solve, already started by :func:`start_cold_knot_resolve` (it does not need this solution, so the
    solver starts it beside the main solve); default: started here, when it applies.
    """
    cfg = problem.config
    t0 = time.perf_counter()
    info = dict(scale_sigma_stat=result.scale_sigma, gravity_sigma_stat_deg=result.gravity_sigma_deg)
    if _user_factors_on_base(problem):
        info["skipped"] = "user factors on base controls"
        result.info["knot_systematic"] = info
        return
    ratios = (cfg.knot_systematic_ratio, 1.0 / cfg.knot_systematic_ratio) if cfg.knot_systematic_fine \
        else (cfg.knot_systematic_ratio,)
    resolves = []
    pool = pool or PostSolvePool(1)
    if cold is None:  # the slowest (from scratch) first, so that the pool's other thread takes the warm ones beside it
        cold = start_cold_knot_resolve(problem, pool)
    progress = pool.progress_for(problem)
    n_total = len(ratios) + (cold is not None)
    with problem.progress.stage("estimator: knot systematic", total=n_total, unit="re-solve") as bar:
        warm = [pool.submit(_knot_resolve, problem, result, problem.knots.dt * r, progress) for r in ratios]
        for r, job in zip(ratios, warm):
            resolves.append(job.result())
            bar.update(1, f"{r:.3g}x spacing: scale {resolves[-1]['scale']:.6g}")
        if cold is not None:
            dt_cold = problem.knots.dt * cfg.knot_systematic_ratio
            resolves.append(_changes(result, cold.result(), dt_cold, cold=True))
            bar.update(1, f"{cfg.knot_systematic_ratio:.3g}x spacing from scratch: scale {resolves[-1]['scale']:.6g}")
    # noisy VO: the finer base's scale is the collapse a finer base shows under VO noise (E12d), not a spread
    fine_scale = cfg.knot_systematic_fine_scale_noisy or problem.camera_smoothing <= 0
    scale_sides = [i for i, r in enumerate(resolves) if fine_scale or r["knot_spacing"] > problem.knots.dt]
    d_s = max(resolves[i]["scale_delta"] for i in scale_sides)
    d_g = max(r["gravity_delta_deg"] for r in resolves)
    set_sigmas(problem, result, np.hypot(result.scale_sigma, d_s), np.hypot(result.gravity_sigma_deg, d_g))
    first = resolves[0]
    info.update(alt_knot_spacing=first["knot_spacing"], alt_scale=first["scale"], scale_delta=d_s,
                scale_delta_from=scale_sides,
                gravity_delta_deg=d_g, alt_converged=all(r["converged"] for r in resolves), resolves=resolves)
    result.info["knot_systematic"] = info
    record_stage(problem, result, "knot_systematic", t0)


def _knot_resolve(problem: "SpringProblem", result: SolveResult, dt_alt: float, progress: Progress | None = None) -> dict:
    """Re-solve at base knot spacing ``dt_alt`` [s] from ``result`` with its noise model; the changes. The
    re-solve reports to ``progress`` (default: the problem's)."""
    # same noise model as the final solve (no re-estimation rounds): only the knot spacing differs
    _, r_alt = warm_resolve(problem, result, frozen_noise_config(problem, result, base_knot_spacing=dt_alt),
                            progress=progress)
    return _changes(result, r_alt, dt_alt, cold=False)


def cold_knot_resolve_applies(problem: "SpringProblem") -> bool:
    """Whether :func:`add_knot_systematic` solves the coarser spacing from scratch (E12c):
    ``knot_systematic_cold``, noisy VO (stage one smoothed the camera) and no user factor on base controls."""
    return bool(problem.config.knot_systematic_cold and problem.camera_smoothing > 0
                and not _user_factors_on_base(problem))


def start_cold_knot_resolve(problem: "SpringProblem", pool: PostSolvePool) -> "Future[SolveResult] | Deferred | None":
    """Start the knot term's from-scratch solve on ``pool`` when it applies (:func:`cold_knot_resolve_applies`),
    else None. It reads only the problem's inputs (VO, spring model, configuration, stage-one camera fit), not
    the main solve's answer or the noise model that solve re-estimates, so it may run beside the main solve
    (estimator/solver.py) with the same result as after it."""
    if not cold_knot_resolve_applies(problem):
        return None
    dt_alt = problem.knots.dt * problem.config.knot_systematic_ratio
    return pool.submit(_solve_cold, problem, dt_alt, pool.progress_for(problem))


def _solve_cold(problem: "SpringProblem", dt_alt: float, progress: Progress | None = None) -> SolveResult:
    """Solve at base knot spacing ``dt_alt`` [s] from scratch (initialisation and noise re-estimation as
    configured, no post-solve steps, no marginals). The solve reports to ``progress`` (default: the problem's)."""
    alt_cfg = problem.config.without_post_solve(base_knot_spacing=dt_alt, scale_model=ScaleModel.CONSTANT)
    return problem.variant(alt_cfg, progress=progress).solve(marginals=False)


def _user_factors_on_base(problem: "SpringProblem") -> bool:
    """Whether a user factor references a base control ``B(j)`` (its meaning changes with the knot spacing)."""
    b_chr = gtsam.Symbol(B(0)).chr()
    return any(gtsam.Symbol(k).chr() == b_chr for f in problem.user_factors for k in f.keys())


def _changes(result: SolveResult, r_alt: SolveResult, dt_alt: float, cold: bool) -> dict:
    """A knot-spacing re-solve's record: its spacing [s], scale, the changes ``|ds|`` and ``angle(g, g')``, and
    for diagnosis its graph cost (comparable with ``result.cost`` for the warm re-solves, which keep the noise
    model), base knot count and wall time [s]."""
    d_g = gravity_change_deg(r_alt, result)
    return dict(knot_spacing=float(dt_alt), scale=float(r_alt.scale), scale_delta=float(abs(r_alt.scale - result.scale)),
                gravity_delta_deg=d_g, converged=bool(r_alt.converged), cold=cold,
                cost=float(r_alt.cost), n_base_knots=int(r_alt.info.get("n_base_knots", 0)),
                seconds=float(r_alt.timings.get("total", float("nan"))))  # its own wall time (re-solves overlap)
