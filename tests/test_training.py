"""Spring-model (DFN) dataset, model, training loop and model file."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from springgraph.errors import ModelFileError
from springgraph.lie import se3_exp
from springgraph.training.config import OptimConfig
from springgraph.training.model import Architecture, DeformationForceNet
from springgraph.training.model_file import FORMAT_VERSION, load_model, model_to_dict, save_model
from springgraph.training.samples import SampleSet, split_blocks
from springgraph.training.train import constant_error_table, error_table, train_model


# ---------------------------------------------------------------- helpers


def _synthetic_samples(n: int = 6000, seed: int = 0) -> SampleSet:
    """A smooth known map D -> y (linear spring + a quadratic term), 120 Hz, one recording."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 120.0
    freqs = rng.uniform(0.3, 1.5, 6)
    xi = np.stack([np.sin(2 * np.pi * f * t + p) for f, p in zip(freqs, rng.uniform(0, 6, 6))], 1)
    xi *= np.array([0.2, 0.2, 0.1, 0.02, 0.02, 0.01])
    D = se3_exp(xi)
    lin = -400.0 * D[:, :3, 3] + 9.81 * D[:, 2, :3] + 5.0 * xi[:, :3] ** 2
    ang = -150.0 * xi[:, :3] + 200.0 * D[:, :3, 3][:, [1, 0, 2]]
    y = np.concatenate([lin, ang], 1)
    R = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    return SampleSet(t, D, y, y.copy(), R, np.zeros(n, dtype=np.int64), ("synthetic",))


def _random_model(hidden: int = 16, depth: int = 2, dtype=torch.float64, seed: int = 0) -> DeformationForceNet:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    m = DeformationForceNet(
        Architecture(hidden=hidden, depth=depth),
        input_mean=rng.normal(0, 0.1, 9),
        input_std=rng.uniform(0.05, 0.3, 9),
        output_mean=rng.normal(0, 1, 6),
        output_std=rng.uniform(1, 5, 6),
    ).to(dtype)
    m.meta = {"rig": {"fingerprint": "abc123"}, "recordings": ["r1", "r2"], "metrics": {"x": 1.0}}
    return m


def _random_D(n: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xi = rng.normal(0, 1, (n, 6)) * np.array([0.2, 0.2, 0.2, 0.02, 0.02, 0.02])
    return se3_exp(xi)


# ---------------------------------------------------------------- model


def test_forward_shapes_and_predict_types():
    m = _random_model()
    D = _random_D(5)
    y_np = m.predict(D)
    assert isinstance(y_np, np.ndarray) and y_np.shape == (5, 6) and y_np.dtype == np.float64
    y_t = m.predict(torch.tensor(D))
    assert isinstance(y_t, torch.Tensor) and y_t.shape == (5, 6)
    np.testing.assert_allclose(y_np, y_t.detach().numpy(), rtol=0, atol=1e-12)
    assert m.predict(D[0]).shape == (6,)


def test_jacobian_matches_finite_differences_and_vmap():
    m = _random_model()
    D0 = torch.tensor(_random_D(3))
    J = torch.func.vmap(torch.func.jacrev(m))(D0)  # (3, 6, 4, 4)
    assert J.shape == (3, 6, 4, 4)
    eps = 1e-6
    J_fd = torch.zeros_like(J)
    for a in range(4):
        for b in range(4):
            dD = torch.zeros_like(D0)
            dD[:, a, b] = eps
            J_fd[..., a, b] = (m(D0 + dD) - m(D0 - dD)) / (2 * eps)
    torch.testing.assert_close(J, J_fd, rtol=1e-6, atol=1e-6)
    # autograd through predict on a torch input
    Dg = D0.clone().requires_grad_(True)
    m.predict(Dg).sum().backward()
    torch.testing.assert_close(Dg.grad, J.sum(1))


def _input_mean_deflection(model: DeformationForceNet) -> np.ndarray:
    """The deformation at the mean training input, written out: Gram-Schmidt of the mean rot6d columns."""
    m = model.input_mean.detach().cpu().numpy().astype(float)[:9]
    x = m[3:6] / np.linalg.norm(m[3:6])
    y = m[6:9] - x * (x @ m[6:9])
    y /= np.linalg.norm(y)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, np.cross(x, y)], 1)
    T[:3, 3] = m[:3]
    return T


def test_network_implements_the_spring_model_protocol():
    from springgraph.constants import GRAVITY
    from springgraph.models import SpringModel, nominal_deflection

    m = _random_model()
    assert isinstance(m, SpringModel)
    assert m.gravity == GRAVITY and m.dtype == torch.float64 and not m.uses_deformation_rate
    np.testing.assert_array_equal(m.nominal_deflection(), _input_mean_deflection(m))
    np.testing.assert_array_equal(nominal_deflection(m), _input_mean_deflection(m))


