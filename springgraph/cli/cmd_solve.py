"""``springgraph solve``: metric scale, gravity and base/camera trajectories from a VO trajectory (thin wrapper).

The heavy imports (torch, GTSAM, pycolmap: ~3 s) sit inside the functions, after
the output-path check, so a bad ``--out`` fails in 0.2 s, not after 3 s.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from springgraph.cli.options import add_overwrite_argument, add_rerun_argument
from springgraph.outputs import check_output_dir, check_rerun_output
from springgraph.progress import Progress

from springgraph.cli.exit_codes import EXIT_OK, EXIT_UNRELIABLE
from springgraph.errors import ConfigError
from springgraph.ranges import Range, check_range

if TYPE_CHECKING:  # type hints only: the model stack (torch, GTSAM) is imported after the output check
    from springgraph.estimator import SolveConfig, SolveResult
    from springgraph.formats import CameraIntrinsics
    from springgraph.models import SpringModel
    from springgraph.pipeline import GroundTruth
    from springgraph.trajectory import Trajectory


def add_arguments(parser: argparse.ArgumentParser) -> None:
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--trajectory", metavar="VO.tum", help="VO camera poses (TUM or EuRoC CSV), any scale and frame")
    source.add_argument("--video", metavar="CLIP.mp4", help="run VO on this video first (any container OpenCV reads)")
    parser.add_argument("--intrinsics", metavar="CAM.yaml", help="camera intrinsics for --video (OpenCV YAML, Kalibr, plain text)")
    parser.add_argument("--vo", default="colmap", choices=["colmap", "klt", "klt_ba"], help="VO method for --video (default %(default)s)")
    parser.add_argument("--stride", type=int, default=1, help="use every n-th video frame (--video)")
    parser.add_argument("--readout-ms", type=readout_ms, default=0.0, metavar="MS|auto",
                        help="rolling-shutter readout time of the camera, first to last row [ms], or auto (estimated "
                             "from the video: slower); --vo klt_ba corrects for it (default 0: global shutter)")
    parser.add_argument("--vo-cache", metavar="DIR", default=None, help="VO cache folder (default ~/.cache/springgraph/vo)")
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--model", metavar="MODEL.pt", help="learned spring model (DFN) file")
    src.add_argument("--exact-rig", metavar="RIG.yaml", help="use the analytic spring model of this rig (with its damping) instead of a DFN")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (written atomically)")
    parser.add_argument("--config", metavar="SOLVE.yaml", help="estimator settings (default: built-in, see configs/solve.yaml)")
    parser.add_argument("--gt", metavar="DIR", help="ground-truth folder with base.tum and camera.tum (simulator/mocap): write metrics")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    parser.add_argument("--max-vo-gap", type=float, default=None, metavar="S",
                        help="split the VO at steps between stamps longer than S seconds and solve the longest "
                             "segment (default: config max_vo_gap, else max(0.25 s, 5 frame intervals))")
    parser.add_argument("--refine", choices=["none", "collocation"], default=None,
                        help="collocation: re-solve a flagged (ambiguous) gravity by collocation from both modes "
                             "(experimental, minutes per 10 s; docs/estimator.md, \"Collocation refinement\"; "
                             "default: config refine, else none)")
    parser.add_argument("--dense-gravity", action=argparse.BooleanOptionalAction, default=None,
                        help="gravity from a dense base under a jerk prior, then the scale given it (E12f, "
                             "experimental; 3-7 s more at 10-30 s of VO; docs/estimator.md, \"Dense-base gravity\"; "
                             "default: config dense_gravity, else off; `springgraph demo` has it on)")
    parser.add_argument("--quiet", "-q", "--no-progress", dest="quiet", action="store_true",
                        help="no progress output (stderr); on a terminal bars, otherwise one line per stage")
    parser.add_argument("--strict", action="store_true",
                        help=f"exit with status {EXIT_UNRELIABLE} when the result is reliable: false "
                             "(the outputs are still written)")
    add_rerun_argument(parser)
    online = parser.add_argument_group("online mode (--trajectory only; docs/estimator.md, \"Online mode\")")
    online.add_argument("--online", action="store_true",
                        help="feed the VO pose by pose to the fixed-lag smoother (springgraph.estimator.online.Stream); "
                             "writes online.csv, online.png and result.json of the final estimate")
    online.add_argument("--lag", type=float, default=3.0, metavar="S", help="smoother lag (default %(default)s s)")
    online.add_argument("--update-every", type=float, default=2.0, metavar="S",
                        help="smoother update interval in VO time (default %(default)s s)")
    online.add_argument("--startup", type=float, default=5.0, metavar="S",
                        help="VO seconds solved as a batch before the smoother starts (default %(default)s s)")
    online.add_argument("--reseed", type=float, default=2.0, metavar="R",
                        help="re-solve all VO so far as a batch, beside the stream, each time its span grows R x "
                             "(default %(default)s: at 10, 20, 40 s after a 5 s start; 0: never)")
    online.add_argument("--reseed-delay", type=float, default=0.5, metavar="F",
                        help="install each such batch F x its span of VO after its end (default %(default)s; the "
                             "stream waits for a batch not done by then)")
    online.add_argument("--reseed-no-wait", action="store_true",
                        help="install a batch when it is done instead of waiting for it (for live VO: no lag, but "
                             "the answers then depend on the machine's speed)")
    add_overwrite_argument(parser)


def readout_ms(text: str) -> float | None:
    """``--readout-ms``: milliseconds in [0, 1000], or ``auto`` (``None``: estimated by the VO)."""
    if text.strip().lower() == "auto":
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected milliseconds or auto, got {text!r}") from None
    if not 0.0 <= value <= 1000.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1000] ms, got {text}")
    return value


def run_online(args: argparse.Namespace) -> int:
    """``solve --online``: the VO pushed pose by pose into a :class:`~springgraph.estimator.online.Stream`."""
    import numpy as np  # lazy import: after the output check (module docstring)

    from springgraph.estimator.online import Stream  # lazy import: after the output check (module docstring)
    from springgraph.metrics import gravity_error_deg  # lazy import: after the output check (module docstring)
    from springgraph.formats import read_trajectory  # lazy import: after the output check (module docstring)
    from springgraph.bench_sim import vo_frame_truth  # lazy import: after the output check (module docstring)
    from springgraph.online_outputs import write_online_outputs  # lazy import: after the output check (module docstring)
    from springgraph.pipeline import format_sigma  # lazy import: after the output check (module docstring)

    cfg = solve_config(args)
    vo = read_trajectory(args.trajectory)
    truth = vo_frame_truth(vo, read_trajectory(Path(args.gt) / "camera.tum")) if args.gt else None
    model = load_spring_model(args.model, args.exact_rig, data_rig_fingerprint(args))
    progress = Progress.off() if args.quiet else Progress()
    stream = Stream(model, cfg, lag=args.lag, update_every=args.update_every, startup=args.startup,
                    reseed=args.reseed, reseed_delay=args.reseed_delay, reseed_wait=not args.reseed_no_wait,
                    progress=progress)
    with progress.stage("online: VO poses", total=len(vo), unit="pose") as bar:
        for t, T in zip(vo.t, vo.T):
            stream.push(t, T)
            bar.update(1)
    e = stream.finish()
    warnings = write_online_outputs(args.out, stream, truth, plots=not args.no_plots, overwrite=args.overwrite)
    if not e.reliable:
        print("UNRELIABLE RESULT (reliable: false): the latest batch solve was unreliable or a sigma is undetermined")
    print(f"online: scale {e.scale:.6g} +- {format_sigma(e.scale_sigma)} m/VO unit, gravity_vo "
          f"{np.round(e.gravity_vo, 4).tolist()} +- {format_sigma(e.gravity_sigma_deg)} deg, converged {e.converged}")
    print(f"online: {len(stream.history)} estimates, {stream.realtime_factor:.2f}x real time after the start "
          f"({stream.seconds_startup:.1f} s for the start's {stream.t_started - vo.t[0]:.1f} s of VO)")
    if truth:
        print(f"err_s {e.scale / truth[0] - 1:+.4g}, err_G {gravity_error_deg(truth[1], e.gravity_vo):.3g} deg")
    if stream.reseeds:
        spans = ", ".join(f"{r['span']:.1f}" for r in stream.reseeds if r["installed"]) or "none"
        failed = "".join(f"; the re-seed of {r['span']:.1f} s failed: {r['error']}" for r in stream.reseeds
                         if not r["installed"])
        print(f"online: batch re-seeds installed at VO spans of {spans} s{failed}")
    for w in list(stream.batch_result.warnings) + warnings:
        print(f"warning: {w}")
    return exit_status(e.reliable, args.strict)


def solve_config(args: argparse.Namespace) -> SolveConfig:
    """The estimator settings: ``--config`` (or the defaults) with ``--max-vo-gap``, ``--refine`` and
    ``--dense-gravity`` on top."""
    from springgraph.estimator import SolveConfig  # lazy import: after the output check (module docstring)

    cfg = SolveConfig.from_yaml(args.config) if args.config else SolveConfig()
    if args.max_vo_gap is not None:
        cfg = SolveConfig.from_dict({**cfg.to_dict(), "max_vo_gap": args.max_vo_gap}, "--max-vo-gap")
    if getattr(args, "refine", None) is not None:
        cfg = SolveConfig.from_dict({**cfg.to_dict(), "refine": args.refine}, "--refine")
    if getattr(args, "dense_gravity", None) is not None:
        cfg = SolveConfig.from_dict({**cfg.to_dict(), "dense_gravity": args.dense_gravity}, "--dense-gravity")
    return cfg


def load_spring_model(model_path: str | None, exact_rig: str | None, data_rig_fingerprint: str | None = None) -> SpringModel:
    """The spring model named on the command line (DFN file or the exact model of a rig YAML).

    ``data_rig_fingerprint``: the rig the data carry (a simulated ``truth.json``); a DFN trained for
    another rig is refused (:class:`~springgraph.errors.ModelFileError`).
    """
    from springgraph.models.exact import ExactSpringModel  # lazy import: after the output check (module docstring)
    from springgraph.rig import load_rig  # lazy import: after the output check (module docstring)
    from springgraph.training import load_model  # lazy import: after the output check (module docstring)

    if exact_rig:
        return ExactSpringModel(load_rig(exact_rig), damping=True)  # damped rigs: N(D, xi_D)
    return load_model(model_path, expected_rig_fingerprint=data_rig_fingerprint, require_fingerprint=False)


def data_rig_fingerprint(args: argparse.Namespace) -> str | None:
    """The rig fingerprint the inputs carry: ``--gt DIR/truth.json``, else the ``truth.json`` beside ``--video`` or
    ``--trajectory`` (``springgraph simulate [--video]`` writes them into one folder); None for real data."""
    from springgraph.recording import folder_rig_fingerprint  # lazy import: after the output check (module docstring)

    if args.gt:
        fp = folder_rig_fingerprint(args.gt)
        if fp is not None:
            return fp
    data = args.video or args.trajectory
    return folder_rig_fingerprint(Path(data).parent) if data else None


def exit_status(reliable: bool, strict: bool) -> int:
    """:data:`EXIT_UNRELIABLE` for an unreliable result under ``--strict``, else :data:`EXIT_OK`."""
    return EXIT_UNRELIABLE if strict and not reliable else EXIT_OK


def read_truth(args: argparse.Namespace) -> GroundTruth | None:
    """``--gt``'s base and camera (for the plots' and the recording's overlay); None without ``--gt``."""
    from springgraph.pipeline import read_ground_truth  # lazy import: after the output check (module docstring)

    return read_ground_truth(args.gt) if args.gt else None


