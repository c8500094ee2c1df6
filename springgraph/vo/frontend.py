"""VO front end entry point :func:`run_vo`: video -> camera poses ``T_w_c`` (arbitrary scale).

Dispatches to one back end (:mod:`springgraph.vo.colmap`, :mod:`springgraph.vo.klt`,
:mod:`springgraph.vo.klt_ba`)
after probing the video and checking the intrinsics, through the result cache
(:mod:`springgraph.vo.cache`).

Frames: ``w`` is the VO's own world (for ``klt`` / ``klt_ba`` the first registered camera;
for ``colmap`` COLMAP's), scale arbitrary; ``c`` is the OpenCV optical camera
frame (x right, y down, z forward); ``T_w_c`` maps camera coordinates into
``w``. Times are the container's, in seconds.
"""

from __future__ import annotations

import dataclasses
import os

from springgraph.errors import VOError
from springgraph.formats import CameraIntrinsics
from springgraph.progress import Progress
from springgraph.ranges import Range, check_range
from springgraph.vo import colmap, klt, klt_ba
from springgraph.vo.cache import cache_file, load_cached, store_cached
from springgraph.vo.colmap import ColmapOptions
from springgraph.vo.intrinsics import intrinsics_dict, load_intrinsics, scale_intrinsics
from springgraph.vo.klt import KLTOptions
from springgraph.vo.klt_ba import KLTBAOptions
from springgraph.vo.result import VOMethod, VOResult
from springgraph.vo.video import Resize, VideoInfo, iter_frames, output_size, probe_video


def run_vo(
    video_path: str | os.PathLike,
    intrinsics: CameraIntrinsics | str | os.PathLike | None,
    method: str | VOMethod = "colmap",
    stride: int = 1,
    resize: Resize = None,
    max_frames: int | None = None,
    cache_dir: str | os.PathLike | None = None,
    progress: Progress | bool = True,
    min_registered_fraction: float = 0.5,
    use_cache: bool = True,
    colmap_options: ColmapOptions | None = None,
    klt_options: KLTOptions | None = None,
    klt_ba_options: KLTBAOptions | None = None,
) -> VOResult:
    """Camera poses ``T_w_c`` from a video (see :mod:`springgraph.vo` for frames and methods).

    ``intrinsics``: of the video's native size (a :class:`CameraIntrinsics`
    or a file ``read_intrinsics`` reads); rescaled when ``resize`` is given.
    ``stride``: use every ``stride``-th frame; ``max_frames``: at most that many.
    Raises :class:`VOError` for an unreadable video, missing or mismatched
    intrinsics, VO that finds no model or loses track, and when less than
    ``min_registered_fraction`` of the frames are registered (the message
    gives the fraction). Successful results are cached, so a rerun with the
    same video bytes and settings returns at once; a failed run is not.
    """
    try:
        method = VOMethod(method)
    except ValueError:
        raise VOError(f"unknown VO method {method!r} (choose from {', '.join(m.value for m in VOMethod)})") from None
    check_range(stride, Range(1, 1e6), "stride")
    if max_frames is not None:
        check_range(max_frames, Range(2, None), "max_frames")
    check_range(min_registered_fraction, Range(0.0, 1.0), "min_registered_fraction")
    info, intr = check_vo_inputs(video_path, intrinsics)
    size = output_size(info.width, info.height, resize)
    intr_vo = scale_intrinsics(intr, *size)
    copts = colmap_options or ColmapOptions()
    kopts = klt_options or KLTOptions()
    bopts = klt_ba_options or KLTBAOptions()
    opts = {VOMethod.COLMAP: copts, VOMethod.KLT: kopts, VOMethod.KLT_BA: bopts}[method]
    settings = {
        "method": method.value,
        "stride": int(stride),
        "resize": list(size),
        "max_frames": max_frames,
        "intrinsics": intrinsics_dict(intr_vo),
        "options": dataclasses.asdict(opts),
        "backend": _backend_version(method),
    }
    cache_path = cache_file(video_path, settings, cache_dir) if use_cache else None
    cached = load_cached(cache_path) if cache_path is not None else None
    if cached is not None:
        _check_registered(cached, video_path, min_registered_fraction)
        return cached
    frames = iter_frames(video_path, stride=stride, resize=None if size == (info.width, info.height) else size,
                         max_frames=max_frames)
    total = _expected_frames(info.num_frames, stride, max_frames)
    if method is VOMethod.COLMAP:
        result = colmap.run_colmap(frames, total, intr_vo, copts, progress, str(video_path))
    elif method is VOMethod.KLT_BA:
        result = klt_ba.run_klt_ba(frames, total, intr_vo, bopts, progress, str(video_path))
    else:
        result = klt.run_klt(frames, total, intr_vo, kopts, progress, str(video_path))
    result.settings = settings
    _check_registered(result, video_path, min_registered_fraction)  # a failed run is not cached
    if cache_path is not None:
        store_cached(cache_path, result)
    return result


def check_vo_inputs(video_path: str | os.PathLike,
                    intrinsics: CameraIntrinsics | str | os.PathLike | None) -> tuple[VideoInfo, CameraIntrinsics]:
    """The video's container facts and the intrinsics checked against its size, in well under a second.

    Raises :class:`VOError` for a missing or unreadable video (no decodable first frame) and for missing,
    unreadable or mismatched intrinsics, so callers can check both before any slow work (loading a model).
    """
    info = probe_video(video_path)
    return info, load_intrinsics(intrinsics, info.width, info.height)


def _check_registered(result: VOResult, video_path: str | os.PathLike, min_fraction: float) -> None:
    if len(result.trajectory) < 2 or result.registered_fraction < min_fraction:
        extra = f"; {result.info['diagnosis']}" if result.info.get("diagnosis") else ""
        if result.segments:  # several models: the longest is the one counted
            extra += (f"; the VO split into {1 + len(result.segments)} models of "
                      f"{', '.join(str(n) for n in [len(result.trajectory), *map(len, result.segments)])} frames")
        raise VOError(
            f"{video_path}: VO ({result.method}) registered {len(result.trajectory)} of {result.num_frames} frames "
            f"({100 * result.registered_fraction:.0f}%), below the required {100 * min_fraction:.0f}%{extra}"
        )


def _backend_version(method: VOMethod) -> str:
    return {VOMethod.COLMAP: colmap.backend_version, VOMethod.KLT: klt.backend_version,
            VOMethod.KLT_BA: klt_ba.backend_version}[method]()


def _expected_frames(n_container: int, stride: int, max_frames: int | None) -> int | None:
    if n_container <= 0:
        return max_frames
    n = (n_container + stride - 1) // stride
    return min(n, max_frames) if max_frames is not None else n

