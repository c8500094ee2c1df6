"""Benchmark: 30 s of pattern C on the default rig (target: whole CLI run < 15 s on 2 cores).

Run: ``python benchmarks/bench_simulate.py [--seconds 30] [--repeat 1]``. Prints the time of
``simulate`` (integration + outputs), ``write_simulation`` and the full ``springgraph simulate``
command (process start, imports, simulation, files), plus the RK4 step rate.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--pattern", default="C")
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()

    from springgraph.rig import load_rig
    from springgraph.simulator import simulate, write_simulation

    rig = load_rig()
    for r in range(args.repeat):
        t0 = time.perf_counter()
        res = simulate(rig, args.pattern, seconds=args.seconds, seed=1)
        t1 = time.perf_counter()
        with tempfile.TemporaryDirectory() as d:
            write_simulation(res, d)
            t2 = time.perf_counter()
        integ = res.truth["integrator"]
        steps = (args.seconds + res.truth["motion"]["preroll_s"]) * integ["rate_hz"]
        print(f"[{r}] simulate {args.seconds:g} s pattern {args.pattern}: {t1 - t0:.2f} s "
              f"(RK4 {integ['rate_hz']:.0f} Hz, {steps / (t1 - t0):.0f} steps/s), write {t2 - t1:.2f} s")
    with tempfile.TemporaryDirectory() as d:
        cmd = [sys.executable, "-m", "springgraph.cli.main", "simulate", "--pattern", args.pattern,
               "--seconds", str(args.seconds), "--seed", "1", "--out", str(Path(d) / "sim"), "--no-progress"]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
    print(f"springgraph simulate --seconds {args.seconds:g}: {wall:.2f} s wall (target < 15 s for 30 s)")
    s = res.truth["stats"]
    print(f"swing rms {s['swing_rms_deg']:.1f} deg / {s['swing_rms_cm']:.2f} cm, max {s['swing_max_deg']:.1f} deg / "
          f"{s['swing_max_cm']:.2f} cm, static sag {s['static_sag_cm']:.2f} cm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
