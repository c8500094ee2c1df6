"""``springgraph plan``: predict the scale and gravity accuracy of a recording before making it.

A thin wrapper over :func:`springgraph.planning.what_if` (the Cramer-Rao bound of the plan and
of the same plan 2x longer, at 2x the frame rate, with 2x the excitation and half the VO
noise; docs/planning.md). Prints the bound and the table, or with ``--json`` one JSON object
with ``sigma_scale_rel``, ``sigma_gravity_deg``, ``bound`` and ``what_if``.
"""

from __future__ import annotations

import argparse
import math

from springgraph.jsonable import dumps_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rig", default=None, help="rig YAML (default: the shipped rig.yaml)")
    parser.add_argument("--base", required=True, metavar="smooth|handheld|FILE",
                        help="base motion: smooth (seeded 0.2-1.3 Hz multi-sine), handheld (the same with "
                             "footfalls, taps and stop-and-go) or a TUM/EuRoC trajectory file to replay")
    parser.add_argument("--pattern", default="C", choices=["A", "B", "C", "D"],
                        help="simulated base pattern: A translation, B rotation, C translation + vertical "
                             "(default), D rotation + vertical")
    parser.add_argument("--seconds", type=float, required=True, help="recording length [s]")
    parser.add_argument("--fps", type=float, required=True, help="VO frame rate [Hz]")
    parser.add_argument("--vo-noise", nargs=2, type=float, required=True, metavar=("MM", "DEG"),
                        help="VO noise per axis: position [mm] and rotation [deg] (1 sigma)")
    parser.add_argument("--intensity", type=float, default=1.0, help="amplitude scale of a simulated base (default 1)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the simulated base motion (default 1)")
    parser.add_argument("--knot-spacing", type=float, default=None, metavar="S",
                        help="base spline knot spacing of the nuisance [s] (default: 0.30 / the rig's lowest "
                             "mode, as the estimator)")
    parser.add_argument("--base-order", type=int, default=6,
                        help="order of the base spline nuisance: 6 quintic (default, as the estimator), 4 cubic")
    parser.add_argument("--jerk-psd", nargs=2, type=float, default=None, metavar=("TRANS", "ROT"),
                        help="white-noise-on-jerk base prior: PSD translation [m^2/s^5] and rotation "
                             "[rad^2/s^5] (default: none, the knot spacing alone)")
    parser.add_argument("--no-table", action="store_true", help="the bound only, without the what-if table (faster)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the text report")


def _pct(x: float) -> str:
    return f"{100 * x:.3g} %" if math.isfinite(x) else "not determined"


def _deg(x: float) -> str:
    return f"{x:.3g} deg" if math.isfinite(x) else "not determined"


def _gain(x: float) -> str:
    return f"{x:.2f}x" if math.isfinite(x) else "n/a"


def format_report(bound, rows) -> str:
    """The text report of a :class:`~springgraph.planning.PlanBound` and its what-if rows."""
    p = bound.plan
    pct = bound.vo_noise_pct_of_swing
    prior = ("no jerk prior" if not p["jerk_psd"] else
             f"jerk prior {p['jerk_psd'][0]:g} m^2/s^5, {p['jerk_psd'][1]:g} rad^2/s^5")
    base = p["base"] if p["base"] not in ("smooth", "handheld") else (
        f"{p['base']} (pattern {p['pattern']}, seed {p['seed']}, intensity {p['intensity']:g})")
    lines = [
        f"plan: rig {p['rig']}, base {base}, {p['seconds']:g} s of VO at {p['fps']:g} Hz, noise "
        f"{p['vo_noise_mm']:g} mm / {p['vo_noise_deg']:g} deg per axis",
        f"swing (RMS about its mean): {bound.swing_rms_deg:.3g} deg / {bound.swing_rms_mm:.3g} mm; the VO noise is "
        f"{pct['rotation']:.3g} % / {pct['translation']:.3g} % of it",
        f"base nuisance: spline of order {p['base_order']}, knots every {bound.knot_spacing_s:.3g} s ({bound.n_knots} controls), {prior}",
        f"predicted (Cramer-Rao bound): sigma_s / s = {_pct(bound.sigma_scale_rel)}, "
        f"sigma_G = {_deg(bound.sigma_gravity_deg)}",
    ]
    if rows:
        lines += ["", "what changes them most (gain = old sigma / new sigma):",
                  f"  {'change':<32} {'sigma_s/s':>12} {'sigma_G':>12} {'scale gain':>11} {'gravity gain':>13}"]
        for r in rows:
            if r.note and not math.isfinite(r.sigma_scale_rel):  # not applicable to this plan
                lines.append(f"  {r.change:<32} {'n/a':>12} {'n/a':>12} {'':>11} {'':>13}  ({r.note})")
                continue
            lines.append(f"  {r.change:<32} {_pct(r.sigma_scale_rel):>12} {_deg(r.sigma_gravity_deg):>12} "
                         f"{_gain(r.scale_gain):>11} {_gain(r.gravity_gain):>13}" + (f"  ({r.note})" if r.note else ""))
    lines.append(f"({bound.seconds_compute:.1f} s; a lower bound for an unbiased estimator with this base model, "
                 "docs/planning.md)")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    # lazy import: `springgraph plan --help` and argument errors without loading the physics and scipy
    from springgraph.planning import RecordingPlan, plan_bound, what_if
    # lazy import: with the planning library (see above)
    from springgraph.rig import load_rig

    plan = RecordingPlan(
        rig=load_rig(args.rig), base=args.base, pattern=args.pattern, seconds=args.seconds, fps=args.fps,
        vo_noise_mm=args.vo_noise[0], vo_noise_deg=args.vo_noise[1], intensity=args.intensity, seed=args.seed,
        knot_spacing=args.knot_spacing, base_order=args.base_order, jerk_psd=tuple(args.jerk_psd) if args.jerk_psd else None,
    )
    if args.no_table:
        bound, rows = plan_bound(plan), []
    else:
        bound, rows = what_if(plan)
    if args.json:
        print(dumps_json({"sigma_scale_rel": bound.sigma_scale_rel, "sigma_gravity_deg": bound.sigma_gravity_deg,
                          "bound": bound.to_dict(), "what_if": [r.to_dict() for r in rows]}), end="")
    else:
        print(format_report(bound, rows))
    return 0
