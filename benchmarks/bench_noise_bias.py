"""Signed scale error under VO noise: the noise-induced (errors-in-variables) bias (benchmark, not a test).

    python benchmarks/bench_noise_bias.py --seeds 1,2,3,4,5,6 --noise 0,3,10 --seconds 10 [--out DIR]

Each case as ``benchmarks/bench_refine.py``: the default rig with its exact damped spring model,
pattern C on the smooth base, VO at 30 Hz from camera truth in a random Sim(3) with the bench's
noise unit (% of the spring's swing), seeded ``1000 + seed``. The solve runs with
``knot_systematic=False, consistency_check=False, information_shares=False``: those add sigma
terms, checks and diagnostics after the solve and do not change the point estimate.

Per case: the signed scale error ``s_est / s_true - 1``, the gravity error [deg], and the
stage-one diagnostic (docs/estimator.md, "Noise-induced scale bias"): at the physics samples,
the camera spline's acceleration ``a_vo`` against the truth's ``R_vo_w a_w_c / s`` (VO frame,
VO units / s^2), the slope ``beta = <a_true, a_fit> / <a_fit, a_fit>`` of true on fitted, the
relative error variance ``|a_fit - a_true|^2 / |a_true|^2``, and the same for the angular
acceleration (VO frame, rad/s^2). Per noise level: mean and standard error over the seeds.

Experiments (docs/BENCH.md, "Noise-induced scale bias"): ``--channel pos|rot`` puts the noise on one
channel only; ``--oracle a|alpha|both|pose`` replaces the camera spline's acceleration, angular
acceleration or pose (the deflection) at the samples by the truth's; ``--oracle smoothing`` (``_rot``,
``_pos``) solves noise-free VO smoothed at the noisy VO's GCV weights (one channel's only); ``--rot-factor``,
``--pos-factor`` scale one channel's GCV weight; ``--simex B`` adds the SIMEX / bootstrap rows of
:mod:`springgraph.estimator.noise_bias` (E21, E22); ``--config`` passes further ``SolveConfig`` fields.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from springgraph.bench_sim import make_vo
from springgraph.estimator import SolveConfig, SpringProblem
from springgraph.metrics import gravity_error_deg
from springgraph.models.exact import ExactSpringModel
from springgraph.motion import make_base_motion
from springgraph.pose_jitter import swing_rms
from springgraph.rig import load_rig
from springgraph.simulator import simulate


def _slope(true: np.ndarray, fit: np.ndarray) -> tuple[float, float]:
    """Slope of ``true`` on ``fit`` (through the origin, all components) and ``|fit - true|^2 / |true|^2``."""
    return float(np.sum(true * fit) / np.sum(fit * fit)), float(np.sum((fit - true) ** 2) / np.sum(true ** 2))


def _channel_noise(vo, truth: dict, sigmas: tuple[float, float], channel: str, rng: np.random.Generator):
    """``vo`` with white noise on one channel only (``pos``: VO units ``sigma_t / scale``; ``rot``: rad, right)."""
    # lazy import: only the channel experiment needs the pose helpers
    from springgraph.lie import make_T
    from springgraph.lie import so3_exp
    from springgraph.trajectory import Trajectory
    R, p = vo.rotations.copy(), vo.positions.copy()
    if channel == "pos":
        p = p + rng.normal(size=p.shape) * sigmas[1] / truth["scale"]
    else:
        R = R @ so3_exp(rng.normal(size=p.shape) * sigmas[0])
    return Trajectory(vo.t, make_T(R, p), vo.name)


class _OracleSpline:
    """The stage-one camera spline with its acceleration (``a``) and / or angular acceleration (``alpha``) replaced
    by the truth's (VO frame, interpolated from the 360 Hz simulation): isolates what the noise in those does."""

    def __init__(self, spline, t: np.ndarray, a_vo: np.ndarray, alpha_c_world_vo: np.ndarray, which: str,
                 T_vo_c: np.ndarray | None = None) -> None:
        self._s, self._t, self._a, self._al, self._which, self._T = spline, t, a_vo, alpha_c_world_vo, which, T_vo_c

    def __getattr__(self, name):
        return getattr(self._s, name)

    def evaluate(self, t):
        # lazy import: only the oracle experiment needs the sample type
        from springgraph.spline import PoseSplineSample
        ev = self._s.evaluate(t)
        t = np.atleast_1d(np.asarray(t, float))
        interp = lambda y: np.stack([np.interp(t, self._t, y[:, k]) for k in range(3)], 1)
        a_w, alpha_x, T = ev.a_w, ev.alpha_x, ev.T_w_x
        if self._which == "pose":  # the truth's pose (in the deflection) at the simulation's stamps, the rest fitted
            j = np.clip(np.searchsorted(self._t, t), 0, len(self._t) - 1)
            at = np.abs(self._t[j] - t) < 1e-6
            T = T.copy()
            T[at] = self._T[j[at]]
        if self._which in ("a", "both"):
            a_w = interp(self._a)
        if self._which in ("alpha", "both"):
            alpha_x = np.einsum("nji,nj->ni", ev.T_w_x[:, :3, :3], interp(self._al))  # VO frame into the body
        return PoseSplineSample(T, ev.omega_x, alpha_x, ev.v_w, a_w)


