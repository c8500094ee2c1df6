"""Simulation benchmark (seed Sec. IV-B protocol) and ground-truth metrics of a solve.

Protocol: simulate the rig (pattern C; smooth base motion by default, ``handheld`` footfalls optional,
or seeded windows of a recorded platform trajectory, :class:`BaseKind`), take the camera truth
at 30 Hz, apply an unknown random Sim(3) (rotation uniform, translation
N(0, 1 m), scale log-uniform in [0.2, 5] VO units per metre), add noise and
outliers, solve, compare.

Noise unit (stated with every table): level p means per-axis Gaussian noise
with sigma ``p/100 * RMS|e_rot| / sqrt(3)`` [rad] on rotation (right-multiplied)
and ``p/100 * RMS|e_trans| / sqrt(3)`` [m] on position, where ``e`` is the
simulated spring deflection minus its mean (the swing), so the noise vector's
RMS norm is p% of the RMS swing. Outliers: a fraction O_r of the VO poses
replaced by random poses (rotation uniform on SO(3), position uniform in the
trajectory's bounding box enlarged by 50%).

Metrics: ``err_s = |s_gt - s| / s_gt``; ``err_G`` the angle between true and
estimated gravity in the VO frame [deg]; APE of the base trajectory (RMSE, m)
after a 4-DoF (yaw + translation) alignment, since the estimate is already
metric and gravity-aligned; 3-sigma coverage: ``err_s <= 3 scale_sigma/s`` and
``err_G <= 3 gravity_sigma_deg``.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from springgraph.errors import ConfigError
from springgraph.estimator import SolveConfig, SpringProblem
from springgraph.lie import make_T, so3_exp
from springgraph.memory import PeakRSS
from springgraph.metrics import MetricsError, align_trajectory, ape, gravity_error_deg, scale_error, umeyama_alignment
from springgraph.motion import make_base_motion
from springgraph.planning import RecordingPlan, plan_bound
from springgraph.pose_jitter import swing_rms
from springgraph.recorded_base import RecordedBaseMotion, pick_window_start, read_recording, recording_citation
from springgraph.simulator import simulate
from springgraph.trajectory import Trajectory, associate
from springgraph.truth_overlay import TRUTH_T_MAX_DIFF_S

__all__ = ["SEED_TABLE", "NOISE_LEVELS", "OUTLIER_LEVELS", "BenchRow", "BaseKind", "parse_bases", "make_vo",
           "ground_truth_metrics", "vo_frame_truth", "run_case", "case_bound"]

NOISE_LEVELS = (0.0, 3.0, 5.0, 10.0)  # % (outliers 0)
OUTLIER_LEVELS = (1.0, 3.0, 5.0)  # % at 3 % noise
#: the seed paper's simulation table (docs/BENCH.md, seed numbers in parentheses): (noise %, outlier %) -> (APE m, err_s, err_G deg)
SEED_TABLE = {
    (0.0, 0.0): (0.036, 0.006, 0.45), (3.0, 0.0): (0.040, 0.003, 0.64), (5.0, 0.0): (0.067, 0.058, 1.33),
    (10.0, 0.0): (0.096, 0.042, 1.84), (3.0, 1.0): (0.083, 0.062, 1.58), (3.0, 3.0): (0.141, 0.065, 1.94),
    (3.0, 5.0): (0.164, 0.108, 2.66),
}


@dataclass
class BenchRow:
    """One solve of the protocol."""

    noise_pct: float
    outlier_pct: float
    seed: int
    err_s: float
    err_G_deg: float
    ape_m: float
    scale_rel_sigma: float
    gravity_sigma_deg: float
    covered_s: bool
    covered_G: bool
    seconds: float
    converged: bool
    warnings: int
    reliable: bool = True  # the estimator's own consistency verdict (SolveResult.reliable)
    crb_scale_rel: float = float("nan")  # Cramer-Rao bound of the case (springgraph.planning; NaN: not computed)
    crb_gravity_deg: float = float("nan")

    @property
    def crb_ratios(self) -> tuple[float, float]:
        """``(err_s / crb_scale_rel, err_G / crb_gravity_deg)``: the errors in Cramer-Rao sigmas (NaN without a bound)."""
        def ratio(err: float, crb: float) -> float:
            return float(err / crb) if crb > 0 else float("nan")
        return ratio(self.err_s, self.crb_scale_rel), ratio(self.err_G_deg, self.crb_gravity_deg)

    @property
    def max_sigmas(self) -> float:
        """The larger of the scale and gravity errors in reported sigmas."""
        z_s = self.err_s / self.scale_rel_sigma if self.scale_rel_sigma > 0 else float("inf")
        z_g = self.err_G_deg / self.gravity_sigma_deg if self.gravity_sigma_deg > 0 else float("inf")
        return float(max(z_s, z_g))

    @property
    def confidently_wrong(self) -> bool:
        """Reported reliable, yet the truth is outside its 3 sigma."""
        return bool(self.reliable and not (self.covered_s and self.covered_G))

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class BaseKind:
    """One base of the bench: the simulated base with footfall knob ``handheld``, or, with
    ``recording`` set, seeded windows of that recorded trajectory (first-pose mount)."""

    label: str
    handheld: float = 0.0
    recording: Trajectory | None = None
    source: dict = field(default_factory=dict)

    def motion(self, seconds: float, seed: int) -> RecordedBaseMotion | None:
        """The recorded window for ``seed`` (start drawn by ``default_rng([seed, 3])``); None if simulated."""
        if self.recording is None:
            return None
        start = pick_window_start(self.recording, seconds, np.random.default_rng([int(seed), 3]))
        return RecordedBaseMotion(self.recording, start, seconds, source=self.source)


def parse_bases(items: list[str]) -> list[BaseKind]:
    """``smooth`` (handheld 0), ``handheld`` (handheld 1) or a TUM/EuRoC file, each once."""
    out: list[BaseKind] = []
    for item in items:
        if item in ("smooth", "handheld"):
            out.append(BaseKind(item, 0.0 if item == "smooth" else 1.0))
            continue
        path = Path(item)
        if not path.is_file():
            raise ConfigError(f"--base {item!r}: neither smooth, handheld nor an existing trajectory file")
        source = {"source_file": path.name, "source_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
                  "citation": recording_citation(path)}
        out.append(BaseKind(path.name, 0.0, read_recording(path), source))
    labels = [b.label for b in out]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"--base: each base once (got {', '.join(labels)})")
    return out


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def make_vo(camera: Trajectory, swing_rms: tuple[float, float], noise_pct: float, outlier_pct: float,
            rng: np.random.Generator, scale_drift_per_10s: float = 0.0) -> tuple[Trajectory, dict]:
    """VO from camera truth ``T_w_c`` (module docstring); returns VO and the truth of the Sim(3).

    ``swing_rms = (RMS|e_rot| rad, RMS|e_trans| m)``. Truth: ``scale`` [m per VO unit],
    ``R_vo_w``, ``gravity_vo`` (unit), ``outliers`` (indices). ``scale_drift_per_10s``: monocular
    scale drift, the metric scale growing by that fraction every 10 s (``s(t) = scale (1 + d)^((t - t0) / 10 s)``):
    the VO's position increments are the true ones divided by ``s(t)``; the truth then also holds
    ``scale_t`` (n,), ``s(t)`` at the VO stamps, and ``scale`` is ``s(t0)``.
    """
    n = len(camera)
    R = camera.rotations.copy()
    p = camera.positions.copy()
    f = (1.0 + scale_drift_per_10s) ** ((camera.t - camera.t[0]) / 10.0)  # s(t) / s(t0)
    if scale_drift_per_10s:
        steps = np.diff(p, axis=0) / (0.5 * (f[1:] + f[:-1]))[:, None]  # increments at the interval's scale
        p = p[0] + np.concatenate([np.zeros((1, 3)), np.cumsum(steps, 0)])
    s_r = noise_pct / 100 * swing_rms[0] / np.sqrt(3)
    s_t = noise_pct / 100 * swing_rms[1] / np.sqrt(3)
    if noise_pct > 0:
        R = R @ so3_exp(rng.normal(size=(n, 3)) * s_r)
        p = p + rng.normal(size=(n, 3)) * s_t
    n_out = int(round(outlier_pct / 100 * n))
    out_idx = np.sort(rng.choice(np.arange(1, n - 1), size=n_out, replace=False)) if n_out else np.zeros(0, int)
    lo, hi = p.min(0), p.max(0)
    c, w = 0.5 * (lo + hi), 0.75 * (hi - lo) + 1e-3
    for i in out_idx:
        R[i] = _random_rotation(rng)
        p[i] = c + rng.uniform(-1, 1, 3) * w
    R_vo_w = _random_rotation(rng)
    t_vo = rng.normal(size=3)
    scale = float(np.exp(rng.uniform(np.log(0.2), np.log(5.0))))  # m per VO unit
    T = make_T(R_vo_w @ R, (p @ R_vo_w.T + t_vo) / scale)
    truth = dict(scale=scale, R_vo_w=R_vo_w, gravity_vo=R_vo_w @ np.array([0.0, 0.0, -1.0]), outliers=out_idx,
                 sigma_rot=s_r, sigma_trans=s_t)
    if scale_drift_per_10s:
        truth["scale_t"] = scale * f
    return Trajectory(camera.t, T, "vo"), truth


def vo_frame_truth(vo: Trajectory, gt_camera: Trajectory,
                   inliers: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """True scale [m per VO unit] and gravity direction (unit) in the VO frame: a Sim(3) Umeyama alignment of
    the VO positions (``inliers`` only, a mask over ``vo``) onto the true camera's, stamps matched within
    :data:`~springgraph.truth_overlay.TRUTH_T_MAX_DIFF_S`."""
    i_gt, i_vo = associate(gt_camera, vo, TRUTH_T_MAX_DIFF_S)
    if inliers is not None:
        keep = inliers[i_vo]
        i_gt, i_vo = i_gt[keep], i_vo[keep]
    R, _, s = umeyama_alignment(vo.positions[i_vo], gt_camera.positions[i_gt], with_scale=True)
    return float(s), R.T @ np.array([0.0, 0.0, -1.0])


def ground_truth_metrics(result, vo: Trajectory, gt_base: Trajectory, gt_camera: Trajectory,
                         inliers: np.ndarray | None = None) -> dict:
    """err_s, err_G [deg], APE (base, camera; 4-DoF aligned RMSE, m) and coverage for a :class:`SolveResult`.

    The true scale and gravity of the VO frame come from a Sim(3) Umeyama
    alignment of the VO positions (``inliers`` only) onto the true camera.
    """
    s_gt, g_vo = vo_frame_truth(vo, gt_camera, inliers)
    out = dict(scale_gt=s_gt, err_s=scale_error(s_gt, result.scale),
               err_G_deg=gravity_error_deg(g_vo, result.gravity_vo))
    for name, est, gt in (("base", result.base, gt_base), ("camera", result.camera, gt_camera)):
        ig, ie = associate(gt, est, TRUTH_T_MAX_DIFF_S)  # as the plots' truth overlay (truth_overlay.py)
        ref, e = gt.subset(ig), est.subset(ie)
        try:
            aligned, _ = align_trajectory(ref, e, "4dof")
            out[f"ape_{name}_m"] = ape(ref, aligned).trans.to_dict()
        except MetricsError:  # a collapsed estimate (e.g. scale near zero): no alignment, APE undefined
            out[f"ape_{name}_m"] = {k: float("nan") for k in ("rmse", "mean", "median", "std", "min", "max")}
    out["covered_s"] = bool(result.scale > 0 and out["err_s"] <= 3 * result.scale_sigma / result.scale)
    out["covered_G"] = bool(out["err_G_deg"] <= 3 * result.gravity_sigma_deg)
    return out


def simulate_vo_case(rig, seed: int, seconds: float, noise_pct: float, outlier_pct: float = 0.0,
                     vo_rate_hz: float = 30.0, handheld: float = 0.0, effects: dict | None = None,
                     base_motion=None) -> tuple:
    """One bench case's data: the seeded simulation (pattern C, 360 Hz; ``base_motion``, e.g. a recorded
    window, replaces the pattern) and its VO at ``vo_rate_hz`` with the bench's noise and outliers
    (:func:`make_vo`, ``default_rng(1000 + seed)``). Returns ``(sim, vo, truth, motion)``."""
    motion = base_motion if base_motion is not None else make_base_motion("C", seconds, seed, handheld=handheld)
    sim = simulate(rig, "C", seconds=seconds, seed=seed, rate_hz=360.0, handheld=handheld, effects=effects,
                   base_motion=motion)
    step = int(round(360.0 / vo_rate_hz))
    idx = np.arange(0, len(sim.camera), step)
    vo, truth = make_vo(sim.camera.subset(idx), swing_rms(sim.arrays["e"]), noise_pct, outlier_pct,
                        np.random.default_rng(1000 + seed))
    return sim, vo, truth, motion


def run_case(rig, model, noise_pct: float, outlier_pct: float, seed: int, seconds: float = 30.0,
             config=None, vo_rate_hz: float = 30.0, handheld: float = 0.0,
             effects: dict | None = None, base_motion=None) -> tuple[BenchRow, dict]:
    """Simulate (seeded; ``handheld`` footfall knob, rig ``effects``; ``base_motion``, e.g. a
    recorded window, replaces the pattern), make VO, solve, score one case."""
    sim, vo, truth, motion = simulate_vo_case(rig, seed, seconds, noise_pct, outlier_pct, vo_rate_hz, handheld,
                                              effects, base_motion)
    swing = swing_rms(sim.arrays["e"])
    t0 = time.perf_counter()
    res = SpringProblem(vo, model, config).solve()
    dt = time.perf_counter() - t0
    inl = np.ones(len(vo), bool)
    inl[truth["outliers"]] = False
    m = ground_truth_metrics(res, vo, sim.base, sim.camera, inl)
    # the Umeyama scale equals the Sim(3) truth up to noise; use the exact one
    m["err_s"] = scale_error(truth["scale"], res.scale)
    m["err_G_deg"] = gravity_error_deg(truth["gravity_vo"], res.gravity_vo)
    m["covered_s"] = bool(res.scale > 0 and m["err_s"] <= 3 * res.scale_sigma / res.scale)
    m["covered_G"] = bool(m["err_G_deg"] <= 3 * res.gravity_sigma_deg)
    crb = case_bound(rig, effects, motion, seconds, vo_rate_hz, truth, res, config)
    row = BenchRow(noise_pct, outlier_pct, seed, m["err_s"], m["err_G_deg"], m["ape_base_m"]["rmse"],
                   res.scale_sigma / res.scale if res.scale > 0 else float("inf"), res.gravity_sigma_deg, m["covered_s"], m["covered_G"], dt,
                   res.converged, len(res.warnings), res.reliable,
                   crb.sigma_scale_rel if crb else float("nan"), crb.sigma_gravity_deg if crb else float("nan"))
    return row, dict(metrics=m, result=res.to_dict(), swing_rms=swing, crb=crb.to_dict() if crb else None)


def case_bound(rig, effects: dict | None, motion, seconds: float, vo_rate_hz: float, truth: dict, res,
               config=None):
    """The Cramer-Rao bound (:func:`springgraph.planning.plan_bound`) of a bench case: its base ``motion``,
    VO rate and inlier noise (``truth`` of :func:`make_vo`), the solve's base knot spacing, the config's
    spline order and the jerk PSDs the solve used (when both channels have one); None at noise 0 (the
    data are exact). Outliers are not in the bound: it is that of the inliers' noise."""
    if not (truth["sigma_rot"] > 0 and truth["sigma_trans"] > 0):
        return None
    cfg = config or SolveConfig()
    solved = res.info.get("jerk_psds")  # the PSDs the solve used ("auto" ones as estimated)
    psd = (solved["trans"], solved["rot"]) if solved else (cfg.jerk_psd_trans, cfg.jerk_psd_rot)
    jerk = tuple(float(q) for q in psd) if all(isinstance(q, (int, float)) and q > 0 for q in psd) else None
    plan = RecordingPlan(rig.with_effects(effects), base="bench", seconds=seconds, fps=vo_rate_hz,
                         vo_noise_mm=1e3 * truth["sigma_trans"], vo_noise_deg=float(np.degrees(truth["sigma_rot"])),
                         knot_spacing=res.knot_spacing, base_order=cfg.order, jerk_psd=jerk, base_motion=motion)
    return plan_bound(plan)


