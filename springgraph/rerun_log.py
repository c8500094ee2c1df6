"""Rerun recordings of a solve (``--rerun FILE.rrd``; needs the ``viz`` extra: ``pip install 'springgraph[viz]'``).

:func:`build_recording` turns a solve into the bytes of an ``.rrd`` file (nothing written yet);
:func:`write_recording` writes them atomically (a temporary file renamed into place, never half a
file). Open the file with ``rerun FILE.rrd``. rerun-sdk is imported only inside these functions, so
the package works without it (the CLI refuses ``--rerun`` before any compute when it is missing,
:func:`springgraph.outputs.check_rerun_output`).

One timeline, ``time``: the VO's clock (the video container's), seconds. World ``w``: the estimate's,
gravity-aligned, z up, metres. Entities:

- ``world/paths/<name>``: whole trajectories as line strips (static; broken at VO gaps), ``base``
  (``T_w_b``), ``camera`` (``T_w_c``), ``vo_camera`` and, with ground truth, ``truth_base`` and
  ``truth_camera``.
- ``world/base``, ``world/camera``, ``world/vo_camera``, ``world/truth/base``, ``world/truth/camera``:
  the poses over time (``Transform3D``, child to ``world``). ``vo_camera`` is the VO's ``T_vo_c``
  mapped into ``w`` by the estimate (``p_w = s R_w_vo p_vo``, ``R_w_c = R_w_vo R_vo_c``); the truth is
  4-DoF aligned on the estimate as for the APE (:mod:`springgraph.truth_overlay`).
- ``world/camera/image``: video frames (every ``frame_stride``-th, at most ``max_width`` px wide,
  JPEG) under a pinhole with the VO intrinsics, when a video is given. The VO result keeps camera
  poses only, no feature tracks (:class:`springgraph.vo.result.VOResult`), so no track points are drawn.
- ``spring_deflection_mm/<estimate|truth>``, ``spring_deflection_deg/<estimate|truth>``: translation
  norm and rotation angle of the deflection ``D = T_w_b^-1 T_w_c``.
- ``scale_m_per_vo_unit/<estimate|plus_1_sigma|minus_1_sigma|truth>`` and ``segment_<k>`` for each VO
  segment solved on its own; ``gravity_deg/<sigma|error_vs_truth|segment_<k>_sigma>``; ``gravity_vo/<x|y|z>`` (unit
  direction of gravity in the VO frame). A batch solve has one value: constant lines over its span.
- ``summary``: the solve's summary as text.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from springgraph.atomic import atomic_output_file
from springgraph.errors import MissingExtraError, SpringgraphError
from springgraph.lie import inv_T, make_T
from springgraph.plots import broken_at_gaps
from springgraph.trajectory import Trajectory, associate
from springgraph.truth_overlay import TRUTH_T_MAX_DIFF_S, truth_overlay

if TYPE_CHECKING:  # type hints only
    from springgraph.estimator import SolveResult
    from springgraph.formats import CameraIntrinsics
    from springgraph.pipeline import GroundTruth

INSTALL_HINT = "install springgraph[viz] (pip install 'springgraph[viz]')"
TIMELINE = "time"


def _rerun() -> Any:
    try:
        import rerun as rr  # lazy import: optional extra (viz), loaded only when a recording is made
    except ImportError as exc:
        raise MissingExtraError(f"the Rerun recording needs rerun-sdk ({exc}): {INSTALL_HINT}") from None
    return rr


def deflection(base: Trajectory, camera: Trajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Spring deflection ``D = T_w_b^-1 T_w_c`` at the stamps the two share (within
    :data:`~springgraph.truth_overlay.TRUTH_T_MAX_DIFF_S`): ``(t [s], |p_D| [mm], angle of R_D [deg])``."""
    i_b, i_c = associate(base, camera, TRUTH_T_MAX_DIFF_S)
    D = inv_T(base.T[i_b]) @ camera.T[i_c]
    cos = np.clip(0.5 * (np.trace(D[:, :3, :3], axis1=1, axis2=2) - 1.0), -1.0, 1.0)
    return camera.t[i_c], 1e3 * np.linalg.norm(D[:, :3, 3], axis=1), np.degrees(np.arccos(cos))


def vo_in_world(vo: Trajectory, result: SolveResult) -> Trajectory:
    """The VO's ``T_vo_c`` as ``T_w_c`` [m]: scaled and rotated into the world by the estimate (no offset:
    the estimator's world has the VO's origin)."""
    return vo.transformed(make_T(np.asarray(result.R_w_vo, float), np.zeros(3)), float(result.scale))


def _strips(traj: Trajectory) -> list[np.ndarray]:
    """Positions (m) split at VO gaps (:func:`springgraph.plots.broken_at_gaps`), one array per run."""
    p = broken_at_gaps(traj)
    runs = [run[~np.isnan(run[:, 0])] for run in np.split(p, np.nonzero(np.isnan(p[:, 0]))[0])]
    return [run for run in runs if len(run) > 1]


