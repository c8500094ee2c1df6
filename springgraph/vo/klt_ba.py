"""KLT + bundle adjustment back end of the VO front end (``klt_ba``).

The KLT tracker of :mod:`springgraph.vo.klt` (corners, pyramidal LK,
essential-matrix initialisation, PnP) with keyframes (every
``keyframe_every`` frames, or sooner when the PnP inliers run low): at each
keyframe the new tracks are triangulated and a sliding-window bundle
adjustment (:mod:`springgraph.vo.window_ba`, pycolmap / Ceres, Huber loss)
refines the last ``window_keyframes`` keyframes (the oldest two held) and
their landmarks; the first adjustment, after the two-view initialisation,
covers the pair and the frames between at the keyframe spacing and holds no
pose. Landmarks that still reproject badly are dropped (a bad track costs a
track, not a pose). Other frames are registered by PnP + Levenberg-Marquardt
against the adjusted landmarks. At the end one bundle adjustment of all
keyframes (COLMAP's two-camera gauge, no pose held) and a motion-only
refinement of the other frames give the trajectory. With ``readout_s`` > 0
(the camera's rolling-shutter readout, first to last row; or
``estimate_readout``: the readout that leaves the smallest reprojection
error) that last step alternates with a first-order rolling-shutter
correction of the observations (:mod:`springgraph.vo.rolling_shutter`). A lost track (PnP failing)
starts a new model from the next frame with its own two-view initialisation (``reinit_after_loss``); the
longest model is the trajectory, the others are ``segments`` (their own frame and scale), and the solve
warns (:func:`springgraph.pipeline.vo_split_warning`). Deterministic for the same frames: RANSAC seeded,
one Ceres thread.

Frames: ``w`` is the first registered camera, scale arbitrary; ``c`` the
OpenCV optical camera frame; the tracker keeps ``T_c_w`` per frame slot and
returns ``T_w_c``. Times are the container's, in seconds.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

import cv2
import numpy as np

from springgraph.formats import CameraIntrinsics
from springgraph.progress import Progress, progress_bar
from springgraph.vo import colmap, klt
from springgraph.vo.klt import KLTOptions, KLTTracker, gray_frames, init_step
from springgraph.vo.klt_result import frame_track_stats, klt_result, klt_trajectory
from springgraph.vo.result import VOMethod, VOResult
from springgraph.vo.rolling_shutter import frame_twists, unroll_observations
from springgraph.vo.video import VideoFrame
from springgraph.vo.window_ba import BAOptions, BAProblem, bundle_adjust, problem_errors_px


@dataclass(frozen=True)
class KLTBAOptions:
    """``klt_ba`` settings: the tracker's (``klt``; its ``keyframe_every`` spaces the keyframes, its
    ``refine_iterations`` is unused; by default 1000 corners and an 11 px Lucas-Kanade window, where the
    plain ``klt`` front end keeps 600 and 15 px: measured on rendered clips, docs/BENCH.md, "``klt_ba``
    defaults"), the window, the bundle adjustments, the landmark rejection [px],
    the final adjustment over every frame instead of the keyframes, the rolling-shutter readout [s]
    (0: global shutter) with its correction rounds, its estimation from the data (``estimate_readout``:
    :func:`estimate_readout` over ``[0, max_readout_s]``; ``readout_s`` is then unused; the value found is
    ``info["readout_s"]``), the OpenCV RNG seed, and whether a lost track starts a new model
    (``reinit_after_loss``: a new two-view initialisation from the next frame, as COLMAP starts another
    model; the longest model is the trajectory, the others are ``segments``)."""

    klt: KLTOptions = field(default_factory=lambda: KLTOptions(max_corners=1000, lk_window_px=11))
    window_keyframes: int = 7
    window_ba: BAOptions = field(default_factory=lambda: BAOptions(max_iterations=5))
    final_ba: BAOptions = field(default_factory=lambda: BAOptions(max_iterations=20))
    max_ba_reproj_px: float = 2.0
    final_all_frames: bool = False
    readout_s: float = 0.0
    rs_iterations: int = 3
    estimate_readout: bool = False
    max_readout_s: float = 0.05
    readout_search_steps: int = 8
    readout_search_ba: BAOptions = field(default_factory=lambda: BAOptions(max_iterations=5))
    readout_search_rs_iterations: int = 1
    seed: int = 0
    reinit_after_loss: bool = True


def backend_version() -> str:
    """OpenCV and pycolmap versions (part of the VO cache key)."""
    return f"{klt.backend_version()}; {colmap.backend_version()}"


def gather_problem(trk: KLTTracker, slots: list[int], fixed: set[int]) -> BAProblem | None:
    """The bundle adjustment of frames ``slots`` over the landmarks seen at least twice in them (``None``
    when fewer than three frames or no such landmark). The dicts are the tracker's own (refined in place)."""
    if len(slots) < 3:
        return None
    rows_s, rows_i, rows_x = [], [], []
    for s in slots:
        for i, x in trk.frame_obs.get(s, {}).items():
            if i in trk.X_w:
                rows_s.append(s)
                rows_i.append(i)
                rows_x.append(x)
    if not rows_i:
        return None
    obs_slot, obs_id = np.array(rows_s, np.int64), np.array(rows_i, np.int64)
    ids, counts = np.unique(obs_id, return_counts=True)
    keep = np.isin(obs_id, ids[counts >= 2])  # a frame left without landmarks drops out
    if not keep.any():
        return None
    return BAProblem(trk.T_c_w, trk.X_w, obs_slot[keep], obs_id[keep], np.array(rows_x)[keep], set(fixed))


