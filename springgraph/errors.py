"""Exception hierarchy: one base class, one subclass per concern."""

from __future__ import annotations

from typing import Any


def fmt_num(x: Any) -> str:
    """A number as plain text for messages: ``0.1``, ``10``, ``1e+16``, ``nan``, full precision (shortest
    round-trip form), never ``np.float64(0.1)``; anything that is not a number as ``str(x)``."""
    try:
        v = float(x)
    except (TypeError, ValueError, OverflowError):
        return str(x)
    short = f"{v:g}"
    if abs(v) >= 1e6 and float(short) == v:
        return short  # 1e+09, not 1000000000
    text = repr(v)
    return text[:-2] if text.endswith(".0") else text


class SpringgraphError(Exception):
    """Base class of every error springgraph raises on purpose."""


class FormatError(SpringgraphError):
    """A file could not be parsed; the message names the file and line."""

    def __init__(self, path: str, line: int | None, message: str) -> None:
        where = f"{path}:{line}" if line is not None else str(path)
        super().__init__(f"{where}: {message}")
        self.path = str(path)
        self.line = line


class TrajectoryError(SpringgraphError):
    """Invalid trajectory data (NaN, non-monotonic time, shape mismatch)."""


class ConfigError(SpringgraphError):
    """Invalid or inconsistent configuration (rig YAML, solver config)."""


class ModelFileError(SpringgraphError):
    """A spring-model file is corrupt, from another version, or for another rig."""


class VOError(SpringgraphError):
    """Visual odometry failed (unreadable video, too few registered frames)."""


class OutputPathError(SpringgraphError):
    """An output path cannot be written: an existing file or non-empty folder (without overwrite),
    a parent that is a file, a read-only or unwritable folder; the message names the path."""


class EstimationError(SpringgraphError):
    """The estimator could not produce a result."""


class MissingExtraError(SpringgraphError):
    """An option needs an optional dependency that is not installed; the message names the pip extra."""
