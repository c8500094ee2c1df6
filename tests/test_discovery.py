"""Unit tests of the discovery statistics on synthetic arrays (fast)."""

from __future__ import annotations

import numpy as np
import pytest

from springgraph.discovery import stats


def _ar1(n: int, phi: float, rng: np.random.Generator) -> np.ndarray:
    e = rng.standard_normal(n)
    x = np.zeros(n)
    for i in range(1, n):
        x[i] = phi * x[i - 1] + e[i]
    return x


def test_ljung_box_white_vs_correlated():
    rng = np.random.default_rng(0)
    p_white = [stats.ljung_box(rng.standard_normal(2000), 20).p_value for _ in range(40)]
    # under H0 the p-values are ~uniform: few below 0.01
    assert np.mean(np.asarray(p_white) < 0.01) <= 0.1
    assert stats.ljung_box(_ar1(2000, 0.5, rng), 20).p_value < 1e-6


def test_effective_n_ar1():
    rng = np.random.default_rng(1)
    x = _ar1(20000, 0.8, rng)
    assert stats.effective_n(x) == pytest.approx(20000 * 0.2 / 1.8, rel=0.15)
    assert stats.effective_n(rng.standard_normal(5000)) == pytest.approx(5000, rel=0.1)


def test_bic_prefers_true_order():
    rng = np.random.default_rng(2)
    n = 500
    x = rng.standard_normal((n, 3))
    y = x[:, 0] * 2.0 + 0.5 * rng.standard_normal(n)
    rss = []
    for k in (1, 2, 3):
        beta, *_ = np.linalg.lstsq(x[:, :k], y, rcond=None)
        rss.append(float(np.sum((y - x[:, :k] @ beta) ** 2)))
    b = [stats.bic(r, n, k) for r, k in zip(rss, (1, 2, 3))]
    assert int(np.argmin(b)) == 0


def test_cross_correlation_finds_lag():
    rng = np.random.default_rng(3)
    s = rng.standard_normal(3000)
    r = np.roll(s, 7) + 0.3 * rng.standard_normal(3000)
    lags, c = stats.cross_correlation(r, s, 20)
    assert lags[np.argmax(c)] == 7
    assert c.max() > 0.9


def test_signature_correlation():
    rng = np.random.default_rng(4)
    s = rng.standard_normal((1000, 3))
    assert stats.signature_correlation(2 * s + 0.01 * rng.standard_normal((1000, 3)), s) > 0.99
    assert stats.signature_correlation(rng.standard_normal((1000, 3)), s) < 0.02


def test_band_rms_parseval_and_location():
    fs = 200.0
    t = np.arange(4000) / fs
    x = np.sin(2 * np.pi * 3.0 * t) + 0.5 * np.sin(2 * np.pi * 20.0 * t)
    b = stats.band_rms(x, fs, [(0, 1), (1, 5), (5, 50), (50, 101)])
    assert b[1] == pytest.approx(np.sqrt(0.5), rel=1e-3)
    assert b[2] == pytest.approx(0.5 * np.sqrt(0.5), rel=1e-3)
    assert np.sqrt(np.sum(b**2)) == pytest.approx(np.std(x), rel=1e-6)
    f, p = stats.spectrum(x, fs)
    assert abs(f[np.argmax(p)] - 3.0) < 0.3


def test_window_rms():
    x = np.concatenate([np.ones(100), 3 * np.ones(100), np.ones(50)])
    t, r = stats.window_rms(x, 100.0, 1.0)
    np.testing.assert_allclose(r, [1.0, 3.0])
    np.testing.assert_allclose(t, [0.5, 1.5])


def test_block_bootstrap_coverage_correlated():
    """The block bootstrap's 95% lower bound falls below the true mean about 95% of the time."""
    rng = np.random.default_rng(5)
    hits = 0
    trials = 60
    for i in range(trials):
        x = _ar1(2000, 0.9, rng) * 0.1 + 0.0
        lb = stats.bootstrap_lower_bound([x[:1000], x[1000:]], block=100, n_boot=400, seed=i)
        hits += lb < 0.0
    assert hits / trials > 0.8
    # a real positive shift is detected
    x = _ar1(4000, 0.9, rng) * 0.1 + 0.2
    assert stats.bootstrap_lower_bound([x], block=100, n_boot=400) > 0


def test_block_sandwich_cov_matches_ols_when_white():
    rng = np.random.default_rng(6)
    n = 4000
    J = rng.standard_normal((n, 2))
    r = 0.5 * rng.standard_normal(n)
    cov = stats.block_sandwich_cov(J, r, np.arange(n) // 50)
    cov_ols = 0.25 * np.linalg.inv(J.T @ J)
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), np.sqrt(np.diag(cov_ols)), rtol=0.2)


