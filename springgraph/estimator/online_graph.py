"""The online mode's factor graph: GTSAM's ``BatchFixedLagSmoother`` over base controls, scale and gravity.

Variables as in the batch graph (docs/estimator.md, "Variables and keys"): ``B(k)`` base controls
relative to their anchors (E1), ``S(0)`` log-scale, ``G(0)`` ``R_w_vo``. The smoother keeps every
variable whose timestamp is within ``lag`` [s] of the newest one and marginalises the older ones
(their factors become one linear ``LinearContainerFactor`` on the variables they shared):

- ``B(k)``: timestamp ``t0 + (k + 1) dt``, the end of the last spline segment that reads it, from the
  update after the one that made it (in that one it carries the newest stamp: no variable is
  marginalised before the smoother has optimised it with its samples);
- ``S(0)``, ``G(0)``: the newest timestamp, refreshed on every update, so they are never
  marginalised: scale and gravity are long-lived and collect the information of every sample.

The newest timestamp is that of the newest control, ``(order - 1) dt`` after the newest sample, so the
smoother's own lag is ``lag + (order - 1) dt``: samples older than ``lag`` [s] before the newest one
are marginalised.

Physics factors (E2), one per sample, come one :class:`~springgraph.factors.batch.TorchFactorBatch` per
update. When the smoother marginalises a variable it drops every factor that reads it; the batch is
then told which of its samples are left (``TorchFactorBatch.set_active``), so its one torch call never
reads a variable that is gone. Anchors and camera-spline samples are fixed when a batch is made.
"""

from __future__ import annotations

import gtsam
import numpy as np
from torch import nn

from springgraph.estimator.config import SolveConfig
from springgraph.estimator.graph import physics_noise
from springgraph.estimator.uncertainty import autocorr_time
from springgraph.factors import B, G, S
from springgraph.factors.batch import TorchFactorBatch
from springgraph.factors.physics import physics_batch_two_stage
from springgraph.observability import scale_gravity_sigmas
from springgraph.spline import PoseSplineSample

__all__ = ["OnlineGraph", "control_prior", "CONTROL_SIGMAS"]

CONTROL_SIGMAS = (0.2, 0.1)
"""(rad, m): the weak prior between consecutive relative base controls (:func:`control_prior`)."""


def control_prior(k: int, sigmas: tuple[float, float] = CONTROL_SIGMAS) -> gtsam.NonlinearFactor:
    """Weak prior ``B(k-1)^-1 B(k) ~ identity`` with sigmas ``(rad, m)``: relative controls are roughly the
    inverse deflection, which changes by the swing (mm to cm, degrees) between knots, so this adds next to
    nothing where the physics samples determine the controls and holds the trailing controls, which the
    newest samples barely read, near their neighbours instead of letting them run off (they are the next
    update's start)."""
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigmas[0]] * 3 + [sigmas[1]] * 3))
    return gtsam.BetweenFactorPose3(B(k - 1), B(k), gtsam.Pose3(), noise)


