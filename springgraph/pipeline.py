"""End-to-end jobs behind ``springgraph solve`` and ``springgraph demo``.

``solve_video``: video -> VO (:mod:`springgraph.vo`) -> estimator
(:mod:`springgraph.estimator`); ``write_solve_outputs`` writes everything a
solve produces into one folder, all or nothing.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from springgraph.atomic import atomic_output_dir
from springgraph.bench_sim import ground_truth_metrics
from springgraph.errors import VOError
from springgraph.estimator import SolveConfig, SolveResult, solve
from springgraph.estimator.consistency import UNRELIABLE_PREFIX
from springgraph.formats import CameraIntrinsics, read_trajectory, write_tum
from springgraph.jsonable import write_json
from springgraph.models import SpringModel
from springgraph.plots import render_pngs_or_warn, trajectory_figure
from springgraph.progress import Progress, as_progress
from springgraph.trajectory import Trajectory
from springgraph.truth_overlay import truth_overlay
from springgraph.vo import KLTBAOptions, VOResult, run_vo
from springgraph.vo.video import Resize

MIN_REGISTERED_FRACTION = 0.8
"""VO must register at least this fraction of the frames for ``solve --video``."""

MAX_VALIDATED_READOUT_S = 0.010
"""The longest rolling-shutter readout [s] whose ``klt_ba``-corrected VO has been validated end to end
(docs/BENCH.md, "From video with blur and rolling shutter"). On the five 12 s clips, 5 ms of readout gave the
sharp clips' errors; at 10 ms every solve was still inside 3 sigma, one at a 31 % scale error (its VO kept 11 mm of
slow pose error, inside a 21 % sigma); 25 ms left 6-17 mm of slow pose error (37-71 % of the swing), scale errors
of 8-95 %, and one reliable solve 3.4 sigma off. A longer readout makes the result unreliable."""


@dataclass
class VideoSolve:
    """Result of :func:`solve_video`: the VO output and the estimator's result."""

    vo: VOResult
    result: SolveResult


def solve_video(video_path: str | os.PathLike, intrinsics: CameraIntrinsics | str | os.PathLike | None,
                model: SpringModel, config: SolveConfig | None = None, vo_method: str = "colmap", stride: int = 1,
                resize: Resize = None, cache_dir: str | os.PathLike | None = None, progress: Progress | bool = True,
                min_registered_fraction: float = MIN_REGISTERED_FRACTION,
                readout_s: float | None = 0.0) -> VideoSolve:
    """Run VO on ``video_path`` with ``intrinsics`` and solve the spring graph on its poses.

    Raises :class:`~springgraph.errors.VOError` for an unreadable video, missing
    intrinsics, or when VO registers less than ``min_registered_fraction`` of
    the frames (the message says what fraction registered); other VO models
    (segments) are reported, the main one is solved. ``progress``: VO and estimator
    stages (:mod:`springgraph.progress`; True: bars on a terminal, lines otherwise). ``readout_s``:
    the camera's rolling-shutter readout time [s], corrected for by ``klt_ba`` (``None``: ``klt_ba``
    estimates it; another method raises :class:`~springgraph.errors.VOError` when it is not 0).
    """
    progress = as_progress(progress)
    if intrinsics is None:
        raise VOError("solve --video needs camera intrinsics (--intrinsics: OpenCV YAML, Kalibr camchain or plain text)")
    if readout_s != 0 and vo_method != "klt_ba":
        raise VOError(f"a rolling-shutter readout time is used by the klt_ba VO only (got {vo_method!r})")
    vo = run_vo(video_path, intrinsics, method=vo_method, stride=stride, resize=resize, cache_dir=cache_dir,
                progress=progress, min_registered_fraction=min_registered_fraction,
                klt_ba_options=_klt_ba_options(readout_s))
    # run_vo already refused a main model below min_registered_fraction; other models (segments) are
    # reported in the outputs (separate maps share no frame or scale), the estimator uses the main one; gaps in
    # the main model's stamps are segments of one map, pooled (estimator/segment_solve.py).
    result = solve(vo.trajectory, model, config, progress=progress)
    split = vo_split_warning(vo)
    if split:
        result.warnings.append(split)
    readout = rolling_shutter_reason(vo)
    if readout:
        result.reliable = False
        result.warnings.insert(0, UNRELIABLE_PREFIX + readout)
    return VideoSolve(vo=vo, result=result)


def rolling_shutter_reason(vo: VOResult) -> str | None:
    """Why a VO's rolling-shutter readout (``info["readout_s"]``: told, or estimated with ``--readout-ms auto``)
    makes the result unreliable: longer than :data:`MAX_VALIDATED_READOUT_S`; None when it is not."""
    readout_s = float(vo.info.get("readout_s", 0.0) or 0.0)
    if readout_s <= MAX_VALIDATED_READOUT_S:
        return None
    return (f"rolling-shutter readout {1000 * readout_s:.1f} ms, beyond the {1000 * MAX_VALIDATED_READOUT_S:.0f} ms "
            f"validated for the klt_ba correction: at 25 ms its poses kept 6-17 mm of slow error on the bench and "
            f"one solve in five was wrong beyond its sigmas (docs/BENCH.md, \"From video with blur and rolling "
            f"shutter\"); a global-shutter camera or a shorter readout avoids it")


