"""Levenberg-Marquardt driven from Python, with GTSAM's semantics.

Why: gtsam's C++ optimizers pay, on every Python ``CustomFactor`` callback, a
cost that grows with the size of the whole ``Values`` (docs/estimator.md, "Batched evaluation").
This loop calls ``graph.linearize`` once per iteration, solves the damped
system ``(J^T J + lambda I) delta = -J^T r`` by sparse elimination
(``GaussianFactorGraph.optimize``, COLAMD ordering), retracts and evaluates
``graph.error``, exactly as ``gtsam.LevenbergMarquardtOptimizer`` does with its
defaults (``lambdaInitial 1e-5``, ``lambdaFactor 10``, fixed lambda factor,
no diagonal damping, ``minModelFidelity 1e-3``, relative/absolute error
tolerance 1e-5, ``lambdaUpperBound 1e5``), with GTSAM's ``diagonalDamping``
option available (``lambda diag(J^T J)``, clamped to ``[1e-6, 1e32]``): the
estimator uses it, since its whitened Jacobians span many decades (the
spring's angular channel reacts at ~1e2 rad/s^2 per mm of deflection). ``backend="gtsam"`` runs the C++
optimizer instead (for benchmarks).

Stopping (``LMReport.stop_reason``): ``"tolerance"`` (an accepted step decreased the error by less
than the relative or absolute tolerance, or the error fell to ``error_tol``), ``"max_iterations"``,
or the damping reaching ``lambda_upper_bound`` with no acceptable step. At the bound the run counts
as converged only when the last (most damped) trial step changed the error by no more than the
tolerances, i.e. the cost is flat there (``"flat_at_lambda_bound"``; GTSAM stops its lambda search
on such a step and reports convergence); otherwise the run is stuck and not converged
(``"lambda_upper_bound"``), e.g. when the Jacobians do not describe the error. The design is in
docs/estimator.md, section "Levenberg-Marquardt loop".
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import gtsam
import numpy as np

from springgraph.factors.batch import values_pass

__all__ = ["LMParams", "LMReport", "levenberg_marquardt"]


@dataclass
class LMParams:
    """GTSAM's LevenbergMarquardtParams defaults (see module docstring)."""

    max_iterations: int = 100
    relative_error_tol: float = 1e-5
    absolute_error_tol: float = 1e-5
    error_tol: float = 0.0
    lambda_initial: float = 1e-5
    lambda_factor: float = 10.0
    lambda_upper_bound: float = 1e5
    lambda_lower_bound: float = 0.0
    min_model_fidelity: float = 1e-3
    diagonal_damping: bool = False  # GTSAM's diagonalDamping: lambda * diag(J^T J) instead of lambda * I
    min_diagonal: float = 1e-6
    max_diagonal: float = 1e32
    backend: str = "python"  # "python" | "gtsam"


@dataclass
class LMReport:
    """Outcome of one LM run; times in seconds."""

    initial_error: float
    final_error: float
    iterations: int
    converged: bool
    linearize_seconds: list[float] = field(default_factory=list)
    iteration_seconds: list[float] = field(default_factory=list)
    total_seconds: float = 0.0
    message: str = ""
    stop_reason: str = ""  # "tolerance" | "max_iterations" | "flat_at_lambda_bound" | "lambda_upper_bound"


def hessian_diagonal(linear: gtsam.GaussianFactorGraph, dims: dict[int, int]) -> dict[int, np.ndarray]:
    """Diagonal of ``J^T J`` per key from a linear graph (sum of squared whitened Jacobian columns)."""
    diag = {k: np.zeros(d) for k, d in dims.items()}
    for i in range(linear.size()):
        f = linear.at(i)
        if f is None:
            continue
        A, _ = f.jacobian()
        sq = (A * A).sum(0)  # per column, the same sums as column block by block
        c = 0
        for k in f.keys():
            d = dims[int(k)]
            diag[int(k)] += sq[c: c + d]
            c += d
    return diag


def _converged(p: LMParams, current: float, new: float) -> bool:
    """gtsam::checkConvergence."""
    if new <= p.error_tol:
        return True
    dec = current - new
    rel = dec / current if current > 0 else 0.0
    return (0 <= rel <= p.relative_error_tol) or (0 <= dec <= p.absolute_error_tol)


