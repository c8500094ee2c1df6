"""``springgraph discover``: find the physical effects a rig model is missing.

Thin wrapper over :func:`springgraph.discovery.workflow.discover` and
:func:`springgraph.discovery.report.write_report`. The discovery stack (SciPy, matplotlib:
~1.4 s to import) is imported after the output-path check, so a bad ``--out`` fails at once.
"""

from __future__ import annotations

import argparse
import sys

from springgraph.cli.options import add_overwrite_argument
from springgraph.config import config_from_mapping
from springgraph.discovery.effects import LIBRARY
from springgraph.errors import ConfigError
from springgraph.outputs import check_output_dir
from springgraph.progress import Progress


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--train", nargs="+", required=True, metavar="DIR",
                        help="training recordings (folders with base.tum and camera.tum)")
    parser.add_argument("--test", nargs="+", required=True, metavar="DIR",
                        help="held-out recordings used to score candidate effects")
    parser.add_argument("--rig", default=None, help="rig YAML of the starting model (default: the shipped rig.yaml)")
    parser.add_argument("--out", required=True, help="output folder (report.json, report.md, plots, rig.yaml)")
    parser.add_argument("--effects", nargs="+", default=None, metavar="NAME",
                        help=f"restrict the candidate library to these effects ({', '.join(LIBRARY)}; "
                             "space- or comma-separated)")
    parser.add_argument("--knot-dt", type=float, default=None, help="spline knot spacing for differentiation, s")
    parser.add_argument("--cutoff-hz", type=float, default=None, help="comparison band upper edge, Hz")
    parser.add_argument("--alpha", type=float, default=None, help="gate significance level (default 0.05)")
    parser.add_argument("--max-steps", type=int, default=None, help="stop after this many accepted effects")
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")
    parser.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    parser.add_argument("--quiet", "-q", "--no-progress", dest="quiet", action="store_true",
                        help="no progress output (stderr); on a terminal bars, otherwise one line per stage")
    add_overwrite_argument(parser)


def effect_names(items: list[str]) -> list[str]:
    """``--effects`` values (space- or comma-separated) as effect names; :class:`ConfigError` listing the
    known effects on an unknown one."""
    names = [n.strip() for item in items for n in item.split(",") if n.strip()]
    unknown = [n for n in names if n not in LIBRARY]
    if unknown or not names:
        raise ConfigError(f"--effects: unknown effect(s) {', '.join(map(repr, unknown)) or '(none given)'}; "
                          f"known effects: {', '.join(LIBRARY)}")
    return names


def workflow_options(args: argparse.Namespace) -> dict:
    """The :class:`WorkflowConfig` mapping the command-line options give (defaults for the rest)."""
    kinematics = {k: v for k, v in (("knot_dt", args.knot_dt), ("cutoff_hz", args.cutoff_hz)) if v is not None}
    gates = {"seed": args.seed, **({"alpha": args.alpha} if args.alpha is not None else {})}
    options: dict = {"kinematics": kinematics, "gates": gates}
    if args.effects:
        options["library"] = effect_names(args.effects)
    if args.max_steps is not None:
        options["max_steps"] = args.max_steps
    return options


def run(args: argparse.Namespace) -> int:
    # the output folder first, before any compute (docs/architecture.md, "All-or-nothing output")
    check_output_dir(args.out, args.overwrite, inputs=[*args.train, *args.test, args.rig])
    from springgraph.discovery.report import write_report  # lazy import: after the output check (module docstring)
    from springgraph.discovery.workflow import (  # lazy import: after the output check (module docstring)
        WorkflowConfig, discover_dirs)
    from springgraph.rig import load_rig  # lazy import: after the output check (module docstring)

    cfg = config_from_mapping(WorkflowConfig, workflow_options(args), "springgraph discover")
    rig = load_rig(args.rig)
    progress = Progress.off() if args.quiet else Progress()
    result = discover_dirs(args.train, args.test, rig, cfg, progress)
    with progress.stage("discover: report" + ("" if args.no_plots else " and plots")):
        report = write_report(result, args.out, plots=not args.no_plots, overwrite=args.overwrite)
    for w in report["warnings"]:
        print(f"warning: {w}", file=sys.stdout)
    named = ", ".join(result.named) or "none"
    amb = "; ".join("/".join(g) for g in result.ambiguous) or "none"
    unexplained = {True: "yes", False: "no", None: "unknown"}[result.unexplained]
    print(
        f"named: {named}; ambiguous: {amb}; unexplained structure left: {unexplained}; held-out specific-force RMS "
        f"{result.gap['before']:.4f} -> {result.gap['after']:.4f} m/s^2; wrote {args.out}",
        file=sys.stdout,
    )
    return 0
