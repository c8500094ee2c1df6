"""Bundle adjustment of frames and landmarks with pycolmap (Ceres), for the ``klt_ba`` front end.

One pinhole camera (the undistorted intrinsics ``K``, held constant), one
image per frame slot, one 3D point per landmark; the poses of the slots in
``fixed`` are held (the gauge: two of them fix the similarity of a monocular
problem; none: COLMAP's two-camera gauge), the other poses and all the points are refined under a Huber loss
on the reprojection error in pixels. Deterministic: one Ceres thread.

Frames: ``w`` is the VO's world, ``c`` the OpenCV optical camera frame;
poses are ``T_c_w`` (4x4, world -> camera); observations are normalised image
coordinates ``x = (X_c / Z_c)[:2]`` (distortion already removed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pycolmap

from springgraph.errors import VOError
from springgraph.vo.colmap import quiet_colmap


@dataclass(frozen=True)
class BAOptions:
    """Bundle adjustment settings (pixels of the frames handed to VO)."""

    huber_px: float = 1.0
    max_iterations: int = 10


@dataclass
class BAProblem:
    """Input and output of :func:`bundle_adjust`.

    ``T_c_w``: slot -> 4x4 pose (world -> camera); ``X_w``: landmark id -> (3,)
    point in ``w``; observation ``k`` is landmark ``obs_id[k]`` seen in slot
    ``obs_slot[k]`` at normalised coordinates ``obs_xy[k]``; ``fixed``: slots
    whose pose is held (none: COLMAP's two-camera gauge, every pose refined
    but the similarity fixed). :func:`bundle_adjust` writes the refined poses and
    points back into the two dicts.
    """

    T_c_w: dict[int, np.ndarray]
    X_w: dict[int, np.ndarray]
    obs_slot: np.ndarray
    obs_id: np.ndarray
    obs_xy: np.ndarray
    fixed: set[int]


@dataclass(frozen=True)
class BAReport:
    """RMS reprojection error [px] of the adjusted observations before and after, and the problem's size."""

    rms_before_px: float
    rms_after_px: float
    num_frames: int
    num_points: int
    num_observations: int


