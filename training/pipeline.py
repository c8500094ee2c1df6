"""Recordings -> dataset -> split -> trained DFN -> model file and metrics.json (behind ``springgraph train``)."""

from __future__ import annotations

import os
import platform
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from springgraph.atomic import atomic_output_file
from springgraph.errors import OutputPathError
from springgraph.jsonable import write_json
from springgraph.outputs import check_output_file
from springgraph.training.config import SplitMode, TrainConfig
from springgraph.training.dataset import build_dataset, rig_fingerprint_of
from springgraph.training.model import DeformationForceNet, TargetFrame
from springgraph.training.model_file import FORMAT_VERSION, save_model
from springgraph.training.samples import SampleSet, Split, split_blocks, split_recordings
from springgraph.training.train import constant_error_table, error_table, train_model

METRICS_FORMAT = "springgraph-dfn-metrics/1"
VARIANT_NAMES = {TargetFrame.CAMERA: "normalised", TargetFrame.WORLD: "direct"}


@dataclass
class TrainReport:
    """What :func:`train_from_recordings` produced."""

    model: DeformationForceNet
    metrics: dict
    models: dict[TargetFrame, DeformationForceNet] = field(default_factory=dict)
    model_path: Path | None = None
    metrics_path: Path | None = None


def make_split(samples: SampleSet, cfg: TrainConfig, seed: int) -> Split:
    """The configured split (``blocks`` or ``recording``)."""
    s = cfg.split
    if s.mode is SplitMode.RECORDING:
        return split_recordings(samples, val_fraction=s.val_fraction, test_fraction=s.test_fraction, seed=seed)
    return split_blocks(samples, s.block_s, s.val_fraction, s.test_fraction, s.guard_s, seed=seed)


def evaluate_variant(model: DeformationForceNet, train: SampleSet, test: SampleSet) -> dict:
    """Test errors of ``model`` (camera frame) against spline targets and, where present, simulator truth.

    ``targets``: against the test split's spline-derived targets (the real-data protocol);
    ``truth``: against the simulator's exact ``[f_c; alpha_c]``, model fed the spline ``D`` (and ``xi_D``);
    ``truth_clean_D``: same, model fed the noise-free ``D`` (the learned function's own error);
    a ``"D+rate"`` model is fed the noise-free ``xi_D_true`` there, or the spline
    ``xi_D`` where the recordings give no true rate, as the table's ``xi_D``
    entry says (``"truth"`` / ``"spline (no true rate in the recordings)"``).
    """
    out = {"targets": error_table(model, test, "targets")}
    if test.y_true_c is not None:
        out["truth"] = error_table(model, test, "truth")
        if test.D_true is not None:
            clean = replace(test, D=test.D_true)
            rate_source = None
            if model.uses_deformation_rate:
                if test.xi_D_true is not None:
                    clean, rate_source = replace(clean, xi_D=test.xi_D_true), "truth"
                else:
                    rate_source = "spline (no true rate in the recordings)"
            out["truth_clean_D"] = error_table(model, clean, "truth")
            if rate_source is not None:
                out["truth_clean_D"]["xi_D"] = rate_source
    out["constant_predictor"] = constant_error_table(train, test, "truth" if test.y_true_c is not None else "targets")
    return out


def train_on_samples(
    samples: SampleSet,
    cfg: TrainConfig,
    seed: int = 0,
    progress: bool = False,
    variants: tuple[TargetFrame, ...] = (TargetFrame.CAMERA,),
    split: Split | None = None,
) -> tuple[dict[TargetFrame, DeformationForceNet], dict]:
    """Split, train one model per target frame in ``variants`` and evaluate; returns (models, metrics)."""
    split = split or make_split(samples, cfg, seed)
    train, val, test = samples.subset(split.train), samples.subset(split.val), samples.subset(split.test)
    models: dict[TargetFrame, DeformationForceNet] = {}
    metrics: dict = {
        "format": METRICS_FORMAT,
        "units": {"linear": "m/s^2", "angular": "rad/s^2", "frame": "camera", "errors": "absolute, per axis"},
        "split": {**split.description, "n_train": len(train), "n_val": len(val), "n_test": len(test)},
        "variants": {},
    }
    for frame in map(TargetFrame, variants):
        res = train_model(train, val, cfg.model, cfg.optim, frame, seed=seed, progress=progress)
        name = VARIANT_NAMES[frame]
        models[frame] = res.model
        metrics["variants"][name] = {
            "target_frame": frame.value,
            "inputs": res.model.inputs.value,
            "test": evaluate_variant(res.model, train, test),
            "training": {
                "time_s": res.time_s,
                "epochs": len(res.history),
                "best_epoch": res.best_epoch,
                "best_val_loss": res.best_val_loss,
                "stop_reason": res.stop_reason,
            },
        }
    return models, metrics


