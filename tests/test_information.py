"""Per-window information shares of a solve (springgraph.estimator.information): they add up, agree with
the marginals the solve reports, and are drawn under the trajectory plot."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from springgraph.bench_sim import make_vo
from springgraph.estimator import SolveConfig, SpringProblem
from springgraph.models.exact import ExactSpringModel
from springgraph.plots import render_png, trajectory_figure
from springgraph.rig import load_rig
from springgraph.simulator import simulate
from search_settings import QUICK_SEARCH, NO_POST_SOLVE

FAST = dict(QUICK_SEARCH, **NO_POST_SOLVE, max_iterations=15)


@pytest.fixture(scope="module")
def solved():
    torch.set_num_threads(1)
    rig = load_rig()
    sim = simulate(rig, "C", seconds=6.0, seed=2, handheld=1.0)
    cam = sim.camera.subset(np.arange(0, len(sim.camera), 12))
    vo, _ = make_vo(cam, (0.05, 0.005), 1.0, 0.0, np.random.default_rng(2))
    return SpringProblem(vo, ExactSpringModel(rig), SolveConfig(**FAST)).solve()


def test_shares_add_up_and_agree_with_the_marginals(solved):
    sh = solved.info["information_shares"]
    assert sh["window_s"] == 2.0 and len(sh["scale_share"]) == len(sh["t_start"]) == 3
    for key in ("scale", "gravity"):
        shares = np.array(sh[f"{key}_share"])
        assert np.all(shares >= 0) and np.all(shares <= 1)
        assert shares.sum() + sh[f"prior_{key}_share"] == pytest.approx(1.0, abs=1e-9)
        assert shares.min() > 0.05  # hand-held: every window carries some of it
    C = np.linalg.inv(np.array(sh["marginal_information"]))
    infl = solved.sigma_inflation
    assert math.sqrt(C[0, 0]) * infl == pytest.approx(solved.info["log_scale_sigma"], rel=1e-3)
    g_deg = math.degrees(math.sqrt(np.linalg.eigvalsh(C[1:, 1:]).max())) * infl
    assert g_deg == pytest.approx(solved.gravity_sigma_deg, rel=1e-3)


def test_trajectory_plot_draws_the_shares_under_it(solved):
    fig = trajectory_figure({"base": solved.base}, ("xz", "xy"), shares=solved.info["information_shares"])
    assert len(fig.axes) == 3 and fig.axes[2].get_xlabel() == "time (s)"
    assert len(fig.axes[2].patches) == 2 * len(solved.info["information_shares"]["t_start"])
    assert render_png(fig)[:4] == b"\x89PNG"