class OnlineGraph:
    """Base knots ``t0 + k dt`` [s] (spline ``order``), physics noise ``physics_sigmas`` (m/s^2, rad/s^2),
    and the smoother (``lag`` [s], at most ``iterations`` LM iterations per update)."""

    def __init__(self, model: nn.Module, config: SolveConfig, physics_sigmas: tuple[float, float], t0: float,
                 dt: float, order: int, lag: float, iterations: int = 10, smoother: str = "batch") -> None:
        self.model = model
        self.config = config
        self.physics_sigmas = (float(physics_sigmas[0]), float(physics_sigmas[1]))
        self.t0, self.dt, self.order = float(t0), float(dt), int(order)
        self.kind, self.max_iterations = smoother, int(iterations)
        # controls are stamped by their last use, up to (order - 1) dt after the newest sample they serve:
        # the smoother's lag counts from the newest stamp, so it is longer by that much
        self.lag = float(lag)
        lag_s = self.lag + (self.order - 1) * self.dt
        if smoother == "batch":
            params = gtsam.LevenbergMarquardtParams()
            params.setMaxIterations(self.max_iterations)
            self.smoother = gtsam.BatchFixedLagSmoother(lag_s, params)
        else:  # ISAM2, Gauss-Newton, every variable relinearised on every update
            params = gtsam.ISAM2Params()
            params.setOptimizationParams(gtsam.ISAM2GaussNewtonParams())
            params.setRelinearizeThreshold(0.0)
            params.relinearizeSkip = 1
            self.smoother = gtsam.IncrementalFixedLagSmoother(lag_s, params)
        self._t_stamp = -np.inf  # s: newest timestamp given to the smoother
        self._pending: dict[int, float] = {}  # the last update's new controls: their own stamps, given next update
        self.anchors: list[np.ndarray] = []  # (4, 4) VO-frame anchor of each control, fixed at creation
        self.batches: list[TorchFactorBatch] = []  # physics batches still in the smoother
        self.estimate: gtsam.Values = gtsam.Values()
        self.n_samples = 0
        self.iterations = 0  # LM iterations of the last update

    @property
    def n_controls(self) -> int:
        """Base controls created so far (marginalised ones included)."""
        return len(self.anchors)

    def control_time(self, k: int) -> float:
        """s: centre of control ``k``'s support (where its anchor is taken, E1)."""
        return self.t0 + (k + 1 - self.order / 2) * self.dt

    def segment(self, t: np.ndarray) -> np.ndarray:
        """Base spline segment index of each time ``t`` [s] (segment ``i`` reads ``B(i..i+order-1)``)."""
        return np.maximum(np.floor((np.asarray(t, float) - self.t0) / self.dt + 1e-9).astype(int), 0)

    def controls_needed(self, t: np.ndarray) -> int:
        """How many controls the samples at ``t`` [s] read (all of them, from ``B(0)``)."""
        return int(self.segment(t).max()) + self.order if len(t) else self.n_controls

    def update(self, t: np.ndarray, camera: PoseSplineSample, t_now: float,
               new_controls: tuple[np.ndarray, np.ndarray] | None = None,
               extra: gtsam.NonlinearFactorGraph | None = None, extra_values: gtsam.Values | None = None) -> None:
        """Add physics samples at ``t`` (N,) [s] with the camera spline's ``camera`` sample there, and run the
        smoother with every timestamp at most ``t_now`` [s].

        ``new_controls``: ``(anchors (M, 4, 4), B (M, 4, 4))`` of the next ``M`` controls; the samples must
        not read beyond them. ``extra`` / ``extra_values``: other new factors and variables (the start's
        priors, ``S(0)``, ``G(0)``)."""
        graph = gtsam.NonlinearFactorGraph() if extra is None else extra
        theta = gtsam.Values() if extra_values is None else extra_values
        stamps, self._pending = self._pending, {}  # the previous update's new controls get their own stamps now
        if new_controls is not None:
            for anchor, rel in zip(*new_controls):
                k = self.n_controls
                self.anchors.append(np.asarray(anchor, float))
                theta.insert(B(k), gtsam.Pose3(rel))
                self._pending[B(k)] = self.t0 + (k + 1) * self.dt
                if k > 0:
                    graph.add(control_prior(k))
        # scale and gravity carry the newest stamp: never older than the lag; so do this update's new controls,
        # which are never marginalised before the smoother has optimised them once
        self._t_stamp = max([self._t_stamp, float(t_now)] + list(self._pending.values()))
        stamps.update({k: self._t_stamp for k in self._pending})
        stamps[S(0)] = stamps[G(0)] = self._t_stamp
        if self.controls_needed(t) > self.n_controls:
            raise ValueError("samples read base controls that do not exist yet")
        keys = np.array([B(k) for k in range(self.n_controls)])
        anchors = np.stack(self.anchors)
        if len(t):
            batch = physics_batch_two_stage(self.model, t, self.t0, self.dt, keys, anchors, camera, S(0), G(0),
                                            self.order, "sample")
            for f in batch.factors(lambda n: physics_noise(self.config, self.physics_sigmas, n)):
                graph.add(f)
            self.batches.append(batch)
        self.n_samples += len(t)
        res = self.smoother.update(graph, theta, stamps)
        self.iterations = int(res.getIterations())
        self._prune()
        if self.kind != "batch":  # one Gauss-Newton step per ISAM2 update: the others without new data
            for _ in range(self.max_iterations - 1):
                self.smoother.update()
                self._prune()
            self.iterations = self.max_iterations

    def _prune(self) -> None:
        """After a smoother update: the estimate, and the batches told which samples are left (the smoother
        dropped the factors of marginalised variables)."""
        self.estimate = self.smoother.calculateEstimate()
        alive = np.array(sorted(int(k) for k in self.estimate.keys()), dtype=np.int64)
        kept = []
        for b in self.batches:
            mask = np.isin(b.keys, alive).all(1)
            if mask.any():
                if int(mask.sum()) != b.n_active:
                    b.set_active(mask)
                kept.append(b)
        self.batches = kept

    def refine(self, rounds: int = 10, rtol: float = 1e-6) -> int:
        """More smoother LM runs without new data (no marginalisation), until the graph error changes by less
        than ``rtol`` relative, at most ``rounds``; returns the runs made."""
        graph = self.smoother.getFactors()
        err = graph.error(self.estimate)
        for n in range(1, rounds + 1):
            self.smoother.update()
            self._prune()
            new = graph.error(self.estimate)
            if abs(err - new) <= rtol * max(err, 1e-300):
                return n
            err = new
        return rounds

    def control_value(self, k: int) -> np.ndarray:
        """(4, 4) current value of ``B(k)`` (relative to its anchor); must not be marginalised yet."""
        return self.estimate.atPose3(B(k)).matrix()

    def scale_gravity(self, correlation_inflation: bool = True) -> dict:
        """Scale [m/VO unit], ``R_w_vo``, ``g_vo`` and their sigmas now (the batch's (E10), (E11)), from
        ``gtsam.Marginals`` of the smoother's graph (marginal factors included), inflated by
        ``sqrt(tau)`` of the physics residuals still in the window (as the batch, docs/estimator.md,
        "Marginals")."""
        v = self.estimate
        sig = scale_gravity_sigmas(self.smoother.getFactors(), v, S(0), G(0))
        infl = 1.0
        if correlation_inflation and self.batches:
            # batches are made in time order, so their residuals concatenate into one time series
            r = np.concatenate([b.evaluate(v, jacobians=False)[0] for b in self.batches])
            infl = float(np.sqrt(autocorr_time(r)))
        R_w_vo = v.atRot3(G(0)).matrix()
        return dict(scale=float(np.exp(v.atVector(S(0))[0])), R_w_vo=R_w_vo,
                    gravity_vo=R_w_vo.T @ np.array([0.0, 0.0, -1.0]),
                    scale_sigma=sig["scale_sigma"] * infl, log_scale_sigma=sig["log_scale_sigma"] * infl,
                    gravity_sigma_deg=sig["gravity_sigma_deg"] * infl, inflation=infl)
