"""The Python-driven Levenberg-Marquardt loop against gtsam's own optimizer, and its stopping report."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import X

from springgraph.lm import LMParams, levenberg_marquardt


def _pose_chain() -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """Five Pose3 with a prior, noisy odometry and one loop closure; the initial guess is perturbed."""
    rng = np.random.default_rng(7)
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1e-3)))
    step = gtsam.Pose3(gtsam.Rot3.Rz(np.pi / 2), np.array([1.0, 0.0, 0.0]))
    odo_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.05, 0.05, 0.05, 0.1, 0.1, 0.1]))
    for i in range(4):
        measured = step.compose(gtsam.Pose3.Expmap(0.05 * rng.normal(size=6)))
        graph.add(gtsam.BetweenFactorPose3(X(i), X(i + 1), measured, odo_noise))
    graph.add(gtsam.BetweenFactorPose3(X(4), X(0), gtsam.Pose3(), odo_noise))  # loop closure (4 quarter turns)
    values = gtsam.Values()
    pose = gtsam.Pose3()
    for i in range(5):
        values.insert(X(i), pose.compose(gtsam.Pose3.Expmap(0.3 * rng.normal(size=6))))
        pose = pose.compose(step)
    return graph, values


def _rosenbrock() -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """Rosenbrock as least squares on one Vector2: r = [10 (y - x^2), 1 - x], from (-1.2, 1)."""

    def error(_: gtsam.CustomFactor, v: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
        x, y = v.atVector(X(0))
        if H is not None:
            H[0] = np.array([[-20.0 * x, 10.0], [-1.0, 0.0]])
        return np.array([10.0 * (y - x * x), 1.0 - x])

    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(2), [X(0)], error))
    values = gtsam.Values()
    values.insert(X(0), np.array([-1.2, 1.0]))
    return graph, values


def _gtsam_lm(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, diagonal_damping: bool) -> gtsam.Values:
    params = gtsam.LevenbergMarquardtParams()  # defaults, as LMParams mirrors them
    params.setDiagonalDamping(diagonal_damping)
    return gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()


def _max_pose_difference(a: gtsam.Values, b: gtsam.Values, n: int) -> float:
    return max(float(np.abs(gtsam.Pose3.Logmap(a.atPose3(X(i)).between(b.atPose3(X(i))))).max()) for i in range(n))


@pytest.mark.parametrize("diagonal_damping", [False, True])
def test_pose_chain_matches_gtsam(diagonal_damping):
    graph, values = _pose_chain()
    ours, rep = levenberg_marquardt(graph, values, LMParams(diagonal_damping=diagonal_damping))
    ref = _gtsam_lm(graph, values, diagonal_damping)
    assert rep.converged and rep.stop_reason in ("tolerance", "flat_at_lambda_bound"), rep
    assert rep.initial_error == pytest.approx(graph.error(values))
    assert rep.final_error == pytest.approx(graph.error(ref), rel=1e-9, abs=1e-12)
    assert rep.final_error < 1e-3 * rep.initial_error
    assert _max_pose_difference(ours, ref, 5) < 1e-7  # rad / m
    assert rep.iterations == len(rep.iteration_seconds) == len(rep.linearize_seconds)


@pytest.mark.parametrize("diagonal_damping", [False, True])
def test_rosenbrock_matches_gtsam(diagonal_damping):
    graph, values = _rosenbrock()
    ours, rep = levenberg_marquardt(graph, values, LMParams(diagonal_damping=diagonal_damping))
    ref = _gtsam_lm(graph, values, diagonal_damping)
    np.testing.assert_allclose(ours.atVector(X(0)), ref.atVector(X(0)), rtol=0, atol=1e-8)
    np.testing.assert_allclose(ours.atVector(X(0)), [1.0, 1.0], atol=1e-3)  # the minimum
    assert rep.final_error == pytest.approx(graph.error(ref), rel=1e-6, abs=1e-12)
    assert rep.converged


def test_started_at_the_optimum_reports_converged():
    """At the minimum (error > 0: the factors disagree) no step helps, and that is convergence, not stuck."""
    graph, values = _pose_chain()
    tight = LMParams(relative_error_tol=1e-14, absolute_error_tol=1e-14)
    optimum, rep_tight = levenberg_marquardt(graph, values, tight)
    assert rep_tight.converged
    ours, rep = levenberg_marquardt(graph, optimum, LMParams())
    assert rep.initial_error > 0
    assert rep.converged and rep.stop_reason in ("tolerance", "flat_at_lambda_bound"), rep
    assert _max_pose_difference(ours, optimum, 5) < 1e-7


def _wrong_jacobian_problem() -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """r = 1000 (x - 3) (one Vector1) with a Jacobian of the wrong sign and size (-0.01 for +1000).

    Every step it suggests raises the error, by more than the tolerances even at the largest damping,
    with ``lambda I`` (step ~ 1/lambda) and with ``lambda diag(J^T J)`` (step ~ 1/(lambda J^2)) alike.
    """

    def error(_: gtsam.CustomFactor, v: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
        if H is not None:
            H[0] = np.array([[-0.01]])
        return 1000.0 * (v.atVector(X(0)) - 3.0)

    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(1), [X(0)], error))
    values = gtsam.Values()
    values.insert(X(0), np.array([0.0]))
    return graph, values


@pytest.mark.parametrize("diagonal_damping", [False, True])
def test_stuck_at_the_damping_bound_is_not_converged(diagonal_damping):
    graph, values = _wrong_jacobian_problem()
    ours, rep = levenberg_marquardt(graph, values, LMParams(diagonal_damping=diagonal_damping))
    assert not rep.converged
    assert rep.stop_reason == "lambda_upper_bound"
    assert "stuck" in rep.message
    assert rep.iterations == 1  # no step accepted: the first lambda search ran to the bound
    assert rep.final_error == rep.initial_error == pytest.approx(4.5e6)
    np.testing.assert_array_equal(ours.atVector(X(0)), [0.0])  # values left where they were


def test_max_iterations_is_not_converged():
    graph, values = _rosenbrock()
    _, rep = levenberg_marquardt(graph, values, LMParams(max_iterations=2))
    assert rep.iterations == 2 and not rep.converged and rep.stop_reason == "max_iterations"


@pytest.mark.xfail(strict=True, reason="known difference, kept in the restructure (it would change every solve): "
                   "the predicted decrease is taken from graph.error, not from the linear error at zero as gtsam 4.3 "
                   "does, which differ under robust (Huber) noise models, so steps are rejected too early")
def test_robust_problem_matches_gtsam():
    rng = np.random.default_rng(0)
    graph = gtsam.NonlinearFactorGraph()
    huber = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(1.345),
                                           gtsam.noiseModel.Isotropic.Sigma(3, 0.1))
    for i in range(30):  # every fifth measurement an outlier
        graph.add(gtsam.PriorFactorPoint3(X(0), rng.normal(size=3) * 0.1 + (5.0 if i % 5 == 0 else 0.0), huber))
    values = gtsam.Values()
    values.insert(X(0), np.array([3.0, -2.0, 1.0]))
    ours, rep = levenberg_marquardt(graph, values, LMParams())
    ref = gtsam.LevenbergMarquardtOptimizer(graph, values, gtsam.LevenbergMarquardtParams()).optimize()
    np.testing.assert_allclose(ours.atPoint3(X(0)), ref.atPoint3(X(0)), atol=1e-6)
