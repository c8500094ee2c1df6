"""Benchmark: the Cramer-Rao bound against the estimator's spread over seeded VO noise draws.

Run: ``python benchmarks/bench_plan_mc.py [--draws 30] [--seconds 10] [--noise 3] [--bases smooth handheld]
[--full-config]``.

For each base (pattern C, seed 1, default rig, exact damped spring model): one simulated
recording; ``--draws`` VO noise draws on its camera (the bench's ``make_vo``: noise level p % of
the swing, a random Sim(3) per draw, no outliers), each solved by the estimator
(``SpringProblem``, default config but ``knot_systematic`` and ``consistency_check`` off: they
change the reported sigmas and the verdict, not the estimate). Printed: the bound of the case
(``springgraph.bench_sim.case_bound``: the same base, noise and the solve's knot spacing), the
spread of the estimates (std of ``log s_est / s_true``; RMS of the gravity error angle, to
compare with ``sqrt(trace)`` of the tilt covariance of the bound), their mean (bias), and the
median reported sigma. ``--full-config`` solves with the default config as a user gets it (knot-systematic
re-solves and consistency checks on) and also prints the calibration: how often the truth is inside 3 reported
sigmas (scale, gravity, both), how many results are ``reliable``, and what the reported sigmas are made of (the
statistical marginal, the knot-spacing term, an ambiguous-mode term), each against the bound.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--draws", type=int, default=30)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--noise", type=float, default=3.0, help="bench noise level [%%]")
    ap.add_argument("--bases", nargs="+", default=["smooth", "handheld"], choices=["smooth", "handheld"])
    ap.add_argument("--full-config", action="store_true", help="the default SolveConfig: systematic terms and checks on")
    args = ap.parse_args()

    import numpy as np
    import torch

    from springgraph.bench_sim import case_bound, make_vo
    from springgraph.estimator import SolveConfig, SpringProblem
    from springgraph.metrics import gravity_error_deg
    from springgraph.models.exact import ExactSpringModel
    from springgraph.motion import make_base_motion
    from springgraph.pose_jitter import swing_rms
    from springgraph.rig import load_rig
    from springgraph.simulator import simulate

    torch.set_num_threads(1)
    rig = load_rig()
    model = ExactSpringModel(rig, damping=True)
    cfg = SolveConfig() if args.full_config else SolveConfig(knot_systematic=False, consistency_check=False)
    print(f"{args.draws} draws, {args.seconds:g} s, pattern C seed 1, noise {args.noise:g} % of the swing, 30 Hz VO")
    for base in args.bases:
        hh = 1.0 if base == "handheld" else 0.0
        motion = make_base_motion("C", args.seconds, 1, handheld=hh)
        sim = simulate(rig, "C", seconds=args.seconds, seed=1, rate_hz=360.0, handheld=hh, base_motion=motion)
        cam = sim.camera.subset(np.arange(0, len(sim.camera), 12))
        swing = swing_rms(sim.arrays["e"])
        ls_err, g_err, s_rel_sig, g_sig, crb, knots = [], [], [], [], None, float('nan')
        stat_s, stat_g, covered_s, covered_g, reliable = [], [], [], [], []
        t0 = time.perf_counter()
        for k in range(args.draws):
            vo, truth = make_vo(cam, swing, args.noise, 0.0, np.random.default_rng([16, k]))
            res = SpringProblem(vo, model, cfg).solve()
            ls_err.append(math.log(res.scale / truth["scale"]))
            g_err.append(gravity_error_deg(truth["gravity_vo"], res.gravity_vo))
            s_rel_sig.append(res.scale_sigma / res.scale)
            g_sig.append(res.gravity_sigma_deg)
            knot = res.info.get("knot_systematic", {})
            mode = res.info.get("consistency", {}).get("gravity_mode", {})
            stat_s.append(knot.get("scale_sigma_stat", res.scale_sigma) / res.scale)
            stat_g.append(knot.get("gravity_sigma_stat_deg", res.gravity_sigma_deg))
            covered_s.append(abs(res.scale / truth["scale"] - 1) <= 3 * res.scale_sigma / res.scale)
            covered_g.append(g_err[-1] <= 3 * res.gravity_sigma_deg)
            reliable.append(res.reliable)
            if args.full_config:
                print(f"  draw {k}: err_s {100 * (res.scale / truth['scale'] - 1):+.2f} % sigma "
                      f"{100 * s_rel_sig[-1]:.2f} % (stat {100 * stat_s[-1]:.2f} %); err_G {g_err[-1]:.2f} deg sigma "
                      f"{g_sig[-1]:.2f} (stat {stat_g[-1]:.2f}; mode widened {not mode.get('passed', True)}); "
                      f"reliable {res.reliable}", flush=True)
            if crb is None:
                crb = case_bound(rig, None, motion, args.seconds, 30.0, truth, res, cfg)
                knots = res.knot_spacing
        ls_err, g_err = np.array(ls_err), np.array(g_err)
        tilt_rms_bound = math.sqrt(sum(s * s for s in crb.tilt_sigmas_deg))  # sqrt(trace) of the tilt covariance
        print(f"\n{base} (solve knots {knots:.3g} s, {time.perf_counter() - t0:.0f} s for {args.draws} solves):")
        print(f"  scale:   bound {100 * crb.sigma_scale_rel:.3g} %, spread {100 * ls_err.std(ddof=1):.3g} % "
              f"({ls_err.std(ddof=1) / crb.sigma_scale_rel:.2f}x), mean {100 * ls_err.mean():+.3g} % "
              f"({ls_err.mean() / crb.sigma_scale_rel:+.2f} bound sigmas), median reported {100 * np.median(s_rel_sig):.3g} %")
        print(f"  gravity: bound sqrt(trace) {tilt_rms_bound:.3g} deg (worst axis {crb.sigma_gravity_deg:.3g}), "
              f"RMS error {math.sqrt(np.mean(g_err ** 2)):.3g} deg "
              f"({math.sqrt(np.mean(g_err ** 2)) / tilt_rms_bound:.2f}x; median {np.median(g_err):.3g}, max "
              f"{g_err.max():.3g} deg), median reported {np.median(g_sig):.3g} deg")
        if args.full_config:
            n = args.draws
            both = sum(a and b for a, b in zip(covered_s, covered_g))
            print(f"  calibration: truth inside 3 reported sigmas: scale {sum(covered_s)}/{n}, gravity "
                  f"{sum(covered_g)}/{n}, both {both}/{n}; reliable {sum(reliable)}/{n}")
            print(f"  reported sigma / bound (median): scale {np.median(s_rel_sig) / crb.sigma_scale_rel:.2f}x (statistical "
                  f"part {np.median(stat_s) / crb.sigma_scale_rel:.2f}x), gravity {np.median(g_sig) / crb.sigma_gravity_deg:.2f}x "
                  f"(statistical part {np.median(stat_g) / crb.sigma_gravity_deg:.2f}x; worst-axis bound)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
