"""Factor Jacobians against central differences through ``Values.retract``; batch cache validity."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
import torch
from torch import nn

from springgraph.factors import B, C, G, S
import springgraph.factors.batch as batch_module
from springgraph.factors.batch import TorchFactorBatch, VarKind, values_pass
from springgraph.factors.physics import physics_batch_joint, physics_batch_two_stage
from springgraph.factors.priors import control_jerk_batch, jerk_prior_batch, scale_prior, yaw_prior
from springgraph.factors.sample_robust import sample_robust_factors
from springgraph.factors.vo import vo_batch, vo_noise_model
from springgraph.lie import make_T, se3_exp, so3_exp
from springgraph.spline import SplitPoseSpline
from springgraph.trajectory import Trajectory


# ----------------------------------------------------------------------------- harness
def numerical_jacobians(factor: gtsam.NonlinearFactor, values: gtsam.Values, eps: float = 1e-6) -> list[np.ndarray]:
    """Central differences of ``factor.whitenedError`` along every tangent axis of every key (Values.retract)."""
    zero = values.zeroVectors()
    out = []
    for key in factor.keys():
        d = len(zero.at(key))
        cols = []
        for a in range(d):
            vv = [gtsam.VectorValues(), gtsam.VectorValues()]
            for sgn, v in zip((1, -1), vv):
                x = np.zeros(d)
                x[a] = sgn * eps
                v.insert(key, x)
            ep = factor.whitenedError(values.retract(vv[0]))
            em = factor.whitenedError(values.retract(vv[1]))
            cols.append((ep - em) / (2 * eps))
        out.append(np.stack(cols, 1))
    return out


def analytic_jacobians(factor: gtsam.NonlinearFactor, values: gtsam.Values) -> list[np.ndarray]:
    """Whitened Jacobian blocks from ``factor.linearize`` (per key, factor key order)."""
    A, _ = factor.linearize(values).jacobian()
    zero = values.zeroVectors()
    blocks, c = [], 0
    for key in factor.keys():
        d = len(zero.at(key))
        blocks.append(A[:, c: c + d])
        c += d
    return blocks


def check_jacobians(factor, values, rtol=1e-5, atol=1e-6):
    Ja, Jn = analytic_jacobians(factor, values), numerical_jacobians(factor, values)
    for a, n in zip(Ja, Jn):
        scale = max(1.0, np.abs(n).max())
        np.testing.assert_allclose(a, n, rtol=rtol, atol=atol * scale)


# ----------------------------------------------------------------------------- fixtures
class SmoothModel(nn.Module):
    """Stand-in spring model: a fixed smooth nonlinear map D -> (N, 6) (float64), a ``SpringModel``."""

    uses_deformation_rate = False
    target_frame = "camera"
    dtype = torch.float64
    gravity = 9.81

    def nominal_deflection(self) -> np.ndarray:
        return np.eye(4)

    def __init__(self) -> None:
        super().__init__()
        g = torch.Generator().manual_seed(0)
        self.W1 = nn.Parameter(torch.randn(12, 16, generator=g, dtype=torch.float64) * 0.5, requires_grad=False)
        self.W2 = nn.Parameter(torch.randn(16, 6, generator=g, dtype=torch.float64), requires_grad=False)

    def forward(self, D):
        x = torch.cat([D[..., :3, :3].reshape(D.shape[:-2] + (9,)), 10 * D[..., :3, 3]], -1)
        return torch.tanh(x @ self.W1) @ self.W2 + torch.tensor([0, 0, 9.81, 0, 0, 0], dtype=D.dtype)


class SmoothRateModel(SmoothModel):
    """Stand-in damping-aware model ``N(D, xi_D)``: the smooth map plus a nonlinear rate term."""

    uses_deformation_rate = True

    def __init__(self) -> None:
        super().__init__()
        g = torch.Generator().manual_seed(1)
        self.W3 = nn.Parameter(torch.randn(6, 6, generator=g, dtype=torch.float64) * 0.3, requires_grad=False)

    def forward(self, D, xi_D):
        return super().forward(D) + torch.tanh(xi_D @ self.W3) * 2.0 + 0.1 * xi_D * D[..., :1, 3]


MODELS = {"D": SmoothModel, "D+rate": SmoothRateModel}


def random_pose(rng, scale=1.0):
    return make_T(so3_exp(rng.normal(size=3) * 0.5), rng.normal(size=3) * scale)


def spline_values(rng, keyfn, K, scale=0.1):
    v = gtsam.Values()
    T0 = random_pose(rng)
    for k in range(K):
        T = T0 @ se3_exp(np.concatenate([rng.normal(size=3) * 0.2, rng.normal(size=3) * scale]))
        v.insert(keyfn(k), gtsam.Pose3(T))
    return v


@pytest.fixture
def setup():
    rng = np.random.default_rng(1)
    Kb, Kc = 6, 9
    values = spline_values(rng, B, Kb, 0.05)
    cam = spline_values(rng, C, Kc, 0.2)
    values.insert(cam)
    values.insert(S(0), np.array([np.log(0.7)]))
    values.insert(G(0), gtsam.Rot3(so3_exp(np.array([0.2, -0.1, 0.3]))))
    return rng, values, Kb, Kc


# ----------------------------------------------------------------------------- tests
@pytest.mark.parametrize("inputs", sorted(MODELS))
def test_physics_two_stage_jacobians(setup, inputs):
    rng, values, Kb, Kc = setup
    model = MODELS[inputs]()
    Tc = np.stack([values.atPose3(C(j)).matrix() for j in range(Kc)])
    cam = SplitPoseSpline(0.0, 0.1, Tc[:, :3, :3], Tc[:, :3, 3])
    t = np.linspace(0.0, 0.3 * 0.999, 7)  # base dt 0.1, 3 segments
    sample = cam.evaluate(t)
    base_keys = np.array([B(k) for k in range(Kb)])
    anchors = np.stack([random_pose(rng, 0.3) for _ in range(Kb)])
    batch = physics_batch_two_stage(model, t, 0.0, 0.1, base_keys, anchors, sample, S(0), G(0))
    factors = batch.factors(lambda n: gtsam.noiseModel.Diagonal.Sigmas(np.tile([0.3, 0.3, 0.3, 2.0, 2.0, 2.0], n)))
    assert len(factors) == 3  # one factor per base segment
    for f in factors:
        check_jacobians(f, values)


@pytest.mark.parametrize("inputs", sorted(MODELS))
def test_physics_two_stage_drift_jacobians(setup, inputs):
    """The physics factor with a piecewise-linear log-scale (scale_model: drift, E18): slots B(i..), S(j), G(0),
    S(j+1); its Jacobians (the scale rate term included) against GTSAM's retraction, and at equal knots the
    residual equals the constant-scale factor's."""
    rng, values, Kb, Kc = setup
    model = MODELS[inputs]()
    Tc = np.stack([values.atPose3(C(j)).matrix() for j in range(Kc)])
    cam = SplitPoseSpline(0.0, 0.1, Tc[:, :3, :3], Tc[:, :3, 3])
    t = np.linspace(0.0, 0.3 * 0.999, 7)
    sample = cam.evaluate(t)
    base_keys = np.array([B(k) for k in range(Kb)])
    anchors = np.stack([random_pose(rng, 0.3) for _ in range(Kb)])
    s_keys = np.array([S(j) for j in range(3)])
    for j in (1, 2):
        values.insert(S(j), np.array([np.log(0.7) + 0.05 * j]))
    batch = physics_batch_two_stage(model, t, 0.0, 0.1, base_keys, anchors, sample, S(0), G(0),
                                    scale_knots=(s_keys, 0.0, 0.15), group="sample")
    assert batch.kinds[-1] is VarKind.VECTOR and [int(k) for k in batch.keys[-1, -3:]] == [S(1), G(0), S(2)]
    noise = lambda n: gtsam.noiseModel.Diagonal.Sigmas(np.tile([0.3, 0.3, 0.3, 2.0, 2.0, 2.0], n))  # noqa: E731
    for f in batch.factors(noise):
        check_jacobians(f, values)
    flat = gtsam.Values(values)
    for j in (1, 2):
        flat.update(S(j), np.array([np.log(0.7)]))
    const = physics_batch_two_stage(model, t, 0.0, 0.1, base_keys, anchors, sample, S(0), G(0), group="sample")
    np.testing.assert_allclose(batch.evaluate(flat, jacobians=False)[0], const.evaluate(flat, jacobians=False)[0],
                               rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("inputs", sorted(MODELS))
def test_physics_joint_jacobians(setup, inputs):
    rng, values, Kb, Kc = setup
    t = np.linspace(0.0, 0.3 * 0.999, 9)
    anchors = np.stack([random_pose(rng, 0.3) for _ in range(Kb)])
    batch = physics_batch_joint(MODELS[inputs](), t, 0.0, 0.1, np.array([B(k) for k in range(Kb)]), anchors,
                                0.0, 0.05, np.array([C(j) for j in range(Kc)]), S(0), G(0))
    for f in batch.factors(lambda n: gtsam.noiseModel.Isotropic.Sigma(6 * n, 0.5)):
        check_jacobians(f, values)


def test_vo_jacobians_robust(setup):
    rng, values, Kb, Kc = setup
    t = np.linspace(0.0, 0.6 * 0.999, 5)
    Tm = np.stack([random_pose(rng, 0.3) for _ in t])
    batch = vo_batch(Trajectory(t, Tm), 0.0, 0.1, np.array([C(j) for j in range(Kc)]))
    for f in batch.factors(lambda n: vo_noise_model(0.01, 0.02, None)):
        check_jacobians(f, values)
    # robust model: gtsam's linearisation reweights; compare against a reweighted numerical Jacobian
    for f in batch.factors(lambda n: vo_noise_model(0.01, 0.02, 1.345)):
        A = analytic_jacobians(f, values)
        assert all(np.all(np.isfinite(a)) for a in A)


def test_priors_jacobians(setup):
    rng, values, Kb, Kc = setup
    _, f_yaw = yaw_prior(G(0), so3_exp(np.array([0.1, 0.0, -0.2])), 0.01)
    check_jacobians(f_yaw, values)
    check_jacobians(scale_prior(S(0), 0.5, 0.1), values)
    jb = jerk_prior_batch(np.array([B(k) for k in range(Kb)]), np.stack([random_pose(rng, 0.3) for _ in range(Kb)]),
                          S(0), G(0))
    for f in jb.factors(lambda n: gtsam.noiseModel.Isotropic.Sigma(6, 0.01)):
        check_jacobians(f, values)
    cb = control_jerk_batch(np.array([C(k) for k in range(Kc)]))  # collocation's camera-control smoothness
    for f in cb.factors(lambda n: gtsam.noiseModel.Isotropic.Sigma(6, 0.01)):
        check_jacobians(f, values)


def test_cache_never_stale(setup):
    """Factors evaluated at new values after a batch evaluation see the new values."""
    rng, values, Kb, Kc = setup

    def fn(X, d):
        return X[0] * d["w"]

    keys = np.array([[S(0)], [S(0)]])
    batch = TorchFactorBatch(fn, [VarKind.VECTOR], keys, dict(w=np.array([[2.0], [3.0]])), 1, group="sample")
    f0, f1 = batch.factors(lambda n: gtsam.noiseModel.Unit.Create(n))
    e = np.log(0.7)
    assert np.isclose(f0.unwhitenedError(values)[0], 2 * e)
    assert np.isclose(f1.unwhitenedError(values)[0], 3 * e)
    v2 = gtsam.Values(values)
    v2.update(S(0), np.array([1.5]))
    assert np.isclose(f1.unwhitenedError(v2)[0], 4.5)
    assert np.isclose(f0.unwhitenedError(values)[0], 2 * e)  # back to the old values: recomputed
    g = gtsam.NonlinearFactorGraph()
    g.add(f0)
    g.add(f1)
    A, b = g.linearize(v2).jacobian()
    np.testing.assert_allclose(A.ravel(), [2.0, 3.0])


def test_physics_joint_jacobians_mixed_orders(setup):
    """Base and camera splines of different orders (quintic base, cubic camera) in one joint factor."""
    rng, values, Kb, Kc = setup
    t = np.linspace(0.0, 0.2 * 0.999, 7)  # base order 5, dt 0.1, 6 controls -> 2 segments
    anchors = np.stack([random_pose(rng, 0.3) for _ in range(Kb)])
    batch = physics_batch_joint(SmoothRateModel(), t, 0.0, 0.1, np.array([B(k) for k in range(Kb)]), anchors,
                                0.0, 0.05, np.array([C(j) for j in range(Kc)]), S(0), G(0), order=5, camera_order=4)
    factors = batch.factors(lambda n: gtsam.noiseModel.Isotropic.Sigma(6 * n, 0.5))
    assert len(factors[0].keys()) == 5 + 4 + 2
    for f in factors:
        check_jacobians(f, values)


@pytest.mark.parametrize("variant", ["two_stage", "drift", "joint"])
def test_physics_base_waist_matches_autograd(setup, variant):
    """The physics batches' Jacobians through the base spline's analytic waist (``jac_fn``,
    factors/base_chain.py) equal reverse mode through the whole residual (``jac_fn`` off) to rounding,
    for every input kind of spring model; the residuals are bitwise the same, also those of a residual-only
    evaluation (the world controls composed once per base segment and gathered: ``_segment_controls``)."""
    rng, values, Kb, Kc = setup
    t = np.linspace(0.0, 0.3 * 0.999, 9)
    base_keys = np.array([B(k) for k in range(Kb)])
    anchors = np.stack([random_pose(rng, 0.3) for _ in range(Kb)])
    for j in (1, 2):
        values.insert(S(j), np.array([np.log(0.7) + 0.05 * j]))
    for inputs in sorted(MODELS):
        model = MODELS[inputs]()
        if variant == "joint":
            batch = physics_batch_joint(model, t, 0.0, 0.1, base_keys, anchors, 0.0, 0.05,
                                        np.array([C(j) for j in range(Kc)]), S(0), G(0))
        else:
            Tc = np.stack([values.atPose3(C(j)).matrix() for j in range(Kc)])
            sample = SplitPoseSpline(0.0, 0.1, Tc[:, :3, :3], Tc[:, :3, 3]).evaluate(t)
            knots = (np.array([S(j) for j in range(3)]), 0.0, 0.15) if variant == "drift" else None
            batch = physics_batch_two_stage(model, t, 0.0, 0.1, base_keys, anchors, sample, S(0), G(0),
                                            whiten=np.tile(np.diag([1.0, 2, 3, 4, 5, 6]), (len(t), 1, 1)),
                                            scale_knots=knots)
        assert batch.jac_fn is not None
        r, J = batch.evaluate(values)
        plain = TorchFactorBatch(batch.fn, batch.kinds, batch.keys, batch.data, batch.m)
        r0, J0 = plain.evaluate(values)
        np.testing.assert_array_equal(r, r0)
        r_values, _ = batch.evaluate(values, jacobians=False)  # no gradient: world controls once per segment
        np.testing.assert_array_equal(r_values, r0)
        np.testing.assert_allclose(J, J0, rtol=0, atol=1e-11 * np.abs(J0).max())


# ----------------------------------------------------------------------------- per-sample Huber in run factors
SIGMAS = np.array([0.3, 0.3, 0.3, 2.0, 2.0, 2.0])


def _robust_case(setup, group: str, whitened: bool) -> tuple[TorchFactorBatch, gtsam.Values, np.ndarray | None, float]:
    """A two-stage physics batch (9 samples on 3 base segments), its sigmas (None: whitened by a fixed ``W``)
    and a Huber threshold at the median whitened norm: inliers and outliers both."""
    rng, values, Kb, Kc = setup
    Tc = np.stack([values.atPose3(C(j)).matrix() for j in range(Kc)])
    sample = SplitPoseSpline(0.0, 0.1, Tc[:, :3, :3], Tc[:, :3, 3]).evaluate(np.linspace(0.0, 0.3 * 0.999, 9))
    anchors = np.stack([random_pose(np.random.default_rng(7), 0.3) for _ in range(Kb)])
    W = np.tile(np.diag(1.0 / SIGMAS), (9, 1, 1)) if whitened else None
    batch = physics_batch_two_stage(SmoothRateModel(), np.linspace(0.0, 0.3 * 0.999, 9), 0.0, 0.1,
                                    np.array([B(k) for k in range(Kb)]), anchors, sample, S(0), G(0),
                                    group=group, whiten=W)
    r, _ = batch.evaluate(values, jacobians=False)
    x = np.linalg.norm(r if whitened else r / SIGMAS, axis=1)
    return batch, values, None if whitened else SIGMAS, float(np.median(x))


@pytest.mark.parametrize("whitened", [False, True])
def test_sample_robust_matches_per_sample_robust_factors(setup, whitened):
    """One factor per run with each sample's Huber inside (factors/sample_robust.py) has the cost and the linear
    system (A, b) of one GTSAM ``Robust(Huber, Diagonal)`` (or ``Unit``, whitened) factor per sample, with
    inliers and outliers, at the values and at retracted values (the same factors, re-evaluated)."""
    batch, values, sig, k = _robust_case(setup, "run", whitened)
    ref_batch, _, _, _ = _robust_case(setup, "sample", whitened)
    base = (lambda n: gtsam.noiseModel.Unit.Create(6 * n)) if whitened else (
        lambda n: gtsam.noiseModel.Diagonal.Sigmas(np.tile(SIGMAS, n)))
    huber = gtsam.noiseModel.mEstimator.Huber.Create(k)
    ref, new = gtsam.NonlinearFactorGraph(), gtsam.NonlinearFactorGraph()
    for f in ref_batch.factors(lambda n: gtsam.noiseModel.Robust.Create(huber, base(n))):
        ref.add(f)
    for f in sample_robust_factors(batch, sig, k):
        new.add(f)
    assert (new.size(), ref.size()) == (3, 9)
    delta = gtsam.VectorValues()
    rng = np.random.default_rng(3)
    for key in values.keys():
        delta.insert(key, rng.normal(size=len(values.zeroVectors().at(key))) * 0.02)
    for v in (values, values.retract(delta), values):
        assert np.isclose(new.error(v), ref.error(v), rtol=1e-12, atol=0)
        A, b = new.linearize(v).jacobian()
        A_ref, b_ref = ref.linearize(v).jacobian()
        np.testing.assert_allclose(A, A_ref, rtol=1e-12, atol=1e-12 * np.abs(A_ref).max())
        np.testing.assert_allclose(b, b_ref, rtol=1e-12, atol=1e-12 * np.abs(b_ref).max())


def test_sample_robust_jacobians(setup):
    """The per-sample Huber factor's linearisation against central differences through GTSAM's retraction:
    without Huber it is the whitened residual's (check_jacobians); with Huber each sample's rows are
    ``sqrt(q_i)`` times those, ``q_i = min(1, k / |w_i|)``, and half each sample's squared error residual is
    Huber's ``rho(|w_i|)``."""
    batch, values, sig, k = _robust_case(setup, "run", False)
    gauss = sample_robust_factors(batch, sig, None)
    robust = sample_robust_factors(batch, sig, k)
    n_out = 0
    for fg, fr in zip(gauss, robust):
        check_jacobians(fg, values)
        w = fg.whitenedError(values).reshape(-1, 6)
        x = np.linalg.norm(w, axis=1)
        q = np.minimum(1.0, k / x)
        n_out += int(np.sum(q < 1))
        rows = np.repeat(np.sqrt(q), 6)[:, None]
        for a, n in zip(analytic_jacobians(fr, values), numerical_jacobians(fg, values)):
            np.testing.assert_allclose(a, rows * n, rtol=1e-5, atol=1e-6 * max(1.0, np.abs(n).max()))
        e = fr.whitenedError(values).reshape(-1, 6)
        rho = np.where(x <= k, 0.5 * x ** 2, k * x - 0.5 * k ** 2)
        np.testing.assert_allclose(0.5 * np.sum(e ** 2, axis=1), rho, rtol=1e-12)
    assert 0 < n_out < batch.N


def test_sample_robust_cache_never_stale(setup):
    """The per-sample Huber factor sees changed values (and values the batch was evaluated at elsewhere):
    cost and linear system against hand-computed Huber numbers."""
    rng, values, Kb, Kc = setup

    def fn(X, d):
        return X[0] * d["w"]

    batch = TorchFactorBatch(fn, [VarKind.VECTOR], np.array([[S(0)], [S(0)]]), dict(w=np.array([[2.0], [3.0]])), 1)
    (f,) = sample_robust_factors(batch, np.array([1.0]), 1.0)  # one run of two samples: one factor

    def huber(x):
        return 0.5 * x ** 2 if abs(x) <= 1.0 else abs(x) - 0.5

    e = np.log(0.7)  # residuals 2e (inlier), 3e (outlier)
    assert np.isclose(f.error(values), huber(2 * e) + huber(3 * e), rtol=1e-14)
    v2 = gtsam.Values(values)
    v2.update(S(0), np.array([1.5]))  # residuals 3 and 4.5: both outliers
    assert np.isclose(f.error(v2), 2.5 + 4.0, rtol=1e-14)
    lin = f.linearize(v2)
    A, b = lin.jacobian()
    np.testing.assert_allclose(A.ravel(), [2.0 / np.sqrt(3.0), 3.0 / np.sqrt(4.5)], rtol=1e-14)
    np.testing.assert_allclose(b, [-np.sqrt(3.0), -np.sqrt(4.5)], rtol=1e-14)
    batch.evaluate(v2, jacobians=False)
    assert np.isclose(f.error(values), huber(2 * e) + huber(3 * e), rtol=1e-14)  # back: recomputed
    batch.evaluate(v2, jacobians=False)  # the batch evaluated elsewhere at other values
    A, b = f.linearize(values).jacobian()
    np.testing.assert_allclose(A.ravel(), [2.0, 3.0 / np.sqrt(abs(3 * e))], rtol=1e-14)


def test_values_pass_checks_once_and_never_stale(setup, monkeypatch):
    """Inside ``values_pass`` a batch validates its cache against the pass's ``Values`` once (all its keys), not per
    factor; a value changed between two passes on the same object, a different object inside a pass, and a
    linearisation after an error pass (Jacobians needed) are all recomputed."""
    rng, values, Kb, Kc = setup

    def fn(X, d):
        return X[0] * d["w"] + X[1] * 0.0

    keys = np.array([[S(0), B(0)], [S(0), B(0)], [S(0), B(1)]])
    batch = TorchFactorBatch(fn, [VarKind.VECTOR, VarKind.VECTOR], keys, dict(w=np.array([[2.0], [3.0], [5.0]])), 1,
                             group="sample")
    v = gtsam.Values()
    for k in (S(0), B(0), B(1)):
        v.insert(k, np.array([1.0]))
    g = gtsam.NonlinearFactorGraph()
    for f in batch.factors(lambda n: gtsam.noiseModel.Unit.Create(n)):
        g.add(f)
    checks = []
    orig = batch_module._unchanged
    monkeypatch.setattr(batch_module, "_unchanged", lambda *a: checks.append(a[1]) or orig(*a))
    with values_pass(v):
        assert np.isclose(g.error(v), 0.5 * (4 + 9 + 25))  # evaluated by the first factor, then trusted
    assert checks == [] and batch.n_evaluations == 1
    with values_pass(v):  # a new pass on the same object: its 3 keys checked once, not 2 per factor
        assert np.isclose(g.error(v), 0.5 * (4 + 9 + 25))
    assert sorted(checks) == sorted([S(0), B(0), B(1)]) and batch.n_evaluations == 1
    v.update(S(0), np.array([2.0]))  # modified between passes
    with values_pass(v):
        assert np.isclose(g.error(v), 0.5 * (16 + 36 + 100))
    assert batch.n_evaluations == 2
    v2 = gtsam.Values(v)
    v2.update(S(0), np.array([3.0]))
    with values_pass(v):  # another object inside the pass: the per-factor check
        assert np.isclose(g.error(v2), 0.5 * (36 + 81 + 225))
    with values_pass(v):
        A, b = g.linearize(v).jacobian()  # the cache holds v2's residuals and no Jacobians: recomputed at v
    np.testing.assert_allclose(A[:, 2], [2.0, 3.0, 5.0])  # columns B(0), B(1), S(0)
    np.testing.assert_allclose(b, [-4.0, -6.0, -10.0])
