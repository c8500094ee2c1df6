"""Damping-aware DFN: deformation-rate samples, ``"D+rate"`` model, model file and pipeline."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from springgraph.errors import ConfigError, ModelFileError
from springgraph.lie import se3_exp
from springgraph.training.config import OptimConfig, config_from_dict, load_config
from springgraph.training.model import Architecture, DeformationForceNet
from springgraph.training.model_file import content_checksum, load_model, model_to_dict, save_model
from springgraph.training.samples import SampleSet, split_blocks
from springgraph.training.train import error_table, train_model


def _rate_model(hidden: int = 16, depth: int = 2, seed: int = 0, inputs: str = "D+rate") -> DeformationForceNet:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    arch = Architecture(hidden=hidden, depth=depth, inputs=inputs)
    m = DeformationForceNet(
        arch,
        input_mean=rng.normal(0, 0.1, arch.n_in),
        input_std=rng.uniform(0.05, 0.3, arch.n_in),
        output_mean=rng.normal(0, 1, 6),
        output_std=rng.uniform(1, 5, 6),
    ).double()
    m.meta = {"rig": {"fingerprint": "abc123"}, "recordings": ["r1"], "metrics": {}}
    return m


def _random_D_xi(n: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    D = se3_exp(rng.normal(0, 1, (n, 6)) * np.array([0.2, 0.2, 0.2, 0.02, 0.02, 0.02]))
    xi = rng.normal(0, 1, (n, 6)) * np.array([0.5, 0.5, 0.5, 0.1, 0.1, 0.1])
    return D, xi


# ---------------------------------------------------------------- architecture and model


def test_architecture_inputs_set_n_in():
    assert Architecture().inputs == "D" and Architecture().n_in == 9
    a = Architecture(inputs="D+rate")
    assert a.n_in == 15 and a.uses_deformation_rate and a.to_dict()["inputs"] == "D+rate"
    import dataclasses

    assert dataclasses.replace(a, inputs="D").n_in == 9
    with pytest.raises(ValueError, match="inputs must be one of"):
        Architecture(inputs="rate")


def test_rate_model_needs_xi_D_and_d_model_ignores_it():
    m = _rate_model()
    D, xi = _random_D_xi(4)
    assert m.uses_deformation_rate and m.inputs == "D+rate"
    with pytest.raises(ValueError, match="needs the deformation rate xi_D"):
        m(torch.tensor(D))
    with pytest.raises(ValueError, match="needs the deformation rate xi_D"):
        m.predict(D)
    with pytest.raises(ValueError, match="xi_D must have shape"):
        m.predict(D, xi[:, :3])
    y = m.predict(D, xi)
    assert y.shape == (4, 6) and y.dtype == np.float64
    assert m.predict(D[0], xi[0]).shape == (6,)
    np.testing.assert_allclose(m.predict(torch.tensor(D), torch.tensor(xi)).detach().numpy(), y, atol=1e-12)
    # the rate matters
    assert np.abs(m.predict(D, 0 * xi) - y).max() > 1e-3
    # D-only model: xi_D ignored
    d = _rate_model(inputs="D")
    assert not d.uses_deformation_rate
    np.testing.assert_array_equal(d.predict(D, xi), d.predict(D))
    torch.testing.assert_close(d(torch.tensor(D), torch.tensor(xi)), d(torch.tensor(D)))


def test_rate_model_jacobians_match_finite_differences():
    m = _rate_model()
    D_np, xi_np = _random_D_xi(3)
    D0, xi0 = torch.tensor(D_np), torch.tensor(xi_np)
    J_D, J_xi = torch.func.vmap(torch.func.jacrev(m, argnums=(0, 1)))(D0, xi0)
    assert J_D.shape == (3, 6, 4, 4) and J_xi.shape == (3, 6, 6)
    eps = 1e-6
    fd_D = torch.zeros_like(J_D)
    for a in range(4):
        for b in range(4):
            dD = torch.zeros_like(D0)
            dD[:, a, b] = eps
            fd_D[..., a, b] = (m(D0 + dD, xi0) - m(D0 - dD, xi0)) / (2 * eps)
    fd_xi = torch.zeros_like(J_xi)
    for k in range(6):
        dx = torch.zeros_like(xi0)
        dx[:, k] = eps
        fd_xi[..., k] = (m(D0, xi0 + dx) - m(D0, xi0 - dx)) / (2 * eps)
    torch.testing.assert_close(J_D, fd_D, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(J_xi, fd_xi, rtol=1e-6, atol=1e-6)
    # autograd through predict on torch inputs
    Dg, xg = D0.clone().requires_grad_(True), xi0.clone().requires_grad_(True)
    m.predict(Dg, xg).sum().backward()
    torch.testing.assert_close(Dg.grad, J_D.sum(1))
    torch.testing.assert_close(xg.grad, J_xi.sum(1))


# ---------------------------------------------------------------- model file


def test_rate_model_save_load_round_trip_exact(tmp_path):
    m = _rate_model()
    p = save_model(m, tmp_path / "m.pt")
    m2 = load_model(p)
    assert m2.architecture == m.architecture and m2.uses_deformation_rate and m2.architecture.n_in == 15
    for (k1, v1), (k2, v2) in zip(m.state_dict().items(), m2.state_dict().items()):
        assert k1 == k2 and v1.dtype == v2.dtype and torch.equal(v1, v2)
    D, xi = _random_D_xi(7)
    np.testing.assert_array_equal(m.predict(D, xi), m2.predict(D, xi))
    assert torch.load(p, weights_only=True)["architecture"]["inputs"] == "D+rate"
    assert "xi_D" in m2.meta["units"]["input"]


def _as_version_1(content: dict) -> dict:
    """A file as the version-1 writer produced it: no ``architecture.inputs``."""
    c = copy.deepcopy(content)
    c["format_version"] = 1
    c["architecture"].pop("inputs")
    c["checksum"] = content_checksum(c)
    return c


def test_version_1_file_without_inputs_loads_as_d_only(tmp_path):
    m = _rate_model(inputs="D")
    p = tmp_path / "v1.pt"
    torch.save(_as_version_1(model_to_dict(m)), p)
    m2 = load_model(p)
    assert m2.inputs == "D" and not m2.uses_deformation_rate and m2.architecture == m.architecture
    D, _ = _random_D_xi(5)
    np.testing.assert_array_equal(m.predict(D), m2.predict(D))


@pytest.mark.parametrize(
    "mutate, match",
    [
        # a rate model's 15-wide weights read as a D-only (version-1) file
        (_as_version_1, "n_in 15 does not match inputs 'D'"),
        (lambda c: c["architecture"].update(inputs="D"), "n_in 15 does not match"),
        (lambda c: c["architecture"].update(inputs="velocity"), "inputs must be one of"),
        (lambda c: c["architecture"].pop("inputs"), "lacks 'inputs'"),
        (lambda c: c["normalisation"].update(input_mean=torch.zeros(9, dtype=torch.float64)), "input_mean"),
    ],
)
def test_bad_rate_model_files_fail_clearly(tmp_path, mutate, match):
    content = copy.deepcopy(model_to_dict(_rate_model()))
    out = mutate(content)
    content = out if isinstance(out, dict) else content
    p = tmp_path / "bad.pt"
    torch.save(content, p)
    with pytest.raises(ModelFileError, match=match):
        load_model(p)


# ---------------------------------------------------------------- config


def test_config_inputs_key(tmp_path):
    assert config_from_dict({}).model.inputs == "D"  # code default: backward compatible
    cfg = config_from_dict({"model": {"inputs": "D+rate", "hidden": 8}})
    assert cfg.model.n_in == 15 and cfg.to_dict()["model"]["inputs"] == "D+rate"
    assert config_from_dict({"model": {"n_in": 9}}).model.n_in == 9  # consistent derived key accepted
    with pytest.raises(ConfigError, match="n_in"):
        config_from_dict({"model": {"inputs": "D+rate", "n_in": 9}})
    with pytest.raises(ConfigError, match=r"model\.inputs: must be one of"):
        config_from_dict({"model": {"inputs": "rate"}})
    from pathlib import Path

    shipped = Path(__file__).resolve().parents[1] / "configs" / "train.yaml"
    assert load_config(shipped).model.inputs == "D+rate"


# ---------------------------------------------------------------- training on rate-dependent data


def _viscous_samples(n: int = 3000, seed: int = 0) -> SampleSet:
    """y = elastic(D) + damping * xi_D: a D-only model cannot fit the second term."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 120.0
    freqs = rng.uniform(0.3, 1.5, 6)
    phases = rng.uniform(0, 6, 6)
    amp = np.array([0.2, 0.2, 0.1, 0.02, 0.02, 0.01])
    e = np.stack([np.sin(2 * np.pi * f * t + p) for f, p in zip(freqs, phases)], 1) * amp
    e_dot = np.stack([2 * np.pi * f * np.cos(2 * np.pi * f * t + p) for f, p in zip(freqs, phases)], 1) * amp
    e_dot = e_dot + 0.5 * amp * np.sin(2 * np.pi * 3.1 * t[:, None] + np.arange(6))  # not a function of D
    D = se3_exp(e)
    lin = -400.0 * D[:, :3, 3] - 40.0 * e_dot[:, 3:]
    ang = -150.0 * e[:, :3] - 30.0 * e_dot[:, :3]
    y = np.concatenate([lin, ang], 1)
    R = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    return SampleSet(t, D, y, y.copy(), R, np.zeros(n, dtype=np.int64), ("viscous",), xi_D=e_dot)