def timing_case(rig, model, seconds: float, config=None, seed: int = 1) -> dict:
    """Solve time of one 30 Hz, 3 %-noise sequence of ``seconds`` s (pattern C, hand-held base): totals, per stage and per linearisation /
    iteration [s] (``post_solve_s``: the knot term's and the consistency checks' re-solves, one wall time: they
    overlap on the post-solve pool), the peak resident memory of the solve [MiB] (:class:`springgraph.memory.PeakRSS`:
    the process peak and its rise above the start), and the answer (scale, its truth, gravity error [deg]), so that
    two runs' answers can be compared."""
    sim = simulate(rig, "C", seconds=seconds, seed=seed, rate_hz=360.0, handheld=1.0)  # simulate's default base
    idx = np.arange(0, len(sim.camera), 12)
    swing = swing_rms(sim.arrays["e"])
    vo, truth = make_vo(sim.camera.subset(idx), swing, 3.0, 0.0, np.random.default_rng(seed))
    with PeakRSS() as memory:
        t0 = time.perf_counter()
        prob = SpringProblem(vo, model, config)
        t_build = time.perf_counter() - t0
        res = prob.solve()
        total = time.perf_counter() - t0
    tm = res.timings
    return dict(seconds=seconds, n_vo=len(vo), n_base_knots=res.info["n_base_knots"], n_factors=res.info["n_factors"],
                scale=float(res.scale), scale_gt=float(truth["scale"]),  # to compare runs' answers
                err_G_deg=gravity_error_deg(truth["gravity_vo"], res.gravity_vo),
                total_s=total, build_s=t_build, camera_fit_s=tm.get("camera_fit", 0.0),
                init_s=tm.get("initialisation", 0.0), lm_s=tm.get("lm_seconds", 0.0),
                iterations=res.iterations, linearize_s=tm.get("linearize_mean"), iteration_s=tm.get("iteration_mean"),
                marginals_s=tm.get("marginals", 0.0), knot_systematic_s=tm.get("knot_systematic", 0.0),
                consistency_s=tm.get("consistency", 0.0),
                post_solve_s=sum(tm.get(k, 0.0) for k in ("knot_systematic", "smoothing_systematic", "consistency")),
                peak_rss_mb=memory.peak_mb,
                peak_rss_rise_mb=memory.delta_mb)
