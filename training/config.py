"""Training configuration (``configs/train.yaml``): model, dataset, split and optimiser sections.

Read with :func:`springgraph.config.config_from_mapping`: unknown keys, wrong
types and values outside an option's ``Enum`` raise :class:`ConfigError`
naming the file and the key.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from springgraph.config import config_from_mapping, config_to_mapping, read_yaml_mapping
from springgraph.errors import ConfigError
from springgraph.training.model import Architecture, TargetFrame, enum_member


class SplitMode(StrEnum):
    """How samples are dealt to train/val/test (:class:`SplitConfig`)."""

    BLOCKS = "blocks"  # contiguous time blocks of every recording
    RECORDING = "recording"  # whole recordings


class WeightDtype(StrEnum):
    """Floating dtype the network is trained in."""

    FLOAT32 = "float32"
    FLOAT64 = "float64"


@dataclass(frozen=True)
class DatasetConfig:
    """How recordings become samples ``(D, y)``.

    ``knot_spacing_s``: spline knot spacing (s) for base and camera fits.
    ``sample_rate_hz``: rate of the samples taken from the splines.
    ``trim_s``: dropped at both ends of each spline's valid range (s).
    ``fit_max_nfev``: Gauss-Newton evaluations of the spline fit (its linear
    initial fit is already close).
    """

    knot_spacing_s: float = 0.03
    sample_rate_hz: float = 120.0
    trim_s: float = 0.25
    huber: float | None = None
    fit_max_nfev: int | None = 3

    def __post_init__(self) -> None:
        if self.knot_spacing_s <= 0 or self.sample_rate_hz <= 0:
            raise ValueError("knot_spacing_s and sample_rate_hz must be positive")


@dataclass(frozen=True)
class SplitConfig:
    """Train/val/test split: ``blocks`` (contiguous time blocks in every recording) or ``recording``.

    ``guard_s``: samples this close to a block boundary are dropped (no
    spline-support leakage between splits).
    """

    mode: SplitMode = SplitMode.BLOCKS
    block_s: float = 4.0
    val_fraction: float = 0.15
    test_fraction: float = 0.15
    guard_s: float = 0.15

    def __post_init__(self) -> None:
        object.__setattr__(self, "mode", enum_member(SplitMode, self.mode, "split.mode"))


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
    dtype: WeightDtype = WeightDtype.FLOAT32
    loss: str = "mse"  # "mse"; any other value: smooth L1 (beta 1)

    def __post_init__(self) -> None:
        object.__setattr__(self, "dtype", enum_member(WeightDtype, self.dtype, "optim.dtype"))


@dataclass(frozen=True)
class TrainConfig:
    """``model`` (:class:`Architecture`: hidden, depth, activation, ``inputs`` "D" | "D+rate"),
    ``dataset``, ``split``, ``optim`` and ``target_frame``. Code defaults: ``inputs = "D"``
    (backward compatible); ``configs/train.yaml`` sets ``"D+rate"``."""

    model: Architecture = field(default_factory=Architecture)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    target_frame: TargetFrame = TargetFrame.CAMERA

    def __post_init__(self) -> None:
        object.__setattr__(self, "target_frame", enum_member(TargetFrame, self.target_frame, "target_frame"))

    def to_dict(self) -> dict:
        """Plain-data mapping (``Enum`` fields as their values): the YAML / metrics layout."""
        return config_to_mapping(self)

    def replace(self, **sections: Any) -> "TrainConfig":
        """Copy with some fields of sections replaced: ``replace(optim={"max_epochs": 3})``."""
        kw: dict[str, Any] = {}
        for name, value in sections.items():
            current = getattr(self, name)
            kw[name] = dataclasses.replace(current, **value) if isinstance(value, dict) else value
        return dataclasses.replace(self, **kw)


#: model keys that follow from ``inputs`` (:class:`Architecture`): accepted only if they agree
_DERIVED_MODEL_KEYS = tuple(f.name for f in dataclasses.fields(Architecture) if not f.init)


def config_from_dict(raw: dict | None, where: str = "train config") -> TrainConfig:
    """Build and check a :class:`TrainConfig` from a parsed YAML mapping (errors name ``where`` and the key)."""
    raw = raw or {}
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: top level must be a mapping")
    model = raw.get("model")
    derived: dict[str, Any] = {}
    if isinstance(model, dict):
        derived = {k: model[k] for k in _DERIVED_MODEL_KEYS if k in model}
        raw = {**raw, "model": {k: v for k, v in model.items() if k not in derived}}
    cfg = config_from_mapping(TrainConfig, raw, where)
    for k, v in derived.items():
        have = getattr(cfg.model, k)
        if v != have:
            raise ConfigError(f"{where}.model.{k}: {v!r} does not follow from the other keys (it is {have!r}; leave it out)")
    return cfg


def load_config(path: str | os.PathLike | None) -> TrainConfig:
    """Read ``configs/train.yaml``-style YAML; ``None`` gives the defaults."""
    if path is None:
        return TrainConfig()
    return config_from_dict(read_yaml_mapping(path, "train config"), f"{path}: train config")
