"""KLT back end of the VO front end: OpenCV corners, pyramidal Lucas-Kanade, PnP.

Essential-matrix initialisation, PnP against triangulated landmarks, periodic
multi-view re-triangulation and a final pose/structure alternation. Fast, less
accurate than COLMAP.

Frames: ``w`` is the first registered camera, scale arbitrary; ``c`` the
OpenCV optical camera frame; the tracker keeps ``T_c_w`` per frame slot and
returns ``T_w_c``. Times are the container's, in seconds.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from springgraph.formats import CameraIntrinsics
from springgraph.lie import inv_T
from springgraph.progress import Progress, progress_bar
from springgraph.vo.result import VOMethod, VOResult
from springgraph.vo.klt_result import klt_result
from springgraph.vo.video import VideoFrame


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


def backend_version() -> str:
    """The OpenCV version (part of the VO cache key)."""
    return f"opencv {cv2.__version__}"


class KLTTracker:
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
        X_w = self.X_w
        rows = [j for j, i in enumerate(self.ids.tolist()) if i in X_w]
        if rows:
            X = np.array([X_w[i] for i in self.ids[rows].tolist()])
            Xc = X @ T_pred[:3, :3].T + T_pred[:3, 3]
            front = Xc[:, 2] > 1e-6
            uvw = (Xc[front] / Xc[front, 2:3]) @ self.K.T
            guess[np.asarray(rows)[front]] = uvw[:, :2]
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
            pick = _view_pick(len(ob), o.tri_views)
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


@functools.lru_cache(maxsize=4096)
def _view_pick(n_obs: int, views: int) -> tuple[int, ...]:
    """Indices of ``views`` observations spread evenly over ``n_obs`` (rounded, unique), padded by repetition
    to exactly ``views`` entries (a fixed size for the batched SVD). Cached: it depends on the two counts only."""
    pick = np.unique(np.linspace(0, n_obs - 1, min(views, n_obs)).round().astype(int))
    return tuple(np.resize(pick, views).tolist())


def _unit_rays(xy: np.ndarray) -> np.ndarray:
    r = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    return r / np.linalg.norm(r, axis=1, keepdims=True)


def _ray_angle_deg(X: np.ndarray, c0: np.ndarray, c1: np.ndarray) -> np.ndarray:
    a = X - c0
    b = X - c1
    cos = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) + 1e-300)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def init_step(trk: KLTTracker, gray: np.ndarray, slot: int, failure: str | None) -> tuple[bool, str | None]:
    """One frame of the two-view initialisation: ``(initialised now, failure message)``. The first frame is the
    reference; later ones track and try the pair; too few surviving tracks or ``init_max_frames``: restart here."""
    o = trk.opts
    if trk.prev is None:
        trk.prev = gray
        trk.detect(gray, slot)
        trk.init_ref = slot
        return False, failure
    trk.track(gray, slot)
    if trk.try_init(slot):
        return True, failure
    alive = sum(1 for i in trk.ids.tolist() if trk.obs[i][0][0] == trk.init_ref)
    if alive < 40 or slot - trk.init_ref > o.init_max_frames:
        if slot - trk.init_ref > o.init_max_frames and alive >= 40:
            failure = f"no initial pair with {o.init_min_angle_deg} deg parallax within {o.init_max_frames} frames"
        trk.ids = np.zeros(0, np.int64)
        trk.pts = np.zeros((0, 2), np.float32)
        trk.detect(gray, slot)
        trk.init_ref = slot
    return False, failure


def gray_frames(frames: Iterable[VideoFrame], timings: dict[str, float]) -> Iterator[tuple[int, float, np.ndarray, float]]:
    """``(slot, t, gray, t_start)`` for each frame: its slot (0, 1, ...), stamp [s] and grey image, with the
    decoding time added to ``timings["decode"]``; ``t_start`` (``perf_counter``) is where the caller's
    per-frame tracking time starts (after decoding, before the grey conversion)."""
    it = iter(frames)
    slot = -1
    while True:
        t0 = time.perf_counter()
        fr = next(it, None)
        timings["decode"] += time.perf_counter() - t0
        if fr is None:
            return
        t_start = time.perf_counter()
        slot += 1
        gray = cv2.cvtColor(fr.image, cv2.COLOR_BGR2GRAY) if fr.image.ndim == 3 else fr.image
        yield slot, fr.t, gray, t_start


def run_klt(frames: Iterable[VideoFrame], total: int | None, intr: CameraIntrinsics, opts: KLTOptions,
            progress: Progress | bool, label: str) -> VOResult:
    """KLT VO over ``frames`` (``total``: expected count for the progress bar); ``settings`` left empty."""
    timings = {"decode": 0.0, "tracking": 0.0, "refinement": 0.0}
    trk = KLTTracker(intr, opts)
    stamps: list[float] = []
    failure = None
    last_kf = 0
    bar = progress_bar(frames, desc="vo: KLT tracking", total=total, unit="frame", progress=progress)
    for slot, t_frame, gray, t0 in gray_frames(bar, timings):
        stamps.append(t_frame)
        if trk.lost_at is not None:
            timings["tracking"] += time.perf_counter() - t0
            continue  # keep counting frames after a loss
        if trk.prev is None or (trk.init_ref is not None and trk.init_ref not in trk.T_c_w):
            done, failure = init_step(trk, gray, slot, failure)
            if done:
                last_kf = slot
                trk.triangulate(trk.ids.tolist(), opts.min_tri_angle_deg)
                trk.detect(gray, slot)
        else:
            trk.track(gray, slot)
            prior = trk.T_c_w.get(slot - 1)
            n_inl = trk.solve_pnp(slot, refine_only=False, prior=prior)
            if n_inl == 0:
                trk.lost_at = slot
                failure = f"tracking lost at frame {slot} (t = {t_frame:.3f} s)"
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
    return klt_result(trk, stamps, timings, failure, VOMethod.KLT.value, label)
