"""Gravity from a dense base under a jerk prior (``dense_gravity: true``, E12f; experimental, off by default).

The knot rule (E8) keeps the base slower than the spring, which is what holds the scale, but the base
spline's misfit tilts gravity: noise-free VO on 0.297 s knots is 5.5 deg off on the smooth bench base
(docs/BENCH.md, "The base knot spacing's part"). A dense base (``dense_gravity_knot_spacing``, 0.05 s)
under the white-noise-on-jerk prior (E7) has no such misfit, and its gravity stays right where its scale
does not (docs/BENCH.md, "A dense base under a jerk prior"). So, after the solve and its post-solve terms:

1. The prior's PSDs per channel come from the answer's own base spline, in E7b's form, third differences
   at the dense spacing ``h`` over the physics samples' span:

       q = mean |Delta^3 x|^2 / (11/20 h^5)     (x: base positions [m] or rotation vectors [rad])     (E12f)

   They are taken from the band-limited base, not re-estimated on the dense one: there they run away
   under VO noise (``jerk_psd_*: auto`` collapses the scale).
2. The dense problem is solved warm from the answer (same stage-one camera fit, physics sigmas
   re-estimated as in any solve). Its gravity is kept.
3. The knot problem is re-solved warm with ``G(0)`` held there by a tight prior (1e-4 rad). Its scale,
   gravity and trajectories become the answer's.
4. Sigmas. The scale's gets the change of ``log s`` from holding gravity, in quadrature, as the systematic
   terms do. The gravity's is the larger of the answer's and the dense solve's statistical one. That is
   conservative: the dense solve's own sigma alone was too small on recorded bases (3.5 sigma off).

The dense gravity is used only within :data:`GATE_SIGMAS` (3) of the answer's gravity sigma: beyond, the
two base models disagree by more than the answer says it knows, and the answer stays (a warning says so).
On noise-free VO of the footfall base a right answer (2 deg) went to the flipped mode (177 deg) in the
dense solve: 92 sigma. Over issue 12's grid and the video clips the largest move was 2.1 sigma.
The checks (``reliable``, warnings) stay those of the knot answer. A failed step leaves the answer as it
was, with the reason in ``info.dense_gravity``.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from springgraph.errors import SpringgraphError
from springgraph.estimator.config import SolveResult
from springgraph.estimator.uncertainty import gravity_change_deg, record_stage, set_sigmas
from springgraph.factors import G
from springgraph.factors.priors import gravity_hold
from springgraph.lie import so3_log
from springgraph.observability import observability_warnings
from springgraph.spline import SplitPoseSpline

if TYPE_CHECKING:
    from springgraph.estimator.problem import SpringProblem

PSD_FLOOR = 1e-2  # m^2/s^5, rad^2/s^5: no stiffer than the jerk prior's floor (SolveConfig.jerk_psd_floor)
HOLD_SIGMA_RAD = 1e-4  # the prior holding G(0) at the dense base's gravity
GATE_SIGMAS = 3.0  # the dense base's gravity is used only within this many of the answer's gravity sigmas


def base_jerk_psds(base: SplitPoseSpline, t0: float, t1: float, h: float,
                   factor: float = 1.0) -> tuple[float, float]:
    """White-noise-on-jerk PSDs ``(q_trans [m^2/s^5], q_rot [rad^2/s^5])`` of ``base`` over ``[t0, t1]`` [s] at
    step ``h`` [s] (E12f), times ``factor`` (a benchmark's probe), each floored at :data:`PSD_FLOOR`."""
    T = base.pose(np.arange(t0, t1, h))
    if len(T) < 8:
        raise SpringgraphError(f"dense_gravity: {t1 - t0:.2f} s is too short for third differences at {h} s")
    rv = np.array([so3_log(T[0, :3, :3].T @ R) for R in T[:, :3, :3]])
    q = lambda x: max(factor * float(np.mean(np.diff(x, 3, axis=0) ** 2) / (11 / 20 * h ** 5)), PSD_FLOOR)
    return q(T[:, :3, 3]), q(rv)


def _not_applied(problem: "SpringProblem", result: SolveResult, t0: float, reason: str, **extra) -> SolveResult:
    """``result`` as it was, with why E12f did not apply in ``info.dense_gravity`` and the stage's time."""
    result.info["dense_gravity"] = dict(applied=False, reason=reason, **extra)
    record_stage(problem, result, "dense_gravity", t0)
    return result


def apply_dense_gravity(problem: "SpringProblem", result: SolveResult) -> SolveResult:
    """``result`` with its gravity from the dense base and its scale, trajectories and sigmas re-solved
    given that gravity (module docstring, steps 1-4); ``result`` as is when a step fails (reason in info)."""
    t0 = time.perf_counter()
    cfg = problem.config
    h = cfg.dense_gravity_knot_spacing
    if not (np.isfinite(result.scale_sigma) and np.isfinite(result.gravity_sigma_deg)) or problem.solution is None:
        result.info["dense_gravity"] = dict(applied=False, reason="the answer has no finite sigmas")
        return result
    try:
        base = problem.base_spline(problem.solution)
        q_t, q_r = base_jerk_psds(base, float(problem.t_samples[0]), float(problem.t_samples[-1]), h)
        dense = problem.variant(cfg.without_post_solve(base_knot_spacing=h, jerk_psd_trans=q_t, jerk_psd_rot=q_r))
        r_dense = dense.solve(dense.values_from_base(result.scale, result.R_w_vo, base), yaw_reference=result.R_w_vo)
        moved_deg = gravity_change_deg(result, r_dense)
        if not moved_deg <= GATE_SIGMAS * result.gravity_sigma_deg:  # the two base models disagree: keep the answer
            why = (f"the dense base's gravity is {moved_deg:.1f} deg from the answer's, beyond {GATE_SIGMAS:g} sigma "
                   f"({result.gravity_sigma_deg:.2g} deg)")
            result.warnings.append(f"dense_gravity not applied: {why}; the knot-base answer is reported")
            return _not_applied(problem, result, t0, why, jerk_psds=[q_t, q_r],
                                dense_gravity_vo=np.asarray(r_dense.gravity_vo).tolist())
        held_problem = problem.variant(cfg.without_post_solve())
        held_problem.add_factor(gravity_hold(G(0), r_dense.R_w_vo, HOLD_SIGMA_RAD))
        held = held_problem.solve(problem.solution, yaw_reference=np.asarray(r_dense.R_w_vo), marginals=False)
    except (SpringgraphError, RuntimeError, ValueError, np.linalg.LinAlgError) as exc:
        return _not_applied(problem, result, t0, f"{type(exc).__name__}: {exc}")
    if not (held.scale > 0 and np.all(np.isfinite(held.gravity_vo)) and np.isfinite(r_dense.gravity_sigma_deg)):
        return _not_applied(problem, result, t0, "a re-solve gave no finite answer")
    d_log_s = float(np.log(held.scale / result.scale))
    moved_deg = gravity_change_deg(result, held)  # the held answer's (within 1e-4 rad of the dense one's)
    sigma_rel = float(np.hypot(result.scale_sigma / result.scale, d_log_s))
    sigma_g = float(max(result.gravity_sigma_deg, r_dense.gravity_sigma_deg))
    knot_answer = dict(scale=float(result.scale), scale_sigma=float(result.scale_sigma),
                       gravity_vo=np.asarray(result.gravity_vo).tolist(),
                       gravity_sigma_deg=float(result.gravity_sigma_deg))
    # the observability warnings of the knot answer's estimate go; set_sigmas writes those of the new one
    stale = set(observability_warnings(result.scale, result.scale_sigma, result.gravity_sigma_deg,
                                       cfg.scale_rel_warn, cfg.gravity_warn_deg))
    out = replace(result, scale=held.scale, R_w_vo=held.R_w_vo, gravity_vo=held.gravity_vo, base=held.base,
                  camera=held.camera, residual_t=held.residual_t, physics_residuals=held.physics_residuals,
                  vo_residuals=held.vo_residuals, warnings=[w for w in result.warnings if w not in stale],
                  info=dict(result.info))
    set_sigmas(problem, out, sigma_rel * held.scale, sigma_g)
    out.info["dense_gravity"] = dict(
        applied=True, knot_spacing=h, jerk_psds=[q_t, q_r], gravity_moved_deg=moved_deg, log_scale_change=d_log_s,
        dense=dict(scale=float(r_dense.scale), scale_sigma=float(r_dense.scale_sigma),
                   gravity_vo=np.asarray(r_dense.gravity_vo).tolist(),
                   gravity_sigma_deg=float(r_dense.gravity_sigma_deg), physics_sigmas=list(r_dense.physics_sigmas)),
        knot_answer=knot_answer)
    problem.solution = held_problem.solution
    record_stage(problem, out, "dense_gravity", t0)
    return out
