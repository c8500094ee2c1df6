"""Command-line options shared by several commands."""

from __future__ import annotations

import argparse


def add_overwrite_argument(parser: argparse.ArgumentParser, what: str = "output folder") -> None:
    """``--overwrite``: replace an existing non-empty output folder (or existing output file) whole."""
    whole = "whole: none of its old files stay" if "folder" in what else "it"
    parser.add_argument("--overwrite", action="store_true",
                        help=f"replace an existing {what} ({whole}); without it an existing non-empty folder "
                             "or existing file is refused before any compute")


def add_rerun_argument(parser: argparse.ArgumentParser) -> None:
    """``--rerun FILE.rrd``: also write a Rerun recording of the solve (:mod:`springgraph.rerun_log`)."""
    parser.add_argument("--rerun", metavar="FILE.rrd", default=None,
                        help="also write a Rerun recording: video frames, VO, base and camera trajectories (and the "
                             "truth), spring deflection, scale and gravity with their sigmas over time; needs "
                             "springgraph[viz]; open it with `rerun FILE.rrd`")

