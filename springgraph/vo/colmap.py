"""COLMAP back end of the VO front end: pycolmap SIFT, sequential matching, incremental mapping.

One camera with the given intrinsics (fixed), sequential matching, incremental
mapping; the largest model is the trajectory, the other models are reported as
``segments``. Every pycolmap call of springgraph lives in this module and in
:mod:`springgraph.vo.window_ba` (the API changes between versions; written
against pycolmap 4.2.1).

Frames: ``w`` is COLMAP's world, scale arbitrary; ``c`` the OpenCV optical
camera frame; ``T_w_c`` maps camera coordinates into ``w``. Times are the
container's, in seconds.
"""

from __future__ import annotations

import contextlib
import shutil
import signal
import tempfile
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pycolmap

from springgraph.formats import CameraIntrinsics
from springgraph.lie import inv_T
from springgraph.progress import Progress, progress_bar
from springgraph.vo.result import VOMethod, VOResult, trajectory_from_stamps
from springgraph.vo.video import VideoFrame


def _restore_python_sigterm() -> None:
    """pycolmap's glog installs a C-level SIGTERM handler (a stack trace, then the process dies) over Python's:
    hand the signal back to Python's handler, so that the CLI's unwinding on ``kill`` (cli/main.py: staging
    folders removed) still runs. Only the main thread may set handlers; elsewhere nothing changes."""
    with contextlib.suppress(ValueError):
        signal.signal(signal.SIGTERM, signal.getsignal(signal.SIGTERM))


_restore_python_sigterm()


@dataclass(frozen=True)
class ColmapOptions:
    """pycolmap settings (chosen on rendered 640x480 video)."""

    max_num_features: int = 1024
    first_octave: int = 0
    overlap: int = 5
    quadratic_overlap: bool = True
    init_min_tri_angle_deg: float = 4.0
    min_model_size: int = 3
    num_threads: int = -1
    random_seed: int = 0
    extraction_chunk: int = 16


def backend_version() -> str:
    """The pycolmap version (part of the VO cache key)."""
    return f"pycolmap {pycolmap.__version__}"


@contextlib.contextmanager
def quiet_colmap() -> Iterator[None]:
    """Keep glog INFO lines of COLMAP off the terminal (warnings still show)."""
    old = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 2
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = old


