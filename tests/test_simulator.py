"""Rig simulator: physics invariants, truth consistency, spring model, effects, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import yaml
from scipy.optimize import minimize

from springgraph.cli.main import main
from springgraph.deformation import deformation_twist_np
from springgraph.errors import ConfigError
from springgraph.formats import read_tum
from springgraph.lie import inv_T, se3_exp, so3_log
from springgraph.models.exact import ExactSpringModel
from springgraph.motion import make_base_motion, orientation_matrix
from springgraph.physics.rhs import base_stage_tuples, make_rhs
from springgraph.rig import DECOUPLED_RIG_PATH, Rig, load_rig, rig_from_dict
from springgraph.simulator import (
    EFFECTS,
    camera_accelerations,
    com_accelerations,
    resolve_effects,
    rig_energy,
    rig_modes,
    simulate,
    simulate_camera,
    state_from_pose,
    static_equilibrium,
    write_simulation,
)
from springgraph.spline_fit import fit_pose_spline

RATE = 360.0


@pytest.fixture(scope="module")
def rig() -> Rig:
    return load_rig()


@pytest.fixture(scope="module")
def run_c(rig):
    """Default rig, pattern C, handheld, 10 s."""
    return simulate(rig, "C", seconds=10.0, seed=1)


def _rest(orientation="upright"):
    return make_base_motion("rest", 10.0, 0, orientation)


# ------------------------------------------------------------------- physics


def test_energy_conserved_undamped_base_at_rest(rig):
    """No damping, no effects, base still: E = kinetic + elastic + gravity stays within 0.1%."""
    rig0 = rig.replace(beta=0.0)
    base = _rest()
    T_w_b = base.evaluate(np.zeros(1)).T_w_b[0]
    T_eq = static_equilibrium(rig0, T_w_b)
    T0 = T_eq @ se3_exp(np.array([0.25, -0.2, 0.15, 0.01, -0.005, 0.008]))  # ~20 deg, 1 cm away
    t = np.arange(0.0, 10.0, 1 / RATE)
    sim = simulate_camera(rig0, base, t, state0=state_from_pose(T0), substeps=9)  # 3240 Hz
    n = len(t)
    E = rig_energy(rig0, np.broadcast_to(T_w_b, (n, 4, 4)), sim.T_w_k, sim.state[:, 7:10], sim.state[:, 10:13])
    v0 = np.zeros((1, 3))
    E_eq = rig_energy(rig0, T_w_b[None], T_eq[None], v0, v0)[0]
    swing = E[0] - E_eq  # energy of the motion (the gravity datum is arbitrary)
    assert swing > 1e-3
    assert np.abs(E - E[0]).max() / swing < 1e-3
    assert np.degrees(np.linalg.norm(so3_log(inv_T(T_eq)[None] @ sim.T_w_k)[:, :3], axis=1)).max() > 15


def _settle(rig_, orientation, effects, seconds=4.0):
    base = _rest(orientation)
    T_w_b = base.evaluate(np.zeros(1)).T_w_b[0]
    T_start = T_w_b @ rig_.T_b_root @ se3_exp(rig_.e0) @ inv_T(rig_.T_c_tip) @ se3_exp(np.array([0.1, 0.05, -0.1, 0.01, 0, 0]))
    t = np.arange(0.0, seconds, 1 / RATE)
    sim = simulate_camera(rig_, base, t, effects=effects, state0=state_from_pose(T_start))
    return T_w_b, sim.T_w_k[-1]


def _min_potential(rig_, T_w_b):
    """Independent equilibrium: minimise elastic + gravitational potential over a pose perturbation."""
    T0 = T_w_b @ rig_.T_b_root @ se3_exp(rig_.e0) @ inv_T(rig_.T_c_tip)
    z = np.zeros((1, 3))

    def U(d):
        return rig_energy(rig_, T_w_b[None], (T0 @ se3_exp(d))[None], z, z)[0]

    res = minimize(U, np.zeros(6), method="BFGS", options={"gtol": 1e-12})
    return T0 @ se3_exp(res.x)


@pytest.mark.parametrize("orientation", ["upright", "side"])
def test_damped_rig_settles_at_wrench_balance(rig, orientation):
    T_w_b, T_end = _settle(rig, orientation, {"damping": 0.3})
    T_ref = _min_potential(rig, T_w_b)
    assert np.abs(T_end[:3, 3] - T_ref[:3, 3]).max() < 2e-6
    assert np.linalg.norm(so3_log(T_ref[:3, :3].T @ T_end[:3, :3])) < 2e-5
    T_eq = static_equilibrium(rig, T_w_b)  # the simulator's own solver agrees too
    assert np.abs(T_eq[:3, 3] - T_ref[:3, 3]).max() < 1e-6
    assert np.abs(T_eq[:3, 3] - T_end[:3, 3]).max() < 1e-6


@pytest.mark.parametrize("orientation", ["upright", "side", "inverted"])
def test_decoupled_rig_sags_m_g_over_k(orientation):
    dec = load_rig(DECOUPLED_RIG_PATH)
    k = np.array([50.0, 60.0, 70.0])
    dec = dec.replace(K6=np.diag([0.1, 0.1, 0.08, *k]))
    T_w_b, T_end = _settle(dec, orientation, {"damping": 0.4}, seconds=5.0)
    T_w_root = T_w_b @ dec.T_b_root
    g_root = T_w_root[:3, :3].T @ dec.g_w
    expected = dec.mass * g_root / k  # per axis, in the root (= unloaded camera) frame
    sag = T_w_root[:3, :3].T @ (T_end[:3, 3] - T_w_root[:3, 3])
    np.testing.assert_allclose(sag, expected, atol=2e-6)
    assert np.linalg.norm(so3_log(T_w_root[:3, :3].T @ T_end[:3, :3])) < 1e-5


def test_scalar_integrator_rhs_matches_batched_dynamics(rig):
    eff = {"damping": 0.1, "coulomb_friction": 0.01, "air_drag": 0.02, "cubic_stiffness": 2.0, "preload": 0.3, "coupling": 0.3}
    phys = resolve_effects(rig, eff)
    rng = np.random.default_rng(0)
    bs = make_base_motion("D", 5.0, 2).evaluate(np.array([0.3, 1.7, 2.2]))
    stages = base_stage_tuples(phys, bs)
    rhs = make_rhs(phys)
    T_eq = static_equilibrium(phys, bs.T_w_b[0])
    for i in range(3):
        T_k = bs.T_w_b[i] @ inv_T(bs.T_w_b[0]) @ T_eq @ se3_exp(rng.normal(0, 0.2, 6) * [1, 1, 1, 0.1, 0.1, 0.1])
        v, w = rng.normal(0, 0.5, 3), rng.normal(0, 2.0, 3)
        d = np.array(rhs(list(state_from_pose(T_k, v, w)), stages[i]))
        acc = com_accelerations(phys, bs.T_w_b[i : i + 1], bs.omega_b[i : i + 1], bs.v_w[i : i + 1], T_k[None], v[None], w[None])
        np.testing.assert_allclose(d[7:10], acc["a_w"][0], rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(d[10:], acc["alpha_k"][0], rtol=1e-10, atol=1e-8)


# ------------------------------------------------------------ truth consistency


def test_truth_arrays_equal_fd_of_written_trajectories(run_c, tmp_path):
    write_simulation(run_c, tmp_path)
    cam = read_tum(tmp_path / "camera.tum")
    base = read_tum(tmp_path / "base.tum")
    truth = json.loads((tmp_path / "truth.json").read_text())
    arr = np.load(tmp_path / truth["arrays"]["file"])
    np.testing.assert_allclose(base.T, run_c.base.T, atol=1e-12)
    h = 1 / RATE
    p, R = cam.positions, cam.rotations
    a_w = (p[2:] - 2 * p[1:-1] + p[:-2]) / h**2
    f_fd = np.einsum("nji,nj->ni", R[1:-1], a_w - np.array([0, 0, -9.81]))
    w_half = so3_log(np.swapaxes(R[:-1], 1, 2) @ R[1:]) / h  # body rate at k + 1/2
    alpha_fd = (w_half[1:] - w_half[:-1]) / h
    f_true, alpha_true = arr["f_c"][1:-1], arr["alpha_c"][1:-1]

    def rel(a, b):
        return np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b**2))

    assert rel(f_fd, f_true) < 0.01
    assert rel(alpha_fd, alpha_true) < 0.02
    w_mid = 0.5 * (w_half[1:] + w_half[:-1])
    assert rel(w_mid, arr["omega_c"][1:-1]) < 0.01


def test_equation_error_model_reproduces_truth(rig, run_c):
    """camera_accelerations(base pose/twist, camera pose/twist) = the simulator's f_c, alpha_c."""
    motion = make_base_motion("C", 10.0, 1)
    bs = motion.evaluate(run_c.t)
    a = run_c.arrays
    f_c, alpha_c = camera_accelerations(rig, bs.T_w_b, bs.omega_b, bs.v_w, a["T_w_c"], a["omega_c"], a["v_w_c"])
    np.testing.assert_allclose(f_c, a["f_c"], atol=1e-9)
    np.testing.assert_allclose(alpha_c, a["alpha_c"], atol=1e-7)


