"""Synthetic video of a textured plane scene seen along a camera trajectory.

Frames and conventions:

- World ``w``: gravity-aligned, z up (DESIGN.md section 3); metres.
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
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from springgraph.atomic import atomic_output_dir
from springgraph.errors import SpringgraphError
from springgraph.formats import CameraIntrinsics, write_opencv_intrinsics
from springgraph.lie import inv_T, make_T, so3_exp, so3_log
from springgraph.trajectory import Trajectory

VIDEO_NAME = "video.mp4"
INTRINSICS_NAME = "intrinsics.yaml"
# This OpenCV build (FFmpeg backend, no software H.264 encoder) writes MPEG-4
# Part 2 ('mp4v') into .mp4; 'avc1' fails to open. Tried in this order.
FOURCCS = ("mp4v", "avc1")


@dataclass(frozen=True)
class TexturedPlane:
    """A rectangle ``size_m = (width along x_p, height along y_p)`` [m] at pose ``T_w_p``.

    ``texture`` (H, W, 3) uint8 BGR covers the whole rectangle; texel size is
    ``size_m[0] / W`` along x_p and ``size_m[1] / H`` along y_p.
    """

    T_w_p: np.ndarray
    size_m: tuple[float, float]
    texture: np.ndarray
    pyramid: list[np.ndarray] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        tex = np.ascontiguousarray(self.texture, dtype=np.uint8)
        if tex.ndim != 3 or tex.shape[2] != 3:
            raise ValueError(f"texture must be (H, W, 3) uint8, got {tex.shape}")
        bgra = np.dstack([tex, np.full(tex.shape[:2], 255, np.uint8)])
        levels = [bgra]
        while min(levels[-1].shape[:2]) >= 32 and len(levels) < 6:
            levels.append(cv2.pyrDown(levels[-1]))
        object.__setattr__(self, "T_w_p", np.asarray(self.T_w_p, dtype=float))
        object.__setattr__(self, "texture", tex)
        object.__setattr__(self, "pyramid", levels)

    @property
    def texel_m(self) -> float:
        """Mean texel size at pyramid level 0 [m]."""
        h, w = self.texture.shape[:2]
        return 0.5 * (self.size_m[0] / w + self.size_m[1] / h)

    def corners_w(self) -> np.ndarray:
        """The four corners in the world frame (4, 3) [m]."""
        a, b = 0.5 * self.size_m[0], 0.5 * self.size_m[1]
        c_p = np.array([[-a, -b, 0, 1], [a, -b, 0, 1], [a, b, 0, 1], [-a, b, 0, 1]], dtype=float)
        return (c_p @ self.T_w_p.T)[:, :3]


@dataclass(frozen=True)
class Scene:
    """Textured planes and a background colour (BGR) seen where no plane is."""

    planes: tuple[TexturedPlane, ...]
    background_bgr: tuple[int, int, int] = (90, 90, 90)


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


# --------------------------------------------------------------------------- textures and scene


def procedural_texture(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """Non-repeating multi-scale texture (H, W, 3) uint8 BGR.

    Sum of value-noise octaves (cells of 4-256 texels, amplitude growing with
    cell size, roughly pink) plus random filled circles, polygons and lines
    with log-uniform sizes, lightly blurred against aliasing.
    """
    img = np.zeros((height, width, 3), np.float32)
    for cell in (256, 128, 64, 32, 16, 8, 4):
        gh, gw = height // cell + 2, width // cell + 2
        grid = rng.random((gh, gw, 3), dtype=np.float32)
        up = cv2.resize(grid, (gw * cell, gh * cell), interpolation=cv2.INTER_CUBIC)[:height, :width]
        img += (cell / 256.0) ** 0.35 * (up - 0.5)
    img = (img - img.min()) / max(float(np.ptp(img)), 1e-6) * 255.0
    canvas = img.astype(np.uint8)
    n_shapes = int(height * width / 1500)
    for _ in range(n_shapes):
        color = tuple(int(c) for c in rng.integers(0, 256, 3))
        size = float(np.exp(rng.uniform(np.log(3.0), np.log(60.0))))
        cx, cy = rng.uniform(0, width), rng.uniform(0, height)
        kind = rng.integers(0, 3)
        if kind == 0:
            cv2.circle(canvas, (int(cx), int(cy)), max(1, int(size / 2)), color, -1, cv2.LINE_AA)
        elif kind == 1:
            k = int(rng.integers(3, 7))
            ang = np.sort(rng.uniform(0, 2 * np.pi, k))
            rad = size * rng.uniform(0.3, 0.7, k)
            pts = np.stack([cx + rad * np.cos(ang), cy + rad * np.sin(ang)], axis=1).astype(np.int32)
            cv2.fillPoly(canvas, [pts], color, cv2.LINE_AA)
        else:
            a = rng.uniform(0, np.pi)
            p0 = (int(cx), int(cy))
            p1 = (int(cx + 2 * size * np.cos(a)), int(cy + 2 * size * np.sin(a)))
            cv2.line(canvas, p0, p1, color, max(1, int(size / 12)), cv2.LINE_AA)
    return cv2.GaussianBlur(canvas, (0, 0), 0.7)


def _plane_pose(center: np.ndarray, normal: np.ndarray, up: np.ndarray) -> np.ndarray:
    """``T_w_p`` with z_p along ``normal`` and y_p as close as possible to ``-up``."""
    z = normal / np.linalg.norm(normal)
    y = -up + np.dot(up, z) * z
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return make_T(np.stack([x, y, z], axis=1), center)


def default_scene(
    seed: int = 0,
    center_w: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
    half_extent_m: tuple[float, float, float] = (3.5, 3.0, 2.0),
    texel_m: float = 0.006,
    num_panels: int = 6,
) -> Scene:
    """A closed box room around ``center_w`` plus free-standing panels, all textured.

    Walls sit ``half_extent_m`` [m] from the centre along world x, y and z (z
    up: floor and ceiling), so a camera near the centre sees textured planes
    1.5-6 m away in every direction. ``num_panels`` vertical panels stand
    1.8-2.6 m from the centre at evenly spread, jittered bearings (depth
    variation, parallax and occlusion in most viewing directions).
    Each plane gets its own texture from ``seed``.
    """
    rng = np.random.default_rng(seed)
    c = np.asarray(center_w, dtype=float)
    hx, hy, hz = half_extent_m
    ez = np.array([0.0, 0.0, 1.0])
    faces = [
        (c + [hx, 0, 0], [-1, 0, 0], ez, (2 * hy, 2 * hz)),
        (c + [-hx, 0, 0], [1, 0, 0], ez, (2 * hy, 2 * hz)),
        (c + [0, hy, 0], [0, -1, 0], ez, (2 * hx, 2 * hz)),
        (c + [0, -hy, 0], [0, 1, 0], ez, (2 * hx, 2 * hz)),
        (c + [0, 0, -hz], [0, 0, 1], np.array([0.0, 1.0, 0.0]), (2 * hx, 2 * hy)),
        (c + [0, 0, hz], [0, 0, -1], np.array([0.0, 1.0, 0.0]), (2 * hx, 2 * hy)),
    ]
    planes = []
    for center, normal, up, size in faces:
        T_w_p = _plane_pose(np.asarray(center, float), np.asarray(normal, float), up)
        planes.append(_textured(rng, T_w_p, size, texel_m))
    for k in range(num_panels):
        bearing = 2 * np.pi * (k + rng.uniform(0.2, 0.8)) / max(num_panels, 1)
        dist = rng.uniform(1.8, 2.6)
        pos = c + [dist * np.cos(bearing), dist * np.sin(bearing), rng.uniform(-0.5, 0.3)]
        yaw = bearing + np.pi + rng.uniform(-0.6, 0.6)
        normal = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        size = (rng.uniform(0.8, 1.4), rng.uniform(0.8, 1.6))
        planes.append(_textured(rng, _plane_pose(pos, normal, ez), size, texel_m))
    return Scene(planes=tuple(planes))


def _textured(rng: np.random.Generator, T_w_p: np.ndarray, size: tuple[float, float], texel_m: float) -> TexturedPlane:
    w = max(8, int(round(size[0] / texel_m)))
    h = max(8, int(round(size[1] / texel_m)))
    return TexturedPlane(T_w_p=T_w_p, size_m=(float(size[0]), float(size[1])), texture=procedural_texture(rng, h, w))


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
    progress: bool = False,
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
    for k in tqdm(range(len(t_frames)), desc="render", unit="frame", disable=not progress):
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
    progress: bool = True,
    exposure_fraction: float = 0.5,
) -> RenderedVideo:
    """Render the camera trajectory to ``out_path/video.mp4`` and write ``out_path/intrinsics.yaml``.

    ``T_w_c``: camera-to-world poses (OpenCV optical camera frame, world z up),
    any rate; frames are rendered at ``fps`` from the first pose on, poses
    interpolated. ``scene`` defaults to :func:`default_scene` ``(seed)``
    centred on the mean camera position. ``motion_blur_subframes`` > 1
    averages that many renders spread over ``exposure_fraction / fps`` s
    around each frame time. ``noise_sigma``: std of additive Gaussian sensor
    noise in 8-bit grey levels. Both files appear together or not at all.
    """
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    start = time.perf_counter()
    size = (int(intrinsics.width or 0), int(intrinsics.height or 0))
    if size[0] <= 0 or size[1] <= 0:
        raise ValueError("intrinsics need width and height to render")
    t_list, T_list = [], []
    with atomic_output_dir(out_path) as staging:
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