# ---------------------------------------------------------------- gates, metric, grey box (fast)

from functools import lru_cache  # noqa: E402

from springgraph.discovery import gates  # noqa: E402


def test_gates_accept_real_and_reject_noise():
    rng = np.random.default_rng(7)
    before = [1.0 + 0.1 * rng.standard_normal(2000)]
    good = [0.3 + 0.1 * rng.standard_normal(2000)]
    same = [before[0] + 0.01 * rng.standard_normal(2000)]
    cfg = gates.GateConfig(n_boot=300)
    g = gates.evaluate_gates(before, good, 0.0, -100.0, np.array([1.0]), np.array([[0.01]]), 40.0, cfg)
    assert g.passed and g.bootstrap_lb > 0 and g.rel_improvement > 0.6
    g = gates.evaluate_gates(before, same, 0.0, 5.0, np.array([0.01]), np.array([[0.01]]), 40.0, cfg)
    assert not g.passed and not g.ci_excludes_zero and not g.passed_bic
    # 3-vector parameters use a Wald test
    assert gates.ci_excludes_zero(np.array([0.0, 0.0, 0.05]), np.eye(3) * 1e-4, 0.05)
    assert not gates.ci_excludes_zero(np.array([0.01, 0.0, 0.01]), np.eye(3) * 1e-4, 0.05)
    assert gates.significantly_better(good, before, 40.0, cfg)
    assert not gates.significantly_better(same, before, 40.0, cfg)


SECONDS = 12.0
NOISE = (5e-5, 0.02)
#: realistic effect sizes (simulator units) used in the hidden-effect tests
TRUTH = {
    "damping": 0.05,
    "cubic_stiffness": 3.0,
    "coupling": 0.3,
    "com_offset": 0.01,
    "time_offset": 0.005,
    "coulomb_friction": 0.003,
    "air_drag": 0.08,
    "preload": 0.3,
}


def _rig():
    from springgraph.rig import load_rig

    return load_rig()


def _analysis_rig(hidden):
    """The base model the workflow starts from: the simulation rig without the hidden effects."""
    rig = _rig()
    return rig.replace(beta=0.0) if "damping" in hidden else rig


@lru_cache(maxsize=None)
def _recordings(effects_key: tuple, seeds: tuple = (11, 12, 13)):
    from springgraph.discovery.data import KinematicsConfig, prepare_recording
    from springgraph.simulator import simulate

    rig = _rig()
    out = []
    for s in seeds:
        r = simulate(rig, "C", SECONDS, seed=s, effects=dict(effects_key), mocap_noise=NOISE)
        out.append(prepare_recording(r.base, r.camera, rig.g_w, KinematicsConfig(), name=f"sim{s}"))
    return out


def _discover(effects: dict, seeds=(11, 12, 13)):
    from springgraph.discovery.workflow import discover

    recs = _recordings(tuple(sorted(effects.items())), tuple(seeds))
    return discover(recs[:2], recs[2:], _analysis_rig(effects))


def _truth_vector(name):
    v = TRUTH[name]
    return [0.0, 0.0, v] if name == "com_offset" else [v]


def test_greybox_rig_roundtrip(tmp_path):
    """to_rig writes a rig the simulator loads, with the fitted effects."""
    from springgraph.discovery.greybox import GreyBoxModel
    from springgraph.rig import load_rig
    from springgraph.simulator import resolve_effects

    rig = _rig().replace(beta=0.0)
    m = GreyBoxModel(rig, ("damping", "com_offset", "preload"))
    x = m.x0.copy()
    x[m.index("beta")] = 0.004
    x[m.index("r_z")] = 0.01
    x[m.index("P")] = 0.2
    out = m.to_rig(x)
    out.save(tmp_path / "rig.yaml")
    back = load_rig(tmp_path / "rig.yaml")
    phys = resolve_effects(back)
    assert phys.beta == pytest.approx(0.004, rel=1e-6)
    assert phys.r_c[2] == pytest.approx(0.01)
    assert phys.preload == pytest.approx(0.2)
    np.testing.assert_allclose(phys.K6, m.physics(x).K6, rtol=1e-9)


def test_metric_removes_lateral_force():
    from springgraph.discovery.greybox import GreyBoxModel, make_metric

    m = make_metric(GreyBoxModel(_rig()))
    rng = np.random.default_rng(0)
    lateral = rng.standard_normal((50, 2)) @ m.G.T
    assert np.abs(lateral @ m.L).max() < 1e-9 * np.abs(lateral).max() / m.sigma.min()
    np.testing.assert_allclose(m.project(lateral), 0.0, atol=1e-9)


