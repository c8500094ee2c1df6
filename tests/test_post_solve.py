"""Post-solve re-solves side by side (estimator/post_solve.py): the same answer as one after the other."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch

from springgraph.bench_sim import make_vo
from springgraph.errors import ConfigError
from springgraph.estimator import SolveConfig, SpringProblem
from springgraph.estimator.post_solve import PostSolvePool
from springgraph.models.exact import ExactSpringModel
from springgraph.rig import load_rig
from springgraph.simulator import simulate
from springgraph.factors.batch import _Pass, values_pass

FAST = dict(gravity_candidates=8, scale_grid=7, n_starts=1, start_iterations=3, max_iterations=15)  # a quick search


@pytest.fixture(scope="module")
def rig():
    """The shipped rig; torch on one thread, as in the benches, so that the two solve threads share two cores."""
    torch.set_num_threads(1)
    return load_rig()


def _vo(rig, noise: float):
    """4 s of hand-held pattern C at 30 Hz, VO noise ``noise`` % of (0.05 rad, 5 mm) per axis, seed 2."""
    sim = simulate(rig, "C", seconds=4.0, seed=2, handheld=1.0)
    cam = sim.camera.subset(np.arange(0, len(sim.camera), 12))
    vo, _ = make_vo(cam, (0.05, 0.005), noise, 0.0, np.random.default_rng(2))
    return vo


@pytest.mark.parametrize("noise", [0.0, 30.0], ids=["clean VO (check 4 runs)", "noisy VO (cold knot re-solve)"])
def test_two_workers_give_the_serial_answer(rig, noise):
    """Every re-solve (knot term: warm coarser, warm finer, and on noisy VO the cold coarser; consistency: the
    opposite gravity, and on clean VO the coarser base from scratch) lands where the serial run's does, bit for bit:
    the sigmas, warnings, verdict and every recorded number agree."""
    vo = _vo(rig, noise)
    out = {}
    for workers in (1, 2):
        problem = SpringProblem(vo, ExactSpringModel(rig), SolveConfig(post_solve_workers=workers, **FAST))
        out[workers] = problem.solve()
    a, b = out[1], out[2]
    assert (a.scale, a.scale_sigma, a.gravity_sigma_deg, a.reliable) == (b.scale, b.scale_sigma, b.gravity_sigma_deg,
                                                                         b.reliable)
    assert np.array_equal(a.gravity_vo, b.gravity_vo)
    assert a.warnings == b.warnings
    assert a.info["knot_systematic"] == b.info["knot_systematic"]
    n_cold = sum(r["cold"] for r in a.info["knot_systematic"]["resolves"])
    assert n_cold == (1 if noise > 0 else 0)
    ca, cb = a.info["consistency"], b.info["consistency"]
    assert ca["gravity_mode"] == cb["gravity_mode"] and ca["reasons"] == cb["reasons"]
    assert (ca["spacing_mode"] is None) == (noise > 0)  # check 4: clean VO only
    if noise == 0:
        assert {k: v for k, v in ca["spacing_mode"].items() if k != "coarser_consistency"} == \
               {k: v for k, v in cb["spacing_mode"].items() if k != "coarser_consistency"}


def test_cold_knot_solve_starts_before_the_main_solve(rig, monkeypatch):
    """On noisy VO the knot term's from-scratch solve is submitted before the main solve's initialisation (it
    needs no solution) and is solved once: the knot term reads that solve instead of starting another. On clean
    VO it does not apply."""
    import springgraph.estimator.solver as solver  # lazy import: only this test wraps the solver's steps
    import springgraph.estimator.uncertainty as uncertainty  # lazy import: as above

    events: list[str] = []  # the main thread's steps
    cold_solves: list[str] = []  # the from-scratch solves, on whichever thread
    real_start, real_init, real_cold = solver.start_cold_knot_resolve, solver.initial_start, uncertainty._solve_cold

    def on_main(event: str) -> None:
        if threading.current_thread() is threading.main_thread():
            events.append(event)

    def start(problem, pool):
        job = real_start(problem, pool)
        on_main("cold submitted" if job is not None else "no cold")
        return job

    def init(problem):
        on_main("initialisation")
        return real_init(problem)

    def cold(*args, **kwargs):
        cold_solves.append(threading.current_thread().name)
        return real_cold(*args, **kwargs)

    monkeypatch.setattr(solver, "start_cold_knot_resolve", start)
    monkeypatch.setattr(solver, "initial_start", init)
    monkeypatch.setattr(uncertainty, "_solve_cold", cold)
    for noise in (30.0, 0.0):
        events.clear()
        cold_solves.clear()
        problem = SpringProblem(_vo(rig, noise), ExactSpringModel(rig),
                                SolveConfig(post_solve_workers=2, consistency_check=False, **FAST))
        result = problem.solve()
        n_cold = sum(r["cold"] for r in result.info["knot_systematic"]["resolves"])
        if noise > 0:
            assert events[:2] == ["cold submitted", "initialisation"]
            assert len(cold_solves) == 1 and cold_solves[0].startswith("post-solve") and n_cold == 1
        else:
            assert events[:2] == ["no cold", "initialisation"] and cold_solves == [] and n_cold == 0


def test_values_pass_is_per_thread():
    """A thread's ``values_pass`` is not seen by another thread, and no two passes share a serial number."""
    import gtsam  # lazy import: only this test builds a Values by hand

    seen: dict[str, object] = {}
    inside, release = threading.Event(), threading.Event()

    def worker():
        with values_pass(gtsam.Values()):
            seen["worker_serial"] = _Pass.serial
            inside.set()
            release.wait(5)

    t = threading.Thread(target=worker)
    t.start()
    assert inside.wait(5)
    seen["main_values"] = _Pass.values
    with values_pass(gtsam.Values()):
        seen["main_serial"] = _Pass.serial
    release.set()
    t.join()
    assert seen["main_values"] is None
    assert seen["main_serial"] != seen["worker_serial"]


def test_serial_pool_defers_and_reraises():
    """One worker: a call runs when its result is first read, once; its exception reaches every reader."""
    calls = []
    pool = PostSolvePool(1)
    job = pool.submit(lambda x: calls.append(x) or 2 * x, 21)
    assert calls == []
    assert job.result() == 42 and job.result() == 42 and calls == [21]

    def boom():
        raise RuntimeError("re-solve failed")

    bad = pool.submit(boom)
    for _ in range(2):
        with pytest.raises(RuntimeError, match="re-solve failed"):
            bad.result()


def test_threaded_pool_reraises_in_the_reader():
    with PostSolvePool(2) as pool:
        bad = pool.submit(lambda: 1 / 0)
        with pytest.raises(ZeroDivisionError):
            bad.result()


def test_worker_count_is_checked():
    with pytest.raises(ValueError, match="post_solve_workers"):
        PostSolvePool(0)
    with pytest.raises(ConfigError, match="post_solve_workers"):
        SolveConfig(post_solve_workers=0)
