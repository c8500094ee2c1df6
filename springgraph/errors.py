"""Exception hierarchy: one base class, one subclass per concern."""

from __future__ import annotations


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
