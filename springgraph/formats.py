"""Trajectory and camera-intrinsics file formats.

Trajectories (poses ``T_w_x``, time float64 seconds):

- TUM: ``timestamp tx ty tz qx qy qz qw`` per line (quaternion xyzw, Hamilton,
  ``R_w_x``), ``#`` comments and blank lines allowed; what ``evo_ape tum`` reads.
- EuRoC ground-truth CSV: ``#timestamp [ns], p_x, p_y, p_z, q_w, q_x, q_y, q_z[, ...]``;
  extra columns (velocity, biases) are ignored.

Camera intrinsics (pinhole, radial-tangential ``k1 k2 p1 p2``, pixels):
OpenCV YAML/FileStorage (also ROS ``camera_info`` YAML), Kalibr camchain YAML,
or plain text ``fx fy cx cy [k1 k2 p1 p2]``.

Every parse problem raises :class:`~springgraph.errors.FormatError` naming the
file and, where there is one, the line.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from springgraph.atomic import atomic_output_file
from springgraph.errors import FormatError, TrajectoryError
from springgraph.lie import R_to_quat_xyzw, quat_xyzw_to_R
from springgraph.trajectory import Trajectory

PathLike = str | os.PathLike

# --------------------------------------------------------------------------- helpers


def _read_text(path: PathLike) -> str:
    try:
        return Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FormatError(str(path), None, "file not found") from None
    except UnicodeDecodeError:
        raise FormatError(str(path), None, "not a UTF-8 text file") from None
    except OSError as exc:
        raise FormatError(str(path), None, f"cannot read: {exc.strerror or exc}") from None


def _data_lines(text: str) -> Iterator[tuple[int, str]]:
    """(1-based line number, stripped line) for every non-blank, non-``#`` line."""
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if line and not line.startswith("#"):
            yield lineno, line


def _parse_floats(path: PathLike, lineno: int, fields: list[str]) -> list[float]:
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


def _poses_from_rows(path: PathLike, linenos: list[int], p: np.ndarray, q_xyzw: np.ndarray) -> np.ndarray:
    norms = np.linalg.norm(q_xyzw, axis=1)
    bad = np.nonzero(~(norms > 1e-12))[0]
    if len(bad):
        raise FormatError(str(path), linenos[bad[0]], "quaternion has zero norm")
    T = np.tile(np.eye(4), (len(p), 1, 1))
    T[:, :3, :3] = quat_xyzw_to_R(q_xyzw)
    T[:, :3, 3] = p
    return T


def _check_increasing(path: PathLike, linenos: list[int], t: np.ndarray) -> None:
    if len(t) > 1:
        dt = np.diff(t)
        if np.any(dt <= 0):
            i = int(np.argmax(dt <= 0)) + 1
            raise FormatError(
                str(path),
                linenos[i],
                f"timestamp {t[i]!r} s is not after the previous one ({t[i - 1]!r} s, line {linenos[i - 1]})",
            )


def _make_trajectory(path: PathLike, t: np.ndarray, T: np.ndarray) -> Trajectory:
    try:
        return Trajectory(t, T, name=str(path))
    except TrajectoryError as exc:  # should not happen after our checks
        raise FormatError(str(path), None, str(exc)) from None


# --------------------------------------------------------------------------- TUM


def read_tum(path: PathLike) -> Trajectory:
    """Read a TUM trajectory file into ``T_w_x`` poses at float-second stamps."""
    rows: list[list[float]] = []
    linenos: list[int] = []
    for lineno, line in _data_lines(_read_text(path)):
        fields = line.split()
        if len(fields) != 8:
            raise FormatError(
                str(path), lineno, f"expected 8 columns 'timestamp tx ty tz qx qy qz qw', got {len(fields)}"
            )
        rows.append(_parse_floats(path, lineno, fields))
        linenos.append(lineno)
    if not rows:
        raise FormatError(str(path), None, "no poses in TUM file")
    a = np.asarray(rows, dtype=np.float64)
    _check_increasing(path, linenos, a[:, 0])
    return _make_trajectory(path, a[:, 0], _poses_from_rows(path, linenos, a[:, 1:4], a[:, 4:8]))


