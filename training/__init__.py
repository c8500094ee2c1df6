"""Spring-model (DFN) datasets, model and training (installed as ``springgraph.training``).

- :class:`SpringModel` (``forward(D (N,4,4)[, xi_D (N,6)]) -> (N,6) [f_c; alpha_c]``, ``predict``;
  ``uses_deformation_rate`` for ``inputs == "D+rate"`` models, which need the
  deformation rate ``xi_D`` of :mod:`springgraph.deformation`)
- :func:`load_model` / :func:`save_model` (one torch file, ``weights_only`` loadable)
- :func:`default_model_path` / :func:`load_default_model`: the shipped default-rig model
- :func:`build_dataset`, :func:`train_model`, :func:`train_from_recordings`
"""

from __future__ import annotations

from pathlib import Path

from springgraph.training.config import TrainConfig, load_config
from springgraph.training.model import Architecture, Inputs, SpringModel, TargetFrame, deformation_features
from springgraph.training.model_file import FORMAT_VERSION, load_model, save_model



def default_model_path() -> Path:
    """Path of the shipped default-rig DFN (``springgraph/data/dfn_default.pt``)."""
    import springgraph

    return Path(springgraph.__file__).resolve().parent / "data" / "dfn_default.pt"


def load_default_model(expected_rig_fingerprint: str | None = None, dtype=None) -> SpringModel:
    """Load the shipped default-rig DFN (see :func:`load_model`)."""
    return load_model(default_model_path(), expected_rig_fingerprint, dtype)


def __getattr__(name: str):
    # heavier parts (splines, simulator) load on first use
    if name in ("build_dataset", "load_recording", "recording_samples"):
        from springgraph.training import dataset

        return getattr(dataset, name)
    if name in ("train_model", "error_table"):
        from springgraph.training import train

        return getattr(train, name)
    if name == "train_from_recordings":
        from springgraph.training.pipeline import train_from_recordings

        return train_from_recordings
    raise AttributeError(name)


__all__ = [
    "Architecture",
    "FORMAT_VERSION",
    "Inputs",
    "SpringModel",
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
