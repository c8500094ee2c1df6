"""``springgraph evaluate``: APE/RPE of an estimated trajectory against a reference (thin wrapper)."""

from __future__ import annotations

import argparse
import contextlib

from springgraph.atomic import atomic_output_file
from springgraph.cli.options import add_overwrite_argument
from springgraph.errors import OutputPathError
from springgraph.evaluate import evaluate_files
from springgraph.jsonable import dumps_json
from springgraph.outputs import check_output_file
from springgraph.plots import render_pngs_or_warn, trajectory_figure
from springgraph.ranges import Range, check_range


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ref", required=True, help="reference trajectory (TUM or EuRoC CSV)")
    parser.add_argument("--est", required=True, help="estimated trajectory (TUM or EuRoC CSV)")
    parser.add_argument("--align", choices=["se3", "sim3", "4dof", "none"], default="se3", help="alignment (default se3)")
    parser.add_argument("--t_max_diff", type=float, default=0.01, help="max stamp difference for matching, s (0.01)")
    parser.add_argument("--t_offset", type=float, default=0.0, help="offset added to estimate stamps, s (0)")
    parser.add_argument("--delta", type=float, default=1.0, help="RPE delta (1.0)")
    parser.add_argument("--delta_unit", choices=["s", "m", "f"], default="s", help="RPE delta unit: s, m (path) or f (frames)")
    parser.add_argument("--all_pairs", action="store_true", help="RPE over all pairs instead of consecutive ones")
    parser.add_argument("--save_json", metavar="OUT.json", help="write the result as JSON")
    parser.add_argument("--plot", metavar="OUT.png", help="write an X-Z / X-Y trajectory plot")
    add_overwrite_argument(parser, "--save_json / --plot file")


def run(args: argparse.Namespace) -> int:
    check_range(args.t_max_diff, Range(0.0, None, lo_open=True, unit="s"), "--t_max_diff")  # before anything is read
    check_range(args.delta, Range(0.0, None, lo_open=True, unit=args.delta_unit), "--delta")
    outputs = [p for p in (args.save_json, args.plot) if p]  # checked before anything is read
    checked = [check_output_file(p, args.overwrite, inputs=[args.ref, args.est]) for p in outputs]
    if len(set(checked)) < len(checked):
        raise OutputPathError(f"--save_json and --plot name the same file {args.plot}")
    result = evaluate_files(
        args.ref,
        args.est,
        align=args.align,
        t_max_diff=args.t_max_diff,
        t_offset=args.t_offset,
        delta=args.delta,
        delta_unit=args.delta_unit,
        all_pairs=args.all_pairs,
    )
    # Prepare everything before writing, so a failure leaves no output behind; a failed plot is
    # reported and leaves the JSON result in place.
    json_text = dumps_json(result.to_dict()) if args.save_json else None
    png, warnings = None, []
    if args.plot:
        pngs, warnings = render_pngs_or_warn({args.plot: lambda: trajectory_figure(
            {"reference": result.ref_matched, f"estimate ({result.alignment.mode.value})": result.est_aligned},
            title=f"APE rmse {result.ape.trans.rmse:.4g} m",
        )})
        png = pngs.get(args.plot)
    with (_maybe(atomic_output_file, args.save_json) as tmp_json,
          _maybe(atomic_output_file, args.plot if png is not None else None) as tmp_png):
        if tmp_json is not None:
            tmp_json.write_text(json_text, encoding="utf-8")
        if tmp_png is not None:
            tmp_png.write_bytes(png)
    print(result.table())
    for w in warnings:
        print(f"warning: {w}")
    return 0


def _maybe(ctx, path):
    return ctx(path) if path else contextlib.nullcontext(None)