def vo_split_warning(vo: VOResult) -> str | None:
    """The warning of a VO that split into several models (separate maps: none shares a frame or the scale of
    another), or None: how many, what the longest (the one solved) covers, and why the VO split where it says."""
    if not vo.segments:
        return None
    why = "; ".join(vo.info.get("losses", [])) or "the mapper found no common frames between them"
    return (f"VO split into {1 + len(vo.segments)} models ({why}); the longest, {len(vo.trajectory)} of "
            f"{vo.num_frames} frames, was solved, the other {sum(len(s) for s in vo.segments)} registered frames "
            f"were left out")


def _klt_ba_options(readout_s: float | None) -> KLTBAOptions | None:
    if readout_s is None:
        return KLTBAOptions(estimate_readout=True)
    return KLTBAOptions(readout_s=readout_s) if readout_s else None


def residual_figure(result: SolveResult) -> Figure:
    """Physics residuals over time (m/s^2, rad/s^2) and VO residuals, as a matplotlib Figure."""
    fig = Figure(figsize=(9, 6.5), layout="constrained")
    ax = fig.subplots(3, 1, sharex=True)
    t, r = result.residual_t, result.physics_residuals
    for j, lab in enumerate("xyz"):
        ax[0].plot(t, r[:, j], lw=0.6, label=f"f_{lab}")
        ax[1].plot(t, r[:, 3 + j], lw=0.6, label=f"alpha_{lab}")
    ax[0].set_ylabel("physics lin [m/s^2]")
    ax[1].set_ylabel("physics ang [rad/s^2]")
    v = result.vo_residuals
    ax[2].plot(result.base.t, np.degrees(np.linalg.norm(v[:, :3], axis=1)), lw=0.6, label="rot [deg]")
    ax2 = ax[2].twinx()
    ax2.plot(result.base.t, np.linalg.norm(v[:, 3:], axis=1), lw=0.6, color="C1", label="trans [VO units]")
    ax[2].set_ylabel("VO rot [deg]")
    ax2.set_ylabel("VO trans [VO units]")
    ax[2].set_xlabel("t [s]")
    for a in ax[:2]:
        a.legend(fontsize=7, ncol=3)
    ax[2].legend(ax[2].lines + ax2.lines, [ln.get_label() for ln in ax[2].lines + ax2.lines], fontsize=7, ncol=2)
    return fig


@dataclass(frozen=True)
class GroundTruth:
    """True base ``T_gt_b`` and camera ``T_gt_c`` [m] of a simulator/mocap folder, stamps on the VO's clock [s]."""

    base: Trajectory
    camera: Trajectory


def read_ground_truth(gt_dir: str | os.PathLike, t_offset: float = 0.0) -> GroundTruth:
    """``base.tum`` and ``camera.tum`` of ``gt_dir``; ``t_offset`` [s] is added to their stamps (e.g. minus a
    video's first frame time)."""
    gt = Path(gt_dir)

    def shifted(p: Path) -> Trajectory:
        tr = read_trajectory(p)
        return Trajectory(tr.t + t_offset, tr.T, tr.name)

    return GroundTruth(shifted(gt / "base.tum"), shifted(gt / "camera.tum"))


def ground_truth_metrics_from_dir(result: SolveResult, vo: Trajectory, gt_dir: str | os.PathLike,
                                  t_offset: float = 0.0) -> dict:
    """The seed's metrics (err_s, err_G, APE) against a simulator/mocap folder with base.tum and camera.tum.

    ``t_offset`` [s] is added to the truth's stamps (e.g. minus a video's first frame time).
    """
    truth = read_ground_truth(gt_dir, t_offset)
    return ground_truth_metrics(result, vo, truth.base, truth.camera)


def trajectory_title(result: SolveResult, metrics: dict | None = None) -> str:
    """The trajectory plot's title: scale [m/VO unit] and gravity sigma [deg] of the estimate, against the truth
    (``metrics`` of :func:`ground_truth_metrics_from_dir`) when it is known."""
    scale = f"scale {result.scale:.4g} +- {format_sigma(result.scale_sigma)} m/VO unit"
    gravity = f"gravity sigma {format_sigma(result.gravity_sigma_deg)} deg"
    if metrics is None or "scale_gt" not in metrics or "err_G_deg" not in metrics:
        return f"estimate: {scale}, {gravity}"
    return (f"estimate: {scale} (truth {metrics['scale_gt']:.4g}), {gravity} "
            f"(error vs truth {metrics['err_G_deg']:.2g} deg)")


