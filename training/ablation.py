"""Ablations of the DFN, printed as markdown tables (the seed's normalisation and pattern tables).

    python -m springgraph.training.ablation normalisation REC_DIR ... [--config C] [--seed 0] [--max-time 60]
    python -m springgraph.training.ablation patterns      REC_DIR ... [--config C] [--seed 0] [--max-time 60]
    python -m springgraph.training.ablation inputs        REC_DIR ... [--config C] [--seed 0] [--max-time 60]
    python -m springgraph.training.ablation floor         REC_DIR ... [--config C] [--rig R] [--model M]

``normalisation``: the same split and network trained on camera-frame
targets ``[f_c; alpha_c]`` (normalised) and on world-frame targets
``[a_w - g_w; alpha_w]`` (direct). A direct model needs ``R_w_c`` to give a
camera-frame quantity; here its predictions are rotated into the camera
frame with the true (spline) ``R_w_c`` of each test sample, so both rows are
errors of the same camera-frame vectors (a favourable setting for the
direct model: the estimator would not know ``R_w_c``).

``inputs``: the same split and network fed ``D`` alone and ``D`` plus the
deformation rate ``xi_D`` (``"D+rate"``, a damping-aware model), both with
the configured target frame.

``floor``: no training. The rig's exact damped physics
(:class:`springgraph.models.exact.ExactSpringModel` with ``damping=True``)
fed what any learned model is fed: the spline-derived ``D`` and ``xi_D`` of
the mocap (all samples), against the simulator truth and against the spline
targets; with the true inputs (0 by construction, a check); the label noise
(targets vs truth); the constant predictor; and a DFN file (``--model``,
default the shipped one) on the same inputs. No model can beat the first row
on average: it is the noise floor the mocap puts on the errors.

``patterns``: held-out test = one whole recording per pattern (the last of
each pattern among the inputs); the rest is cut into train/val blocks. One
model per pattern trained on that pattern's recordings alone, one on all;
all evaluated on the same held-out recordings of all patterns.

Errors: per-axis mean absolute error, camera frame, linear m/s^2, angular
rad/s^2; against simulator truth where the recordings carry it, else against
the spline targets. Models are fed the spline-derived ``D`` (and, for
``"D+rate"`` models, the spline-derived ``xi_D``) of the test samples.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np

from springgraph.models.exact import ExactSpringModel
from springgraph.rig import DEFAULT_RIG_PATH, Rig, load_rig
from springgraph.training.config import TrainConfig, load_config
from springgraph.training.dataset import build_dataset, rig_fingerprint_of
from springgraph.training.model import DeformationForceNet, Inputs, TargetFrame
from springgraph.training.model_file import default_model_path, load_model
from springgraph.training.pipeline import make_split
from springgraph.training.samples import SampleSet, Split, split_blocks
from springgraph.training.train import axis_stats, error_table, markdown_table, predict_camera_frame, train_model


def _against(s: SampleSet) -> str:
    return "truth" if s.y_true_c is not None else "targets"


def normalisation_ablation(samples: SampleSet, cfg: TrainConfig, seed: int = 0) -> dict[str, dict]:
    """Rows ``normalised`` and ``direct``: test errors (camera frame) on one shared split."""
    split = make_split(samples, cfg, seed)
    train, val, test = samples.subset(split.train), samples.subset(split.val), samples.subset(split.test)
    rows = {}
    for frame, name in ((TargetFrame.CAMERA, "normalised"), (TargetFrame.WORLD, "direct")):
        res = train_model(train, val, cfg.model, cfg.optim, frame, seed=seed)
        rows[name] = error_table(res.model, test, _against(test))
    return rows


def inputs_ablation(samples: SampleSet, cfg: TrainConfig, seed: int = 0) -> dict[str, dict]:
    """Rows ``D`` and ``D+rate``: test errors (camera frame) on one shared split."""
    split = make_split(samples, cfg, seed)
    train, val, test = samples.subset(split.train), samples.subset(split.val), samples.subset(split.test)
    rows = {}
    for inputs in (Inputs.D, Inputs.D_RATE):
        arch = dataclasses.replace(cfg.model, inputs=inputs)
        res = train_model(train, val, arch, cfg.optim, cfg.target_frame, seed=seed)
        rows[inputs.value] = error_table(res.model, test, _against(test))
    return rows


def pattern_split(samples: SampleSet, cfg: TrainConfig, seed: int = 0) -> tuple[Split, dict[str, list[int]]]:
    """Test: the last recording of each pattern; train/val: blocks of the others. Returns split and pattern -> ids."""
    by_pattern: dict[str, list[int]] = {}
    for i, info in enumerate(samples.info or [{} for _ in samples.names]):
        by_pattern.setdefault(str(info.get("pattern") or "?"), []).append(i)
    test_ids = [ids[-1] for ids in by_pattern.values() if len(ids) > 1]
    is_test = np.isin(samples.recording, test_ids)
    rest_idx = np.nonzero(~is_test)[0]
    inner = split_blocks(samples.subset(rest_idx), cfg.split.block_s, cfg.split.val_fraction, 0.0, cfg.split.guard_s, seed)
    train = rest_idx[np.concatenate([inner.train, inner.test])]
    split = Split(train=train, val=rest_idx[inner.val], test=np.nonzero(is_test)[0],
                  description={"mode": "pattern_holdout", "test": [samples.names[i] for i in test_ids]})
    return split, by_pattern


def pattern_ablation(samples: SampleSet, cfg: TrainConfig, seed: int = 0) -> dict[str, dict]:
    """Rows ``pattern X only`` and ``all patterns``, all on the same held-out recordings."""
    split, by_pattern = pattern_split(samples, cfg, seed)
    test = samples.subset(split.test)
    rows = {}
    groups = {f"{p} only": ids for p, ids in sorted(by_pattern.items())}
    groups["all patterns"] = list(range(len(samples.names)))
    for name, ids in groups.items():
        tr = split.train[np.isin(samples.recording[split.train], ids)]
        va = split.val[np.isin(samples.recording[split.val], ids)]
        res = train_model(samples.subset(tr), samples.subset(va), cfg.model, cfg.optim, cfg.target_frame, seed=seed)
        rows[name] = error_table(res.model, test, _against(test))
    return rows


def floor_rows(samples: SampleSet, rig: Rig, model: DeformationForceNet | None = None) -> dict[str, dict]:
    """The ``floor`` table (module docstring): rows of per-axis absolute-error statistics."""
    if samples.y_true_c is None or samples.D_true is None:
        raise ValueError("the floor table needs simulated recordings (truth.npz with the true f_c, alpha_c and poses)")
    exact = ExactSpringModel(rig, damping=True)
    y_in = exact.predict(samples.D, samples.xi_D)  # an undamped rig's exact model ignores xi_D
    rows = {
        "exact physics, mocap inputs, vs truth": axis_stats(np.abs(y_in - samples.y_true_c)),
        "exact physics, mocap inputs, vs targets": axis_stats(np.abs(y_in - samples.y_c)),
        "targets vs truth (label noise)": axis_stats(np.abs(samples.y_c - samples.y_true_c)),
        "constant predictor vs truth": axis_stats(np.abs(samples.y_true_c - samples.y_true_c.mean(0))),
    }
    if samples.xi_D_true is not None:
        y_true_in = exact.predict(samples.D_true, samples.xi_D_true)
        rows["exact physics, true inputs, vs truth (check: 0)"] = axis_stats(np.abs(y_true_in - samples.y_true_c))
    if model is not None:
        y_m = predict_camera_frame(model, samples)
        rows[f"DFN ({model.architecture.inputs}), mocap inputs, vs truth"] = axis_stats(np.abs(y_m - samples.y_true_c))
        rows[f"DFN ({model.architecture.inputs}), mocap inputs, vs targets"] = axis_stats(np.abs(y_m - samples.y_c))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m springgraph.training.ablation", description=__doc__.splitlines()[0])
    ap.add_argument("which", choices=["normalisation", "patterns", "inputs", "floor"])
    ap.add_argument("recordings", nargs="+", metavar="REC_DIR")
    ap.add_argument("--config", default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-time", type=float, default=None, help="training budget per model (s)")
    ap.add_argument("--hidden", type=int, default=None, help="override the MLP width (reduced-size runs)")
    ap.add_argument("--rig", default=None, help="floor: rig YAML of the recordings (default: the shipped rig)")
    ap.add_argument("--model", default=None, help="floor: DFN file to score beside the physics (default: the shipped one)")
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    if args.max_time is not None:
        cfg = cfg.replace(optim={"max_time_s": args.max_time})
    if args.hidden is not None:
        cfg = cfg.replace(model={"hidden": args.hidden})
    samples, recs = build_dataset(args.recordings, cfg.dataset)
    if args.which == "floor":
        rig = load_rig(args.rig or DEFAULT_RIG_PATH)
        fp = rig_fingerprint_of(recs)
        if fp is not None and fp != rig.fingerprint():
            raise SystemExit(f"the recordings come from rig {fp}, not {rig.name} ({rig.fingerprint()}): pass --rig")
        model = load_model(args.model or default_model_path(), expected_rig_fingerprint=fp)
        print(f"floor: mean absolute error, camera frame (linear m/s^2, angular rad/s^2); "
              f"{len(args.recordings)} recordings, {len(samples)} samples, spline knots {cfg.dataset.knot_spacing_s} s")
        print(markdown_table(floor_rows(samples, rig, model)))
        return 0
    run = {"normalisation": normalisation_ablation, "patterns": pattern_ablation, "inputs": inputs_ablation}[args.which]
    rows = run(samples, cfg, args.seed)
    against = _against(samples)
    fed = "" if args.which == "inputs" else f", model inputs {cfg.model.inputs}"
    print(f"{args.which} ablation: test mean absolute error vs {against}, camera frame "
          f"(linear m/s^2, angular rad/s^2); {len(args.recordings)} recordings, seed {args.seed}{fed}")
    print(markdown_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