def run_colmap(frames: Iterable[VideoFrame], total: int | None, intr: CameraIntrinsics, opts: ColmapOptions,
               progress: Progress | bool, label: str) -> VOResult:
    """COLMAP VO over ``frames`` (``total``: expected count for the progress bar); ``settings`` left empty."""
    timings: dict[str, float] = {}
    work = Path(tempfile.mkdtemp(prefix="springgraph-colmap-"))
    try:
        image_dir = work / "images"
        image_dir.mkdir()
        t0 = time.perf_counter()
        names, stamps = [], {}
        for fr in progress_bar(frames, desc="vo: decode", total=total, unit="frame", progress=progress):
            name = f"frame_{fr.index:07d}.png"
            cv2.imwrite(str(image_dir / name), fr.image)
            names.append(name)
            stamps[name] = fr.t
        timings["decode"] = time.perf_counter() - t0
        n = len(names)
        database = work / "database.db"
        device = pycolmap.Device.cpu
        with quiet_colmap():
            # 1. SIFT extraction, one fixed camera from the given intrinsics, in chunks for progress
            t0 = time.perf_counter()
            model, params = _colmap_camera(intr)
            ext = pycolmap.FeatureExtractionOptions()
            ext.sift.max_num_features = opts.max_num_features
            ext.sift.first_octave = opts.first_octave
            ext.num_threads = opts.num_threads
            bar = progress_bar(desc="vo: SIFT extraction", total=n, unit="frame", progress=progress)
            for i in range(0, n, opts.extraction_chunk):
                reader = pycolmap.ImageReaderOptions(camera_model=model, camera_params=params)
                if i > 0:
                    reader.existing_camera_id = 1
                chunk = names[i : i + opts.extraction_chunk]
                pycolmap.extract_features(
                    database, image_dir, image_names=chunk, camera_mode=pycolmap.CameraMode.SINGLE,
                    reader_options=reader, extraction_options=ext, device=device,
                )
                bar.update(len(chunk))
            bar.close()
            timings["extraction"] = time.perf_counter() - t0
            # 2. sequential matching (one call: pycolmap reports no per-pair progress)
            t0 = time.perf_counter()
            bar = progress_bar(desc="vo: sequential matching", total=1, unit="stage", progress=progress)
            matching = pycolmap.FeatureMatchingOptions()
            matching.num_threads = opts.num_threads
            pairing = pycolmap.SequentialPairingOptions(overlap=opts.overlap, quadratic_overlap=opts.quadratic_overlap)
            pycolmap.match_sequential(database, matching_options=matching, pairing_options=pairing, device=device)
            bar.update(1)
            bar.close()
            timings["matching"] = time.perf_counter() - t0
            # 3. incremental mapping, intrinsics fixed; progress per registered image
            t0 = time.perf_counter()
            mapping = pycolmap.IncrementalPipelineOptions()
            mapping.ba_refine_focal_length = False
            mapping.ba_refine_principal_point = False
            mapping.ba_refine_extra_params = False
            mapping.mapper.abs_pose_refine_focal_length = False
            mapping.mapper.abs_pose_refine_extra_params = False
            mapping.mapper.init_min_tri_angle = opts.init_min_tri_angle_deg
            mapping.min_model_size = min(opts.min_model_size, max(n, 2))
            mapping.num_threads = opts.num_threads
            mapping.random_seed = opts.random_seed
            mapping.multiple_models = True
            bar = progress_bar(desc="vo: incremental mapping", total=n, unit="frame", progress=progress)
            sparse = work / "sparse"
            sparse.mkdir()
            recs = pycolmap.incremental_mapping(
                database, image_dir, sparse, mapping,
                initial_image_pair_callback=lambda: bar.update(2),
                next_image_callback=lambda: bar.update(1),
            )
            bar.close()
            timings["mapping"] = time.perf_counter() - t0
        models, stats = [], []
        for rec in recs.values():
            t_list, T_list = [], []
            for image in rec.images.values():
                if not image.has_pose or image.name not in stamps:
                    continue
                T_c_w = np.eye(4)
                T_c_w[:3, :] = image.cam_from_world().matrix()
                t_list.append(stamps[image.name])
                T_list.append(inv_T(T_c_w))
            models.append(trajectory_from_stamps(t_list, T_list, f"{label} (colmap)"))
            stats.append(_frame_stats(rec, stamps, intr))
        order = sorted(range(len(models)), key=lambda k: len(models[k]), reverse=True)
        models = [models[k] for k in order]
        main = models[0] if models else trajectory_from_stamps([], [], f"{label} (colmap)")
        info = {"num_models": len(models), "model_sizes": [len(m) for m in models],
                **(stats[order[0]] if models else {})}
        if not models:
            info["diagnosis"] = "COLMAP found no initial image pair (no model)"
        elif len(models) > 1:
            info["diagnosis"] = f"the reconstruction split into {len(models)} models of {info['model_sizes']} frames"
        return VOResult(
            trajectory=main,
            registered_fraction=len(main) / max(n, 1),
            num_frames=n,
            segments=models[1:],
            timings=timings,
            method=VOMethod.COLMAP.value,
            settings={},
            info=info,
        )
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _frame_stats(rec: pycolmap.Reconstruction, stamps: dict[str, float], intr: CameraIntrinsics) -> dict[str, list]:
    """Per registered image of ``rec`` in time order, the ``VOResult.info`` lists of the KLT front ends:
    SIFT features (``tracks_per_frame``), those with a 3D point, and their median reprojection error [px]."""
    rows = []
    for image in rec.images.values():
        if not image.has_pose or image.name not in stamps:
            continue
        pts = [p for p in image.points2D if p.has_point3D()]
        err = 0.0
        if pts:
            X = np.array([rec.points3D[p.point3D_id].xyz for p in pts], float)
            pose = image.cam_from_world().matrix()
            rvec = cv2.Rodrigues(np.ascontiguousarray(pose[:, :3]))[0]
            uv, _ = cv2.projectPoints(X, rvec, pose[:, 3].copy(), intr.K, np.asarray(intr.dist, float))
            err = round(float(np.median(np.linalg.norm(uv.reshape(-1, 2) - [p.xy for p in pts], axis=1))), 4)
        rows.append((stamps[image.name], image.num_points2D(), len(pts), err))
    rows.sort()
    return {"tracks_per_frame": [r[1] for r in rows], "landmarks_per_frame": [r[2] for r in rows],
            "reproj_px_per_frame": [r[3] for r in rows]}


def _colmap_camera(intr: CameraIntrinsics) -> tuple[str, str]:
    """COLMAP camera model name and parameter string for the intrinsics."""
    base = [intr.fx, intr.fy, intr.cx, intr.cy]
    if np.any(intr.dist != 0):
        return "OPENCV", ",".join(repr(float(v)) for v in [*base, *intr.dist])
    return "PINHOLE", ",".join(repr(float(v)) for v in base)
