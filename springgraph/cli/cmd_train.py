"""``springgraph train REC_DIR [REC_DIR ...] --out model.pt [--config configs/train.yaml] [--seed 0]``.

Thin wrapper over :func:`springgraph.training.pipeline.train_from_recordings`. Training's
stack (torch: ~2 s to import) is imported after the output-path checks, so a bad ``--out``
fails at once.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from springgraph.cli.options import add_overwrite_argument
from springgraph.outputs import check_output_file


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recordings", nargs="+", metavar="REC_DIR",
                        help="recording folders with base.tum + camera.tum (or base.csv + camera.csv, EuRoC)")
    parser.add_argument("--out", required=True, help="model file to write (e.g. model.pt)")
    parser.add_argument("--config", default=None, help="training config YAML (default: built-in, as configs/train.yaml but with D-only inputs; pass configs/train.yaml for the shipped model's D+rate)")
    parser.add_argument("--seed", type=int, default=0, help="seed of split, initialisation and batches (default 0)")
    parser.add_argument("--metrics", default=None, help="metrics JSON path (default: metrics.json next to --out)")
    parser.add_argument("--rig", default=None, help="rig YAML whose fingerprint the model records "
                        "(default: the fingerprint in the recordings' truth.json)")
    parser.add_argument("--compare-direct", action="store_true",
                        help="also train the direct (world-frame target) variant for the metrics table")
    parser.add_argument("--quiet", "-q", "--no-progress", dest="quiet", action="store_true",
                        help="no progress output (stderr); on a terminal bars, otherwise one line per stage")
    add_overwrite_argument(parser, "model and metrics files")


def run(args: argparse.Namespace) -> int:
    metrics = args.metrics if args.metrics is not None else Path(args.out).with_name("metrics.json")
    for path in (args.out, metrics):  # before anything loads (train_from_recordings checks them again)
        check_output_file(path, args.overwrite, inputs=args.recordings)
    from springgraph.rig import load_rig  # lazy import: after the output checks (module docstring)
    from springgraph.training.config import load_config  # lazy import: after the output checks (module docstring)
    from springgraph.training.pipeline import train_from_recordings  # lazy import: after the output checks
    from springgraph.training.train import markdown_table  # lazy import: after the output checks (module docstring)

    cfg = load_config(args.config)
    fp = None
    if args.rig:
        fp = load_rig(args.rig).fingerprint()
    rep = train_from_recordings(args.recordings, args.out, cfg, seed=args.seed, progress=not args.quiet,
                                compare_direct=args.compare_direct, rig_fingerprint=fp, metrics_path=args.metrics,
                                overwrite=args.overwrite)
    rows = {}
    for name, v in rep.metrics["variants"].items():
        for against in ("targets", "truth"):
            if against in v["test"]:
                rows[f"{name} vs {against}"] = v["test"][against]
    print(f"wrote {rep.model_path} and {rep.metrics_path} ({rep.metrics['timing_s']['total']:.1f} s)")
    print("test-split mean absolute error (linear m/s^2, angular rad/s^2, camera frame):")
    print(markdown_table(rows))
    return 0
