"""Camera intrinsics files: OpenCV YAML/FileStorage (also ROS ``camera_info``), Kalibr camchain YAML,
plain text ``fx fy cx cy [k1 k2 p1 p2]`` (pinhole, radial-tangential distortion, pixels).

Public through :mod:`springgraph.formats` (``from springgraph.formats import read_intrinsics``).
Every problem raises :class:`~springgraph.errors.FormatError` naming the file and, where it can be
found, the line (of the offending YAML key); values must be finite, focal lengths positive and the
principal point inside the image.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np
import yaml

from springgraph.atomic import atomic_output_file
from springgraph.errors import FormatError, fmt_num
from springgraph.textfile import PathLike, data_lines, parse_floats, read_text

__all__ = ["CameraIntrinsics", "read_intrinsics", "format_opencv_intrinsics", "write_opencv_intrinsics",
           "MAX_IMAGE_SIDE"]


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


class _Source:
    """A parsed intrinsics file: its path and text, to name the line of a key in messages."""

    def __init__(self, path: PathLike, text: str) -> None:
        self.path, self.lines = str(path), text.split("\n")

    def line_of(self, what: str) -> int | None:
        """1-based line of the key ``what`` (``a.b``: key ``b`` after key ``a``), None when not found."""
        start = 0
        found = None
        for key in str(what).split("."):
            key = re.sub(r"\[\d+\]$", "", key)
            pat = re.compile(rf"^\s*(?:-\s*)?['\"]?{re.escape(key)}['\"]?\s*:")
            found = next((i for i in range(start, len(self.lines)) if pat.match(self.lines[i])), None)
            if found is None:
                return None
            start = found
        return None if found is None else found + 1

    def error(self, what: str | None, message: str) -> FormatError:
        """:class:`FormatError` at the line of key ``what`` (when found)."""
        line = self.line_of(what) if what else None
        return FormatError(self.path, line, f"{what}: {message}" if what else message)


MAX_IMAGE_SIDE = 100_000
"""Largest image width / height [px] an intrinsics file may give."""


def _intrinsics(src: _Source, fx, fy, cx, cy, dist, width=None, height=None, what: str | None = None) -> CameraIntrinsics:
    for name, v in (("width", width), ("height", height)):
        if v is not None and not (1 <= v <= MAX_IMAGE_SIDE and float(v).is_integer()):
            raise src.error(what, f"image {name} {fmt_num(v)} is not a whole number in [1, {MAX_IMAGE_SIDE}] px")
    for name, c, side in (("cx", cx, width), ("cy", cy, height)):
        if side is not None and not (-1.0 <= c <= side):
            raise src.error(what, f"principal point {name} = {fmt_num(c)} px is outside the image, allowed "
                                  f"[-1, {fmt_num(side)}]")
    try:
        return CameraIntrinsics(fx, fy, cx, cy, dist, width, height)
    except (ValueError, TypeError, OverflowError) as exc:
        raise src.error(what, f"invalid intrinsics: {exc}") from None


def _radtan4(src: _Source, coeffs: list[float], what: str) -> np.ndarray:
    """First four coefficients; any further ones (k3, ...) must be zero."""
    c = list(coeffs)
    if len(c) < 4:
        if len(c) == 0:
            return np.zeros(4)
        raise src.error(what, f"need 4 distortion coefficients k1 k2 p1 p2, got {len(c)}")
    if any(abs(v) > 0 for v in c[4:]):
        raise src.error(what, f"distortion has {len(c)} coefficients with non-zero k3+; only k1 k2 p1 p2 is supported")
    return np.asarray(c[:4], dtype=np.float64)


def _num(src: _Source, value, what: str) -> float:
    if isinstance(value, bool):
        raise src.error(what, f"not a number: {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise src.error(what, f"not a number: {_short(value)}") from None
    if not math.isfinite(v):
        raise src.error(what, f"value is {_short(value)} (NaN/inf not allowed)")
    return v


def _int(src: _Source, value, what: str) -> int:
    v = _num(src, value, what)
    if not v.is_integer() or v < 0:
        raise src.error(what, f"not a non-negative whole number: {_short(value)}")
    return int(v)


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _nums(src: _Source, seq, what: str) -> list[float]:
    if not isinstance(seq, (list, tuple)):
        raise src.error(what, f"expected a list of numbers, got {_short(seq)}")
    return [_num(src, v, what) for v in seq]


_OPENCV_TAG = re.compile(r"!!opencv-[A-Za-z-]+")


def _load_yaml(path: PathLike, text: str):
    lines = text.split("\n")
    if lines and lines[0].startswith("%YAML"):
        # OpenCV writes '%YAML:1.0', which PyYAML rejects; the directive carries nothing we need.
        lines[0] = "#" + lines[0]
    cleaned = _OPENCV_TAG.sub("", "\n".join(lines))
    try:
        return yaml.safe_load(cleaned)
    except yaml.reader.ReaderError as exc:  # a control character: no mark, a position in the text
        line = cleaned[: exc.position].count("\n") + 1
        raise FormatError(str(path), line, f"invalid YAML: unacceptable character #x{exc.character:04x}"
                          if isinstance(exc.character, int) else f"invalid YAML: {exc.reason}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        message = getattr(exc, "problem", None) or str(exc).split("\n")[0]
        raise FormatError(str(path), line, f"invalid YAML: {message}") from None
    except (ValueError, TypeError, OverflowError, RecursionError) as exc:  # e.g. a date like 2001-13-45
        raise FormatError(str(path), None, f"invalid YAML value: {exc}") from None


def _matrix_data(src: _Source, node, what: str) -> list[float]:
    """Numbers of an OpenCV matrix node ``{rows, cols, dt, data}`` (or a plain list)."""
    if isinstance(node, dict):
        if "data" not in node:
            raise src.error(what, "matrix without 'data'")
        data = _nums(src, node["data"], f"{what}.data")
        rows, cols = node.get("rows"), node.get("cols")
        if rows is not None and cols is not None:
            r, c = _int(src, rows, f"{what}.rows"), _int(src, cols, f"{what}.cols")
            if r * c != len(data):
                raise src.error(what, f"{r}x{c} matrix with {len(data)} values")
        return data
    if isinstance(node, (list, tuple)):
        flat: list = []
        for v in node:
            flat.extend(v if isinstance(v, (list, tuple)) else [v])
        return _nums(src, flat, what)
    raise src.error(what, f"expected a matrix, got {_short(node)}")


def _opencv_intrinsics(src: _Source, doc: dict) -> CameraIntrinsics:
    model = doc.get("distortion_model")
    if model is not None and str(model).lower() not in ("plumb_bob", "radtan", "radial-tangential", "rational_polynomial"):
        raise src.error("distortion_model", f"{model!r} not supported (pinhole radtan only)")
    k = _matrix_data(src, doc["camera_matrix"], "camera_matrix")
    if len(k) != 9:
        raise src.error("camera_matrix", f"must have 9 values, got {len(k)}")
    if abs(k[1]) > 1e-9 * abs(k[0]):
        raise src.error("camera_matrix", "non-zero skew; not supported")
    if k[3] != 0 or k[6] != 0 or k[7] != 0 or k[8] != 1:
        raise src.error("camera_matrix", f"not a pinhole camera matrix [fx 0 cx; 0 fy cy; 0 0 1] "
                                         f"(row 2 starts {fmt_num(k[3])}, row 3 is {', '.join(map(fmt_num, k[6:]))})")
    key = "distortion_coefficients" if "distortion_coefficients" in doc else "dist_coeffs"
    dist_node = doc.get(key)
    dist = _radtan4(src, _matrix_data(src, dist_node, key), key) if dist_node is not None else np.zeros(4)
    w, h = doc.get("image_width"), doc.get("image_height")
    w = None if w is None else _num(src, w, "image_width")
    h = None if h is None else _num(src, h, "image_height")
    return _intrinsics(src, k[0], k[4], k[2], k[5], dist, w, h, what="camera_matrix")


def _kalibr_intrinsics(src: _Source, doc: dict, camera: str) -> CameraIntrinsics:
    if camera not in doc or not isinstance(doc[camera], dict):
        cams = sorted(str(k) for k in doc if str(k).startswith("cam"))
        raise src.error(None, f"no camera {camera!r} in Kalibr camchain (has {cams})")
    cam = doc[camera]
    model = str(cam.get("camera_model", "pinhole"))
    if model != "pinhole":
        raise src.error(f"{camera}.camera_model", f"{model!r} not supported (pinhole only)")
    dmodel = str(cam.get("distortion_model", "radtan"))
    if dmodel not in ("radtan", "none"):
        raise src.error(f"{camera}.distortion_model", f"{dmodel!r} not supported (radtan only)")
    if "intrinsics" not in cam:
        raise src.error(camera, "missing 'intrinsics: [fu, fv, pu, pv]'")
    fu_fv_pu_pv = _nums(src, cam["intrinsics"], f"{camera}.intrinsics")
    if len(fu_fv_pu_pv) != 4:
        raise src.error(f"{camera}.intrinsics", f"must be [fu, fv, pu, pv], got {len(fu_fv_pu_pv)} values")
    what = f"{camera}.distortion_coeffs"
    dist = _radtan4(src, _nums(src, cam.get("distortion_coeffs", []), what), what)
    w = h = None
    if "resolution" in cam:
        res = _nums(src, cam["resolution"], f"{camera}.resolution")
        if len(res) != 2:
            raise src.error(f"{camera}.resolution", "must be [width, height]")
        w, h = res
    return _intrinsics(src, *fu_fv_pu_pv, dist, w, h, what=f"{camera}.intrinsics")


def _plain_intrinsics(src: _Source, text: str) -> CameraIntrinsics:
    values: list[float] = []
    first_line = None
    for lineno, line in data_lines(text):
        first_line = first_line or lineno
        values.extend(parse_floats(src.path, lineno, line.replace(",", " ").split()))
    if len(values) not in (4, 8):
        raise FormatError(src.path, first_line, f"expected 'fx fy cx cy [k1 k2 p1 p2]' (4 or 8 numbers), got {len(values)}")
    try:
        return CameraIntrinsics(*values[:4], np.asarray(values[4:8]) if len(values) == 8 else np.zeros(4))
    except (ValueError, TypeError) as exc:
        raise FormatError(src.path, first_line, f"invalid intrinsics: {exc}") from None


def read_intrinsics(path: PathLike, camera: str = "cam0") -> CameraIntrinsics:
    """Read camera intrinsics from OpenCV YAML, Kalibr camchain YAML (``camera``) or plain text.

    Raises :class:`FormatError` naming the file and, where it can be found, the line of the bad key.
    """
    text = read_text(path)
    src = _Source(path, text)
    looks_yaml = text.lstrip().startswith("%YAML") or re.search(r"^\s*[A-Za-z_][\w-]*\s*:", text, re.M) is not None
    if not looks_yaml:
        return _plain_intrinsics(src, text)
    doc = _load_yaml(path, text)
    if not isinstance(doc, dict):
        raise FormatError(str(path), None, "expected a YAML mapping of intrinsics")
    if "camera_matrix" in doc:
        return _opencv_intrinsics(src, doc)
    if any(str(k).startswith("cam") and isinstance(v, dict) and "intrinsics" in v for k, v in doc.items()):
        return _kalibr_intrinsics(src, doc, camera)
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
