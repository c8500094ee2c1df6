"""Render and VO throughput on a rendered 640x480 clip (benchmark, not a test).

    python benchmarks/bench_vo.py --seconds 3 --fps 30 [--methods klt colmap] [--out DIR]

Prints render frames/s (scene generation excluded and included), VO frames/s
per method (decode included) with the per-stage timings, and the APE (Sim(3)
aligned position RMSE) against the rendered truth.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from springgraph.formats import CameraIntrinsics
from springgraph.metrics import umeyama_alignment
from springgraph.render import default_scene, render_video, synthetic_camera_path
from springgraph.vo import run_vo


def ape_sim3_m(truth, t0: float, est) -> float:
    """Sim(3)-aligned position RMSE [m]; ``est`` times are container times (truth time - t0)."""
    idx = np.array([np.argmin(np.abs(truth.t - t0 - t)) for t in est.t])
    p = truth.positions[idx]
    R, t, s = umeyama_alignment(est.positions, p, with_scale=True)
    return float(np.sqrt(np.mean(np.sum((s * est.positions @ R.T + t - p) ** 2, axis=1))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--methods", nargs="+", default=["klt", "colmap"])
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="bench_vo-"))
    w, h = args.width, args.height
    f = 500.0 * w / 640
    intr = CameraIntrinsics(fx=f, fy=f, cx=(w - 1) / 2, cy=(h - 1) / 2, width=w, height=h)
    traj = synthetic_camera_path(seconds=args.seconds, seed=0)
    t0 = time.perf_counter()
    scene = default_scene(0, center_w=traj.positions.mean(axis=0))
    t_scene = time.perf_counter() - t0
    clip = render_video(traj, intr, out / "clip", fps=args.fps, scene=scene, seed=0, progress=False)
    n = len(clip.T_w_c_frames)
    print(f"render {w}x{h}: {n} frames, {n / clip.render_seconds:.1f} frames/s incl. mp4 encoding "
          f"({n / (clip.render_seconds + t_scene):.1f} frames/s incl. {t_scene:.1f} s scene generation)")
    for method in args.methods:
        t0 = time.perf_counter()
        res = run_vo(clip.video_path, clip.intrinsics_path, method=method, use_cache=False, progress=False)
        dt = time.perf_counter() - t0
        stages = ", ".join(f"{k} {v:.1f} s" for k, v in res.timings.items())
        ape = ape_sim3_m(clip.T_w_c_frames, clip.container_t0_s, res.trajectory)
        print(f"vo {method} {w}x{h}: {res.num_frames} frames in {dt:.1f} s = {res.num_frames / dt:.1f} frames/s, "
              f"registered {100 * res.registered_fraction:.0f}%, APE {1000 * ape:.1f} mm ({stages})")


if __name__ == "__main__":
    main()
