"""Post-solve re-solves side by side (estimator/post_solve.py): the same answer as one after the other."""

from __future__ import annotations

import threading
import time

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
from search_settings import QUICK_SEARCH

FAST = dict(QUICK_SEARCH, max_iterations=15)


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


def _without_times(knot_info: dict) -> dict:
    """A knot-systematic record without its re-solves' wall times (which differ from run to run)."""
    out = dict(knot_info)
    out["resolves"] = [{k: v for k, v in r.items() if k != "seconds"} for r in knot_info["resolves"]]
    return out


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
    assert _without_times(a.info["knot_systematic"]) == _without_times(b.info["knot_systematic"])
    n_cold = sum(r["cold"] for r in a.info["knot_systematic"]["resolves"])
    assert n_cold == (1 if noise > 0 else 0)
    ca, cb = a.info["consistency"], b.info["consistency"]
    assert ca["gravity_mode"] == cb["gravity_mode"] and ca["reasons"] == cb["reasons"]
    assert (ca["spacing_mode"] is None) == (noise > 0)  # check 4: clean VO only
    if noise == 0:
        sa, sb = ({k: v for k, v in c["spacing_mode"].items() if k != "coarser_consistency"} for c in (ca, cb))
        for sm in (sa, sb):
            fine = sm["finer_solution"] = dict(sm["finer_solution"])
            fine["knot_systematic"] = _without_times(fine["knot_systematic"])
        assert sa == sb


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


def test_a_failed_main_solve_cancels_the_running_cold_solve(rig, monkeypatch):
    """When the main solve fails (here: its initialisation raises), the from-scratch solve already running beside
    it is told to stop and ends with ``Cancelled`` at its next progress report, instead of running to the end
    before the error reaches the caller."""
    import springgraph.estimator.solver as solver  # lazy import: only this test wraps the solver's steps
    import springgraph.estimator.uncertainty as uncertainty  # lazy import: as above
    from springgraph.errors import EstimationError  # lazy import: the error this test provokes
    from springgraph.progress import Cancelled  # lazy import: what the cold solve must end with

    started, ended = threading.Event(), []
    real_cold = uncertainty._solve_cold

    def cold(*args, **kwargs):
        started.set()
        try:
            return real_cold(*args, **kwargs)
        except BaseException as e:
            ended.append(type(e))
            raise

    real_init = solver.initial_start

    def failing_init(problem):
        if threading.current_thread() is not threading.main_thread():
            return real_init(problem)  # the cold solve's own initialisation
        assert started.wait(30)  # the cold solve is running
        raise EstimationError("initialisation found no start (provoked)")

    monkeypatch.setattr(uncertainty, "_solve_cold", cold)
    monkeypatch.setattr(solver, "initial_start", failing_init)
    problem = SpringProblem(_vo(rig, 30.0), ExactSpringModel(rig), SolveConfig(post_solve_workers=2, **FAST))
    with pytest.raises(EstimationError, match="provoked"):
        problem.solve()
    assert ended == [Cancelled]


def test_initialisation_search_stops_when_cancelled(rig):
    """The gravity and scale search asks its ``check`` before each batch of candidates: a cancelled one stops
    there (a cancelled re-solve does not finish its search first)."""
    import springgraph.estimator.initialisation as init  # lazy import: only this test calls the search directly
    from springgraph.progress import Cancelled  # lazy import: what the check raises

    problem = SpringProblem(_vo(rig, 30.0), ExactSpringModel(rig), SolveConfig(**FAST))
    calls = []

    def check():
        calls.append(1)
        if len(calls) == 2:
            raise Cancelled("cancelled")

    with pytest.raises(Cancelled):
        init.initial_candidates(problem.model, problem.camera_spline, problem.t_samples, problem.knots,
                                problem.config, check=check)
    assert len(calls) == 2
    starts, _ = init.initial_candidates(problem.model, problem.camera_spline, problem.t_samples, problem.knots,
                                        problem.config, check=lambda: None)
    assert starts


def test_pool_cancels_running_calls_when_its_block_fails():
    """A call on the pool that reports progress stops with ``Cancelled`` once the pool's block is left with an
    error; a block left normally cancels nothing."""
    from springgraph.progress import Cancelled  # lazy import: only these tests use it

    def reporter(progress, seen):
        t_end = time.perf_counter() + 30.0  # bounded: the test fails rather than hangs
        try:
            with progress.stage("work") as st:
                while time.perf_counter() < t_end:
                    st.update(1)
                    time.sleep(0.005)
        except Cancelled:
            seen.append("cancelled")
            raise
        seen.append("ran out")

    seen: list[str] = []
    with pytest.raises(RuntimeError, match="main solve failed"):
        with PostSolvePool(2) as pool:
            pool.submit(reporter, pool.progress_for(None), seen)
            time.sleep(0.05)
            raise RuntimeError("main solve failed")
    assert seen == ["cancelled"]
    with PostSolvePool(2) as pool:
        job = pool.submit(lambda p: p.stage("quick").update(1) or "done", pool.progress_for(None))
    assert job.result() == "done"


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
