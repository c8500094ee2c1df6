"""SpringProblem: graph built from an explicit spec, all state made in __init__, public solve from given values."""

from __future__ import annotations

import ast
from pathlib import Path

import gtsam
import numpy as np
import pytest
import torch

import springgraph.estimator as estimator_pkg
from springgraph.bench_sim import make_vo
from springgraph.estimator import SolveConfig, SpringProblem
from springgraph.estimator.graph import build_graph
from springgraph.factors import S
from springgraph.models.exact import ExactSpringModel
from springgraph.rig import load_rig
from springgraph.simulator import simulate
from springgraph.spline_fit import fit_pose_spline
from search_settings import QUICK_SEARCH

ROOT = Path(__file__).resolve().parents[1]
FAST = dict(QUICK_SEARCH, max_iterations=15, knot_systematic=False, smoothing_systematic=False)


@pytest.fixture(scope="module")
def case():
    torch.set_num_threads(1)
    rig = load_rig(ROOT / "configs" / "rig.yaml")
    sim = simulate(rig, "C", seconds=4.0, seed=2, handheld=0.0)
    cam = sim.camera.subset(np.arange(0, len(sim.camera), 12))
    vo, truth = make_vo(cam, (0.05, 0.005), 0.0, 0.0, np.random.default_rng(2))
    model = ExactSpringModel(rig)
    prob = SpringProblem(vo, model, SolveConfig(**FAST))
    # the true start in the estimator's world (origin at the VO origin, yaw of R_w_vo)
    sp = fit_pose_spline(sim.base.subset(np.searchsorted(sim.base.t, prob.t_samples)), prob.base_dt, prob.config.order)
    R_w_vo = truth["R_vo_w"].T
    T = sp.T_ctrl.copy()
    T[:, :3, 3] += truth["scale"] * (vo.positions[0] @ R_w_vo.T) - cam.positions[0]
    return dict(vo=vo, model=model, prob=prob, scale=truth["scale"], R_w_vo=R_w_vo, base_T=T)


def _same(a, b) -> None:
    assert a.scale == b.scale and a.cost == b.cost and a.iterations == b.iterations
    assert np.array_equal(a.R_w_vo, b.R_w_vo) and np.array_equal(a.base.T, b.base.T)
    assert a.scale_sigma == b.scale_sigma and a.gravity_sigma_deg == b.gravity_sigma_deg


def test_fresh_problem_solves_from_given_values(case):
    """A fresh problem solved from ``values_from`` of a known start holds the yaw of that start (no private call):
    the same answer, bit for bit, as with the yaw reference set first (the initialisation's internal path)."""
    fresh = case["prob"]
    r_fresh = fresh.solve(fresh.values_from(case["scale"], case["R_w_vo"], case["base_T"]))
    assert np.array_equal(fresh.spec.yaw_R0, case["R_w_vo"])
    internal = SpringProblem(case["vo"], case["model"], fresh.config, camera_fit=fresh.camera_fit)
    internal.set_yaw_reference(case["R_w_vo"])
    r_internal = internal.solve(internal.values_from(case["scale"], case["R_w_vo"], case["base_T"]),
                                yaw_reference=case["R_w_vo"])
    _same(r_fresh, r_internal)


def test_public_path_reproduces_the_initialised_solve(case):
    """``solve()`` equals ``solve(values, yaw_reference)`` from the public ``initial_start()``."""
    cfg = case["prob"].config
    a = SpringProblem(case["vo"], case["model"], cfg, camera_fit=case["prob"].camera_fit)
    b = SpringProblem(case["vo"], case["model"], cfg, camera_fit=case["prob"].camera_fit)
    values, R_ref = b.initial_start()
    _same(a.solve(), b.solve(values, yaw_reference=R_ref))


