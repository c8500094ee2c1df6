"""Scene of the synthetic video: textured planes (a box room plus free-standing panels).

Two texture kinds (:class:`SceneKind`): ``rich`` (:func:`procedural_texture`:
multi-scale noise and hundreds of shapes per wall, corners everywhere) and
``poor`` (:func:`poor_texture`: smooth low-contrast shading and a few sparse
blobs, the white-wall case where a front end finds few corners).

Frames: world ``w`` gravity-aligned, z up (docs/conventions.md), metres; plane
frame ``p``: the plane is ``z_p = 0``, centred on the origin, its texture's
columns along ``x_p`` and rows along ``y_p``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum

import cv2
import numpy as np

from springgraph.lie import make_T


class SceneKind(StrEnum):
    """Texture of every plane: ``rich`` (:func:`procedural_texture`) or ``poor`` (:func:`poor_texture`)."""

    RICH = "rich"
    POOR = "poor"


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


def poor_texture(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """Texture-poor surface (H, W, 3) uint8 BGR: a plain paint colour with smooth shading and sparse blobs.

    A random mid-tone base colour, plus two value-noise octaves (cells of 128
    and 256 texels) of +-12 DN, plus one soft filled circle per 10000 texels
    (diameter 10-60 texels, contrast up to +-60 DN), blurred with sigma 1.5
    texels: corners only at the blobs.
    """
    base = rng.uniform(90, 190, 3).astype(np.float32)
    img = np.empty((height, width, 3), np.float32)
    img[:] = base
    for cell in (256, 128):
        gh, gw = height // cell + 2, width // cell + 2
        grid = rng.random((gh, gw, 1), dtype=np.float32)
        up = cv2.resize(grid, (gw * cell, gh * cell), interpolation=cv2.INTER_CUBIC)[:height, :width]
        img += 24.0 * (up.reshape(height, width, 1) - 0.5)
    canvas = np.clip(img, 0, 255).astype(np.uint8)
    for _ in range(max(1, int(height * width / 10000))):
        shift = rng.uniform(-60, 60)
        color = tuple(int(np.clip(c + shift, 0, 255)) for c in base)
        radius = max(1, int(rng.uniform(5, 30)))
        cv2.circle(canvas, (int(rng.uniform(0, width)), int(rng.uniform(0, height))), radius, color, -1, cv2.LINE_AA)
    return cv2.GaussianBlur(canvas, (0, 0), 1.5)


TEXTURES: dict[SceneKind, Callable[[np.random.Generator, int, int], np.ndarray]] = {
    SceneKind.RICH: procedural_texture, SceneKind.POOR: poor_texture}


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
    kind: SceneKind | str = SceneKind.RICH,
) -> Scene:
    """A closed box room around ``center_w`` plus free-standing panels, all textured (``kind``: :class:`SceneKind`).

    Walls sit ``half_extent_m`` [m] from the centre along world x, y and z (z
    up: floor and ceiling), so a camera near the centre sees textured planes
    1.5-6 m away in every direction. ``num_panels`` vertical panels stand
    1.8-2.6 m from the centre at evenly spread, jittered bearings (depth
    variation, parallax and occlusion in most viewing directions).
    Each plane gets its own texture from ``seed``.
    """
    texture = TEXTURES[SceneKind(kind)]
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
        planes.append(_textured(rng, T_w_p, size, texel_m, texture))
    for k in range(num_panels):
        bearing = 2 * np.pi * (k + rng.uniform(0.2, 0.8)) / max(num_panels, 1)
        dist = rng.uniform(1.8, 2.6)
        pos = c + [dist * np.cos(bearing), dist * np.sin(bearing), rng.uniform(-0.5, 0.3)]
        yaw = bearing + np.pi + rng.uniform(-0.6, 0.6)
        normal = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        size = (rng.uniform(0.8, 1.4), rng.uniform(0.8, 1.6))
        planes.append(_textured(rng, _plane_pose(pos, normal, ez), size, texel_m, texture))
    return Scene(planes=tuple(planes))


def _textured(rng: np.random.Generator, T_w_p: np.ndarray, size: tuple[float, float], texel_m: float,
              texture: Callable[[np.random.Generator, int, int], np.ndarray]) -> TexturedPlane:
    w = max(8, int(round(size[0] / texel_m)))
    h = max(8, int(round(size[1] / texel_m)))
    return TexturedPlane(T_w_p=T_w_p, size_m=(float(size[0]), float(size[1])), texture=texture(rng, h, w))
