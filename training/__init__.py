"""Spring-model (DFN) datasets, model and training (installed as ``springgraph.training``).

- :class:`DeformationForceNet` (``forward(D (N,4,4)[, xi_D (N,6)]) -> (N,6) [f_c; alpha_c]``,
  ``predict``; ``uses_deformation_rate`` for ``inputs == "D+rate"`` models, which need the
  deformation rate ``xi_D`` of :mod:`springgraph.deformation`), a
  :class:`springgraph.models.protocol.SpringModel`
- :func:`load_model` / :func:`save_model` (one torch file, ``weights_only`` loadable)
- :func:`default_model_path` / :func:`load_default_model`: the shipped default-rig model
- :func:`load_recording` (:mod:`springgraph.recording`), :func:`build_dataset`,
  :func:`recording_samples`, :func:`train_model`, :func:`error_table`, :func:`train_from_recordings`
"""

from __future__ import annotations

from springgraph.recording import load_recording
from springgraph.training.config import TrainConfig, load_config
from springgraph.training.dataset import build_dataset, recording_samples
from springgraph.training.model import Architecture, DeformationForceNet, Inputs, TargetFrame, deformation_features
from springgraph.training.model_file import (
    FORMAT_VERSION,
    default_model_path,
    load_default_model,
    load_model,
    save_model,
)
from springgraph.training.pipeline import train_from_recordings
from springgraph.training.train import error_table, train_model

__all__ = [
    "Architecture",
    "DeformationForceNet",
    "FORMAT_VERSION",
    "Inputs",
    "TargetFrame",
    "TrainConfig",
    "build_dataset",
    "default_model_path",
    "deformation_features",
    "error_table",
    "load_config",
    "load_default_model",
    "load_model",
    "load_recording",
    "recording_samples",
    "save_model",
    "train_from_recordings",
    "train_model",
]