def test_exact_spring_model_matches_undamped_simulation(rig):
    res = simulate(rig, "C", seconds=3.0, seed=4, effects={"damping": 0.0})
    D = inv_T(res.arrays["T_w_b"]) @ res.arrays["T_w_c"]
    model = ExactSpringModel(rig)
    y = model.predict(D)
    np.testing.assert_allclose(y[:, :3], res.f_c, atol=1e-9)
    np.testing.assert_allclose(y[:, 3:], res.alpha_c, atol=1e-7)
    # differentiable, torch in / torch out
    Dt = torch.tensor(D[:5], requires_grad=True)
    model(Dt).sum().backward()
    assert Dt.grad is not None and torch.isfinite(Dt.grad).all()
    assert model.rig_fingerprint == rig.fingerprint()


def test_damped_exact_spring_model_matches_damped_simulation(rig, run_c):
    """With the deformation rate xi_D the exact model reproduces the damped rig; without it, it cannot."""
    assert rig.beta > 0
    bs = make_base_motion("C", 10.0, 1).evaluate(run_c.t)
    a = run_c.arrays
    xi_D = deformation_twist_np(bs.T_w_b, bs.omega_b, bs.v_w, a["T_w_c"], a["omega_c"], a["v_w_c"])
    D = inv_T(a["T_w_b"]) @ a["T_w_c"]
    damped = ExactSpringModel(rig, damping=True)
    assert damped.uses_deformation_rate and not ExactSpringModel(rig).uses_deformation_rate
    y = damped.predict(D, xi_D)
    np.testing.assert_allclose(y[:, :3], run_c.f_c, atol=1e-8)
    np.testing.assert_allclose(y[:, 3:], run_c.alpha_c, atol=1e-6)
    y0 = ExactSpringModel(rig).predict(D)
    assert np.sqrt(np.mean((y0[:, 3:] - run_c.alpha_c) ** 2)) > 0.5  # the damping term matters on this rig
    with pytest.raises(ValueError, match="deformation rate"):
        damped.predict(D)


