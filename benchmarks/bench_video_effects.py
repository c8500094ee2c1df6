"""``solve --video`` on blurred and rolling-shutter clips: error, sigma and coverage per clip (benchmark, not a test).

    python benchmarks/bench_video_effects.py [--clips C1 C2 C3 A1 A2] [--effects sharp blur rs all]
        [--seconds 12] [--exposure-ms 8] [--readout-ms 25] [--noise 6000 5] [--config SOLVE.yaml] [--out DIR]

Issue 15 asks what motion blur and rolling shutter do to a video result, and that the sigmas cover the
truth (>= 95 %) either way. Each clip is one of the five of docs/BENCH.md, "From video" (pattern and
seed: ``C1`` is pattern C, seed 1), simulated and rendered as ``springgraph demo`` does (default rig,
smooth base, 320x240, f = 250 px, 30 fps, rich scene) with one realism setting:

- ``sharp``: the demo's clip;
- ``blur``: ``--exposure-ms`` exposure, integrated over the simulated trajectory;
- ``rs``: ``--readout-ms`` rolling-shutter readout; ``klt_ba`` is told the readout
  (``solve --readout-ms``), as the README advises;
- ``all``: blur, rolling shutter (told) and sensor noise (``--noise``: full well, read noise [e-]).

Each is solved as the demo solves (``klt_ba`` VO, the shipped DFN, ``dense_gravity: true``), and
printed: the VO's pose jitter against the rendered truth (:mod:`springgraph.pose_jitter`: Sim(3)
aligned, 1 Hz high-pass) in mm / deg and in % of the spring swing, err_s, err_G, the reported
relative scale sigma and gravity sigma, whether the truth is inside 3 sigma (scale / gravity),
``reliable``, and the time. A VO or solve failure is a row with its message. ``--config``: a solve YAML
whose fields replace the defaults (``dense_gravity: true`` unless it says otherwise). ``--out`` keeps the
clips, VO caches and ``rows.json``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from springgraph.bench_sim import ground_truth_metrics
from springgraph.config import read_yaml_mapping
from springgraph.errors import SpringgraphError
from springgraph.estimator import SolveConfig
from springgraph.formats import CameraIntrinsics
from springgraph.pipeline import solve_video
from springgraph.pose_jitter import pose_jitter, swing_rms
from springgraph.progress import progress_bar
from springgraph.render import RenderSettings, SceneKind, SensorNoise, render_video
from springgraph.rig import DEFAULT_RIG_PATH, load_rig
from springgraph.simulator import simulate
from springgraph.training import default_model_path, load_model
from springgraph.trajectory import Trajectory

EFFECTS = ("sharp", "blur", "rs", "all")


def effect_settings(name: str, args: argparse.Namespace) -> RenderSettings:
    """Render settings of effect ``name`` (module docstring)."""
    exposure = args.exposure_ms / 1000.0 if name in ("blur", "all") else 0.0
    readout = args.readout_ms / 1000.0 if name in ("rs", "all") else 0.0
    noise = SensorNoise(*args.noise) if name == "all" else None
    return RenderSettings(exposure_s=exposure, readout_s=readout, noise=noise, scene=SceneKind.RICH)


def run_one(clip: str, effect: str, args: argparse.Namespace, rig, model, out: Path, config: SolveConfig) -> dict:
    """Simulate, render, solve one clip with one effect; the row's numbers."""
    pattern, seed = clip[0], int(clip[1:])
    sim = simulate(rig, pattern, seconds=args.seconds, seed=seed, handheld=0.0)
    swing = swing_rms(sim.arrays["e"])
    camera = Trajectory(sim.t, sim.arrays["T_w_c"], name="camera (truth)")
    base = Trajectory(sim.t, sim.arrays["T_w_b"], name="base (truth)")
    intr = CameraIntrinsics(fx=250.0, fy=250.0, cx=160.0, cy=120.0, width=320, height=240)
    settings = effect_settings(effect, args)
    t0 = time.perf_counter()
    rendered = render_video(camera, intr, out / f"{clip}_{effect}", fps=30.0, seed=seed, settings=settings,
                            progress=False, overwrite=True)
    t_render = time.perf_counter() - t0
    row = dict(clip=clip, effect=effect, render_s=t_render)
    t0 = time.perf_counter()
    try:
        solved = solve_video(rendered.video_path, rendered.intrinsics_path, model,
                             config=config, vo_method="klt_ba",
                             cache_dir=out / f"{clip}_{effect}_vo", progress=False, readout_s=settings.readout_s)
    except SpringgraphError as exc:
        row.update(failed=str(exc), solve_s=time.perf_counter() - t0)
        return row
    row["solve_s"] = time.perf_counter() - t0
    t_off = -rendered.container_t0_s
    truth_frames = Trajectory(rendered.T_w_c_frames.t + t_off, rendered.T_w_c_frames.T)
    j = pose_jitter(truth_frames, solved.vo.trajectory, swing)
    res = solved.result
    m = ground_truth_metrics(res, solved.vo.trajectory, Trajectory(base.t + t_off, base.T),
                             Trajectory(camera.t + t_off, camera.T))
    row.update(jitter_mm=j.trans_mm, jitter_deg=j.rot_deg, jitter_pct=(j.trans_pct_swing, j.rot_pct_swing),
               err_s=m["err_s"], err_G_deg=m["err_G_deg"], rel_sigma_s=res.scale_sigma / res.scale,
               sigma_G_deg=res.gravity_sigma_deg, covered_s=m["covered_s"], covered_G=m["covered_G"],
               reliable=bool(res.reliable), warnings=list(res.warnings),
               registered=solved.vo.registered_fraction, segments=1 + len(solved.vo.segments))
    return row


