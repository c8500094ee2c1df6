"""Collocation refinement (``refine: collocation``): the two-stage answer re-solved without its broadband bias.

The two-stage formulation differentiates the 30 Hz VO twice and holds the base to a band limit;
on a broadband base both bias scale and gravity (docs/BENCH.md, "Collocation"). The collocation
formulation (docs/estimator.md, "Formulations", "Collocation refinement") removes both, but its
basin is narrow in the base: started from the implied base it flips. This module starts it where
it converges, from the two-stage solution itself:

1. the starts are the gravity modes the two-stage solve found: its solution and, when the
   consistency check found a different one, that alternative, each with its *solved* base (a
   band-limited, hence smooth, base: the start a dense base under a jerk prior needs);
2. each start is solved by the collocation problem (joint camera spline at three knots per
   frame, one physics sample per camera knot, a dense base under a white-noise-on-jerk prior
   whose PSD is estimated with the physics sigmas, E7b);
3. the solutions are compared by their profile likelihood (E19): the variance components
   differ between solutions, so the graph cost alone does not compare them;
4. the lower one is reported, and the other mode's separation stays in the sigmas with ``reliable``
   false whenever the two solutions end in different modes, whatever their likelihood ratio: on
   18 s recorded windows the profile likelihood chose the wrong mode by large ratios, so a refined
   choice between modes is not trusted yet (docs/BENCH.md, "Collocation refinement"); the distance
   to the two-stage answer (another base model's) then enters the sigmas too. A refined result is
   reliable only when both starts reach the same mode.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import TYPE_CHECKING

import gtsam
import numpy as np
from scipy.stats import chi2

from springgraph.estimator.config import Formulation, ScaleModel, SolveConfig, SolveResult
from springgraph.estimator.consistency import SAME_MODE_DEG, ModeStart
from springgraph.estimator.graph import GraphSpec
from springgraph.factors.priors import jerk_sigma
from springgraph.estimator.uncertainty import set_sigmas
from springgraph.metrics import gravity_error_deg
from springgraph.observability import UNRELIABLE_PREFIX
from springgraph.spline import SplitPoseSpline
from springgraph.spline_fit import fit_pose_spline
from springgraph.trajectory import Trajectory

if TYPE_CHECKING:  # type hints only: problem.py imports the solver, which imports this module
    from springgraph.estimator.problem import SpringProblem

__all__ = ["collocation_config", "profile_nll", "refine_by_collocation"]

KNOTS_PER_FRAME = 3
"""Camera knots (and physics samples) per VO frame interval of the collocation problem."""


def collocation_config(config: SolveConfig, frame_dt: float) -> SolveConfig:
    """The collocation problem's settings from ``config`` (its VO, spring and robust settings kept) for VO
    frames ``frame_dt`` [s] apart: docs/estimator.md, "Formulations", "Collocation"."""
    return replace(config, formulation=Formulation.JOINT, camera_knot_spacing=frame_dt / KNOTS_PER_FRAME,
                   physics_sample_rate=KNOTS_PER_FRAME / frame_dt, base_knot_spacing=config.refine_base_knot_spacing,
                   jerk_psd_trans="auto", jerk_psd_rot="auto", reweight=True, reweight_rounds=5,
                   physics_sigma_floor=config.physics_sigma_floor or (0.01, 0.1),
                   knot_systematic=False, smoothing_systematic=False,
                   gravity_profile=False, consistency_check=False, information_shares=False,
                   scale_model=ScaleModel.CONSTANT, refine="none")


def profile_nll(problem: "SpringProblem", cost: float) -> float:
    """Profile negative log-likelihood of a solution of graph cost ``cost`` under ``problem``'s current noise
    model, up to a constant common to every solution of ``problem``:

        L = C + sum_g n_g log sigma_g                                                          (E19)

    ``C`` the graph cost (half chi^2, robust), ``g`` over the variance components estimated per
    solve: the physics sigmas (3 dims per sample each, m/s^2 and rad/s^2) and the jerk prior's
    sigmas ``sqrt(11/20 q h^5)`` (3 dims per quadruple per channel). The VO and camera-prior
    sigmas are the same for every solution and drop out. Two solutions with different variance
    components are compared by ``L`` (the Gaussian normalisation ``log sigma`` per dimension),
    not by ``C``.
    """
    sl, sa = problem.physics_sigmas
    nll = float(cost) + 3 * len(problem.t_samples) * (np.log(sl) + np.log(sa))
    jerk = problem.spec.jerk
    if jerk is not None:  # one row per quadruple; a channel without a PSD has a fixed sigma, common to all
        nll += sum(3 * jerk.N * np.log(jerk_sigma(q, problem.knots.dt)) for q in problem.spec.jerk_psds if q)
    return float(nll)


def _base_controls(coll: "SpringProblem", base: SplitPoseSpline) -> np.ndarray:
    """World base controls (K, 4, 4) on ``coll``'s knot grid fitted to ``base`` sampled at ``coll``'s samples."""
    t = coll.t_samples
    T = base.pose(np.clip(t, *base.valid_range()))
    sp = fit_pose_spline(Trajectory(t, T), coll.knots.dt, coll.knots.order, max_nfev=10)
    if sp.num_knots != coll.knots.count:
        raise RuntimeError(f"base start has {sp.num_knots} controls, the grid {coll.knots.count}")
    return sp.T_ctrl


def _psd_systematic(coll: "SpringProblem", best: SolveResult, values: gtsam.Values, ratio: float) -> dict:
    """Re-solve ``coll`` from its solution ``values`` with the jerk PSDs ``ratio`` x the estimated ones and the
    solution's physics sigmas (E20): the changes of scale [m per VO unit] and gravity [deg].

    The PSDs are estimated from the solved base (E7b), a posterior mean, which is smoother than the
    base it estimates: the estimate is biased low (measured 2-5x on the hand-held and recorded bases,
    docs/BENCH.md), and a prior too stiff pushes the base's misfit into scale and gravity. The change
    under a prior ``ratio`` x looser is the prior's systematic term, as the knot spacing's is for
    the two-stage base (E12)."""
    q = coll.spec.jerk_psds
    alt_cfg = replace(coll.config, reweight=False, jerk_psd_trans=ratio * q[0], jerk_psd_rot=ratio * q[1],
                      physics_sigma_lin=best.physics_sigmas[0], physics_sigma_ang=best.physics_sigmas[1])
    alt = coll.variant(alt_cfg)
    r = alt.solve(values, yaw_reference=best.R_w_vo)
    return dict(ratio=float(ratio), jerk_psds=[float(ratio * x) for x in q], scale=float(r.scale),
                scale_delta=float(abs(r.scale - best.scale)),
                gravity_delta_deg=float(gravity_error_deg(best.gravity_vo, r.gravity_vo)),
                converged=bool(r.converged))


def refine_by_collocation(problem: "SpringProblem", result: SolveResult, starts: list[ModeStart]) -> SolveResult:
    """Re-solve ``problem`` (solved, ``result``) by collocation from each of ``starts``; module docstring.

    Returns the collocation result of the lowest profile likelihood (E19), its ``info["refine"]``
    holding every start's outcome and the two-stage answer, ``reliable`` false (and the sigmas
    widened by the modes' separation, as :func:`~springgraph.estimator.consistency.widen_for_mode`)
    when another start ends in another mode; the two-stage result's own reasons for ``reliable:
    false`` are replaced by this test, except a degenerate (singular) solution's.
    """
    cfg = problem.config
    t0 = time.perf_counter()
    frame_dt = float(np.median(np.diff(problem.vo.t)))
    ccfg = collocation_config(cfg, frame_dt)
    with problem.progress.stage("estimator: collocation problem"):  # its own camera fit: 3 knots per frame
        coll = problem.variant(ccfg, reuse_camera_fit=False)
    spec0 = coll.spec
    outcomes: list[dict] = []
    solved: list[tuple[float, SolveResult, dict, gtsam.Values, GraphSpec]] = []
    for st in starts:
        coll.set_spec(spec0)  # every start from the same noise model and PSDs
        values = coll.values_from(st.scale, st.R_w_vo, _base_controls(coll, st.base))
        with problem.progress.stage(f"estimator: collocation from the {st.label}"):
            r = coll.solve(values, yaw_reference=st.R_w_vo)
        nll = profile_nll(coll, r.cost)
        o = dict(start=st.label, scale_start=float(st.scale), scale=float(r.scale),
                 gravity_vo=np.asarray(r.gravity_vo).tolist(), nll=nll, cost=float(r.cost),
                 physics_sigmas=[float(x) for x in r.physics_sigmas], jerk_psds=r.info.get("jerk_psds"),
                 converged=bool(r.converged), seconds=float(r.timings.get("total", 0.0)))
        outcomes.append(o)
        solved.append((nll, r, o, gtsam.Values(coll.solution), coll.spec))
    solved.sort(key=lambda x: x[0])
    nll, best, _, best_values, best_spec = solved[0]
    coll.set_spec(best_spec)
    with problem.progress.stage("estimator: collocation, jerk-prior systematic"):
        psd_sys = _psd_systematic(coll, best, best_values, cfg.refine_psd_ratio)
    info: dict = dict(applied=True, starts=outcomes, chosen=solved[0][2]["start"],
                      two_stage=dict(scale=float(result.scale), scale_sigma=float(result.scale_sigma),
                                     gravity_vo=np.asarray(result.gravity_vo).tolist(),
                                     gravity_sigma_deg=float(result.gravity_sigma_deg),
                                     reliable=bool(result.reliable),
                                     reasons=list(result.info.get("consistency", {}).get("reasons", []))))
    reasons: list[str] = []
    if not best.converged:
        reasons.append("the collocation solve did not converge")
    tau = max(best.sigma_inflation ** 2, 1.0)
    threshold = float(chi2.ppf(1.0 - cfg.consistency_alpha, 2))
    info["psd_systematic"] = psd_sys
    set_sigmas(coll, best, float(np.hypot(best.scale_sigma, psd_sys["scale_delta"])),
               float(np.hypot(best.gravity_sigma_deg, psd_sys["gravity_delta_deg"])))
    d_s, d_g = 0.0, 0.0  # the largest distance to another mode (scale [m per VO unit], gravity [deg])
    for nll_o, r_o, o, _, _ in solved[1:]:
        angle = gravity_error_deg(best.gravity_vo, r_o.gravity_vo)
        lr = 2.0 * (nll_o - nll) / tau
        o.update(angle_deg=float(angle), lr=float(lr), threshold=threshold)
        if angle < SAME_MODE_DEG:
            continue
        # the other mode stays in the sigmas whatever its likelihood ratio: on 18 s recorded windows the
        # profile likelihood chose the wrong mode with LRs far above the threshold (docs/BENCH.md,
        # "Collocation refinement"), so a refined choice between modes is not trusted yet
        d_s, d_g = max(d_s, abs(r_o.scale - best.scale)), max(d_g, angle)
        verdict = "fits nearly as well" if lr <= threshold else "fits worse, but a refined choice is not validated"
        reasons.append(f"a collocation solution with gravity {angle:.0f} deg away {verdict} (likelihood ratio "
                       f"{lr:.1f}, threshold {threshold:.1f}): gravity ambiguous")
    if reasons:  # not reliable: the two-stage answer, another base model's, counts as another mode too
        d_s = max(d_s, abs(result.scale - best.scale))
        d_g = max(d_g, gravity_error_deg(best.gravity_vo, result.gravity_vo))
        set_sigmas(coll, best, float(np.hypot(best.scale_sigma, d_s)), float(np.hypot(best.gravity_sigma_deg, d_g)))
    best.warnings[:0] = [UNRELIABLE_PREFIX + r for r in reasons]
    best.warnings += problem.vo_segments.warnings  # VO gaps: what the solved segment left out
    best.segments = list(result.segments)
    best.reliable = best.reliable and not reasons  # a degenerate (singular) solution is unreliable already
    info["reasons"] = reasons
    best.info["refine"] = info
    best.timings["two_stage"] = float(result.timings.get("total", 0.0))
    best.timings["refine"] = time.perf_counter() - t0
    best.timings["total"] = best.timings["two_stage"] + best.timings["refine"]
    return best