def test_exact_spring_model_with_anisotropic_inertia_takes_omega(rig):
    aniso = rig.replace(J=np.diag([2.0e-4, 2.5e-4, 3.2e-4]))
    res = simulate(aniso, "B", seconds=2.0, seed=3, effects={"damping": 0.0})
    D = inv_T(res.arrays["T_w_b"]) @ res.arrays["T_w_c"]
    y = ExactSpringModel(aniso).predict(D, omega_c=res.omega_c)
    np.testing.assert_allclose(y[:, 3:], res.alpha_c, atol=1e-7)


def test_simulate_camera_driven_by_measured_base_spline(rig):
    """Forward simulation from a spline of the recorded base reproduces the recorded camera."""
    res = simulate(rig, "C", seconds=3.0, seed=1, handheld=0.0)
    a, i0 = res.arrays, 36
    spline = fit_pose_spline(res.base, dt=0.02)
    x0 = state_from_pose(a["T_w_c"][i0], a["v_w_c"][i0], a["omega_c"][i0])
    sim = simulate_camera(rig, spline, res.t[i0:-36], state0=x0)
    np.testing.assert_allclose(sim.T_w_c[:, :3, 3], a["T_w_c"][i0:-36, :3, 3], atol=1e-6)
    np.testing.assert_allclose(sim.f_c, res.f_c[i0:-36], atol=1e-3)


# ------------------------------------------------------------ reproducibility


