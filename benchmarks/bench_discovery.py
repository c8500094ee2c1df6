"""Benchmark of the model-discrepancy workflow: naming accuracy and gap shrink over effects x seeds.

For every effect of the library (at the realistic sizes of ``tests/test_discovery.py``)
and several seeds: simulate 2 training + 1 held-out recording (pattern C,
handheld), analyse with a base model lacking the effect, and record whether
exactly that effect was named, whether its CI covers the truth, and the
held-out gap shrink ``1 - after / before``, and how often the model-form check
called the final residual ``unexplained`` (it should not: the rig is right). Then the
false-positive rate with nothing hidden. Prints one table (markdown).

    python benchmarks/bench_discovery.py [--seeds 3] [--seconds 12] [--effects NAME ...]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from springgraph.discovery.data import KinematicsConfig, prepare_recording  # noqa: E402
from springgraph.discovery.workflow import discover  # noqa: E402
from springgraph.rig import load_rig  # noqa: E402
from springgraph.simulator import simulate  # noqa: E402

TRUTH = {
    "damping": 0.05, "cubic_stiffness": 3.0, "coupling": 0.3, "com_offset": 0.01, "time_offset": 0.005,
    "coulomb_friction": 0.003, "air_drag": 0.08, "preload": 0.3,
}
NOISE = (5e-5, 0.02)


def run_case(effects: dict, seed: int, seconds: float):
    rig = load_rig()
    recs = []
    for k in range(3):
        r = simulate(rig, "C", seconds, seed=100 * seed + k, effects=effects, mocap_noise=NOISE)
        recs.append(prepare_recording(r.base, r.camera, rig.g_w, KinematicsConfig(), name=f"s{seed}r{k}"))
    analysis = rig.replace(beta=0.0) if "damping" in effects else rig
    return discover(recs[:2], recs[2:], analysis)


def covers(step, effect: str) -> bool:
    truth = [0.0, 0.0, TRUTH[effect]] if effect == "com_offset" else [TRUTH[effect]]
    return all(lo <= t <= hi for (lo, hi), t in zip(step.ci.values(), truth))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--null-seeds", type=int, default=6)
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--effects", nargs="+", default=list(TRUTH))
    a = ap.parse_args(argv)
    print(f"mocap noise {NOISE[0] * 1e3:.3f} mm / {NOISE[1]} deg, {a.seconds:.0f} s recordings, 2 train + 1 test, pattern C")
    print("| effect | size | named exactly | CI covers truth | gap shrink (mean, min) | estimate (mean) | unexplained | s/run |")
    print("|---|---|---|---|---|---|---|---|")
    for eff in a.effects:
        ok = cov = unexpl = 0
        shrink, est, dt = [], [], []
        for s in range(a.seeds):
            t0 = time.time()
            res = run_case({eff: TRUTH[eff]}, s, a.seconds)
            dt.append(time.time() - t0)
            ok += res.named == [eff]
            unexpl += bool(res.unexplained)
            shrink.append(1.0 - res.gap["after"] / res.gap["before"])
            step = next((st for st in res.steps if st.effect == eff), None)
            if step is not None:
                cov += covers(step, eff)
                est.append(list(step.params.values())[-1])
        e = f"{np.mean(est):.4g}" if est else "-"
        print(f"| {eff} | {TRUTH[eff]} | {ok}/{a.seeds} | {cov}/{a.seeds} | {np.mean(shrink):.2f}, {np.min(shrink):.2f} | "
              f"{e} | {unexpl}/{a.seeds} | {np.mean(dt):.0f} |", flush=True)
    fp = null_unexpl = 0
    names: list[str] = []
    for s in range(a.null_seeds):
        res = run_case({}, 50 + s, a.seconds)
        fp += bool(res.named or res.ambiguous)
        null_unexpl += bool(res.unexplained)
        names += res.named + [n for g in res.ambiguous for n in g]
    print(f"\nnothing hidden: {fp}/{a.null_seeds} runs named something (false-positive rate {fp / a.null_seeds:.2f})"
          + (f"; named: {', '.join(names)}" if names else "") + f"; unexplained {null_unexpl}/{a.null_seeds}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
