"""Monocular VO front end: video -> camera poses ``T_w_c`` (arbitrary scale) with container timestamps.

Two methods behind one call, :func:`run_vo`:

- ``colmap``: pycolmap SIFT extraction with the given intrinsics (one camera,
  intrinsics fixed), sequential matching, incremental mapping; the largest
  model is the trajectory, the other models are reported as ``segments``.
  Every pycolmap call of springgraph lives in this module (its API changes
  between versions; written against pycolmap 4.2.1).
- ``klt``: OpenCV corners tracked with pyramidal Lucas-Kanade, essential-matrix
  initialisation, PnP against triangulated landmarks, periodic multi-view
  re-triangulation and a final pose/structure alternation. Fast, less accurate.

Frames: ``w`` is the VO's own world (for ``klt`` the first registered
camera; for ``colmap`` COLMAP's), scale arbitrary; ``c`` is the OpenCV
optical camera frame (x right, y down, z forward); ``T_w_c`` maps camera
coordinates into ``w``. Times are the container's, in seconds.

Results are cached under ``cache_dir`` by the SHA-256 of the video bytes and
the settings, so a rerun skips VO.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import hashlib
import json
import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from springgraph.atomic import atomic_output_file
from springgraph.errors import FormatError, VOError
from springgraph.formats import CameraIntrinsics, read_intrinsics
from springgraph.lie import inv_T
from springgraph.trajectory import Trajectory
from springgraph.video import Resize, file_sha256, iter_frames, output_size, probe_video, scale_intrinsics

CACHE_VERSION = 1
DEFAULT_CACHE_DIR = Path("~/.cache/springgraph/vo")


class VOMethod(str, enum.Enum):
    """VO back ends."""

    COLMAP = "colmap"
    KLT = "klt"


@dataclass
class VOResult:
    """VO output.

    ``trajectory``: ``T_w_c`` of the registered frames of the main model
    (container times [s], arbitrary scale). ``registered_fraction``: its frames
    over ``num_frames`` (frames handed to VO after stride and ``max_frames``).
    ``segments``: the other models (each in its own frame and scale).
    ``timings``: seconds per stage. ``info``: method-specific facts (models
    found, frame where tracking was lost, ...).
    """

    trajectory: Trajectory
    registered_fraction: float
    num_frames: int
    segments: list[Trajectory]
    timings: dict[str, float]
    method: str
    settings: dict
    info: dict = field(default_factory=dict)
    from_cache: bool = False

    def to_dict(self) -> dict:
        """JSON-ready dict (poses as nested lists, row-major 4x4)."""

        def traj(tr: Trajectory) -> dict:
            return {"t": tr.t.tolist(), "T_w_c": tr.T.tolist(), "name": tr.name}

        return {
            "version": CACHE_VERSION,
            "method": self.method,
            "settings": self.settings,
            "num_frames": self.num_frames,
            "registered_fraction": self.registered_fraction,
            "trajectory": traj(self.trajectory),
            "segments": [traj(s) for s in self.segments],
            "timings": self.timings,
            "info": self.info,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "VOResult":
        def traj(x: dict) -> Trajectory:
            return Trajectory(np.array(x["t"], float), np.array(x["T_w_c"], float).reshape(-1, 4, 4), x.get("name", ""))

        return cls(
            trajectory=traj(d["trajectory"]),
            registered_fraction=float(d["registered_fraction"]),
            num_frames=int(d["num_frames"]),
            segments=[traj(s) for s in d["segments"]],
            timings={k: float(v) for k, v in d["timings"].items()},
            method=d["method"],
            settings=d["settings"],
            info=d.get("info", {}),
        )


@dataclass(frozen=True)
class ColmapOptions:
    """pycolmap settings that worked on rendered 640x480 video here (DESIGN.md section 8)."""

    max_num_features: int = 1024
    first_octave: int = 0
    overlap: int = 5
    quadratic_overlap: bool = True
    init_min_tri_angle_deg: float = 4.0
    min_model_size: int = 3
    num_threads: int = -1
    random_seed: int = 0
    extraction_chunk: int = 16


@dataclass(frozen=True)
class KLTOptions:
    """KLT + PnP settings (pixels refer to the frames handed to VO)."""

    max_corners: int = 600
    quality_level: float = 0.005
    min_distance_px: float = 8.0
    lk_window_px: int = 15
    lk_levels: int = 3
    fb_max_error_px: float = 0.5
    init_min_angle_deg: float = 2.0
    init_max_frames: int = 90
    pnp_reproj_px: float = 2.0
    min_pnp_inliers: int = 20
    keyframe_every: int = 3
    min_tri_angle_deg: float = 1.0
    max_tri_reproj_px: float = 1.5
    tri_views: int = 10
    refine_iterations: int = 10


# --------------------------------------------------------------------------- entry point


def run_vo(
    video_path: str | os.PathLike,
    intrinsics: CameraIntrinsics | str | os.PathLike | None,
    method: str | VOMethod = "colmap",
    stride: int = 1,
    resize: Resize = None,
    max_frames: int | None = None,
    cache_dir: str | os.PathLike | None = None,
    progress: bool = True,
    min_registered_fraction: float = 0.5,
    use_cache: bool = True,
    colmap_options: ColmapOptions | None = None,
    klt_options: KLTOptions | None = None,
) -> VOResult:
    """Camera poses ``T_w_c`` from a video (see the module docstring for frames and methods).

    ``intrinsics``: of the video's native size (a :class:`CameraIntrinsics`
    or a file ``read_intrinsics`` reads); rescaled when ``resize`` is given.
    ``stride``: use every ``stride``-th frame; ``max_frames``: at most that many.
    Raises :class:`VOError` for an unreadable video, missing or mismatched
    intrinsics, VO that finds no model or loses track, and when less than
    ``min_registered_fraction`` of the frames are registered (the message
    gives the fraction). Results (also failing ones) are cached, so a rerun
    with the same video bytes and settings returns at once.
    """
    try:
        method = VOMethod(method)
    except ValueError:
        raise VOError(f"unknown VO method {method!r} (choose from {', '.join(m.value for m in VOMethod)})") from None
    info = probe_video(video_path)
    intr = _load_intrinsics(intrinsics, info.width, info.height)
    size = output_size(info.width, info.height, resize)
    intr_vo = scale_intrinsics(intr, *size)
    copts = colmap_options or ColmapOptions()
    kopts = klt_options or KLTOptions()
    settings = {
        "method": method.value,
        "stride": int(stride),
        "resize": list(size),
        "max_frames": max_frames,
        "intrinsics": _intrinsics_dict(intr_vo),
        "options": dataclasses.asdict(copts if method is VOMethod.COLMAP else kopts),
        "backend": _backend_version(method),
    }
    cache_path = None
    if use_cache:
        root = Path(cache_dir).expanduser() if cache_dir is not None else DEFAULT_CACHE_DIR.expanduser()
        cache_path = root / f"{_cache_key(video_path, settings)}.json"
        if cache_path.is_file():
            with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
                result = VOResult.from_dict(json.loads(cache_path.read_text()))
                result.from_cache = True
                _check_registered(result, video_path, min_registered_fraction)
                return result
    frames = iter_frames(video_path, stride=stride, resize=None if size == (info.width, info.height) else size,
                         max_frames=max_frames)
    total = _expected_frames(info.num_frames, stride, max_frames)
    if method is VOMethod.COLMAP:
        result = _run_colmap(frames, total, intr_vo, copts, progress, str(video_path))
    else:
        result = _run_klt(frames, total, intr_vo, kopts, progress, str(video_path))
    result.settings = settings
    if cache_path is not None:
        with contextlib.suppress(OSError):
            with atomic_output_file(cache_path) as tmp:
                tmp.write_text(json.dumps(result.to_dict()))
    _check_registered(result, video_path, min_registered_fraction)
    return result


def _check_registered(result: VOResult, video_path, min_fraction: float) -> None:
    if len(result.trajectory) < 2 or result.registered_fraction < min_fraction:
        extra = f"; {result.info['diagnosis']}" if result.info.get("diagnosis") else ""
        raise VOError(
            f"{video_path}: VO ({result.method}) registered {len(result.trajectory)} of {result.num_frames} frames "
            f"({100 * result.registered_fraction:.0f}%), below the required {100 * min_fraction:.0f}%{extra}"
        )


def _load_intrinsics(intrinsics, width: int, height: int) -> CameraIntrinsics:
    if intrinsics is None:
        raise VOError("camera intrinsics are required for VO (none given)")
    if not isinstance(intrinsics, CameraIntrinsics):
        path = Path(intrinsics)
        if not path.is_file():
            raise VOError(f"{path}: intrinsics file not found")
        try:
            intrinsics = read_intrinsics(path)
        except (FormatError, ValueError) as exc:
            raise VOError(f"cannot read intrinsics: {exc}") from exc
    if intrinsics.width is None or intrinsics.height is None:
        return dataclasses.replace(intrinsics, width=width, height=height)
    if (intrinsics.width, intrinsics.height) != (width, height):
        raise VOError(
            f"intrinsics are for {intrinsics.width}x{intrinsics.height} images but the video is {width}x{height}"
        )
    return intrinsics


def _intrinsics_dict(intr: CameraIntrinsics) -> dict:
    return {"fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy, "dist": [float(d) for d in intr.dist],
            "width": intr.width, "height": intr.height}


def _backend_version(method: VOMethod) -> str:
    if method is VOMethod.COLMAP:
        import pycolmap

        return f"pycolmap {pycolmap.__version__}"
    return f"opencv {cv2.__version__}"


def _cache_key(video_path, settings: dict) -> str:
    h = hashlib.sha256()
    h.update(file_sha256(video_path).encode())
    h.update(json.dumps(settings, sort_keys=True).encode())
    h.update(str(CACHE_VERSION).encode())
    return h.hexdigest()[:32]


def _expected_frames(n_container: int, stride: int, max_frames: int | None) -> int | None:
    if n_container <= 0:
        return max_frames
    n = (n_container + stride - 1) // stride
    return min(n, max_frames) if max_frames is not None else n


def _trajectory(t: list[float], T_w_c: list[np.ndarray], name: str) -> Trajectory:
    if not t:
        return Trajectory(np.zeros(0), np.zeros((0, 4, 4)), name)
    order = np.argsort(t)
    return Trajectory(np.asarray(t)[order], np.asarray(T_w_c)[order], name)


# --------------------------------------------------------------------------- COLMAP


@contextlib.contextmanager
def _quiet_colmap() -> Iterator[None]:
    """Keep glog INFO lines of COLMAP off the terminal (warnings still show)."""
    import pycolmap

    old = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 2
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = old


def _run_colmap(frames, total, intr: CameraIntrinsics, opts: ColmapOptions, progress: bool, label: str) -> VOResult:
    import pycolmap

    timings: dict[str, float] = {}
    work = Path(tempfile.mkdtemp(prefix="springgraph-colmap-"))
    try:
        image_dir = work / "images"
        image_dir.mkdir()
        t0 = time.perf_counter()
        names, stamps = [], {}
        for fr in tqdm(frames, total=total, desc="vo: decode", unit="frame", disable=not progress):
            name = f"frame_{fr.index:07d}.png"
            cv2.imwrite(str(image_dir / name), fr.image)
            names.append(name)
            stamps[name] = fr.t
        timings["decode"] = time.perf_counter() - t0
        n = len(names)
        database = work / "database.db"
        device = pycolmap.Device.cpu
        with _quiet_colmap():
            # 1. SIFT extraction, one fixed camera from the given intrinsics, in chunks for progress
            t0 = time.perf_counter()
            model, params = _colmap_camera(intr)
            ext = pycolmap.FeatureExtractionOptions()
            ext.sift.max_num_features = opts.max_num_features
            ext.sift.first_octave = opts.first_octave
            ext.num_threads = opts.num_threads
            bar = tqdm(total=n, desc="vo: SIFT extraction", unit="frame", disable=not progress)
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
            bar = tqdm(total=1, desc="vo: sequential matching", unit="stage", disable=not progress)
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
            bar = tqdm(total=n, desc="vo: incremental mapping", unit="frame", disable=not progress)
            sparse = work / "sparse"
            sparse.mkdir()
            recs = pycolmap.incremental_mapping(
                database, image_dir, sparse, mapping,
                initial_image_pair_callback=lambda: bar.update(2),
                next_image_callback=lambda: bar.update(1),
            )
            bar.close()
            timings["mapping"] = time.perf_counter() - t0
        models = []
        for rec in recs.values():
            t_list, T_list = [], []
            for image in rec.images.values():
                if not image.has_pose or image.name not in stamps:
                    continue
                T_c_w = np.eye(4)
                T_c_w[:3, :] = image.cam_from_world().matrix()
                t_list.append(stamps[image.name])
                T_list.append(inv_T(T_c_w))
            models.append(_trajectory(t_list, T_list, f"{label} (colmap)"))
        models.sort(key=len, reverse=True)
        main = models[0] if models else _trajectory([], [], f"{label} (colmap)")
        info = {"num_models": len(models), "model_sizes": [len(m) for m in models]}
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


def _colmap_camera(intr: CameraIntrinsics) -> tuple[str, str]:
    """COLMAP camera model name and parameter string for the intrinsics."""
    base = [intr.fx, intr.fy, intr.cx, intr.cy]
    if np.any(intr.dist != 0):
        return "OPENCV", ",".join(repr(float(v)) for v in [*base, *intr.dist])
    return "PINHOLE", ",".join(repr(float(v)) for v in base)


# --------------------------------------------------------------------------- KLT + PnP


class _KLTTracker:
    """State of the KLT + PnP VO: tracks, landmarks and poses ``T_c_w`` per frame slot."""

    def __init__(self, intr: CameraIntrinsics, opts: KLTOptions) -> None:
        self.opts = opts
        self.K = intr.K
        self.dist = np.asarray(intr.dist, float)
        self.has_dist = bool(np.any(self.dist != 0))
        self.next_id = 0
        self.ids = np.zeros(0, np.int64)  # active track ids
        self.pts = np.zeros((0, 2), np.float32)  # their pixels in the last frame
        self.obs: dict[int, list[tuple[int, np.ndarray]]] = {}  # id -> [(frame slot, normalised xy)]
        self.frame_obs: dict[int, dict[int, np.ndarray]] = {}  # slot -> {id: normalised xy}
        self.X_w: dict[int, np.ndarray] = {}  # landmarks
        self.T_c_w: dict[int, np.ndarray] = {}  # registered frames (slot -> 4x4)
        self.prev: np.ndarray | None = None
        self.init_ref: int | None = None
        self.lost_at: int | None = None

    # -- helpers
    def normalise(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, np.float64).reshape(-1, 1, 2)
        return cv2.undistortPoints(uv, self.K, self.dist if self.has_dist else None).reshape(-1, 2)

    def detect(self, gray: np.ndarray, slot: int) -> None:
        """New corners away from the active tracks; their first observation is at ``slot``."""
        o = self.opts
        room = o.max_corners - len(self.ids)
        if room < o.max_corners // 5:
            return
        mask = np.full(gray.shape, 255, np.uint8)
        for u, v in self.pts:
            cv2.circle(mask, (int(u), int(v)), int(o.min_distance_px), 0, -1)
        new = cv2.goodFeaturesToTrack(gray, room, o.quality_level, o.min_distance_px, mask=mask, blockSize=7)
        if new is None:
            return
        new = new.reshape(-1, 2).astype(np.float32)
        ids = np.arange(self.next_id, self.next_id + len(new))
        self.next_id += len(new)
        self.ids = np.concatenate([self.ids, ids])
        self.pts = np.concatenate([self.pts, new])
        at = self.frame_obs.setdefault(slot, {})
        for i, p in zip(ids.tolist(), self.normalise(new)):
            self.obs[i] = [(slot, p)]
            at[i] = p

    def predict(self, slot: int) -> np.ndarray | None:
        """Pixel guesses (M, 2) for the active tracks in frame ``slot`` from a constant-velocity pose model.

        Landmarks are projected with the predicted pose; other tracks move with
        the predicted rotation (infinite homography ``K R K^-1``). ``None``
        without two registered previous frames.
        """
        T1, T2 = self.T_c_w.get(slot - 1), self.T_c_w.get(slot - 2)
        if T1 is None or T2 is None or not len(self.ids):
            return None
        T_rel = T1 @ inv_T(T2)  # c_{k-1} <- c_{k-2}, assumed again for c_k <- c_{k-1}
        T_pred = T_rel @ T1
        H = self.K @ T_rel[:3, :3] @ np.linalg.inv(self.K)
        ph = np.concatenate([self.pts, np.ones((len(self.pts), 1), np.float32)], axis=1) @ H.T
        guess = ph[:, :2] / ph[:, 2:3]
        for j, i in enumerate(self.ids.tolist()):
            X = self.X_w.get(i)
            if X is not None:
                Xc = T_pred[:3, :3] @ X + T_pred[:3, 3]
                if Xc[2] > 1e-6:
                    guess[j] = (self.K @ (Xc / Xc[2]))[:2]
        return guess.astype(np.float32)

    def track(self, gray: np.ndarray, slot: int) -> None:
        o = self.opts
        if len(self.pts):
            lk = dict(winSize=(o.lk_window_px, o.lk_window_px), maxLevel=o.lk_levels,
                      criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
            guess = self.predict(slot)
            if guess is not None:
                p1, st1, _ = cv2.calcOpticalFlowPyrLK(self.prev, gray, self.pts, guess.copy(),
                                                      flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
            else:
                p1, st1, _ = cv2.calcOpticalFlowPyrLK(self.prev, gray, self.pts, None, **lk)
            # backward check, started at the original corners (measured more accurate here than
            # starting at p1 minus the predicted motion)
            p0, st0, _ = cv2.calcOpticalFlowPyrLK(gray, self.prev, p1, self.pts.copy(),
                                                  flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
            fb = np.linalg.norm(p0 - self.pts, axis=1)
            h, w = gray.shape
            ok = (st1.ravel() == 1) & (st0.ravel() == 1) & (fb < o.fb_max_error_px)
            ok &= (p1[:, 0] >= 0) & (p1[:, 0] < w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] < h - 1)
            self.ids, self.pts = self.ids[ok], p1[ok]
        self.prev = gray
        self.record(slot)

    def record(self, slot: int) -> None:
        xy = self.normalise(self.pts) if len(self.pts) else np.zeros((0, 2))
        at = self.frame_obs.setdefault(slot, {})
        for i, p in zip(self.ids.tolist(), xy):
            self.obs.setdefault(i, []).append((slot, p))
            at[i] = p

    def drop(self, bad_ids) -> None:
        bad = set(int(i) for i in bad_ids)
        if not bad:
            return
        keep = np.array([i not in bad for i in self.ids.tolist()], bool)
        self.ids, self.pts = self.ids[keep], self.pts[keep]
        for i in bad:
            self.X_w.pop(i, None)

    # -- initialisation from two views
    def try_init(self, slot: int) -> bool:
        o = self.opts
        ref = self.init_ref
        pairs = []
        for i in self.ids.tolist():
            ob = self.obs[i]
            if ob[0][0] == ref:
                pairs.append((i, ob[0][1], ob[-1][1]))
        if len(pairs) < 40:
            return False
        ids = np.array([p[0] for p in pairs])
        x0 = np.array([p[1] for p in pairs])
        x1 = np.array([p[2] for p in pairs])
        parallax = np.median(np.degrees(np.arccos(np.clip(_unit_rays(x0)[:, None, :] @ _unit_rays(x1)[:, :, None], -1, 1))))
        if parallax < 0.5 * o.init_min_angle_deg:
            return False
        f = 0.5 * (self.K[0, 0] + self.K[1, 1])
        E, inl = cv2.findEssentialMat(x0, x1, np.eye(3), cv2.RANSAC, 0.9999, 1.0 / f)
        if E is None or E.shape != (3, 3):
            return False
        _, R, t, inl2 = cv2.recoverPose(E, x0, x1, np.eye(3), mask=inl.copy())
        good = inl2.ravel() > 0
        T1 = np.eye(4)
        T1[:3, :3], T1[:3, 3] = R, t.ravel()
        X, ok = self._triangulate_two(np.eye(4), T1, x0[good], x1[good])
        ok_ids = ids[good][ok]
        if len(ok_ids) < 30:
            return False
        ang = _ray_angle_deg(X[ok], np.zeros(3), -R.T @ t.ravel())
        if np.median(ang) < o.init_min_angle_deg:
            return False
        self.T_c_w[ref] = np.eye(4)
        self.T_c_w[slot] = T1
        for i, Xi in zip(ok_ids.tolist(), X[ok]):
            self.X_w[i] = Xi
        # frames between the two views
        for s in range(ref + 1, slot):
            self.solve_pnp(s, refine_only=False, prior=None)
        return True

    def _triangulate_two(self, T_a, T_b, xa, xb):
        X = cv2.triangulatePoints(T_a[:3], T_b[:3], xa.T.astype(np.float64), xb.T.astype(np.float64))
        X = (X[:3] / X[3]).T
        za = X @ T_a[:3, :3].T + T_a[:3, 3]
        zb = X @ T_b[:3, :3].T + T_b[:3, 3]
        f = 0.5 * (self.K[0, 0] + self.K[1, 1])
        ea = np.linalg.norm(za[:, :2] / za[:, 2:3] - xa, axis=1) * f
        eb = np.linalg.norm(zb[:, :2] / zb[:, 2:3] - xb, axis=1) * f
        ok = (za[:, 2] > 0) & (zb[:, 2] > 0) & (ea < self.opts.max_tri_reproj_px) & (eb < self.opts.max_tri_reproj_px)
        return X, ok

    # -- pose from landmarks
    def observations_at(self, slot: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Landmark ids, ``X_w`` (M, 3) and normalised observations (M, 2) seen in frame ``slot``."""
        at = self.frame_obs.get(slot, {})
        ids = [i for i in at if i in self.X_w]
        X = np.array([self.X_w[i] for i in ids]).reshape(-1, 3)
        x = np.array([at[i] for i in ids]).reshape(-1, 2)
        return np.array(ids, np.int64), X, x

    def solve_pnp(self, slot: int, refine_only: bool, prior: np.ndarray | None) -> int:
        """Pose of frame ``slot`` from its landmark observations; returns the inlier count (0 = failed)."""
        o = self.opts
        ids, X, x = self.observations_at(slot)
        if len(ids) < max(o.min_pnp_inliers, 6):
            return 0
        f = 0.5 * (self.K[0, 0] + self.K[1, 1])
        if refine_only and prior is not None:
            rvec, tvec = cv2.Rodrigues(prior[:3, :3])[0], prior[:3, 3].reshape(3, 1).copy()
            inl = np.arange(len(ids))
        else:
            guess = prior is not None
            rvec = cv2.Rodrigues(prior[:3, :3])[0] if guess else None
            tvec = prior[:3, 3].reshape(3, 1).copy() if guess else None
            ok, rvec, tvec, inl = cv2.solvePnPRansac(
                X, x, np.eye(3), None, rvec, tvec, useExtrinsicGuess=guess, iterationsCount=200,
                reprojectionError=o.pnp_reproj_px / f, confidence=0.999, flags=cv2.SOLVEPNP_ITERATIVE,
            )
            if not ok or inl is None or len(inl) < o.min_pnp_inliers:
                return 0
            inl = inl.ravel()
        for _ in range(2):  # refine on the inliers, re-select, refine again
            rvec, tvec = cv2.solvePnPRefineLM(X[inl], x[inl], np.eye(3), None, rvec, tvec)
            R = cv2.Rodrigues(rvec)[0]
            Xc = X @ R.T + tvec.ravel()
            err = np.linalg.norm(Xc[:, :2] / Xc[:, 2:3] - x, axis=1) * f
            good = (Xc[:, 2] > 0) & (err < o.pnp_reproj_px)
            if good.sum() < o.min_pnp_inliers or np.array_equal(np.nonzero(good)[0], inl):
                break
            inl = np.nonzero(good)[0]
        if good.sum() < o.min_pnp_inliers:
            return 0
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, tvec.ravel()
        self.T_c_w[slot] = T
        if not refine_only:
            self.drop(ids[~good])
        return int(good.sum())

    # -- multi-view triangulation
    def triangulate(self, ids: list[int], min_angle_deg: float) -> None:
        """Linear multi-view (DLT) triangulation of tracks over up to ``tri_views`` registered views."""
        o = self.opts
        f = 0.5 * (self.K[0, 0] + self.K[1, 1])
        rows_ids, A_list, views = [], [], []
        for i in ids:
            ob = [(s, p) for s, p in self.obs.get(i, []) if s in self.T_c_w]
            if len(ob) < 2:
                continue
            pick = np.unique(np.linspace(0, len(ob) - 1, min(o.tri_views, len(ob))).round().astype(int))
            pick = np.resize(pick, o.tri_views)  # pad by repetition to a fixed size for batching
            P = np.array([self.T_c_w[ob[k][0]][:3] for k in pick])
            xy = np.array([ob[k][1] for k in pick])
            A = np.concatenate([xy[:, 0:1] * P[:, 2] - P[:, 0], xy[:, 1:2] * P[:, 2] - P[:, 1]], axis=0)
            rows_ids.append(i)
            A_list.append(A)
            views.append((P, xy))
        if not rows_ids:
            return
        A = np.array(A_list)
        _, _, Vt = np.linalg.svd(A)
        Xh = Vt[:, -1, :]
        P = np.array([v[0] for v in views])  # (M, V, 3, 4)
        xy = np.array([v[1] for v in views])  # (M, V, 2)
        with np.errstate(divide="ignore", invalid="ignore"):
            X = Xh[:, :3] / Xh[:, 3:4]
            Xc = np.einsum("mvij,mj->mvi", P[..., :3], X) + P[..., 3]
            err = (np.linalg.norm(Xc[..., :2] / Xc[..., 2:3] - xy, axis=2) * f).max(axis=1)
        centres = -np.einsum("mvji,mvj->mvi", P[..., :3], P[..., 3])  # camera centres in w
        far = np.linalg.norm(centres - centres[:, :1], axis=2).argmax(axis=1)
        c_far = centres[np.arange(len(far)), far]
        ang = _ray_angle_deg(X, centres[:, 0], c_far)
        finite = np.all(np.isfinite(X), axis=1) & np.isfinite(err)
        in_front = finite & np.all(Xc[..., 2] > 0, axis=1)
        accept = in_front & (err < o.max_tri_reproj_px) & (ang >= min_angle_deg)
        reject = ~in_front | (err >= 2 * o.max_tri_reproj_px)
        for i, Xi, a, r in zip(rows_ids, X, accept, reject):
            if a:
                self.X_w[i] = Xi
            elif r:
                self.X_w.pop(i, None)


