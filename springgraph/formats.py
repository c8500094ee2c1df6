"""Trajectory and camera-intrinsics file formats.

Trajectories (poses ``T_w_x``, time float64 seconds):

- TUM: ``timestamp tx ty tz qx qy qz qw`` per line (quaternion xyzw, Hamilton,
  ``R_w_x``), ``#`` comments and blank lines allowed; what ``evo_ape tum`` reads.
- EuRoC ground-truth CSV: ``#timestamp [ns], p_x, p_y, p_z, q_w, q_x, q_y, q_z[, ...]``;
  extra columns (velocity, biases) are ignored.

Camera intrinsics (pinhole, radial-tangential ``k1 k2 p1 p2``, pixels):
OpenCV YAML/FileStorage (also ROS ``camera_info`` YAML), Kalibr camchain YAML,
or plain text ``fx fy cx cy [k1 k2 p1 p2]``: read and written by
:mod:`springgraph.intrinsics_format`, re-exported here (the public import path).

Every parse problem raises :class:`~springgraph.errors.FormatError` naming the
file and, where there is one, the line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from springgraph.atomic import atomic_output_file
from springgraph.errors import FormatError, TrajectoryError, fmt_num
from springgraph.intrinsics_format import (
    CameraIntrinsics,
    format_opencv_intrinsics,
    read_intrinsics,
    write_opencv_intrinsics,
)
from springgraph.lie import R_to_quat_xyzw, quat_xyzw_to_R
from springgraph.textfile import PathLike, data_lines, parse_floats, read_text
from springgraph.trajectory import Trajectory

__all__ = ["read_tum", "format_tum", "write_tum", "read_euroc_gt", "read_trajectory", "QUATERNION_NORM_TOL",
           "CameraIntrinsics", "read_intrinsics", "format_opencv_intrinsics", "write_opencv_intrinsics"]

QUATERNION_NORM_TOL = 1e-2
"""A file's quaternions must have unit norm within this (files with 4 decimals are ~1e-4 off); a larger
deviation is a corrupted number, not rounding, and is refused rather than silently normalised."""


def _poses_from_rows(path: PathLike, linenos: list[int], p: np.ndarray, q_xyzw: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore"):
        norms = np.linalg.norm(q_xyzw, axis=1)
    bad = np.nonzero(~(norms > 1e-12))[0]
    if len(bad):
        raise FormatError(str(path), linenos[bad[0]], "quaternion has zero norm")
    bad = np.nonzero(~(np.abs(norms - 1.0) <= QUATERNION_NORM_TOL))[0]
    if len(bad):
        raise FormatError(str(path), linenos[bad[0]], f"quaternion norm {norms[bad[0]]:.6g} is not 1 (allowed "
                          f"1 +- {QUATERNION_NORM_TOL:g}): the rotation must be a unit quaternion")
    T = np.tile(np.eye(4), (len(p), 1, 1))
    T[:, :3, :3] = quat_xyzw_to_R(q_xyzw)
    T[:, :3, 3] = p
    return T


def _check_increasing(path: PathLike, linenos: list[int], t: np.ndarray, read_as: str = "") -> None:
    """:class:`FormatError` at the first stamp of ``t`` [s] not after the one before; ``read_as`` ends the message."""
    if len(t) > 1:
        dt = np.diff(t)
        if np.any(dt <= 0):
            i = int(np.argmax(dt <= 0)) + 1
            raise FormatError(
                str(path),
                linenos[i],
                f"timestamp {fmt_num(t[i])} s is not after the previous one ({fmt_num(t[i - 1])} s, line {linenos[i - 1]})"
                f"{read_as}",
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
    for lineno, line in data_lines(read_text(path)):
        fields = line.split()
        if len(fields) != 8:
            raise FormatError(
                str(path), lineno, f"expected 8 columns 'timestamp tx ty tz qx qy qz qw', got {len(fields)}"
            )
        rows.append(parse_floats(path, lineno, fields))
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
    for lineno, line in data_lines(read_text(path)):
        fields = [f.strip() for f in line.split(",")]
        if len(fields) < 8:
            raise FormatError(
                str(path), lineno, f"expected at least 8 comma-separated columns 't_ns, px, py, pz, qw, qx, qy, qz', got {len(fields)}"
            )
        try:
            ns = int(fields[0])
        except ValueError:
            v = parse_floats(path, lineno, fields[:1])[0]  # raises on non-numeric / NaN
            ns = int(round(v))
        if not -(2**63) <= ns < 2**63:
            raise FormatError(str(path), lineno, f"column 1: timestamp {fields[0]!r} ns does not fit a 64-bit integer")
        rows.append(parse_floats(path, lineno, fields[1:8]))
        t_ns.append(ns)
        linenos.append(lineno)
    if not rows:
        raise FormatError(str(path), None, "no poses in EuRoC CSV")
    ns_arr = np.asarray(t_ns, dtype=np.int64)
    t = ns_arr.astype(np.float64) * 1e-9
    if len(ns_arr) > 1 and np.any(np.diff(ns_arr) <= 0):
        # ns -> s is monotone, so this finds the line; a comma-separated TUM file lands here: say how it was read
        _check_increasing(path, linenos, t, " (read as EuRoC CSV: the first column is integer nanoseconds)")
    a = np.asarray(rows, dtype=np.float64)
    q_xyzw = a[:, [4, 5, 6, 3]]
    return _make_trajectory(path, t, _poses_from_rows(path, linenos, a[:, 0:3], q_xyzw))


def read_trajectory(path: PathLike) -> Trajectory:
    """Read TUM or EuRoC by extension (``.csv`` -> EuRoC) or, otherwise, by sniffing for commas."""
    if Path(path).suffix.lower() == ".csv":
        return read_euroc_gt(path)
    for _, line in data_lines(read_text(path)):
        return read_euroc_gt(path) if "," in line else read_tum(path)
    raise FormatError(str(path), None, "no poses in trajectory file")