def make_recording(args: argparse.Namespace, result: SolveResult, vo: Trajectory, truth: GroundTruth | None,
                   metrics: dict | None, intrinsics: CameraIntrinsics | None = None) -> tuple[bytes | None, list[str]]:
    """The ``--rerun`` recording's bytes (None without ``--rerun`` or when it failed) and its warnings."""
    if not args.rerun:
        return None, []
    from springgraph.pipeline import summary_lines  # lazy import: after the output check (module docstring)
    from springgraph.rerun_log import build_recording, recording_or_warn  # lazy import: only with --rerun

    return recording_or_warn(args.rerun, lambda: build_recording(
        result, vo=vo, truth=truth, metrics=metrics, video=args.video, intrinsics=intrinsics,
        summary="\n".join(summary_lines(result, metrics))))


def finish_recording(args: argparse.Namespace, data: bytes | None) -> list[str]:
    """Write the recording after the results (a failure is a warning); prints where it went."""
    if data is None:
        return []
    from springgraph.rerun_log import write_recording_or_warn  # lazy import: only with --rerun

    warnings = write_recording_or_warn(args.rerun, data)
    if not warnings:
        print(f"Rerun recording: {args.rerun} ({len(data) / 1e6:.1f} MB); open it with: rerun {args.rerun}")
    return warnings


