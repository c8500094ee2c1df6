"""Stage one (the camera spline fit, ``fit_stage_one``) on simulated 30 Hz VO: time and agreement (benchmark).

    python benchmarks/bench_camera_fit.py [--seconds 10 30] [--repeat 2] [--noise 3] [--outliers 0]
        [--vo A.npz ..] [--save DIR] [--compare DIR]

Simulates the default rig (pattern C, smooth base, seed 1, ``handheld=0``), takes the camera
truth at 30 Hz, adds VO noise (``noise`` % of the swing) and outliers (``outliers`` % of the
poses; :func:`springgraph.bench_sim.make_vo`), and times
:func:`springgraph.estimator.camera_fit.fit_stage_one` under the default :class:`SolveConfig`
(GCV smoothing per channel, Huber). The simulated VO is cached under ``--cache``; ``--vo``
times saved VO trajectories instead. ``--save DIR`` writes each fit's controls; ``--compare
DIR`` reports, against a saved fit, the largest rotation [rad] and position [VO units]
difference at the VO stamps and the largest difference in the spline's acceleration (body
``alpha`` [rad/s^2], world ``a`` [VO units/s^2]), each also as a fraction of the fit's VO sigma.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from springgraph.bench_sim import make_vo
from springgraph.estimator import SolveConfig
from springgraph.estimator.camera_fit import fit_stage_one
from springgraph.lie import so3_log
from springgraph.pose_jitter import swing_rms
from springgraph.rig import load_rig
from springgraph.simulator import simulate
from springgraph.spline import SplitPoseSpline
from springgraph.trajectory import Trajectory


def simulated_vo(seconds: float, noise_pct: float, cache: Path, seed: int = 1, outlier_pct: float = 0.0) -> Trajectory:
    """30 Hz VO (VO frame and units) of the simulated rig, cached as ``.npz`` under ``cache``."""
    tag = f"_out{outlier_pct:g}" if outlier_pct else ""
    f = cache / f"vo_{seconds:g}s_noise{noise_pct:g}{tag}_seed{seed}.npz"
    if f.exists():
        z = np.load(f)
        return Trajectory(z["t"], z["T"], "vo")
    sim = simulate(load_rig(), "C", seconds=seconds, seed=seed, handheld=0.0)
    idx = np.arange(0, len(sim.camera), int(round(360.0 / 30.0)))
    vo, _ = make_vo(sim.camera.subset(idx), swing_rms(sim.arrays["e"]), noise_pct, outlier_pct,
                    np.random.default_rng(1000 + seed))
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(f, t=vo.t, T=vo.T)
    return vo


def agreement(a: SplitPoseSpline, b: SplitPoseSpline, t: np.ndarray) -> dict[str, float]:
    """Largest differences of two splines at ``t``: rotation angle [rad], position, alpha, acceleration."""
    sa, sb = a.evaluate(t), b.evaluate(t)
    rot = np.linalg.norm(so3_log(np.swapaxes(sa.R_w_x, -1, -2) @ sb.R_w_x), axis=1)
    return dict(rot=float(rot.max()), pos=float(np.linalg.norm(sa.p_w_x - sb.p_w_x, axis=1).max()),
                alpha=float(np.linalg.norm(sa.alpha_x - sb.alpha_x, axis=1).max()),
                acc=float(np.linalg.norm(sa.a_w - sb.a_w, axis=1).max()),
                alpha_rms=float(np.sqrt(np.mean(np.sum(sa.alpha_x ** 2, 1)))),
                acc_rms=float(np.sqrt(np.mean(np.sum(sa.a_w ** 2, 1)))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, nargs="+", default=[10.0, 30.0])
    ap.add_argument("--noise", type=float, default=3.0, help="VO noise, %% of the swing")
    ap.add_argument("--outliers", type=float, default=0.0, help="VO outliers, %% of the poses")
    ap.add_argument("--vo", type=Path, nargs="+", default=None,
                    help="saved VO (.npz of t (N,) [s] and T (N, 4, 4)) instead of the simulated VO")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/bench_camera_fit"))
    ap.add_argument("--save", type=Path, default=None)
    ap.add_argument("--compare", type=Path, default=None)
    args = ap.parse_args()
    cfg = SolveConfig()
    cases = [(f"{s:g} s", s) for s in args.seconds] if args.vo is None else [(p.stem, p) for p in args.vo]
    for label, case in cases:
        if args.vo is None:
            vo = simulated_vo(case, args.noise, args.cache, outlier_pct=args.outliers)
            name = f"fit_{case:g}s_noise{args.noise:g}_out{args.outliers:g}.npz"
        else:
            z = np.load(case)
            vo, name = Trajectory(z["t"], z["T"], "vo"), f"fit_{case.stem}.npz"
        dt = float(np.median(np.diff(vo.t)))
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            fit = fit_stage_one(vo, cfg, dt)
            times.append(time.perf_counter() - t0)
        s_rot, s_tr = fit.vo_sigmas
        print(f"{label} ({len(vo)} poses): fit_stage_one {' '.join(f'{x:.2f}' for x in times)} s "
              f"(min {min(times):.2f}); sigmas {s_rot:.3g} rad, {s_tr:.3g}; "
              f"lambda {fit.info.get('camera_fit', {}).get('smoothness')}")
        sp = fit.spline
        if args.save:
            args.save.mkdir(parents=True, exist_ok=True)
            np.savez(args.save / name, t0=sp.t0, dt=sp.dt, R=sp.R_ctrl, p=sp.p_ctrl, order=sp.order,
                     sigmas=np.array(fit.vo_sigmas))
        if args.compare:
            z = np.load(args.compare / name)
            ref = SplitPoseSpline(float(z["t0"]), float(z["dt"]), z["R"], z["p"], int(z["order"]))
            a = agreement(ref, sp, vo.t)
            print(f"  vs {args.compare}: rot {a['rot']:.3g} rad ({a['rot'] / s_rot:.3g} sigma_rot), "
                  f"pos {a['pos']:.3g} ({a['pos'] / s_tr:.3g} sigma_trans), alpha {a['alpha']:.3g} rad/s^2 "
                  f"(rms {a['alpha_rms']:.3g}), acc {a['acc']:.3g} /s^2 (rms {a['acc_rms']:.3g}); "
                  f"ref sigmas {z['sigmas'][0]:.4g}, {z['sigmas'][1]:.4g}")


if __name__ == "__main__":
    main()
