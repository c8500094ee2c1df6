"""Alignment, APE, RPE, scale and gravity errors: exact recoveries and hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from springgraph.lie import make_T, so3_exp
from springgraph.metrics import (
    AlignMode,
    DeltaUnit,
    MetricsError,
    align_trajectory,
    ape,
    compute_stats,
    gravity_error_deg,
    rpe,
    rpe_pairs,
    scale_error,
    umeyama_alignment,
    yaw_alignment,
)
from springgraph.trajectory import Trajectory, associate


def random_trajectory(n: int = 60, seed: int = 0) -> Trajectory:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.1
    T = make_T(so3_exp(rng.normal(size=(n, 3))), rng.normal(size=(n, 3)) * 2)
    return Trajectory(t, T)


def Rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def test_stats_names_and_values():
    st = compute_stats(np.array([1.0, 2.0, 3.0, 4.0]))
    assert st.to_dict().keys() >= {"rmse", "mean", "median", "std", "min", "max", "sse"}
    assert st.sse == 30.0 and st.rmse == pytest.approx(np.sqrt(7.5))
    assert (st.mean, st.median, st.min, st.max) == (2.5, 2.5, 1.0, 4.0)
    assert st.std == pytest.approx(np.sqrt(1.25))  # population std, as evo


@pytest.mark.parametrize("with_scale", [True, False])
def test_umeyama_recovers_known_similarity(with_scale):
    rng = np.random.default_rng(1)
    src = rng.normal(size=(40, 3))
    R = so3_exp(np.array([0.3, -1.2, 2.0]))
    t = np.array([1.0, -2.0, 0.5])
    s = 2.7 if with_scale else 1.0
    dst = s * src @ R.T + t
    R_e, t_e, s_e = umeyama_alignment(src, dst, with_scale)
    np.testing.assert_allclose(R_e, R, atol=1e-12)
    np.testing.assert_allclose(t_e, t, atol=1e-12)
    assert s_e == pytest.approx(s, abs=1e-12)


def test_umeyama_reflection_and_degenerate():
    rng = np.random.default_rng(2)
    src = rng.normal(size=(20, 3))
    dst = src * np.array([1, 1, -1])  # mirror: best proper rotation, det +1
    R, _, _ = umeyama_alignment(src, dst, True)
    assert np.linalg.det(R) == pytest.approx(1.0)
    line = np.outer(np.arange(5.0), [1, 2, 3])
    with pytest.raises(MetricsError, match="degenerate"):
        umeyama_alignment(line, line, False)
    with pytest.raises(MetricsError, match="at least 3"):
        umeyama_alignment(src[:2], dst[:2], False)


def test_yaw_alignment_recovers_4dof():
    rng = np.random.default_rng(3)
    src = rng.normal(size=(30, 3))
    R, t = Rz(2.5), np.array([0.3, 4.0, -1.0])
    R_e, t_e, s_e = yaw_alignment(src, src @ R.T + t)
    np.testing.assert_allclose(R_e, R, atol=1e-12)
    np.testing.assert_allclose(t_e, t, atol=1e-12)
    assert s_e == 1.0


@pytest.mark.parametrize("mode", list(AlignMode))
def test_ape_of_aligned_transformed_copy_is_zero(mode):
    ref = random_trajectory()
    R = Rz(0.7) if mode in (AlignMode.FOUR_DOF,) else so3_exp(np.array([0.2, 0.4, -0.9]))
    if mode is AlignMode.NONE:
        R = np.eye(3)
    t = np.zeros(3) if mode is AlignMode.NONE else np.array([1.0, 2.0, 3.0])
    s = 0.4 if mode is AlignMode.SIM3 else 1.0
    # est = inverse similarity of ref, so that aligning est recovers ref
    est = ref.transformed(make_T(R.T, -R.T @ t / s), 1.0 / s)
    aligned, alignment = align_trajectory(ref, est, mode)
    assert alignment.s == pytest.approx(s, rel=1e-12)
    res = ape(ref, aligned)
    assert res.trans.rmse < 1e-9 and res.rot_deg.max < 1e-6
    d = alignment.to_dict()
    assert d["mode"] == mode.value and len(d["R"]) == 3 and len(d["t"]) == 3


def test_ape_self_is_zero():
    ref = random_trajectory()
    res = ape(ref, ref)
    assert res.trans.max == 0.0 and res.rot_deg.max == 0.0
    r = rpe(ref, ref, 0.5, DeltaUnit.SECONDS)
    assert r.trans.max < 1e-12 and r.rot_deg.max < 1e-6


def test_ape_hand_computed():
    t = np.array([0.0, 1.0, 2.0])
    ref = Trajectory(t, make_T(np.tile(np.eye(3), (3, 1, 1)), np.zeros((3, 3))))
    p_est = np.array([[0.0, 0, 0], [3.0, 4.0, 0], [0, 0, 1.0]])  # errors 0, 5, 1 m
    R_est = np.stack([np.eye(3), Rz(np.radians(10)), Rz(np.radians(-30))])  # 0, 10, 30 deg
    res = ape(ref, Trajectory(t, make_T(R_est, p_est)))
    np.testing.assert_allclose(res.errors_trans, [0, 5, 1])
    assert res.trans.rmse == pytest.approx(np.sqrt(26 / 3))
    assert res.trans.mean == pytest.approx(2.0) and res.trans.median == 1.0 and res.trans.sse == pytest.approx(26)
    np.testing.assert_allclose(res.errors_rot_deg, [0, 10, 30], atol=1e-9)


def test_rpe_hand_computed():
    # ref moves 1 m along x per second; est moves 1.1 m per second and yaws 2 deg per second
    t = np.arange(5) * 1.0
    ref = Trajectory(t, make_T(np.tile(np.eye(3), (5, 1, 1)), np.c_[t, 0 * t, 0 * t]))
    R_est = np.stack([Rz(np.radians(2 * k)) for k in range(5)])
    p_est = np.zeros((5, 3))
    for k in range(1, 5):  # each step 1.1 m along the previous heading
        p_est[k] = p_est[k - 1] + R_est[k - 1] @ [1.1, 0, 0]
    est = Trajectory(t, make_T(R_est, p_est))
    res = rpe(ref, est, 1.0, "s")
    assert len(res.pairs) == 4
    np.testing.assert_allclose(res.errors_trans, 0.1, atol=1e-12)
    np.testing.assert_allclose(res.errors_rot_deg, 2.0, atol=1e-9)
    res2 = rpe(ref, est, 2.0, "s")
    np.testing.assert_array_equal(res2.pairs, [[0, 2], [2, 4]])
    np.testing.assert_allclose(res2.errors_rot_deg, 4.0, atol=1e-9)
    # over 2 s: est goes 1.1 then 1.1 at 2 deg: |(1.1 + 1.1 cos2, 1.1 sin2) - (2, 0)|
    e = np.hypot(1.1 + 1.1 * np.cos(np.radians(2)) - 2.0, 1.1 * np.sin(np.radians(2)))
    np.testing.assert_allclose(res2.errors_trans, e, atol=1e-12)
    np.testing.assert_array_equal(rpe(ref, est, 2.0, "m").pairs, [[2, 4]])  # evo's path ids: 2, 4
    np.testing.assert_array_equal(rpe(ref, est, 1, "f").pairs, [[0, 1], [1, 2], [2, 3], [3, 4]])


def test_rpe_pairs_all_and_errors():
    t = np.array([0.0, 0.5, 1.0, 1.5, 2.0, 2.6])
    traj = Trajectory(t, np.tile(np.eye(4), (6, 1, 1)))
    np.testing.assert_array_equal(rpe_pairs(traj, 1.0, "s", all_pairs=True), [[0, 2], [1, 3], [2, 4], [3, 5]])
    np.testing.assert_array_equal(rpe_pairs(traj, 1.0, "s"), [[0, 2], [2, 4]])
    with pytest.raises(MetricsError, match="no pose pairs"):
        rpe(traj, traj, 10.0, "s")
    with pytest.raises(MetricsError, match="positive"):
        rpe_pairs(traj, 0.0, "s")


def test_associate_t_max_diff():
    ref = Trajectory(np.arange(10) * 0.1, np.tile(np.eye(4), (10, 1, 1)))
    est_t = np.array([0.003, 0.104, 0.2049, 0.33, 0.5, 0.52])
    est = Trajectory(est_t, np.tile(np.eye(4), (6, 1, 1)))
    i_ref, i_est = associate(ref, est, t_max_diff=0.005)
    np.testing.assert_array_equal(i_ref, [0, 1, 2, 5])
    np.testing.assert_array_equal(i_est, [0, 1, 2, 4])
    i_ref, i_est = associate(ref, est, t_max_diff=0.005, t_offset=-0.03)
    np.testing.assert_array_equal(i_ref, [3])


def test_scale_and_gravity_errors():
    assert scale_error(2.0, 1.5) == pytest.approx(0.25)
    assert scale_error(1.0, 1.0) == 0.0
    with pytest.raises(MetricsError):
        scale_error(0.0, 1.0)
    g = np.array([0, 0, -9.81])
    assert gravity_error_deg(g, 2 * g) == pytest.approx(0.0, abs=1e-12)
    assert gravity_error_deg(g, [0, 1, 0]) == pytest.approx(90.0)
    assert gravity_error_deg(g, -g) == pytest.approx(180.0)
    tilt = Rz(0.3) @ so3_exp(np.array([np.radians(1e-4), 0, 0]))  # tiny angles stay accurate
    assert gravity_error_deg(g, tilt @ g) == pytest.approx(1e-4, rel=1e-6)
    with pytest.raises(MetricsError):
        gravity_error_deg(g, np.zeros(3))