def _error(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> float:
    """``graph.error(values)`` in one :func:`~springgraph.factors.batch.values_pass` (``values`` is not modified)."""
    with values_pass(values):
        return graph.error(values)


def levenberg_marquardt(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    params: LMParams | None = None,
    callback: Callable[[int, float], None] | None = None,
) -> tuple[gtsam.Values, LMReport]:
    """Minimise ``graph.error`` from ``values``; returns the optimised values and a report.

    ``graph.error = 1/2 sum_f |r_f|^2_Sigma`` (robust losses as GTSAM defines them).
    ``callback(iteration, error)`` is called after each accepted step.
    """
    p = params or LMParams()
    t_start = time.perf_counter()
    if p.backend == "gtsam":
        gp = gtsam.LevenbergMarquardtParams()
        gp.setMaxIterations(p.max_iterations)
        gp.setRelativeErrorTol(p.relative_error_tol)
        gp.setAbsoluteErrorTol(p.absolute_error_tol)
        gp.setlambdaInitial(p.lambda_initial)
        gp.setlambdaFactor(p.lambda_factor)
        gp.setlambdaUpperBound(p.lambda_upper_bound)
        gp.setDiagonalDamping(p.diagonal_damping)
        opt = gtsam.LevenbergMarquardtOptimizer(graph, values, gp)
        e0 = graph.error(values)
        result = opt.optimize()
        e1 = graph.error(result)
        it = opt.iterations()
        rep = LMReport(e0, e1, it, it < p.max_iterations, total_seconds=time.perf_counter() - t_start,
                       stop_reason="tolerance" if it < p.max_iterations else "max_iterations")
        return result, rep

    zero = values.zeroVectors()  # once: a whole VectorValues per call (per key it was quadratic in the keys)
    dims = {int(k): int(len(zero.at(k))) for k in values.keys()}
    zeros = {d: np.zeros(d) for d in set(dims.values())}  # the damping factors' right-hand sides and noise
    units = {d: gtsam.noiseModel.Unit.Create(d) for d in zeros}
    lam = p.lambda_initial
    error = _error(graph, values)
    rep = LMReport(error, error, 0, False, stop_reason="max_iterations")
    for it in range(p.max_iterations):
        t_it = time.perf_counter()
        t0 = time.perf_counter()
        with values_pass(values):  # the batches check their caches once per pass (factors/batch.py)
            linear = graph.linearize(values)
        rep.linearize_seconds.append(time.perf_counter() - t0)
        accepted = False
        stop = False
        if p.diagonal_damping:
            damping = {k: np.diag(np.sqrt(np.clip(v, p.min_diagonal, p.max_diagonal)))
                       for k, v in hessian_diagonal(linear, dims).items()}
        else:
            damping = {k: np.eye(d) for k, d in dims.items()}
        while True:
            cost_change = np.nan  # of this trial step; stays NaN when the damped system cannot be solved
            damped = gtsam.GaussianFactorGraph()
            damped.push_back(linear)  # the same (shared, unmodified) factors: no deep copy per trial
            s = np.sqrt(lam)
            for k, d in dims.items():
                damped.add(k, s * damping[k], zeros[d], units[d])
            try:
                delta = damped.optimize()
                new_values = values.retract(delta)
                new_error = _error(graph, new_values)
                lin_new = linear.error(delta)
                lin_change = error - lin_new
                cost_change = error - new_error
                fidelity = cost_change / lin_change if lin_change > 0 else -np.inf
                ok = np.isfinite(new_error) and lin_change >= 0 and fidelity >= p.min_model_fidelity
            except RuntimeError:  # indeterminant system
                ok = False
            if ok:
                accepted = True
                values, prev, error = new_values, error, new_error
                lam = max(p.lambda_lower_bound, lam / p.lambda_factor)
                break
            if lam >= p.lambda_upper_bound:
                stop = True
                flat = abs(cost_change) <= max(p.relative_error_tol * error, p.absolute_error_tol)
                rep.stop_reason = "flat_at_lambda_bound" if flat else "lambda_upper_bound"
                rep.message = ("lambda reached its upper bound" if flat else
                               f"lambda reached its upper bound: stuck, the most damped step changed the error by "
                               f"{-cost_change:+.3g} (from {error:.6g})")
                break
            lam *= p.lambda_factor
        rep.iteration_seconds.append(time.perf_counter() - t_it)
        rep.iterations = it + 1
        if stop:
            # flat: at a (local) minimum to the tolerances; otherwise no step reduces the error though
            # the cost is not flat (stuck)
            rep.converged = rep.stop_reason == "flat_at_lambda_bound"
            break
        if callback is not None:
            callback(it + 1, error)
        if accepted and _converged(p, prev, error):
            rep.converged = True
            rep.stop_reason = "tolerance"
            break
    rep.final_error = error
    rep.total_seconds = time.perf_counter() - t_start
    return values, rep
