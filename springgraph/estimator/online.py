"""Online mode: scale and gravity from VO poses as they arrive (docs/estimator.md, "Online mode").

:class:`Stream` buffers VO poses (:meth:`Stream.push`) and, once it holds ``startup`` seconds, solves
them as a batch :class:`~springgraph.estimator.problem.SpringProblem` (initialisation search, LM,
physics-noise re-estimation) and hands that graph and its solution to GTSAM's fixed-lag smoother
(:class:`~springgraph.estimator.online_graph.OnlineGraph`: ``IncrementalFixedLagSmoother`` by default).
After that, every ``update_every`` seconds of VO: a camera spline is fitted to the trailing ``camera_window`` seconds (stage one, with
the start's smoothing weight and VO sigmas), physics samples are made at the new VO stamps up to
``settle`` seconds before the newest (where that local fit no longer moves with the next frames),
the base controls they read are created (anchored on the local camera spline, started at the
previous control's relative pose), and the smoother optimises and marginalises what is older than
``lag``. Scale and gravity (``S(0)``, ``G(0)``) are never marginalised.

Re-seeds (``reseed``, default 2): the smoother's marginal factors keep the Hessian of old samples at the
estimate of their time, and under VO noise the cost is flat in gravity, so the marginalised data hold
gravity near the start's estimate. So whenever the VO since the first pose has grown ``reseed`` x since the
last batch solve (at 10, 20, 40 s ... after a 5 s start), all of it is solved again as a batch on a
background thread, beside the stream. The batch is installed when the VO reaches ``reseed_delay`` x its
span after its end (the 20 s batch at 30 s): the smoother is rebuilt from it and catches up with the VO
since, in one update. If the batch is not done by then the stream waits for it, so the estimates depend
on the VO alone, not on the machine's speed (``reseed_wait: false``: installed when done, no waiting,
for live streams). The re-seeds are the batch refinements that visual-inertial
initialisation runs at growing times (ORB-SLAM3's inertial-only optimisations at 5 and 15 s).

Sigmas: the statistical ones (``*_stat``) are the smoother graph's marginal covariance (marginal
factors of what was marginalised included), inflated by the residual autocorrelation time of the
samples in the window, as the batch's marginals (E10, E11). The reported ones add in quadrature what the
latest installed batch solve added to its own statistical sigmas (:func:`batch_systematic`: its systematic
terms, knot spacing E12 and camera smoothing E12e, and its gravity-mode widening E16), held fixed until
the next batch: relative for the scale, in degrees for gravity. A model error does not average out with
more data, so this part does not shrink between batches. The gravity profile (E13) is not run.

``converged`` (:meth:`Stream.estimate`): the scale's relative sigma is below the config's
``scale_rel_warn``, the gravity sigma below its ``gravity_warn_deg`` (the batch's thresholds of "weakly
observable", docs/estimator.md, "Observability warnings"), and the last ``converge_window`` estimates lie within
one sigma (their own, now) of the newest: ``|log(s_j / s)| <= sigma_log_s`` and ``angle(g_j, g) <=
gravity_sigma``. ``reliable``: the latest installed batch solve was reliable (its consistency checks) and
both sigmas are finite.
"""

from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace
from typing import Callable

import gtsam
import numpy as np
from torch import nn

from springgraph.errors import ConfigError, EstimationError, SpringgraphError, TrajectoryError, fmt_num
from springgraph.estimator.camera_fit import fit_camera_spline
from springgraph.estimator.config import Formulation, PhysicsNoise, SolveConfig, SolveResult
from springgraph.estimator.dense_gravity import HOLD_SIGMA_RAD
from springgraph.estimator.online_estimate import OnlineEstimate, batch_systematic
from springgraph.estimator.online_graph import OnlineGraph
from springgraph.estimator.problem import SpringProblem
from springgraph.factors import B, G, S
from springgraph.factors.priors import gravity_hold, scale_prior, yaw_prior
from springgraph.metrics import gravity_error_deg
from springgraph.progress import Progress, as_progress
from springgraph.trajectory import Trajectory