def run_case(rig, model, seed: int, noise: float, seconds: float, config: dict, channel: str = "both",
             oracle: str = "none", simex: int = 0, simex_kinds: tuple[str, ...] = ("est", "true", "boot"),
             rot_factor: float = 1.0, pos_factor: float = 1.0) -> dict:
    """Simulate (smooth base, pattern C), make VO, solve; signed errors and the stage-one slopes.

    ``channel``: ``both`` (the bench's VO noise), or ``pos`` / ``rot``: the same sigmas on that channel only."""
    motion = make_base_motion("C", seconds, seed, handheld=0.0)
    sim = simulate(rig, "C", seconds=seconds, seed=seed, rate_hz=360.0, handheld=0.0, base_motion=motion)
    idx = np.arange(0, len(sim.camera), 12)  # 30 Hz VO
    rng = np.random.default_rng(1000 + seed)
    vo, truth = make_vo(sim.camera.subset(idx), swing_rms(sim.arrays["e"]), noise if channel == "both" else 0.0,
                        0.0, rng)
    if channel != "both" and noise > 0:
        sw = swing_rms(sim.arrays["e"])
        vo = _channel_noise(vo, truth, (noise / 100 * sw[0] / np.sqrt(3), noise / 100 * sw[1] / np.sqrt(3)),
                            channel, rng)
    cfg = SolveConfig(knot_systematic=False, consistency_check=False, information_shares=False, **config)
    t0 = time.perf_counter()
    camera_fit = None
    if rot_factor != 1.0 or pos_factor != 1.0:  # the noisy VO's stage one with each channel's GCV lambda times a factor
        # lazy import: only this experiment runs stage one here
        from springgraph.estimator.camera_fit import CameraFit, fit_camera_spline, fit_stage_one
        dt = float(np.median(np.diff(vo.t)))
        lam = fit_stage_one(vo, cfg, dt).info["camera_fit"]["smoothness"]
        if lam is not None:
            lam = (lam[0] * rot_factor, lam[1] * pos_factor)
            spline, info = fit_camera_spline(vo, dt, cfg.camera_order, cfg.huber_k, cfg.vo_sigma_rot,
                                             cfg.vo_sigma_trans, smoothness=lam)
            camera_fit = CameraFit(spline, (info["sigma_rot"], info["sigma_trans"]), max(lam), {"camera_fit": info})
    if oracle.startswith("smoothing"):  # noise-free VO, smoothed at the lambdas GCV picks on the noisy VO
        # (smoothing_rot / smoothing_pos: that channel's lambda only, the other channel interpolated)
        # lazy import: only the oracle experiment runs stage one here
        from springgraph.estimator.camera_fit import CameraFit, fit_camera_spline, fit_stage_one
        from springgraph.lie import make_T
        from springgraph.trajectory import Trajectory
        dt = float(np.median(np.diff(vo.t)))
        lam = fit_stage_one(vo, cfg, dt).info["camera_fit"]["smoothness"]
        if oracle != "smoothing":
            lam = (lam[0], 1e-9) if oracle == "smoothing_rot" else (1e-9, lam[1])
        R_vo_w, s = truth["R_vo_w"], truth["scale"]
        T_true = sim.arrays["T_w_c"][idx]
        p_vo = T_true[:, :3, 3] @ R_vo_w.T / s
        clean = Trajectory(vo.t, make_T(R_vo_w @ T_true[:, :3, :3], p_vo + np.mean(vo.positions - p_vo, 0)), "vo")
        spline, info = fit_camera_spline(clean, dt, cfg.camera_order, None, smoothness=lam)  # no noise: no Huber
        camera_fit = CameraFit(spline, (info["sigma_rot"], info["sigma_trans"]), float(np.max(lam)) if lam is not None else 0.0,
                               {"camera_fit": info})
    elif oracle != "none":
        # lazy import: only the oracle experiment runs stage one here
        from dataclasses import replace
        from springgraph.estimator.camera_fit import fit_stage_one
        R_vo_w, s = truth["R_vo_w"], truth["scale"]
        a_true = sim.arrays["a_w_c"] @ R_vo_w.T / s
        al_true = np.einsum("ij,njk,nk->ni", R_vo_w, sim.arrays["T_w_c"][:, :3, :3], sim.arrays["alpha_c"])
        camera_fit = fit_stage_one(vo, cfg, float(np.median(np.diff(vo.t))))
        T_vo_c = np.tile(np.eye(4), (len(sim.camera), 1, 1))
        T_vo_c[:, :3, :3] = R_vo_w @ sim.arrays["T_w_c"][:, :3, :3]
        p_vo = sim.arrays["T_w_c"][:, :3, 3] @ R_vo_w.T / s
        T_vo_c[:, :3, 3] = p_vo + np.mean(vo.positions - p_vo[idx], 0)  # the Sim(3)'s translation, from the VO
        camera_fit = replace(camera_fit, spline=_OracleSpline(camera_fit.spline, sim.camera.t, a_true, al_true, oracle,
                                                              T_vo_c))
    prob = SpringProblem(vo, model, cfg, camera_fit=camera_fit)
    res = prob.solve()
    wall = time.perf_counter() - t0
    # stage-one diagnostic at the physics samples (VO stamps less the edge trim)
    sel = np.isin(vo.t, prob.t_samples)
    ev = prob.camera_spline.evaluate(vo.t[sel])
    R_vo_w, s = truth["R_vo_w"], truth["scale"]
    a_true = sim.arrays["a_w_c"][idx][sel] @ R_vo_w.T / s
    R_w_c = sim.arrays["T_w_c"][idx][sel][:, :3, :3]
    al_true = np.einsum("ij,njk,nk->ni", R_vo_w, R_w_c, sim.arrays["alpha_c"][idx][sel])
    al_fit = np.einsum("nij,nj->ni", ev.R_w_x, ev.alpha_x)
    beta_a, var_a = _slope(a_true, ev.a_w)
    beta_al, var_al = _slope(al_true, al_fit)
    out = dict(seed=seed, noise_pct=noise, signed_s=res.scale / s - 1,
               err_G=gravity_error_deg(truth["gravity_vo"], np.asarray(res.gravity_vo)),
               sigma_s=res.scale_sigma / res.scale, sigma_G=res.gravity_sigma_deg,
               beta_a=beta_a, relvar_a=var_a, beta_alpha=beta_al, relvar_alpha=var_al,
               smoothing=prob.camera_smoothing, wall_s=wall)
    if simex:
        # lazy import: only the SIMEX prototype row needs it
        from springgraph.estimator.noise_bias import simex_scale
        for name, sig, fit in (("est", None, False), ("true", (truth["sigma_rot"], truth["sigma_trans"] / s), False),
                               ("boot", None, True)):
            if name not in simex_kinds:
                continue
            nb = simex_scale(prob, res, replicas=simex, seed=seed, sigmas=sig, from_fit=fit)
            out[f"simex_{name}"] = dict(signed_s=nb["scale"] / s - 1, **nb)
    if "noise_bias" in res.info:
        out["noise_bias"] = res.info["noise_bias"]
    return out


