"""The Cramer-Rao bound of a recording plan: Fisher information, base prior, Schur complement.

For the whitened sensitivities ``J`` of the VO poses (:mod:`springgraph.planning.sensitivity`)::

    I = J^T J + Lambda                          Lambda: base prior (white noise on jerk), if any
    I_marg = I_ii - I_in I_nn^-1 I_ni           i = (log_s, tilt_x, tilt_y), n = every nuisance
    Cov = I_marg^-1
    sigma_scale_rel = sqrt(Cov_00)              relative scale (first order in log s)
    sigma_gravity_deg = deg(sqrt(lambda_max(Cov_tilt)))   worst tilt axis, as the estimator reports

``Lambda`` is the estimator's white-noise-on-jerk prior on the base controls
(:mod:`springgraph.factors.priors`): per channel, every third difference of consecutive
controls has variance ``11/20 q h^5`` (``q`` the jerk PSD, ``h`` the knot spacing). Two
nuisance directions are exact gauges of the model and carry no information: the VO offset
``t_vo`` equals a constant base offset with the spring state moved along, and (nearly) the VO
yaw equals a yaw of the whole world; the bound of the gauge-invariant scale and gravity does
not depend on how they are fixed. ``I_nn`` is solved by Cholesky after Jacobi scaling with a
ridge of :data:`GAUGE_RIDGE` (relative), which fixes those gauges at no cost to the rest.
The bound assumes the model is right: the base-spline misfit of a real base (a bias, not a
variance) is not in it (docs/planning.md).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import scipy.linalg

from springgraph.planning.plan import Linearised, RecordingPlan, default_knot_spacing, linearise_plan
from springgraph.planning.sensitivity import INTEREST, N_INIT, N_STATIC, BaseGrid, FisherData, fisher_information
from springgraph.pose_jitter import swing_rms as swing_rms_of

__all__ = ["GAUGE_RIDGE", "PlanBound", "jerk_prior_information", "marginal_covariance", "plan_bound",
           "bound_from_fisher", "swing_rms", "knot_spacing_of"]

GAUGE_RIDGE = 1e-9
"""Ridge on the Jacobi-scaled nuisance information (fixes the gauge directions; module docstring)."""


@dataclass(frozen=True)
class PlanBound:
    """The bound of one plan. ``sigma_scale_rel`` (1) relative scale sigma; ``sigma_gravity_deg``
    [deg] worst-axis gravity tilt sigma, ``tilt_sigmas_deg`` both principal axes; ``plan`` the
    plan's summary; ``knot_spacing_s``, ``n_knots`` the base nuisance; ``n_frames``;
    ``swing_rms_deg`` / ``swing_rms_mm`` RMS spring deflection about its mean (rotation, translation)
    and ``vo_noise_pct_of_swing`` the VO noise as the bench's level (``100 sigma sqrt(3) / RMS``);
    ``seconds_compute`` wall time [s]."""

    sigma_scale_rel: float
    sigma_gravity_deg: float
    tilt_sigmas_deg: tuple[float, float]
    plan: dict
    knot_spacing_s: float
    n_knots: int
    n_frames: int
    swing_rms_deg: float
    swing_rms_mm: float
    vo_noise_pct_of_swing: dict = field(default_factory=dict)
    seconds_compute: float = 0.0

    def to_dict(self) -> dict:
        """Plain-JSON dict (stable field names)."""
        d = asdict(self)
        d["tilt_sigmas_deg"] = list(self.tilt_sigmas_deg)
        return d


def knot_spacing_of(plan: RecordingPlan) -> float:
    """The plan's base knot spacing [s] (its own or the default from the rig's modes)."""
    return plan.knot_spacing if plan.knot_spacing is not None else default_knot_spacing(plan.rig)


def jerk_prior_information(grid: BaseGrid, psd: tuple[float, float]) -> np.ndarray:
    """(6 count, 6 count) information of the white-noise-on-jerk prior on the base controls.

    ``psd = (translation m^2/s^5, rotation rad^2/s^5)``; channels ``[rot (3), trans (3)]``; the
    third differences ``D c`` of each channel have variance ``11/20 q h^5`` (module docstring)."""
    n = grid.count
    if n < 4:
        return np.zeros((6 * n, 6 * n))
    D = np.zeros((n - 3, n))
    for j in range(n - 3):
        D[j, j: j + 4] = (-1.0, 3.0, -3.0, 1.0)
    DtD = D.T @ D
    q_trans, q_rot = psd
    w = np.array([1.0 / (11.0 / 20.0 * q * grid.dt ** 5) for q in (q_rot,) * 3 + (q_trans,) * 3])
    return np.kron(DtD, np.diag(w))  # control-major: column 6 k + c


def marginal_covariance(info: np.ndarray, n_interest: int = len(INTEREST)) -> np.ndarray:
    """Covariance (n_interest, n_interest) of the first ``n_interest`` parameters with all others
    marginalised: ``(I_ii - I_in I_nn^-1 I_ni)^-1``; ``inf`` on the diagonal where not determined."""
    d = np.sqrt(np.maximum(np.diag(info), 0.0))
    d[d == 0] = 1.0
    M = info / np.outer(d, d)
    k = n_interest
    Mnn = M[k:, k:] + GAUGE_RIDGE * np.eye(len(M) - k)
    cho = scipy.linalg.cho_factor(Mnn, lower=True, check_finite=False)
    S = M[:k, :k] - M[:k, k:] @ scipy.linalg.cho_solve(cho, M[k:, :k], check_finite=False)
    S = 0.5 * (S + S.T)
    ev, V = np.linalg.eigh(S)
    if ev.min() <= 1e-12 * max(ev.max(), 1e-300):
        C = np.full((k, k), np.nan)
        np.fill_diagonal(C, np.inf)
        return C
    C = (V / ev) @ V.T
    return C / np.outer(d[:k], d[:k])


def swing_rms(lin: Linearised, n_frames: int, n_s: int) -> tuple[float, float]:
    """RMS |e - mean e| of the spring deflection over the frames: (rotation [rad], translation [m])."""
    n_pre = len(lin.camera.t) - len(lin.jac.states)
    return swing_rms_of(lin.camera.e[n_pre: n_pre + (n_frames - 1) * n_s + 1: n_s])


def bound_from_fisher(plan: RecordingPlan, fd: FisherData, knot_dt: float, swing: tuple[float, float],
                      data_weight: float = 1.0, t_start: float | None = None) -> PlanBound:
    """:class:`PlanBound` of ``plan`` from ``data_weight * fd.info`` plus the plan's base prior.

    ``fd`` may have been computed at another VO noise: ``data_weight = (sigma_fd / sigma_plan)^2``
    (e.g. 4 for ``plan`` at half ``fd``'s noise, both axes alike)."""
    info = data_weight * fd.info
    if plan.jerk_psd is not None:
        a = N_STATIC + N_INIT
        info = info.copy()
        info[a:, a:] += jerk_prior_information(fd.grid, plan.jerk_psd)
    C = marginal_covariance(info)
    if not np.all(np.isfinite(np.diag(C))):
        s_rel, tilt = math.inf, (math.inf, math.inf)
    else:
        s_rel = float(np.sqrt(C[0, 0]))
        ev = np.sort(np.linalg.eigvalsh(0.5 * (C[1:3, 1:3] + C[1:3, 1:3].T)))[::-1]
        tilt = tuple(float(np.degrees(np.sqrt(max(v, 0.0)))) for v in ev)
    sig_r, sig_p = math.radians(plan.vo_noise_deg), plan.vo_noise_mm * 1e-3
    pct = {"rotation": 100 * sig_r * math.sqrt(3) / swing[0] if swing[0] > 0 else math.inf,
           "translation": 100 * sig_p * math.sqrt(3) / swing[1] if swing[1] > 0 else math.inf}
    summary = plan.describe()
    summary["knot_spacing_s"] = knot_dt
    elapsed = time.perf_counter() - t_start if t_start is not None else 0.0
    return PlanBound(s_rel, tilt[0], tilt, summary, float(knot_dt), fd.grid.count, len(fd.t_frames),
                     math.degrees(swing[0]), 1e3 * swing[1], pct, elapsed)


def plan_bound(plan: RecordingPlan, lin: Linearised | None = None) -> PlanBound:
    """The Cramer-Rao bound of ``plan`` (module docstring); ``lin`` a linearisation to reuse
    (:func:`springgraph.planning.plan.linearise_plan` of this plan)."""
    t0 = time.perf_counter()
    lin = linearise_plan(plan) if lin is None else lin
    knot_dt = knot_spacing_of(plan)
    n_s = lin.steps_per_frame(plan.fps)
    fd = fisher_information(lin.jac, lin.r_c, n_s, plan.n_frames, knot_dt, math.radians(plan.vo_noise_deg),
                            plan.vo_noise_mm * 1e-3, order=plan.base_order)[plan.n_frames]
    return bound_from_fisher(plan, fd, knot_dt, swing_rms(lin, plan.n_frames, n_s), t_start=t0)
