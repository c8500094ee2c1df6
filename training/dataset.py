"""Spring-model samples ``(D, xi_D, y)`` from motion-capture recordings (base + camera).

Recording folders are read by :func:`springgraph.recording.load_recording`
(``base.tum`` + ``camera.tum`` or EuRoC CSV, both ``T_w_x`` in one
gravity-aligned world frame, z up; simulated recordings also hold
``truth.json`` and ``truth.npz`` with the exact ``f_c``, ``alpha_c`` and
noise-free poses at the stamps).

Per recording: fit an SO(3) x R^3 cubic spline to each stream
(:func:`springgraph.spline_fit.fit_pose_spline`), evaluate both at the camera
stamps inside both valid ranges (minus ``trim_s`` at the ends, where a
least-squares spline is poorly constrained), every ``round(rate / sample_rate_hz)``-th
stamp, and build

    D    = T_w_b(t)^-1 T_w_c(t)                                  (camera in base frame)
    xi_D = vee(D^-1 dD/dt) = [omega_D; v_D]                       (deformation rate, camera frame)
    y_c  = [R_w_c^T (a_w_c - g_w); alpha_c]                       (seed normalisation, camera frame)
    y_w  = [a_w_c - g_w; R_w_c alpha_c]                           (direct variant, world frame)

with ``g_w = springgraph.constants.G_W`` m/s^2, ``a_w_c`` the position spline's second
derivative and ``alpha_c`` the rotation spline's body angular acceleration.
``xi_D`` [rad/s; m/s] is :func:`springgraph.deformation.deformation_twist_np`
of the two splines' poses, body angular velocities and world velocities (the
input of a damping-aware ``"D+rate"`` DFN; the rig's spring is viscous).

Truth (simulated recordings): ``y_true_c = [f_c; alpha_c]`` and ``D_true`` from
``truth.npz`` at the sample stamps. ``truth.npz`` holds the camera's velocities
but not the base's, so ``xi_D_true`` comes from replaying the base motion that
``truth.json["motion"]`` records (:func:`springgraph.motion.make_base_motion`,
analytic pose and velocity), used only if the replay reproduces the stored
noise-free ``T_w_b`` (to 1e-9 m / rad); otherwise ``xi_D_true`` is None.
As ``D_true``, it pairs base and camera at the same stamp.

Knot spacing (``configs/train.yaml``, default 0.03 s): the spline must pass the
rig's fastest lightly damped modes (the default coil rig's lateral tilt,
~9 Hz); a wider spacing attenuates them (a D-correlated label bias), a
narrower one adds label noise.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from springgraph.constants import gravity_w
from springgraph.deformation import deformation_twist_np
from springgraph.errors import SpringgraphError
from springgraph.kinematics import specific_force_c
from springgraph.lie import inv_T
from springgraph.motion import make_base_motion
from springgraph.progress import Progress, progress_bar
from springgraph.recording import Recording, load_recording
from springgraph.spline_fit import fit_pose_spline
from springgraph.training.config import DatasetConfig
from springgraph.training.samples import SampleSet


class DatasetError(SpringgraphError):
    """A recording cannot be turned into training samples."""


def spline_targets(base_spline, camera_spline, t: np.ndarray) -> dict[str, np.ndarray]:
    """``D``, ``xi_D``, ``y_c``, ``y_w``, ``R_w_c`` at times ``t`` from base and camera pose splines (module docstring)."""
    sb = base_spline.evaluate(t)
    sc = camera_spline.evaluate(t)
    R_w_c = sc.T_w_x[:, :3, :3]
    D = inv_T(sb.T_w_x) @ sc.T_w_x
    xi_D = deformation_twist_np(sb.T_w_x, sb.omega_x, sb.v_w, sc.T_w_x, sc.omega_x, sc.v_w)
    g_w = gravity_w()
    f_c = specific_force_c(R_w_c, sc.a_w, g_w)
    a_minus_g = sc.a_w - g_w
    alpha_w = np.einsum("nij,nj->ni", R_w_c, sc.alpha_x)
    return {
        "D": D,
        "xi_D": xi_D,
        "y_c": np.concatenate([f_c, sc.alpha_x], 1),
        "y_w": np.concatenate([a_minus_g, alpha_w], 1),
        "R_w_c": R_w_c,
    }


_MOTION_KEYS = ("pattern", "seconds", "seed", "orientation", "intensity", "handheld", "preroll_s", "p0")


def truth_deformation_rate(rec: Recording, j: np.ndarray) -> np.ndarray | None:
    """Noise-free ``xi_D`` (len(j), 6) at truth rows ``j``, or None (module docstring).

    The base velocities come from replaying ``truth.json["motion"]``; the
    replay must reproduce ``truth.npz["T_w_b"]`` at those rows.
    """
    ta, motion = rec.truth_arrays or {}, (rec.truth or {}).get("motion")
    if not {"t", "T_w_b", "T_w_c", "omega_c", "v_w_c"} <= set(ta) or not isinstance(motion, dict):
        return None
    if not all(k in motion for k in _MOTION_KEYS):
        return None
    try:
        base = make_base_motion(
            motion["pattern"], float(motion["seconds"]), int(motion["seed"]), motion["orientation"],
            float(motion["intensity"]), float(motion["handheld"]), preroll=float(motion["preroll_s"]),
            p0=tuple(float(x) for x in motion["p0"]),
        ).evaluate(ta["t"][j])
    except (SpringgraphError, TypeError, ValueError, KeyError):
        return None
    T_w_b = ta["T_w_b"][j]
    if base.T_w_b.shape != T_w_b.shape or not np.allclose(base.T_w_b, T_w_b, rtol=0.0, atol=1e-9):
        return None
    return deformation_twist_np(T_w_b, base.omega_b, base.v_w, ta["T_w_c"][j], ta["omega_c"][j], ta["v_w_c"][j])


def recording_samples(rec: Recording, cfg: DatasetConfig | None = None) -> SampleSet:
    """Samples of one recording (spline fits, differentiation, trimming; module docstring)."""
    cfg = cfg or DatasetConfig()
    h = cfg.knot_spacing_s
    kw = {"huber": cfg.huber, "max_nfev": cfg.fit_max_nfev}
    try:
        sp_b = fit_pose_spline(rec.base, h, **kw)
        sp_c = fit_pose_spline(rec.camera, h, **kw)
    except SpringgraphError as exc:
        raise DatasetError(f"{rec.path}: spline fit failed: {exc}") from None
    lo = max(sp_b.valid_range()[0], sp_c.valid_range()[0]) + cfg.trim_s
    hi = min(sp_b.valid_range()[1], sp_c.valid_range()[1]) - cfg.trim_s
    t_cam = rec.camera.t
    rate = 1.0 / float(np.median(np.diff(t_cam)))
    stride = max(1, int(round(rate / cfg.sample_rate_hz)))
    idx = np.nonzero((t_cam >= lo) & (t_cam <= hi))[0][::stride]
    if len(idx) < 10:
        raise DatasetError(f"{rec.path}: fewer than 10 samples after trimming ({hi - lo:.2f} s of overlap)")
    t = t_cam[idx]
    arr = spline_targets(sp_b, sp_c, t)
    y_true = D_true = xi_true = None
    ta = rec.truth_arrays
    if ta is not None and {"t", "f_c", "alpha_c"} <= set(ta):
        j1 = np.clip(np.searchsorted(ta["t"], t), 0, len(ta["t"]) - 1)
        j0 = np.clip(j1 - 1, 0, len(ta["t"]) - 1)
        j = np.where(np.abs(ta["t"][j0] - t) < np.abs(ta["t"][j1] - t), j0, j1)
        if np.all(np.abs(ta["t"][j] - t) < 1e-6):
            y_true = np.concatenate([ta["f_c"][j], ta["alpha_c"][j]], 1)
            if {"T_w_b", "T_w_c"} <= set(ta):
                D_true = inv_T(ta["T_w_b"][j]) @ ta["T_w_c"][j]
                xi_true = truth_deformation_rate(rec, j)
    return SampleSet(
        t=t,
        D=arr["D"],
        y_c=arr["y_c"],
        y_w=arr["y_w"],
        R_w_c=arr["R_w_c"],
        recording=np.zeros(len(t), dtype=np.int64),
        names=(rec.name,),
        y_true_c=y_true,
        D_true=D_true,
        xi_D=arr["xi_D"],
        xi_D_true=xi_true,
        info=(rec.info,),
    )


def _unique_names(paths: list[Path]) -> list[str]:
    names = [p.name or str(p) for p in paths]
    if len(set(names)) == len(names):
        return names
    return [str(p) for p in paths]


def build_dataset(
    rec_dirs: list[str | os.PathLike], cfg: DatasetConfig | None = None, progress: Progress | bool = False
) -> tuple[SampleSet, list[Recording]]:
    """Samples of all recordings (recording ids in input order) and the loaded recordings."""
    paths = [Path(p) for p in rec_dirs]
    if not paths:
        raise DatasetError("no recordings given")
    names = _unique_names(paths)
    it = progress_bar(list(zip(paths, names)), desc="training: splines", unit="rec", progress=progress)
    recs, sets = [], []
    for p, n in it:
        rec = load_recording(p, n)
        recs.append(rec)
        sets.append(recording_samples(rec, cfg))
    return SampleSet.concatenate(sets), recs


def rig_fingerprint_of(recs: list[Recording]) -> str | None:
    """The one rig fingerprint the recordings share (from truth.json), None if none carries one.

    Raises :class:`DatasetError` if recordings come from different rigs.
    """
    fps = {r.rig_fingerprint for r in recs if r.rig_fingerprint is not None}
    if len(fps) > 1:
        raise DatasetError(f"recordings come from different rigs: {sorted(fps)}")
    return next(iter(fps), None)
