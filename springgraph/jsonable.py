"""Plain-JSON conversion of nested results, and the one strict JSON writer of the package.

Every JSON file springgraph writes (``result.json``, ``metrics.json``, ``truth.json``,
``report.json``, the bench outputs, the VO cache) goes through :func:`dumps_json` /
:func:`write_json`: strict JSON (``allow_nan=False``), so a reader never meets a bare
``NaN`` or ``Infinity``. A non-finite number is written as ``null`` and, in the mapping
that holds it, a sibling ``"<key>_null_reason"`` says why (docs/architecture.md,
"Strict JSON"). A producer that knows the reason (e.g. "the marginal covariance is
singular") sets that sibling itself; otherwise the writer adds a generic one
("not a finite number: NaN").
"""

from __future__ import annotations

import enum
import json
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["NULL_REASON_SUFFIX", "to_jsonable", "strict_jsonable", "dumps_json", "write_json"]

NULL_REASON_SUFFIX = "_null_reason"
"""Suffix of the sibling key that explains a ``null`` written for a non-finite number."""


def to_jsonable(x: Any, nonfinite_as_null: bool = False) -> Any:
    """``x`` with dicts/lists/tuples walked, numpy arrays as lists, numpy scalars as Python scalars.

    ``nonfinite_as_null``: NaN and inf become ``None`` (strict JSON); otherwise they are kept.
    """
    if isinstance(x, dict):
        return {str(k): to_jsonable(v, nonfinite_as_null) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v, nonfinite_as_null) for v in x]
    if isinstance(x, np.ndarray):
        return to_jsonable(x.tolist(), nonfinite_as_null)
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        x = x.item()
    if nonfinite_as_null and isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _nonfinite_word(x: float) -> str:
    return "NaN" if math.isnan(x) else ("+inf" if x > 0 else "-inf")


def _walk(x: Any, default: Callable[[Any], Any] | None, found: list[str]) -> Any:
    """Plain-data copy of ``x``; non-finite floats become ``None`` and their words go to ``found``."""
    if isinstance(x, dict):
        return _strict_dict(x, default)
    if isinstance(x, (list, tuple)):
        return [_walk(v, default, found) for v in x]
    if isinstance(x, np.ndarray):
        return _walk(x.tolist(), default, found)
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        x = x.item()
    if isinstance(x, enum.Enum):
        return _walk(x.value, default, found)
    if isinstance(x, float):
        if math.isfinite(x):
            return x
        found.append(_nonfinite_word(x))
        return None
    if x is None or isinstance(x, (bool, int, str)):
        return x
    if isinstance(x, os.PathLike):
        return os.fspath(x)
    if default is not None:
        return _walk(default(x), None, found)
    raise TypeError(f"object of type {type(x).__name__} is not JSON serialisable")


def _strict_dict(d: dict, default: Callable[[Any], Any] | None) -> dict:
    out: dict = {}
    reasons: dict[str, str] = {}
    for k, v in d.items():
        key = str(k)
        found: list[str] = []
        out[key] = _walk(v, default, found)
        if found:
            words = sorted(set(found))
            if out[key] is None:
                reasons[key] = f"not a finite number: {words[0]}"
            else:
                reasons[key] = f"{len(found)} value(s) not finite ({', '.join(words)}), written as null"
    for key, why in reasons.items():
        out.setdefault(key + NULL_REASON_SUFFIX, why)  # a producer's own reason wins
    return out


def strict_jsonable(x: Any, default: Callable[[Any], Any] | None = None) -> Any:
    """Plain data of ``x`` that ``json.dumps(..., allow_nan=False)`` accepts.

    Numpy arrays and scalars, tuples, Enums (their value) and paths are converted;
    NaN and inf become ``None`` with a ``"<key>_null_reason"`` sibling in their mapping
    (module docstring). ``default`` converts any other object (as ``json.dumps``'s);
    without it such an object raises ``TypeError``.
    """
    found: list[str] = []
    return _walk(x, default, found)


def dumps_json(x: Any, indent: int | None = 2, default: Callable[[Any], Any] | None = None) -> str:
    """Strict JSON text of ``x`` (:func:`strict_jsonable`), ending in a newline when indented."""
    text = json.dumps(strict_jsonable(x, default), indent=indent, allow_nan=False)
    return text + "\n" if indent is not None else text


def write_json(path: str | os.PathLike, x: Any, indent: int | None = 2,
               default: Callable[[Any], Any] | None = None) -> None:
    """Write ``x`` as strict JSON (:func:`dumps_json`) to ``path`` (UTF-8).

    The text is built first, so a value that cannot be serialised leaves no file behind;
    callers write into a staging folder (``springgraph.atomic``) for all-or-nothing output.
    """
    text = dumps_json(x, indent, default)
    Path(path).write_text(text, encoding="utf-8")
