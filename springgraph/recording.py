"""A recording folder: base and camera poses from motion capture (or the simulator), optional truth.

The one loader of recording folders; training (:mod:`springgraph.training.dataset`,
samples) and discovery (:mod:`springgraph.discovery.data`, kinematics) derive their
own quantities from the :class:`Recording` it returns. Layout (what
:func:`springgraph.simulator.write_simulation` writes)::

    base.tum   + camera.tum     TUM, float seconds          (tried first)
    base.csv   + camera.csv     EuRoC ground truth, ns
    base.txt   + camera.txt     any format read_trajectory reads
    truth.json                  optional: rig fingerprint, motion parameters, pattern, ...
    truth.npz                   optional: exact f_c, alpha_c, noise-free poses at the stamps

``base`` is ``T_w_b``, ``camera`` is ``T_w_c``, both in one gravity-aligned world
frame, z up (docs/conventions.md).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from springgraph.errors import FormatError, SpringgraphError
from springgraph.formats import read_trajectory
from springgraph.trajectory import Trajectory

__all__ = ["POSE_FILE_PAIRS", "Recording", "RecordingError", "load_recording", "read_truth", "folder_rig_fingerprint"]

POSE_FILE_PAIRS: tuple[tuple[str, str], ...] = (
    ("base.tum", "camera.tum"), ("base.csv", "camera.csv"), ("base.txt", "camera.txt"),
)
"""(base, camera) file names of a recording folder, in the order they are looked for."""


class RecordingError(SpringgraphError):
    """A folder is not a readable recording (missing pose files)."""


@dataclass(frozen=True)
class Recording:
    """One recording: ``base`` (``T_w_b``) and ``camera`` (``T_w_c``) trajectories, optional simulator truth.

    ``truth``: the ``truth.json`` mapping or None; ``truth_arrays``: the arrays
    of ``truth.npz`` or None.
    """

    name: str
    path: str
    base: Trajectory
    camera: Trajectory
    truth: dict | None = None
    truth_arrays: dict | None = None

    @property
    def rig_fingerprint(self) -> str | None:
        """The simulated rig's fingerprint (``truth.json``), None for real recordings."""
        return None if self.truth is None else self.truth.get("rig_fingerprint")

    @property
    def info(self) -> dict:
        """Simulation parameters from ``truth.json`` (None where absent)."""
        t = self.truth or {}
        return {k: t.get(k) for k in ("pattern", "orientation", "seed", "seconds", "intensity", "handheld", "rig_fingerprint")}


def load_recording(path: str | os.PathLike, name: str | None = None) -> Recording:
    """Read a recording folder (module docstring); ``name`` defaults to the folder's name.

    Raises :class:`RecordingError` without a pose-file pair and
    :class:`springgraph.errors.FormatError` on an unreadable file.
    """
    folder = Path(path)
    if not folder.is_dir():
        raise RecordingError(f"{folder}: not a recording folder")
    for b, c in POSE_FILE_PAIRS:
        if (folder / b).is_file() and (folder / c).is_file():
            base, camera = read_trajectory(folder / b), read_trajectory(folder / c)
            break
    else:
        raise RecordingError(f"{folder}: needs base.tum + camera.tum (or base.csv + camera.csv, EuRoC)")
    truth = read_truth(folder)
    arrays = None
    if (folder / "truth.npz").is_file():
        with np.load(folder / "truth.npz") as z:
            arrays = {k: z[k] for k in z.files}
    return Recording(name or folder.name, str(folder), base, camera, truth, arrays)


def read_truth(folder: str | os.PathLike) -> dict | None:
    """The ``truth.json`` mapping of a recording folder, or None when it has none.

    Raises :class:`~springgraph.errors.FormatError` (file and line) when it is not a JSON mapping.
    """
    path = Path(folder) / "truth.json"
    if not path.is_file():
        return None
    try:
        truth = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise FormatError(str(path), exc.lineno, f"invalid JSON: {exc.msg} (column {exc.colno})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FormatError(str(path), None, f"cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    if not isinstance(truth, dict):
        raise FormatError(str(path), None, f"expected a JSON object, got {type(truth).__name__}")
    return truth


def folder_rig_fingerprint(folder: str | os.PathLike) -> str | None:
    """The rig fingerprint the data in ``folder`` carry (``truth.json``'s ``rig_fingerprint``), or None."""
    truth = read_truth(folder)
    fp = None if truth is None else truth.get("rig_fingerprint")
    return fp if isinstance(fp, str) else None
