"""``springgraph solve``: metric scale, gravity and base/camera trajectories from a VO trajectory (thin wrapper)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HELP = "estimate metric scale, gravity and base/camera trajectories from VO or video"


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
    src.add_argument("--exact-rig", metavar="RIG.yaml", help="use the analytic spring model of this rig instead of a DFN")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (written atomically)")
    parser.add_argument("--config", metavar="SOLVE.yaml", help="estimator settings (default: built-in, see configs/solve.yaml)")
    parser.add_argument("--gt", metavar="DIR", help="ground-truth folder with base.tum and camera.tum (simulator/mocap): write metrics")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")


def load_spring_model(model_path: str | None, exact_rig: str | None):
    """The spring model named on the command line (DFN file or the exact model of a rig YAML)."""
    if exact_rig:
        from springgraph.rig import load_rig
        from springgraph.spring_model import ExactSpringModel

        return ExactSpringModel(load_rig(exact_rig))
    from springgraph.training import load_model

    return load_model(model_path)


def residual_figure(result):
    """Physics residuals over time (m/s^2, rad/s^2) and VO residuals, as a matplotlib Figure."""
    import numpy as np
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 6.5), layout="constrained")
    ax = fig.subplots(3, 1, sharex=True)
    t, r = result.residual_t, result.physics_residuals
    for j, lab in enumerate("xyz"):
        ax[0].plot(t, r[:, j], lw=0.6, label=f"a_{lab}")
        ax[1].plot(t, r[:, 3 + j], lw=0.6, label=f"alpha_{lab}")
    ax[0].set_ylabel("physics lin [m/s^2]")
    ax[1].set_ylabel("physics ang [rad/s^2]")
    v = result.vo_residuals
    ax[2].plot(result.base.t, np.degrees(np.linalg.norm(v[:, :3], axis=1)), lw=0.6, label="rot [deg]")
    ax2 = ax[2].twinx()
    ax2.plot(result.base.t, np.linalg.norm(v[:, 3:], axis=1), lw=0.6, color="C1", label="trans [VO units]")
    ax[2].set_ylabel("VO rot [deg]")
    ax2.set_ylabel("VO trans [VO]")
    ax[2].set_xlabel("t [s]")
    for a in ax[:2]:
        a.legend(fontsize=7, ncol=3)
    return fig


def run_video(args: argparse.Namespace) -> int:
    """``solve --video``: VO, then the estimator; writes what ``--trajectory`` writes plus ``vo.tum``."""
    from springgraph.estimator import SolveConfig
    from springgraph.pipeline import ground_truth_metrics_from_dir, solve_video, summary_lines, write_solve_outputs

    model = load_spring_model(args.model, args.exact_rig)
    cfg = SolveConfig.from_yaml(args.config) if args.config else SolveConfig()
    solved = solve_video(args.video, args.intrinsics, model, cfg, vo_method=args.vo, stride=args.stride,
                         cache_dir=args.vo_cache)
    metrics = None
    if args.gt:
        metrics = ground_truth_metrics_from_dir(solved.result, solved.vo.trajectory, args.gt)
    write_solve_outputs(args.out, solved.result, metrics=metrics, plots=not args.no_plots,
                        vo_trajectory=solved.vo.trajectory,
                        extra_json={"vo": {"method": args.vo, "registered_fraction": solved.vo.registered_fraction,
                                           "num_frames": solved.vo.num_frames}})
    print(f"VO: {args.vo}, registered {solved.vo.registered_fraction:.0%} of {solved.vo.num_frames} frames")
    for line in summary_lines(solved.result, metrics):
        print(line)
    return 0


def run(args: argparse.Namespace) -> int:
    if args.video:
        return run_video(args)
    import numpy as np
    from tqdm import tqdm

    from springgraph.atomic import atomic_output_dir
    from springgraph.estimator import SolveConfig, SpringProblem
    from springgraph.formats import read_trajectory, write_tum

    vo = read_trajectory(args.trajectory)
    model = load_spring_model(args.model, args.exact_rig)
    cfg = SolveConfig.from_yaml(args.config) if args.config else SolveConfig()
    bar = tqdm(total=4, desc="solve", unit="step")

    def progress(msg: str) -> None:
        bar.set_postfix_str(msg)
        bar.update(1)

    result = SpringProblem(vo, model, cfg, progress=progress).solve()
    bar.update(bar.total - bar.n)
    bar.close()
    summary = result.to_dict()
    metrics = None
    if args.gt:
        from springgraph.bench_sim import ground_truth_metrics

        gt = Path(args.gt)
        metrics = ground_truth_metrics(result, vo, read_trajectory(gt / "base.tum"), read_trajectory(gt / "camera.tum"))
    # everything computed: now write
    pngs = {}
    if not args.no_plots:
        from springgraph.plots import render_png, trajectory_figure

        pngs["trajectories_xz.png"] = render_png(trajectory_figure({"base": result.base, "camera": result.camera}, ("xz", "xy")))
        pngs["residuals.png"] = render_png(residual_figure(result))
    with atomic_output_dir(args.out) as stage:
        write_tum(stage / "base.tum", result.base, header="springgraph solve: base T_w_b, gravity-aligned world (z up), metres")
        write_tum(stage / "camera.tum", result.camera, header="springgraph solve: camera T_w_c, gravity-aligned world (z up), metres")
        (stage / "result.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
        if metrics is not None:
            (stage / "metrics.json").write_text(json.dumps(metrics, indent=2, default=float) + "\n", encoding="utf-8")
        for name, data in pngs.items():
            (stage / name).write_bytes(data)
        np.savez_compressed(stage / "residuals.npz", t=result.residual_t, physics=result.physics_residuals,
                            vo=result.vo_residuals)
    print(f"scale {result.scale:.6g} +- {result.scale_sigma:.2g} m/VO unit, gravity_vo {np.round(result.gravity_vo, 4).tolist()} "
          f"+- {result.gravity_sigma_deg:.2g} deg, knots {result.knot_spacing:.3g} s, "
          f"{result.iterations} iterations, converged {result.converged}")
    for w in result.warnings:
        print(f"warning: {w}")
    if metrics is not None:
        print(f"err_s {metrics['err_s']:.4g}, err_G {metrics['err_G_deg']:.3g} deg, "
              f"APE base {metrics['ape_base_m']['rmse']:.4g} m")
    return 0
