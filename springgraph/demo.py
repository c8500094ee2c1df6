"""The embedded default job: simulate the default rig, render a clip, run VO, solve, score.

Library entry point :func:`run_demo` (the CLI ``springgraph demo`` is a thin
wrapper). Everything is seeded; outputs go to ``out_dir``:

- ``sim/``: mocap truth (``base.tum``, ``camera.tum``, ``truth.json``, ``truth.npz``)
- ``video/``: ``video.mp4`` and ``intrinsics.yaml``
- ``solve/``: what ``springgraph solve --video`` writes (``base.tum``, ``camera.tum``,
  ``vo.tum``, ``result.json``, ``metrics.json``, plots)
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from springgraph.formats import CameraIntrinsics
from springgraph.pipeline import ground_truth_metrics_from_dir, solve_video, write_solve_outputs
from springgraph.progress import Progress, as_progress
from springgraph.render import render_video
from springgraph.rig import load_rig
from springgraph.simulator import simulate, write_simulation
from springgraph.training import default_model_path, load_model


@dataclass
class DemoSettings:
    """Demo knobs: a short handheld clip, small enough for VO on two CPU cores."""

    pattern: str = "C"
    seconds: float = 12.0
    seed: int = 1
    handheld: float = 0.0  # smooth base: the regime the estimator handles today (README, issue notes)
    width: int = 320
    height: int = 240
    focal_px: float = 250.0
    fps: float = 30.0  # the bench's VO rate; at 20 fps the rig's ~9 Hz lateral-tilt modes sit at Nyquist
    vo_method: str = "colmap"


@dataclass
class DemoReport:
    """What the demo measured; ``timings`` in seconds per stage."""

    metrics: dict
    result: dict
    paths: dict
    timings: dict = field(default_factory=dict)


def run_demo(out_dir: str | Path, settings: DemoSettings | None = None, rig_path: str | Path | None = None,
             model_path: str | Path | None = None, progress: Progress | bool = True) -> DemoReport:
    """Simulate -> render -> VO -> solve -> metrics against the simulator's truth.

    ``rig_path``: rig YAML (default: the shipped ``rig.yaml``); ``model_path``:
    spring model file (default: the shipped DFN); ``progress``: every stage's progress
    (:mod:`springgraph.progress`; True: bars on a terminal, one line per stage otherwise).
    """
    progress = as_progress(progress)
    s = settings or DemoSettings()
    out = Path(out_dir)
    timings: dict[str, float] = {}
    rig = load_rig(rig_path or None)
    with progress.stage("load spring model"):
        model = load_model(model_path or default_model_path(), expected_rig_fingerprint=rig.fingerprint())

    t0 = time.perf_counter()
    with progress.stage("simulate", total=100, unit="%") as bar:
        sim = simulate(rig, s.pattern, seconds=s.seconds, seed=s.seed, handheld=s.handheld,
                       progress=lambda frac: bar.update(int(100 * frac) - bar.n))
    write_simulation(sim, out / "sim")
    timings["simulate"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    intr = CameraIntrinsics(fx=s.focal_px, fy=s.focal_px, cx=s.width / 2, cy=s.height / 2,
                            width=s.width, height=s.height)
    rendered = render_video(sim.camera, intr, out / "video", fps=s.fps, seed=s.seed, progress=progress)
    timings["render"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    solved = solve_video(rendered.video_path, rendered.intrinsics_path, model, vo_method=s.vo_method,
                         cache_dir=out / "vo_cache", progress=progress)
    # a cached VO result carries the timings of the run that made it: count it as free here
    timings["vo"] = 0.0 if solved.vo.from_cache else float(sum(solved.vo.timings.values()))
    timings["solve"] = time.perf_counter() - t0 - timings["vo"]

    metrics = ground_truth_metrics_from_dir(solved.result, solved.vo.trajectory, out / "sim",
                                            t_offset=-rendered.container_t0_s)
    paths = write_solve_outputs(out / "solve", solved.result, metrics=metrics, vo_trajectory=solved.vo.trajectory,
                                extra_json={"vo": {"method": s.vo_method,
                                                   "registered_fraction": solved.vo.registered_fraction,
                                                   "num_frames": solved.vo.num_frames,
                                           "segments": len(solved.vo.segments)}})
    paths.update(sim=str(out / "sim"), video=str(rendered.video_path))
    return DemoReport(metrics=metrics, result=solved.result.to_dict(), paths=paths, timings=timings)
