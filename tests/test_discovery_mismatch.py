"""Discovery under model-form mismatch (issue 17): noise model, spectral test, stability helpers,
residual fallback, the mismatched rig, and the ``unexplained`` flag end to end (seeded, fast)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
from scipy import signal

from springgraph.discovery import fallback, modelform, noise, stability
from springgraph.discovery.diagnostics import CHANNELS

FS = 40.0
N = 440  # 11 s at the fit rate, as a held-out recording of the benchmarks
BANDS = modelform.bands_below((0.0, 1.0, 2.0, 4.0, 8.0), 6.0)


def _coloured_noise(rng: np.random.Generator, n: int = N) -> np.ndarray:
    """Band-limited (6 Hz) noise on 6 channels with a strong cross-channel correlation (like f_x and alpha_y)."""
    x = rng.standard_normal((n, 6))
    x[:, 4] += 2.0 * x[:, 0]
    sos = signal.butter(4, 6.0, fs=FS, output="sos")
    return signal.sosfiltfilt(sos, x, axis=0)


# ------------------------------------------------------------------------------------- noise model


def test_mocap_noise_sigma_recovers_white_noise_on_moving_pose():
    from springgraph.lie import make_T, so3_exp
    from springgraph.trajectory import Trajectory

    rng = np.random.default_rng(0)
    t = np.arange(0, 10, 1 / 360)
    rot = np.stack([0.3 * np.sin(2 * np.pi * 0.7 * t), 0.2 * np.sin(2 * np.pi * 1.9 * t), 0.1 * t], axis=1)
    pos = np.stack([0.2 * np.sin(2 * np.pi * 1.1 * t), 0.05 * np.cos(2 * np.pi * 2.5 * t), 0.01 * t], axis=1)
    traj = Trajectory(t, make_T(so3_exp(rot), pos), "x")
    est = noise.mocap_noise_sigma(noise.add_noise(traj, noise.MocapNoise(5e-5, np.radians(0.02)), rng))
    assert est.position_m == pytest.approx(5e-5, rel=0.1)
    assert est.rotation_rad == pytest.approx(np.radians(0.02), rel=0.1)
    clean = noise.mocap_noise_sigma(traj)  # smooth motion alone reads as (almost) no noise
    assert clean.position_m < 2e-6 and clean.rotation_rad < np.radians(0.001)


# ------------------------------------------------------------------------------------- spectral test


def _excess(residual, draws, cfg):
    test = modelform.excess_test([residual], [[d] for d in draws], FS, BANDS, CHANNELS)
    return test, modelform.decide(test, cfg)


def test_excess_test_false_alarm_rate_on_noise():
    """Residual and noise model from the same coloured, correlated process: the pooled test and the
    Bonferroni cell test each flag at most alpha of the trials (no practical floor, ``min_excess = 0``)."""
    rng = np.random.default_rng(1)
    cfg = modelform.ModelFormConfig(alpha=0.05, min_excess=0.0)
    trials = 300
    pooled = cells = 0
    p_values = []
    for _ in range(trials):
        test, (flag, _) = _excess(_coloured_noise(rng), [_coloured_noise(rng) for _ in range(3)], cfg)
        pooled += flag
        cells += any(c.p_value < cfg.alpha / len(test.cells) for c in test.cells)
        p_values.append(test.p_value)
    # binomial(300, 0.05): mean 15, 99.9 % upper bound ~28
    assert pooled / trials <= 0.09 and cells / trials <= 0.09
    assert np.median(p_values) > 0.2  # p-values not piled up near zero


def test_excess_test_flags_and_locates_a_structured_residual():
    """A 2.5 Hz oscillation in f_y (about 13x the noise power of that band and channel, 1.5x the residual's total
    noise power): flagged at the default floor, and the 2-4 Hz f_y cell holds most of the excess."""
    rng = np.random.default_rng(2)
    cfg = modelform.ModelFormConfig()
    r = _coloured_noise(rng)
    t = np.arange(N) / FS
    r[:, 1] += 1.5 * np.sin(2 * np.pi * 2.5 * t)
    test, (flag, where) = _excess(r, [_coloured_noise(rng) for _ in range(3)], cfg)
    assert flag and test.ratio > 1.5
    assert where and where[0].band_hz == (2.0, 4.0) and where[0].channel == "f_y"
    assert where[0].excess_share > 0.6


def test_excess_test_default_floor_passes_noise():
    rng = np.random.default_rng(3)
    flags = [_excess(_coloured_noise(rng), [_coloured_noise(rng) for _ in range(3)], modelform.ModelFormConfig())[1][0]
             for _ in range(50)]
    assert not any(flags)


# ------------------------------------------------------------------------------------- stability helpers


def test_intervals_overlap_and_gain():
    assert stability.intervals_overlap([[(0.0, 1.0), (2.0, 3.0)], [(0.5, 2.0), (2.9, 4.0)]])
    assert not stability.intervals_overlap([[(0.0, 1.0), (2.0, 3.0)], [(0.5, 2.0), (3.1, 4.0)]])
    gain = stability.per_recording_gain([np.ones(10), np.ones(10)], [0.5 * np.ones(10), 1.1 * np.ones(10)])
    assert gain == pytest.approx([0.5, -0.1])


# ------------------------------------------------------------------------------------- residual fallback


def test_sparse_fit_recovers_support_and_generalises():
    rng = np.random.default_rng(4)
    X = rng.standard_normal((2000, 12))
    Y = np.stack([2.0 * X[:, 0] - 0.5 * X[:, 7], 0.3 * X[:, 3]], axis=1) + 0.05 * rng.standard_normal((2000, 2))
    coef, mu, sd = fallback.sparse_fit(X[:1000], Y[:1000], fallback.FallbackConfig())
    assert set(np.flatnonzero(coef[:, 0])) == {0, 7} and set(np.flatnonzero(coef[:, 1])) == {3}
    resid = Y[1000:] - Y[:1000].mean(axis=0) - (((X[1000:] - mu) / sd) @ coef)
    assert np.std(resid) < 0.07  # held-out: down to the noise


# ------------------------------------------------------------------------------------- mismatched rig


def test_mismatched_rig_is_outside_the_library():
    from springgraph.errors import ConfigError
    from springgraph.physics import EFFECTS
    from springgraph.rig import load_rig
    from springgraph.sim_mismatch import TILT_COUPLING_ENTRIES, SpringMismatch, mismatched_rig

    rig = load_rig()
    m = SpringMismatch((0.01, 0.0, 0.0), tilt_coupling_scale=0.5)
    out = mismatched_rig(rig, m)
    np.testing.assert_allclose(out.T_c_tip[:3, 3] - rig.T_c_tip[:3, 3], [0.01, 0.0, 0.0])
    for i, j in TILT_COUPLING_ENTRIES:
        assert out.K6[i, j] == pytest.approx(0.5 * rig.K6[i, j])
    assert out.effects == rig.effects and "mismatch" not in EFFECTS
    assert SpringMismatch().is_null and not m.is_null
    with pytest.raises(ConfigError):
        mismatched_rig(rig, SpringMismatch(tilt_coupling_scale=10.0))


# ------------------------------------------------------------------------------------- end to end

SECONDS = 8.0
MOCAP = (5e-5, 0.02)
#: 5 mm lateral move of the spring tip: half the benchmark's mismatch
SMALL_MISMATCH = (0.005, 0.0, 0.0)


@lru_cache(maxsize=None)
def _recordings(mismatch: tuple) -> list:
    from springgraph.discovery.data import KinematicsConfig, prepare_recording
    from springgraph.rig import load_rig
    from springgraph.sim_mismatch import SpringMismatch, mismatched_rig
    from springgraph.simulator import simulate

    rig = load_rig()
    sim_rig = mismatched_rig(rig, SpringMismatch(mismatch))
    return [prepare_recording(*(lambda r: (r.base, r.camera))(simulate(sim_rig, "C", SECONDS, seed=s, mocap_noise=MOCAP)),
                              rig.g_w, KinematicsConfig(), name=f"m{s}") for s in (31, 32, 33)]


@lru_cache(maxsize=None)
def _discover(mismatch: tuple):
    from springgraph.discovery.workflow import discover
    from springgraph.rig import load_rig

    recs = _recordings(mismatch)
    return discover(recs[:2], recs[2:], load_rig())


def test_small_mismatch_is_unexplained_and_names_nothing(tmp_path):
    import json

    from springgraph.discovery.report import write_report

    res = _discover(SMALL_MISMATCH)
    assert res.named == [] and res.ambiguous == []
    assert res.unexplained is True
    mf = res.model_form
    assert mf.ratio > 10 and mf.where
    assert mf.structured_f_rms_after > 5 * mf.noise_floor_f_rms
    assert mf.gap_left_fraction == pytest.approx(1.0)  # nothing named: the whole structured gap is left
    assert res.fallback is not None and res.fallback.heldout_f_rms_after < res.fallback.heldout_f_rms_before
    d = write_report(res, tmp_path / "out", plots=False)
    back = json.loads((tmp_path / "out" / "report.json").read_text())
    assert back["unexplained"] is True and back["model_form"]["where"] and d["fallback"]["n_terms"] > 0
    assert "unexplained: true" in (tmp_path / "out" / "report.md").read_text()


def test_right_rig_is_not_unexplained():
    res = _discover((0.0, 0.0, 0.0))
    assert res.named == [] and res.unexplained is False and res.fallback is None
    assert res.model_form.ratio < 1.5


def test_training_subsets_are_disjoint():
    """Two recordings split by recording; one recording split into its two time halves (disjoint, covering)."""
    recs = _recordings((0.0, 0.0, 0.0))
    a, b = stability.training_subsets(recs[:2])
    assert [r.name for r in a] == ["m31"] and [r.name for r in b] == ["m32"]
    h0, h1 = (s[0] for s in stability.training_subsets(recs[:1]))
    assert not np.any(h0.mask & h1.mask) and np.array_equal(h0.mask | h1.mask, recs[0].mask)
    assert abs(int(h0.mask.sum()) - int(h1.mask.sum())) <= 1


def test_model_form_failure_keeps_the_analysis(monkeypatch, tmp_path):
    """A model-form check that raises leaves the named effects and gap in place, with a warning."""
    from springgraph.discovery import workflow
    from springgraph.discovery.data import DiscoveryError
    from springgraph.discovery.report import write_report
    from springgraph.rig import load_rig

    def broken(*args, **kwargs):
        raise DiscoveryError("no noise estimate")

    monkeypatch.setattr(workflow, "check_model_form", broken)
    recs = _recordings((0.0, 0.0, 0.0))
    res = workflow.discover(recs[:2], recs[2:], load_rig())
    assert res.unexplained is None and res.model_form is None and res.gap["before"] > 0
    assert any("model-form check failed" in w for w in res.warnings)
    d = write_report(res, tmp_path / "out", plots=False)
    assert d["unexplained"] is None and any("model-form" in w for w in d["warnings"])