def format_tum(traj: Trajectory, header: str | None = None) -> str:
    """TUM text for ``traj``: time ``%.9f`` s, values ``%.17g`` (lossless), quaternion ``qw >= 0``."""
    q = R_to_quat_xyzw(traj.rotations) if len(traj) else np.zeros((0, 4))
    p = traj.positions
    out = []
    if header:
        out.extend(f"# {h}" if not h.startswith("#") else h for h in header.splitlines())
    for k in range(len(traj)):
        vals = " ".join(f"{v:.17g}" for v in (*p[k], *q[k]))
        out.append(f"{traj.t[k]:.9f} {vals}")
    return "\n".join(out) + "\n"


def write_tum(path: PathLike, traj: Trajectory, header: str | None = None) -> None:
    """Write ``traj`` as a TUM file (atomically); ``header`` lines become ``#`` comments."""
    text = format_tum(traj, header)
    with atomic_output_file(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


# --------------------------------------------------------------------------- EuRoC


def read_euroc_gt(path: PathLike) -> Trajectory:
    """Read an EuRoC ground-truth CSV (ns stamps, position m, quaternion wxyz) into float seconds.

    Stamps near 1.4e9 s keep about 0.2 us resolution in float64 seconds.
    """
    t_ns: list[int] = []
    rows: list[list[float]] = []
    linenos: list[int] = []
    for lineno, line in _data_lines(_read_text(path)):
        fields = [f.strip() for f in line.split(",")]
        if len(fields) < 8:
            raise FormatError(
                str(path), lineno, f"expected at least 8 comma-separated columns 't_ns, px, py, pz, qw, qx, qy, qz', got {len(fields)}"
            )
        try:
            ns = int(fields[0])
        except ValueError:
            v = _parse_floats(path, lineno, fields[:1])[0]  # raises on non-numeric / NaN
            ns = int(round(v))
        rows.append(_parse_floats(path, lineno, fields[1:8]))
        t_ns.append(ns)
        linenos.append(lineno)
    if not rows:
        raise FormatError(str(path), None, "no poses in EuRoC CSV")
    ns_arr = np.asarray(t_ns, dtype=np.int64)
    t = ns_arr.astype(np.float64) * 1e-9
    if len(ns_arr) > 1 and np.any(np.diff(ns_arr) <= 0):
        _check_increasing(path, linenos, t)  # ns -> s is monotone, so this finds the line
    a = np.asarray(rows, dtype=np.float64)
    q_xyzw = a[:, [4, 5, 6, 3]]
    return _make_trajectory(path, t, _poses_from_rows(path, linenos, a[:, 0:3], q_xyzw))


def read_trajectory(path: PathLike) -> Trajectory:
    """Read TUM or EuRoC by extension (``.csv`` -> EuRoC) or, otherwise, by sniffing for commas."""
    if Path(path).suffix.lower() == ".csv":
        return read_euroc_gt(path)
    for _, line in _data_lines(_read_text(path)):
        return read_euroc_gt(path) if "," in line else read_tum(path)
    raise FormatError(str(path), None, "no poses in trajectory file")


# --------------------------------------------------------------------------- intrinsics


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels with radial-tangential distortion ``dist = [k1, k2, p1, p2]``.

    ``width``/``height`` (pixels) are optional.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    dist: np.ndarray = field(default_factory=lambda: np.zeros(4))
    width: int | None = None
    height: int | None = None

    def __post_init__(self) -> None:
        d = np.asarray(self.dist, dtype=np.float64).reshape(-1)
        if d.shape != (4,):
            raise ValueError(f"dist must have 4 entries [k1, k2, p1, p2], got {d.shape[0]}")
        vals = np.array([self.fx, self.fy, self.cx, self.cy, *d], dtype=np.float64)
        if not np.all(np.isfinite(vals)):
            raise ValueError("intrinsics contain NaN or inf")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        for name in ("fx", "fy", "cx", "cy"):
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("width", "height"):
            v = getattr(self, name)
            if v is not None:
                if int(v) != v or v <= 0:
                    raise ValueError(f"{name} must be a positive integer, got {v}")
                object.__setattr__(self, name, int(v))
        object.__setattr__(self, "dist", d)

    @property
    def K(self) -> np.ndarray:
        """Camera matrix (3, 3)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_dict(self) -> dict:
        return {
            "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
            "dist": [float(v) for v in self.dist], "width": self.width, "height": self.height,
        }


def _intrinsics(path: PathLike, fx, fy, cx, cy, dist, width=None, height=None) -> CameraIntrinsics:
    try:
        return CameraIntrinsics(fx, fy, cx, cy, dist, width, height)
    except (ValueError, TypeError) as exc:
        raise FormatError(str(path), None, f"invalid intrinsics: {exc}") from None


def _radtan4(path: PathLike, coeffs: list[float]) -> np.ndarray:
    """First four coefficients; any further ones (k3, ...) must be zero."""
    c = list(coeffs)
    if len(c) < 4:
        if len(c) == 0:
            return np.zeros(4)
        raise FormatError(str(path), None, f"need 4 distortion coefficients k1 k2 p1 p2, got {len(c)}")
    if any(abs(v) > 0 for v in c[4:]):
        raise FormatError(
            str(path), None, f"distortion has {len(c)} coefficients with non-zero k3+; only k1 k2 p1 p2 is supported"
        )
    return np.asarray(c[:4], dtype=np.float64)


def _num(path: PathLike, value, what: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise FormatError(str(path), None, f"{what}: not a number: {value!r}") from None
    if not math.isfinite(v):
        raise FormatError(str(path), None, f"{what}: value is {value!r} (NaN/inf not allowed)")
    return v


def _nums(path: PathLike, seq, what: str) -> list[float]:
    if not isinstance(seq, (list, tuple)):
        raise FormatError(str(path), None, f"{what}: expected a list of numbers, got {seq!r}")
    return [_num(path, v, what) for v in seq]


_OPENCV_TAG = re.compile(r"!!opencv-[A-Za-z-]+")


def _load_yaml(path: PathLike, text: str):
    lines = text.splitlines()
    if lines and lines[0].startswith("%YAML"):
        # OpenCV writes '%YAML:1.0', which PyYAML rejects; the directive carries nothing we need.
        lines[0] = "#" + lines[0]
    cleaned = _OPENCV_TAG.sub("", "\n".join(lines))
    try:
        return yaml.safe_load(cleaned)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        raise FormatError(str(path), line, f"invalid YAML: {getattr(exc, 'problem', None) or exc}") from None


def _matrix_data(path: PathLike, node, what: str) -> list[float]:
    """Numbers of an OpenCV matrix node ``{rows, cols, dt, data}`` (or a plain list)."""
    if isinstance(node, dict):
        if "data" not in node:
            raise FormatError(str(path), None, f"{what}: matrix without 'data'")
        data = _nums(path, node["data"], what)
        rows, cols = node.get("rows"), node.get("cols")
        if rows is not None and cols is not None and int(rows) * int(cols) != len(data):
            raise FormatError(str(path), None, f"{what}: {rows}x{cols} matrix with {len(data)} values")
        return data
    if isinstance(node, (list, tuple)):
        flat: list = []
        for v in node:
            flat.extend(v if isinstance(v, (list, tuple)) else [v])
        return _nums(path, flat, what)
    raise FormatError(str(path), None, f"{what}: expected a matrix, got {node!r}")


def _opencv_intrinsics(path: PathLike, doc: dict) -> CameraIntrinsics:
    model = doc.get("distortion_model")
    if model is not None and str(model).lower() not in ("plumb_bob", "radtan", "radial-tangential", "rational_polynomial"):
        raise FormatError(str(path), None, f"distortion_model {model!r} not supported (pinhole radtan only)")
    k = _matrix_data(path, doc["camera_matrix"], "camera_matrix")
    if len(k) != 9:
        raise FormatError(str(path), None, f"camera_matrix must have 9 values, got {len(k)}")
    if abs(k[1]) > 1e-9 * abs(k[0]):
        raise FormatError(str(path), None, "camera_matrix has non-zero skew; not supported")
    dist_node = doc.get("distortion_coefficients", doc.get("dist_coeffs"))
    dist = _radtan4(path, _matrix_data(path, dist_node, "distortion_coefficients")) if dist_node is not None else np.zeros(4)
    w, h = doc.get("image_width"), doc.get("image_height")
    w = None if w is None else _num(path, w, "image_width")
    h = None if h is None else _num(path, h, "image_height")
    return _intrinsics(path, k[0], k[4], k[2], k[5], dist, w, h)


def _kalibr_intrinsics(path: PathLike, doc: dict, camera: str) -> CameraIntrinsics:
    if camera not in doc or not isinstance(doc[camera], dict):
        cams = sorted(k for k in doc if str(k).startswith("cam"))
        raise FormatError(str(path), None, f"no camera {camera!r} in Kalibr camchain (has {cams})")
    cam = doc[camera]
    model = str(cam.get("camera_model", "pinhole"))
    if model != "pinhole":
        raise FormatError(str(path), None, f"{camera}: camera_model {model!r} not supported (pinhole only)")
    dmodel = str(cam.get("distortion_model", "radtan"))
    if dmodel not in ("radtan", "none"):
        raise FormatError(str(path), None, f"{camera}: distortion_model {dmodel!r} not supported (radtan only)")
    if "intrinsics" not in cam:
        raise FormatError(str(path), None, f"{camera}: missing 'intrinsics: [fu, fv, pu, pv]'")
    fu_fv_pu_pv = _nums(path, cam["intrinsics"], f"{camera}.intrinsics")
    if len(fu_fv_pu_pv) != 4:
        raise FormatError(str(path), None, f"{camera}.intrinsics must be [fu, fv, pu, pv], got {len(fu_fv_pu_pv)} values")
    dist = _radtan4(path, _nums(path, cam.get("distortion_coeffs", []), f"{camera}.distortion_coeffs"))
    w = h = None
    if "resolution" in cam:
        res = _nums(path, cam["resolution"], f"{camera}.resolution")
        if len(res) != 2:
            raise FormatError(str(path), None, f"{camera}.resolution must be [width, height]")
        w, h = res
    return _intrinsics(path, *fu_fv_pu_pv, dist, w, h)


def _plain_intrinsics(path: PathLike, text: str) -> CameraIntrinsics:
    values: list[float] = []
    first_line = None
    for lineno, line in _data_lines(text):
        first_line = first_line or lineno
        values.extend(_parse_floats(path, lineno, line.replace(",", " ").split()))
    if len(values) not in (4, 8):
        raise FormatError(str(path), first_line, f"expected 'fx fy cx cy [k1 k2 p1 p2]' (4 or 8 numbers), got {len(values)}")
    return _intrinsics(path, *values[:4], np.asarray(values[4:8]) if len(values) == 8 else np.zeros(4))


def read_intrinsics(path: PathLike, camera: str = "cam0") -> CameraIntrinsics:
    """Read camera intrinsics from OpenCV YAML, Kalibr camchain YAML (``camera``) or plain text."""
    text = _read_text(path)
    looks_yaml = text.lstrip().startswith("%YAML") or re.search(r"^\s*[A-Za-z_][\w-]*\s*:", text, re.M) is not None
    if not looks_yaml:
        return _plain_intrinsics(path, text)
    doc = _load_yaml(path, text)
    if not isinstance(doc, dict):
        raise FormatError(str(path), None, "expected a YAML mapping of intrinsics")
    if "camera_matrix" in doc:
        return _opencv_intrinsics(path, doc)
    if any(str(k).startswith("cam") and isinstance(v, dict) and "intrinsics" in v for k, v in doc.items()):
        return _kalibr_intrinsics(path, doc, camera)
    raise FormatError(
        str(path), None, "unrecognised intrinsics YAML: need OpenCV 'camera_matrix' or Kalibr 'cam0: intrinsics'"
    )


def format_opencv_intrinsics(intr: CameraIntrinsics) -> str:
    """OpenCV FileStorage YAML text for ``intr`` (``camera_matrix``, ``distortion_coefficients``)."""

    def mat(name: str, rows: int, cols: int, data) -> str:
        vals = ", ".join(f"{float(v):.17g}" for v in data)
        return f"{name}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data: [ {vals} ]\n"

    out = "%YAML:1.0\n---\n"
    if intr.width is not None:
        out += f"image_width: {intr.width}\n"
    if intr.height is not None:
        out += f"image_height: {intr.height}\n"
    out += mat("camera_matrix", 3, 3, intr.K.reshape(-1))
    out += mat("distortion_coefficients", 1, 4, intr.dist)
    return out


def write_opencv_intrinsics(path: PathLike, intr: CameraIntrinsics) -> None:
    """Write ``intr`` as OpenCV YAML (readable by ``cv2.FileStorage`` and :func:`read_intrinsics`)."""
    text = format_opencv_intrinsics(intr)
    with atomic_output_file(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