# ---------------------------------------------------------------- model file


def test_save_load_round_trip_exact(tmp_path):
    m = _random_model()
    p = save_model(m, tmp_path / "m.pt")
    m2 = load_model(p)
    for (k1, v1), (k2, v2) in zip(m.state_dict().items(), m2.state_dict().items()):
        assert k1 == k2 and v1.dtype == v2.dtype and torch.equal(v1, v2)
    D = _random_D(7)
    np.testing.assert_array_equal(m.predict(D), m2.predict(D))
    assert m2.meta["rig"]["fingerprint"] == "abc123" and m2.meta["recordings"] == ["r1", "r2"]
    assert m2.architecture == m.architecture and m2.target_frame == "camera"
    torch.load(p, weights_only=True)  # plain content only
    assert load_model(p, expected_rig_fingerprint="abc123", dtype=torch.float32).dtype == torch.float32


def _write(tmp_path, content, name="bad.pt"):
    p = tmp_path / name
    torch.save(content, p)
    return p


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda c: c.update(format_version=FORMAT_VERSION + 1), "format version"),
        (lambda c: c.update(format="something-else"), "is not a springgraph model file"),
        (lambda c: c["weights"].update({"0.weight": torch.zeros(3, 3, dtype=torch.float64)}), "shape"),
        (lambda c: c["normalisation"].update(input_std=torch.ones(4, dtype=torch.float64)), "input_std"),
        (lambda c: c["architecture"].update(hidden=32), "shape"),
        (lambda c: c["weights"].pop("0.bias"), "weight names"),
        (lambda c: c.pop("normalisation"), "lacks fields"),
    ],
)
def test_bad_model_files_fail_clearly(tmp_path, mutate, match):
    content = model_to_dict(_random_model())
    content = copy.deepcopy(content)
    mutate(content)
    with pytest.raises(ModelFileError, match=match):
        load_model(_write(tmp_path, content))


