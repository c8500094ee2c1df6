"""The DFN model file: one ``torch.save`` of a plain dict, loadable with ``weights_only=True``.

Layout (``FORMAT_VERSION`` 2)::

    format           "springgraph-dfn"
    format_version   2 (version-1 files, which lack ``architecture.inputs``, load as ``inputs = "D"``)
    architecture     {hidden, depth, activation, inputs, n_in, n_out, input_representation}
                     inputs "D" (n_in 9) or "D+rate" (n_in 15: D's features, then
                     xi_D = vee(D^-1 dD/dt) [rad/s; m/s], springgraph.deformation)
    target_frame     "camera" (normalised [f_c; alpha_c]) or "world" (direct)
    gravity_w        [0, 0, -9.81] (springgraph.constants.G_W; m/s^2, world frame, z up)
    units            {input: ..., output: [...]} (strings)
    weights          {name: tensor} of the MLP
    normalisation    {input_mean (n_in,), input_std (n_in,), output_mean (6,), output_std (6,)}
    rig              {fingerprint: str or None, ...}
    recordings       [str, ...] the recordings it was trained on
    metrics          dict (metrics.json content)
    training         dict (config, seed, times)
    checksum         SHA-256 of architecture, target frame, gravity and all tensors
                     (detects silently corrupted weights)

Only tensors, lists, dicts, strings, numbers and None are stored, so the file
loads without unpickling code.
"""

from __future__ import annotations

import enum
import hashlib
import io
import json
import math
import os
import pickle
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch

from springgraph.atomic import atomic_output_file
from springgraph.constants import G_W
from springgraph.errors import ModelFileError
from springgraph.training.model import Architecture, DeformationForceNet, TargetFrame

FORMAT = "springgraph-dfn"
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
UNITS = {
    "input": "D = T_w_b^-1 T_w_c (4x4, translation m); features [p_b_c m; rot6d(R_b_c)]",
    "output": ["m/s^2", "m/s^2", "m/s^2", "rad/s^2", "rad/s^2", "rad/s^2"],
}
UNITS_RATE = {
    "input": UNITS["input"] + "; then xi_D = vee(D^-1 dD/dt) [omega_D rad/s; v_D m/s], camera frame",
    "output": UNITS["output"],
}
_DERIVED = ("n_in", "input_representation")  # follow from architecture.inputs
DEFAULT_MODEL_FILE = "data/dfn_default.pt"  # inside the springgraph package
_REQUIRED = ("format", "format_version", "architecture", "target_frame", "gravity_w", "weights", "normalisation", "checksum")


def _plain(x: Any) -> Any:
    """Convert numpy scalars/arrays and tuples into weights_only-loadable plain values."""
    if isinstance(x, enum.Enum):
        return _plain(x.value)
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().clone()
    if x is None or isinstance(x, (str, int, float, bool)):
        return x
    return str(x)


def content_checksum(content: dict) -> str:
    """SHA-256 over architecture, target frame, gravity and the bytes of weights and normalisation."""
    h = hashlib.sha256()
    head = {k: content.get(k) for k in ("architecture", "target_frame", "gravity_w")}
    h.update(json.dumps(head, sort_keys=True, default=str).encode())
    for group in ("weights", "normalisation"):
        tensors = content.get(group) or {}
        for name in sorted(tensors):
            v = tensors[name]
            h.update(f"{group}/{name}/".encode())
            if isinstance(v, torch.Tensor):
                h.update(f"{v.dtype}{tuple(v.shape)}".encode())
                h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def model_to_dict(model: DeformationForceNet) -> dict:
    """The file content of ``model`` (weights as they are, dtype kept)."""
    meta = model.meta
    content = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "architecture": model.architecture.to_dict(),
        "target_frame": model.target_frame.value,
        "gravity_w": list(model.gravity_w),
        "units": dict(UNITS_RATE if model.uses_deformation_rate else UNITS),
        "weights": {k: v.detach().cpu().clone() for k, v in model.mlp.state_dict().items()},
        "normalisation": {
            k: model.get_buffer(k).detach().cpu().clone()
            for k in ("input_mean", "input_std", "output_mean", "output_std")
        },
        "rig": _plain(meta.get("rig", {"fingerprint": None})),
        "recordings": _plain(meta.get("recordings", [])),
        "metrics": _plain(meta.get("metrics", {})),
        "training": _plain(meta.get("training", {})),
    }
    content["checksum"] = content_checksum(content)
    return content


