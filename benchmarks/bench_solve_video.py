"""Total ``solve --video`` time on a rendered clip of the simulated rig, and where it goes (benchmark, not a test).

    python benchmarks/bench_solve_video.py [--seconds 10] [--width 640 --height 480] [--methods colmap klt]

Simulates the default rig (pattern C, smooth base, seed 1), renders the clip at 30 fps,
then for each VO method runs what ``springgraph solve --video`` runs (VO without its
cache, then the estimator with the shipped DFN) and prints VO frames/s, the VO stage
timings, the solver stage timings, the total, and err_s / err_G against the truth.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from springgraph.formats import CameraIntrinsics
from springgraph.pipeline import ground_truth_metrics_from_dir, solve_video
from springgraph.render import render_video
from springgraph.rig import DEFAULT_RIG_PATH, load_rig
from springgraph.simulator import simulate, write_simulation
from springgraph.training import load_default_model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--methods", nargs="+", default=["colmap", "klt"])
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="bench_solve_video-"))
    rig = load_rig(DEFAULT_RIG_PATH)
    model = load_default_model()
    sim = simulate(rig, "C", seconds=args.seconds, seed=args.seed, handheld=0.0)
    write_simulation(sim, out / "sim")
    w, h = args.width, args.height
    f = 250.0 * w / 320  # the demo's field of view
    intr = CameraIntrinsics(fx=f, fy=f, cx=w / 2, cy=h / 2, width=w, height=h)
    clip = render_video(sim.camera, intr, out / "video", fps=args.fps, seed=args.seed, progress=False)
    n = len(clip.T_w_c_frames)
    print(f"clip: {args.seconds:g} s, {w}x{h}, {args.fps:g} fps, {n} frames; render {clip.render_seconds:.1f} s "
          f"({n / clip.render_seconds:.1f} frames/s)")
    for method in args.methods:
        t0 = time.perf_counter()
        solved = solve_video(clip.video_path, clip.intrinsics_path, model, vo_method=method,
                             cache_dir=out / f"cache_{method}", progress=False)
        total = time.perf_counter() - t0
        vo_s = float(sum(solved.vo.timings.values()))
        res = solved.result
        m = ground_truth_metrics_from_dir(res, solved.vo.trajectory, out / "sim", t_offset=-clip.container_t0_s)
        vo_stages = ", ".join(f"{k} {v:.1f}" for k, v in solved.vo.timings.items())
        keys = ("camera_fit", "initialisation", "solve", "marginals", "knot_systematic")
        solve_stages = ", ".join(f"{k} {res.timings[k]:.1f}" for k in keys if k in res.timings)
        print(f"{method}: total {total:.1f} s = VO {vo_s:.1f} s ({solved.vo.num_frames / vo_s:.2f} frames/s; "
              f"{vo_stages}) + estimator {total - vo_s:.1f} s ({solve_stages}); registered "
              f"{100 * solved.vo.registered_fraction:.0f}%; err_s {m['err_s']:.3f}, err_G {m['err_G_deg']:.1f} deg")


if __name__ == "__main__":
    main()
