"""scale_model: drift (estimator/scale_drift.py, docs/estimator.md E18): the log-scale history is solved,
follows a drifting VO scale better than the constant scale does, and states what its sigma holds."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from springgraph.bench_sim import make_vo
from springgraph.errors import ConfigError
from springgraph.estimator import SolveConfig, SpringProblem
from springgraph.estimator.scale_drift import scale_knot_times
from springgraph.models.exact import ExactSpringModel
from springgraph.pose_jitter import swing_rms
from springgraph.rig import load_rig
from springgraph.simulator import simulate


def test_scale_knot_times_cover_the_data():
    t = scale_knot_times(0.1, 29.9, 10.0)
    assert len(t) == 4 and t[0] == 0.1 and t[-1] == pytest.approx(29.9) and np.allclose(np.diff(t), 29.8 / 3)
    assert len(scale_knot_times(0.0, 3.0, 10.0)) == 2  # at least one interval


def test_drift_needs_two_stage_and_round_trips():
    with pytest.raises(ConfigError, match="scale_model: drift needs formulation: two_stage"):
        SolveConfig(scale_model="drift", formulation="joint")
    with pytest.raises(ConfigError, match="scale_model"):
        SolveConfig(scale_model="wobbly")
    with pytest.raises(ConfigError, match="scale_knot_spacing"):
        SolveConfig(scale_knot_spacing=0.1)
    cfg = SolveConfig(scale_model="drift", scale_knot_spacing=5.0)
    assert SolveConfig.from_dict(cfg.to_dict()) == cfg


def test_drift_history_follows_a_drifting_scale():
    """Smooth base, noise-free VO whose metric scale grows 10 % per 10 s over 12 s: the history's knots
    sit closer to the true s(t) than the constant scale does, and the history grows; each knot's sigma is
    at least its marginal. (The history keeps the estimator's own bias, about 2 % here: what it removes
    is the drift, not that.)"""
    torch.set_num_threads(1)
    rig = load_rig(None)
    model = ExactSpringModel(rig, damping=True)
    sim = simulate(rig, "C", seconds=12.0, seed=1, rate_hz=360.0, handheld=0.0)
    cam = sim.camera.subset(np.arange(0, len(sim.camera), 12))
    vo, truth = make_vo(cam, swing_rms(sim.arrays["e"]), 0.0, 0.0, np.random.default_rng(1), scale_drift_per_10s=0.10)
    # check 5 off: it compares constant-scale halves, not the history tested here (tests/test_halves_check.py)
    cfg = SolveConfig(scale_model="drift", scale_knot_spacing=6.0, knot_systematic=False, information_shares=False,
                      consistency_halves=None)
    res = SpringProblem(vo, model, cfg).solve()
    d = res.info["scale_drift"]
    assert len(d["t"]) == 3 and d["converged"]
    s_true = np.interp(d["t"], vo.t, truth["scale_t"])
    err_hist = np.abs(np.asarray(d["scale"]) / s_true - 1)
    err_const = np.abs(res.scale / s_true - 1)
    assert np.sqrt(np.mean(err_hist ** 2)) < 0.6 * np.sqrt(np.mean(err_const ** 2)), (err_hist, err_const)
    assert d["scale"][-1] > 1.05 * d["scale"][0]  # it grows, as the truth (+11 % over the span)
    assert all(a >= b for a, b in zip(d["log_scale_sigma"], d["log_scale_sigma_stat"]))
    assert d["p"] < 0.01  # this much drift is detected
