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
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from springgraph.atomic import atomic_output_dir
from springgraph.errors import SpringgraphError
from springgraph.formats import CameraIntrinsics, write_opencv_intrinsics
from springgraph.lie import inv_T, make_T, so3_exp, so3_log
from springgraph.progress import Progress, progress_bar
from springgraph.render.scene import Scene, TexturedPlane, default_scene
from springgraph.trajectory import Trajectory

VIDEO_NAME = "video.mp4"
INTRINSICS_NAME = "intrinsics.yaml"
# This OpenCV build (FFmpeg backend, no software H.264 encoder) writes MPEG-4
# Part 2 ('mp4v') into .mp4; 'avc1' fails to open. Tried in this order.
FOURCCS = ("mp4v", "avc1")


@dataclass(frozen=True)
class RenderedVideo:
    """What :func:`render_video` wrote.

    ``T_w_c_frames`` holds the rendered camera poses at the frame times in the
    input trajectory's clock; the container's timestamps are
    ``T_w_c_frames.t - container_t0_s`` (the first frame is at 0 s).
    """

    video_path: Path
    intrinsics_path: Path
    T_w_c_frames: Trajectory
    container_t0_s: float
    fourcc: str
    render_seconds: float


# --------------------------------------------------------------------------- poses


def interpolate_poses(traj: Trajectory, t: np.ndarray) -> np.ndarray:
    """Poses (M, 4, 4) at times ``t`` (M,) [s]: slerp on rotation, linear on position.

    Raises ``ValueError`` for times outside ``[traj.t[0], traj.t[-1]]``.
    """
    t = np.atleast_1d(np.asarray(t, dtype=float))
    if len(traj) < 2:
        raise ValueError("need at least two poses to interpolate")
    eps = 1e-9
    if np.any(t < traj.t[0] - eps) or np.any(t > traj.t[-1] + eps):
        raise ValueError(f"times outside the trajectory range [{traj.t[0]}, {traj.t[-1]}] s")
    i = np.clip(np.searchsorted(traj.t, t, side="right") - 1, 0, len(traj) - 2)
    u = np.clip((t - traj.t[i]) / (traj.t[i + 1] - traj.t[i]), 0.0, 1.0)
    R0, R1 = traj.rotations[i], traj.rotations[i + 1]
    dphi = so3_log(np.swapaxes(R0, -1, -2) @ R1)
    R = R0 @ so3_exp(u[:, None] * dphi)
    p = (1 - u)[:, None] * traj.positions[i] + u[:, None] * traj.positions[i + 1]
    return make_T(R, p)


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
        w, h = self.size
        out = self.background.copy()
        invz_buf = np.zeros((h, w), np.float32)  # inverse depth [1/m]; 0 = nothing yet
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
            warped = cv2.warpPerspective(
                tex, H_img_tex, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0, 0)
            )
            a, b, c = (self.K_inv.T @ n_c) / d  # 1/z = a u + b v + c
            invz = np.float32(a) * self.u + np.float32(b) * self.v + np.float32(c)
            mask = (warped[..., 3] > 127) & (invz > invz_buf)
            np.copyto(out, warped[..., :3], where=mask[..., None])
            np.copyto(invz_buf, invz, where=mask)
        if self.dist_maps is not None:
            out = cv2.remap(out, *self.dist_maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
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
    motion_blur_subframes: int = 0,
    noise_sigma: float = 0.0,
    exposure_fraction: float = 0.5,
    progress: Progress | bool = False,
) -> Iterator[tuple[float, np.ndarray, np.ndarray]]:
    """Yield ``(t [s], T_w_c (4, 4), frame (H, W, 3) uint8 BGR)`` at ``frame_times(T_w_c, fps)``.

    Same options as :func:`render_video`; frames are identical for equal
    arguments (texture, placement and noise are all drawn from ``seed``).
    """
    if scene is None:
        scene = default_scene(seed, center_w=T_w_c.positions.mean(axis=0))
    renderer = FrameRenderer(scene, intrinsics)
    renderer.choose_levels(T_w_c.positions)
    t_frames = frame_times(T_w_c, fps)
    poses = interpolate_poses(T_w_c, t_frames)
    noise_rng = np.random.default_rng([seed, 1])
    n_sub = max(1, int(motion_blur_subframes))
    exposure = exposure_fraction / fps
    for k in progress_bar(range(len(t_frames)), desc="render", unit="frame", progress=progress):
        if n_sub == 1:
            img = renderer.render(poses[k]).astype(np.float32) if noise_sigma > 0 else renderer.render(poses[k])
        else:
            t_sub = t_frames[k] + exposure * (np.arange(n_sub) / (n_sub - 1) - 0.5)
            t_sub = np.clip(t_sub, T_w_c.t[0], T_w_c.t[-1])
            acc = np.zeros(renderer.background.shape, np.float32)
            for T in interpolate_poses(T_w_c, t_sub):
                acc += renderer.render(T)
            img = acc / n_sub
        if noise_sigma > 0:
            img = img + noise_rng.normal(0.0, noise_sigma, img.shape).astype(np.float32)
        if img.dtype != np.uint8:
            img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        yield float(t_frames[k]), poses[k], img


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
    motion_blur_subframes: int = 0,
    noise_sigma: float = 0.0,
    progress: Progress | bool = True,
    exposure_fraction: float = 0.5,
    overwrite: bool = False,
) -> RenderedVideo:
    """Render the camera trajectory to ``out_path/video.mp4`` and write ``out_path/intrinsics.yaml``.

    ``T_w_c``: camera-to-world poses (OpenCV optical camera frame, world z up),
    any rate; frames are rendered at ``fps`` from the first pose on, poses
    interpolated. ``scene`` defaults to :func:`default_scene` ``(seed)``
    centred on the mean camera position. ``motion_blur_subframes`` > 1
    averages that many renders spread over ``exposure_fraction / fps`` s
    around each frame time. ``noise_sigma``: std of additive Gaussian sensor
    noise in 8-bit grey levels. Both files appear together or not at all; an existing
    non-empty ``out_path`` is refused unless ``overwrite``, which replaces it whole.
    """
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    start = time.perf_counter()
    size = (int(intrinsics.width or 0), int(intrinsics.height or 0))
    if size[0] <= 0 or size[1] <= 0:
        raise ValueError("intrinsics need width and height to render")
    t_list, T_list = [], []
    with atomic_output_dir(out_path, overwrite=overwrite) as staging:
        writer, fourcc = _open_writer(staging / VIDEO_NAME, fps, size)
        try:
            for t, T, img in render_frames(
                T_w_c, intrinsics, fps, scene, seed, motion_blur_subframes, noise_sigma, exposure_fraction, progress
            ):
                writer.write(img)
                t_list.append(t)
                T_list.append(T)
        finally:
            writer.release()
        write_opencv_intrinsics(staging / INTRINSICS_NAME, intrinsics)
    out = Path(out_path)
    frames = Trajectory(np.array(t_list), np.array(T_list), name=f"{out / VIDEO_NAME} (truth at frames)")
    return RenderedVideo(
        video_path=out / VIDEO_NAME,
        intrinsics_path=out / INTRINSICS_NAME,
        T_w_c_frames=frames,
        container_t0_s=float(t_list[0]),
        fourcc=fourcc,
        render_seconds=time.perf_counter() - start,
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
