"""Benchmark: the Cramer-Rao bound of recording plans (``springgraph plan``), timing and values.

Run: ``python benchmarks/bench_plan.py [--seconds 10 30] [--noise 3 5 10] [--no-cli]``.

1. Timing of :func:`springgraph.planning.plan_bound` (the bound alone) and of
   :func:`springgraph.planning.what_if` (the bound and its what-if table, what ``springgraph
   plan`` prints) for hand-held plans of each length (30 Hz VO, 0.5 mm / 0.05 deg), and the
   wall time of the ``springgraph plan`` command (process start included) at the longest
   length (target: <= 30 s for a 30 s plan on 2 cores).
2. The bound for the smooth and the hand-held base (default rig, pattern C, seed 1, 30 Hz, the
   default knot spacing, quintic base spline, no jerk prior) at the bench's noise levels: level p is per-axis noise
   ``p/100 RMS|e| / sqrt(3)`` on rotation and position, ``e`` the spring deflection minus its
   mean (``springgraph.bench_sim``), so the mm / deg differ per base; both are printed.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, nargs="+", default=[10.0, 30.0])
    ap.add_argument("--noise", type=float, nargs="+", default=[3.0, 5.0, 10.0], help="bench noise levels [%%]")
    ap.add_argument("--no-cli", action="store_true", help="skip the timing of the springgraph plan command")
    args = ap.parse_args()

    from springgraph.planning import RecordingPlan, plan_bound, what_if
    from springgraph.planning.bound import bound_from_fisher, knot_spacing_of, swing_rms
    from springgraph.planning.plan import linearise_plan
    from springgraph.planning.sensitivity import fisher_information
    from springgraph.rig import load_rig

    rig = load_rig()
    print("1. timing (hand-held, pattern C, 30 Hz, 0.5 mm / 0.05 deg; 1 thread)")
    for T in args.seconds:
        plan = RecordingPlan(rig, base="handheld", seconds=T, fps=30.0, vo_noise_mm=0.5, vo_noise_deg=0.05)
        t0 = time.perf_counter()
        b = plan_bound(plan)
        t1 = time.perf_counter()
        _, rows = what_if(plan)
        t2 = time.perf_counter()
        print(f"  {T:g} s plan: bound {t1 - t0:.2f} s, bound + what-if table {t2 - t1:.2f} s "
              f"({b.n_frames} frames, {b.n_knots} knots): sigma_s/s {100 * b.sigma_scale_rel:.3g} %, "
              f"sigma_G {b.sigma_gravity_deg:.3g} deg")
    if not args.no_cli:
        T = max(args.seconds)
        cmd = [sys.executable, "-m", "springgraph.cli.main", "plan", "--base", "handheld", "--seconds", f"{T:g}",
               "--fps", "30", "--vo-noise", "0.5", "0.05"]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        print(f"  springgraph plan --seconds {T:g} (with the what-if table): {time.perf_counter() - t0:.2f} s wall "
              f"(target <= 30 s for 30 s on 2 cores)")

    print("\n2. bound at the bench's noise levels (pattern C, seed 1, 30 Hz, default knots, order 6, no jerk prior)")
    print(f"  {'base':<9} {'T [s]':>5} {'noise':>6} {'VO mm':>7} {'VO deg':>7} {'sigma_s/s':>10} {'sigma_G':>10}")
    for base in ("smooth", "handheld"):
        for T in args.seconds:
            plan = RecordingPlan(rig, base=base, seconds=T, fps=30.0)
            lin = linearise_plan(plan)
            n_s = lin.steps_per_frame(plan.fps)
            rot, trans = swing_rms(lin, plan.n_frames, n_s)
            knot_dt = knot_spacing_of(plan)
            # Fisher at level 1 %; at level p the data information is 1 / p^2 of it
            s1_r, s1_p = 0.01 * rot / math.sqrt(3), 0.01 * trans / math.sqrt(3)
            fd = fisher_information(lin.jac, lin.r_c, n_s, plan.n_frames, knot_dt, s1_r, s1_p,
                                    order=plan.base_order)[plan.n_frames]
            for p in args.noise:
                noisy = plan.replace(vo_noise_mm=1e3 * p * s1_p, vo_noise_deg=math.degrees(p * s1_r))
                b = bound_from_fisher(noisy, fd, knot_dt, (rot, trans), data_weight=1.0 / p ** 2)
                print(f"  {base:<9} {T:>5g} {p:>5g}% {noisy.vo_noise_mm:>7.3f} {noisy.vo_noise_deg:>7.4f} "
                      f"{100 * b.sigma_scale_rel:>9.3g}% {b.sigma_gravity_deg:>6.3g} deg")
    return 0


if __name__ == "__main__":
    sys.exit(main())
