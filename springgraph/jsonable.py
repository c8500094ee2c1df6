"""Plain-JSON conversion of nested results (numpy arrays and scalars, tuples, dict keys)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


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