def test_same_seed_identical_different_seed_differs(rig):
    a = simulate(rig, "D", seconds=2.0, seed=5)
    b = simulate(rig, "D", seconds=2.0, seed=5)
    c = simulate(rig, "D", seconds=2.0, seed=6)
    assert np.array_equal(a.camera.T, b.camera.T) and np.array_equal(a.f_c, b.f_c)
    assert np.array_equal(a.base.T, b.base.T)
    assert np.abs(a.camera.T - c.camera.T).max() > 1e-3
    n1 = simulate(rig, "D", seconds=2.0, seed=5, mocap_noise=(0.001, 0.1))
    n2 = simulate(rig, "D", seconds=2.0, seed=5, mocap_noise=(0.001, 0.1))
    assert np.array_equal(n1.camera.T, n2.camera.T)
    assert 0.0005 < np.std(n1.camera.positions - a.camera.positions) < 0.002
    np.testing.assert_array_equal(n1.f_c, a.f_c)  # truth is noise-free


# ----------------------------------------------------------- default rig numbers


def test_default_rig_is_plausible(rig, run_c):
    assert 0.1 <= rig.mass <= 0.3
    modes = rig_modes(rig)
    f = modes["freq_hz"]
    assert np.all((f[:4] >= 1.5) & (f[:4] <= 5.0)), f  # swing, torsion and axial modes
    # lateral-tilt pair (tip shuttling under the COM): soft coil, well below the 15 Hz Nyquist of 30 Hz VO
    assert np.all((f[4:] >= 5.0) & (f[4:] <= 12.0)), f
    assert rig.K6[3, 3] < 2 * rig.K6[5, 5] and rig.K6[4, 4] < 2 * rig.K6[5, 5]  # shear not stiffer than axial (no stiff beam)
    zeta = modes["zeta"]
    assert len(zeta) == 6 and np.all((zeta > 0.005) & (zeta < 0.08)), zeta  # light damping on every mode
    stats = run_c.truth["stats"]
    assert 1.0 <= stats["static_sag_cm"] <= 3.0
    assert 10.0 <= stats["swing_max_deg"] <= 30.0
    assert stats["swing_rms_deg"] >= 5.0
    assert 1.0 <= stats["swing_max_cm"] <= 8.0
    # independent sag: equilibrium vs unloaded pose along gravity
    T_eq = static_equilibrium(rig, np.eye(4))
    unloaded = rig.T_b_root @ se3_exp(rig.e0) @ inv_T(rig.T_c_tip)
    assert abs((unloaded[2, 3] - T_eq[2, 3]) * 100 - stats["static_sag_cm"]) < 1e-9


def test_rig_validation_errors(rig, tmp_path):
    d = rig.to_dict()
    assert rig_from_dict(d) == rig
    with pytest.raises(ConfigError, match="mass"):
        rig_from_dict({**d, "mass": -1.0})
    bad = {**d, "spring": {"model": "matrix", "K6": (-np.eye(6)).tolist()}}
    bad.pop("K6")
    with pytest.raises(ConfigError, match="positive definite"):
        rig_from_dict(bad)
    with pytest.raises(ConfigError, match="inconsistent"):
        rig_from_dict({**d, "K6": np.eye(6).tolist()})
    with pytest.raises(ConfigError, match="unknown effect"):
        rig_from_dict({**d, "effects": {"magic": 1.0}})
    p = tmp_path / "r.yaml"
    p.write_text("mass: [1, 2\n")
    with pytest.raises(ConfigError, match=str(p)):
        load_rig(p)
    assert rig.fingerprint() != rig.replace(mass=0.16).fingerprint()
    assert rig.fingerprint() == load_rig().fingerprint()


# --------------------------------------------------------------------- effects

EFFECT_VALUES = {
    "damping": 0.1,
    "cubic_stiffness": 3.0,
    "coupling": 0.3,
    "com_offset": 0.03,
    "time_offset": 0.02,
    "coulomb_friction": 0.005,
    "air_drag": 0.05,
    "preload": 0.5,
}


def test_effect_table_complete():
    assert set(EFFECT_VALUES) == set(EFFECTS)


@pytest.fixture(scope="module")
def plain(rig):
    return simulate(rig, "C", seconds=2.0, seed=2)


@pytest.mark.parametrize("name", sorted(EFFECT_VALUES))
def test_each_effect_changes_output_and_is_recorded(rig, plain, name, tmp_path):
    value = EFFECT_VALUES[name]
    res = simulate(rig, "C", seconds=2.0, seed=2, effects={name: value})
    assert np.abs(res.camera.T - plain.camera.T).max() > 1e-5
    if name != "time_offset":
        assert np.abs(res.f_c - plain.f_c).max() > 1e-3
    np.testing.assert_array_equal(res.base.T, plain.base.T)
    write_simulation(res, tmp_path)
    truth = json.loads((tmp_path / "truth.json").read_text())
    assert truth["effects"] == {name: value}
    assert truth["effect_units"][name] == EFFECTS[name][0]


