"""The white-noise-on-jerk base prior's PSD estimated per solve (``jerk_psd_*: auto``, docs/estimator.md, E7b)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from springgraph.bench_sim import make_vo
from springgraph.errors import ConfigError
from springgraph.estimator import SolveConfig, SpringProblem
from springgraph.factors.priors import jerk_sigma
from springgraph.models.exact import ExactSpringModel
from springgraph.rig import load_rig
from springgraph.simulator import simulate


@pytest.fixture(scope="module")
def problem():
    """A 2 s smooth-base problem with an estimated translational and a fixed rotational jerk PSD."""
    torch.set_num_threads(1)
    rig = load_rig()
    sim = simulate(rig, "C", seconds=2.0, seed=3, handheld=0.0)
    vo, _ = make_vo(sim.camera.subset(np.arange(0, len(sim.camera), 12)), (0.05, 0.005), 0.0, 0.0,
                    np.random.default_rng(3))
    cfg = SolveConfig(base_knot_spacing=0.05, jerk_psd_trans="auto", jerk_psd_rot=2.0, knot_systematic=False,
                      camera_smoothing=None)
    return SpringProblem(vo, ExactSpringModel(rig), cfg)


def test_auto_psd_recovers_the_psd_of_a_white_jerk_base(problem):
    """World controls whose third differences are white with the PSD's sigma give that PSD back."""
    rng = np.random.default_rng(7)
    q_true, h, K = 40.0, problem.base_dt, problem.base_K
    d3 = rng.normal(scale=jerk_sigma(q_true, h), size=(K, 3))
    p = np.cumsum(np.cumsum(np.cumsum(d3, 0), 0), 0)  # thrice-integrated white noise (third differences d3)
    T = np.tile(np.eye(4), (K, 1, 1))
    T[:, :3, 3] = p
    values = problem.values_from(0.7, np.eye(3), T)
    q_tr, q_rot = problem.estimate_jerk_psds(values)
    n = 3 * (K - 3)
    assert abs(q_tr / q_true - 1) < 4 * np.sqrt(2 / n), (q_tr, q_true)  # chi^2_n / n has sd sqrt(2/n)
    assert q_rot == 2.0  # a configured channel keeps its value
    assert problem.jerk_psd_auto == (True, False)


def test_auto_psd_is_floored_on_a_base_without_jerk(problem):
    """A base with no jerk (a constant-velocity line) gets the configured floor, not zero."""
    K = problem.base_K
    T = np.tile(np.eye(4), (K, 1, 1))
    T[:, 0, 3] = 0.01 * np.arange(K)
    q_tr, _ = problem.estimate_jerk_psds(problem.values_from(1.0, np.eye(3), T))
    assert q_tr == problem.config.jerk_psd_floor[0]


@pytest.mark.parametrize("value", ["often", -1.0, 0.0])
def test_bad_jerk_psd_is_a_config_error(value):
    with pytest.raises(ConfigError, match="jerk_psd_trans"):
        SolveConfig(jerk_psd_trans=value)

