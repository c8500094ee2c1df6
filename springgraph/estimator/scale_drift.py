"""A time-varying VO scale: the log-scale history under a random-walk prior (``scale_model: drift``).

Monocular VO drifts in scale over minutes. With ``scale_model: drift`` the solve, after its
constant-scale answer, solves the same graph again with the single ``S(0)`` replaced by a
piecewise-linear log-scale over knots ``S(0..M-1)`` every ``scale_knot_spacing`` s (E18,
docs/estimator.md "Scale drift")::

    log s(t) = (1 - w) S(j) + w S(j+1),            w = (t - t0) / dt_s - j
    S(j+1) - S(j) ~ N(0, sigma_rw^2 dt_s),          sigma_rw = scale_drift_sigma / sqrt(10 s)

warm-started from the constant solution (every knot at its scale). The physics factor uses
``s(t)`` and its rate (``a_w = s R_w_vo (a_vo + dlog_s/dt v_vo)``); ``R_w_vo``, the base and the
noise model stay as they are. It reports the history: knot times, scale, and its 1-sigma, the
marginal (inflated by the residual autocorrelation as the constant scale's) with the constant
solve's systematic part (knot spacing, an unrejected gravity mode: the relative part of its
sigma above the marginal) added in quadrature to every knot. That term matters: a model error
that changes along the recording (the base spline's misfit) moves the knots apart as a real
drift would; on a smooth base without drift, noise-free, the knots spread by 2-3 % where their
marginal sigmas are 0.2-0.6 % (docs/BENCH.md, "Scale drift"). The likelihood ratio against a
constant scale is reported too, but it tests drift and model error alike. The result's own
``scale`` stays the constant model's.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import TYPE_CHECKING

import gtsam
import numpy as np
from scipy.stats import chi2

from springgraph.estimator.config import SolveResult
from springgraph.estimator.graph import build_graph
from springgraph.factors import S

if TYPE_CHECKING:  # type hints only: problem.py imports the solver, which imports this module
    from springgraph.estimator.problem import SpringProblem

__all__ = ["scale_knot_times", "solve_scale_drift", "DRIFT_REFERENCE_S"]

DRIFT_REFERENCE_S = 10.0
"""The interval [s] ``scale_drift_sigma`` refers to (1 sigma of the log-scale change over it)."""


def scale_knot_times(t_first: float, t_last: float, spacing: float) -> np.ndarray:
    """Knot times [s] of the log-scale: ``M >= 2`` knots from ``t_first`` covering ``t_last``, spacing the
    requested one shrunk to fit whole intervals (so no knot sits past the data)."""
    span = max(float(t_last) - float(t_first), 1e-9)
    n_int = max(1, int(np.ceil(span / float(spacing) - 1e-9)))
    return float(t_first) + np.arange(n_int + 1) * (span / n_int)


def solve_scale_drift(problem: "SpringProblem", values: gtsam.Values, result: SolveResult) -> dict:
    """The log-scale history (module docstring) from the constant solution ``values``; a plain dict for
    ``result.info["scale_drift"]``: knot times ``t`` [s], ``scale`` [m per VO unit], ``scale_sigma`` (1 sigma),
    ``log_scale_sigma`` (its statistical and systematic parts apart), the prior ``sigma_rw`` [1/sqrt(s)],
    ``lr`` and its ``p`` (drift vs constant, ``M - 1`` dof, divided by the autocorrelation time ``tau`` as
    the gravity-mode test), ``cost``, ``converged``."""
    cfg = problem.config
    t0 = time.perf_counter()
    t_s = scale_knot_times(problem.t_samples[0], problem.t_samples[-1], cfg.scale_knot_spacing)
    dt_s = float(t_s[1] - t_s[0])
    keys = np.array([S(j) for j in range(len(t_s))])
    physics = problem.physics_two_stage(problem.spec.whitening, scale_knots=(keys, float(t_s[0]), dt_s))
    sigma_rw = cfg.scale_drift_sigma / np.sqrt(DRIFT_REFERENCE_S)
    rw_noise = gtsam.noiseModel.Isotropic.Sigma(1, float(sigma_rw * np.sqrt(dt_s)))
    walk = tuple(gtsam.BetweenFactorVector(int(keys[j]), int(keys[j + 1]), np.zeros(1), rw_noise)
                 for j in range(len(keys) - 1))
    spec = replace(problem.spec, physics=physics, extra_factors=problem.spec.extra_factors + walk)
    graph = build_graph(spec)
    start = gtsam.Values(values)
    log_s0 = values.atVector(S(0))
    for k in keys[1:]:
        start.insert(int(k), log_s0)
    opt, rep = problem.lm(start, cfg.max_iterations, graph=graph, label="estimator: LM, scale drift")
    marg = gtsam.Marginals(graph, opt)
    infl = result.sigma_inflation
    log_s = np.array([opt.atVector(int(k))[0] for k in keys])
    log_sig_stat = np.array([np.sqrt(marg.marginalCovariance(int(k))[0, 0]) for k in keys]) * infl
    rel_total = result.scale_sigma / result.scale
    rel_stat = float(result.info["log_scale_sigma"])
    systematic = float(np.sqrt(max(rel_total ** 2 - rel_stat ** 2, 0.0)))  # the constant solve's model terms
    log_sig = np.hypot(log_sig_stat, systematic)
    tau = max(infl ** 2, 1.0)
    cost_const = float(result.cost)  # the constant graph's error at ``values`` (the solve's last LM)
    lr = max(0.0, 2.0 * (cost_const - rep.final_error) / tau)
    dof = len(keys) - 1
    problem.timings["scale_drift"] = time.perf_counter() - t0
    return dict(t=t_s.tolist(), scale=np.exp(log_s).tolist(), scale_sigma=(np.exp(log_s) * log_sig).tolist(),
                log_scale_sigma=log_sig.tolist(), log_scale_sigma_stat=log_sig_stat.tolist(),
                log_scale_sigma_systematic=systematic, knot_spacing=dt_s, sigma_rw=float(sigma_rw),
                drift_sigma_per_10s=float(cfg.scale_drift_sigma), cost=float(rep.final_error), cost_constant=cost_const,
                lr=float(lr), dof=dof, p=float(chi2.sf(lr, dof)), tau=float(tau), converged=bool(rep.converged),
                iterations=int(rep.iterations))
