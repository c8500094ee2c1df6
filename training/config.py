"""Training configuration (``configs/train.yaml``): model, dataset, split and optimiser sections."""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from springgraph.errors import ConfigError
from springgraph.training.model import Architecture


@dataclass(frozen=True)
class DatasetConfig:
    """How recordings become samples ``(D, y)``.

    ``knot_spacing_s``: spline knot spacing (s) for base and camera fits.
    ``sample_rate_hz``: rate of the samples taken from the splines.
    ``trim_s``: dropped at both ends of each spline's valid range (s).
    ``fit_max_nfev``: Gauss-Newton evaluations of the spline fit (its linear
    initial fit is already close; 3 converges on 0.1 deg noise).
    """

    knot_spacing_s: float = 0.03
    sample_rate_hz: float = 120.0
    trim_s: float = 0.25
    huber: float | None = None
    fit_max_nfev: int | None = 3


@dataclass(frozen=True)
class SplitConfig:
    """Train/val/test split: ``blocks`` (contiguous time blocks in every recording) or ``recording``.

    ``guard_s``: samples this close to a block boundary are dropped (no
    spline-support leakage between splits).
    """

    mode: str = "blocks"
    block_s: float = 4.0
    val_fraction: float = 0.15
    test_fraction: float = 0.15
    guard_s: float = 0.15


@dataclass(frozen=True)
class OptimConfig:
    """Adam with plateau learning-rate decay and early stopping on the validation loss."""

    batch_size: int = 512
    lr: float = 2e-3
    min_lr: float = 2e-5
    weight_decay: float = 0.0
    max_epochs: int = 300
    patience: int = 25
    lr_patience: int = 6
    lr_factor: float = 0.5
    max_time_s: float = 420.0
    threads: int = 1
    dtype: str = "float32"
    loss: str = "mse"


@dataclass(frozen=True)
class TrainConfig:
    """``model`` (:class:`Architecture`: hidden, depth, activation, ``inputs`` "D" | "D+rate"),
    ``dataset``, ``split``, ``optim`` and ``target_frame``. Code defaults: ``inputs = "D"``
    (backward compatible); ``configs/train.yaml`` sets ``"D+rate"``."""

    model: Architecture = field(default_factory=Architecture)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    target_frame: str = "camera"

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def replace(self, **sections: Any) -> "TrainConfig":
        """Copy with some fields of sections replaced: ``replace(optim={"max_epochs": 3})``."""
        kw: dict[str, Any] = {}
        for name, value in sections.items():
            current = getattr(self, name)
            kw[name] = dataclasses.replace(current, **value) if isinstance(value, dict) else value
        return dataclasses.replace(self, **kw)


def _section(cls, raw: Any, name: str):
    if raw is None:
        return cls()
    if not isinstance(raw, dict):
        raise ConfigError(f"train config: section {name!r} must be a mapping")
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise ConfigError(f"train config: unknown keys {unknown} in section {name!r} (known: {sorted(known)})")
    # fields that follow from others (Architecture.n_in from inputs) may be given only if they agree
    derived = {f.name: raw[f.name] for f in dataclasses.fields(cls) if not f.init and f.name in raw}
    try:
        obj = cls(**{k: v for k, v in raw.items() if k not in derived})
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"train config: section {name!r}: {exc}") from None
    for k, v in derived.items():
        if v != getattr(obj, k):
            raise ConfigError(f"train config: section {name!r}: {k} {v!r} does not follow from the other keys "
                              f"(it is {getattr(obj, k)!r}; leave it out)")
    return obj


def config_from_dict(raw: dict | None) -> TrainConfig:
    """Build and check a :class:`TrainConfig` from a parsed YAML mapping."""
    raw = raw or {}
    if not isinstance(raw, dict):
        raise ConfigError("train config: top level must be a mapping")
    unknown = sorted(set(raw) - {"model", "dataset", "split", "optim", "target_frame"})
    if unknown:
        raise ConfigError(f"train config: unknown sections {unknown}")
    cfg = TrainConfig(
        model=_section(Architecture, raw.get("model"), "model"),
        dataset=_section(DatasetConfig, raw.get("dataset"), "dataset"),
        split=_section(SplitConfig, raw.get("split"), "split"),
        optim=_section(OptimConfig, raw.get("optim"), "optim"),
        target_frame=str(raw.get("target_frame", "camera")),
    )
    if cfg.target_frame not in ("camera", "world"):
        raise ConfigError(f"train config: target_frame must be 'camera' or 'world', got {cfg.target_frame!r}")
    if cfg.split.mode not in ("blocks", "recording"):
        raise ConfigError(f"train config: split.mode must be 'blocks' or 'recording', got {cfg.split.mode!r}")
    if cfg.optim.dtype not in ("float32", "float64"):
        raise ConfigError(f"train config: optim.dtype must be float32 or float64, got {cfg.optim.dtype!r}")
    if cfg.dataset.knot_spacing_s <= 0 or cfg.dataset.sample_rate_hz <= 0:
        raise ConfigError("train config: knot_spacing_s and sample_rate_hz must be positive")
    return cfg


def load_config(path: str | os.PathLike | None) -> TrainConfig:
    """Read ``configs/train.yaml``-style YAML; ``None`` gives the defaults."""
    if path is None:
        return TrainConfig()
    try:
        raw = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read train config: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: invalid YAML: {exc}") from None
    try:
        return config_from_dict(raw)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
