"""Regenerate the default DFN training set: 16 simulated recordings of the default rig.

    python -m springgraph.training.default_data --out /tmp/dfn_set          # ~120 MB
    springgraph train /tmp/dfn_set/rec_* --out springgraph/data/dfn_default.pt \\
        --metrics springgraph/data/dfn_default_metrics.json \\
        --config configs/train.yaml --seed 0 --compare-direct

Recording ``i`` (0..15): pattern ``"ABCD"[i % 4]``, orientation
``(upright, side, inverted)[i % 3]`` (all 12 pattern x orientation pairs in
the first 12, four more upright/side/inverted/upright), duration 25-45 s,
intensity 0.8-1.2, handheld excitation on (1.0), mocap noise 0.3 mm and
0.1 deg at 360 Hz, simulator seed ``1000 + i``; rig ``configs/rig.yaml``.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass
from pathlib import Path

from springgraph.atomic import atomic_output_dir
from springgraph.errors import SpringgraphError
from springgraph.outputs import check_output_dir
from springgraph.progress import progress_bar
from springgraph.rig import load_rig
from springgraph.simulator import simulate, write_simulation

PATTERNS = ("A", "B", "C", "D")
ORIENTATIONS = ("upright", "side", "inverted")
DURATIONS_S = (30.0, 35.0, 25.0, 40.0, 45.0, 30.0, 35.0, 25.0, 40.0, 45.0, 30.0, 35.0, 40.0, 25.0, 45.0, 30.0)
INTENSITIES = (1.0, 0.8, 1.2, 1.0)
MOCAP_NOISE = (3e-4, 0.1)  # m, deg
RATE_HZ = 360.0
N_RECORDINGS = 16


@dataclass(frozen=True)
class RecordingSpec:
    """Parameters of one simulated recording."""

    name: str
    pattern: str
    orientation: str
    seconds: float
    intensity: float
    seed: int
    handheld: float = 1.0


def default_specs(n: int = N_RECORDINGS) -> list[RecordingSpec]:
    """The specs of the default set (see the module docstring)."""
    out = []
    for i in range(n):
        p, o = PATTERNS[i % 4], ORIENTATIONS[i % 3]
        out.append(
            RecordingSpec(
                name=f"rec_{i:02d}_{p}_{o}",
                pattern=p,
                orientation=o,
                seconds=DURATIONS_S[i % len(DURATIONS_S)],
                intensity=INTENSITIES[(i // 4) % len(INTENSITIES)],
                seed=1000 + i,
            )
        )
    return out


def generate(out_dir: str | os.PathLike, rig_path: str | os.PathLike | None = None, n: int = N_RECORDINGS,
             progress: bool = False, overwrite: bool = False) -> list[Path]:
    """Simulate and write the default set into ``out_dir/<name>/``, all or nothing (a non-empty
    ``out_dir`` is refused unless ``overwrite``, which replaces it whole); returns the recording folders."""
    check_output_dir(out_dir, overwrite, inputs=[rig_path])
    rig = load_rig(rig_path)
    specs = default_specs(n)
    it = progress_bar(specs, desc="simulate", unit="rec", progress=progress)
    with atomic_output_dir(out_dir, overwrite=overwrite) as stage:
        for s in it:
            res = simulate(rig, s.pattern, s.seconds, s.seed, s.orientation, s.intensity, s.handheld,
                           rate_hz=RATE_HZ, mocap_noise=MOCAP_NOISE)
            write_simulation(res, stage / s.name)
    return [Path(out_dir) / s.name for s in specs]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m springgraph.training.default_data", description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output folder (one sub-folder per recording)")
    ap.add_argument("--rig", default=None, help="rig YAML (default configs/rig.yaml)")
    ap.add_argument("-n", type=int, default=N_RECORDINGS, help="number of recordings (default 16)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing non-empty --out folder whole")
    args = ap.parse_args(argv)
    try:
        paths = generate(args.out, args.rig, args.n, progress=True, overwrite=args.overwrite)
    except SpringgraphError as exc:
        print(f"{ap.prog}: error: {exc}", file=sys.stderr)
        return 2
    print("\n".join(str(p) for p in paths))
    return 0


if __name__ == "__main__":
    sys.exit(main())
