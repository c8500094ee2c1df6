"""The factor graph for one VO trajectory and one spring model: what it holds and its values.

:class:`SpringProblem` fits stage one (the camera spline, :mod:`~springgraph.estimator.camera_fit`),
lays out the base knots and physics samples, and builds its graph with
:func:`~springgraph.estimator.graph.build_graph` from an explicit
:class:`~springgraph.estimator.graph.GraphSpec` (factor batches, noise, yaw reference, user
factors): every change of the graph is a new spec (:meth:`SpringProblem.set_spec`). Solving is
:mod:`~springgraph.estimator.solver`'s. Keys: :mod:`springgraph.factors` (``B(k)`` base controls,
``S(0)`` log-scale, ``G(0)`` ``R_w_vo``, ``C(j)`` camera controls).
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any, Callable

import gtsam
import numpy as np
from torch import nn

from springgraph.errors import EstimationError
from springgraph.estimator import solver
from springgraph.estimator.camera_fit import CameraFit, fit_stage_one, spline_from_values, spline_values
from springgraph.estimator.consistency import ModeStart
from springgraph.estimator.config import Formulation, SolveConfig, SolveResult
from springgraph.estimator.graph import GraphSpec, build_graph
from springgraph.estimator.knots import KnotGrid, choose_base_knot_spacing
from springgraph.estimator.segments import SegmentSelection, select_vo_segment
from springgraph.factors import B, C, G, S
from springgraph.factors.batch import TorchFactorBatch
from springgraph.factors.physics import (
    compose_controls_np,
    deflection_whitening,
    physics_batch_joint,
    physics_batch_two_stage,
    relative_controls_np,
)
from springgraph.factors.priors import control_jerk_batch, jerk_prior_batch
from springgraph.factors.vo import vo_batch
from springgraph.lie import inv_T
from springgraph.lm import LMParams, LMReport, levenberg_marquardt
from springgraph.progress import Progress, as_progress
from springgraph.spline import SplitPoseSpline
from springgraph.spline_fit import fit_pose_spline
from springgraph.trajectory import Trajectory

__all__ = ["SpringProblem"]


class SpringProblem:
    """The factor graph for one VO trajectory and one spring model.

    Build, optionally extend, solve::

        problem = SpringProblem(vo, model, SolveConfig())
        problem.add_factor(gtsam.PriorFactorVector(S(0), np.array([np.log(0.5)]), noise))
        result = problem.solve()

    Attributes: ``vo`` (the VO segment solved: the longest between gaps, ``vo_segments``, see
    :mod:`~springgraph.estimator.segments`), ``graph`` (all factors, built from ``spec``), ``config``, ``camera_spline``
    (stage one, VO frame), ``knots`` (base knot grid; also ``base_t0``/``base_dt``/``base_K``),
    ``t_samples`` (physics sample times [s]), ``physics`` (the physics
    :class:`~springgraph.factors.batch.TorchFactorBatch`), ``solution`` (the values :meth:`solve` reached, before
    its post-solve re-solves; None before), ``timings`` [s] and ``info``.
    """

    def __init__(self, vo: Trajectory, model: nn.Module, config: SolveConfig | None = None,
                 progress: Progress | Callable[[str], None] | None = None, camera_fit: CameraFit | None = None) -> None:
        """``camera_fit``: a stage-one fit of the same VO under the same camera settings, reused as is.
        ``progress``: where the stages report (:mod:`springgraph.progress`; default silent)."""
        self.config = cfg = config or SolveConfig()
        # VO gaps first, before anything sized by the time span (estimator/segments.py): the longest segment
        self.vo_segments: SegmentSelection = select_vo_segment(vo, cfg.max_vo_gap, cfg.min_vo_segment)
        self.vo = vo = self.vo_segments.vo
        self.model = model
        self.progress: Progress = as_progress(progress)
        self.timings: dict[str, float] = {}
        self.info: dict[str, Any] = {}
        if model.target_frame != "camera":
            raise EstimationError("the estimator needs a camera-frame spring model (target_frame 'camera')")
        if len(vo) < 10:
            raise EstimationError(f"need at least 10 VO poses, got {len(vo)}")
        duration = vo.t[-1] - vo.t[0]
        # camera knots at the VO frame interval: finer is under-determined between frames (docs/estimator.md)
        self.camera_dt = float(cfg.camera_knot_spacing or np.median(np.diff(vo.t)))
        if duration < 4 * max(self.camera_dt, 0.1):
            raise EstimationError(f"VO trajectory too short ({duration:.2f} s)")
        t_start = time.perf_counter()
        # 1. camera spline (stage one)
        if camera_fit is None:
            with self.progress.stage("estimator: camera fit"):
                camera_fit = fit_stage_one(vo, cfg, self.camera_dt)
        self.camera_fit = camera_fit
        self.camera_spline: SplitPoseSpline = self.camera_fit.spline
        self.vo_sigmas: tuple[float, float] = self.camera_fit.vo_sigmas
        self.camera_smoothing: float = self.camera_fit.smoothing
        self.info.update(self.camera_fit.info)
        self.timings["camera_fit"] = time.perf_counter() - t_start
        # 2. knots and samples
        if cfg.base_knot_spacing is None:
            noisy = self.camera_smoothing > 0
            factor = cfg.base_knot_factor_noisy if noisy else cfg.base_knot_factor
            base_dt, f_min = choose_base_knot_spacing(model, factor)
            self.info["spring_f_min_hz"] = f_min
            self.info["knot_spacing_source"] = (f"{factor:g} / f_min ("
                                                f"{'noisy VO: camera spline smoothed' if noisy else 'clean VO'})")
        else:
            base_dt = float(cfg.base_knot_spacing)
            self.info["knot_spacing_source"] = "config"
        trim = cfg.edge_trim
        if cfg.physics_sample_rate:  # collocation grid, independent of the VO stamps
            n = int(np.floor((vo.t[-1] - vo.t[0] - 2 * trim) * cfg.physics_sample_rate + 1e-9)) + 1
            self.t_samples: np.ndarray = vo.t[0] + trim + np.arange(n) / cfg.physics_sample_rate
        else:
            sel = (vo.t >= vo.t[0] + trim) & (vo.t <= vo.t[-1] - trim)
            self.t_samples = vo.t[sel]
        self.knots = KnotGrid.covering(self.t_samples, base_dt, cfg.order)
        self.base_keys = np.array([B(j) for j in range(self.knots.count)])
        self.cam_keys = np.array([C(j) for j in range(self.camera_spline.num_knots)])
        # anchors: camera-spline pose at each base control's centre time (VO frame; factors.physics)
        self.anchors = self.camera_spline.pose(np.clip(self.knots.control_times(), *self.camera_spline.valid_range()))
        # 3. graph; the noise factor scales the deflection noise model (solver's variance re-estimation)
        self.noise_factor = 1.0
        self.user_values = gtsam.Values()
        self.solution: gtsam.Values | None = None  # set by solve(): the solved values of the main LM stage
        self.alternative_mode: ModeStart | None = None  # set by the consistency check: the other gravity mode's solve
        # set by consistency check 4: the coarser base's problem and its solve
        self.spacing_alternative: tuple["SpringProblem", SolveResult] | None = None
        physics, vo_b, jerk = self._batches(None)
        cam_jerk, cam_jerk_sigmas = self._camera_smoothness()
        self.spec = GraphSpec(config=cfg, physics=physics, vo=vo_b, jerk=jerk,
                              physics_sigmas=(cfg.physics_sigma_lin, cfg.physics_sigma_ang), whitening=None,
                              vo_sigmas=self.vo_sigmas, base_dt=self.knots.dt, yaw_R0=np.eye(3),
                              jerk_psds=tuple(None if isinstance(q, str) else q
                                              for q in (cfg.jerk_psd_trans, cfg.jerk_psd_rot)),
                              camera_jerk=cam_jerk, camera_jerk_sigmas=cam_jerk_sigmas)
        self.graph = build_graph(self.spec)

    # ------------------------------------------------------------------ layout
    @property
    def base_t0(self) -> float:
        """s, first base knot."""
        return self.knots.t0

    @property
    def base_dt(self) -> float:
        """s, base knot spacing."""
        return self.knots.dt

    @property
    def base_K(self) -> int:
        """Number of base controls."""
        return self.knots.count

    @property
    def physics(self) -> TorchFactorBatch:
        """The physics factor batch of the current graph."""
        return self.spec.physics

    @property
    def user_factors(self) -> tuple[gtsam.NonlinearFactor, ...]:
        """The factors added with :meth:`add_factor`, in order."""
        return self.spec.extra_factors

    # ------------------------------------------------------------------ graph
    def _batches(self, whitening: np.ndarray | None) -> tuple[TorchFactorBatch, TorchFactorBatch | None,
                                                              TorchFactorBatch | None]:
        """Physics, VO (joint only) and jerk-prior (if configured) batches; ``whitening`` (two-stage) per sample."""
        cfg = self.config
        k = cfg.order
        group = "run"  # one factor per run of samples with the same keys; the Huber per sample or per run: graph.py
        kn = self.knots
        vo_b = None
        if cfg.formulation is Formulation.JOINT:
            cs = self.camera_spline
            physics = physics_batch_joint(self.model, self.t_samples, kn.t0, kn.dt, self.base_keys, self.anchors,
                                          cs.t0, cs.dt, self.cam_keys, S(0), G(0), k, group, camera_order=cs.order)
            vo_b = vo_batch(self.vo, cs.t0, cs.dt, self.cam_keys, cs.order)
        else:
            physics = self.physics_two_stage(whitening)
        jerk = None
        if cfg.jerk_psd_trans or cfg.jerk_psd_rot:
            jerk = jerk_prior_batch(self.base_keys, self.anchors, S(0), G(0))
        return physics, vo_b, jerk

    def physics_two_stage(self, whitening: np.ndarray | None,
                          scale_knots: tuple[np.ndarray, float, float] | None = None) -> TorchFactorBatch:
        """The two-stage physics batch at the problem's samples (``whitening`` per sample, or None);
        ``scale_knots = (keys, t0, dt)``: with a piecewise-linear log-scale (E18, ``scale_model: drift``)."""
        cfg, kn = self.config, self.knots
        return physics_batch_two_stage(self.model, self.t_samples, kn.t0, kn.dt, self.base_keys, self.anchors,
                                       self.camera_spline.evaluate(self.t_samples), S(0), G(0), cfg.order,
                                       "run", whiten=whitening, scale_knots=scale_knots)

    def _camera_smoothness(self) -> tuple[TorchFactorBatch | None, tuple[float, float]]:
        """Collocation (joint, camera knots finer than the VO frames): a weak third-difference prior on
        the camera controls, sigma ``camera_prior_factor`` x the stage-one spline's RMS third
        differences per channel (rad, VO units); it settles only what neither VO nor physics determine."""
        cfg = self.config
        cs = self.camera_spline
        if cfg.formulation is not Formulation.JOINT or cs.dt > 0.75 * float(np.median(np.diff(self.vo.t))):
            return None, (1.0, 1.0)
        batch = control_jerk_batch(self.cam_keys)
        r, _ = batch.evaluate(spline_values(cs, C), jacobians=False)  # third differences of the stage-one controls
        rms = [max(float(np.sqrt(np.mean(r[:, c] ** 2))), 1e-12) for c in (slice(0, 3), slice(3, 6))]
        return batch, (cfg.camera_prior_factor * rms[0], cfg.camera_prior_factor * rms[1])

    def set_spec(self, spec: GraphSpec) -> None:
        """Make ``spec`` the problem's graph (the one place ``graph`` changes)."""
        self.spec = spec
        self.graph = build_graph(spec)

    def set_yaw_reference(self, R_w_vo: np.ndarray) -> None:
        """Hold the yaw of ``R_w_vo`` (3, 3) with the gauge prior from now on."""
        self.set_spec(replace(self.spec, yaw_R0=np.asarray(R_w_vo, float)))

    def set_physics_sigmas(self, sigmas: tuple[float, float]) -> None:
        """Physics noise ``(m/s^2, rad/s^2)`` of the diagonal noise model (and the deflection model's floor)."""
        self.set_spec(replace(self.spec, physics_sigmas=(float(sigmas[0]), float(sigmas[1]))))

    @property
    def physics_sigmas(self) -> tuple[float, float]:
        """(m/s^2, rad/s^2) of the current graph."""
        return self.spec.physics_sigmas

    @property
    def jerk_psd_auto(self) -> tuple[bool, bool]:
        """Whether the jerk PSD (translation, rotation) is estimated per solve (config ``"auto"``)."""
        return tuple(isinstance(q, str) for q in (self.config.jerk_psd_trans, self.config.jerk_psd_rot))

    def estimate_jerk_psds(self, values: gtsam.Values) -> tuple[float | None, float | None]:
        """Jerk PSDs (m^2/s^5, rad^2/s^5) of the base at ``values`` for the ``"auto"`` channels (E7b).

        ``q = mean(r^2) / (11/20 h^5)`` over the third differences ``r`` of the world controls (per
        axis), floored at ``jerk_psd_floor``: the variance-component estimate of the prior's
        strength at the current base, as the physics sigmas are re-estimated from their residuals.
        Channels not on ``"auto"`` keep their value.
        """
        r, _ = self.spec.jerk.evaluate(values, jacobians=False)
        h5 = 11.0 / 20.0 * self.knots.dt ** 5
        est = (float(np.mean(r[:, 3:] ** 2)) / h5, float(np.mean(r[:, :3] ** 2)) / h5)
        floor = self.config.jerk_psd_floor
        return tuple(max(e, f) if auto else q for e, f, auto, q in
                     zip(est, floor, self.jerk_psd_auto, self.spec.jerk_psds))

    def set_jerk_psds(self, psds: tuple[float | None, float | None]) -> None:
        """Jerk prior PSDs (m^2/s^5, rad^2/s^5) of the graph from now on."""
        self.set_spec(replace(self.spec, jerk_psds=tuple(None if q is None else float(q) for q in psds)))

    def add_factor(self, factor: gtsam.NonlinearFactor, new_values: gtsam.Values | None = None) -> None:
        """Add a user factor (any gtsam factor over ``B(k)``, ``S(0)``, ``G(0)``, ``C(j)`` or new keys).

        ``new_values``: initial values of any new variables the factor introduces.
        The factor takes part in the initialisation's LM starts and in the solve.
        """
        self.set_spec(replace(self.spec, extra_factors=self.spec.extra_factors + (factor,)))
        if new_values is not None:
            self.user_values.insert(new_values)

    def update_whitening(self, values: gtsam.Values, factor: float = 1.0) -> None:
        """Per-sample deflection-space noise (``physics_noise: deflection``) at ``values``; rebuilds the graph.

        ``factor`` scales all the standard deviations (variance-component re-estimation), cumulatively.
        """
        cfg = self.config
        self.noise_factor *= factor
        c = self.noise_factor
        D, R_w_c = self.deflections(values)
        sl, sa = self.spec.physics_sigmas
        W, _ = deflection_whitening(self.model, D, R_w_c, (c * cfg.deflection_sigma_rot, c * cfg.deflection_sigma_trans),
                                    (c * sl, c * sa))
        physics, vo_b, jerk = self._batches(W)
        self.set_spec(replace(self.spec, physics=physics, vo=vo_b, jerk=jerk, whitening=W))

    def variant(self, config: SolveConfig, reuse_camera_fit: bool = True,
                progress: Progress | None = None) -> "SpringProblem":
        """This problem under ``config``: same VO, spring model, user factors and values, and the same stage-one
        camera fit unless ``reuse_camera_fit`` is false (``config`` changes the camera spline: a new fit).
        ``progress``: where the variant reports (default: this problem's)."""
        # the VO is already one segment: the variant keeps it whole (same gap threshold)
        alt = SpringProblem(self.vo, self.model, replace(config, max_vo_gap=self.vo_segments.max_gap),
                            progress=self.progress if progress is None else progress,
                            camera_fit=self.camera_fit if reuse_camera_fit else None)
        if self.user_factors:
            alt.set_spec(replace(alt.spec, extra_factors=self.user_factors))
        if self.user_values.size() > 0:
            alt.user_values.insert(self.user_values)
        return alt

    # ------------------------------------------------------------------ values
    def values_from(self, scale: float, R_w_vo: np.ndarray, base_T: np.ndarray) -> gtsam.Values:
        """Values for a start: ``scale`` [m/VO], ``R_w_vo`` (3, 3), world base controls ``T_w_bk`` (K_b, 4, 4)."""
        v = gtsam.Values()
        rel = relative_controls_np(base_T, self.anchors, scale, R_w_vo)
        for j in range(self.knots.count):
            v.insert(B(j), gtsam.Pose3(rel[j]))
        v.insert(S(0), np.array([np.log(scale)]))
        v.insert(G(0), gtsam.Rot3(R_w_vo))
        if self.spec.vo is not None:
            v.insert(spline_values(self.camera_spline, C))
        if self.user_values.size() > 0:
            v.insert(self.user_values)
        return v

    def values_from_base(self, scale: float, R_w_vo: np.ndarray, base: SplitPoseSpline) -> gtsam.Values:
        """:meth:`values_from` with this problem's base controls fitted by least squares to a world base spline
        ``base`` (another problem's answer: other knots or another time range), sampled 4x per knot interval
        over this problem's samples (clipped to ``base``'s valid range): a warm start. Where the two knot grids
        coincide the fit reproduces ``base``. (A spline's poses at the control times are not its controls: read
        so, the second half of a 30 s recording, whose grid is offset from the whole's, started check 5 at
        1e9 rad/s^2 physics residuals and stopped stuck at 380x the first half's cost.)"""
        kn = self.knots
        t = np.linspace(kn.t0, float(self.t_samples[-1]), 4 * kn.count + 1)  # the grid KnotGrid.covering gives
        fit = fit_pose_spline(Trajectory(t, base.pose(np.clip(t, *base.valid_range()))), kn.dt, kn.order, max_nfev=5)
        return self.values_from(scale, R_w_vo, fit.T_ctrl)

    def base_spline(self, values: gtsam.Values) -> SplitPoseSpline:
        """Base spline ``T_w_b(t)`` from the ``B(k)``, ``S(0)``, ``G(0)`` in ``values`` (world controls ``A_k B_k``)."""
        kn = self.knots
        rel = np.stack([values.atPose3(B(j)).matrix() for j in range(kn.count)])
        T = compose_controls_np(rel, self.anchors, float(np.exp(values.atVector(S(0))[0])), values.atRot3(G(0)).matrix())
        return SplitPoseSpline(kn.t0, kn.dt, T[:, :3, :3], T[:, :3, 3], kn.order)

    def camera_spline_vo(self, values: gtsam.Values) -> SplitPoseSpline:
        """Camera spline ``T_vo_c(t)`` (fixed in two-stage, from ``C(j)`` in joint)."""
        if self.spec.vo is None:
            return self.camera_spline
        cs = self.camera_spline
        return spline_from_values(values, C, cs.num_knots, cs.t0, cs.dt, cs.order)

    def physics_residuals(self, values: gtsam.Values) -> np.ndarray:
        """Unwhitened physics residuals (N, 6) [m/s^2, rad/s^2] at ``values``."""
        r, _ = self.spec.physics.evaluate(values, jacobians=False)
        W = self.spec.whitening
        if W is not None:
            return np.linalg.solve(W, r[..., None])[..., 0]
        return r.copy()

    def deflections(self, values: gtsam.Values) -> tuple[np.ndarray, np.ndarray]:
        """Deflections ``D_i = T_w_b^-1 T_w_c`` (N, 4, 4) and ``R_w_c`` (N, 3, 3) at the physics samples."""
        scale = float(np.exp(values.atVector(S(0))[0]))
        R_w_vo = values.atRot3(G(0)).matrix()
        T_b = self.base_spline(values).pose(self.t_samples)
        T_c = self.camera_spline_vo(values).pose(self.t_samples)
        T_w_c = T_c.copy()
        T_w_c[:, :3, :3] = R_w_vo @ T_c[:, :3, :3]
        T_w_c[:, :3, 3] = scale * T_c[:, :3, 3] @ R_w_vo.T
        return inv_T(T_b) @ T_w_c, T_w_c[:, :3, :3]

    # ------------------------------------------------------------------ solve
    def lm(self, values: gtsam.Values, max_iterations: int, graph: gtsam.NonlinearFactorGraph | None = None,
           label: str = "estimator: LM") -> tuple[gtsam.Values, LMReport]:
        """Levenberg-Marquardt on ``graph`` (default: the problem's) from ``values``, the configured backend;
        one progress stage ``label`` counting the iterations, with the cost."""
        p = LMParams(max_iterations=max_iterations, backend=self.config.backend.value, diagonal_damping=True)
        with self.progress.stage(label, total=max_iterations, unit="it") as bar:
            values, rep = levenberg_marquardt(self.graph if graph is None else graph, values, p,
                                              callback=lambda it, err: bar.update(1, f"cost {err:.6g}"))
            bar.note(f"cost {rep.final_error:.6g}")
        return values, rep

    def initial_start(self) -> tuple[gtsam.Values, np.ndarray]:
        """Multi-start initialisation: the lowest-cost start after a few LM steps, and its yaw reference."""
        return solver.initial_start(self)

    def solve(self, initial: gtsam.Values | None = None, yaw_reference: np.ndarray | None = None,
              marginals: bool = True) -> SolveResult:
        """Initialise (unless ``initial`` is given), run LM, re-estimate noise, re-solve, marginals.

        ``yaw_reference``: the ``R_w_vo`` (3, 3) whose yaw the gauge prior holds; default: ``initial``'s
        ``G(0)``, or the initialisation's chosen start. ``marginals`` False: no marginal sigmas (NaN, no
        observability warnings), for an internal re-solve that reads only the estimates, cost and residuals.
        """
        return solver.solve_problem(self, initial, yaw_reference, marginals)

