"""The default base knots against a dense base under a jerk prior whose strength comes from the knot solve
(benchmark and probe, not a solve option; docs/BENCH.md, "A dense base under a jerk prior").

    python benchmarks/bench_dense_base.py --base smooth handheld tests/data/tum_fr1_xyz_12s.txt \\
        tests/data/tum_fr3_walking_xyz_12s.txt --seeds 1,2,3 --noise 3,10 --seconds 10 [--psd-factor F] [--out DIR]

Each case as ``benchmarks/bench_refine.py``: the default rig with its exact damped spring model, pattern C, the
base kind as in ``springgraph bench sim --base`` (the TUM RGB-D windows in tests/data: Sturm et al., IROS 2012,
CC BY 4.0), VO at 30 Hz from camera truth in a random Sim(3) with the bench's noise unit (% of the spring's
swing, printed in mm / deg). Both solves run without the post-solve sigma terms and checks (they do not change
the point estimate):

1. the default solve (base knots from E8: 0.297 s on noisy VO of the default rig);
2. a dense base (``--knots``, default 0.05 s) under the white-noise-on-jerk prior (E7), its PSD per channel
   from the first solve's base: ``q = mean |third difference|^2 / (11/20 h^5)`` at ``h`` = the dense knot
   spacing, over the physics samples' span, times ``--psd-factor``, floored at 1e-2; warm-started from the
   first solve (its scale, gravity and base at the dense control times);
3. with ``--hold-gravity``: the default problem re-solved (same stage one, warm from the first solve) with
   ``G(0)`` held at the dense solve's ``R_w_vo`` by a tight prior (1e-4 rad): the knots' scale given the dense
   base's gravity.

Prints one markdown row per case (signed scale error and gravity error against the reported sigmas, both
solves) and per base and noise the mean absolute errors; writes ``rows.json`` with ``--out``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from springgraph.bench_sim import parse_bases, simulate_vo_case
from springgraph.estimator import SolveConfig, SpringProblem
from springgraph.estimator.dense_gravity import HOLD_SIGMA_RAD, base_jerk_psds
from springgraph.factors import G
from springgraph.factors.priors import gravity_hold
from springgraph.metrics import gravity_error_deg
from springgraph.models.exact import ExactSpringModel
from springgraph.progress import progress_bar
from springgraph.rig import load_rig

QUIET = dict(knot_systematic=False, smoothing_systematic=False, consistency_check=False, information_shares=False)


def run_case(rig, model, kind, seed: int, noise: float, seconds: float, knots: float, psd_factor: float,
             hold_gravity: bool = False) -> dict:
    """Both solves of one case; signed scale errors, gravity errors [deg] and the reported sigmas."""
    sim, vo, truth, _ = simulate_vo_case(rig, seed, seconds, noise, 0.0, handheld=kind.handheld,
                                         base_motion=kind.motion(seconds, seed))
    t0 = time.perf_counter()
    first = SpringProblem(vo, model, SolveConfig(**QUIET))
    res1 = first.solve()
    base = first.base_spline(first.solution)
    q_t, q_r = base_jerk_psds(base, float(first.t_samples[0]), float(first.t_samples[-1]), knots, psd_factor)
    dense = SpringProblem(vo, model, SolveConfig(base_knot_spacing=knots, jerk_psd_trans=q_t, jerk_psd_rot=q_r,
                                                 **QUIET))
    res2 = dense.solve(dense.values_from_base(res1.scale, np.asarray(res1.R_w_vo), base))
    held = None
    if hold_gravity:
        held = first.variant(first.config)
        held.add_factor(gravity_hold(G(0), res2.R_w_vo, HOLD_SIGMA_RAD))
        held = held.solve(first.solution, yaw_reference=np.asarray(res2.R_w_vo))
    s = truth["scale"]

    def score(r) -> dict:
        return dict(s=r.scale / s - 1, sigma_s=r.scale_sigma / r.scale,
                    err_G=gravity_error_deg(truth["gravity_vo"], np.asarray(r.gravity_vo)), sigma_G=r.gravity_sigma_deg)

    return dict(base=kind.label, seed=seed, noise_pct=noise, noise_mm=1e3 * truth["sigma_trans"],
                noise_deg=float(np.degrees(truth["sigma_rot"])), seconds=seconds, psd=[q_t, q_r],
                default=score(res1), dense=score(res2), held=score(held) if held is not None else None,
                wall_s=time.perf_counter() - t0)


def _row(r: dict) -> str:
    cell = lambda x: f"{x['s']:+.2%} / {x['sigma_s']:.2%} | {x['err_G']:.2f} / {x['sigma_G']:.2f}"
    return (f"| {r['base']} | {r['seconds']:g} s | {r['seed']} | {r['noise_pct']:g} ({r['noise_mm']:.2f} / "
            f"{r['noise_deg']:.2f}) | {cell(r['default'])} | {r['psd'][0]:.3g} / {r['psd'][1]:.3g} | "
            f"{cell(r['dense'])} |" + (f" {cell(r['held'])} |" if r["held"] else "") + f" {r['wall_s']:.0f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", nargs="+", default=["smooth"], help="smooth, handheld or TUM / EuRoC files")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--noise", default="3,10", help="VO noise, %% of the swing, comma separated")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--knots", type=float, default=0.05, help="the dense base's knot spacing [s]")
    ap.add_argument("--psd-factor", type=float, default=1.0, help="multiply the PSDs taken from the first solve")
    ap.add_argument("--hold-gravity", action="store_true",
                    help="also re-solve the knots with gravity held at the dense solve's (the knots' scale given it)")
    ap.add_argument("--out", type=Path, default=None, help="folder for rows.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    rig = load_rig()
    model = ExactSpringModel(rig, damping=True)
    cases = [(k, int(sd), float(n)) for k in parse_bases(args.base) for n in args.noise.split(",")
             for sd in args.seeds.split(",")]
    held = " held s / sigma | held err_G / sigma [deg] |" if args.hold_gravity else ""
    print("| base | length | seed | noise % (mm / deg) | default s / sigma | default err_G / sigma [deg] "
          f"| dense PSD trans / rot | dense s / sigma | dense err_G / sigma [deg] |{held} s/case |\n"
          "|---|---|---|---|---|---|---|---|---|---|" + ("---|---|" if held else ""), flush=True)
    rows = []
    for kind, seed, noise in progress_bar(cases, desc="bench dense base", unit="case"):
        rows.append(run_case(rig, model, kind, seed, noise, args.seconds, args.knots, args.psd_factor,
                             args.hold_gravity))
        print(_row(rows[-1]), flush=True)
    for base in dict.fromkeys(r["base"] for r in rows):
        for noise in sorted({r["noise_pct"] for r in rows if r["base"] == base}):
            rr = [r for r in rows if r["base"] == base and r["noise_pct"] == noise]
            m = lambda which, key: np.mean([abs(r[which][key]) for r in rr])
            print(f"{base} {noise:g} %: mean |s| default {m('default', 's'):.2%}, dense {m('dense', 's'):.2%}; "
                  f"mean err_G default {m('default', 'err_G'):.2f}, dense {m('dense', 'err_G'):.2f} deg"
                  + (f"; held: mean |s| {m('held', 's'):.2%}, err_G {m('held', 'err_G'):.2f} deg" if rr[0]["held"] else "")
                  + f"; n = {len(rr)}")
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "rows.json").write_text(json.dumps(rows, indent=1, default=float))


if __name__ == "__main__":
    main()
