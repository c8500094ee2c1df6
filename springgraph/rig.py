"""Spring-mounted camera rig: geometry, mass properties and spring stiffness (SI units).

Frames (docs/conventions.md, docs/physics.md):

- ``b`` base (handle / robot flange), prescribed motion ``T_w_b(t)``.
- ``root`` the spring's reference frame, fixed in the base: ``T_b_root``. For the
  beam model it is the unloaded tip pose (the clamp sits ``L`` below it, along -z).
- ``tip`` the spring's free end, fixed on the camera: ``T_c_tip``.
- ``c`` the camera body frame: origin at the camera's centre of mass (COM),
  axes of the optical frame (OpenCV: x right, y down, z forward). The optical
  centre coincides with the COM unless the ``com_offset`` effect moves it.

Deflection of the tip (6-vector, tangent order ``[omega, v]``)::

    e = Log(T_b_root^-1 T_w_b^-1 T_w_c T_c_tip) - e0

Elastic potential (J)::

    U(e) = 1/2 e^T K6 e + cubic/4 * sum_{i in rot} K6_ii e_i^4

``K6`` (6x6, SPD, ``[rot; trans]`` order, units N m/rad, N/rad, N/m) is built
from physical coil-spring parameters (``spring.model: coil``, the default rig),
from cantilever parameters (``spring.model: beam``) (both in :mod:`springgraph.stiffness`)
or given as a matrix / diagonal. Damping ``C6 = beta K6`` (``beta`` in s).
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from springgraph.atomic import atomic_output_file
from springgraph.config import read_yaml_mapping
from springgraph.constants import GRAVITY
from springgraph.errors import ConfigError
from springgraph.jsonable import to_jsonable
from springgraph.lie import make_T, so3_exp
from springgraph.physics.effects import resolve_effects
from springgraph.ranges import Range, check_range
from springgraph.resources import config_path
from springgraph.stiffness import beam_stiffness, coil_stiffness

__all__ = ["Rig", "load_rig", "rig_from_dict", "beam_stiffness", "coil_stiffness", "DEFAULT_RIG_PATH", "DECOUPLED_RIG_PATH"]

DEFAULT_RIG_PATH = config_path("rig.yaml")
DECOUPLED_RIG_PATH = config_path("rig_decoupled.yaml")


RIG_RANGES: dict[str, Range] = {
    "mass": Range(0.0, 1e3, lo_open=True, unit="kg"),
    "gravity": Range(0.0, 100.0, lo_open=True, unit="m/s^2"),
    "beta": Range(0.0, 1.0, unit="s"),  # C6 = beta K6; the default rig has 0.002 s
    "cubic": Range(0.0, 1e4, unit="1/rad^2"),
}
"""Allowed ranges of the rig's scalar parameters (K6 and J must be SPD, checked as well)."""