def train_from_recordings(
    rec_dirs: list[str | os.PathLike],
    out: str | os.PathLike | None,
    cfg: TrainConfig | None = None,
    seed: int = 0,
    progress: bool = False,
    compare_direct: bool = False,
    rig_fingerprint: str | None = None,
    metrics_path: str | os.PathLike | None = None,
    overwrite: bool = False,
) -> TrainReport:
    """Train the normalised DFN (and, with ``compare_direct``, the direct variant for the table).

    Writes ``out`` (model file) and ``metrics_path`` (default: ``metrics.json``
    next to ``out``) atomically, both or neither; both paths are checked before
    the recordings load (an existing file is refused unless ``overwrite``).
    ``rig_fingerprint`` defaults to the one in the recordings' ``truth.json``.
    """
    mpath = None
    if out is not None:
        mpath = Path(metrics_path) if metrics_path is not None else Path(out).with_name("metrics.json")
        if check_output_file(out, overwrite, rec_dirs) == check_output_file(mpath, overwrite, rec_dirs):
            raise OutputPathError(f"the model file and the metrics file are the same path {out}")
    cfg = cfg or TrainConfig()
    torch.set_num_threads(max(1, int(cfg.optim.threads)))
    t0 = time.perf_counter()
    samples, recs = build_dataset(rec_dirs, cfg.dataset, progress=progress)
    t_data = time.perf_counter() - t0
    fp = rig_fingerprint or rig_fingerprint_of(recs)
    direct = compare_direct and cfg.target_frame is TargetFrame.CAMERA
    variants = (cfg.target_frame,) + ((TargetFrame.WORLD,) if direct else ())
    models, metrics = train_on_samples(samples, cfg, seed, progress, variants)
    model = models[cfg.target_frame]
    metrics.update(
        {
            "model_format_version": FORMAT_VERSION,
            "rig_fingerprint": fp,
            "recordings": [{"name": r.name, "path": r.path, **r.info} for r in recs],
            "config": cfg.to_dict(),
            "seed": seed,
            "timing_s": {"dataset": t_data, "total": time.perf_counter() - t0},
            "machine": {"cpus": os.cpu_count(), "torch_threads": torch.get_num_threads(), "platform": platform.platform()},
        }
    )
    model.meta = {
        "rig": {"fingerprint": fp},
        "recordings": [r.name for r in recs],
        "metrics": metrics,
        "training": {"config": cfg.to_dict(), "seed": seed, "time_s": metrics["timing_s"]["total"]},
    }
    report = TrainReport(model=model, metrics=metrics, models=models)
    if out is not None and mpath is not None:
        with atomic_output_file(mpath) as tmp:  # renamed in place right after the model file: both or neither
            _write_metrics_text(metrics, tmp)
            report.model_path = save_model(model, out)
        report.metrics_path = mpath
    return report


def write_metrics(metrics: dict, path: str | os.PathLike) -> None:
    """``metrics.json`` (indented, stable keys), atomically."""
    with atomic_output_file(path) as tmp:
        _write_metrics_text(metrics, tmp)


def _write_metrics_text(metrics: dict, path: str | os.PathLike) -> None:
    write_json(path, metrics, default=_json_default)


def _json_default(x):
    if isinstance(x, (np.generic,)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)