def save_model(model: DeformationForceNet, path: str | os.PathLike) -> Path:
    """Write ``model`` to ``path`` atomically; returns the path."""
    content = model_to_dict(model)
    with atomic_output_file(path) as tmp:
        torch.save(content, tmp)
    return Path(path)


def _fail(path: str, msg: str) -> ModelFileError:
    return ModelFileError(f"{path}: {msg}")


def _architecture(raw: Any, version: int) -> Architecture:
    """The :class:`Architecture` of a file's ``architecture`` dict; ``n_in`` and
    ``input_representation`` must agree with ``inputs`` (absent in version 1: ``"D"``)."""
    if not isinstance(raw, dict):
        raise TypeError(f"architecture must be a dict, got {type(raw).__name__}")
    raw = dict(raw)
    if "inputs" not in raw:
        if version >= 2:
            raise ValueError("architecture lacks 'inputs' (\"D\" or \"D+rate\")")
        raw["inputs"] = "D"
    derived = {k: raw.pop(k) for k in _DERIVED if k in raw}
    arch = Architecture(**raw)
    for k, v in derived.items():
        if v != getattr(arch, k):
            raise ValueError(f"architecture {k} {v!r} does not match inputs {arch.inputs.value!r} (needs {getattr(arch, k)!r})")
    return arch


def model_from_dict(content: Any, source: str = "<dict>") -> DeformationForceNet:
    """Rebuild a :class:`DeformationForceNet` from a file dict, checking every field."""
    if not isinstance(content, dict):
        raise _fail(source, f"is not a springgraph model file (top level is {type(content).__name__}, not dict)")
    if content.get("format") != FORMAT:
        raise _fail(source, f"is not a springgraph model file (format {content.get('format')!r}, expected {FORMAT!r})")
    version = content.get("format_version")
    if version not in READABLE_VERSIONS:
        raise _fail(source, f"model file format version {version!r}; this springgraph reads versions {list(READABLE_VERSIONS)}")
    missing = [k for k in _REQUIRED if k not in content]
    if missing:
        raise _fail(source, f"model file lacks fields {missing}")
    try:
        arch = _architecture(content["architecture"], version)
        if arch.hidden < 1 or arch.depth < 0 or arch.n_in < 1 or arch.n_out < 1:
            raise ValueError("non-positive sizes")
        target = TargetFrame(content["target_frame"])
        model = DeformationForceNet(arch, target_frame=target, gravity_w=tuple(content["gravity_w"]))
    except (TypeError, ValueError) as exc:
        raise _fail(source, f"invalid architecture or metadata: {exc}") from None
    if len(model.gravity_w) != 3 or not all(math.isfinite(g) for g in model.gravity_w):
        raise _fail(source, f"invalid gravity_w {content['gravity_w']!r}")
    if not np.allclose(model.gravity_w, G_W, atol=0.05):
        raise _fail(source, f"model trained with gravity {model.gravity_w}, springgraph uses {G_W}")

    weights = content["weights"]
    norm = content["normalisation"]
    if not isinstance(weights, dict) or not isinstance(norm, dict):
        raise _fail(source, "weights and normalisation must be dicts of tensors")
    expected = model.mlp.state_dict()
    if set(weights) != set(expected):
        raise _fail(source, f"weight names {sorted(weights)} do not match the architecture {sorted(expected)}")
    dtypes = set()
    for name, ref in expected.items():
        w = weights[name]
        if not isinstance(w, torch.Tensor) or tuple(w.shape) != tuple(ref.shape):
            got = tuple(w.shape) if isinstance(w, torch.Tensor) else type(w).__name__
            raise _fail(source, f"weight {name!r} has shape {got}, architecture needs {tuple(ref.shape)}")
        if not torch.isfinite(w).all():
            raise _fail(source, f"weight {name!r} contains NaN or inf")
        dtypes.add(w.dtype)
    for name, n in (("input_mean", arch.n_in), ("input_std", arch.n_in), ("output_mean", arch.n_out), ("output_std", arch.n_out)):
        v = norm.get(name)
        if not isinstance(v, torch.Tensor) or tuple(v.shape) != (n,):
            got = tuple(v.shape) if isinstance(v, torch.Tensor) else type(v).__name__
            raise _fail(source, f"normalisation {name!r} has shape {got}, needs ({n},)")
        if not torch.isfinite(v).all() or (name.endswith("std") and not (v > 0).all()):
            raise _fail(source, f"normalisation {name!r} must be finite (and positive for std)")
        dtypes.add(v.dtype)
    if len(dtypes) != 1 or not next(iter(dtypes)).is_floating_point:
        raise _fail(source, f"tensors must share one floating dtype, got {sorted(map(str, dtypes))}")
    if content.get("checksum") != content_checksum(content):
        raise _fail(source, "checksum mismatch: weights or metadata were changed or corrupted after saving")
    model = model.to(next(iter(dtypes)))
    model.mlp.load_state_dict(weights)
    with torch.no_grad():
        for name in ("input_mean", "input_std", "output_mean", "output_std"):
            model.get_buffer(name).copy_(norm[name])
    model.meta = {
        "rig": content.get("rig") or {"fingerprint": None},
        "recordings": content.get("recordings") or [],
        "metrics": content.get("metrics") or {},
        "training": content.get("training") or {},
        "units": content.get("units") or dict(UNITS_RATE if model.uses_deformation_rate else UNITS),
    }
    model.eval()
    return model


