"""VO accuracy and throughput on rendered clips of the simulated rig: sharp, motion-blurred, rolling-shutter (benchmark).

    python benchmarks/bench_vo.py [--seconds 6] [--width 320 --height 240] [--fps 30] [--scene rich|poor]
        [--methods klt klt_ba klt_ba+rs klt_ba+auto colmap] [--colmap-clips sharp] [--clips sharp blur rs all]
        [--exposure-ms 8] [--readout-ms 25] [--noise 6000 5] [--highpass-hz 1] [--seed 1] [--out DIR]

Simulates the default rig (pattern C, smooth base, ``--seed``), renders one clip per realism
setting (``sharp``; ``blur``: ``--exposure-ms``; ``rs``: ``--readout-ms`` rolling shutter;
``all``: both plus ``--noise`` shot + read noise), runs each VO front end (COLMAP only on
``--colmap-clips``: it is slow; ``klt_ba+rs``: ``klt_ba`` given the clip's readout time, on the
rolling-shutter clips; ``klt_ba+auto``: ``klt_ba`` estimating it, the estimate in the notes) and prints, per clip and front end, the camera-pose jitter
(:mod:`springgraph.pose_jitter`: Sim(3) alignment, ``--highpass-hz`` high-pass) in mm / deg and in
% of the RMS spring swing, the unit of the ``bench sim`` noise rows. The same metric applied to
the bench's own synthetic VO noise (``bench sim`` levels 3 / 5 / 10 %) is printed as reference
rows. Also: render time per frame, VO frames/s (decode included; wall clock and per CPU-second of
the process, the steadier number on a shared machine), registered fraction, and for the KLT front
ends the median tracks and landmarks per frame and the median per-frame reprojection error.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from springgraph.bench_sim import make_vo
from springgraph.errors import VOError
from springgraph.formats import CameraIntrinsics
from springgraph.pose_jitter import PoseJitter, pose_jitter, swing_rms
from springgraph.render import RenderSettings, SceneKind, SensorNoise, render_video
from springgraph.rig import DEFAULT_RIG_PATH, load_rig
from springgraph.simulator import simulate
from springgraph.trajectory import Trajectory
from springgraph.vo import KLTBAOptions, run_vo

CLIPS = ("sharp", "blur", "rs", "all")
BENCH_SIM_LEVELS = (3.0, 5.0, 10.0)


def clip_settings(name: str, args: argparse.Namespace) -> RenderSettings:
    """The render settings of clip ``name`` (module docstring)."""
    E = args.exposure_ms / 1000.0 if name in ("blur", "all") else 0.0
    ro = args.readout_ms / 1000.0 if name in ("rs", "all") else 0.0
    noise = SensorNoise(*args.noise) if name == "all" else None
    return RenderSettings(exposure_s=E, readout_s=ro, noise=noise, scene=SceneKind(args.scene))


def row(label: str, method: str, j: PoseJitter, extra: str = "") -> str:
    """One markdown row of the table."""
    return (f"| {label} | {method} | {j.trans_mm:.2f} | {j.rot_deg:.3f} | {j.trans_pct_swing:.1f} | "
            f"{j.rot_pct_swing:.1f} | {j.trans_mm_raw:.1f} / {j.rot_deg_raw:.2f} | {extra} |")


def vo_options(method: str, settings: RenderSettings) -> dict:
    """``run_vo`` keywords of a bench method: ``klt_ba+rs`` is ``klt_ba`` told the clip's readout time,
    ``klt_ba+auto`` ``klt_ba`` estimating it."""
    if method == "klt_ba+rs":
        return {"klt_ba_options": KLTBAOptions(readout_s=settings.readout_s)}
    return {"klt_ba_options": KLTBAOptions(estimate_readout=True)} if method == "klt_ba+auto" else {}


def track_note(info: dict) -> str:
    """Median tracks / landmarks per frame and median per-frame reprojection error [px], where VO reports them."""
    if not info.get("tracks_per_frame"):
        return ""
    med = {k: float(np.median(info[k])) for k in ("tracks_per_frame", "landmarks_per_frame", "reproj_px_per_frame")}
    return (f", median {med['tracks_per_frame']:.0f} tracks / {med['landmarks_per_frame']:.0f} landmarks per frame, "
            f"reprojection {med['reproj_px_per_frame']:.3f} px")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--scene", default="rich", choices=[k.value for k in SceneKind])
    ap.add_argument("--clips", nargs="+", default=list(CLIPS), choices=CLIPS)
    ap.add_argument("--methods", nargs="+", default=["klt", "colmap"])
    ap.add_argument("--colmap-clips", nargs="+", default=["sharp"], choices=CLIPS)
    ap.add_argument("--exposure-ms", type=float, default=8.0)
    ap.add_argument("--readout-ms", type=float, default=25.0)
    ap.add_argument("--noise", nargs=2, type=float, default=(6000.0, 5.0), metavar=("FULL_WELL_E", "READ_E"))
    ap.add_argument("--highpass-hz", type=float, default=1.0)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    out = args.out or Path(tempfile.mkdtemp(prefix="bench_vo-"))
    sim = simulate(load_rig(DEFAULT_RIG_PATH), "C", seconds=args.seconds, seed=args.seed, handheld=0.0)
    swing = swing_rms(sim.arrays["e"])
    w, h = args.width, args.height
    f = 250.0 * w / 320  # the demo's field of view
    intr = CameraIntrinsics(fx=f, fy=f, cx=w / 2, cy=h / 2, width=w, height=h)
    camera = Trajectory(sim.t, sim.arrays["T_w_c"], name="camera (truth, noise-free)")
    print(f"rig: default, pattern C, smooth base, seed {args.seed}; clip {args.seconds:g} s, {w}x{h}, "
          f"{args.fps:g} fps, scene {args.scene}; swing RMS {1000 * swing[1]:.1f} mm / "
          f"{np.rad2deg(swing[0]):.2f} deg; high-pass {args.highpass_hz:g} Hz")
    print(f"clips: blur = {args.exposure_ms:g} ms exposure, rs = {args.readout_ms:g} ms readout, "
          f"all = both + noise (full well {args.noise[0]:g} e-, read {args.noise[1]:g} e-)")
    print()
    print("| clip | front end | jitter mm | jitter deg | % swing (trans) | % swing (rot) | "
          "raw mm / deg (Sim(3), no high-pass) | notes |")
    print("|---|---|---|---|---|---|---|---|")
    rng = np.random.default_rng(1000 + args.seed)
    idx = np.arange(0, len(camera), int(round(360.0 / args.fps)))
    for level in BENCH_SIM_LEVELS:
        vo, _ = make_vo(camera.subset(idx), swing, level, 0.0, rng)
        print(row(f"bench sim {level:g} % (synthetic)", "-", pose_jitter(camera.subset(idx), vo, swing,
                                                                           args.highpass_hz)))
    for name in args.clips:
        clip = render_video(camera, intr, out / name, fps=args.fps, seed=args.seed,
                            settings=clip_settings(name, args), progress=False)
        truth = Trajectory(clip.T_w_c_frames.t - clip.container_t0_s, clip.T_w_c_frames.T)
        n = len(truth)
        render_note = f"render {1000 * clip.render_seconds / n:.0f} ms/frame ({clip.info['subframes_mean']:.1f} sub-frames)"
        for method in args.methods:
            if method == "colmap" and name not in args.colmap_clips:
                continue
            if method == "klt_ba+rs" and clip_settings(name, args).readout_s == 0:
                continue  # the same as klt_ba
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                res = run_vo(clip.video_path, clip.intrinsics_path, method=method.split("+")[0], use_cache=False,
                             progress=False, **vo_options(method, clip_settings(name, args)))
            except VOError as exc:
                print(f"| {name} | {method} | - | - | - | - | - | VO failed: {str(exc).split(': ', 1)[-1]} |", flush=True)
                continue
            dt, dc = time.perf_counter() - t0, time.process_time() - c0
            j = pose_jitter(truth, res.trajectory, swing, args.highpass_hz)
            found = f"readout found {1000 * res.info['readout_s']:.1f} ms; " if method == "klt_ba+auto" else ""
            note = (f"{found}{res.num_frames / dt:.1f} frames/s ({res.num_frames / dc:.1f} per CPU-second), registered {100 * res.registered_fraction:.0f} %, "
                    f"{1 + len(res.segments)} segment(s){track_note(res.info)}; {render_note}")
            print(row(name, method, j, note), flush=True)


if __name__ == "__main__":
    main()