def test_rate_model_learns_the_viscous_term_a_d_model_cannot():
    s = _viscous_samples()
    sp = split_blocks(s, block_s=4.0, seed=0)
    train, val, test = s.subset(sp.train), s.subset(sp.val), s.subset(sp.test)
    assert test.xi_D is not None and len(test.xi_D) == len(test)
    opt = OptimConfig(max_epochs=40, max_time_s=4.0, batch_size=256, lr=3e-3, threads=1)
    err = {}
    for inputs in ("D", "D+rate"):
        res = train_model(train, val, Architecture(hidden=32, depth=2, inputs=inputs), opt, seed=0)
        assert res.model.inputs == inputs
        err[inputs] = np.array([error_table(res.model, test)[p][a]["mean"] for p in ("linear", "angular") for a in "xyz"])
    assert np.all(err["D+rate"] < 0.5 * err["D"]), err
    with pytest.raises(ValueError, match="xi_D"):
        train_model(SampleSet(train.t, train.D, train.y_c, train.y_w, train.R_w_c, train.recording, train.names),
                    val, Architecture(hidden=8, depth=1, inputs="D+rate"), OptimConfig(max_epochs=1))


def test_concatenate_and_subset_keep_rates():
    s = _viscous_samples(600)
    both = SampleSet.concatenate([s, s])
    assert both.xi_D.shape == (1200, 6) and both.xi_D_true is None
    np.testing.assert_array_equal(both.subset(np.arange(600, 1200)).xi_D, s.xi_D)
    no_rate = SampleSet(s.t, s.D, s.y_c, s.y_w, s.R_w_c, s.recording, s.names)
    assert SampleSet.concatenate([s, no_rate]).xi_D is None