def table(rows: list[dict]) -> str:
    """The markdown table of ``rows``."""
    lines = ["| clip | effect | VO jitter mm / deg (% swing) | err_s | err_G [deg] | rel. sigma_s | sigma_G [deg] "
             "| in 3 sigma s / G | reliable | render / VO + solve [s] |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "failed" in r:
            lines.append(f"| {r['clip']} | {r['effect']} | failed: {r['failed'][:120]} | | | | | | | "
                         f"{r['render_s']:.0f} / {r['solve_s']:.0f} |")
            continue
        lines.append(f"| {r['clip']} | {r['effect']} | {r['jitter_mm']:.2f} / {r['jitter_deg']:.3f} "
                     f"({r['jitter_pct'][0]:.1f} / {r['jitter_pct'][1]:.1f} %) | {100 * r['err_s']:.1f} % | "
                     f"{r['err_G_deg']:.2f} | {100 * r['rel_sigma_s']:.1f} % | {r['sigma_G_deg']:.1f} | "
                     f"{'yes' if r['covered_s'] else 'NO'} / {'yes' if r['covered_G'] else 'NO'} | "
                     f"{'yes' if r['reliable'] else 'no'} | {r['render_s']:.0f} / {r['solve_s']:.0f} |")
    return "\n".join(lines)


def summary(rows: list[dict]) -> str:
    """Per effect: median err_s / err_G, coverage, reliable, confidently wrong (reliable, outside 3 sigma)."""
    out = []
    for eff in dict.fromkeys(r["effect"] for r in rows):
        ok = [r for r in rows if r["effect"] == eff and "failed" not in r]
        n_fail = sum(1 for r in rows if r["effect"] == eff and "failed" in r)
        if not ok:
            out.append(f"{eff}: every run failed ({n_fail})")
            continue
        cov = sum(r["covered_s"] and r["covered_G"] for r in ok)
        wrong = sum(r["reliable"] and not (r["covered_s"] and r["covered_G"]) for r in ok)
        out.append(f"{eff}: median err_s {100 * np.median([r['err_s'] for r in ok]):.1f} %, median err_G "
                   f"{np.median([r['err_G_deg'] for r in ok]):.2f} deg; inside 3 sigma {cov} / {len(ok)}; reliable "
                   f"{sum(r['reliable'] for r in ok)} / {len(ok)}; reliable but outside 3 sigma {wrong}; failed {n_fail}")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", nargs="+", default=["C1", "C2", "C3", "A1", "A2"])
    ap.add_argument("--effects", nargs="+", default=list(EFFECTS), choices=EFFECTS)
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--exposure-ms", type=float, default=8.0)
    ap.add_argument("--readout-ms", type=float, default=25.0)
    ap.add_argument("--noise", nargs=2, type=float, default=(6000.0, 5.0), metavar=("FULL_WELL_E", "READ_E"))
    ap.add_argument("--config", type=Path, default=None, help="solve YAML (default: dense_gravity: true)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    out = args.out or Path(tempfile.mkdtemp(prefix="bench_video_effects-"))
    out.mkdir(parents=True, exist_ok=True)
    rig = load_rig(DEFAULT_RIG_PATH)
    model = load_model(default_model_path(), expected_rig_fingerprint=rig.fingerprint())
    fields = {"dense_gravity": True} | (read_yaml_mapping(args.config, "solve") if args.config else {})
    config = SolveConfig.from_dict(fields, str(args.config or "bench_video_effects"))
    print(f"clips {' '.join(args.clips)}, {args.seconds:g} s, 320x240, 30 fps, smooth base, shipped DFN, klt_ba, "
          f"dense_gravity; blur {args.exposure_ms:g} ms, rolling shutter {args.readout_ms:g} ms (told), "
          f"noise {args.noise[0]:g} / {args.noise[1]:g} e-; files in {out}")
    rows = []
    cases = [(c, e) for e in args.effects for c in args.clips]
    for clip, eff in progress_bar(cases, desc="bench video effects", unit="clip"):
        rows.append(run_one(clip, eff, args, rig, model, out, config))
        (out / "rows.json").write_text(json.dumps(rows, indent=1, default=float), encoding="utf-8")
    print(table(rows))
    print()
    print(summary(rows))


if __name__ == "__main__":
    main()