@dataclass
class SolveOutputs:
    """What :func:`write_solve_outputs` wrote: ``paths`` by role, and ``warnings`` of plots that failed
    (the results were written without them; the same lines are in ``result.json``'s ``warnings``)."""

    paths: dict[str, str]
    warnings: list[str]


def write_solve_outputs(out_dir: str | os.PathLike, result: SolveResult, metrics: dict | None = None, plots: bool = True,
                        vo_trajectory: Trajectory | None = None, extra_json: dict | None = None,
                        overwrite: bool = False, truth: GroundTruth | None = None,
                        warnings: Sequence[str] = ()) -> SolveOutputs:
    """Write ``base.tum``, ``camera.tum``, ``result.json``, ``residuals.npz``, optional ``metrics.json``
    and ``vo.tum``, then the plots, into ``out_dir`` (all or nothing; a non-empty ``out_dir`` is refused
    unless ``overwrite``, which replaces it whole). A plot that fails is left out and reported in
    the returned ``warnings`` and in ``result.json``; the results are written all the same. ``truth``:
    drawn dashed in ``trajectories.png`` (:mod:`springgraph.truth_overlay`); ``warnings``: of other outputs
    that failed (the Rerun recording), added to ``result.json``'s."""
    summary = result.to_dict()
    if extra_json:
        summary.update(extra_json)
    names = {}
    with atomic_output_dir(out_dir, overwrite=overwrite) as stage:
        write_tum(stage / "base.tum", result.base, header="springgraph solve: base T_w_b, gravity-aligned world (z up), metres")
        write_tum(stage / "camera.tum", result.camera, header="springgraph solve: camera T_w_c, gravity-aligned world (z up), metres")
        names["base"], names["camera"] = "base.tum", "camera.tum"
        if vo_trajectory is not None:
            write_tum(stage / "vo.tum", vo_trajectory, header="springgraph solve: VO camera T_vo_c (VO frame, VO units)")
            names["vo"] = "vo.tum"
        if metrics is not None:
            write_json(stage / "metrics.json", metrics, default=float)
            names["metrics"] = "metrics.json"
        np.savez_compressed(stage / "residuals.npz", t=result.residual_t, physics=result.physics_residuals,
                            vo=result.vo_residuals)
        names["residuals"] = "residuals.npz"
        pngs, plot_warnings = {}, []
        if plots:  # after the results: a failed plot is reported, never discards them
            pngs, plot_warnings = render_pngs_or_warn({
                "trajectories.png": lambda: trajectory_figure(
                    {"base": result.base, "camera": result.camera}, ("xz", "xy"), trajectory_title(result, metrics),
                    shares=result.info.get("information_shares"),
                    truth=None if truth is None else truth_overlay(result.base, result.camera, truth.base,
                                                                   truth.camera)),
                "residuals.png": lambda: residual_figure(result),
            })
        for name, data in pngs.items():
            (stage / name).write_bytes(data)
            names[name] = name
        summary["warnings"] = list(summary.get("warnings", [])) + list(warnings) + plot_warnings
        write_json(stage / "result.json", summary)
        names["result"] = "result.json"
    out = Path(out_dir)
    return SolveOutputs(paths={k: str(out / v) for k, v in names.items()}, warnings=plot_warnings)


def format_sigma(sigma: float) -> str:
    """A sigma for the CLI: two significant digits, or ``undetermined`` when it could not be computed."""
    return f"{sigma:.2g}" if np.isfinite(sigma) else "undetermined"


def summary_lines(result: SolveResult, metrics: dict | None = None) -> list[str]:
    """Human-readable lines for the CLI; an unreliable result says so first, with its reasons."""
    lines = []
    if not result.reliable:
        reasons = [w[len(UNRELIABLE_PREFIX):] for w in result.warnings if w.startswith(UNRELIABLE_PREFIX)]
        lines.append("UNRELIABLE RESULT (reliable: false): " + "; ".join(reasons))
    lines += [
        f"scale {result.scale:.6g} +- {format_sigma(result.scale_sigma)} m/VO unit, gravity_vo "
        f"{np.round(result.gravity_vo, 4).tolist()} +- {format_sigma(result.gravity_sigma_deg)} deg",
        f"base knot spacing {result.knot_spacing:.3g} s, {result.iterations} LM iterations, converged {result.converged}",
    ]
    lines += [f"warning: {w}" for w in result.warnings if not w.startswith(UNRELIABLE_PREFIX)]
    if metrics is not None:
        lines.append(f"err_s {metrics['err_s']:.4g}, err_G {metrics['err_G_deg']:.3g} deg, "
                     f"APE base {metrics['ape_base_m']['rmse']:.4g} m, APE camera {metrics['ape_camera_m']['rmse']:.4g} m")
    return lines