@dataclass(frozen=True, eq=False)
class Rig:
    """Physical rig parameters (SI units; see module docstring for frames).

    - ``mass`` m [kg]; ``J`` (3,3) inertia about the COM in the camera frame [kg m^2].
    - ``T_b_root`` (4,4) spring root in the base frame; ``T_c_tip`` (4,4) spring tip in
      the camera (COM) frame; ``e0`` (6,) rest deflection ``Log(T_root_tip)`` of the
      unloaded spring [rad, m] (zero for the beam model).
    - ``K6`` (6,6) SPD stiffness in ``[rot; trans]`` order; ``cubic`` hardening of the
      rotational axes [1/rad^2] (stiffness grows by ``1 + cubic * e_i^2``).
    - ``beta`` [s]: damping ``C6 = beta K6``; ``gravity`` [m/s^2], ``g_w = [0, 0, -gravity]``.
    - ``spring``: the physical parameters ``K6`` was built from (empty if given directly).
    - ``effects``: switched-on effects (see :data:`springgraph.physics.params.EFFECTS`), name -> parameter.
    """

    mass: float
    J: np.ndarray
    T_b_root: np.ndarray
    T_c_tip: np.ndarray
    e0: np.ndarray
    K6: np.ndarray
    cubic: float = 0.0
    beta: float = 0.0
    gravity: float = GRAVITY
    spring: dict = field(default_factory=dict)
    effects: dict = field(default_factory=dict)
    name: str = "rig"
    source: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        for name in ("J", "T_b_root", "T_c_tip", "e0", "K6"):
            object.__setattr__(self, name, np.array(getattr(self, name), dtype=np.float64))
        for name in ("mass", "cubic", "beta", "gravity"):
            object.__setattr__(self, name, float(getattr(self, name)))
        self.validate()

    def __eq__(self, other: object) -> bool:
        """Equal physical parameters and name (``source`` ignored)."""
        return isinstance(other, Rig) and self.to_dict() == other.to_dict()

    __hash__ = None  # mutable numpy fields

    # ------------------------------------------------------------------ checks
    def _err(self, msg: str) -> ConfigError:
        where = f"{self.source}: " if self.source else ""
        return ConfigError(f"{where}rig: {msg}")

    def validate(self) -> None:
        """Raise :class:`ConfigError` on non-physical values (non-SPD K6 or J, m <= 0, ...)."""
        values = vars(self)
        for name, allowed in RIG_RANGES.items():
            try:
                check_range(values[name], allowed, name)
            except ConfigError as exc:
                raise self._err(str(exc)) from None
        shapes = {"J": (3, 3), "T_b_root": (4, 4), "T_c_tip": (4, 4), "e0": (6,), "K6": (6, 6)}
        for name, shape in shapes.items():
            a = getattr(self, name)
            if a.shape != shape:
                raise self._err(f"{name} must have shape {shape}, got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise self._err(f"{name} contains NaN or inf")
        for name, M in (("J (inertia)", self.J), ("K6 (stiffness)", self.K6)):
            if not np.allclose(M, M.T, rtol=1e-9, atol=1e-12 * max(1.0, np.abs(M).max())):
                raise self._err(f"{name} must be symmetric")
            ev = np.linalg.eigvalsh(0.5 * (M + M.T))
            if ev.min() <= 0:
                raise self._err(f"{name} must be symmetric positive definite (smallest eigenvalue {ev.min():.3g}, "
                                "allowed > 0)")
        for name in ("T_b_root", "T_c_tip"):
            T = getattr(self, name)
            R = T[:3, :3]
            if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
                raise self._err(f"{name} rotation is not a rotation matrix")
            if not np.allclose(T[3], [0, 0, 0, 1]):
                raise self._err(f"{name} last row must be [0, 0, 0, 1]")
        if not isinstance(self.effects, dict):
            raise self._err("effects must be a mapping name -> parameter")

    # ------------------------------------------------------------- derived
    @property
    def g_w(self) -> np.ndarray:
        """Gravity in the world frame [m/s^2], z up."""
        return np.array([0.0, 0.0, -self.gravity])

    @property
    def C6(self) -> np.ndarray:
        """Damping matrix ``beta K6`` [N m s/rad, N s/m]."""
        return self.beta * self.K6

    def replace(self, **changes: Any) -> "Rig":
        """Copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def with_effects(self, effects: dict | None) -> "Rig":
        """Copy whose ``effects`` are this rig's merged with ``effects`` (argument wins)."""
        merged = dict(self.effects)
        merged.update(effects or {})
        return replace(self, effects=merged)

    # ---------------------------------------------------------- serialise
    def to_dict(self) -> dict:
        """Plain-JSON/YAML dict; ``rig_from_dict(rig.to_dict())`` gives an equal rig."""
        return {
            "name": self.name,
            "units": "SI: kg, m, s, rad, N",
            "mass": self.mass,
            "inertia": self.J.tolist(),
            "gravity": self.gravity,
            "T_b_root": {"R": self.T_b_root[:3, :3].tolist(), "p": self.T_b_root[:3, 3].tolist()},
            "T_c_tip": {"R": self.T_c_tip[:3, :3].tolist(), "p": self.T_c_tip[:3, 3].tolist()},
            "spring": to_jsonable(self.spring),
            "K6": self.K6.tolist(),
            "e0": self.e0.tolist(),
            "cubic": self.cubic,
            "beta": self.beta,
            "effects": to_jsonable(self.effects),
        }

    def fingerprint(self) -> str:
        """Stable 16-hex-digit hash of the physical parameters (name and source excluded)."""
        d = self.to_dict()
        d.pop("name")
        d.pop("units")
        d["spring"] = {}  # K6 and e0 carry the physics; the way they were specified does not matter
        text = json.dumps(_rounded(d), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def save(self, path: str | os.PathLike) -> None:
        """Write as YAML (atomically)."""
        with atomic_output_file(path) as tmp:
            tmp.write_text(yaml.safe_dump(self.to_dict(), sort_keys=False), encoding="utf-8")


def _rounded(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _rounded(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_rounded(v) for v in x]
    if isinstance(x, float):
        return float(f"{x:.12g}")
    return x


# ---------------------------------------------------------------------- parsing


def _num(src: str, d: dict, key: str, default: Any = None) -> float:
    if key not in d:
        if default is None:
            raise ConfigError(f"{src}: rig: missing '{key}'")
        return float(default)
    try:
        v = float(d[key])
    except (TypeError, ValueError):
        raise ConfigError(f"{src}: rig: '{key}' must be a number, got {d[key]!r}") from None
    if not np.isfinite(v):
        raise ConfigError(f"{src}: rig: '{key}' must be finite")
    return v


def _array(src: str, value: Any, shape: tuple, what: str) -> np.ndarray:
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"{src}: rig: '{what}' must be numeric, got {value!r}") from None
    if a.shape != shape:
        raise ConfigError(f"{src}: rig: '{what}' must have shape {shape}, got {a.shape}")
    return a


def _pose(src: str, node: Any, what: str) -> np.ndarray:
    """Pose from ``{p: [3], R: 3x3 | rotvec: [3] (rad) | rotvec_deg: [3]}`` or a 4x4 matrix."""
    if node is None:
        return np.eye(4)
    if isinstance(node, list):
        return _array(src, node, (4, 4), what)
    if not isinstance(node, dict):
        raise ConfigError(f"{src}: rig: '{what}' must be a mapping with p and R/rotvec")
    p = _array(src, node.get("p", [0, 0, 0]), (3,), f"{what}.p")
    if "R" in node:
        R = _array(src, node["R"], (3, 3), f"{what}.R")
    elif "rotvec" in node:
        R = so3_exp(_array(src, node["rotvec"], (3,), f"{what}.rotvec"))
    elif "rotvec_deg" in node:
        R = so3_exp(np.radians(_array(src, node["rotvec_deg"], (3,), f"{what}.rotvec_deg")))
    else:
        R = np.eye(3)
    return make_T(R, p)


def _spring(src: str, d: dict) -> tuple[np.ndarray, np.ndarray | None, dict]:
    """Stiffness K6 (and default rest deflection e0) from the ``spring`` block."""
    sp = d.get("spring")
    if sp is None:
        if "K6" not in d:
            raise ConfigError(f"{src}: rig: need a 'spring' block or a 'K6' matrix")
        return _array(src, d["K6"], (6, 6), "K6"), None, {}
    if not isinstance(sp, dict):
        raise ConfigError(f"{src}: rig: 'spring' must be a mapping")
    model = sp.get("model", "beam")
    params = dict(sp)
    if model == "beam":
        L = _num(src, sp, "length")
        EI = sp.get("EI")
        if isinstance(EI, (int, float)):
            EI_x = EI_y = float(EI)
        else:
            EI_x, EI_y = _array(src, EI, (2,), "spring.EI")
        axial, torsion = _num(src, sp, "axial"), _num(src, sp, "torsion")
        for name, v in (("length", L), ("EI", min(EI_x, EI_y)), ("axial", axial), ("torsion", torsion)):
            if v <= 0:
                raise ConfigError(f"{src}: rig: spring.{name} must be positive, got {v}")
        K6 = beam_stiffness(L, EI_x, EI_y, axial, torsion)
        e0 = None
    elif model == "coil":
        def pair(key: str) -> tuple[float, float]:
            v = sp.get(key)
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                return float(v), float(v)
            if v is None:
                raise ConfigError(f"{src}: rig: missing 'spring.{key}'")
            a = _array(src, v, (2,), f"spring.{key}")
            return float(a[0]), float(a[1])

        shear, bending = pair("shear"), pair("bending")
        axial, torsion = _num(src, sp, "axial"), _num(src, sp, "torsion")
        coupling = _num(src, sp, "coupling", 0.0)
        for name, v in (("shear", min(shear)), ("bending", min(bending)), ("axial", axial), ("torsion", torsion)):
            if not (v > 0):
                raise ConfigError(f"{src}: rig: spring.{name} must be positive, got {v}")
        if not abs(coupling) < 1:
            raise ConfigError(f"{src}: rig: spring.coupling must satisfy |c| < 1 (SPD stiffness), got {coupling}")
        K6 = coil_stiffness(shear, bending, axial, torsion, coupling)
        e0 = None
    elif model == "diagonal":
        k_rot = _array(src, sp.get("k_rot"), (3,), "spring.k_rot")
        k_trans = _array(src, sp.get("k_trans"), (3,), "spring.k_trans")
        K6 = np.diag(np.concatenate([k_rot, k_trans]))
        e0 = None
    elif model == "matrix":
        K6 = _array(src, sp.get("K6"), (6, 6), "spring.K6")
        e0 = None
    else:
        raise ConfigError(f"{src}: rig: unknown spring.model {model!r} (coil, beam, diagonal, matrix)")
    if "K6" in d and d["K6"] is not None:
        given = _array(src, d["K6"], (6, 6), "K6")
        if not np.allclose(given, K6, rtol=1e-9, atol=1e-9):
            raise ConfigError(f"{src}: rig: K6 is inconsistent with the spring parameters (remove one of them)")
    return K6, e0, params


def rig_from_dict(d: dict, source: str = "<dict>") -> Rig:
    """Build a :class:`Rig` from a parsed YAML/JSON mapping (schema: configs/rig.yaml)."""
    if not isinstance(d, dict):
        raise ConfigError(f"{source}: rig: top level must be a mapping")
    if "inertia" not in d:
        raise ConfigError(f"{source}: rig: missing 'inertia'")
    J = np.array(d["inertia"], dtype=object)
    if J.shape == (3,):
        J = np.diag(_array(source, d["inertia"], (3,), "inertia"))
    elif J.shape == ():
        J = np.eye(3) * _num(source, d, "inertia")
    else:
        J = _array(source, d["inertia"], (3, 3), "inertia")
    K6, e0_default, params = _spring(source, d)
    if d.get("e0") is not None:
        e0 = _array(source, d["e0"], (6,), "e0")
    elif e0_default is not None:
        e0 = e0_default
    else:
        e0 = np.zeros(6)
    effects = d.get("effects") or {}
    if not isinstance(effects, dict):
        raise ConfigError(f"{source}: rig: 'effects' must be a mapping name -> parameter")
    rig = Rig(
        mass=_num(source, d, "mass"),
        J=J,
        T_b_root=_pose(source, d.get("T_b_root"), "T_b_root"),
        T_c_tip=_pose(source, d.get("T_c_tip"), "T_c_tip"),
        e0=e0,
        K6=K6,
        cubic=_num(source, d, "cubic", 0.0),
        beta=_num(source, d, "beta", 0.0),
        gravity=_num(source, d, "gravity", GRAVITY),
        spring=copy.deepcopy(params),
        effects=copy.deepcopy(effects),
        name=str(d.get("name", Path(source).stem)),
        source=source,
    )
    if effects:
        resolve_effects(rig, effects)  # validates names and values
    return rig


def load_rig(path: str | os.PathLike | None = None) -> Rig:
    """Load a rig YAML (default: the shipped ``rig.yaml``); :class:`ConfigError` names the file on failure."""
    path = Path(path) if path is not None else DEFAULT_RIG_PATH
    return rig_from_dict(read_yaml_mapping(path, "rig"), source=str(path))