def adjust(trk: KLTTracker, slots: list[int], fixed: set[int], ba: BAOptions, max_reproj_px: float) -> int:
    """Bundle-adjust frames ``slots`` (``fixed`` held) and drop the landmarks with an observation above
    ``max_reproj_px`` afterwards; returns the number dropped."""
    prob = gather_problem(trk, slots, fixed)
    if prob is None or (fixed and len(set(prob.obs_slot.tolist()) & fixed) < 2):
        return 0  # two held poses (or none: a gauge of pycolmap's) fix the similarity
    bundle_adjust(trk.K, prob, ba)
    bad = np.unique(prob.obs_id[problem_errors_px(trk.K, prob) > max_reproj_px])
    trk.drop(bad)
    return len(bad)


def final_refinement(trk: KLTTracker, keyframes: list[int], opts: KLTBAOptions, others: bool = True) -> int:
    """Bundle adjustment of the keyframes (or every frame: ``final_all_frames``) in COLMAP's two-camera gauge,
    then (``others``) motion-only refinement of the other frames; returns the landmarks dropped."""
    slots = sorted(trk.T_c_w)
    final = slots if opts.final_all_frames else keyframes
    dropped = adjust(trk, final, set(), opts.final_ba, opts.max_ba_reproj_px)
    if others and not opts.final_all_frames:
        for s in sorted(set(slots) - set(keyframes)):
            trk.solve_pnp(s, refine_only=True, prior=trk.T_c_w[s])
    return dropped


def finish(trk: KLTTracker, keyframes: list[int], opts: KLTBAOptions, readout_s: float, frame_dt_s: float,
           height_px: int, others: bool = True) -> int:
    """The final stage: :func:`final_refinement`, alternated ``rs_iterations`` times with the rolling-shutter
    correction of the observations when ``readout_s`` > 0; returns the landmarks dropped."""
    dropped = final_refinement(trk, keyframes, opts, others)
    if readout_s > 0:
        raw = trk.frame_obs
        for _ in range(opts.rs_iterations):
            twists = frame_twists(trk.T_c_w, frame_dt_s)
            trk.frame_obs = unroll_observations(raw, trk.X_w, trk.T_c_w, twists, trk.K, height_px, readout_s)
            dropped += final_refinement(trk, keyframes, opts, others)
    return dropped


def estimate_readout(trk: KLTTracker, keyframes: list[int], opts: KLTBAOptions, frame_dt_s: float,
                     height_px: int) -> float:
    """The readout time [s] in ``[0, max_readout_s]`` whose :func:`finish` of the keyframes leaves the
    smallest median reprojection error over them (golden-section search, ``readout_search_steps``
    evaluations on copies of the tracker's state, then 0 if that is better still: a wrong readout
    shows as a larger residual). Each evaluation is a quick :func:`finish` (``readout_search_ba``,
    ``readout_search_rs_iterations``, no motion-only step) scored on the keyframes only."""
    def cost(r: float) -> float:
        T_c_w, X_w, frame_obs = dict(trk.T_c_w), dict(trk.X_w), trk.frame_obs
        quick = dataclasses.replace(opts, final_ba=opts.readout_search_ba,
                                    rs_iterations=opts.readout_search_rs_iterations)
        try:  # finish writes new arrays into the dicts, never into the arrays: shallow copies suffice
            finish(trk, keyframes, quick, r, frame_dt_s, height_px, others=False)
            errs = frame_track_stats(trk.K, trk.frame_obs, trk.X_w, trk.T_c_w, keyframes)
            return float(np.median(errs["reproj_px_per_frame"]))
        finally:
            trk.T_c_w, trk.X_w, trk.frame_obs = T_c_w, X_w, frame_obs
    g = (np.sqrt(5.0) - 1.0) / 2.0
    lo, hi = 0.0, opts.max_readout_s
    a, b = hi - g * (hi - lo), lo + g * (hi - lo)
    fa, fb = cost(a), cost(b)
    for _ in range(max(opts.readout_search_steps - 2, 0)):
        if fa <= fb:
            hi, b, fb = b, a, fa
            a = hi - g * (hi - lo)
            fa = cost(a)
        else:
            lo, a, fa = a, b, fb
            b = lo + g * (hi - lo)
            fb = cost(b)
    best = 0.5 * (lo + hi)
    return 0.0 if cost(0.0) <= min(fa, fb) else best


