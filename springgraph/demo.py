"""The embedded default job: simulate the default rig, render a clip, run VO, solve, score.

Library entry point :func:`run_demo` (the CLI ``springgraph demo`` is a thin
wrapper). Everything is seeded; outputs go to ``out_dir``, all or nothing (a demo
that fails leaves nothing behind; an existing non-empty ``out_dir`` is refused
unless ``overwrite``, which replaces it whole):

- ``sim/``: mocap truth (``base.tum``, ``camera.tum``, ``truth.json``, ``truth.npz``)
- ``video/``: ``video.mp4`` and ``intrinsics.yaml``
- ``vo_cache/``: the VO result of the clip (``solve --video ... --vo-cache OUT/vo_cache`` reuses it)
- ``solve/``: what ``springgraph solve --video`` writes (``base.tum``, ``camera.tum``,
  ``vo.tum``, ``result.json``, ``metrics.json``, plots); when scale or gravity is weakly observable,
  ``result.json`` ``what_would_help`` lists what changes the clip's Cramer-Rao bound most
  (:mod:`springgraph.demo_advice`)
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from springgraph.atomic import atomic_output_dir
from springgraph.demo_advice import weakly_observable, what_would_help
from springgraph.demo_settings import DemoSettings
from springgraph.errors import SpringgraphError
from springgraph.estimator import SolveConfig
from springgraph.formats import CameraIntrinsics
from springgraph.outputs import check_output_dir, check_rerun_output
from springgraph.pipeline import (ground_truth_metrics_from_dir, read_ground_truth, solve_video, summary_lines,
                                  write_solve_outputs)
from springgraph.progress import Progress, as_progress
from springgraph.render import render_video
from springgraph.rerun_log import build_recording, recording_or_warn, write_recording_or_warn
from springgraph.rig import load_rig
from springgraph.simulator import simulate, write_simulation
from springgraph.training import default_model_path, load_model


@dataclass
class DemoReport:
    """What the demo measured; ``timings`` in seconds per stage; ``warnings``: plots that failed
    (the results were written without them)."""

    metrics: dict
    result: dict
    paths: dict
    timings: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    advice: list[str] = field(default_factory=list)  # what would help a weakly observable result (demo_advice)


def run_demo(out_dir: str | Path, settings: DemoSettings | None = None, rig_path: str | Path | None = None,
             model_path: str | Path | None = None, progress: Progress | bool = True,
             overwrite: bool = False, rerun_path: str | Path | None = None) -> DemoReport:
    """Simulate -> render -> VO -> solve -> metrics against the simulator's truth.

    ``rig_path``: rig YAML (default: the shipped ``rig.yaml``); ``model_path``:
    spring model file (default: the shipped DFN); ``progress``: every stage's progress
    (:mod:`springgraph.progress`; True: bars on a terminal, one line per stage otherwise).
    ``out_dir`` is checked before anything loads and written all or nothing (see the
    module docstring). ``rerun_path``: also a Rerun recording there (:mod:`springgraph.rerun_log`;
    needs rerun-sdk), written after ``out_dir``; a recording that fails is a warning, the rest is kept.
    """
    progress = as_progress(progress)
    s = settings or DemoSettings()
    out = Path(out_dir)
    check_output_dir(out, overwrite, inputs=[rig_path, model_path])
    check_rerun_output(rerun_path, overwrite, out, inputs=[rig_path, model_path])
    timings: dict[str, float] = {}
    rig = load_rig(rig_path or None)
    with progress.stage("load spring model"):
        model = load_model(model_path or default_model_path(), expected_rig_fingerprint=rig.fingerprint())

    with atomic_output_dir(out, overwrite=overwrite) as stage:
        try:
            t0 = time.perf_counter()
            with progress.stage("simulate", total=100, unit="%") as bar:
                sim = simulate(rig, s.pattern, seconds=s.seconds, seed=s.seed, handheld=s.handheld,
                               progress=lambda frac: bar.update(int(100 * frac) - bar.n))
            write_simulation(sim, stage / "sim")
            timings["simulate"] = time.perf_counter() - t0

            t0 = time.perf_counter()
            intr = CameraIntrinsics(fx=s.focal_px, fy=s.focal_px, cx=s.width / 2, cy=s.height / 2,
                                    width=s.width, height=s.height)
            rendered = render_video(sim.camera, intr, stage / "video", fps=s.fps, seed=s.seed, progress=progress)
            timings["render"] = time.perf_counter() - t0

            t0 = time.perf_counter()
            solved = solve_video(rendered.video_path, rendered.intrinsics_path, model,
                                 config=SolveConfig(dense_gravity=s.dense_gravity), vo_method=s.vo_method,
                                 cache_dir=stage / "vo_cache", progress=progress)
            # a cached VO result carries the timings of the run that made it: count it as free here
            timings["vo"] = 0.0 if solved.vo.from_cache else float(sum(solved.vo.timings.values()))
            timings["solve"] = time.perf_counter() - t0 - timings["vo"]

            metrics = ground_truth_metrics_from_dir(solved.result, solved.vo.trajectory, stage / "sim",
                                                    t_offset=-rendered.container_t0_s)
            truth = read_ground_truth(stage / "sim", t_offset=-rendered.container_t0_s)
            advice: list[str] = []
            res = solved.result
            if weakly_observable(res.warnings):  # say what would help (the clip's own what-if rows)
                t0 = time.perf_counter()
                with progress.stage("what would help (springgraph plan)"):
                    advice = what_would_help(rig, "smooth" if s.handheld == 0 else "handheld", s.pattern, s.seed,
                                             s.seconds, s.fps, res.vo_sigmas, res.scale, res.knot_spacing)
                timings["what_would_help"] = time.perf_counter() - t0
            rrd, rrd_warnings = None, []
            if rerun_path is not None:
                summary = "\n".join(summary_lines(solved.result, metrics))
                rrd, rrd_warnings = recording_or_warn(rerun_path, lambda: build_recording(
                    solved.result, vo=solved.vo.trajectory, truth=truth, metrics=metrics,
                    video=rendered.video_path, intrinsics=intr, summary=summary))
            written = write_solve_outputs(stage / "solve", solved.result, metrics=metrics,
                                          vo_trajectory=solved.vo.trajectory, truth=truth, warnings=rrd_warnings,
                                          extra_json={"what_would_help": advice,
                                                      "vo": {"method": s.vo_method,
                                                             "registered_fraction": solved.vo.registered_fraction,
                                                             "num_frames": solved.vo.num_frames,
                                                             "segments": len(solved.vo.segments)}})
        except SpringgraphError as exc:  # name the demo's files by their final place, not the staging folder
            exc.args = (f"{str(exc).replace(str(stage), str(out))} (nothing was written to {out})",)
            raise
    # paths where the files are now (the staging folder became ``out``)
    paths = {k: str(out / Path(v).relative_to(stage)) for k, v in written.paths.items()}
    paths.update(sim=str(out / "sim"), video=str(out / "video" / rendered.video_path.name))
    rrd_warnings += write_recording_or_warn(rerun_path, rrd)  # nothing without a recording
    if rrd is not None and not rrd_warnings:
        paths["rerun"] = str(rerun_path)
    return DemoReport(metrics=metrics, result=solved.result.to_dict(), paths=paths, timings=timings,
                      warnings=written.warnings + rrd_warnings, advice=advice)
