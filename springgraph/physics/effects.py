"""Applying a rig's effects: :func:`resolve_effects` turns a :class:`~springgraph.rig.Rig`
and ``{effect name: parameter}`` (see :data:`~springgraph.physics.params.EFFECTS`)
into the numeric :class:`~springgraph.physics.params.Physics` the dynamics uses.

The ``damping`` effect is a damping ratio of the lowest upright swing mode, so
resolving it needs the undamped rig's modes (:mod:`springgraph.physics.modes`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from springgraph.errors import ConfigError, fmt_num
from springgraph.physics.modes import modes
from springgraph.physics.params import EFFECT_RANGES, EFFECTS, Physics, RigParameters
from springgraph.ranges import check_range


__all__ = ["resolve_effects", "as_physics"]


def _float_param(name: str, value: Any) -> float:
    """The parameter of effect ``name`` as a float inside :data:`EFFECT_RANGES` (else :class:`ConfigError`)."""
    if isinstance(value, bool):
        raise ConfigError(f"effect {name!r}: parameter must be a number, got {value!r}")
    return check_range(value, EFFECT_RANGES[name], f"effect {name!r}")


def _physics(rig: RigParameters, **over: Any) -> Physics:
    base = dict(
        mass=rig.mass, J=rig.J, T_b_root=rig.T_b_root, T_k_tip=rig.T_c_tip, e0=rig.e0, K6=rig.K6, beta=rig.beta,
        cubic=rig.cubic, preload=0.0, coulomb=0.0, air_drag=0.0, r_c=np.zeros(3), time_offset=0.0, g_w=rig.g_w,
    )
    base.update(over)
    return Physics(**base)


def resolve_effects(rig: RigParameters, effects: dict | None = None) -> Physics:
    """Numeric parameters of ``rig`` with its own effects and ``effects`` (argument wins) applied.

    Raises :class:`ConfigError` on an unknown effect name or a parameter outside its
    :data:`~springgraph.physics.params.EFFECT_RANGES` range (the message gives the range).
    """
    merged = dict(rig.effects)
    merged.update(effects or {})
    over: dict[str, Any] = {}
    record: dict[str, Any] = {}
    zeta = None
    for name, value in merged.items():
        if name not in EFFECTS:
            raise ConfigError(f"unknown effect {name!r} (choose from {', '.join(EFFECTS)})")
        if name == "com_offset":
            try:
                arr = np.atleast_1d(np.asarray(value, dtype=float)) if not isinstance(value, str) else None
            except (TypeError, ValueError):
                arr = None
            if arr is None or arr.shape not in ((1,), (3,)) or not np.all(np.isfinite(arr)):
                raise ConfigError(f"effect 'com_offset': need metres as a float or 3 numbers, got {value!r}")
            for x in arr:
                check_range(x, EFFECT_RANGES[name], "effect 'com_offset' (each component)")
            over["r_c"] = np.array([0.0, 0.0, arr[0]]) if arr.shape == (1,) else arr
            record[name] = float(arr[0]) if arr.shape == (1,) else arr.tolist()
            continue
        v = _float_param(name, value)
        record[name] = v
        if name == "damping":
            zeta = v
        elif name == "cubic_stiffness":
            over["cubic"] = v
        elif name == "coupling":
            K = rig.K6.copy()
            k = v * math.sqrt(K[2, 2] * K[5, 5])
            K[2, 5] += k
            K[5, 2] += k
            if np.linalg.eigvalsh(K).min() <= 0:
                raise ConfigError(f"effect 'coupling': rho = {fmt_num(v)} makes this rig's K6 indefinite (not SPD); "
                                  "use a smaller |rho|")
            over["K6"] = K
        elif name == "time_offset":
            over["time_offset"] = v
        elif name in ("coulomb_friction", "air_drag"):
            over["coulomb" if name == "coulomb_friction" else "air_drag"] = v
        elif name == "preload":
            over["preload"] = v
    if zeta is not None:
        over["beta"] = 0.0
        undamped = _physics(rig, **over)
        w1 = 2 * np.pi * modes(undamped)[0][0]
        over["beta"] = 2.0 * zeta / w1 if zeta > 0 else 0.0
    phys = _physics(rig, **over)
    return Physics(**{**phys.__dict__, "effects": record})


def as_physics(rig: RigParameters | Physics, effects: dict | None) -> Physics:
    """``rig`` resolved with ``effects``; a :class:`Physics` passes through (then ``effects`` must be empty)."""
    if isinstance(rig, Physics):
        if effects:
            raise ConfigError("pass effects with a Rig, not with resolved Physics")
        return rig
    return resolve_effects(rig, effects)