def reprojection_errors_px(K: np.ndarray, T_c_w: np.ndarray, X_w: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Reprojection error norms [px] of points ``X_w`` (M, 3) against normalised observations ``x`` (M, 2).

    ``T_c_w``: one pose (4, 4) or one per point (M, 4, 4). Points behind the camera give ``inf``.
    """
    T = np.broadcast_to(T_c_w, (len(X_w), 4, 4))
    Xc = np.einsum("mij,mj->mi", T[:, :3, :3], X_w) + T[:, :3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        d = Xc[:, :2] / Xc[:, 2:3] - x
    err = np.linalg.norm(d * np.array([K[0, 0], K[1, 1]]), axis=1)
    return np.where(Xc[:, 2] > 1e-9, err, np.inf)


def problem_errors_px(K: np.ndarray, prob: BAProblem) -> np.ndarray:
    """Reprojection error norms [px] of every observation of ``prob``, in its order."""
    if not len(prob.obs_id):
        return np.zeros(0)
    slots, slot_of = np.unique(prob.obs_slot, return_inverse=True)
    ids, id_of = np.unique(prob.obs_id, return_inverse=True)
    T = np.array([prob.T_c_w[s] for s in slots.tolist()])[slot_of]
    X = np.array([prob.X_w[i] for i in ids.tolist()])[id_of]
    return reprojection_errors_px(K, T, X, prob.obs_xy)


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(e)))) if len(e) else float("nan")


def bundle_adjust(K: np.ndarray, prob: BAProblem, opts: BAOptions) -> BAReport:
    """Refine ``prob``'s free poses and all its points in place (module docstring); returns the report.

    Every point needs at least two observations; ``fixed`` empty or with two slots or more (the gauge).
    A solve Ceres reports unusable changes nothing (``num_points`` 0 in the report); pycolmap's own
    errors raise :class:`VOError`.
    """
    before = _rms(problem_errors_px(K, prob))
    slots = sorted(set(prob.obs_slot.tolist()))
    image_id = {s: k + 1 for k, s in enumerate(slots)}
    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera(model="PINHOLE", width=max(int(round(2 * K[0, 2])), 1),
                          height=max(int(round(2 * K[1, 2])), 1),
                          params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], camera_id=1)
    rec.add_camera_with_trivial_rig(cam)
    # keypoint index of each observation within its image
    order = np.argsort(prob.obs_slot, kind="stable")
    kp_index = np.empty(len(order), np.int64)
    uv = prob.obs_xy * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    start = 0
    for s in slots:
        n = int(np.count_nonzero(prob.obs_slot == s))
        rows = order[start:start + n]
        kp_index[rows] = np.arange(n)
        start += n
        img = pycolmap.Image(name=str(s), keypoints=np.ascontiguousarray(uv[rows], float), camera_id=1,
                             image_id=image_id[s])
        T = prob.T_c_w[s]
        rec.add_image_with_trivial_frame(img, pycolmap.Rigid3d(T[:3, :4]))
    point_id: dict[int, int] = {}
    by_point = np.argsort(prob.obs_id, kind="stable")
    ids_sorted = prob.obs_id[by_point]
    bounds = [0, *(np.flatnonzero(np.diff(ids_sorted)) + 1).tolist(), len(by_point)]
    # per observation, in point order: its image id and keypoint index (plain ints for pycolmap)
    img_sorted = np.array([image_id[s] for s in prob.obs_slot[by_point].tolist()], np.int64).tolist()
    kp_sorted = kp_index[by_point].tolist()
    TrackElement, Track = pycolmap.TrackElement, pycolmap.Track
    for a, b in zip(bounds[:-1], bounds[1:]):
        i = int(ids_sorted[a])
        track = Track([TrackElement(img, kp) for img, kp in zip(img_sorted[a:b], kp_sorted[a:b])])
        point_id[i] = rec.add_point3D(np.asarray(prob.X_w[i], float), track)
    cfg = pycolmap.BundleAdjustmentConfig()
    for s in slots:
        cfg.add_image(image_id[s])
        if s in prob.fixed:
            cfg.set_constant_rig_from_world_pose(image_id[s])
    cfg.set_constant_cam_intrinsics(1)
    if not prob.fixed:
        cfg.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    try:
        with quiet_colmap():
            summary = pycolmap.create_default_bundle_adjuster(_ba_options(opts), cfg, rec).solve()
    except (RuntimeError, ValueError) as exc:  # pycolmap's checks (a malformed problem)
        raise VOError(f"bundle adjustment of {len(slots)} frames failed: {exc}") from None
    if not summary.is_solution_usable():
        return BAReport(before, before, len(slots), 0, len(prob.obs_id))  # nothing written back
    for s in slots:
        if s not in prob.fixed:
            T = np.eye(4)
            T[:3, :4] = rec.image(image_id[s]).cam_from_world().matrix()
            prob.T_c_w[s] = T
    for i, p in point_id.items():
        prob.X_w[i] = np.array(rec.point3D(p).xyz, float)
    return BAReport(before, _rms(problem_errors_px(K, prob)), len(slots), len(point_id), len(prob.obs_id))


def _ba_options(opts: BAOptions) -> pycolmap.BundleAdjustmentOptions:
    ba = pycolmap.BundleAdjustmentOptions()
    ba.refine_focal_length = False
    ba.refine_principal_point = False
    ba.refine_extra_params = False
    ba.refine_sensor_from_rig = False
    ba.print_summary = False
    ba.ceres.loss_function_type = pycolmap.LossFunctionType.HUBER
    ba.ceres.loss_function_scale = opts.huber_px
    ba.ceres.solver_options.num_threads = 1
    ba.ceres.solver_options.max_num_iterations = opts.max_iterations
    return ba
