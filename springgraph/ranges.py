"""Allowed ranges of numeric parameters, checked before any compute with the range in the message.

A :class:`Range` is an interval with open or closed ends; :func:`check_range` raises
:class:`~springgraph.errors.ConfigError` naming the parameter, the value (as a plain
number), the allowed range and the unit. Effects, rigs, the solver config and the
simulator's options all check their values this way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from springgraph.errors import ConfigError, fmt_num

__all__ = ["Range", "check_range"]


@dataclass(frozen=True)
class Range:
    """The interval ``lo .. hi`` (``None``: unbounded), ends closed unless ``lo_open`` / ``hi_open``."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    unit: str = ""

    def contains(self, v: float) -> bool:
        """True for a finite ``v`` inside the interval."""
        if not math.isfinite(v):
            return False
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            return False
        if self.hi is not None and (v >= self.hi if self.hi_open else v > self.hi):
            return False
        return True

    def describe(self) -> str:
        """``[0, 10]``, ``(-1, 1)``, ``> 0``, ``>= 1``: the interval as a user reads it, with the unit."""
        unit = f" {self.unit}" if self.unit and self.unit != "1" else ""
        if self.lo is not None and self.hi is not None:
            text = f"{'(' if self.lo_open else '['}{fmt_num(self.lo)}, {fmt_num(self.hi)}{')' if self.hi_open else ']'}"
        elif self.lo is not None:
            text = f"{'>' if self.lo_open else '>='} {fmt_num(self.lo)}"
        elif self.hi is not None:
            text = f"{'<' if self.hi_open else '<='} {fmt_num(self.hi)}"
        else:
            text = "any finite number"
        return text + unit


def check_range(value: Any, allowed: Range, what: str) -> float:
    """``value`` as a float when it is a number inside ``allowed``; else :class:`ConfigError`
    ``"<what> = <value> is outside the allowed range <range>"``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} must be a number, got {value!r}; allowed range {allowed.describe()}") from None
    if not allowed.contains(v):
        raise ConfigError(f"{what} = {fmt_num(v)} is outside the allowed range {allowed.describe()}")
    return v
