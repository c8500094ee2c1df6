"""The solve loop of a :class:`~springgraph.estimator.problem.SpringProblem`.

1. Start: given, or the multi-start initialisation (:mod:`~springgraph.estimator.initialisation`:
   gravity and scale search, a few LM steps from each start, the lowest cost kept).
2. Levenberg-Marquardt (:mod:`springgraph.lm`, GTSAM semantics).
3. Noise re-estimation and re-solve: variance components of the physics residual
   (``physics_noise: diagonal``), or the deflection noise model re-linearised at the
   solution and rescaled (``deflection``).
4. The result: marginals, autocorrelation inflation, trajectories
   (:func:`build_result`), then the optional gravity profile and knot systematic term
   (:mod:`~springgraph.estimator.uncertainty`; on noisy VO its from-scratch solve starts with step 1,
   on the post-solve pool's thread, since it needs no solution), then the consistency checks
   (:mod:`~springgraph.estimator.consistency`: ``reliable``). A degenerate solution (a sigma
   that could not be computed: singular marginals, e.g. a static camera) is
   ``reliable: false`` from the start (:func:`~springgraph.observability.degenerate_reasons`).
5. With ``scale_model: drift``, the log-scale history (:mod:`~springgraph.estimator.scale_drift`).
6. With ``dense_gravity``, gravity from a dense base under a jerk prior and the scale re-solved given it
   (:mod:`~springgraph.estimator.dense_gravity`, E12f).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import gtsam
import numpy as np

from springgraph.errors import EstimationError
from springgraph.estimator.camera_fit import vo_residuals
from springgraph.estimator.collocation import refine_by_collocation
from springgraph.estimator.config import PhysicsNoise, ScaleModel, SolveResult
from springgraph.estimator.consistency import ModeStart, check_consistency, submit_checks
from springgraph.estimator.information import information_shares
from springgraph.estimator.initialisation import initial_candidates
from springgraph.estimator.scale_drift import solve_scale_drift
from springgraph.estimator.post_solve import Deferred, PostSolvePool
from springgraph.estimator.dense_gravity import apply_dense_gravity
from springgraph.estimator.smoothing_systematic import add_smoothing_systematic, submit_smoothing_resolve
from springgraph.estimator.uncertainty import (add_gravity_profile, add_knot_systematic, autocorr_time,
                                               start_cold_knot_resolve)
from springgraph.factors import G, S
from springgraph.lm import LMReport
from springgraph.observability import UNRELIABLE_PREFIX, degenerate_reasons, observability_warnings, scale_gravity_sigmas
from springgraph.trajectory import Trajectory

if TYPE_CHECKING:  # type hints only: problem.py imports this module
    from concurrent.futures import Future

    from springgraph.estimator.problem import SpringProblem

__all__ = ["initial_start", "solve_problem", "build_result"]


def initial_start(problem: "SpringProblem") -> tuple[gtsam.Values, np.ndarray]:
    """The lowest-cost initialisation start after ``start_iterations`` LM steps, and its ``R_w_vo`` (3, 3) yaw
    reference (the start's own, before the LM steps); ``problem``'s graph is left on that reference."""
    cfg = problem.config
    t0 = time.perf_counter()
    best = None
    starts = []
    with problem.progress.stage("estimator: initialisation", unit="start") as bar:
        bar.note("gravity and scale search")
        cands, init_info = initial_candidates(problem.model, problem.camera_spline, problem.t_samples, problem.knots,
                                              cfg, check=problem.progress.check_cancelled)  # a cancelled re-solve stops
        problem.info["init"] = init_info
        bar.set_total(len(cands))
        for i, c in enumerate(cands):
            problem.set_yaw_reference(c.R_w_vo)
            v = problem.values_from(c.scale, c.R_w_vo, c.base_T)
            v, rep = problem.lm(v, cfg.start_iterations, label=f"start {i + 1}/{len(cands)}: LM")
            starts.append(dict(scale0=c.scale, scale=float(np.exp(v.atVector(S(0))[0])), cost=rep.final_error))
            if best is None or rep.final_error < best[0]:
                best = (rep.final_error, v, c.R_w_vo)
            bar.update(1, f"start {i + 1}/{len(cands)} cost {rep.final_error:.6g} (best {best[0]:.6g})")
    if best is None:
        raise EstimationError("initialisation found no start")
    problem.set_yaw_reference(best[2])
    problem.info["starts"] = starts
    problem.timings["initialisation"] = time.perf_counter() - t0
    return best[1], best[2]


def solve_problem(problem: "SpringProblem", initial: gtsam.Values | None = None,
                  yaw_reference: np.ndarray | None = None, marginals: bool = True) -> SolveResult:
    """Solve ``problem`` from ``initial`` (default: :func:`initial_start`); module docstring, steps 1-4.

    ``yaw_reference`` (3, 3): the ``R_w_vo`` whose yaw the gauge prior holds; default: ``initial``'s
    ``G(0)``, or the initialisation start's. ``marginals``: see :func:`build_result`.
    """
    with PostSolvePool(problem.config.post_solve_workers) as pool:
        # the knot term's from-scratch solve needs no solution: it starts now, beside this one (post_solve.py)
        cold = start_cold_knot_resolve(problem, pool) if problem.config.knot_systematic else None
        return _solve_with_pool(problem, pool, cold, initial, yaw_reference, marginals)


def _solve_with_pool(problem: "SpringProblem", pool: PostSolvePool, cold: "Future[SolveResult] | Deferred | None",
                     initial: gtsam.Values | None, yaw_reference: np.ndarray | None, marginals: bool) -> SolveResult:
    """:func:`solve_problem` with its post-solve ``pool`` and the knot term's from-scratch solve ``cold``
    (None: it does not apply) already started."""
    cfg = problem.config
    t_all = time.perf_counter()
    if initial is None:
        values, R_ref = initial_start(problem)
    else:
        values, R_ref = initial, initial.atRot3(G(0)).matrix()
    problem.set_yaw_reference(R_ref if yaw_reference is None else yaw_reference)
    t0 = time.perf_counter()
    deflection = cfg.physics_noise is PhysicsNoise.DEFLECTION
    auto_jerk = problem.spec.jerk is not None and any(problem.jerk_psd_auto)
    if auto_jerk:  # "auto" jerk PSD: first estimate from the start's base (E7b)
        problem.set_jerk_psds(problem.estimate_jerk_psds(values))
    if deflection:
        problem.update_whitening(values)
    values, rep = problem.lm(values, cfg.max_iterations)
    reports = [rep]
    if deflection:  # re-linearise the noise model at the solution, rescale it (variance factor), re-solve
        for _ in range(2 if cfg.reweight else 1):
            r_w, _ = problem.physics.evaluate(values, jacobians=False)
            c = float(np.sqrt(np.mean(r_w ** 2))) if cfg.reweight else 1.0
            problem.update_whitening(values, c)
            values, rep = problem.lm(values, cfg.max_iterations, label=f"estimator: LM, noise round {len(reports)}")
            reports.append(rep)
            if abs(np.log(c)) < 0.1:
                break
    elif cfg.reweight:
        for _ in range(cfg.reweight_rounds):
            r = problem.physics_residuals(values)
            s_lin, s_ang = problem.physics_sigmas
            sl = s_lin * np.sqrt(np.mean((r[:, :3] / s_lin) ** 2))
            sa = s_ang * np.sqrt(np.mean((r[:, 3:] / s_ang) ** 2))
            if cfg.physics_sigma_floor is not None:  # a variance component must not collapse to zero
                sl, sa = max(sl, cfg.physics_sigma_floor[0]), max(sa, cfg.physics_sigma_floor[1])
            change = max(abs(np.log(sl / s_lin)), abs(np.log(sa / s_ang)))
            problem.set_physics_sigmas((float(sl), float(sa)))
            if auto_jerk:  # the prior's strength re-estimated with the noise (E7b); sigma ~ sqrt(q)
                q_old, q_new = problem.spec.jerk_psds, problem.estimate_jerk_psds(values)
                change = max([change] + [0.5 * abs(np.log(b / a)) for a, b in zip(q_old, q_new) if a and b])
                problem.set_jerk_psds(q_new)
            values, rep = problem.lm(values, cfg.max_iterations, label=f"estimator: LM, noise round {len(reports)}")
            reports.append(rep)
            if change < 0.1:
                break
    problem.timings["solve"] = time.perf_counter() - t0
    problem.solution = values  # the solved values (before the post-solve re-solves), e.g. to warm-start a smoother
    result = build_result(problem, values, reports, time.perf_counter() - t_all, marginals)
    if cfg.information_shares:  # where scale and gravity came from (estimator/information.py)
        result.info["information_shares"] = problem.info["information_shares"] = information_shares(problem, values)
    if cfg.gravity_profile:
        add_gravity_profile(problem, result)
    # the knot-spacing term and the consistency checks re-solve independently: side by side (post_solve.py)
    pending = submit_checks(problem, result, pool) if cfg.consistency_check else None
    smoothing = submit_smoothing_resolve(problem, result, pool)  # E12e, beside the knot term's re-solves
    if cfg.knot_systematic:
        add_knot_systematic(problem, result, pool, cold)
    add_smoothing_systematic(problem, result, smoothing)
    if cfg.consistency_check:
        check_consistency(problem, result, pending)
    if cfg.scale_model is ScaleModel.DRIFT:  # the log-scale history, with the systematic terms above
        result.info["scale_drift"] = problem.info["scale_drift"] = solve_scale_drift(problem, values, result)
    if cfg.dense_gravity:  # gravity from a dense base under a jerk prior, the scale re-solved given it (E12f)
        result = apply_dense_gravity(problem, result)
    if cfg.refine == "collocation":  # an ambiguous answer's gravity modes re-solved without the broadband bias
        result = _refine_ambiguous(problem, result, values)
    return result


def _refine_ambiguous(problem: "SpringProblem", result: SolveResult, values: gtsam.Values) -> SolveResult:
    """``refine: collocation``: when the gravity-mode check did not reject the other mode, both modes re-solved
    by collocation (estimator/collocation.py); otherwise ``result`` as is, with the reason in ``info``."""
    mode = result.info.get("consistency", {}).get("gravity_mode")
    alt = problem.alternative_mode
    if mode is None or mode["passed"] or alt is None:
        why = ("no gravity-mode check ran (consistency_check: false)" if mode is None else
               "the gravity-mode check rejected the other mode: the two-stage answer stands")
        result.info["refine"] = dict(applied=False, reason=why)
        return result
    starts = [ModeStart("two-stage solution", float(result.scale), result.R_w_vo, problem.base_spline(values)), alt]
    return refine_by_collocation(problem, result, starts)


def build_result(problem: "SpringProblem", values: gtsam.Values, reports: list[LMReport],
                 total: float, marginals: bool = True) -> SolveResult:
    """The :class:`SolveResult` at the solution ``values``: marginal sigmas inflated by the residuals'
    autocorrelation time, trajectories at the VO timestamps, residuals, timings [s] and info.

    ``marginals`` False: the sigmas and covariances are NaN and not checked (no observability warnings, no
    degenerate ``reliable: false``): for an internal re-solve (knot spacing, the other gravity mode) that
    reads only the estimates, the cost and the residuals; it saves the marginals' linearisation and
    elimination (about 0.5 s at 300 s of VO)."""
    cfg = problem.config
    t0 = time.perf_counter()
    if marginals:
        with problem.progress.stage("estimator: marginals"):
            sig = scale_gravity_sigmas(problem.graph, values, S(0), G(0))
    else:
        nan = float("nan")
        sig = dict(scale_sigma=nan, log_scale_sigma=nan, gravity_sigma_deg=nan, gravity_cov_vo=np.full((3, 3), nan),
                   scale_gravity_cov_vo=np.full(3, nan))
    problem.timings["marginals"] = time.perf_counter() - t0
    r_phys = problem.physics_residuals(values)
    infl = np.sqrt(autocorr_time(r_phys)) if cfg.correlation_inflation else 1.0
    scale = float(np.exp(values.atVector(S(0))[0]))
    R_w_vo = values.atRot3(G(0)).matrix()
    g_vo = R_w_vo.T @ np.array([0.0, 0.0, -1.0])
    scale_sigma = sig["scale_sigma"] * infl
    grav_sigma = sig["gravity_sigma_deg"] * infl
    warnings = observability_warnings(scale, scale_sigma, grav_sigma, cfg.scale_rel_warn,
                                      cfg.gravity_warn_deg) if marginals else []
    degenerate = degenerate_reasons(scale, scale_sigma, grav_sigma) if marginals else []
    warnings[:0] = [UNRELIABLE_PREFIX + r for r in degenerate]
    last = reports[-1]
    if not last.converged:
        warnings.append(f"LM did not converge in {last.iterations} iterations")
    warnings += problem.vo_segments.warnings  # VO gaps: what was left out (estimator/segments.py)
    # trajectories at the VO timestamps; the base is clamped to the span the physics samples constrain
    # (past the last sample the spline's trailing controls are free and can run away on long windows)
    base_sp = problem.base_spline(values)
    lo, hi = base_sp.valid_range()
    lo, hi = max(lo, float(problem.t_samples[0])), min(hi, float(problem.t_samples[-1]))
    t_vo = problem.vo.t
    T_w_b = base_sp.pose(np.clip(t_vo, lo, hi))
    cam_sp = problem.camera_spline_vo(values)
    T_vo_c = cam_sp.pose(np.clip(t_vo, *cam_sp.valid_range()))
    T_w_c = T_vo_c.copy()
    T_w_c[:, :3, :3] = R_w_vo @ T_vo_c[:, :3, :3]
    T_w_c[:, :3, 3] = scale * T_vo_c[:, :3, 3] @ R_w_vo.T
    lin_s = [r.linearize_seconds for r in reports]
    lin = [x for xs in lin_s for x in xs]
    its = [x for r in reports for x in r.iteration_seconds]
    problem.timings.update(
        total=total, lm_seconds=sum(r.total_seconds for r in reports),
        linearize_mean=float(np.mean(lin)) if lin else float("nan"),
        iteration_mean=float(np.mean(its)) if its else float("nan"),
    )
    if problem.spec.jerk is not None:
        problem.info["jerk_psds"] = dict(trans=problem.spec.jerk_psds[0], rot=problem.spec.jerk_psds[1],
                                         estimated=list(problem.jerk_psd_auto))
    problem.info.update(n_physics_factors=len(problem.physics.factor_ranges), n_samples=len(problem.t_samples),
                        n_base_knots=problem.knots.count, n_factors=int(problem.graph.size()),
                        lm_iterations_per_round=[r.iterations for r in reports],
                        log_scale_sigma=sig["log_scale_sigma"] * infl,
                        gravity_cov_vo=sig["gravity_cov_vo"] * infl**2,
                        scale_gravity_cov_vo=sig["scale_gravity_cov_vo"] * infl**2)
    return SolveResult(
        base=Trajectory(t_vo, T_w_b, "base"), camera=Trajectory(t_vo, T_w_c, "camera"),
        scale=scale, scale_sigma=float(scale_sigma), R_w_vo=R_w_vo, gravity_vo=g_vo,
        gravity_sigma_deg=float(grav_sigma), cost=float(last.final_error),
        iterations=int(sum(r.iterations for r in reports)), converged=bool(last.converged), warnings=warnings,
        knot_spacing=problem.knots.dt, camera_knot_spacing=problem.camera_spline.dt,
        formulation=cfg.formulation.value, sigma_inflation=float(infl), physics_sigmas=problem.physics_sigmas,
        vo_sigmas=problem.vo_sigmas, timings=dict(problem.timings), info=dict(problem.info),
        segments=[seg.to_dict() for seg in problem.vo_segments.segments],
        residual_t=problem.t_samples.copy(), physics_residuals=r_phys, vo_residuals=vo_residuals(cam_sp, problem.vo),
        reliable=not degenerate,
    )
