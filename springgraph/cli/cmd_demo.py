"""``springgraph demo``: simulate the default rig, render a clip, run VO and solve it (thin wrapper).

The demo's stack (torch, GTSAM, pycolmap: ~3 s to import) is imported after the
output-path check, so a bad ``--out`` fails at once.
"""

from __future__ import annotations

import argparse

from springgraph.cli.exit_codes import EXIT_OK, EXIT_UNRELIABLE
from springgraph.cli.options import add_overwrite_argument, add_rerun_argument
from springgraph.demo_settings import DemoSettings
from springgraph.outputs import check_output_dir, check_rerun_output


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = DemoSettings()
    parser.add_argument("--out", default="springgraph_demo", metavar="DIR", help="output folder (default %(default)s)")
    parser.add_argument("--seed", type=int, default=d.seed, help="simulation and render seed (default %(default)s)")
    parser.add_argument("--pattern", default=d.pattern, choices=list("ABCD"), help="base motion pattern")
    parser.add_argument("--seconds", type=float, default=d.seconds, help="clip length [s] (default %(default)s)")
    parser.add_argument("--vo", default=d.vo_method, choices=["colmap", "klt", "klt_ba"], help="VO method (default %(default)s)")
    parser.add_argument("--rig", default=None, metavar="RIG.yaml", help="rig config (default: the shipped rig.yaml)")
    parser.add_argument("--model", default=None, metavar="MODEL.pt", help="spring model (default: the shipped DFN)")
    parser.add_argument("--quiet", "-q", "--no-progress", dest="quiet", action="store_true",
                        help="no progress output (stderr); on a terminal bars, otherwise one line per stage")
    parser.add_argument("--strict", action="store_true",
                        help=f"exit with status {EXIT_UNRELIABLE} when the result is reliable: false")
    add_rerun_argument(parser)
    add_overwrite_argument(parser)


def run(args: argparse.Namespace) -> int:
    check_output_dir(args.out, args.overwrite, inputs=[args.rig, args.model])  # before any load or compute
    check_rerun_output(args.rerun, args.overwrite, args.out, inputs=[args.rig, args.model])
    from springgraph.demo import run_demo  # lazy import: after the output check (module docstring)
    from springgraph.pipeline import format_sigma  # lazy import: after the output check (module docstring)

    settings = DemoSettings(pattern=args.pattern, seconds=args.seconds, seed=args.seed, vo_method=args.vo)
    report = run_demo(args.out, settings, rig_path=args.rig, model_path=args.model, progress=not args.quiet,
                      overwrite=args.overwrite, rerun_path=args.rerun)
    m, r = report.metrics, report.result
    print("springgraph demo: default rig, pattern {p}, {s:g} s, seed {seed}, VO {vo}".format(
        p=settings.pattern, s=settings.seconds, seed=settings.seed, vo=settings.vo_method))
    if not r.get("reliable", True):
        print("  UNRELIABLE RESULT (reliable: false): the estimator's consistency checks failed (warnings below)")
    print(f"  scale       {r['scale']:.5g} +- {format_sigma(r['scale_sigma'])} m/VO unit (truth {m['scale_gt']:.5g})")
    print(f"  err_s       {m['err_s']:.4f}  (|s_gt - s| / s_gt)")
    print(f"  err_G       {m['err_G_deg']:.3f} deg  (reported sigma {format_sigma(r['gravity_sigma_deg'])} deg)")
    print(f"  APE base    {m['ape_base_m']['rmse']:.4f} m RMSE (4-DoF aligned)")
    print(f"  APE camera  {m['ape_camera_m']['rmse']:.4f} m RMSE (4-DoF aligned)")
    for w in r["warnings"] + report.warnings:
        print(f"  warning: {w}")
    for line in report.advice:
        print(f"  {line}")
    print("  time        " + ", ".join(f"{k} {v:.1f} s" for k, v in report.timings.items()))
    print(f"  outputs     {report.paths['result']}, plots {report.paths.get('trajectories.png', '-')}, "
          f"{report.paths.get('residuals.png', '-')}")
    if "rerun" in report.paths:
        print(f"  rerun       {report.paths['rerun']} (open it with: rerun {report.paths['rerun']})")
    return EXIT_UNRELIABLE if args.strict and not r.get("reliable", True) else EXIT_OK