# ---------------------------------------------------------------- dataset and pipeline on simulated data


def test_dataset_deformation_rate_matches_truth(sim_recording):
    from springgraph.deformation import deformation_twist_np
    from springgraph.motion import make_base_motion
    from springgraph.training.config import DatasetConfig
    from springgraph.recording import load_recording
    from springgraph.training.dataset import recording_samples

    path, rig, res = sim_recording
    rec = load_recording(path)
    a = res.arrays
    err = {}
    for h in (0.02, 0.01):
        s = recording_samples(rec, DatasetConfig(knot_spacing_s=h, sample_rate_hz=120, trim_s=0.25, fit_max_nfev=3))
        assert s.xi_D is not None and s.xi_D.shape == (len(s), 6) and s.xi_D_true is not None
        j = np.round(s.t * 360.0).astype(int)
        assert np.all(np.abs(a["t"][j] - s.t) < 1e-6)
        # the truth rate, as simulate() built its base motion (pattern D, seed 3, side, intensity 1, handheld 1)
        bs = make_base_motion("D", 6.0, 3, "side", 1.0, 1.0).evaluate(a["t"][j])
        np.testing.assert_allclose(bs.T_w_b, a["T_w_b"][j], atol=1e-12)
        xi_true = deformation_twist_np(bs.T_w_b, bs.omega_b, bs.v_w, a["T_w_c"][j], a["omega_c"][j], a["v_w_c"][j])
        np.testing.assert_allclose(s.xi_D_true, xi_true, atol=1e-12)
        scale = np.abs(xi_true).mean(0)
        err[h] = np.abs(s.xi_D - xi_true).mean(0)
    # noise-free poses: only the spline's differentiation error, falling with the knot spacing
    assert np.all(err[0.01] < 0.01 * scale), (err[0.01], scale)
    assert np.all(err[0.01] < err[0.02])