def _mean_se(x: list[float]) -> str:
    a = np.asarray(x, float)
    se = a.std(ddof=1) / np.sqrt(len(a)) if len(a) > 1 else float("nan")
    return f"{a.mean():+.2%} +- {se:.2%}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2,3,4,5,6")
    ap.add_argument("--noise", default="3,10", help="VO noise, %% of the swing, comma separated")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--config", default="{}", help="extra SolveConfig fields, JSON")
    ap.add_argument("--channel", default="both", choices=("both", "pos", "rot"),
                    help="VO noise on both channels (the bench's) or on positions / rotations only")
    ap.add_argument("--oracle", default="none",
                    choices=("none", "a", "alpha", "both", "pose", "smoothing", "smoothing_rot", "smoothing_pos"),
                    help="replace the camera spline's acceleration / angular acceleration / pose (deflection) by "
                         "the truth's; smoothing: noise-free VO smoothed at the noisy VO's GCV lambdas (_rot, _pos: "
                         "that channel's only)")
    ap.add_argument("--simex", type=int, default=0, help="SIMEX replicas (prototype rows; 0: off)")
    ap.add_argument("--simex-kinds", default="est,true,boot",
                    help="est: SIMEX from the VO, estimated sigmas; true: the truth's sigmas; "
                         "boot: from the fitted spline")
    ap.add_argument("--rot-factor", type=float, default=1.0,
                    help="multiply the rotation channel's GCV smoothing weight (noisy VO; 1: as the solver does)")
    ap.add_argument("--pos-factor", type=float, default=1.0, help="the same for the position channel")
    ap.add_argument("--out", type=Path, default=None, help="folder for rows.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    rig = load_rig()
    model = ExactSpringModel(rig, damping=True)
    config = json.loads(args.config)
    rows = []
    print("| noise % | seed | s_est/s_true - 1 | sigma_s | err_G [deg] | sigma_G | beta(a) | relvar(a) "
          "| beta(alpha) | relvar(alpha) | s/solve |\n|---|---|---|---|---|---|---|---|---|---|---|", flush=True)
    for noise in (float(n) for n in args.noise.split(",")):
        for seed in (int(s) for s in args.seeds.split(",")):
            r = run_case(rig, model, seed, noise, args.seconds, config, args.channel, args.oracle, args.simex,
                         tuple(args.simex_kinds.split(",")), args.rot_factor,
                         args.pos_factor)
            rows.append(r)
            print(f"| {noise:g} | {seed} | {r['signed_s']:+.2%} | {r['sigma_s']:.2%} | {r['err_G']:.2f} "
                  f"| {r['sigma_G']:.2f} | {r['beta_a']:.4f} | {r['relvar_a']:.4f} | {r['beta_alpha']:.4f} "
                  f"| {r['relvar_alpha']:.4f} | {r['wall_s']:.0f} |", flush=True)
            for name in ("simex_est", "simex_true", "simex_boot"):
                if name in r:
                    x = r[name]
                    print(f"  {name}: {x['signed_s']:+.2%} (bias {x['log_scale_bias']:+.2%} +- {x['bias_se']:.2%}, "
                          f"sigmas {x.get('sigmas')})", flush=True)
    for noise in sorted({r["noise_pct"] for r in rows}):
        rr = [r for r in rows if r["noise_pct"] == noise]
        print(f"noise {noise:g} %: signed scale error {_mean_se([r['signed_s'] for r in rr])}, err_G mean "
              f"{np.mean([r['err_G'] for r in rr]):.2f} deg, beta(a) - 1 {_mean_se([r['beta_a'] - 1 for r in rr])}, "
              f"n = {len(rr)}")
        for name in ("simex_est", "simex_true", "simex_boot", "noise_bias"):
            if name in rr[0]:
                print(f"  {name}: signed scale error {_mean_se([r[name]['signed_s'] for r in rr])}")
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "rows.json").write_text(json.dumps(rows, indent=1, default=float))


if __name__ == "__main__":
    main()
