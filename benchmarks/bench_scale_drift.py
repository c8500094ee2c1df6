"""Scale drift: the log-scale history (``scale_model: drift``) against a constant scale, on VO whose scale drifts.

    python benchmarks/bench_scale_drift.py [--seconds 30] [--seeds 2] [--drifts 0,0.01] [--noise 0,3] [--handheld 0]

Default rig, exact model, pattern C, 30 Hz VO from camera truth in a random Sim(3) with monocular scale
drift (the metric scale growing by ``d`` every 10 s: ``springgraph.bench_sim.make_vo``), noise in % of the
spring swing (also printed in mm / deg). Each case is one solve with ``scale_model: drift`` and the
default config otherwise: its ``scale`` is the constant model's, ``info.scale_drift`` the history. Printed
per case: the RMS relative error of the constant scale and of the history against the true ``s(t)`` at the
scale knots, the history's 3-sigma coverage of the knots, and the drift test's p-value.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from springgraph.bench_sim import make_vo
from springgraph.estimator import SolveConfig, SpringProblem
from springgraph.models.exact import ExactSpringModel
from springgraph.pose_jitter import swing_rms
from springgraph.progress import progress_bar
from springgraph.rig import load_rig
from springgraph.simulator import simulate


def run_case(rig, model, seconds: float, seed: int, noise: float, drift: float, handheld: float) -> dict:
    """One solve with ``scale_model: drift``; errors against the true scale history at the knots."""
    sim = simulate(rig, "C", seconds=seconds, seed=seed, rate_hz=360.0, handheld=handheld)
    cam = sim.camera.subset(np.arange(0, len(sim.camera), 12))
    vo, truth = make_vo(cam, swing_rms(sim.arrays["e"]), noise, 0.0, np.random.default_rng(seed),
                        scale_drift_per_10s=drift)
    s_t = truth.get("scale_t", np.full(len(vo), truth["scale"]))
    t0 = time.perf_counter()
    res = SpringProblem(vo, model, SolveConfig(scale_model="drift")).solve()
    d = res.info["scale_drift"]
    s_true = np.interp(d["t"], vo.t, s_t)
    hist = np.asarray(d["scale"])
    rel_hist = hist / s_true - 1.0
    rel_const = res.scale / s_true - 1.0
    covered = np.abs(np.log(hist / s_true)) <= 3.0 * np.asarray(d["log_scale_sigma"])
    return dict(seed=seed, noise=noise, drift=drift, rms_const=float(np.sqrt(np.mean(rel_const ** 2))),
                rms_hist=float(np.sqrt(np.mean(rel_hist ** 2))), covered=int(covered.sum()), knots=len(hist),
                sigma_med=float(np.median(d["log_scale_sigma"])), sigma_stat_med=float(np.median(d["log_scale_sigma_stat"])),
                p=float(d["p"]), reliable=bool(res.reliable), seconds=time.perf_counter() - t0,
                noise_mm=1e3 * truth["sigma_trans"] * np.sqrt(3), noise_deg=float(np.degrees(truth["sigma_rot"] * np.sqrt(3))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--drifts", default="0,0.01", help="scale drift per 10 s, comma separated")
    ap.add_argument("--noise", default="0,3", help="VO noise [%% of the swing], comma separated")
    ap.add_argument("--handheld", type=float, default=0.0, help="footfall knob of the simulated base (0: smooth)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    rig = load_rig(None)
    model = ExactSpringModel(rig, damping=True)
    cases = [(float(n), float(d), s) for n in args.noise.split(",") for d in args.drifts.split(",")
             for s in range(1, args.seeds + 1)]
    rows = [run_case(rig, model, args.seconds, s, n, d, args.handheld)
            for n, d, s in progress_bar(cases, desc="bench scale drift", unit="solve")]
    print(f"Scale drift: {'smooth' if args.handheld == 0 else f'hand-held {args.handheld:g}'} base, pattern C, "
          f"{args.seconds:g} s, 30 Hz VO, exact model, default config with scale_model: drift "
          f"(knots every 10 s, prior 1 % per 10 s)\n")
    print("| noise % (mm / deg) | drift per 10 s | seed | RMS err constant | RMS err history | history in 3 sigma "
          "| median sigma (stat) | drift p | reliable | s/solve |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['noise']:g} ({r['noise_mm']:.2f} / {r['noise_deg']:.3f}) | {100 * r['drift']:+g} % | {r['seed']} | "
              f"{100 * r['rms_const']:.2f} % | {100 * r['rms_hist']:.2f} % | {r['covered']}/{r['knots']} | "
              f"{100 * r['sigma_med']:.2f} % ({100 * r['sigma_stat_med']:.2f} %) | {r['p']:.2g} | {r['reliable']} | "
              f"{r['seconds']:.0f} |")


if __name__ == "__main__":
    main()