def run_video(args: argparse.Namespace) -> int:
    """``solve --video``: VO, then the estimator; writes what ``--trajectory`` writes plus ``vo.tum``."""
    from springgraph.pipeline import (  # lazy import: after the output check (module docstring)
        ground_truth_metrics_from_dir, solve_video, summary_lines, write_solve_outputs)
    from springgraph.render import read_render_info  # lazy import: after the output check (module docstring)
    from springgraph.vo import check_vo_inputs  # lazy import: after the output check (module docstring)

    cfg = solve_config(args)
    check_range(args.stride, Range(1, 1e6), "--stride")
    if args.readout_ms != 0 and args.vo != "klt_ba":
        raise ConfigError(f"--readout-ms is used by --vo klt_ba only (got --vo {args.vo})")
    # an unreadable video fails here, before the model loads; the intrinsics place the recording's frames
    _, intrinsics = check_vo_inputs(args.video, args.intrinsics)
    progress = Progress.off() if args.quiet else Progress()
    model = load_spring_model(args.model, args.exact_rig, data_rig_fingerprint(args))
    truth = read_truth(args)  # a bad --gt folder fails here, before the VO and the solve
    solved = solve_video(args.video, args.intrinsics, model, cfg, vo_method=args.vo, stride=args.stride,
                         cache_dir=args.vo_cache, progress=progress,
                         readout_s=None if args.readout_ms is None else args.readout_ms / 1000.0)
    metrics = None
    if args.gt:
        metrics = ground_truth_metrics_from_dir(solved.result, solved.vo.trajectory, args.gt)
    rrd, rrd_warnings = make_recording(args, solved.result, solved.vo.trajectory, truth, metrics, intrinsics)
    written = write_solve_outputs(args.out, solved.result, metrics=metrics, plots=not args.no_plots,
                                  vo_trajectory=solved.vo.trajectory, overwrite=args.overwrite, truth=truth,
                                  warnings=rrd_warnings,
                                  extra_json={"vo": {"method": args.vo,
                                                     "readout_ms": 1000.0 * solved.vo.info.get("readout_s", 0.0),
                                                     "registered_fraction": solved.vo.registered_fraction,
                                                     "num_frames": solved.vo.num_frames,
                                                     "segments": len(solved.vo.segments)},
                                              "render": read_render_info(args.video)})
    readout = f", rolling-shutter readout {1000.0 * solved.vo.info['readout_s']:.1f} ms" if args.readout_ms != 0 else ""
    print(f"VO: {args.vo}, registered {solved.vo.registered_fraction:.0%} of {solved.vo.num_frames} frames{readout}")
    rrd_warnings += finish_recording(args, rrd)
    for line in summary_lines(solved.result, metrics) + [f"warning: {w}" for w in written.warnings + rrd_warnings]:
        print(line)
    return exit_status(solved.result.reliable, args.strict)


