"""Effect library: the physical effects a rig model may be missing, grouped by physics.

Names and parameter meanings are the simulator's (:data:`springgraph.simulator.EFFECTS`).
Each entry says which grey-box parameters the effect adds (fitted units, the
scale used to condition the fit) and how the fitted value is written back as
the simulator's effect parameter.

Identifiability notes (see also :mod:`springgraph.discovery.greybox`):

- ``preload`` (constant axial force ``P`` at the tip, ``U -= P e_vz``) is exactly
  an axial rest-length change ``e0_vz += P / K_zz``; the grey-box base model
  therefore keeps the axial rest length at the rig's geometry and fits only the
  other five rest-deformation components, so a named ``preload`` means
  "constant axial force or axial rest-length error".
- ``damping`` is fitted as ``beta`` [s] (``C6 = beta K6``, linear) and reported
  as the simulator's damping ratio ``zeta = beta omega_1 / 2`` of the lowest
  undamped mode of the fitted rig.
- ``time_offset`` and ``damping`` both add a quadrature (90 deg) component at a
  single frequency; only broad-band motion separates them.
"""

from __future__ import annotations

from dataclasses import dataclass

from springgraph.errors import ConfigError


@dataclass(frozen=True)
class EffectSpec:
    """One effect: ``params`` names (fitted units ``units``), ``scales`` (typical size), ``group``."""

    name: str
    group: str
    params: tuple[str, ...]
    units: tuple[str, ...]
    scales: tuple[float, ...]
    signature: str


LIBRARY: dict[str, EffectSpec] = {
    s.name: s
    for s in (
        EffectSpec("damping", "dissipation", ("beta",), ("s",), (1e-3,), "deflection rate de/dt"),
        EffectSpec("coulomb_friction", "dissipation", ("mu",), ("N m",), (1e-3,), "sign of rotational deflection rate"),
        EffectSpec("air_drag", "dissipation", ("c",), ("kg/m",), (1e-2,), "|v| v of the camera"),
        EffectSpec("cubic_stiffness", "elastic", ("kappa",), ("1/rad^2",), (1.0,), "cubed rotational deflection e^3"),
        EffectSpec("coupling", "elastic", ("rho",), ("1",), (0.05,), "axial deflection in torsion and vice versa"),
        EffectSpec("preload", "elastic", ("P",), ("N",), (0.05,), "constant axial force"),
        EffectSpec("com_offset", "geometry", ("r_x", "r_y", "r_z"), ("m", "m", "m"), (3e-3, 3e-3, 3e-3),
                   "alpha x r + omega x (omega x r)"),
        EffectSpec("time_offset", "timing", ("tau",), ("s",), (2e-3,), "time derivative of the output"),
    )
}

#: Default candidate order (ties are broken by it).
DEFAULT_LIBRARY: tuple[str, ...] = tuple(LIBRARY)


def spec(name: str) -> EffectSpec:
    """The :class:`EffectSpec` for ``name``; :class:`~springgraph.errors.ConfigError` naming the known ones."""
    try:
        return LIBRARY[name]
    except (KeyError, TypeError):
        raise ConfigError(f"unknown effect {name!r} (known effects: {', '.join(LIBRARY)})") from None
