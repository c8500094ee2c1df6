"""``springgraph simulate``: write base.tum, camera.tum and truth.json (+ truth.npz) for a simulated rig.

With ``--video`` also video.mp4, intrinsics.yaml and render.json; the render settings
(``--blur-exposure``, ``--rolling-shutter``, ``--noise``, ``--scene``, ``--fps``) are checked
before the simulation runs and recorded in render.json and in truth.json's ``video``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from springgraph.atomic import atomic_output_dir
from springgraph.cli.options import add_overwrite_argument
from springgraph.errors import ConfigError
from springgraph.formats import CameraIntrinsics, read_intrinsics
from springgraph.jsonable import dumps_json
from springgraph.outputs import check_output_dir
from springgraph.progress import Progress
from springgraph.ranges import Range, check_range
from springgraph.recorded_base import TUM_RGBD_CITATION, Mount, load_recorded_base
from springgraph.render import RenderSettings, SceneKind, SensorNoise, render_video
from springgraph.rig import load_rig
from springgraph.simulator import EFFECTS, SimResult, simulate, write_simulation_files
from springgraph.trajectory import Trajectory


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--pattern", default="C", help="base motion pattern: A (translation), B (rotation), "
                        "C (translation + vertical), D (rotation + vertical), rest")
    parser.add_argument("--seconds", type=float, default=None,
                        help="recording length [s] (default 30; with --base-trajectory: the rest of the file)")
    parser.add_argument("--seed", type=int, default=1, help="random seed (motion content and noise)")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--rig", default=None, help="rig YAML (default: the shipped rig.yaml)")
    parser.add_argument("--orientation", default="upright", help="base attitude: upright, side, inverted")
    parser.add_argument("--intensity", type=float, default=1.0, help="amplitude scale of the base motion")
    parser.add_argument("--handheld", type=float, default=1.0, help="non-smooth handheld excitation scale (0 = smooth)")
    parser.add_argument("--rate", type=float, default=360.0, help="mocap output rate [Hz]")
    parser.add_argument("--substeps", type=int, default=None, help="RK4 steps per output sample (default: automatic)")
    effects = "; ".join(f"{k} [{u}]" for k, (u, _) in EFFECTS.items())
    parser.add_argument("--effect", action="append", default=[], metavar="NAME=VALUE",
                        help=f"switch on an effect (repeatable): {effects}. com_offset also takes x,y,z")
    parser.add_argument("--mocap-noise", nargs=2, type=float, default=(0.0, 0.0), metavar=("METRES", "DEG"),
                        help="white noise std on both streams: position [m] and rotation [deg]")
    parser.add_argument("--video", action="store_true",
                        help="also render OUT/video.mp4 and OUT/intrinsics.yaml from the camera truth")
    parser.add_argument("--intrinsics", default=None, help="camera intrinsics for --video (default 640x480, f=500)")
    parser.add_argument("--fps", type=float, default=30.0, help="video frame rate for --video [Hz], e.g. 30, 60, 120 "
                        "(allowed [1, 240])")
    parser.add_argument("--blur-exposure", type=float, default=0.0, metavar="MS",
                        help="with --video: exposure time [ms] for motion blur, integrated over the simulated "
                             "trajectory (0 = sharp; at most one frame period)")
    parser.add_argument("--rolling-shutter", type=float, default=0.0, metavar="MS",
                        help="with --video: rolling-shutter readout time, first to last row [ms] (0 = global "
                             "shutter; at most one frame period); stamps are mid-exposure of the middle row")
    parser.add_argument("--noise", nargs=2, type=float, default=None, metavar=("FULL_WELL_E", "READ_E"),
                        help="with --video: sensor noise, shot + read: FULL_WELL_E electrons at 255 DN (linear), "
                             "read noise READ_E electrons rms, e.g. 6000 5 (seeded by --seed)")
    parser.add_argument("--scene", default=SceneKind.RICH.value, choices=[k.value for k in SceneKind],
                        help="with --video: texture-rich (default) or texture-poor scene")
    parser.add_argument("--quiet", "-q", "--no-progress", dest="quiet", action="store_true",
                        help="no progress output (stderr); on a terminal bars, otherwise one line per stage")
    parser.add_argument("--base-trajectory", default=None, metavar="FILE",
                        help="replay a recorded platform trajectory (TUM or EuRoC poses) as the base motion, "
                             "instead of --pattern/--intensity/--handheld (docs/real_base.md). The TUM RGB-D "
                             f"ground truth in tests/data is from {TUM_RGBD_CITATION}")
    parser.add_argument("--start", type=float, default=0.0,
                        help="with --base-trajectory: window start [s after the file's first stamp]")
    parser.add_argument("--mount", default=Mount.FIRST_POSE.value, choices=[m.value for m in Mount],
                        help="with --base-trajectory: first-pose (world-frame motion, base upright at the "
                             "start; default) or identity (recorded poses as they are)")
    parser.add_argument("--knot-spacing", type=float, default=None, metavar="S",
                        help="with --base-trajectory: spline knot spacing [s] (default 5 sample intervals)")
    add_overwrite_argument(parser)


def parse_effects(items: list[str]) -> dict:
    """``["damping=0.4", "com_offset=0,0,0.02"]`` -> ``{"damping": 0.4, "com_offset": [0, 0, 0.02]}``."""
    out: dict = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep:
            raise ConfigError(f"--effect {item!r}: expected NAME=VALUE")
        if name not in EFFECTS:
            raise ConfigError(f"--effect {item!r}: unknown effect {name!r} (choose from {', '.join(EFFECTS)})")
        try:
            parts = [float(v) for v in value.split(",")]
        except ValueError:
            raise ConfigError(f"--effect {item!r}: value must be a number") from None
        out[name] = parts[0] if len(parts) == 1 else parts
    return out


def run(args: argparse.Namespace) -> int:
    # the output path first, before any compute (docs/architecture.md, "All-or-nothing output")
    check_output_dir(args.out, args.overwrite, inputs=[args.rig, args.base_trajectory, args.intrinsics])
    settings = render_settings(args)
    effects = parse_effects(args.effect)
    rig = load_rig(args.rig)
    base_motion = None
    seconds = 30.0 if args.seconds is None else args.seconds
    if args.base_trajectory is not None:
        base_motion = load_recorded_base(args.base_trajectory, args.start, args.seconds, args.mount,
                                         knot_dt=args.knot_spacing)
        seconds = base_motion.seconds
    prog = Progress.off() if args.quiet else Progress()
    with prog.stage("simulate", total=100, unit="%") as bar:
        result = simulate(
            rig, pattern=args.pattern, seconds=seconds, seed=args.seed, orientation=args.orientation,
            intensity=args.intensity, handheld=args.handheld, effects=effects, rate_hz=args.rate,
            mocap_noise=tuple(args.mocap_noise), substeps=args.substeps,
            progress=lambda frac: bar.update(int(100 * frac) - bar.n), base_motion=base_motion,
        )
    out = Path(args.out)
    with atomic_output_dir(out, overwrite=args.overwrite) as stage:  # simulation and video appear together
        if args.video:  # first: render_video wants an empty folder
            info = _render(args, result, stage, prog, settings)
            result.truth["video"] = info
        write_simulation_files(result, stage)
        paths = {k: str(out / f) for k, f in (("base", "base.tum"), ("camera", "camera.tum"),
                                              ("truth", "truth.json"), ("arrays", "truth.npz"))}
        if args.video:
            paths["video"] = str(out / "video.mp4")
            paths["intrinsics"] = str(out / "intrinsics.yaml")
            paths["render"] = str(out / "render.json")
    s = result.truth["stats"]
    print(dumps_json({"files": paths, "stats": s, "integrator": result.truth["integrator"]}), end="")
    return 0


def render_settings(args: argparse.Namespace) -> RenderSettings:
    """The render settings from the flags, range-checked against ``--fps`` (:class:`ConfigError` with the
    allowed range); render flags without ``--video`` are refused."""
    flags = {"--blur-exposure": args.blur_exposure != 0.0, "--rolling-shutter": args.rolling_shutter != 0.0,
             "--noise": args.noise is not None, "--scene": args.scene != SceneKind.RICH.value}
    given = [k for k, v in flags.items() if v]
    if given and not args.video:
        raise ConfigError(f"{', '.join(given)}: render settings, need --video")
    noise = None if args.noise is None else SensorNoise(full_well_e=args.noise[0], read_noise_e=args.noise[1])
    settings = RenderSettings(exposure_s=check_ms(args.blur_exposure, "blur exposure") / 1000.0,
                              readout_s=check_ms(args.rolling_shutter, "rolling-shutter readout") / 1000.0,
                              noise=noise, scene=SceneKind(args.scene))
    if args.video:
        settings.check_for(args.fps)
    return settings


def check_ms(value: float, what: str) -> float:
    """A non-negative finite time [ms] (the upper bound, one frame period, is :meth:`RenderSettings.check_for`'s)."""
    return check_range(value, Range(0.0, None, unit="ms"), what)


def _render(args: argparse.Namespace, result: SimResult, video_dir: Path, progress: Progress,
            settings: RenderSettings) -> dict:
    """Render the noise-free camera trajectory (360 Hz truth) into ``video_dir`` (video.mp4, intrinsics.yaml,
    render.json); returns render.json's content."""
    intr = read_intrinsics(args.intrinsics) if args.intrinsics else CameraIntrinsics(
        500.0, 500.0, 319.5, 239.5, np.zeros(4), 640, 480)
    cam = Trajectory(result.t, result.arrays["T_w_c"], name="camera (truth)")
    rendered = render_video(cam, intr, video_dir, fps=args.fps, seed=args.seed, settings=settings, progress=progress)
    return rendered.info
