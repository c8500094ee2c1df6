"""Consistency check 5 (springgraph.estimator.halves_check): a VO whose scale changes along the recording is
reported unreliable, with a widened scale sigma; a VO without such a change passes."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from springgraph.bench_sim import simulate_vo_case
from springgraph.estimator import SolveConfig, SpringProblem
from springgraph.estimator.halves_check import HALF_MIN_S, halves_check_applies
from springgraph.models.exact import ExactSpringModel
from springgraph.observability import UNRELIABLE_PREFIX
from springgraph.rig import load_rig
from springgraph.trajectory import Trajectory
from search_settings import QUICK_SEARCH

#: the quick search, the knot and smoothing terms off: the checks are what is tested
CFG = SolveConfig(**QUICK_SEARCH, max_iterations=30, knot_systematic=False, smoothing_systematic=False)


@pytest.fixture(scope="module")
def case():
    """10 s of the smooth bench base (pattern C, seed 2) at 3 % VO noise, and the exact damped model."""
    torch.set_num_threads(1)
    rig = load_rig()
    _, vo, truth, _ = simulate_vo_case(rig, 2, 10.0, 3.0)
    return ExactSpringModel(rig, damping=True), vo, truth


def _scale_jump(vo: Trajectory, t_jump: float, factor: float) -> Trajectory:
    """The VO with its positions before ``t_jump`` [s] at ``factor`` x the scale of the rest, continuous at the
    jump: a monocular map whose first part was triangulated at another scale."""
    T = vo.T.copy()
    j = int(np.searchsorted(vo.t, t_jump))
    p_j = T[j, :3, 3].copy()
    T[:j, :3, 3] = p_j + factor * (T[:j, :3, 3] - p_j)
    return Trajectory(vo.t, T, vo.name)


def test_a_vo_scale_jump_is_reported_unreliable(case):
    """The first 4 s of VO at 0.3x the scale of the rest (a rendered clip's VO had them at half, docs/BENCH.md):
    the halves' scales are more than a factor 1.65 apart (measured here: -1.15 in ln), the result is unreliable
    with that reason, and the scale sigma reaches the farther half's scale."""
    model, vo, _ = case
    res = SpringProblem(_scale_jump(vo, 4.0, 0.3), model, CFG).solve()
    halves = res.info["consistency"]["halves"]
    assert not halves["passed"] and abs(halves["log_ratio"]) > CFG.consistency_halves
    assert not res.reliable
    assert any(w.startswith(UNRELIABLE_PREFIX + "the two halves of the recording") for w in res.warnings)
    assert any("two halves" in r for r in res.info["consistency"]["reasons"])
    assert res.scale_sigma >= max(abs(s - res.scale) for s in halves["scales"])
    assert halves["scale_sigma_before"] < res.scale_sigma


def test_a_consistent_vo_passes_and_short_or_off_is_not_checked(case):
    """The same VO without the jump: the halves agree within the threshold (measured here: -0.03 in ln) and
    no reason of check 5 is given; under 2 x HALF_MIN_S of VO, or with ``consistency_halves: null``, no check."""
    model, vo, _ = case
    res = SpringProblem(vo, model, CFG).solve()
    halves = res.info["consistency"]["halves"]
    assert halves["passed"] and abs(halves["log_ratio"]) < 0.5 * CFG.consistency_halves
    assert not any("two halves" in w for w in res.warnings)
    short = vo.subset(np.nonzero(vo.t < vo.t[0] + 2 * HALF_MIN_S - 0.5)[0])
    assert not halves_check_applies(SpringProblem(short, model, CFG))
    assert not halves_check_applies(SpringProblem(vo, model, replace(CFG, consistency_halves=None)))