# ------------------------------------------------------- hidden effects (simulated recordings)


def test_nothing_hidden_names_nothing():
    res = _discover({})
    assert res.named == [] and res.ambiguous == []
    assert res.gap["after"] == res.gap["before"]


@pytest.mark.parametrize("effect", list(TRUTH))
def test_hidden_effect_is_named(effect):
    res = _discover({effect: TRUTH[effect]})
    assert res.named == [effect], (res.named, res.ambiguous, res.rounds)
    step = res.steps[0]
    for (name, (lo, hi)), truth in zip(step.ci.items(), _truth_vector(effect)):
        assert lo <= truth <= hi, (name, step.params, step.ci)
    assert res.gap["after"] <= 0.5 * res.gap["before"], res.gap


def test_two_hidden_effects_both_named():
    res = _discover({"com_offset": 0.01, "cubic_stiffness": 3.0})
    assert sorted(res.named) == ["com_offset", "cubic_stiffness"], (res.named, res.ambiguous)
    assert res.gap["after"] <= 0.5 * res.gap["before"]
    final = {s.effect: s for s in res.steps}
    lo, hi = final["cubic_stiffness"].final_ci["kappa"]  # the final joint fit's CIs cover the truths
    assert lo <= TRUTH["cubic_stiffness"] <= hi
    lo, hi = final["com_offset"].final_ci["r_z"]
    assert lo <= TRUTH["com_offset"] <= hi
    # off-axis components: within 0.1 mm of zero (a few-sigma, ~30 um bias is seen here)
    assert abs(final["com_offset"].final_params["r_x"]) < 1e-4 and abs(final["com_offset"].final_params["r_y"]) < 1e-4


def test_cli_discover_writes_report(tmp_path):
    """``springgraph discover`` end to end on written recordings: report.json fields, rig.yaml loadable."""
    import json

    from springgraph.cli.main import main
    from springgraph.rig import load_rig
    from springgraph.simulator import simulate, write_simulation

    rig = _rig()
    dirs = []
    for s in (21, 22, 23):
        r = simulate(rig, "C", 9.0, seed=s, effects={"time_offset": 0.005}, mocap_noise=NOISE)
        d = tmp_path / f"rec{s}"
        write_simulation(r, d)
        dirs.append(str(d))
    out = tmp_path / "out"
    rc = main(["discover", "--train", *dirs[:2], "--test", dirs[2], "--out", str(out)])
    assert rc == 0
    d = json.loads((out / "report.json").read_text())
    assert d["named"] == ["time_offset"]
    for key in ("effect", "params", "ci", "heldout_rms_before", "heldout_rms_after", "delta_bic"):
        assert key in d["steps"][0]
    assert set(d["gap"]) >= {"before", "after"} and d["gap"]["after"] < d["gap"]["before"]
    assert (out / "report.md").exists() and (out / "residual_spectra.png").exists()
    assert d["forward_check"]["final model"] < d["forward_check"]["base model"]
    back = load_rig(out / "rig.yaml")
    assert back.effects["time_offset"] == pytest.approx(0.005, abs=5e-4)


#: narrow-band drive: every base axis on one sinusoid (one common phase, so the rotation axis is fixed and
#: omega = d(theta)/dt exactly)
NARROW_F0 = 0.7  # Hz, well below the 1.51 Hz swing mode
NARROW_AMPS = (0.03, 0.03, 0.02, 0.12, 0.15, 0.15)  # x, y, z [m], rotation vector [rad] (base frame)
#: single-mode narrow-band drive for the confounding test: vertical only, 2 Hz (below the 2.52 Hz axial mode):
#: only the axial mode responds, so damping's phase lag is one number, like a time offset's
AXIAL_F0 = 2.0
AXIAL_AMPS = (0.0, 0.0, 0.02, 0.0, 0.0, 0.0)
#: realistic mocap noise (0.3 mm, 0.1 deg) as in the default training set: it hides the ~0.02 m/s^2
#: geometric-nonlinearity harmonics that separate damping from a time offset at 0.05 mm / 0.02 deg
REALISTIC_NOISE = (3e-4, 0.1)