def test_state_is_made_in_init_and_graph_follows_the_spec(case):
    prob = SpringProblem(case["vo"], case["model"], case["prob"].config, camera_fit=case["prob"].camera_fit)
    names = set(vars(prob))
    n = prob.graph.size()
    assert build_graph(prob.spec).size() == n
    f = gtsam.PriorFactorVector(S(0), np.array([np.log(case["scale"])]), gtsam.noiseModel.Isotropic.Sigma(1, 0.05))
    prob.add_factor(f)
    assert prob.graph.size() == n + 1 and prob.user_factors == (f,)
    alt = prob.variant(prob.config)
    assert alt.user_factors == (f,) and alt.graph.size() == n + 1
    prob.solve(prob.values_from(case["scale"], case["R_w_vo"], case["base_T"]))
    assert set(vars(prob)) == names  # no attribute created on the fly


def _self_attr_probes(tree: ast.AST) -> list[int]:
    """Lines calling ``getattr(self, ...)`` / ``hasattr(self, ...)``."""
    return [node.lineno for node in ast.walk(tree)
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("getattr", "hasattr")
            and node.args and isinstance(node.args[0], ast.Name) and node.args[0].id == "self"]


def test_estimator_modules_are_small_and_probe_no_attributes():
    for path in sorted(Path(estimator_pkg.__file__).parent.glob("*.py")):
        text = path.read_text()
        assert len(text.splitlines()) <= 400, path.name
        assert not _self_attr_probes(ast.parse(text)), path.name


def test_base_trajectory_is_held_outside_the_physics_samples(case):
    """Past the first / last physics sample the base spline's edge controls are unconstrained: the reported
    base holds the pose at the edge sample instead of extrapolating them (on 30 s windows they ran off by metres)."""
    prob = case["prob"]
    res = prob.solve(prob.values_from(case["scale"], case["R_w_vo"], case["base_T"]))
    t = res.base.t
    t0, t1 = prob.t_samples[0], prob.t_samples[-1]
    assert np.any(t > t1) and np.any(t < t0)
    i0, i1 = int(np.searchsorted(t, t0)), int(np.searchsorted(t, t1))
    assert t[i0] == t0 and t[i1] == t1
    np.testing.assert_allclose(res.base.T[t < t0], np.broadcast_to(res.base.T[i0], res.base.T[t < t0].shape), atol=1e-12)
    np.testing.assert_allclose(res.base.T[t > t1], np.broadcast_to(res.base.T[i1], res.base.T[t > t1].shape), atol=1e-12)


def test_values_from_base_reproduces_the_base_on_a_part_of_the_recording(case):
    """``values_from_base``: a problem on the second half of the VO, its knot grid offset from the whole's,
    started from the whole's base spline carries that base (measured: within 9e-6 m, a least-squares fit on
    another grid) and the whole's physics residuals at the same times. Reading the base at the control times
    instead, as check 5 once did, is 25 mm off here with residuals 40-160x the whole's (docs/BENCH.md)."""
    prob = case["prob"]
    values = prob.values_from(case["scale"], case["R_w_vo"], case["base_T"])
    base = prob.base_spline(values)
    vo = case["vo"]
    sel = vo.t >= 0.5 * (vo.t[0] + vo.t[-1]) + 0.013  # a start off the whole's knot grid
    half = SpringProblem(vo.subset(np.nonzero(sel)[0]), case["model"], prob.config, camera_fit=prob.camera_fit)
    assert abs(((half.knots.t0 - prob.knots.t0) / prob.knots.dt) % 1.0 - 0.5) < 0.49  # the grids are offset
    start = half.values_from_base(case["scale"], case["R_w_vo"], base)
    t = half.t_samples
    T_half, T_whole = half.base_spline(start).pose(t), base.pose(t)
    assert np.max(np.abs(T_half[:, :3, 3] - T_whole[:, :3, 3])) < 1e-4  # m
    dR = np.einsum("nji,njk->nik", T_half[:, :3, :3], T_whole[:, :3, :3]) - np.eye(3)
    assert np.max(np.abs(dR)) < 1e-4
    r_half = half.physics_residuals(start)
    r_whole = prob.physics_residuals(values)[np.isin(prob.t_samples, t)]
    assert r_half.shape == r_whole.shape
    rms_half, rms_whole = np.sqrt((r_half ** 2).mean(0)), np.sqrt((r_whole ** 2).mean(0))
    assert np.all(rms_half < 1.1 * rms_whole + 1e-3), (rms_half, rms_whole)