def test_corrupt_and_foreign_files(tmp_path):
    good = save_model(_random_model(), tmp_path / "good.pt")
    raw = good.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(raw[: len(raw) // 2])
    (tmp_path / "garbage.pt").write_bytes(b"not a model at all" * 10)
    flipped = bytearray(raw)
    flipped[len(raw) // 2 : len(raw) // 2 + 64] = b"\x00" * 64
    (tmp_path / "flipped.pt").write_bytes(bytes(flipped))
    for name in ("trunc.pt", "garbage.pt", "flipped.pt", "missing.pt"):
        with pytest.raises(ModelFileError, match=name):
            load_model(tmp_path / name)
    with pytest.raises(ModelFileError, match="is not a springgraph model file"):
        load_model(_write(tmp_path, [1, 2, 3], "list.pt"))


def test_rig_mismatch(tmp_path):
    p = save_model(_random_model(), tmp_path / "m.pt")
    with pytest.raises(ModelFileError, match="trained for rig abc123"):
        load_model(p, expected_rig_fingerprint="ffff0000")


# ---------------------------------------------------------------- training loop


def test_small_model_beats_constant_predictor():
    s = _synthetic_samples()
    sp = split_blocks(s, block_s=5.0, seed=0)
    train, val, test = s.subset(sp.train), s.subset(sp.val), s.subset(sp.test)
    assert len(test) > 300 and not set(sp.train) & set(sp.test)
    res = train_model(train, val, Architecture(hidden=32, depth=2),
                      OptimConfig(max_epochs=60, max_time_s=8.0, batch_size=256, lr=3e-3, threads=1), seed=0)
    model_err = error_table(res.model, test)
    const_err = constant_error_table(train, test)
    for part in ("linear", "angular"):
        for ax in "xyz":
            assert model_err[part][ax]["mean"] < 0.2 * const_err[part][ax]["mean"], (part, ax)


def test_training_is_seeded():
    s = _synthetic_samples(1500)
    sp = split_blocks(s, block_s=3.0, seed=0)
    kw = dict(architecture=Architecture(hidden=8, depth=1), optim=OptimConfig(max_epochs=3, threads=1), seed=3)
    a = train_model(s.subset(sp.train), s.subset(sp.val), **kw).model
    b = train_model(s.subset(sp.train), s.subset(sp.val), **kw).model
    for v1, v2 in zip(a.state_dict().values(), b.state_dict().values()):
        assert torch.equal(v1, v2)


def test_block_split_has_guards_and_no_overlap():
    s = _synthetic_samples(4800)
    sp = split_blocks(s, block_s=4.0, guard_s=0.2, seed=1)
    lab = np.full(len(s), -1)
    lab[sp.train], lab[sp.val], lab[sp.test] = 0, 1, 2
    kept = lab >= 0
    # wherever the split label changes between kept samples there is a gap of >= 2 guard
    t, l = s.t[kept], lab[kept]
    change = np.nonzero(np.diff(l) != 0)[0]
    assert len(change) > 0 and np.all(t[change + 1] - t[change] >= 0.4 - 1e-9)


# ---------------------------------------------------------------- dataset on simulated data


def test_dataset_targets_match_simulator_truth(sim_recording):
    from springgraph.training.config import DatasetConfig
    from springgraph.recording import load_recording
    from springgraph.training.dataset import recording_samples

    path, rig, _ = sim_recording
    rec = load_recording(path)
    assert rec.rig_fingerprint == rig.fingerprint()
    # noise-free poses: the only error is the spline's differentiation error, which falls with the knot spacing
    errs = {}
    for h in (0.02, 0.01):
        s = recording_samples(rec, DatasetConfig(knot_spacing_s=h, sample_rate_hz=120, trim_s=0.25, fit_max_nfev=3))
        assert s.y_true_c is not None and s.D_true is not None and len(s) > 500
        err = np.abs(s.y_c - s.y_true_c)
        scale = np.abs(s.y_true_c).mean(0)
        errs[h] = err.mean(0)
        np.testing.assert_allclose(s.D, s.D_true, atol=2e-3)
        # direct (world) targets are the same vectors rotated by R_w_c
        np.testing.assert_allclose(np.einsum("nij,nj->ni", s.R_w_c, s.y_c[:, :3]), s.y_w[:, :3], atol=1e-9)
    assert np.all(errs[0.01] < 0.05 * scale), (errs[0.01], scale)
    assert np.all(errs[0.01] < errs[0.02] + 1e-6)


def test_train_cli_writes_model_and_metrics(sim_recording, tmp_path):
    import json

    from springgraph.cli.main import main

    path, rig, _ = sim_recording
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text("model: {hidden: 16, depth: 1}\nsplit: {block_s: 1.5}\noptim: {max_epochs: 3}\n")
    out = tmp_path / "out" / "model.pt"
    assert main(["train", str(path), "--out", str(out), "--config", str(cfg), "--no-progress"]) == 0
    m = load_model(out, expected_rig_fingerprint=rig.fingerprint())
    metrics = json.loads((out.parent / "metrics.json").read_text())
    lin = metrics["variants"]["normalised"]["test"]["truth"]["linear"]["x"]
    assert set(lin) == {"mean", "median", "std"} and m.meta["recordings"] == ["rec_D"]
    assert main(["train", str(path / "missing"), "--out", str(tmp_path / "x.pt"), "--no-progress"]) == 2
    assert not (tmp_path / "x.pt").exists()


def test_shipped_default_model_loads_for_the_default_rig():
    from springgraph.rig import load_rig
    from springgraph.training import default_model_path, load_default_model

    if not default_model_path().is_file():
        pytest.skip("default model not built")
    m = load_default_model(expected_rig_fingerprint=load_rig().fingerprint(), dtype=torch.float64)
    assert m.target_frame == "camera" and m.dtype == torch.float64
    assert default_model_path().stat().st_size < 3_000_000
    # the shipped metrics are the seed-table layout
    t = m.meta["metrics"]["variants"]["normalised"]["test"]["targets"]
    assert all(t[p][a]["mean"] > 0 for p in ("linear", "angular") for a in "xyz")
    # the model file's inputs ("D" or the damping-aware "D+rate") are the ones it was trained with
    assert m.meta["metrics"]["config"]["model"].get("inputs", "D") == m.inputs
    if m.uses_deformation_rate:
        D = np.tile(np.eye(4), (3, 1, 1))
        assert m.predict(D, np.zeros((3, 6))).shape == (3, 6)
    from springgraph.models import SpringModel

    assert isinstance(m, SpringModel) and m.gravity == pytest.approx(9.81, abs=0.05)
    np.testing.assert_array_equal(m.nominal_deflection(), _input_mean_deflection(m))


def test_train_config_errors_name_the_file_and_key(tmp_path):
    from springgraph.errors import ConfigError
    from springgraph.training.config import SplitMode, WeightDtype, load_config

    cfg = tmp_path / "bad.yaml"
    for text, key in (("split: {mode: random}\n", "split.mode"), ("optim: {dtype: float16}\n", "optim.dtype"),
                      ("target_frame: body\n", "target_frame"), ("dataset: {knot_spacing_s: 0}\n", "knot_spacing_s"),
                      ("model: {width: 3}\n", "width"), ("optim: {lr: fast}\n", "optim.lr")):
        cfg.write_text(text)
        with pytest.raises(ConfigError, match=str(cfg)) as err:
            load_config(cfg)
        assert key in str(err.value), (text, str(err.value))
    cfg.write_text("split: {mode: recording}\noptim: {dtype: float64}\n")
    good = load_config(cfg)
    assert good.split.mode is SplitMode.RECORDING and good.optim.dtype is WeightDtype.FLOAT64