def run(args: argparse.Namespace) -> int:
    # the output folder first, before the model loads and any compute (docs/architecture.md, "All-or-nothing output")
    inputs = [args.trajectory, args.video, args.intrinsics, args.model, args.exact_rig, args.config, args.gt,
              args.vo_cache]
    check_output_dir(args.out, args.overwrite, inputs=inputs)
    check_rerun_output(args.rerun, args.overwrite, args.out, inputs=inputs)
    if args.online:
        if args.video:
            raise ConfigError("--online takes --trajectory (VO poses), not --video")
        if args.rerun:
            raise ConfigError("--rerun records a batch solve; with --online, online.csv and online.png hold the history")
        if args.refine == "collocation":
            raise ConfigError("--refine collocation re-solves a batch answer (minutes); it does not apply to --online")
        return run_online(args)
    if args.video:
        return run_video(args)
    from springgraph.estimator import solve  # lazy import: after the output check (module docstring)
    from springgraph.estimator.segments import select_vo_segment  # lazy import: after the output check (module docstring)
    from springgraph.formats import read_trajectory  # lazy import: after the output check (module docstring)
    from springgraph.pipeline import (  # lazy import: after the output check (module docstring)
        ground_truth_metrics_from_dir, summary_lines, write_solve_outputs)

    cfg = solve_config(args)
    vo = read_trajectory(args.trajectory)
    select_vo_segment(vo, cfg.max_vo_gap, cfg.min_vo_segment)  # VO gaps: refused before the model loads
    model = load_spring_model(args.model, args.exact_rig, data_rig_fingerprint(args))  # checks --gt's rig
    truth = read_truth(args)  # a bad --gt folder fails here, before the solve
    progress = Progress.off() if args.quiet else Progress()
    result = solve(vo, model, cfg, progress=progress)  # VO gaps: every segment solved, pooled
    metrics = ground_truth_metrics_from_dir(result, vo, args.gt) if args.gt else None
    rrd, rrd_warnings = make_recording(args, result, vo, truth, metrics)
    written = write_solve_outputs(args.out, result, metrics=metrics, plots=not args.no_plots, overwrite=args.overwrite,
                                  truth=truth, warnings=rrd_warnings)
    rrd_warnings += finish_recording(args, rrd)
    for line in summary_lines(result, metrics) + [f"warning: {w}" for w in written.warnings + rrd_warnings]:
        print(line)
    return exit_status(result.reliable, args.strict)
