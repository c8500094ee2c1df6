"""Frames and timestamps from any video OpenCV opens (stride, resize, container time [s])."""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from springgraph.errors import VOError

Resize = tuple[int, int] | float | None
"""``(width, height)`` in pixels, a scale factor, or ``None`` (keep the size)."""


@dataclass(frozen=True)
class VideoInfo:
    """What the container reports: frame count (may be an estimate), rate [Hz], size [px]."""

    path: Path
    num_frames: int
    fps: float
    width: int
    height: int


@dataclass(frozen=True)
class VideoFrame:
    """One decoded frame: ``index`` in the container, time ``t`` [s] from the container, BGR image."""

    index: int
    t: float
    image: np.ndarray


def _open(path: str | os.PathLike) -> cv2.VideoCapture:
    p = Path(path)
    if not p.is_file():
        raise VOError(f"{p}: video file not found")
    cap = cv2.VideoCapture(str(p))
    if not cap.isOpened():
        cap.release()
        raise VOError(f"{p}: OpenCV cannot open this file as a video")
    return cap


def probe_video(path: str | os.PathLike) -> VideoInfo:
    """Container metadata; raises :class:`VOError` when the file is not a readable video."""
    cap = _open(path)
    try:
        info = VideoInfo(
            path=Path(path),
            num_frames=int(cap.get(cv2.CAP_PROP_FRAME_COUNT)),
            fps=float(cap.get(cv2.CAP_PROP_FPS)),
            width=int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            height=int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
        )
        ok, _ = cap.read()
    finally:
        cap.release()
    if not ok or info.width <= 0 or info.height <= 0:
        raise VOError(f"{path}: no decodable frames")
    return info


def output_size(width: int, height: int, resize: Resize) -> tuple[int, int]:
    """Frame size ``(width, height)`` [px] after ``resize``."""
    if resize is None:
        return width, height
    if isinstance(resize, (int, float)) and not isinstance(resize, bool):
        if resize <= 0:
            raise ValueError(f"resize factor must be positive, got {resize}")
        return max(1, int(round(width * resize))), max(1, int(round(height * resize)))
    w, h = (int(v) for v in resize)
    if w <= 0 or h <= 0:
        raise ValueError(f"resize size must be positive, got {resize}")
    return w, h


def iter_frames(
    path: str | os.PathLike,
    stride: int = 1,
    resize: Resize = None,
    max_frames: int | None = None,
) -> Iterator[VideoFrame]:
    """Decode every ``stride``-th frame (resized), at most ``max_frames`` of them.

    Times come from the container (``CAP_PROP_POS_MSEC`` of each decoded
    frame, in seconds); where the container gives none or non-increasing
    times, ``index / fps`` is used instead for the whole video.
    """
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    cap = _open(path)
    try:
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        index, emitted, last_t = -1, 0, -np.inf
        use_index_time = False
        while max_frames is None or emitted < max_frames:
            ok = cap.grab()
            if not ok:
                break
            index += 1
            if index % stride:
                continue
            ok, img = cap.retrieve()
            if not ok or img is None:
                break
            t = float(cap.get(cv2.CAP_PROP_POS_MSEC)) / 1000.0
            if not use_index_time and (not np.isfinite(t) or t <= last_t):
                if emitted > 1 or fps <= 0:
                    raise VOError(f"{path}: container timestamps not increasing at frame {index}")
                use_index_time = fps > 0
            if use_index_time:
                t = index / fps
            last_t = t
            if resize is not None:
                size = output_size(img.shape[1], img.shape[0], resize)
                if size != (img.shape[1], img.shape[0]):
                    img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
            emitted += 1
            yield VideoFrame(index=index, t=t, image=img)
    finally:
        cap.release()
    if emitted == 0:
        raise VOError(f"{path}: no decodable frames")
