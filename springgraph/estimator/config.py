"""Estimator settings (:class:`SolveConfig`, ``configs/solve.yaml``), its option Enums, and the
result schema (:class:`SolveResult`). Units: s, m, rad; VO quantities in VO units."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import StrEnum
from pathlib import Path

import numpy as np

from springgraph.config import config_from_mapping, config_to_mapping, read_yaml_mapping
from springgraph.errors import ConfigError, fmt_num
from springgraph.jsonable import NULL_REASON_SUFFIX, to_jsonable
from springgraph.observability import GRAVITY_SIGMA_WARN_DEG, SCALE_REL_SIGMA_WARN
from springgraph.ranges import Range, check_range
from springgraph.trajectory import Trajectory

__all__ = ["Formulation", "Backend", "PhysicsNoise", "FactorGrouping", "SegmentPolicy", "ScaleModel", "SolveConfig",
           "SolveResult"]


class Formulation(StrEnum):
    """Graph formulation."""

    TWO_STAGE = "two_stage"  # camera spline fitted to VO first (the seed's), then physics
    JOINT = "joint"  # camera-spline controls and VO factors in the physics graph


class Backend(StrEnum):
    """Levenberg-Marquardt implementation (:mod:`springgraph.lm`)."""

    PYTHON = "python"  # the python LM loop
    GTSAM = "gtsam"  # GTSAM's C++ LevenbergMarquardtOptimizer


class PhysicsNoise(StrEnum):
    """Noise model of the physics residuals."""

    DIAGONAL = "diagonal"  # physics_sigma_lin / physics_sigma_ang on every sample
    DEFLECTION = "deflection"  # Sigma_i = J_i Sigma_D J_i^T + diag(sl^2, sa^2), per sample


class FactorGrouping(StrEnum):
    """How physics samples are grouped into GTSAM factors."""

    SAMPLE = "sample"  # the physics Huber acts per sample (inside one factor per run: factors/sample_robust.py)
    RUN = "run"  # one factor per run of samples on the same spline segment, its Huber on the run's whole residual


class SegmentPolicy(StrEnum):
    """What a solve does with VO split at gaps (estimator/segments.py)."""

    POOL = "pool"  # every segment solved, pooled into one scale and gravity (estimator/pooling.py)
    LONGEST = "longest"  # only the longest segment solved, the others reported


class ScaleModel(StrEnum):
    """How the VO scale may vary over the recording (estimator/scale_drift.py)."""

    CONSTANT = "constant"  # one scale S(0) for the whole segment
    DRIFT = "drift"  # also a piecewise-linear log-scale under a random-walk prior (monocular scale drift)


def _as_enum(cls: type[StrEnum], value: object, name: str) -> StrEnum:
    """``value`` (an Enum member or its string) as a member of ``cls``; :class:`ConfigError` otherwise."""
    try:
        return cls(value)
    except ValueError:
        raise ConfigError(f"{name} must be one of {[m.value for m in cls]}, got {value!r}") from None


_POS = Range(0.0, None, lo_open=True)
#: ``refine`` values: none, or the collocation re-solve of the two-stage answer (estimator/collocation.py)
REFINE_OPTIONS = ("none", "collocation")
#: allowed ranges of the numeric :class:`SolveConfig` options (``None`` stays allowed where the option takes it)
SOLVE_RANGES: dict[str, Range] = {
    "order": Range(3, 10), "camera_order": Range(3, 10),
    "base_knot_spacing": Range(0.0, 10.0, lo_open=True, unit="s"),
    "scale_knot_spacing": Range(1.0, 1e4, unit="s"), "scale_drift_sigma": _POS,
    "base_knot_factor": Range(0.0, 10.0, lo_open=True), "base_knot_factor_noisy": Range(0.0, 10.0, lo_open=True),
    "knot_systematic_ratio": Range(1.0, 10.0, lo_open=True),
    "smoothing_systematic_factor": Range(1.0, 100.0, lo_open=True),
    "post_solve_workers": Range(1, 64),
    "gravity_profile_iterations": Range(1, 1e5),
    "consistency_alpha": Range(0.0, 1.0, lo_open=True, hi_open=True), "consistency_knot_z": _POS,
    "consistency_spacing_scale": _POS, "consistency_halves": _POS,
    "consistency_groups": Range(2, 1e4),
    "camera_knot_spacing": Range(0.0, 10.0, lo_open=True, unit="s"),
    "camera_smoothing": Range(0.0, None), "camera_smoothing_factor": _POS, "camera_smoothing_pos_factor": _POS,
    "huber_k": _POS, "physics_huber_k": _POS,
    "vo_sigma_rot": Range(0.0, None, lo_open=True, unit="rad"), "vo_sigma_trans": _POS,
    "physics_sigma_lin": Range(0.0, None, lo_open=True, unit="m/s^2"),
    "physics_sigma_ang": Range(0.0, None, lo_open=True, unit="rad/s^2"),
    "deflection_sigma_rot": Range(0.0, None, lo_open=True, unit="rad"),
    "deflection_sigma_trans": Range(0.0, None, lo_open=True, unit="m"),
    "jerk_psd_trans": _POS, "jerk_psd_rot": _POS, "reweight_rounds": Range(1, 100),
    "init_base_smoothing": Range(0.0, 10.0, lo_open=True, unit="s"), "camera_prior_factor": _POS,
    "scale_prior": _POS, "scale_prior_sigma_rel": _POS, "yaw_sigma": Range(0.0, None, lo_open=True, unit="rad"),
    "scale_min": _POS, "scale_max": _POS,
    "scale_grid": Range(1, 1e4), "n_starts": Range(1, 100), "start_iterations": Range(0, 1e5),
    "gravity_candidates": Range(1, 1e5), "init_rate_hz": Range(0.0, 1e4, lo_open=True, unit="Hz"),
    "max_iterations": Range(1, 1e6), "edge_trim": Range(0.0, 100.0, unit="s"),
    "physics_sample_rate": Range(0.0, 1e4, unit="Hz"),  # 0 / None: samples at the VO stamps
    "max_vo_gap": Range(0.0, None, lo_open=True, unit="s"), "min_vo_segment": Range(0.0, None, unit="s"),
    "refine_base_knot_spacing": Range(0.005, 1.0, unit="s"), "refine_psd_ratio": Range(1.0, 1e6, lo_open=True),
    "dense_gravity_knot_spacing": Range(0.005, 1.0, unit="s"),
    "scale_rel_warn": _POS, "gravity_warn_deg": Range(0.0, None, lo_open=True, unit="deg"),
}


@dataclass
class SolveConfig:
    """Estimator settings; units in the comments, meaning in docs/estimator.md.

    String options are Enums (their YAML / JSON form is the value string); ``camera_smoothing``
    is a number, ``"auto"`` or ``None``. Build from a mapping with :meth:`from_dict`, from a
    file with :meth:`from_yaml`; :meth:`to_dict` gives plain data again.
    """

    formulation: Formulation = Formulation.TWO_STAGE
    order: int = 6  # base spline order (6 quintic; 4 cubic)
    camera_order: int = 4  # camera spline order (fitted to VO)
    base_knot_spacing: float | None = None  # s; None: chosen from the spring modes (choose_base_knot_spacing)
    base_knot_factor: float = 0.30  # dt_b = factor / f_mode_min (upright equilibrium) when chosen from data
    base_knot_factor_noisy: float = 0.45  # the same when the VO is visibly noisy (GCV smooths the camera spline)
    knot_systematic: bool = True  # re-solve at knot_systematic_ratio x the spacing; the change is a systematic sigma
    knot_systematic_ratio: float = 1.25
    knot_systematic_fine: bool = True  # also re-solve at 1 / knot_systematic_ratio x the spacing; the larger change counts
    knot_systematic_cold: bool = True  # noisy VO: the coarser re-solve from scratch (init included), not warm (E12c)
    knot_systematic_fine_scale_noisy: bool = False  # noisy VO: the finer re-solve's scale change enters the scale sigma (E12d)
    smoothing_systematic: bool = True  # noisy VO: re-solve with the camera spline smoothed more; the change is a systematic sigma (E12e)
    smoothing_systematic_factor: float = 3.0  # that re-solve's camera_smoothing_factor, relative to the solve's
    post_solve_workers: int = 2  # threads for the knot-term and consistency re-solves (post_solve.py); 1: one by one
    gravity_profile: bool = False  # gravity sigma from the profile likelihood (5 or more extra LM solves), never below the marginal
    gravity_profile_iterations: int = 30
    consistency_check: bool = True  # post-solve checks (estimator/consistency.py): reliable false with reasons
    information_shares: bool = True  # each 2 s window's share of the scale and gravity information (estimator/information.py)
    consistency_alpha: float = 1e-3  # false-alarm rate of the gravity-mode likelihood-ratio test
    consistency_knot_z: float | None = None  # knot-spacing shift [statistical sigmas] above which unreliable; None: off
    consistency_groups: int = 16  # groups of the gravity-mode check's group-mean t-test (E15b, Ibragimov-Mueller)
    consistency_spacing_mode: bool = True  # clean VO: a cold re-solve at base_knot_factor_noisy; another gravity mode there: unreliable
    consistency_spacing_scale: float | None = 0.2  # check 4 also fails when |ln(s_coarser / s)| reaches this; None: gravity only
    consistency_halves: float | None = 0.5  # check 5: unreliable when the VO halves' scales differ by more in ln (E23); None: off
    camera_knot_spacing: float | None = None  # s; None: the VO frame interval (median), see SpringProblem
    camera_smoothing: float | str | None = "auto"  # lambda (unitless ratio); "auto": GCV (choose_camera_smoothing); None/0: off
    camera_smoothing_factor: float = 1.0  # multiplies the chosen lambda
    camera_smoothing_pos_factor: float = 1.0  # experimental: also multiplies the position channel's per-channel lambda (BENCH.md, "Noise-induced scale bias")
    camera_smoothing_per_channel: bool = True  # "auto": GCV's own lambda for rotation and for position
    huber_k: float | None = 1.345  # VO Huber threshold in whitened units; None: plain Gaussian
    vo_sigma_rot: float | None = None  # rad; None: estimated robustly from the stage-one residuals
    vo_sigma_trans: float | None = None  # VO units; None: estimated
    physics_huber_k: float | None = 1.345  # Huber on each physics factor (whitened units); None: Gaussian
    physics_sigma_lin: float = 0.3  # m/s^2 (initial; re-estimated when reweight)
    physics_sigma_ang: float = 3.0  # rad/s^2
    physics_noise: PhysicsNoise = PhysicsNoise.DIAGONAL
    deflection_sigma_rot: float = 1e-3  # rad, Sigma_D rotation part (base misfit / deflection uncertainty)
    deflection_sigma_trans: float = 2e-4  # m, Sigma_D translation part
    reweight: bool = True  # re-estimate physics sigmas (and "auto" jerk PSDs) from residuals and re-solve
    reweight_rounds: int = 2  # at most this many re-estimation rounds (each one LM solve)
    physics_sigma_floor: tuple[float, float] | None = None  # (m/s^2, rad/s^2): re-estimation never below; None: no floor
    correlation_inflation: bool = True  # inflate marginals by the residual autocorrelation time
    jerk_psd_trans: float | str | None = None  # m^2/s^5; white-noise-on-jerk base prior (None: off; "auto": estimated per solve)
    jerk_psd_rot: float | str | None = None  # rad^2/s^5 (as jerk_psd_trans)
    jerk_psd_floor: tuple[float, float] = (1e-2, 1e-2)  # (m^2/s^5, rad^2/s^5): "auto" never below (stiffer breaks the marginals)
    scale_prior: float | None = None  # m per VO unit (None: off)
    scale_prior_sigma_rel: float = 0.01
    yaw_sigma: float = 1e-3  # rad, gauge prior on R_w_vo's yaw
    scale_min: float = 1e-3  # scale search range, m per VO unit
    scale_max: float = 1e3
    scale_grid: int = 13  # log-spaced scale candidates scored before the LM starts
    n_starts: int = 2  # LM starts (best scale candidates, at least a factor 3 apart)
    start_iterations: int = 6
    gravity_candidates: int = 24  # directions on the sphere for the gravity search
    init_rate_hz: float = 10.0  # sample rate of the initialisation scores
    camera_prior_factor: float = 10.0  # collocation: camera-control smoothness sigma / stage-one RMS third difference
    init_base_smoothing: float | None = None  # s; LM starts' base = implied base low-passed by a spline at these knots
    max_iterations: int = 100
    backend: Backend = Backend.PYTHON
    factor_grouping: FactorGrouping = FactorGrouping.SAMPLE
    edge_trim: float = 0.1  # s dropped at both ends (spline end effects)
    physics_sample_rate: float | None = None  # Hz; physics samples on a uniform grid (collocation); None: at the VO stamps
    max_vo_gap: float | None = None  # s; a longer step between VO stamps splits the VO (None: max(0.25 s, 5 frame intervals))
    min_vo_segment: float = 2.0  # s; with gaps, shorter segments are dropped (estimator/segments.py)
    vo_segments: SegmentPolicy = SegmentPolicy.POOL  # with gaps: pool every segment, or solve the longest only
    scale_model: ScaleModel = ScaleModel.CONSTANT  # drift: also the log-scale history (estimator/scale_drift.py)
    scale_knot_spacing: float = 10.0  # s, knots of the piecewise-linear log-scale (scale_model: drift)
    scale_drift_sigma: float = 0.01  # random-walk prior: 1 sigma of the log-scale change over 10 s (scale_model: drift)
    refine: str = "none"  # "collocation": re-solve the answer's gravity modes by collocation (estimator/collocation.py)
    refine_base_knot_spacing: float = 0.05  # s, the collocation base grid (held by the estimated jerk prior)
    refine_psd_ratio: float = 10.0  # collocation: re-solve at this x the estimated jerk PSDs; the change is a systematic sigma
    dense_gravity: bool = False  # gravity from a dense base under a jerk prior (estimator/dense_gravity.py, E12f; experimental)
    dense_gravity_knot_spacing: float = 0.05  # s, that dense base's knots
    scale_rel_warn: float = SCALE_REL_SIGMA_WARN
    gravity_warn_deg: float = GRAVITY_SIGMA_WARN_DEG

    def __post_init__(self) -> None:
        """Accept the option strings in the constructor too (``SolveConfig(formulation="joint")``)."""
        self.formulation = _as_enum(Formulation, self.formulation, "formulation")
        self.physics_noise = _as_enum(PhysicsNoise, self.physics_noise, "physics_noise")
        self.backend = _as_enum(Backend, self.backend, "backend")
        self.factor_grouping = _as_enum(FactorGrouping, self.factor_grouping, "factor_grouping")
        self.vo_segments = _as_enum(SegmentPolicy, self.vo_segments, "vo_segments")
        self.scale_model = _as_enum(ScaleModel, self.scale_model, "scale_model")
        if self.scale_model is ScaleModel.DRIFT and self.formulation is not Formulation.TWO_STAGE:
            raise ConfigError("scale_model: drift needs formulation: two_stage")
        if self.dense_gravity and (self.formulation is not Formulation.TWO_STAGE or self.scale_model is ScaleModel.DRIFT
                                   or self.refine != "none"):
            raise ConfigError("dense_gravity needs formulation: two_stage, scale_model: constant and refine: none")
        for name, v in (("jerk_psd_trans", self.jerk_psd_trans), ("jerk_psd_rot", self.jerk_psd_rot)):
            if isinstance(v, str) and v != "auto":
                raise ConfigError(f"{name} must be a number, 'auto' or null, got {v!r}")
        self.jerk_psd_floor = tuple(float(x) for x in self.jerk_psd_floor)
        if self.physics_sigma_floor is not None:
            self.physics_sigma_floor = tuple(float(x) for x in self.physics_sigma_floor)
            if len(self.physics_sigma_floor) != 2 or not all(x > 0 for x in self.physics_sigma_floor):
                raise ConfigError(f"physics_sigma_floor must be two numbers > 0 (m/s^2, rad/s^2) or null, "
                                  f"got {self.physics_sigma_floor}")
        if len(self.jerk_psd_floor) != 2 or not all(x > 0 for x in self.jerk_psd_floor):
            raise ConfigError(f"jerk_psd_floor must be two numbers > 0 (m^2/s^5, rad^2/s^5), got {self.jerk_psd_floor}")
        if self.refine not in REFINE_OPTIONS:
            raise ConfigError(f"refine must be one of {list(REFINE_OPTIONS)}, got {self.refine!r}")
        if self.refine == "collocation" and (self.formulation is not Formulation.TWO_STAGE
                                             or self.scale_model is not ScaleModel.CONSTANT):
            raise ConfigError("refine: collocation refines a two_stage solve with scale_model: constant")
        if isinstance(self.camera_smoothing, str) and self.camera_smoothing != "auto":
            raise ConfigError(f"camera_smoothing must be a number, 'auto' or null, got {self.camera_smoothing!r}")
        if self.max_vo_gap is not None and not (isinstance(self.max_vo_gap, (int, float)) and self.max_vo_gap > 0):
            raise ConfigError(f"max_vo_gap must be a positive number of seconds or null, got {self.max_vo_gap!r}")
        if not (isinstance(self.min_vo_segment, (int, float)) and self.min_vo_segment >= 0):
            raise ConfigError(f"min_vo_segment must be a number of seconds >= 0, got {self.min_vo_segment!r}")
        options = vars(self)
        for name, allowed in SOLVE_RANGES.items():  # numeric options: in range (None stays allowed where typed so)
            if options[name] is not None and not isinstance(options[name], str):
                check_range(options[name], allowed, name)
        if self.scale_max <= self.scale_min:
            raise ConfigError(f"scale_max = {fmt_num(self.scale_max)} must be above scale_min = {fmt_num(self.scale_min)}")

    def without_post_solve(self, **overrides) -> "SolveConfig":
        """This config with no post-solve step of its own (sigma terms, checks, shares, refinements, dense-base
        gravity), with ``overrides``: what every internal re-solve runs."""
        return replace(self, **{**dict(knot_systematic=False, smoothing_systematic=False, gravity_profile=False,
                                       refine="none", consistency_check=False, information_shares=False,
                                       dense_gravity=False), **overrides})

    @classmethod
    def from_dict(cls, d: dict | None, where: str = "solve config") -> "SolveConfig":
        """Config from a mapping of options (missing ones keep their defaults); :class:`ConfigError` on bad input."""
        return config_from_mapping(cls, d, where)

    @classmethod
    def from_yaml(cls, path: str | Path) -> "SolveConfig":
        """Config from a YAML file of options (``configs/solve.yaml``); the error names the file."""
        return cls.from_dict(read_yaml_mapping(path, "solve"), str(path))

    def to_dict(self) -> dict:
        """Plain data (Enums as their strings): YAML / JSON ready, ``from_dict(to_dict())`` gives an equal config."""
        return config_to_mapping(self)


@dataclass
class SolveResult:
    """Everything the estimator reports. Frames: world ``w`` gravity-aligned (z up), VO frame ``vo``."""

    base: Trajectory  # T_w_b at the VO timestamps [m]
    camera: Trajectory  # T_w_c at the VO timestamps [m]
    scale: float  # m per VO unit
    scale_sigma: float  # m per VO unit, 1 sigma
    R_w_vo: np.ndarray  # (3, 3)
    gravity_vo: np.ndarray  # (3,) unit, direction of gravity in the VO frame
    gravity_sigma_deg: float  # deg, 1 sigma (observability module)
    cost: float  # final graph error (1/2 sum of squared whitened residuals, robust)
    iterations: int
    converged: bool
    warnings: list[str]
    knot_spacing: float  # base spline knot spacing [s]
    camera_knot_spacing: float  # s
    formulation: str  # a Formulation value
    sigma_inflation: float = 1.0  # sqrt(autocorrelation time) applied to the marginals
    physics_sigmas: tuple[float, float] = (0.0, 0.0)  # (m/s^2, rad/s^2) after re-estimation
    vo_sigmas: tuple[float, float] = (0.0, 0.0)  # (rad, VO units)
    timings: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    residual_t: np.ndarray | None = None  # (N,) s, physics sample times
    physics_residuals: np.ndarray | None = None  # (N, 6) [m/s^2, rad/s^2]
    vo_residuals: np.ndarray | None = None  # (M, 6) [rad, VO units] at the VO timestamps
    reliable: bool = True  # False when a consistency check failed (reasons first in warnings)
    segments: list = field(default_factory=list)  # VO segments at gaps (estimator/segments.py, segment_solve.py), plain dicts

    def to_dict(self) -> dict:
        """JSON-ready summary with stable field names (no trajectories or residual arrays).

        Non-finite values stay floats here; the strict writer (:func:`springgraph.jsonable.write_json`)
        writes them as ``null``, with the ``"<field>_null_reason"`` siblings set here for the sigmas.
        """
        d = dict(
            scale=float(self.scale), scale_sigma=float(self.scale_sigma),
            R_w_vo=np.asarray(self.R_w_vo).tolist(), gravity_vo=np.asarray(self.gravity_vo).tolist(),
            gravity_sigma_deg=float(self.gravity_sigma_deg), cost=float(self.cost),
            iterations=int(self.iterations), converged=bool(self.converged), reliable=bool(self.reliable),
            warnings=list(self.warnings), segments=[dict(s) for s in self.segments],
            knot_spacing=float(self.knot_spacing), camera_knot_spacing=float(self.camera_knot_spacing),
            formulation=str(self.formulation), sigma_inflation=float(self.sigma_inflation),
            physics_sigmas=[float(x) for x in self.physics_sigmas], vo_sigmas=[float(x) for x in self.vo_sigmas],
            timings={k: float(v) for k, v in self.timings.items()}, info=to_jsonable(self.info),
        )
        for name in ("scale_sigma", "gravity_sigma_deg"):
            if not np.isfinite(d[name]):
                d[name + NULL_REASON_SUFFIX] = ("could not be computed: the information matrix is singular "
                                                "(the recording does not determine it; see warnings)")
        return d