__all__ = ["OnlineEstimate", "Stream", "batch_systematic"]

FIT_TOL = 1e-6
"""Tolerance of the local camera fits' rotation solves (rad; the batch's stage one uses 1e-10): 10x faster."""


def _check_pose(t: float, T: np.ndarray) -> tuple[float, np.ndarray]:
    """A VO pose as (float, (4, 4) float64), or TrajectoryError: finite, SE(3) (orthonormal, det 1)."""
    try:
        t = float(t)
        T = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise TrajectoryError(f"VO pose: need a time in s and a 4x4 pose ({e})") from None
    if not np.isfinite(t):
        raise TrajectoryError(f"VO pose: time {fmt_num(t)} s is not finite")
    if T.shape != (4, 4):
        raise TrajectoryError(f"VO pose at {fmt_num(t)} s: need a 4x4 matrix, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise TrajectoryError(f"VO pose at {fmt_num(t)} s: contains NaN or inf")
    R = T[:3, :3]
    err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if err > 1e-6 or np.linalg.det(R) <= 0 or np.max(np.abs(T[3] - [0, 0, 0, 1])) > 1e-9:
        raise TrajectoryError(f"VO pose at {fmt_num(t)} s: not an SE(3) pose (rotation off orthonormal by "
                              f"{fmt_num(err)}, or a last row other than 0 0 0 1)")
    return t, T


class Stream:
    """Fixed-lag online estimation of scale and gravity (module docstring).

    ``model``: a camera-frame spring model (as :class:`SpringProblem` takes); ``config``: the solve
    options (two-stage formulation, diagonal physics noise, no jerk prior, VO-stamp samples). Times in s
    of VO time: ``lag`` (samples older than this before the newest are marginalised), ``update_every``,
    ``startup`` (VO solved as a batch first), ``settle`` (how far behind the newest pose samples are made),
    ``camera_window`` (the local camera fit's span at least). ``smoother``: ``"isam2"`` (GTSAM's
    ``IncrementalFixedLagSmoother``, Gauss-Newton, ``smoother_iterations`` steps per update) or
    ``"batch"`` (``BatchFixedLagSmoother``, at most ``smoother_iterations`` LM iterations per update).
    ``converge_window``: estimates in the ``converged`` rule. ``reseed``: the growth of the VO span that
    triggers a batch re-solve of all VO so far (above 1; None or 0: never), installed ``reseed_delay`` x its
    span of VO later (module docstring); with ``reseed_wait`` false a batch not done by then is installed
    once it is, without waiting (a live stream stays current, but its answers then depend on the machine's
    speed). ``progress``: where the start's batch solve reports
    (:mod:`springgraph.progress`; default silent; the re-seeds on their thread are silent).
    """

    def __init__(self, model: nn.Module, config: SolveConfig | None = None, lag: float = 3.0,
                 update_every: float = 2.0, startup: float = 5.0, settle: float = 0.5, camera_window: float = 2.0,
                 smoother_iterations: int = 4, converge_window: int = 3, smoother: str = "isam2",
                 reseed: float | None = 2.0, reseed_delay: float = 0.5, reseed_wait: bool = True,
                 progress: Progress | Callable[[str], None] | None = None) -> None:
        cfg = config or SolveConfig()
        if cfg.formulation is not Formulation.TWO_STAGE or cfg.physics_noise is not PhysicsNoise.DIAGONAL:
            raise ConfigError("the online mode needs formulation: two_stage and physics_noise: diagonal")
        if cfg.jerk_psd_trans or cfg.jerk_psd_rot or cfg.physics_sample_rate:
            raise ConfigError("the online mode takes no jerk prior and no physics_sample_rate (samples at the VO stamps)")
        for name, v in (("lag", lag), ("update_every", update_every), ("startup", startup), ("settle", settle),
                        ("camera_window", camera_window)):
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be a positive number of seconds, got {fmt_num(v)}")
        if lag < 2 * settle or camera_window < 2 * settle:
            raise ConfigError(f"lag ({fmt_num(lag)} s) and camera_window ({fmt_num(camera_window)} s) must be at "
                              f"least twice settle ({fmt_num(settle)} s)")
        self.model, self.config = model, cfg
        self.lag, self.update_every, self.startup, self.settle = float(lag), float(update_every), float(startup), float(settle)
        self.camera_window, self.smoother_iterations = float(camera_window), int(smoother_iterations)
        if smoother not in ("batch", "isam2"):
            raise ConfigError(f"smoother must be 'batch' or 'isam2', got {smoother!r}")
        self.smoother = smoother
        if reseed is not None and reseed != 0 and not (np.isfinite(reseed) and reseed > 1):
            raise ConfigError(f"reseed must be above 1 (the VO span's growth), or 0 / None for none, got {fmt_num(reseed)}")
        if not (np.isfinite(reseed_delay) and reseed_delay >= 0):
            raise ConfigError(f"reseed_delay must be a non-negative fraction of the batch's span, got {fmt_num(reseed_delay)}")
        self.reseed = float(reseed) if reseed else None
        self.reseed_delay = float(reseed_delay)
        self.reseed_wait = bool(reseed_wait)
        self.reseeds: list[dict] = []  # installed (or failed) batch re-solves: VO span, wall times, answer
        self._reseed_job: dict | None = None  # the batch re-solve in flight: future, VO end, install time
        self._executor: ThreadPoolExecutor | None = None
        self._next_reseed = float("inf")  # s of VO span at which the next batch re-solve starts
        self.converge = (float(cfg.scale_rel_warn), float(cfg.gravity_warn_deg), int(converge_window))
        self.progress: Progress = as_progress(progress)
        self._t: list[float] = []
        self._T: list[np.ndarray] = []
        self.graph: OnlineGraph | None = None
        self.startup_result: SolveResult | None = None
        self.batch_result: SolveResult | None = None  # the latest installed batch solve (the start's, or a re-seed's)
        self.history: list[OnlineEstimate] = []
        self._t_done = -np.inf  # s: newest physics sample made
        self._t_update = -np.inf  # s: VO stamp of the last update
        self._camera: dict = {}
        self.seconds_online = 0.0  # wall s spent in updates after the start
        self.seconds_startup = 0.0  # wall s of the start's batch solve
        self.seconds_waiting = 0.0  # wall s (within seconds_online) waiting for a re-seed batch at its install time
        self.t_started = float("nan")  # s: VO stamp at which the start ran
        self.systematic = (0.0, 0.0)  # the latest batch's systematic part (batch_systematic): (relative scale, deg)
        self.gravity_held = False  # the latest batch's gravity is a dense base's (E12f), held in the smoother

    # ------------------------------------------------------------------ input
    @property
    def n_frames(self) -> int:
        """VO poses pushed (and kept)."""
        return len(self._t)

    @property
    def started(self) -> bool:
        """Whether the start's batch solve has run (estimates exist)."""
        return self.graph is not None

    def push(self, t: float, T_vo_c: np.ndarray) -> None:
        """Add the VO pose ``T_vo_c`` (4, 4; VO frame, VO units) at ``t`` [s]; runs the start or an update when due.

        Raises TrajectoryError for a non-finite or non-SE(3) pose, a time not after the previous one, or
        a gap longer than ``max_vo_gap`` (default ``max(0.25 s, 5`` median frame intervals``)``: the
        online mode needs continuous VO; start a new stream after a gap)."""
        t, T = _check_pose(t, T_vo_c)
        if self._t:
            prev = self._t[-1]
            if t <= prev:
                raise TrajectoryError(f"VO pose at {fmt_num(t)} s: time not after the previous pose ({fmt_num(prev)} s)")
            if len(self._t) >= 5:
                gap = self.config.max_vo_gap or max(0.25, 5 * float(np.median(np.diff(self._t[-50:]))))
                if t - prev > gap:
                    raise TrajectoryError(f"VO gap of {fmt_num(round(t - prev, 6))} s before {fmt_num(t)} s (longer "
                                          f"than {fmt_num(round(gap, 6))} s): the online mode needs continuous VO")
        self._t.append(t)
        self._T.append(T)
        if not self.started:
            if t - self._t[0] >= self.startup:
                self._start()
            return
        if t - self._t_update >= self.update_every - 1e-9:
            self._timed_update(t - self.settle)
        job = self._reseed_job
        if job is not None and t >= job["t_install"] - 1e-9 and (self.reseed_wait or job["future"].done()):
            self._timed(self._install_reseed)
        if self._reseed_job is None and t - self._t[0] >= self._next_reseed - 1e-9:
            self._submit_reseed()

    def finish(self, refine: int = 10) -> OnlineEstimate:
        """Use the VO up to ``edge_trim`` before the newest pose (the end of the recording), run the smoother
        up to ``refine`` more times without new data (to convergence: GTSAM's ``BatchFixedLagSmoother``
        runs ``smoother_iterations`` LM iterations per update) and return the estimate."""
        if not self.started:
            self._start()
        else:
            if self._reseed_job is not None:  # the batch in flight: installed now (the stream waits for it)
                self._timed(self._install_reseed)
            self._timed_update(self._t[-1] - self.config.edge_trim)
            if refine > 0:
                self.graph.refine(refine)
                self.history.pop()
                self._record()
        self.close()
        return self.estimate()

    def close(self) -> None:
        """Stop the re-seed thread (a batch in flight is dropped); :meth:`finish` calls it."""
        if self._executor is not None:
            self._executor.shutdown(wait=False, cancel_futures=True)
            self._executor = None
        self._reseed_job = None

    def estimate(self) -> OnlineEstimate:
        """The newest estimate; EstimationError before the start (``startup`` seconds of VO)."""
        if not self.history:
            have = self._t[-1] - self._t[0] if self._t else 0.0
            raise EstimationError(f"no estimate yet: the stream starts after {fmt_num(self.startup)} s of VO, "
                                  f"it has {fmt_num(round(have, 3))} s")
        return self.history[-1]

    @property
    def realtime_factor(self) -> float:
        """VO seconds processed per wall second in the updates after the start (NaN before any)."""
        span = self._t_update - self.t_started if self.history else 0.0
        return span / self.seconds_online if self.seconds_online > 0 else float("nan")

    # ------------------------------------------------------------------ steps
    def _vo(self, t_from: float = -np.inf) -> Trajectory:
        t = np.asarray(self._t)
        i = int(np.searchsorted(t, t_from))
        return Trajectory(t[i:], np.stack(self._T[i:]), "vo")

    def _start(self) -> None:
        """The batch solve of the buffered VO, its graph and solution handed to the smoother."""
        t_wall = time.perf_counter()
        problem, result = self._batch(self._vo(), self.progress)
        self.startup_result = result
        self._install(problem, result)
        self._t_update = self.t_started = self._t[-1]
        self.seconds_startup = time.perf_counter() - t_wall
        if self.reseed is not None:
            self._next_reseed = (self._t[-1] - self._t[0]) * self.reseed
        self._record()

    def _batch(self, vo: Trajectory, progress: Progress | None) -> tuple[SpringProblem, SolveResult]:
        """The batch solve of ``vo`` (the config's, without gravity profile and information shares); where its
        consistency check 4 reports the coarser base's answer, that problem (its knots and solution)."""
        cfg = replace(self.config, gravity_profile=False, information_shares=False)
        problem = SpringProblem(vo, self.model, cfg, progress=progress)
        if problem.vo.t[-1] != vo.t[-1]:
            raise EstimationError("the VO of the start has a gap: the online mode needs continuous VO")
        result = problem.solve()
        spacing = result.info.get("consistency", {}).get("spacing_mode") or {}
        if spacing.get("reported") == "coarser base":  # consistency check 4 reported the coarser base's answer
            problem = problem.spacing_alternative[0]  # start the smoother from that problem and its solution
        return problem, result

    def _install(self, problem: SpringProblem, result: SolveResult) -> None:
        """A new smoother from the batch ``problem``'s graph and solution (``result`` its answer); no estimate
        recorded."""
        cfg = replace(self.config, gravity_profile=False, information_shares=False)
        values = problem.solution
        kn = problem.knots
        self.systematic = batch_systematic(result)  # held fixed until the next batch
        graph = OnlineGraph(self.model, cfg, result.physics_sigmas, kn.t0, kn.dt, kn.order, self.lag,
                            self.smoother_iterations, self.smoother)
        extra = gtsam.NonlinearFactorGraph()
        extra.add(yaw_prior(G(0), problem.spec.yaw_R0, cfg.yaw_sigma)[1])
        # E12f (dense_gravity): the batch took its gravity from a dense base and solved the rest with G(0) held
        # there; the smoother holds it the same way until the next batch, or its knot base pulls it back
        self.gravity_held = bool((result.info.get("dense_gravity") or {}).get("applied"))
        if self.gravity_held:
            extra.add(gravity_hold(G(0), result.R_w_vo, HOLD_SIGMA_RAD))
        if cfg.scale_prior is not None:
            extra.add(scale_prior(S(0), cfg.scale_prior, cfg.scale_prior_sigma_rel))
        theta = gtsam.Values()
        theta.insert(S(0), values.atVector(S(0)))
        theta.insert(G(0), values.atRot3(G(0)))
        rel = np.stack([values.atPose3(B(k)).matrix() for k in range(kn.count)])
        t_s = problem.t_samples
        # controls centred after the last sample are barely read by it and wander off in the batch solve; they
        # start the smoother at the last control centred within the samples (its weak control prior holds them)
        last = int(np.searchsorted(kn.control_times(), t_s[-1], side="right")) - 1
        rel[last + 1:] = rel[last]
        graph.update(t_s, problem.camera_spline.evaluate(t_s), float(t_s[-1]), (problem.anchors, rel), extra, theta)
        self._camera = dict(dt=problem.camera_dt, smoothness=problem.camera_fit.info["camera_fit"].get("smoothness"),
                            sigmas=problem.vo_sigmas)
        self.graph, self.batch_result = graph, result
        self._t_done = float(t_s[-1])

    def _timed(self, step: Callable[[], None]) -> None:
        """Run ``step``, its wall time counted in :attr:`seconds_online`."""
        t_wall = time.perf_counter()
        step()
        self.seconds_online += time.perf_counter() - t_wall

    def _submit_reseed(self) -> None:
        """Start the batch re-solve of all VO so far on the re-seed thread; its install time in VO [s]."""
        vo = self._vo()
        span = float(vo.t[-1] - vo.t[0])
        if self._executor is None:
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="springgraph-reseed")
        future = self._executor.submit(self._timed_batch, vo)
        self._reseed_job = dict(future=future, t_end=float(vo.t[-1]), span=span,
                                t_install=float(vo.t[-1]) + self.reseed_delay * span)
        self._next_reseed = span * self.reseed

    def _timed_batch(self, vo: Trajectory) -> tuple[SpringProblem, SolveResult, float]:
        t_wall = time.perf_counter()
        problem, result = self._batch(vo, None)
        return problem, result, time.perf_counter() - t_wall

    def _install_reseed(self) -> None:
        """Install the batch re-solve in flight (waiting for it if need be) and catch up with the VO since its
        end; a failed batch keeps the smoother and is recorded in :attr:`reseeds`."""
        job, self._reseed_job = self._reseed_job, None
        t_wait = time.perf_counter()
        record = dict(span=job["span"], t_end=job["t_end"], t_installed=float(self._t[-1]))
        try:
            problem, result, seconds = job["future"].result()
        except SpringgraphError as exc:  # e.g. no initial solution: the smoother goes on as it was
            self.reseeds.append(dict(record, installed=False, error=str(exc)))
            return
        waited = time.perf_counter() - t_wait
        self.seconds_waiting += waited
        record.update(installed=True, batch_seconds=seconds, waited_seconds=waited,
                      scale=float(result.scale), scale_sigma=float(result.scale_sigma),
                      gravity_vo=np.asarray(result.gravity_vo, float).tolist(),
                      gravity_sigma_deg=float(result.gravity_sigma_deg), reliable=bool(result.reliable))
        n_before = len(self.history)
        self._install(problem, result)
        self._update(self._t[-1] - self.settle)  # catch up: the VO since the batch's end, in one update
        if len(self.history) == n_before:  # nothing new to catch up with: the batch's own estimate
            self._record()
        self.reseeds.append(record)

    def _timed_update(self, t_settled: float) -> None:
        t_wall = time.perf_counter()
        self._update(t_settled)
        self.seconds_online += time.perf_counter() - t_wall
        self._t_update = self._t[-1]

    def _update(self, t_settled: float) -> None:
        """Physics samples at the VO stamps in ``(newest sample, t_settled]`` [s] from a local camera fit."""
        t_all = np.asarray(self._t)
        t_new = t_all[(t_all > self._t_done + 1e-9) & (t_all <= t_settled + 1e-9)]
        if len(t_new) == 0:
            return
        cfg, cam, graph = self.config, self._camera, self.graph
        vo = self._vo(min(t_new[0] - self.settle, self._t[-1] - self.camera_window))  # the fit's start edge well before
        spline, _ = fit_camera_spline(vo, cam["dt"], cfg.camera_order, cfg.huber_k, cam["sigmas"][0],
                                      cam["sigmas"][1], smoothness=cam["smoothness"], tol=FIT_TOL)
        need = graph.controls_needed(t_new)
        new = None
        if need > graph.n_controls:
            ks = np.arange(graph.n_controls, need)
            tc = np.clip([graph.control_time(int(k)) for k in ks], *spline.valid_range())
            prev = graph.control_value(graph.n_controls - 1)
            new = (spline.pose(tc), np.repeat(prev[None], len(ks), 0))
        graph.update(t_new, spline.evaluate(t_new), float(t_new[-1]), new)
        self._t_done = float(t_new[-1])
        self._record()

    def _record(self) -> None:
        sg = self.graph.scale_gravity(self.config.correlation_inflation)
        s, ss_stat, gs_stat = sg["scale"], sg["scale_sigma"], sg["gravity_sigma_deg"]
        ss, gs = float(np.hypot(ss_stat, self.systematic[0] * s)), float(np.hypot(gs_stat, self.systematic[1]))
        if self.gravity_held:  # the batch's gravity, so the batch's sigmas (its statistical one the dense base's)
            gs = float(self.batch_result.gravity_sigma_deg)
            gs_stat = float(self.batch_result.info["dense_gravity"]["dense"]["gravity_sigma_deg"])
        lsig = ss / s
        rel_max, g_max, n_win = self.converge
        conv = bool(np.isfinite(ss) and np.isfinite(gs) and ss / s < rel_max and gs < g_max)
        recent = self.history[-(n_win - 1):] if n_win > 1 else []
        if conv and len(recent) < n_win - 1:
            conv = False
        for e in recent:
            if abs(np.log(e.scale / s)) > lsig or gravity_error_deg(sg["gravity_vo"], e.gravity_vo) > gs:
                conv = False
        reliable = bool(self.batch_result.reliable and np.isfinite(ss) and np.isfinite(gs))
        self.history.append(OnlineEstimate(t=float(self._t[-1]), scale=s, scale_sigma=float(ss), R_w_vo=sg["R_w_vo"],
                                           gravity_vo=sg["gravity_vo"], gravity_sigma_deg=float(gs), converged=conv,
                                           reliable=reliable, n_frames=len(self._t), n_samples=self.graph.n_samples,
                                           scale_sigma_stat=float(ss_stat), gravity_sigma_stat_deg=float(gs_stat),
                                           sigma_inflation=float(sg["inflation"])))