def _unit_rays(xy: np.ndarray) -> np.ndarray:
    r = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    return r / np.linalg.norm(r, axis=1, keepdims=True)


def _ray_angle_deg(X: np.ndarray, c0: np.ndarray, c1: np.ndarray) -> np.ndarray:
    a = X - c0
    b = X - c1
    cos = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) + 1e-300)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _run_klt(frames, total, intr: CameraIntrinsics, opts: KLTOptions, progress: bool, label: str) -> VOResult:
    timings = {"decode": 0.0, "tracking": 0.0, "refinement": 0.0}
    trk = _KLTTracker(intr, opts)
    stamps: list[float] = []
    failure = None
    it = iter(tqdm(frames, total=total, desc="vo: KLT tracking", unit="frame", disable=not progress))
    slot = -1
    last_kf = 0
    while True:
        t0 = time.perf_counter()
        fr = next(it, None)
        timings["decode"] += time.perf_counter() - t0
        if fr is None:
            break
        t0 = time.perf_counter()
        slot += 1
        stamps.append(fr.t)
        gray = cv2.cvtColor(fr.image, cv2.COLOR_BGR2GRAY) if fr.image.ndim == 3 else fr.image
        if trk.lost_at is not None:
            timings["tracking"] += time.perf_counter() - t0
            continue  # keep counting frames after a loss
        if trk.prev is None:
            trk.prev = gray
            trk.detect(gray, slot)
            trk.init_ref = slot
        elif trk.init_ref is not None and trk.init_ref not in trk.T_c_w:
            trk.track(gray, slot)
            if not trk.try_init(slot):
                alive = sum(1 for i in trk.ids.tolist() if trk.obs[i][0][0] == trk.init_ref)
                if alive < 40 or slot - trk.init_ref > opts.init_max_frames:
                    if slot - trk.init_ref > opts.init_max_frames and alive >= 40:
                        failure = f"no initial pair with {opts.init_min_angle_deg} deg parallax within {opts.init_max_frames} frames"
                    trk.ids = np.zeros(0, np.int64)
                    trk.pts = np.zeros((0, 2), np.float32)
                    trk.detect(gray, slot)
                    trk.init_ref = slot
            else:
                last_kf = slot
                trk.triangulate(trk.ids.tolist(), opts.min_tri_angle_deg)
                trk.detect(gray, slot)
        else:
            trk.track(gray, slot)
            prior = trk.T_c_w.get(slot - 1)
            n_inl = trk.solve_pnp(slot, refine_only=False, prior=prior)
            if n_inl == 0:
                trk.lost_at = slot
                failure = f"tracking lost at frame {slot} (t = {fr.t:.3f} s)"
            elif slot - last_kf >= opts.keyframe_every or n_inl < 3 * opts.min_pnp_inliers:
                last_kf = slot
                trk.triangulate(trk.ids.tolist(), opts.min_tri_angle_deg)
                trk.detect(gray, slot)
        timings["tracking"] += time.perf_counter() - t0
    # final pose / structure alternation over all registered frames
    t0 = time.perf_counter()
    for _ in range(opts.refine_iterations if len(trk.T_c_w) > 2 else 0):
        trk.triangulate(list(trk.X_w.keys()), 0.0)
        for s in sorted(trk.T_c_w):
            trk.solve_pnp(s, refine_only=True, prior=trk.T_c_w[s])
    timings["refinement"] = time.perf_counter() - t0
    n = len(stamps)
    slots = sorted(trk.T_c_w)
    traj = _trajectory([stamps[s] for s in slots], [inv_T(trk.T_c_w[s]) for s in slots], f"{label} (klt)")
    info = {"num_landmarks": len(trk.X_w)}
    if not trk.T_c_w and failure is None:
        failure = f"KLT found no initial pair with {opts.init_min_angle_deg} deg median parallax"
    if failure:
        info["diagnosis"] = failure
    if trk.lost_at is not None:
        info["lost_at_frame"] = trk.lost_at
    return VOResult(
        trajectory=traj,
        registered_fraction=len(traj) / max(n, 1),
        num_frames=n,
        segments=[],
        timings=timings,
        method=VOMethod.KLT.value,
        settings={},
        info=info,
    )
