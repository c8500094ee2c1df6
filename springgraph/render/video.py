"""Synthetic video of a textured plane scene (:mod:`springgraph.render.scene`) seen along a camera trajectory.

Frames and conventions:

- World ``w``: gravity-aligned, z up (docs/conventions.md); metres.
- Camera pose ``T_w_c`` maps camera coordinates into the world (camera-to-world).
  The camera frame is the OpenCV optical frame: x right, y down, z forward
  (along the optical axis). A point ``X_c`` projects to ``K X_c / z_c``.
- Plane frame ``p``: the plane is ``z_p = 0``, centred on the origin, its
  texture's columns along ``x_p`` and rows along ``y_p``.

Each plane is drawn with one homography per frame (``cv2.warpPerspective``)
and composited with an inverse-depth buffer; inverse depth is affine in the
pixel coordinates, so the z-buffer costs three multiply-adds a pixel and
plane. Poses at the frame times are interpolated from the trajectory (slerp
on rotation, linear on position). Lens distortion (radial-tangential, if the
intrinsics carry it) is applied to the pinhole render with one ``cv2.remap``.

Exposure-time motion blur, rolling-shutter readout, sensor noise and the scene
kind are :class:`~springgraph.render.settings.RenderSettings`
(:mod:`springgraph.render.exposure`, :mod:`springgraph.render.sensor`); frame
stamps are the mid-exposure of the middle row. :func:`render_video` writes them,
with the frame count and the container's time origin, to ``render.json`` beside
the video.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from springgraph.atomic import atomic_output_dir
from springgraph.errors import SpringgraphError
from springgraph.formats import CameraIntrinsics, write_opencv_intrinsics
from springgraph.jsonable import write_json
from springgraph.lie import inv_T, make_T, so3_exp
from springgraph.progress import Progress, progress_bar
from springgraph.render.exposure import render_exposed
from springgraph.render.poses import interpolate_poses
from springgraph.render.scene import Scene, TexturedPlane, default_scene
from springgraph.render.settings import RenderSettings
from springgraph.trajectory import Trajectory

VIDEO_NAME = "video.mp4"
INTRINSICS_NAME = "intrinsics.yaml"
RENDER_INFO_NAME = "render.json"
# This OpenCV build (FFmpeg backend, no software H.264 encoder) writes MPEG-4
# Part 2 ('mp4v') into .mp4; 'avc1' fails to open. Tried in this order.
FOURCCS = ("mp4v", "avc1")


@dataclass(frozen=True)
class RenderedVideo:
    """What :func:`render_video` wrote.

    ``T_w_c_frames`` holds the rendered camera poses at the frame times in the
    input trajectory's clock; the container's timestamps are
    ``T_w_c_frames.t - container_t0_s`` (the first frame is at 0 s). A frame's
    stamp and pose are those of the mid-exposure of its middle row. ``info``: what
    ``render.json`` holds (:func:`render_info`).
    """

    video_path: Path
    intrinsics_path: Path
    T_w_c_frames: Trajectory
    container_t0_s: float
    fourcc: str
    render_seconds: float
    info: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- poses


def frame_times(traj: Trajectory, fps: float) -> np.ndarray:
    """Frame times ``t0 + k / fps`` [s] that lie inside the trajectory."""
    n = int(math.floor((traj.t[-1] - traj.t[0]) * fps + 1e-6)) + 1
    return traj.t[0] + np.arange(n) / fps


# --------------------------------------------------------------------------- rendering


class FrameRenderer:
    """Renders ``scene`` for camera poses ``T_w_c`` with the given intrinsics.

    ``levels`` picks one texture pyramid level per plane (fixed, so textures
    do not flicker between frames); :meth:`choose_levels` sets it from the
    camera positions so that a texel is about one pixel.
    """

    def __init__(self, scene: Scene, intrinsics: CameraIntrinsics) -> None:
        if intrinsics.width is None or intrinsics.height is None:
            raise ValueError("intrinsics need width and height to render")
        self.scene = scene
        self.intr = intrinsics
        self.K = intrinsics.K
        self.K_inv = np.linalg.inv(self.K)
        self.size = (int(intrinsics.width), int(intrinsics.height))
        w, h = self.size
        self.u = np.arange(w, dtype=np.float32)[None, :]
        self.v = np.arange(h, dtype=np.float32)[:, None]
        self.levels = [0] * len(scene.planes)
        self.background = np.empty((h, w, 3), np.uint8)
        self.background[:] = np.array(scene.background_bgr, np.uint8)
        self.dist_maps = self._distortion_maps() if np.any(intrinsics.dist != 0) else None

    def _distortion_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """For each distorted pixel, where it lies in the ideal pinhole image."""
        w, h = self.size
        uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        pts = np.stack([uu.ravel(), vv.ravel()], axis=1)[:, None, :]
        und = cv2.undistortPoints(pts, self.K, self.intr.dist, P=self.K).reshape(h, w, 2)
        return und[..., 0].astype(np.float32), und[..., 1].astype(np.float32)

    def choose_levels(self, p_w_c: np.ndarray) -> list[int]:
        """Pyramid level per plane from the median camera-plane distance [m]."""
        f = 0.5 * (self.intr.fx + self.intr.fy)
        levels = []
        for plane in self.scene.planes:
            p_p = (p_w_c - plane.T_w_p[:3, 3]) @ plane.T_w_p[:3, :3]
            a, b = 0.5 * plane.size_m[0], 0.5 * plane.size_m[1]
            nearest = np.stack([np.clip(p_p[:, 0], -a, a), np.clip(p_p[:, 1], -b, b), 0 * p_p[:, 2]], 1)
            dist = float(np.median(np.linalg.norm(p_p - nearest, axis=1)))
            texels_per_pixel = (dist / f) / plane.texel_m
            lvl = int(math.floor(math.log2(max(texels_per_pixel, 1.0)) + 0.25))
            levels.append(min(lvl, len(plane.pyramid) - 1))
        self.levels = levels
        return levels

    def render(self, T_w_c: np.ndarray) -> np.ndarray:
        """One frame (H, W, 3) uint8 BGR for the camera-to-world pose ``T_w_c`` (4, 4)."""
        return self.render_rows(T_w_c, 0, self.size[1])

    def render_rows(self, T_w_c: np.ndarray, r0: int, r1: int) -> np.ndarray:
        """Sensor rows ``r0 .. r1-1`` (r1 - r0, W, 3) uint8 BGR of the frame seen from ``T_w_c``.

        Without distortion these are the pinhole rows; with it, the pinhole rows the
        distortion map reads for them (plus one row either side) are rendered and remapped.
        """
        if self.dist_maps is None:
            return self._render_pinhole(T_w_c, r0, r1)
        map_x, map_y = self.dist_maps
        h = self.size[1]
        if (r0, r1) == (0, h):
            lo, hi = 0, h
        else:
            band = map_y[r0:r1]
            lo = int(np.clip(math.floor(float(band.min())) - 1, 0, h - 1))
            hi = int(np.clip(math.ceil(float(band.max())) + 2, lo + 1, h))
        pinhole = self._render_pinhole(T_w_c, lo, hi)
        return cv2.remap(pinhole, map_x[r0:r1], map_y[r0:r1] - np.float32(lo), cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)

    def _render_pinhole(self, T_w_c: np.ndarray, v0: int, v1: int) -> np.ndarray:
        """Pinhole-image rows ``v0 .. v1-1`` (v1 - v0, W, 3) uint8 BGR."""
        w = self.size[0]
        rows = v1 - v0
        out = self.background[v0:v1].copy()
        invz_buf = np.zeros((rows, w), np.float32)  # inverse depth [1/m]; 0 = nothing yet
        v = self.v[v0:v1]
        shift = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, -float(v0)], [0.0, 0.0, 1.0]])
        T_c_w = inv_T(np.asarray(T_w_c, dtype=float))
        for plane, lvl in zip(self.scene.planes, self.levels):
            T_c_p = T_c_w @ plane.T_w_p
            R_c_p, t_c_p = T_c_p[:3, :3], T_c_p[:3, 3]
            if not self._maybe_visible(plane, T_c_w):
                continue
            n_c = R_c_p[:, 2]
            d = float(n_c @ t_c_p)  # plane: n_c . X_c = d
            if abs(d) < 1e-6:
                continue
            tex = plane.pyramid[lvl]
            th, tw = tex.shape[:2]
            sx, sy = plane.size_m[0] / tw, plane.size_m[1] / th
            A = np.array([[sx, 0, 0.5 * sx - 0.5 * plane.size_m[0]], [0, sy, 0.5 * sy - 0.5 * plane.size_m[1]], [0, 0, 1]])
            H_img_tex = self.K @ np.stack([R_c_p[:, 0], R_c_p[:, 1], t_c_p], axis=1) @ A
            if v0:
                H_img_tex = shift @ H_img_tex
            warped = cv2.warpPerspective(
                tex, H_img_tex, (w, rows), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                borderValue=(0, 0, 0, 0)
            )
            a, b, c = (self.K_inv.T @ n_c) / d  # 1/z = a u + b v + c
            invz = np.float32(a) * self.u + np.float32(b) * v + np.float32(c)
            mask = (warped[..., 3] > 127) & (invz > invz_buf)
            np.copyto(out, warped[..., :3], where=mask[..., None])
            np.copyto(invz_buf, invz, where=mask)
        return out

    def _maybe_visible(self, plane: TexturedPlane, T_c_w: np.ndarray) -> bool:
        """False only when the plane is surely outside the view (all corners in front and off one side)."""
        X_c = plane.corners_w() @ T_c_w[:3, :3].T + T_c_w[:3, 3]
        if np.all(X_c[:, 2] <= 1e-3):
            return False
        if np.any(X_c[:, 2] <= 1e-3):
            return True
        uv = (X_c @ self.K.T)[:, :2] / X_c[:, 2:3]
        w, h = self.size
        return not (
            np.all(uv[:, 0] < 0) or np.all(uv[:, 0] >= w) or np.all(uv[:, 1] < 0) or np.all(uv[:, 1] >= h)
        )


def render_frames(
    T_w_c: Trajectory,
    intrinsics: CameraIntrinsics,
    fps: float = 30.0,
    scene: Scene | None = None,
    seed: int = 0,
    settings: RenderSettings | None = None,
    progress: Progress | bool = False,
    stats: dict | None = None,
) -> Iterator[tuple[float, np.ndarray, np.ndarray]]:
    """Yield ``(t [s], T_w_c (4, 4), frame (H, W, 3) uint8 BGR)`` at ``frame_times(T_w_c, fps)``.

    ``t`` and ``T_w_c`` are the mid-exposure of the middle row. Same options as
    :func:`render_video`; frames are identical for equal arguments (texture,
    placement and noise are all drawn from ``seed``). ``stats``, if given, gets
    ``subframes_max`` and ``subframes_mean`` (sub-frames per exposure, a frame's mean over its row bands).
    """
    settings = settings or RenderSettings()
    settings.check_for(fps)
    if scene is None:
        scene = default_scene(seed, center_w=T_w_c.positions.mean(axis=0), kind=settings.scene)
    renderer = FrameRenderer(scene, intrinsics)
    renderer.choose_levels(T_w_c.positions)
    f_px = 0.5 * (intrinsics.fx + intrinsics.fy)
    t_frames = frame_times(T_w_c, fps)
    poses = interpolate_poses(T_w_c, t_frames)
    noise_rng = np.random.default_rng([seed, 1])
    counts = []
    for k in progress_bar(range(len(t_frames)), desc="render", unit="frame", progress=progress):
        img, n_sub = render_exposed(renderer, T_w_c, float(t_frames[k]), settings, f_px)
        counts.append(n_sub)
        if settings.noise is not None:
            img = settings.noise.apply(img, noise_rng)
        elif img.dtype != np.uint8:
            img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        if stats is not None:
            stats.update(subframes_max=float(max(counts)), subframes_mean=float(np.mean(counts)))
        yield float(t_frames[k]), poses[k], img


def render_info(settings: RenderSettings, fps: float, intrinsics: CameraIntrinsics, n_frames: int,
                container_t0_s: float, scene_kind: str, stats: dict) -> dict:
    """What ``render.json`` holds: the settings (:meth:`RenderSettings.to_dict`, ``scene`` the kind or
    ``custom``), ``fps`` [Hz], image size [px], frame count, ``container_t0_s`` (trajectory time of
    container time 0) [s] and the sub-frame counts used."""
    return {**settings.to_dict(), "scene": scene_kind, "fps": float(fps), "width": int(intrinsics.width or 0),
            "height": int(intrinsics.height or 0), "frames": int(n_frames), "container_t0_s": float(container_t0_s),
            **stats}


def read_render_info(video_path: str | os.PathLike) -> dict | None:
    """``render.json`` beside ``video_path`` when it describes that file (same name and byte size), else None."""
    video = Path(video_path)
    sidecar = video.parent / RENDER_INFO_NAME
    try:
        info = json.loads(sidecar.read_text(encoding="utf-8"))
        size = video.stat().st_size
    except (OSError, ValueError):
        return None
    if not isinstance(info, dict) or info.get("video_file") != video.name or info.get("video_bytes") != size:
        return None
    return info


def _open_writer(path: Path, fps: float, size: tuple[int, int]) -> tuple[cv2.VideoWriter, str]:
    for fourcc in FOURCCS:
        writer = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*fourcc), float(fps), size)
        if writer.isOpened():
            return writer, fourcc
        writer.release()
    raise SpringgraphError(f"OpenCV cannot write an .mp4 video here (tried fourcc {', '.join(FOURCCS)})")


def render_video(
    T_w_c: Trajectory,
    intrinsics: CameraIntrinsics,
    out_path: str | os.PathLike,
    fps: float = 30.0,
    scene: Scene | None = None,
    seed: int = 0,
    settings: RenderSettings | None = None,
    progress: Progress | bool = True,
    overwrite: bool = False,
) -> RenderedVideo:
    """Render the camera trajectory to ``out_path/video.mp4``; write ``out_path/intrinsics.yaml`` and ``render.json``.

    ``render.json`` (:func:`render_info`, plus ``video_file`` and ``video_bytes``, which
    :func:`read_render_info` checks) names the settings.
    ``T_w_c``: camera-to-world poses (OpenCV optical camera frame, world z up),
    any rate (the simulator's 360 Hz: blur and rolling shutter interpolate
    between its samples); frames are stamped at ``fps`` from the first pose on.
    ``scene`` defaults to :func:`default_scene` ``(seed, kind=settings.scene)``
    centred on the mean camera position. ``settings``: exposure, readout, noise
    (:class:`RenderSettings`; default sharp, global shutter, noise-free). The
    files appear together or not at all; an existing non-empty ``out_path`` is
    refused unless ``overwrite``, which replaces it whole.
    """
    settings = settings or RenderSettings()
    settings.check_for(fps)
    start = time.perf_counter()
    size = (int(intrinsics.width or 0), int(intrinsics.height or 0))
    if size[0] <= 0 or size[1] <= 0:
        raise ValueError("intrinsics need width and height to render")
    t_list, T_list = [], []
    stats: dict = {}
    with atomic_output_dir(out_path, overwrite=overwrite) as staging:
        writer, fourcc = _open_writer(staging / VIDEO_NAME, fps, size)
        try:
            for t, T, img in render_frames(T_w_c, intrinsics, fps, scene, seed, settings, progress, stats):
                writer.write(img)
                t_list.append(t)
                T_list.append(T)
        finally:
            writer.release()
        write_opencv_intrinsics(staging / INTRINSICS_NAME, intrinsics)
        info = render_info(settings, fps, intrinsics, len(t_list), t_list[0],
                           settings.scene.value if scene is None else "custom", stats)
        info.update(video_file=VIDEO_NAME, video_bytes=(staging / VIDEO_NAME).stat().st_size)
        write_json(staging / RENDER_INFO_NAME, info)
    out = Path(out_path)
    frames = Trajectory(np.array(t_list), np.array(T_list), name=f"{out / VIDEO_NAME} (truth at frames)")
    return RenderedVideo(
        video_path=out / VIDEO_NAME,
        intrinsics_path=out / INTRINSICS_NAME,
        T_w_c_frames=frames,
        container_t0_s=float(t_list[0]),
        fourcc=fourcc,
        render_seconds=time.perf_counter() - start,
        info=info,
    )


def synthetic_camera_path(
    seconds: float = 3.0,
    rate_hz: float = 360.0,
    speed_mps: float = 0.5,
    wobble_deg: float = 3.0,
    seed: int = 0,
) -> Trajectory:
    """A smooth handheld-like camera path ``T_w_c`` for tests and benchmarks (not the simulator).

    The camera looks roughly along world +x (optical z horizontal, image y
    down = world -z), sweeps sideways at about ``speed_mps`` [m/s] with slow
    yaw panning (+-15 deg) and a ``wobble_deg`` roll/pitch wobble near 2.5 Hz.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(seconds * rate_hz)) + 1) / rate_hz
    ph = rng.uniform(0, 2 * np.pi, 6)
    f_y = 0.12
    amp_y = speed_mps / (2 * np.pi * f_y)
    p = np.stack(
        [
            0.15 * np.sin(2 * np.pi * 0.25 * t + ph[0]),
            amp_y * np.sin(2 * np.pi * f_y * t + ph[1]) - amp_y * np.sin(ph[1]),
            0.05 * np.sin(2 * np.pi * 0.4 * t + ph[2]),
        ],
        axis=1,
    )
    w = np.deg2rad(wobble_deg)
    yaw = np.deg2rad(15.0) * np.sin(2 * np.pi * 0.1 * t + ph[3])
    roll = w * np.sin(2 * np.pi * 2.5 * t + ph[4])
    pitch = w * np.sin(2 * np.pi * 2.1 * t + ph[5])
    R_w_c0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # optical z = world x
    zeros = np.zeros_like(t)
    R_yaw = so3_exp(np.stack([zeros, zeros, yaw], 1))
    R_wob = so3_exp(np.stack([pitch, zeros, roll], 1))  # in the camera frame: about x (pitch), z (roll)
    R = R_yaw @ R_w_c0 @ R_wob
    return Trajectory(t, make_T(R, p), name="synthetic camera path")