def _narrowband_recording(rig, effects, seconds, seed, f0=NARROW_F0, amps=NARROW_AMPS, pre=16.0, ramp=6.0,
                          noise=NOISE):
    """Base moving as one sinusoid at ``f0`` Hz (per-axis amplitudes ``amps``), smoothly ramped in over ``ramp`` s starting
    ``pre`` s before the recording: with zeta = 0.05 the swing ring-down time is ~2 s, so the ramp's
    transient has decayed by > 4 ring-down times (e^-4.7) when the recording starts; camera simulated;
    ``noise`` = mocap (position [m], rotation [deg]) sigma."""
    from springgraph.discovery.data import KinematicsConfig, prepare_recording
    from springgraph.lie import make_T, so3_exp
    from springgraph.simulator import simulate_camera
    from springgraph.trajectory import Trajectory

    rng = np.random.default_rng(seed)
    ph = rng.uniform(0, 2 * np.pi)
    w = 2 * np.pi * f0
    A = np.asarray(amps, float)

    def base(t):
        t = np.asarray(t, float)
        s = np.clip((t + pre) / ramp, 0, 1)
        r = s * s * (3 - 2 * s)
        dr = np.where((s > 0) & (s < 1), 6 * s * (1 - s) / ramp, 0.0)
        sn, cs = np.sin(w * t + ph), np.cos(w * t + ph)
        q, dq = (r * sn)[:, None] * A, (dr * sn + r * w * cs)[:, None] * A
        T = make_T(so3_exp(q[:, 3:]), q[:, :3] + np.array([0.0, 0.0, 1.2]))
        return T, dq[:, 3:], dq[:, :3]

    t = np.arange(-pre, seconds, 1 / 360)
    sim = simulate_camera(rig, base, t, effects=effects)
    keep = t >= 0

    def noisy(T):
        out = T.copy()
        out[:, :3, :3] = T[:, :3, :3] @ so3_exp(rng.normal(0, np.radians(noise[1]), (len(T), 3)))
        out[:, :3, 3] += rng.normal(0, noise[0], (len(T), 3))
        return out

    b = Trajectory(t[keep], noisy(base(t[keep])[0]), "base")
    c = Trajectory(t[keep], noisy(sim.T_w_c[keep]), "camera")
    return prepare_recording(b, c, rig.g_w, KinematicsConfig(), name=f"narrow{seed}")


def _drive_power_fraction(rec, f0, half_width=0.25):
    """Fraction of the camera output's power ([f_c; alpha_c], mean removed, all channels) within ``f0`` +- half_width."""
    y = rec.measured_at(0.0)[rec.mask]
    y = (y - y.mean(0)) * np.hanning(len(y))[:, None]
    F = np.fft.rfftfreq(len(y), 1 / rec.fs)
    P = np.abs(np.fft.rfft(y, axis=0)) ** 2
    return float(P[np.abs(F - f0) < half_width].sum() / P.sum())


@pytest.mark.slow
def test_damping_vs_time_offset_broadband_resolves():
    """Broad-band motion: hidden damping is named alone; time_offset does not pass on its own."""
    broad = _discover({"damping": TRUTH["damping"]})
    assert not {c["effect"]: c for c in broad.rounds[0]}["time_offset"]["passed"]
    assert broad.named == ["damping"] and broad.ambiguous == []


@pytest.mark.slow
def test_damping_vs_time_offset_narrowband_ambiguous():
    """Narrow-band motion exciting one mode (vertical-only 2 Hz drive after ring-down, realistic mocap noise):
    hidden damping is explained as well by a time offset (both pass the gates on their own) and the workflow
    reports them as ambiguous, naming neither. Also covers the unexcited axes: their stiffness scales are
    held by the weak prior (no overflow, no indefinite K6)."""
    from springgraph.discovery.workflow import discover

    rig = _rig()
    recs = [_narrowband_recording(rig, {"damping": TRUTH["damping"]}, SECONDS, s, f0=AXIAL_F0, amps=AXIAL_AMPS,
                                  noise=REALISTIC_NOISE) for s in (1, 2, 3)]
    assert _drive_power_fraction(recs[0], AXIAL_F0) > 0.9  # the camera response is truly narrow-band
    res = discover(recs[:2], recs[2:], rig.replace(beta=0.0))
    assert np.all(np.isfinite(res.base_fit.x)) and np.all(np.abs(res.base_fit.x[:res.base_fit.model.n_k]) < 1.5)
    first = {c["effect"]: c for c in res.rounds[0]}
    assert first["damping"]["passed"] and first["time_offset"]["passed"], (first["damping"], first["time_offset"])
    assert any({"damping", "time_offset"} <= set(g) for g in res.ambiguous), (res.named, res.ambiguous)
    assert "damping" not in res.named and "time_offset" not in res.named