def _time(rr: Any, t: np.ndarray) -> list:
    return [rr.TimeColumn(TIMELINE, duration=np.asarray(t, float))]


def _scalars(rec: Any, rr: Any, entity: str, t: np.ndarray, values: np.ndarray | float) -> None:
    """A time series [entity's unit] at ``t`` [s]; a single value becomes a constant line over ``t``."""
    t = np.asarray(t, float)
    v = np.broadcast_to(np.asarray(values, float), t.shape)
    rec.send_columns(entity, indexes=_time(rr, t), columns=rr.Scalars.columns(scalars=np.ascontiguousarray(v)))


def _poses(rec: Any, rr: Any, entity: str, traj: Trajectory) -> None:
    """``T_w_x`` over time as the transform from ``entity`` into its parent."""
    rec.send_columns(entity, indexes=_time(rr, traj.t),
                     columns=rr.Transform3D.columns(translation=traj.positions, mat3x3=traj.rotations))


def _marker(rec: Any, rr: Any, entity: str, size: float) -> None:
    """Axes (x red, y green, z blue) of a moving frame; a point where this rerun-sdk has no TransformAxes3D."""
    if hasattr(rr, "TransformAxes3D"):
        rec.log(entity, rr.TransformAxes3D(axis_length=size), static=True)
    else:
        rec.log(f"{entity}/origin", rr.Points3D([[0.0, 0.0, 0.0]], radii=0.1 * size), static=True)


def _frames(rec: Any, rr: Any, video: str | os.PathLike, intrinsics: CameraIntrinsics | None, frame_stride: int,
            max_width: int, jpeg_quality: int, plane_m: float) -> int:
    """Every ``frame_stride``-th video frame as JPEG at ``world/camera/image``; returns how many."""
    import cv2  # lazy import: OpenCV only when frames are logged

    from springgraph.vo.intrinsics import scale_intrinsics  # lazy import: the VO stack only with a video
    from springgraph.vo.video import iter_frames, probe_video  # lazy import: the VO stack only with a video

    info = probe_video(video)
    factor = min(1.0, max_width / info.width)
    w, h = max(1, round(info.width * factor)), max(1, round(info.height * factor))
    t, blobs = [], []
    for frame in iter_frames(video, stride=frame_stride, resize=(w, h)):
        ok, buf = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        if ok:
            t.append(frame.t)
            blobs.append(buf.tobytes())
    if intrinsics is not None and intrinsics.width and intrinsics.height:
        k = scale_intrinsics(intrinsics, w, h)
        rec.log("world/camera/image", rr.Pinhole(focal_length=[k.fx, k.fy], principal_point=[k.cx, k.cy],
                                                 resolution=[w, h], image_plane_distance=plane_m), static=True)
    if blobs:
        rec.send_columns("world/camera/image", indexes=_time(rr, np.array(t)),
                         columns=rr.EncodedImage.columns(blob=blobs, media_type=["image/jpeg"] * len(blobs)))
    return len(blobs)


def _scale_and_gravity(rec: Any, rr: Any, result: SolveResult, t: np.ndarray, metrics: Mapping | None) -> None:
    s, ss = float(result.scale), float(result.scale_sigma)
    _scalars(rec, rr, "scale_m_per_vo_unit/estimate", t, s)
    if np.isfinite(ss):
        _scalars(rec, rr, "scale_m_per_vo_unit/plus_1_sigma", t, s + ss)
        _scalars(rec, rr, "scale_m_per_vo_unit/minus_1_sigma", t, s - ss)
    g = np.asarray(result.gravity_vo, float)
    for j, axis in enumerate("xyz"):
        _scalars(rec, rr, f"gravity_vo/{axis}", t, g[j])
    if np.isfinite(result.gravity_sigma_deg):
        _scalars(rec, rr, "gravity_deg/sigma", t, float(result.gravity_sigma_deg))
    for k, seg in enumerate(result.segments or [], start=1):
        if "scale" in seg and seg.get("used", True):  # solved on its own: its span, its estimate
            span = np.array([seg["start"], seg["end"]], float)
            _scalars(rec, rr, f"scale_m_per_vo_unit/segment_{k}", span, float(seg["scale"]))
            if np.isfinite(seg.get("gravity_sigma_deg", np.nan)):
                _scalars(rec, rr, f"gravity_deg/segment_{k}_sigma", span, float(seg["gravity_sigma_deg"]))
    if metrics and "scale_gt" in metrics:
        _scalars(rec, rr, "scale_m_per_vo_unit/truth", t, float(metrics["scale_gt"]))
    if metrics and "err_G_deg" in metrics:
        _scalars(rec, rr, "gravity_deg/error_vs_truth", t, float(metrics["err_G_deg"]))