def test_truth_rate_is_none_when_the_motion_cannot_be_replayed(sim_recording):
    from dataclasses import replace

    from springgraph.recording import load_recording
    from springgraph.training.dataset import truth_deformation_rate

    rec = load_recording(sim_recording[0])
    j = np.arange(10)
    assert truth_deformation_rate(rec, j) is not None
    motion = dict(rec.truth["motion"], seed=rec.truth["motion"]["seed"] + 1)  # another base motion
    assert truth_deformation_rate(replace(rec, truth=dict(rec.truth, motion=motion)), j) is None
    assert truth_deformation_rate(replace(rec, truth={k: v for k, v in rec.truth.items() if k != "motion"}), j) is None


def test_pipeline_trains_rate_models_both_frames(sim_recording, tmp_path):
    from springgraph.training.pipeline import train_from_recordings

    path, rig, _ = sim_recording
    cfg = config_from_dict({"model": {"hidden": 16, "depth": 1, "inputs": "D+rate"}, "split": {"block_s": 1.5},
                            "optim": {"max_epochs": 3}})
    rep = train_from_recordings([path], tmp_path / "m.pt", cfg, compare_direct=True)
    m = load_model(rep.model_path, expected_rig_fingerprint=rig.fingerprint())
    assert m.uses_deformation_rate and set(rep.models) == {"camera", "world"}
    assert rep.models["world"].uses_deformation_rate
    for name in ("normalised", "direct"):
        v = rep.metrics["variants"][name]
        assert v["inputs"] == "D+rate"
        assert v["test"]["truth_clean_D"]["xi_D"] == "truth"
        assert v["test"]["truth"]["angular"]["x"]["mean"] > 0
    assert rep.metrics["config"]["model"]["inputs"] == "D+rate"


def test_floor_table_exact_physics_is_exact_on_true_inputs(tmp_path):
    """The floor table: the exact damped physics is exact on the true inputs, not on mocap-derived ones."""
    from springgraph import simulator
    from springgraph.rig import load_rig
    from springgraph.training.ablation import floor_rows
    from springgraph.training.config import DatasetConfig
    from springgraph.training.dataset import build_dataset

    rig = load_rig()
    res = simulator.simulate(rig, "C", 5.0, seed=2, mocap_noise=(3e-4, 0.1))
    simulator.write_simulation(res, tmp_path / "rec_C")
    samples, _ = build_dataset([tmp_path / "rec_C"], DatasetConfig())
    rows = floor_rows(samples, rig)
    mean = lambda row, part, ax: row[part][ax]["mean"]
    check = rows["exact physics, true inputs, vs truth (check: 0)"]
    assert max(mean(check, p, a) for p in ("linear", "angular") for a in "xyz") < 1e-6
    noisy = rows["exact physics, mocap inputs, vs truth"]
    assert mean(noisy, "angular", "x") > 0.1  # mocap noise in D costs angular accuracy on this rig
    label = rows["targets vs truth (label noise)"]
    assert mean(label, "linear", "x") > mean(noisy, "linear", "x")
