"""Post-solve consistency checks: is the answer right, or honestly uncertain, or neither?

A solve can converge, with tight sigmas, on a wrong answer when the model cannot
explain the data (a broadband base that the base spline cannot follow pushes the
misfit into scale and gravity, docs/estimator.md, "Consistency checks"). The checks
here look for the signatures of that and set ``result.reliable = False`` with the
reasons first in ``result.warnings``:

1. **Gravity mode.** The problem is re-solved from the opposite gravity (up and down
   swapped in the VO frame; scale and base re-initialised for it by the implied-base
   scan, :func:`~springgraph.estimator.initialisation.starts_for_up`), with the
   solution's noise model. If that solve reaches a different gravity that the data do
   not reject, the two cannot be told apart. Two tests, both must reject it:

   - the likelihood ratio ``LR = 2 (C_alt - C) / tau > chi2_2(1 - alpha)`` (``C`` half
     chi^2, ``tau`` the physics residuals' integrated autocorrelation time, the same
     inflation the marginals carry, 2 degrees of freedom for the gravity tilt);
   - since the model is misspecified where this matters (a base it cannot follow), the
     misspecification-robust form of the same comparison (Vuong 1989, "Likelihood ratio
     tests for model selection and non-nested hypotheses", Econometrica 57): with
     ``d_i = rho(|w_alt,i|) - rho(|w_i|)`` the per-sample robust cost differences of the
     whitened physics residuals, ``z = sum d_i / sqrt(n var(d) tau_d) > Phi^-1(1 - alpha)``
     (``tau_d`` the integrated autocorrelation time of ``d``): the alternative must be
     worse consistently over the recording, not by a few samples. ``z`` treats its variance
     (one autocorrelation time of a misfit that can favour different modes in different
     parts of the recording) as known; the decision uses the same comparison in the form that
     assumes nothing about the dependence within a stretch of the recording and carries the
     variance's own uncertainty (the group-mean t-test of Ibragimov and Mueller 2010,
     "t-statistic based correlation and heterogeneity robust inference", J. Business &
     Economic Statistics 28): ``d`` split into ``q = consistency_groups`` consecutive groups
     with means ``m_j``, ``t = mean(m) / (std(m) / sqrt(q)) > t_{q-1}(1 - alpha)`` (3.73 for
     16 groups at 1e-3, against z's 3.09). ``z`` is recorded beside it.

   A lower alternative cost means the solve missed the better mode. Either way the
   reported gravity is not reliable, and the two modes' separation enters the sigmas as a
   systematic term (``sigma = sqrt(sigma^2 + delta^2)``, as the knot-spacing term does): the
   result is then honestly uncertain, not confidently wrong, whichever mode is the right one.
2. **Convergence.** LM stopped without converging.
3. **Stability under the base model** (with ``knot_systematic``): the change of scale
   or gravity when the base knot spacing is made coarser, in units of the
   statistical sigma, above ``consistency_knot_z``: the base model, not the data,
   decides the answer.
4. **Gravity mode under the base spacing** (``consistency_spacing_mode``; clean VO only, whose
   base knots come from ``base_knot_factor``): the problem solved again from scratch
   (initialisation included, not warm-started) at the spacing of ``base_knot_factor_noisy``.
   A gravity 30 deg or more away, or a scale that differs by more than ``consistency_spacing_scale``
   in log (0.2: 22 %), means the base model picks the answer. The coarser base's answer
   is then the one reported (the base that cannot follow the spring's ringing, E8's own rule),
   after its own knot-systematic term and checks 1-3, and their verdict is the result's: reliable
   if they pass (a warning says the finer base disagreed), else unreliable with the distance to
   the finer base's answer in the sigmas as in check 1. On broadband bases with noise-free VO
   the finer spacing can follow part of the spring's own motion and lands in the flipped mode
   where the coarser one does not (docs/BENCH.md, "Gravity mode under the base spacing"), or in the
   right mode with the scale 20-80 % low (docs/BENCH.md, "Check 4 on the scale").
5. **Scale of the two halves** (``consistency_halves``, estimator/halves_check.py): each half of the VO solved
   from scratch; scales more than a factor 1.65 apart: the VO's scale changes along the recording.

Each check's numbers are in ``result.info["consistency"]``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.stats import chi2, norm
from scipy.stats import t as student_t

from springgraph.estimator.config import ScaleModel, SolveResult
from springgraph.estimator.halves_check import half_solve, halves_check_applies, halves_reason, halves_verdict, widen_for_halves
from springgraph.estimator.initialisation import starts_for_up
from springgraph.estimator.post_solve import PostSolvePool
from springgraph.estimator.uncertainty import add_knot_systematic, autocorr_time, frozen_noise_config, set_sigmas
from springgraph.huber_gn import huber_loss
from springgraph.metrics import gravity_error_deg
from springgraph.observability import UNRELIABLE_PREFIX
from springgraph.progress import Progress
from springgraph.spline import SplitPoseSpline

if TYPE_CHECKING:  # type hints only: problem.py imports the solver, which imports this module
    from springgraph.estimator.problem import SpringProblem

__all__ = ["UNRELIABLE_PREFIX", "ModeStart", "PendingChecks", "check_consistency", "gravity_mode_check", "group_mean_t",
           "spacing_mode_check", "submit_checks", "vuong_z"]

SAME_MODE_DEG = 30.0
"""An alternative solve that ends within this angle [deg] of the solution found the same mode."""


@dataclass(frozen=True)
class ModeStart:
    """A gravity mode as a start (``refine: collocation``): ``scale`` [m per VO unit], ``R_w_vo`` (3, 3) and
    the world base spline ``base`` of its solve."""

    label: str
    scale: float
    R_w_vo: np.ndarray
    base: SplitPoseSpline


def gravity_mode_check(problem: "SpringProblem", result: SolveResult, progress: Progress | None = None) -> dict:
    """Re-solve from the opposite gravity with the solution's noise model (module docstring, check 1); the
    re-solve reports to ``progress`` (default: the problem's).

    Returns ``passed``, the alternative's ``gravity_vo``, ``scale``, ``angle_deg`` to the solution,
    ``cost`` and ``cost_solution`` (half chi^2), the test statistic ``lr = 2 dC / tau`` and its
    ``threshold``.
    """
    cfg = problem.config
    alt_cfg = frozen_noise_config(problem, result)
    alt = problem.variant(alt_cfg, progress=progress)
    up_alt = np.asarray(result.gravity_vo, float)  # the solution's down becomes the start's up
    starts = starts_for_up(alt.model, alt.camera_spline, alt.t_samples, alt.knots, alt_cfg, up_alt)
    start = starts[0]
    r_alt = alt.solve(alt.values_from(start.scale, start.R_w_vo, start.base_T), marginals=False)  # no sigmas read
    problem.alternative_mode = ModeStart("alternative gravity mode", float(r_alt.scale), r_alt.R_w_vo,
                                         alt.base_spline(alt.solution))  # a start of refine: collocation
    tau = max(result.sigma_inflation ** 2, 1.0)
    lr = 2.0 * (r_alt.cost - result.cost) / tau
    threshold = float(chi2.ppf(1.0 - cfg.consistency_alpha, 2))
    cost_alt = _sample_costs(r_alt, result.physics_sigmas, cfg.physics_huber_k)
    cost_sol = _sample_costs(result, result.physics_sigmas, cfg.physics_huber_k)
    z = vuong_z(cost_alt, cost_sol)
    z_threshold = float(norm.ppf(1.0 - cfg.consistency_alpha))
    t_groups, groups = group_mean_t(cost_alt, cost_sol, cfg.consistency_groups)
    t_threshold = float(student_t.ppf(1.0 - cfg.consistency_alpha, groups - 1)) if groups >= 2 else float("inf")
    angle = gravity_error_deg(result.gravity_vo, r_alt.gravity_vo)
    same_mode = angle < SAME_MODE_DEG
    return dict(passed=bool(same_mode or (lr > threshold and t_groups > t_threshold)), same_mode=bool(same_mode),
                angle_deg=angle, gravity_vo=np.asarray(r_alt.gravity_vo).tolist(), scale=float(r_alt.scale),
                cost=float(r_alt.cost), cost_solution=float(result.cost), tau=float(tau), lr=float(lr),
                threshold=threshold, t=float(t_groups), t_threshold=t_threshold, groups=int(groups), z=float(z),
                z_threshold=z_threshold, converged=bool(r_alt.converged))


def _sample_costs(result: SolveResult, sigmas: tuple[float, float], huber_k: float | None) -> np.ndarray:
    """Per-sample robust cost ``rho(|w_i|)`` (N,) of the physics residuals whitened by ``sigmas``
    (m/s^2, rad/s^2): Huber at ``huber_k`` (GTSAM's, on the factor's whitened norm), else ``|w|^2 / 2``."""
    w = result.physics_residuals / np.repeat(np.asarray(sigmas, float), 3)
    x = np.linalg.norm(w, axis=1)
    return 0.5 * x ** 2 if huber_k is None else huber_loss(x, float(huber_k))


def vuong_z(cost_alt: np.ndarray, cost: np.ndarray) -> float:
    """``z = sum d / sqrt(n var(d) tau_d)`` for per-sample cost differences ``d = cost_alt - cost`` (N,):
    how consistently the alternative is worse, in standard errors (autocorrelation aware)."""
    d = np.asarray(cost_alt, float) - np.asarray(cost, float)
    n = len(d)
    var = float(np.var(d))
    if n < 2 or var <= 0:
        return float("inf") if d.sum() > 0 else float("-inf")
    tau_d = max(autocorr_time(d[:, None]), 1.0)
    return float(d.sum() / np.sqrt(n * var * tau_d))


def group_mean_t(cost_alt: np.ndarray, cost: np.ndarray, groups: int) -> tuple[float, int]:
    """Group-mean t statistic of ``d = cost_alt - cost`` (N,) and the groups used (E15b).

    ``d`` is split into ``q = min(groups, N)`` consecutive groups with means ``m_j``;
    ``t = mean(m) / (std(m, ddof=1) / sqrt(q))``, Student-t with ``q - 1`` degrees of freedom when
    the group means are roughly independent, whatever the dependence inside a group (Ibragimov and
    Mueller 2010). ``+-inf`` when the group means do not vary; ``(nan, q)`` with ``q < 2``.
    """
    d = np.asarray(cost_alt, float) - np.asarray(cost, float)
    q = int(min(groups, len(d)))
    if q < 2:
        return float("nan"), q
    m = np.array([part.mean() for part in np.array_split(d, q)])
    sd = float(np.std(m, ddof=1))
    if sd <= 0:
        return (float("inf") if m.mean() > 0 else float("-inf")), q
    return float(m.mean() / (sd / np.sqrt(q))), q


def spacing_mode_applies(problem: "SpringProblem") -> bool:
    """Check 4 runs on clean VO (base knots from ``base_knot_factor``) when the noisy-VO factor differs."""
    cfg = problem.config
    clean = problem.camera_smoothing <= 0
    return cfg.base_knot_spacing is None and clean and cfg.base_knot_factor_noisy != cfg.base_knot_factor


def spacing_mode_check(problem: "SpringProblem", result: SolveResult, progress: Progress | None = None) -> dict | None:
    """Cold re-solve at ``base_knot_factor_noisy``'s spacing (module docstring, check 4); ``None`` where it does
    not apply (noisy VO, a spacing set in the config, or equal factors). The re-solve reports to ``progress``
    (default: the problem's).

    Returns ``passed``, the ``knot_spacing`` [s] of the re-solve, its ``gravity_vo``, ``scale``, ``angle_deg`` to the
    solution and ``scale_log_ratio`` ``ln(s_coarser / s)``, which failed (``failed_on``: ``gravity``, ``scale``), and
    ``converged``.
    """
    cfg = problem.config
    if not spacing_mode_applies(problem):
        return None
    alt_cfg = cfg.without_post_solve(base_knot_factor=cfg.base_knot_factor_noisy)
    alt = problem.variant(alt_cfg, progress=progress)
    r_alt = alt.solve()
    alt.progress = problem.progress  # its post-solve steps, should it be reported, run in the caller's thread
    problem.spacing_alternative = (alt, r_alt)  # reported instead when the check fails (adopt_coarser_solution)
    angle = gravity_error_deg(result.gravity_vo, r_alt.gravity_vo)
    log_ratio = float(np.log(r_alt.scale / result.scale)) if r_alt.scale > 0 and result.scale > 0 else float("inf")
    failed_on = spacing_failures(angle, log_ratio, cfg.consistency_spacing_scale)
    return dict(passed=not failed_on, failed_on=failed_on, knot_spacing=float(alt.knots.dt), angle_deg=angle,
                gravity_vo=np.asarray(r_alt.gravity_vo).tolist(), scale=float(r_alt.scale), scale_log_ratio=log_ratio,
                converged=bool(r_alt.converged))


def spacing_failures(angle_deg: float, scale_log_ratio: float, scale_threshold: float | None) -> list[str]:
    """Check 4's rule: ``gravity`` when the coarser solve's gravity is ``SAME_MODE_DEG`` or more away [deg],
    ``scale`` when ``|ln(s_coarser / s)|`` reaches ``scale_threshold`` (None: not tested; NaN fails)."""
    failed = ["gravity"] if not angle_deg < SAME_MODE_DEG else []
    if scale_threshold is not None and not abs(scale_log_ratio) < scale_threshold:
        failed.append("scale")
    return failed


def spacing_disagreement(spacing: dict) -> str:
    """What check 4's finer base disagreed on, in words: ``gravity X deg away`` and / or ``a scale X % off``."""
    parts = []
    if "gravity" in spacing["failed_on"]:
        parts.append(f"gravity {spacing['angle_deg']:.0f} deg away")
    if "scale" in spacing["failed_on"]:
        parts.append(f"a scale {100 * abs(np.expm1(-spacing['scale_log_ratio'])):.0f} % off")
    return " and ".join(parts)


SOLUTION_FIELDS = ("base", "camera", "scale", "scale_sigma", "R_w_vo", "gravity_vo", "gravity_sigma_deg", "cost",
                   "iterations", "converged", "knot_spacing", "sigma_inflation", "physics_sigmas", "vo_sigmas",
                   "residual_t", "physics_residuals", "vo_residuals")
"""The :class:`SolveResult` fields that make up one answer (check 4 swaps them; warnings, info, timings stay)."""


def adopt_coarser_solution(problem: "SpringProblem", result: SolveResult, spacing: dict,
                           mode: dict | None = None) -> None:
    """Report the coarser base's answer of check 4 in ``result`` (in place), with that answer's own post-solve
    steps: its knot-systematic term and its consistency checks 1-3 (check 4 does not apply to it).

    The verdict is the coarser answer's own: reliable if its checks pass, with a warning that the finer base
    found another gravity mode. Otherwise unreliable with its reasons and check 4's, and its sigmas widened to
    the finer answer and, when check 1 did not reject it (``mode``), that answer's other gravity mode (E16).
    The finer answer is kept in ``spacing["finer_solution"]``, the coarser answer's checks in
    ``spacing["coarser_consistency"]``; ``result.info["knot_systematic"]`` becomes the coarser answer's.
    """
    alt, coarse = problem.spacing_alternative
    with PostSolvePool(problem.config.post_solve_workers) as pool:  # its re-solves side by side, as the finer's
        pending = submit_checks(alt, coarse, pool)
        if problem.config.knot_systematic:
            add_knot_systematic(alt, coarse, pool)
        check_consistency(alt, coarse, pending)
    spacing["finer_solution"] = dict(scale=float(result.scale), scale_sigma=float(result.scale_sigma),
                                     gravity_vo=np.asarray(result.gravity_vo).tolist(),
                                     gravity_sigma_deg=float(result.gravity_sigma_deg),
                                     knot_spacing=float(result.knot_spacing), cost=float(result.cost),
                                     knot_systematic=result.info.get("knot_systematic"))
    others = [(float(result.scale), np.asarray(result.gravity_vo, float))]
    if mode is not None and not mode["passed"]:  # check 1's unrejected mode of the finer answer
        others.append((float(mode["scale"]), np.asarray(mode["gravity_vo"], float)))
    finer_dt = float(result.knot_spacing)
    for name in SOLUTION_FIELDS:
        setattr(result, name, getattr(coarse, name))
    result.warnings = list(coarse.warnings)
    result.reliable = result.reliable and coarse.reliable  # a degenerate finer result stays unreliable
    result.info.pop("knot_systematic", None)  # the finer answer's term is in spacing["finer_solution"]
    if "knot_systematic" in coarse.info:
        result.info["knot_systematic"] = coarse.info["knot_systematic"]
    spacing.update(reported="coarser base", coarser_reliable=bool(coarse.reliable),
                   coarser_consistency=coarse.info.get("consistency"))
    note = (f"the finer base ({finer_dt:.3f} s knots, which can follow the spring's slowest mode) found "
            f"{spacing_disagreement(spacing)}; the answer of the coarser base ({spacing['knot_spacing']:.3f} s, "
            f"solved from scratch) is reported")
    if coarse.reliable:
        result.warnings.append(note + ", and it passed its own consistency checks")
        return
    spacing.update(scale_sigma_before=float(result.scale_sigma), gravity_sigma_before_deg=float(result.gravity_sigma_deg))
    d_s = max(abs(s_other - float(result.scale)) for s_other, _ in others)
    d_g = max(gravity_error_deg(result.gravity_vo, g_other) for _, g_other in others)
    set_sigmas(problem, result, float(np.hypot(result.scale_sigma, d_s)), float(np.hypot(result.gravity_sigma_deg, d_g)))
    reason = UNRELIABLE_PREFIX + note + (": the base model decides the gravity mode" if "gravity" in spacing["failed_on"]
                                         else ": the base model decides the scale")
    result.warnings.insert(0, reason)
    result.reliable = False


def widen_for_mode(problem: "SpringProblem", result: SolveResult, mode: dict) -> None:
    """Fold an unrejected gravity mode into the sigmas (in place; module docstring, check 1).

    ``sigma_s = sqrt(sigma_s^2 + |s_alt - s|^2)`` [m/VO unit], ``sigma_G = sqrt(sigma_G^2 +
    angle^2)`` [deg]; the sigmas before are kept in ``mode`` (``scale_sigma_before``,
    ``gravity_sigma_before_deg``).
    """
    mode["scale_sigma_before"] = float(result.scale_sigma)
    mode["gravity_sigma_before_deg"] = float(result.gravity_sigma_deg)
    d_s = abs(float(mode["scale"]) - float(result.scale))
    set_sigmas(problem, result, float(np.hypot(result.scale_sigma, d_s)),
               float(np.hypot(result.gravity_sigma_deg, mode["angle_deg"])))


@dataclass
class PendingChecks:
    """The re-solves of checks 1, 4 and 5 (:func:`submit_checks`), started or deferred; None where one does not apply."""

    mode: object  # .result() -> gravity_mode_check's dict
    spacing: object | None  # .result() -> spacing_mode_check's dict
    halves: tuple | None = None  # two .result() -> each half's scale and gravity (check 5, estimator/halves_check.py)


def submit_checks(problem: "SpringProblem", result: SolveResult, pool: PostSolvePool) -> PendingChecks:
    """Start the re-solves of checks 1, 4 and 5 on ``pool`` (estimator/post_solve.py): they read only the solution,
    its residuals and its noise model, which the knot-systematic term, running beside them, does not change."""
    cfg = problem.config
    progress = pool.progress_for(problem)
    mode = pool.submit(gravity_mode_check, problem, result, progress)
    spacing = pool.submit(spacing_mode_check, problem, result, progress) \
        if cfg.consistency_spacing_mode and spacing_mode_applies(problem) else None
    halves = tuple(pool.submit(half_solve, problem, result, second, progress) for second in (False, True)) \
        if halves_check_applies(problem) else None
    return PendingChecks(mode, spacing, halves)


def check_consistency(problem: "SpringProblem", result: SolveResult, pending: PendingChecks | None = None) -> None:
    """Run the checks of the module docstring and update ``result`` in place (``reliable``, ``warnings``, ``info``).

    ``pending``: the re-solves of checks 1 and 4 as :func:`submit_checks` started them (default: run here)."""
    cfg = problem.config
    t0 = time.perf_counter()
    if pending is None:
        pending = submit_checks(problem, result, PostSolvePool(1))
    reasons: list[str] = []
    info: dict = {}
    if not result.converged:
        reasons.append("LM did not converge")
    with problem.progress.stage("estimator: consistency re-solve (opposite gravity)") as bar:
        mode = pending.mode.result()
        bar.note(f"cost {mode['cost']:.6g} vs {mode['cost_solution']:.6g}, {mode['angle_deg']:.0f} deg away")
    info["gravity_mode"] = mode
    if not mode["passed"]:
        widen_for_mode(problem, result, mode)
        if mode["lr"] < 0:
            reasons.append(f"a solution with gravity {mode['angle_deg']:.0f} deg away fits better "
                           f"(likelihood ratio {mode['lr']:.1f}): gravity ambiguous")
        else:
            reasons.append(f"a solution with gravity {mode['angle_deg']:.0f} deg away fits nearly as well "
                           f"(likelihood ratio {mode['lr']:.1f}, threshold {mode['threshold']:.1f}; over "
                           f"{mode['groups']} stretches of the recording t {mode['t']:.1f}, threshold "
                           f"{mode['t_threshold']:.1f}): gravity ambiguous")
    spacing = None
    if pending.spacing is not None:
        with problem.progress.stage("estimator: consistency re-solve (coarser base, from scratch)") as bar:
            spacing = pending.spacing.result()
            bar.note(f"{spacing['knot_spacing']:.3f} s knots: {spacing['angle_deg']:.0f} deg away")
    info["spacing_mode"] = spacing
    if spacing is not None and not spacing["passed"]:
        if cfg.scale_model is ScaleModel.CONSTANT and cfg.refine == "none":
            spacing["finer_reasons"] = reasons  # the finer answer's; the reported verdict is the coarser answer's own
            result.info["consistency"] = info
            adopt_coarser_solution(problem, result, spacing, mode)
            why = _halves(problem, result, pending, info)
            if why is not None:
                result.reliable = False
                result.warnings.insert(0, UNRELIABLE_PREFIX + why)
            info["reasons"] = [w[len(UNRELIABLE_PREFIX):] for w in result.warnings if w.startswith(UNRELIABLE_PREFIX)]
            result.timings["consistency"] = time.perf_counter() - t0
            return
        # the post-solve steps after this one start from the finer base's values: keep its answer
        reasons.append(f"solved from scratch with {spacing['knot_spacing']:.3f} s base knots instead of "
                       f"{result.knot_spacing:.3f} s, it found {spacing_disagreement(spacing)}: "
                       f"the base model decides the answer")
        widen_for_mode(problem, result, spacing)
        spacing["reported"] = "finer base (scale_model drift or refine: the steps after use its values)"
    knot = result.info.get("knot_systematic", {})
    if "scale_delta" in knot:
        z_s = knot["scale_delta"] / max(knot["scale_sigma_stat"], 1e-300)
        z_g = knot["gravity_delta_deg"] / max(knot["gravity_sigma_stat_deg"], 1e-300)
        info["knot_stability"] = dict(z_scale=float(z_s), z_gravity=float(z_g), threshold=cfg.consistency_knot_z)
        if cfg.consistency_knot_z is not None and max(z_s, z_g) > cfg.consistency_knot_z:
            reasons.append(f"the answer depends on the base knot spacing: a {cfg.knot_systematic_ratio:g}x coarser "
                           f"base moves scale by {z_s:.1f} and gravity by {z_g:.1f} statistical sigmas")
    why = _halves(problem, result, pending, info)
    if why is not None:
        reasons.append(why)
    info["reasons"] = reasons
    result.reliable = result.reliable and not reasons  # a degenerate result (build_result) stays unreliable
    result.warnings[:0] = [UNRELIABLE_PREFIX + r for r in reasons]
    result.info["consistency"] = info
    result.timings["consistency"] = time.perf_counter() - t0


def _halves(problem: "SpringProblem", result: SolveResult, pending: PendingChecks, info: dict) -> str | None:
    """Check 5 (estimator/halves_check.py) on the reported answer: its record in ``info``; on failure the scale
    sigma widened and the reason returned."""
    if pending.halves is None:
        return None
    with problem.progress.stage("estimator: consistency re-solves (the two halves)") as bar:
        halves = info["halves"] = halves_verdict(problem, [h.result for h in pending.halves])
        bar.note(halves.get("skipped") or f"ln(s2 / s1) {halves['log_ratio']:+.2f}")
    if halves["passed"]:
        return None
    widen_for_halves(problem, result, halves)
    return halves_reason(halves)