def build_recording(result: SolveResult, vo: Trajectory | None = None, truth: GroundTruth | None = None,
                    metrics: Mapping | None = None, video: str | os.PathLike | None = None,
                    intrinsics: CameraIntrinsics | None = None, frame_stride: int = 3, max_width: int = 320,
                    jpeg_quality: int = 80, summary: str = "") -> bytes:
    """The ``.rrd`` bytes of a solve (entities in the module docstring).

    ``vo``: the VO's ``T_vo_c`` (VO units); ``truth``: base and camera on the VO's clock; ``metrics``: of
    :func:`springgraph.pipeline.ground_truth_metrics_from_dir` (``scale_gt``, ``err_G_deg``); ``video`` and
    ``intrinsics`` (of the video's full size): frames every ``frame_stride``-th, at most ``max_width`` px wide.
    The recording id is derived from the result, so the same solve gives the same id.
    """
    rr = _rerun()
    g = np.asarray(result.gravity_vo, float).tolist()
    key = f"springgraph:{result.scale!r}:{g}:{result.base.t[0]!r}:{len(result.base)}"
    rec = rr.RecordingStream("springgraph", recording_id=uuid.uuid5(uuid.NAMESPACE_URL, key))
    memory = rec.memory_recording()
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    paths = {"base": result.base, "camera": result.camera}
    if vo is not None:
        paths["vo_camera"] = vo_in_world(vo, result)
    overlay = truth_overlay(result.base, result.camera, truth.base, truth.camera) if truth is not None else {}
    paths.update({f"truth_{k}": v for k, v in overlay.items()})
    colors = {"base": (31, 119, 180), "camera": (255, 127, 14), "vo_camera": (127, 127, 127),
              "truth_base": (23, 190, 207), "truth_camera": (214, 39, 40)}
    for name, traj in paths.items():
        rec.log(f"world/paths/{name}", rr.LineStrips3D(_strips(traj), colors=[colors[name]]), static=True)
        _poses(rec, rr, "world/" + name.replace("truth_", "truth/"), traj)
    extent = float(np.ptp(result.camera.positions, axis=0).max()) if len(result.camera) > 1 else 1.0
    size = float(np.clip(0.05 * extent, 0.005, 0.5))
    for name in ("base", "camera"):
        _marker(rec, rr, f"world/{name}", size)
    t, mm, deg = deflection(result.base, result.camera)
    _scalars(rec, rr, "spring_deflection_mm/estimate", t, mm)
    _scalars(rec, rr, "spring_deflection_deg/estimate", t, deg)
    if truth is not None:
        t_gt, mm_gt, deg_gt = deflection(truth.base, truth.camera)  # frame-free: no alignment needed
        keep = (t_gt >= result.base.t[0]) & (t_gt <= result.base.t[-1])
        _scalars(rec, rr, "spring_deflection_mm/truth", t_gt[keep], mm_gt[keep])
        _scalars(rec, rr, "spring_deflection_deg/truth", t_gt[keep], deg_gt[keep])
    _scale_and_gravity(rec, rr, result, result.base.t, metrics)
    if video is not None:
        _frames(rec, rr, video, intrinsics, frame_stride, max_width, jpeg_quality, 2 * size)
    if summary:
        rec.log("summary", rr.TextDocument(summary), static=True)
    rec.flush()
    data = memory.drain_as_bytes()
    rec.disconnect()
    if not data:
        raise SpringgraphError("rerun-sdk returned an empty recording (is logging turned off, e.g. RERUN=off?)")
    return data


def write_recording(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``.rrd`` bytes to ``path`` atomically (missing parents are created); returns the path."""
    with atomic_output_file(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def recording_or_warn(path: str | os.PathLike, make: Callable[[], bytes]) -> tuple[bytes | None, list[str]]:
    """``(make(), [])``, or ``(None, [warning])`` when building the recording fails: the solve's results are
    written all the same (as :func:`springgraph.plots.render_pngs_or_warn`). Ctrl-C still stops."""
    try:
        return make(), []
    except Exception as exc:  # any failure (ours, rerun's, OpenCV's): report it, keep the results
        return None, [f"Rerun recording {path} failed and was not written ({type(exc).__name__}: {exc}); "
                      "the other outputs are complete"]


def write_recording_or_warn(path: str | os.PathLike, data: bytes | None) -> list[str]:
    """Write ``data`` (nothing for None) to ``path``; a failure (disk full, the folder gone) is a warning."""
    if data is None:
        return []
    try:
        write_recording(path, data)
    except Exception as exc:  # reported, the solve's results are already written
        return [f"Rerun recording {path} could not be written ({type(exc).__name__}: {exc}); "
                "the other outputs are complete"]
    return []
