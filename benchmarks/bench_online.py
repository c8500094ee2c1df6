"""Benchmark: the online mode (``springgraph.estimator.online.Stream``) against the batch solve on the same VO.

Run: ``python benchmarks/bench_online.py [--seconds 30] [--noise 3] [--seeds 1 2 3] [--bases smooth handheld]
[--lag 3] [--update-every 2] [--reseed 2] [--reseed-delay 0.5] [--dense-gravity] [--no-batch]``.

Per base (pattern C, default rig, exact damped spring model; ``smooth`` or the simulator's ``handheld``
footfalls) and seed: one simulated recording, its camera at 30 Hz as VO (the bench's ``make_vo``: noise
level p % of the swing, a random Sim(3), no outliers, seeded ``[17, seed]``). The VO noise is printed in
mm / deg (RMS norm of the per-pose noise vector) and in % of the swing. The VO is pushed pose by pose into
a ``Stream`` (default config; ``--dense-gravity``: with E12f); printed every ``--every`` s: scale error and sigma, gravity error and
sigma, the converged flag. Then the real-time factor (VO seconds per wall second in the updates after
the start; the start's batch solve reported apart), the final errors (after ``finish``) next to the
batch ``SpringProblem`` solve's (default config) on the same VO, and the 3-sigma coverage of the
online estimates: final ones over seeds, and every estimate after the start. Everything runs on one
thread (``OMP_NUM_THREADS=1``, ``torch.set_num_threads(1)``).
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
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--noise", type=float, default=3.0, help="bench noise level [%% of the swing]")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--bases", nargs="+", default=["smooth", "handheld"], choices=["smooth", "handheld"])
    ap.add_argument("--lag", type=float, default=3.0)
    ap.add_argument("--update-every", type=float, default=2.0)
    ap.add_argument("--reseed", type=float, default=2.0, help="Stream's reseed (0: no batch re-seeds)")
    ap.add_argument("--reseed-delay", type=float, default=0.5, help="Stream's reseed_delay")
    ap.add_argument("--every", type=float, default=4.0, help="print the estimate every this many VO seconds")
    ap.add_argument("--dense-gravity", action="store_true",
                    help="dense_gravity: true (E12f) in the stream's batches and in the batch solve")
    ap.add_argument("--no-batch", action="store_true", help="skip the batch solves")
    args = ap.parse_args()

    import numpy as np  # lazy import: after the thread settings and --help
    import torch  # lazy import: after the thread settings and --help

    from springgraph.bench_sim import make_vo  # lazy import: after the thread settings and --help
    from springgraph.estimator import SolveConfig, SpringProblem  # lazy import: after the thread settings and --help
    from springgraph.estimator.online import Stream  # lazy import: after the thread settings and --help
    from springgraph.metrics import gravity_error_deg  # lazy import: after the thread settings and --help
    from springgraph.models.exact import ExactSpringModel  # lazy import: after the thread settings and --help
    from springgraph.pose_jitter import swing_rms  # lazy import: after the thread settings and --help
    from springgraph.rig import load_rig  # lazy import: after the thread settings and --help
    from springgraph.simulator import simulate  # lazy import: after the thread settings and --help

    torch.set_num_threads(1)
    config = SolveConfig(dense_gravity=args.dense_gravity)
    rig = load_rig()
    model = ExactSpringModel(rig, damping=True)
    print(f"online mode: {args.seconds:g} s, pattern C, 30 Hz VO, noise {args.noise:g} % of the swing, lag "
          f"{args.lag:g} s, update every {args.update_every:g} s, seeds {args.seeds}, dense_gravity {args.dense_gravity}", flush=True)
    for base in args.bases:
        hh = 1.0 if base == "handheld" else 0.0
        finals, all_cov_s, all_cov_g, rtfs = [], [], [], []
        for seed in args.seeds:
            sim = simulate(rig, "C", seconds=args.seconds, seed=seed, handheld=hh)
            cam = sim.camera.subset(np.arange(0, len(sim.camera), 12))
            swing = swing_rms(sim.arrays["e"])
            vo, truth = make_vo(cam, swing, args.noise, 0.0, np.random.default_rng([17, seed]))
            n_rot = math.degrees(math.sqrt(3) * truth["sigma_rot"])
            n_tr = 1e3 * math.sqrt(3) * truth["sigma_trans"]
            print(f"\n{base}, seed {seed}: swing RMS {1e3 * swing[1]:.2f} mm, {math.degrees(swing[0]):.3f} deg; VO noise "
                  f"{n_tr:.3f} mm, {n_rot:.4f} deg (RMS norm) = {args.noise:g} % of the swing", flush=True)
            stream = Stream(model, config, lag=args.lag, update_every=args.update_every, reseed=args.reseed,
                            reseed_delay=args.reseed_delay)
            next_print = 0.0
            print("   t [s]   err_s %  sigma %   err_G deg  sigma deg  converged")
            for t, T in zip(vo.t, vo.T):
                stream.push(t, T)
                if stream.history and stream.history[-1].t == t and t >= next_print:
                    e = stream.history[-1]
                    print(f"  {t:6.2f}  {100 * (e.scale / truth['scale'] - 1):+7.2f}  {100 * e.scale_sigma / e.scale:7.2f}"
                          f"  {gravity_error_deg(truth['gravity_vo'], e.gravity_vo):9.2f}  {e.gravity_sigma_deg:9.2f}"
                          f"  {e.converged}", flush=True)
                    next_print = t + args.every - 1e-6
            rtf = stream.realtime_factor
            e = stream.finish()
            err_s, err_g = e.scale / truth["scale"] - 1, gravity_error_deg(truth["gravity_vo"], e.gravity_vo)
            rtfs.append(rtf)
            for h in stream.history:
                all_cov_s.append(abs(h.scale / truth["scale"] - 1) <= 3 * h.scale_sigma / h.scale)
                all_cov_g.append(gravity_error_deg(truth["gravity_vo"], h.gravity_vo) <= 3 * h.gravity_sigma_deg)
            print(f"  final {e.t:.2f} s: err_s {100 * err_s:+.2f} % sigma {100 * e.scale_sigma / e.scale:.2f} % (stat "
                  f"{100 * e.scale_sigma_stat / e.scale:.2f} %), err_G {err_g:.2f} deg sigma {e.gravity_sigma_deg:.2f} "
                  f"(stat {e.gravity_sigma_stat_deg:.2f}), converged {e.converged}, reliable {e.reliable}")
            print(f"  real time: start {stream.seconds_startup:.1f} s wall at {stream.t_started:.1f} s of VO, then "
                  f"{stream.seconds_online:.1f} s wall for the rest: {rtf:.2f}x real time (of which "
                  f"{stream.seconds_waiting:.1f} s waiting for re-seeds, which VO arriving in real time would not "
                  f"wait for where a batch takes less wall time than its delay)", flush=True)
            for r in stream.reseeds:
                if r["installed"]:
                    budget = r["t_installed"] - r["t_end"]
                    print(f"  re-seed: {r['span']:.1f} s of VO, batch {r['batch_seconds']:.1f} s wall against "
                          f"{budget:.1f} s of VO until its install ({r['batch_seconds'] / max(budget, 1e-9):.2f}x; below "
                          f"0.5x keeps 2x real time), err_s {100 * (r['scale'] / truth['scale'] - 1):+.2f} %, err_G "
                          f"{gravity_error_deg(truth['gravity_vo'], np.asarray(r['gravity_vo'])):.2f} deg", flush=True)
                else:
                    print(f"  re-seed of {r['span']:.1f} s failed: {r['error']}", flush=True)
            row = dict(err_s=err_s, err_g=err_g, cov_s=abs(err_s) <= 3 * e.scale_sigma / e.scale,
                       cov_g=err_g <= 3 * e.gravity_sigma_deg)
            if not args.no_batch:
                t0 = time.perf_counter()
                res = SpringProblem(vo, model, config).solve()
                b_s, b_g = res.scale / truth["scale"] - 1, gravity_error_deg(truth["gravity_vo"], res.gravity_vo)
                row.update(batch_s=b_s, batch_g=b_g)
                print(f"  batch ({time.perf_counter() - t0:.0f} s): err_s {100 * b_s:+.2f} % sigma "
                      f"{100 * res.scale_sigma / res.scale:.2f} %, err_G {b_g:.2f} deg sigma {res.gravity_sigma_deg:.2f}, "
                      f"reliable {res.reliable}; online / batch error: scale {abs(err_s) / max(abs(b_s), 1e-12):.2f}x, "
                      f"gravity {err_g / max(b_g, 1e-12):.2f}x", flush=True)
            finals.append(row)
        print(f"\n{base} summary over seeds {args.seeds}: real time {min(rtfs):.2f}-{max(rtfs):.2f}x; final 3-sigma coverage "
              f"scale {sum(r['cov_s'] for r in finals)}/{len(finals)}, gravity {sum(r['cov_g'] for r in finals)}/"
              f"{len(finals)}; every estimate: scale {100 * np.mean(all_cov_s):.0f} %, gravity "
              f"{100 * np.mean(all_cov_g):.0f} % ({len(all_cov_s)} estimates)")
        if not args.no_batch:
            rs = [abs(r["err_s"]) / max(abs(r["batch_s"]), 1e-12) for r in finals]
            rg = [r["err_g"] / max(r["batch_g"], 1e-12) for r in finals]
            print(f"  online / batch error after {args.seconds:g} s: scale {', '.join(f'{x:.2f}' for x in rs)}; "
                  f"gravity {', '.join(f'{x:.2f}' for x in rg)} (must-show: <= 1.5)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