def test_time_offset_shifts_camera_stream(rig, plain):
    dt = 10 / RATE
    res = simulate(rig, "C", seconds=2.0, seed=2, effects={"time_offset": dt})
    np.testing.assert_allclose(res.camera.T[10:], plain.camera.T[:-10], atol=1e-9)


def test_com_offset_breaks_pose_only_model(rig):
    res = simulate(rig, "B", seconds=2.0, seed=1, effects={"damping": 0.0, "com_offset": 0.03})
    D = inv_T(res.arrays["T_w_b"]) @ res.arrays["T_w_c"]
    y = ExactSpringModel(rig).predict(D)
    assert np.sqrt(np.mean((y[:, :3] - res.f_c) ** 2)) > 0.05


def test_bad_effects_raise(rig):
    with pytest.raises(ConfigError, match="unknown effect"):
        simulate(rig, "C", seconds=1.0, effects={"dampling": 0.1})
    with pytest.raises(ConfigError, match=r"coupling' = 1.5 is outside the allowed range \(-1, 1\)"):
        resolve_effects(rig, {"coupling": 1.5})
    with pytest.raises(ConfigError, match="pattern"):
        simulate(rig, "Z", seconds=1.0)


# ------------------------------------------------------------------ base motion


@pytest.mark.parametrize("pattern", ["A", "B", "C", "D"])
def test_base_motion_derivatives_are_exact(pattern):
    m = make_base_motion(pattern, 6.0, 3, "side")
    t = np.linspace(-1.2, 6.0, 4001)
    h = 1e-5
    s0, sp, sm = m.evaluate(t), m.evaluate(t + h), m.evaluate(t - h)
    np.testing.assert_allclose((sp.T_w_b[:, :3, 3] - sm.T_w_b[:, :3, 3]) / (2 * h), s0.v_w, atol=1e-6)
    np.testing.assert_allclose((sp.v_w - sm.v_w) / (2 * h), s0.a_w, atol=5e-3)
    w_fd = so3_log(np.swapaxes(sm.T_w_b[:, :3, :3], 1, 2) @ sp.T_w_b[:, :3, :3]) / (2 * h)
    np.testing.assert_allclose(w_fd, s0.omega_b, atol=1e-6)
    np.testing.assert_allclose((sp.omega_b - sm.omega_b) / (2 * h), s0.alpha_b, atol=2e-2)
    rest = m.evaluate(np.array([-5.0, -1.0]))
    assert np.abs(rest.v_w).max() == 0 and np.abs(rest.omega_b).max() == 0
    np.testing.assert_allclose(rest.T_w_b[0, :3, :3], orientation_matrix("side"))


# ------------------------------------------------------------------------- CLI


def test_cli_writes_three_files(tmp_path):
    out = tmp_path / "sim"
    rc = main(["simulate", "--pattern", "A", "--seconds", "1", "--seed", "3", "--out", str(out), "--no-progress",
               "--effect", "damping=0.2", "--mocap-noise", "0.0005", "0.05"])
    assert rc == 0
    for f in ("base.tum", "camera.tum", "truth.json", "truth.npz"):
        assert (out / f).is_file()
    truth = json.loads((out / "truth.json").read_text())
    assert truth["effects"] == {"damping": 0.2} and truth["pattern"] == "A" and truth["seed"] == 3
    assert truth["mocap_noise"] == {"position_m": 0.0005, "rotation_deg": 0.05}


def test_cli_failure_writes_nothing(tmp_path, rig):
    out = tmp_path / "sim"
    assert main(["simulate", "--seconds", "1", "--out", str(out), "--no-progress", "--effect", "wobble=1"]) == 2
    assert not out.exists()
    bad = rig.to_dict()
    bad["inertia"] = [1e-4, -1e-4, 1e-4]
    bad_path = tmp_path / "bad.yaml"
    bad_path.write_text(yaml.safe_dump(bad))
    assert main(["simulate", "--seconds", "1", "--out", str(out), "--rig", str(bad_path), "--no-progress"]) == 2
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [bad_path]
