"""Benchmark of discovery under model-form mismatch (issue 17): naming, the unexplained flag, the gap left.

Conditions (seeds each; 2 training + 1 held-out recording of ``--seconds`` s, pattern C, hand-held,
mocap noise 0.05 mm / 0.02 deg as in ``bench_discovery.py``), always analysed with the nominal
default rig:

- ``own``: the project's simulator with the right rig, nothing hidden (expected: nothing named,
  ``unexplained`` false);
- ``own:<effect>``: the same with one hidden library effect (expected: that effect named alone,
  ``unexplained`` false);
- ``mismatch``: recordings from :func:`springgraph.sim_mismatch.mismatched_rig` (spring tip moved
  by ``--tip-shift`` m on the camera body, tilt coupling scaled by ``--tilt-coupling``), nothing
  hidden (expected: nothing named, ``unexplained`` true);
- ``mismatch:<effect>``: mismatched rig plus a hidden library effect (expected: that effect named
  alone, ``unexplained`` true).

Prints one markdown table: per condition the counts over seeds, the mean gap-left fraction and
the mean fraction of the held-out structured gap the nonparametric residual model closes (runs
where it ran, i.e. ``unexplained`` true).

    python benchmarks/bench_discovery_mismatch.py [--seeds 6] [--conditions own mismatch mismatch:com_offset ...]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from springgraph.discovery.data import KinematicsConfig, prepare_recording
from springgraph.discovery.stability import StabilityConfig
from springgraph.discovery.workflow import DiscoveryResult, WorkflowConfig, discover
from springgraph.rig import Rig, load_rig
from springgraph.sim_mismatch import SpringMismatch, mismatched_rig
from springgraph.simulator import simulate

#: hidden-effect sizes (simulator units), the same as benchmarks/bench_discovery.py and tests/test_discovery.py
TRUTH = {
    "damping": 0.05, "cubic_stiffness": 3.0, "coupling": 0.3, "com_offset": 0.01, "time_offset": 0.005,
    "coulomb_friction": 0.003, "air_drag": 0.08, "preload": 0.3,
}
NOISE = (5e-5, 0.02)


def run_case(condition: str, seed: int, seconds: float, mismatch: SpringMismatch,
             cfg: WorkflowConfig | None = None) -> DiscoveryResult:
    """One discovery run of ``condition`` (module docstring) at ``seed``."""
    kind, _, effect = condition.partition(":")
    effects = {effect: TRUTH[effect]} if effect else {}
    rig = load_rig()
    sim_rig: Rig = mismatched_rig(rig, mismatch) if kind == "mismatch" else rig
    recs = []
    for k in range(3):
        r = simulate(sim_rig, "C", seconds, seed=100 * seed + k, effects=effects, mocap_noise=NOISE)
        recs.append(prepare_recording(r.base, r.camera, rig.g_w, KinematicsConfig(), name=f"s{seed}r{k}"))
    analysis = rig.replace(beta=0.0) if effect == "damping" else rig
    return discover(recs[:2], recs[2:], analysis, cfg)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--tip-shift", type=float, nargs=3, default=(0.01, 0.0, 0.0), metavar=("X", "Y", "Z"))
    ap.add_argument("--tilt-coupling", type=float, default=1.0)
    ap.add_argument("--no-stability", action="store_true", help="run without the stability gate (for comparison)")
    ap.add_argument("--conditions", nargs="+", default=["own", "mismatch", "mismatch:com_offset"])
    a = ap.parse_args(argv)
    mismatch = SpringMismatch(tuple(a.tip_shift), a.tilt_coupling)
    cfg = WorkflowConfig(stability=StabilityConfig(enabled=False)) if a.no_stability else None
    print(f"mocap noise {NOISE[0] * 1e3:.3f} mm / {NOISE[1]} deg, {a.seconds:.0f} s recordings, 2 train + 1 test, "
          f"pattern C; mismatch {mismatch.to_dict()}; stability gate {'off' if a.no_stability else 'on'}; "
          f"seeds {a.first_seed}..{a.first_seed + a.seeds - 1}")
    print("| condition | expected named | named as expected | unexplained true | gap left (mean) | fallback closes (mean, min) "
          "| named (all runs) | s/run |")
    print("|---|---|---|---|---|---|---|---|")
    for cond in a.conditions:
        kind, _, effect = cond.partition(":")
        expect = [effect] if effect else []
        ok = unexpl = 0
        left, closed, dt, names = [], [], [], []
        for s in range(a.first_seed, a.first_seed + a.seeds):
            t0 = time.time()
            res = run_case(cond, s, a.seconds, mismatch, cfg)
            dt.append(time.time() - t0)
            ok += res.named == expect and not res.ambiguous
            unexpl += bool(res.unexplained)
            frac = res.model_form.gap_left_fraction if res.model_form is not None else None
            if frac is not None:
                left.append(frac)
            if res.fallback is not None:
                closed.append(res.fallback.heldout_gap_closed)
            names.append("+".join(res.named + ["~" + "/".join(g) for g in res.ambiguous]) or "-")
        lf = f"{np.mean(left):.2f}" if left else "-"
        fc = f"{np.mean(closed):.2f}, {np.min(closed):.2f} ({len(closed)} runs)" if closed else "-"
        print(f"| {cond} | {', '.join(expect) or 'nothing'} | {ok}/{a.seeds} | {unexpl}/{a.seeds} | {lf} | {fc} | "
              f"{' '.join(names)} | {np.mean(dt):.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