def _torch_content(path: str, raw: bytes) -> Any:
    """``torch.load(..., weights_only=True)`` of a file's bytes; :class:`ModelFileError` in plain words
    (never torch's own advice, which suggests the unsafe ``weights_only=False``)."""
    not_model = "is not a springgraph model file"
    if not raw.startswith(_ZIP_MAGIC) and not raw.startswith(_PICKLE_MAGIC):
        kind = "an empty file" if not raw else ("a text file" if _looks_text(raw) else "not a torch archive")
        raise _fail(path, f"{not_model} ({kind}; model files are written by `springgraph train`)")
    try:
        return torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise _fail(path, f"{not_model} (it holds Python objects other than tensors and plain data, which "
                          "springgraph never loads)") from None
    except Exception as exc:  # torch raises RuntimeError, EOFError, KeyError, ... for damaged archives
        raise _fail(path, f"{not_model} (damaged torch archive: {type(exc).__name__})") from None


_ZIP_MAGIC = b"PK\x03\x04"  # torch.save's zip container
_PICKLE_MAGIC = b"\x80"  # torch's legacy (pre-1.6) pickle format starts with a protocol opcode


def _looks_text(raw: bytes) -> bool:
    head = raw[:4096]
    try:
        head.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return b"\x00" not in head


def load_model(
    path: str | os.PathLike,
    expected_rig_fingerprint: str | None = None,
    dtype: torch.dtype | None = None,
    require_fingerprint: bool = True,
) -> DeformationForceNet:
    """Load a DFN file written by :func:`save_model` (``torch.load(..., weights_only=True)``: no code is unpickled).

    ``expected_rig_fingerprint`` (``Rig.fingerprint()``): refuse a model trained
    for another rig; ``require_fingerprint=False`` accepts a model that carries no
    fingerprint at all. ``dtype`` (e.g. ``torch.float64``) casts the module.
    Raises :class:`ModelFileError` with the path and the reason on a file that is
    not a model file, a corrupt file, another format version, wrong shapes or a rig mismatch.
    """
    path = str(path)
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise _fail(path, f"cannot read model file: {exc.strerror or exc}") from None
    content = _torch_content(path, raw)
    model = model_from_dict(content, path)
    if expected_rig_fingerprint is not None:
        have = (model.meta.get("rig") or {}).get("fingerprint")
        if have is None and require_fingerprint:
            raise _fail(path, f"model carries no rig fingerprint; expected rig {expected_rig_fingerprint}")
        if have is not None and have != expected_rig_fingerprint:
            raise _fail(
                path,
                f"model was trained for rig {have}, not for this rig {expected_rig_fingerprint}; "
                "train a model for this rig (springgraph train)",
            )
    if dtype is not None:
        model = model.to(dtype)
    return model


def default_model_path() -> Path:
    """Path of the shipped default-rig DFN (``springgraph/data/dfn_default.pt``)."""
    return Path(resources.files("springgraph")) / DEFAULT_MODEL_FILE


def load_default_model(
    expected_rig_fingerprint: str | None = None, dtype: torch.dtype | None = None
) -> DeformationForceNet:
    """Load the shipped default-rig DFN (see :func:`load_model`)."""
    return load_model(default_model_path(), expected_rig_fingerprint, dtype)
