"""Reading text input files: UTF-8 text with a line for every error, data lines, finite numbers.

Shared by the trajectory readers (:mod:`springgraph.formats`) and the intrinsics readers
(:mod:`springgraph.intrinsics_format`); every problem is a :class:`~springgraph.errors.FormatError`
naming the file and, where there is one, the line.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from pathlib import Path

from springgraph.errors import FormatError

__all__ = ["read_text", "data_lines", "parse_floats", "yaml_error_text"]

PathLike = str | os.PathLike


def read_text(path: PathLike) -> str:
    """The file's text with LF line ends (CRLF and CR converted); :class:`FormatError` (with the line of
    the first byte that is not UTF-8) when it cannot be read as text."""
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise FormatError(str(path), None, "file not found") from None
    except IsADirectoryError:
        raise FormatError(str(path), None, "is a folder, not a file") from None
    except OSError as exc:
        raise FormatError(str(path), None, f"cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise FormatError(str(path), line, f"not a UTF-8 text file (byte 0x{raw[exc.start]:02x})") from None
    return text.replace("\r\n", "\n").replace("\r", "\n")


def data_lines(text: str) -> Iterator[tuple[int, str]]:
    """(1-based line number, stripped line) for every non-blank, non-``#`` line."""
    for lineno, raw in enumerate(text.split("\n"), start=1):  # not splitlines(): \f, \x1c... are no line breaks
        line = raw.strip()
        if line and not line.startswith("#"):
            yield lineno, line


def parse_floats(path: PathLike, lineno: int, fields: list[str]) -> list[float]:
    """The tokens of line ``lineno`` as finite floats; :class:`FormatError` naming the column otherwise."""
    values = []
    for k, tok in enumerate(fields):
        try:
            v = float(tok)
        except ValueError:
            raise FormatError(str(path), lineno, f"column {k + 1}: not a number: {tok!r}") from None
        if not math.isfinite(v):
            raise FormatError(str(path), lineno, f"column {k + 1}: value is {tok!r} (NaN/inf not allowed)")
        values.append(v)
    return values


def yaml_error_text(exc: Exception) -> str:
    """One line for a PyYAML error: ``line L, column C: problem`` (1-based) where PyYAML marks it, else its first line;
    PyYAML's own text spans several lines (a quoted snippet and a caret)."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc).split("\n")[0]
    return f"line {mark.line + 1}, column {mark.column + 1}: {problem}" if mark is not None else problem
