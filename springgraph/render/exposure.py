"""One frame integrated over its exposure and rolling-shutter readout (:mod:`springgraph.render.settings`).

The image of a row ``r`` is the time average of the radiance over its exposure
window, in linear DN:

    I_r = 1 / E * integral_{t_r - E/2}^{t_r + E/2} render(T_w_c(t))_r dt,
    t_r = t_k + ((r + 0.5) / H - 0.5) * readout_s

approximated by

- **rolling shutter**: ``B`` row bands (:func:`row_band_edges`), every row of a
  band at the band's mean row time; the time error of a row is at most
  ``readout_s / (2 B)``, so an image feature moving ``v`` px/s is placed within
  ``v * readout_s / (2 B)`` px of its true row position;
- **exposure**: the midpoint rule on ``n`` equal sub-intervals
  (:func:`subframe_offsets`), ``n`` chosen per frame so that the image moves at
  most about one pixel between sub-frames (:func:`subframe_count`), capped at
  ``max_subframes``; with rolling shutter each band gets its own count over
  its own exposure window.

Poses come from the trajectory at its own rate (slerp / linear between samples,
:func:`springgraph.render.poses.interpolate_poses`); times outside it are clamped
to its ends. Zero exposure and zero readout is one render at ``t_k``: exactly the
sharp global-shutter frame.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from springgraph.lie import so3_log
from springgraph.render.poses import clamp_times, interpolate_poses
from springgraph.render.settings import RenderSettings
from springgraph.trajectory import Trajectory

__all__ = ["RowRenderer", "row_band_edges", "row_time_offsets", "subframe_offsets", "subframe_count",
           "render_exposed", "NEAR_DEPTH_M", "SUBFRAME_STEP_PX"]

#: depth [m] assumed for the translational image motion in :func:`subframe_count` (nearer than the scene's planes)
NEAR_DEPTH_M = 1.0
#: target image motion between two sub-frames [px]
SUBFRAME_STEP_PX = 1.0


class RowRenderer(Protocol):
    """Renders sensor rows ``r0 .. r1-1`` of the frame seen from ``T_w_c``: (r1 - r0, W, 3) uint8."""

    size: tuple[int, int]

    def render_rows(self, T_w_c: np.ndarray, r0: int, r1: int) -> np.ndarray: ...


def row_band_edges(height: int, n_bands: int) -> np.ndarray:
    """Band boundaries (B+1,) in rows, ``0 = e_0 < ... < e_B = height``, bands as equal as integers allow."""
    n = max(1, min(int(n_bands), int(height)))
    return np.round(np.linspace(0, height, n + 1)).astype(int)


def row_time_offsets(rows: np.ndarray, height: int, readout_s: float) -> np.ndarray:
    """Exposure centre of (fractional) row ``r`` relative to the stamp [s]: ``((r + 0.5) / H - 0.5) * readout_s``."""
    return ((np.asarray(rows, dtype=float) + 0.5) / height - 0.5) * readout_s


def subframe_offsets(n: int, exposure_s: float) -> np.ndarray:
    """Midpoint-rule sample times in the exposure, relative to its centre [s]: ``E ((j + 0.5) / n - 0.5)``."""
    return exposure_s * ((np.arange(n) + 0.5) / n - 0.5)


def subframe_count(traj: Trajectory, t_lo: float, t_hi: float, f_px: float, max_subframes: int) -> int:
    """Sub-frames for the window ``[t_lo, t_hi]`` [s]: ``ceil(motion_px / SUBFRAME_STEP_PX)`` in ``[1, max_subframes]``.

    ``motion_px = f_px * sum_i (|Log(R_i^T R_{i+1})| + |p_{i+1} - p_i| / NEAR_DEPTH_M)`` over the
    trajectory's samples inside the window (its ends interpolated): a bound on how far an image
    point at depth >= NEAR_DEPTH_M moves near the image centre.
    """
    lo, hi = clamp_times(traj, np.array([t_lo, t_hi]))
    if hi <= lo:
        return 1
    inside = traj.t[(traj.t > lo) & (traj.t < hi)]
    T = interpolate_poses(traj, np.concatenate([[lo], inside, [hi]]))
    dR = np.swapaxes(T[:-1, :3, :3], -1, -2) @ T[1:, :3, :3]
    angle = float(np.linalg.norm(so3_log(dR), axis=-1).sum())
    shift = float(np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=-1).sum())
    motion_px = f_px * (angle + shift / NEAR_DEPTH_M)
    return int(min(max(1, math.ceil(motion_px / SUBFRAME_STEP_PX)), max_subframes))


def render_exposed(renderer: RowRenderer, traj: Trajectory, t_stamp: float, settings: RenderSettings,
                   f_px: float) -> tuple[np.ndarray, float]:
    """Frame stamped ``t_stamp`` [s] (module docstring) and its sub-frame count (mean over the row bands).

    Returns (H, W, 3) uint8 for a sharp global-shutter frame (one render), otherwise float32
    linear DN (not yet quantised, noise not yet added).
    """
    w, h = renderer.size
    E, readout = settings.exposure_s, settings.readout_s
    edges = row_band_edges(h, settings.row_bands if readout > 0 else 1)
    mean_rows = 0.5 * (edges[:-1] + edges[1:] - 1)
    t_band = t_stamp + row_time_offsets(mean_rows, h, readout)
    counts = [1 if E == 0 else subframe_count(traj, t - E / 2, t + E / 2, f_px, settings.max_subframes)
              for t in t_band]
    if len(t_band) == 1 and counts[0] == 1:
        return renderer.render_rows(interpolate_poses(traj, clamp_times(traj, t_band))[0], 0, h), 1.0
    out = np.empty((h, w, 3), np.float32)
    for b, (t_b, n_sub) in enumerate(zip(t_band, counts)):
        r0, r1 = int(edges[b]), int(edges[b + 1])
        acc = np.zeros((r1 - r0, w, 3), np.float32)
        for T in interpolate_poses(traj, clamp_times(traj, t_b + subframe_offsets(n_sub, E))):
            acc += renderer.render_rows(T, r0, r1)
        out[r0:r1] = acc / n_sub
    return out, float(np.mean(counts))