def run_klt_ba(frames: Iterable[VideoFrame], total: int | None, intr: CameraIntrinsics, opts: KLTBAOptions,
               progress: Progress | bool, label: str) -> VOResult:
    """``klt_ba`` VO over ``frames`` (``total``: expected count for the progress bar); ``settings`` left empty."""
    cv2.setRNGSeed(opts.seed)  # RANSAC of findEssentialMat / solvePnPRansac
    ko = opts.klt
    timings = {"decode": 0.0, "tracking": 0.0, "window_ba": 0.0, "refinement": 0.0}
    trk = KLTTracker(intr, ko)
    stamps: list[float] = []
    keyframes: list[int] = []
    models: list[tuple[KLTTracker, list[int]]] = []  # (tracker, keyframes) per model, in order
    losses: list[str] = []
    failure = None
    dropped = 0
    bar = progress_bar(frames, desc="vo: KLT + BA tracking", total=total, unit="frame", progress=progress)
    for slot, t_frame, gray, t0 in gray_frames(bar, timings):
        stamps.append(t_frame)
        if trk.lost_at is not None:
            if not opts.reinit_after_loss:
                timings["tracking"] += time.perf_counter() - t0
                continue  # keep counting frames after a loss
            models.append((trk, keyframes))  # a new model from this frame on (its own frame and scale)
            trk, keyframes, failure = KLTTracker(intr, ko), [], None
        new_kf = init_now = False
        if trk.prev is None or (trk.init_ref is not None and trk.init_ref not in trk.T_c_w):
            done, failure = init_step(trk, gray, slot, failure)
            if done:
                # the frames between the two views (registered by PnP) join the keyframes at the usual spacing
                between = range(trk.init_ref + ko.keyframe_every, slot - ko.keyframe_every // 2, ko.keyframe_every)
                keyframes = [trk.init_ref, *[s for s in between if s in trk.T_c_w], slot]
                trk.triangulate(trk.ids.tolist(), ko.min_tri_angle_deg)
                new_kf = init_now = True
        else:
            trk.track(gray, slot)
            n_inl = trk.solve_pnp(slot, refine_only=False, prior=trk.T_c_w.get(slot - 1))
            if n_inl == 0:
                trk.lost_at = slot
                failure = f"tracking lost at frame {slot} (t = {t_frame:.3f} s)"
                losses.append(failure)
            elif slot - keyframes[-1] >= ko.keyframe_every or n_inl < 3 * ko.min_pnp_inliers:
                keyframes.append(slot)
                trk.triangulate([i for i in trk.ids.tolist() if i not in trk.X_w], ko.min_tri_angle_deg)
                new_kf = True
        timings["tracking"] += time.perf_counter() - t0
        if new_kf:
            t0 = time.perf_counter()
            window = keyframes if init_now else keyframes[-opts.window_keyframes:]
            held = set() if init_now else set(window[:2])  # after the initialisation no pose is held
            dropped += adjust(trk, window, held, opts.window_ba, opts.max_ba_reproj_px)
            trk.detect(gray, slot)
            timings["window_ba"] += time.perf_counter() - t0
    models.append((trk, keyframes))
    t0 = time.perf_counter()
    # the longest model is the trajectory (ties: the earliest), the others are segments
    main = max(range(len(models)), key=lambda k: (len(models[k][0].T_c_w), -k))
    readout_s = opts.readout_s
    if len(stamps) > 1:
        frame_dt = float(np.median(np.diff(stamps)))
        if opts.estimate_readout and len(models[main][1]) >= 2 and len(models[main][0].T_c_w) > 2:
            readout_s = estimate_readout(models[main][0], models[main][1], opts, frame_dt, intr.height)
        for m_trk, m_keyframes in models:
            if len(m_keyframes) >= 2 and len(m_trk.T_c_w) > 2:
                dropped += finish(m_trk, m_keyframes, opts, readout_s, frame_dt, intr.height)
    timings["refinement"] = time.perf_counter() - t0
    trk, keyframes = models[main]
    extra = {"num_keyframes": len(keyframes), "landmarks_dropped_by_ba": dropped, "readout_s": readout_s}
    if len(models) > 1:
        extra.update(models=len(models), main_model=main, losses=losses)
    # the diagnosis is the main model's: the last model's own state, or the loss that closed an earlier one
    diagnosis = failure if main == len(models) - 1 else \
        f"tracking lost at frame {trk.lost_at} (t = {stamps[trk.lost_at]:.3f} s)"
    result = klt_result(trk, stamps, timings, diagnosis, VOMethod.KLT_BA.value, label, extra)
    result.segments = [klt_trajectory(m_trk, stamps, label) for k, (m_trk, _) in enumerate(models)
                       if k != main and len(m_trk.T_c_w) >= 2]
    return result
