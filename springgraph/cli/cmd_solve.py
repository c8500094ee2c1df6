"""``springgraph solve``: metric scale, gravity and base/camera trajectories from a VO trajectory (thin wrapper)."""

from __future__ import annotations

import argparse
from pathlib import Path

from tqdm import tqdm

from springgraph.cli.exit_codes import EXIT_OK, EXIT_UNRELIABLE
from springgraph.estimator import SolveConfig, SpringProblem
from springgraph.formats import read_trajectory
from springgraph.models import SpringModel
from springgraph.pipeline import ground_truth_metrics_from_dir, solve_video, summary_lines, write_solve_outputs
from springgraph.ranges import Range, check_range
from springgraph.recording import folder_rig_fingerprint
from springgraph.rig import load_rig
from springgraph.models.exact import ExactSpringModel
from springgraph.training import load_model
from springgraph.vo import check_vo_inputs


def add_arguments(parser: argparse.ArgumentParser) -> None:
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--trajectory", metavar="VO.tum", help="VO camera poses (TUM or EuRoC CSV), any scale and frame")
    source.add_argument("--video", metavar="CLIP.mp4", help="run VO on this video first (any container OpenCV reads)")
    parser.add_argument("--intrinsics", metavar="CAM.yaml", help="camera intrinsics for --video (OpenCV YAML, Kalibr, plain text)")
    parser.add_argument("--vo", default="colmap", choices=["colmap", "klt"], help="VO method for --video (default %(default)s)")
    parser.add_argument("--stride", type=int, default=1, help="use every n-th video frame (--video)")
    parser.add_argument("--vo-cache", metavar="DIR", default=None, help="VO cache folder (default ~/.cache/springgraph/vo)")
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--model", metavar="MODEL.pt", help="learned spring model (DFN) file")
    src.add_argument("--exact-rig", metavar="RIG.yaml", help="use the analytic spring model of this rig (with its damping) instead of a DFN")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (written atomically)")
    parser.add_argument("--config", metavar="SOLVE.yaml", help="estimator settings (default: built-in, see configs/solve.yaml)")
    parser.add_argument("--gt", metavar="DIR", help="ground-truth folder with base.tum and camera.tum (simulator/mocap): write metrics")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    parser.add_argument("--strict", action="store_true",
                        help=f"exit with status {EXIT_UNRELIABLE} when the result is reliable: false "
                             "(the outputs are still written)")


def load_spring_model(model_path: str | None, exact_rig: str | None, data_rig_fingerprint: str | None = None) -> SpringModel:
    """The spring model named on the command line (DFN file or the exact model of a rig YAML).

    ``data_rig_fingerprint``: the rig the data carry (a simulated ``truth.json``); a DFN trained for
    another rig is refused (:class:`~springgraph.errors.ModelFileError`).
    """
    if exact_rig:
        return ExactSpringModel(load_rig(exact_rig), damping=True)  # damped rigs: N(D, xi_D)
    return load_model(model_path, expected_rig_fingerprint=data_rig_fingerprint, require_fingerprint=False)


def data_rig_fingerprint(args: argparse.Namespace) -> str | None:
    """The rig fingerprint the inputs carry: ``--gt DIR/truth.json``, else the ``truth.json`` beside ``--video``
    (``springgraph simulate --video`` writes both into one folder); None for real data."""
    if args.gt:
        fp = folder_rig_fingerprint(args.gt)
        if fp is not None:
            return fp
    if args.video:
        return folder_rig_fingerprint(Path(args.video).parent)
    return None


def exit_status(reliable: bool, strict: bool) -> int:
    """:data:`EXIT_UNRELIABLE` for an unreliable result under ``--strict``, else :data:`EXIT_OK`."""
    return EXIT_UNRELIABLE if strict and not reliable else EXIT_OK


def run_video(args: argparse.Namespace) -> int:
    """``solve --video``: VO, then the estimator; writes what ``--trajectory`` writes plus ``vo.tum``."""
    cfg = SolveConfig.from_yaml(args.config) if args.config else SolveConfig()
    check_range(args.stride, Range(1, 1e6), "--stride")
    check_vo_inputs(args.video, args.intrinsics)  # an unreadable video fails here, before the model loads
    model = load_spring_model(args.model, args.exact_rig, data_rig_fingerprint(args))
    solved = solve_video(args.video, args.intrinsics, model, cfg, vo_method=args.vo, stride=args.stride,
                         cache_dir=args.vo_cache)
    metrics = None
    if args.gt:
        metrics = ground_truth_metrics_from_dir(solved.result, solved.vo.trajectory, args.gt)
    write_solve_outputs(args.out, solved.result, metrics=metrics, plots=not args.no_plots,
                        vo_trajectory=solved.vo.trajectory,
                        extra_json={"vo": {"method": args.vo, "registered_fraction": solved.vo.registered_fraction,
                                           "num_frames": solved.vo.num_frames,
                                           "segments": len(solved.vo.segments)}})
    print(f"VO: {args.vo}, registered {solved.vo.registered_fraction:.0%} of {solved.vo.num_frames} frames")
    for line in summary_lines(solved.result, metrics):
        print(line)
    return exit_status(solved.result.reliable, args.strict)


def run(args: argparse.Namespace) -> int:
    if args.video:
        return run_video(args)
    cfg = SolveConfig.from_yaml(args.config) if args.config else SolveConfig()
    vo = read_trajectory(args.trajectory)
    model = load_spring_model(args.model, args.exact_rig, data_rig_fingerprint(args))
    bar = tqdm(total=4, desc="solve", unit="step")

    def progress(msg: str) -> None:
        bar.set_postfix_str(msg)
        bar.update(1)

    result = SpringProblem(vo, model, cfg, progress=progress).solve()
    bar.update(bar.total - bar.n)
    bar.close()
    metrics = ground_truth_metrics_from_dir(result, vo, args.gt) if args.gt else None
    write_solve_outputs(args.out, result, metrics=metrics, plots=not args.no_plots)
    for line in summary_lines(result, metrics):
        print(line)
    return exit_status(result.reliable, args.strict)
