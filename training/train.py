"""Training loop of the DFN on sample arrays, and error statistics in the seed's table layout.

``train_model`` fits a :class:`DeformationForceNet` on a training :class:`SampleSet`
(MSE in standardised output space, Adam, plateau learning-rate decay, early
stopping on the validation loss, best weights restored, seeded).
``error_table`` gives per-axis mean/median/std of absolute errors in the
camera frame (linear m/s^2, angular rad/s^2); world-frame (direct) models are
rotated into the camera frame with the true ``R_w_c`` first. Damping-aware
(``inputs == "D+rate"``) models are fed the samples' ``xi_D`` along with ``D``.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from springgraph.progress import Progress, progress_bar
from springgraph.training.config import OptimConfig, WeightDtype
from springgraph.training.model import Architecture, DeformationForceNet, TargetFrame, input_features_np
from springgraph.training.samples import SampleSet

AXES = ("x", "y", "z")


@dataclass
class TrainResult:
    """The trained model (best validation epoch) and the loss history."""

    model: DeformationForceNet
    history: list[dict] = field(default_factory=list)
    best_epoch: int = 0
    best_val_loss: float = float("inf")
    time_s: float = 0.0
    stop_reason: str = ""


def _std(x: np.ndarray, floor: float) -> np.ndarray:
    s = x.std(0)
    return np.maximum(s, floor + 1e-3 * s.max())


def sample_features(samples: SampleSet, architecture: Architecture) -> np.ndarray:
    """Un-standardised network features of ``samples`` for ``architecture.inputs`` (N, n_in)."""
    if architecture.uses_deformation_rate and samples.xi_D is None:
        raise ValueError("a 'D+rate' spring model needs the deformation rate xi_D of the samples (SampleSet.xi_D is None)")
    return input_features_np(samples.D, samples.xi_D, architecture.inputs)


def build_model(
    train: SampleSet, architecture: Architecture, target_frame: TargetFrame | str, dtype: torch.dtype, seed: int
) -> DeformationForceNet:
    """A fresh model with normalisation statistics of ``train`` (seeded initialisation)."""
    torch.manual_seed(seed)
    feats = sample_features(train, architecture)
    y = train.targets(target_frame)
    model = DeformationForceNet(
        architecture,
        input_mean=feats.mean(0),
        input_std=_std(feats, 1e-6),
        output_mean=y.mean(0),
        output_std=_std(y, 1e-6),
        target_frame=target_frame,
    )
    return model.to(dtype)


def train_model(
    train: SampleSet,
    val: SampleSet,
    architecture: Architecture | None = None,
    optim: OptimConfig | None = None,
    target_frame: TargetFrame | str = TargetFrame.CAMERA,
    seed: int = 0,
    progress: Progress | bool = False,
) -> TrainResult:
    """Fit a DFN on ``train``, early-stopping on ``val``; returns the best-validation model."""
    architecture = architecture or Architecture()
    optim = optim or OptimConfig()
    torch.set_num_threads(max(1, int(optim.threads)))
    dtype = torch.float64 if optim.dtype is WeightDtype.FLOAT64 else torch.float32
    model = build_model(train, architecture, target_frame, dtype, seed)

    def _arrays(s: SampleSet) -> tuple[torch.Tensor, torch.Tensor]:
        X = torch.as_tensor(sample_features(s, architecture), dtype=dtype)
        Y = torch.as_tensor(s.targets(target_frame), dtype=dtype)
        with torch.no_grad():
            X = (X - model.input_mean) / model.input_std
            Y = (Y - model.output_mean) / model.output_std
        return X, Y

    X_tr, Y_tr = _arrays(train)
    X_va, Y_va = _arrays(val)
    loss_fn = torch.nn.MSELoss() if optim.loss == "mse" else torch.nn.SmoothL1Loss(beta=1.0)
    opt = torch.optim.Adam(model.mlp.parameters(), lr=optim.lr, weight_decay=optim.weight_decay)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=optim.lr_factor, patience=optim.lr_patience)
    gen = torch.Generator().manual_seed(seed)
    result = TrainResult(model=model)
    best_state = copy.deepcopy(model.mlp.state_dict())
    since_best = 0
    t_start = time.perf_counter()
    bar = progress_bar(desc="train DFN", total=optim.max_epochs, unit="epoch", progress=progress)
    n = len(X_tr)
    bs = max(1, min(int(optim.batch_size), n))
    result.stop_reason = "max_epochs"
    for epoch in range(optim.max_epochs):
        model.train()
        perm = torch.randperm(n, generator=gen)
        total = 0.0
        for i in range(0, n - bs + 1 if n >= bs else 1, bs):
            b = perm[i : i + bs]
            opt.zero_grad(set_to_none=True)
            loss = loss_fn(model.mlp(X_tr[b]), Y_tr[b])
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(b)
        model.eval()
        with torch.no_grad():
            val_loss = float(loss_fn(model.mlp(X_va), Y_va)) if len(X_va) else total / n
        sched.step(val_loss)
        lr = opt.param_groups[0]["lr"]
        result.history.append({"epoch": epoch, "train_loss": total / n, "val_loss": val_loss, "lr": lr})
        if not np.isfinite(result.best_val_loss) or val_loss < result.best_val_loss * (1 - 1e-6):
            result.best_val_loss = val_loss
            result.best_epoch = epoch
            best_state = copy.deepcopy(model.mlp.state_dict())
            since_best = 0
        else:
            since_best += 1
        bar.update(1, f"train {total / n:.4f}, val {val_loss:.4f}, best {result.best_val_loss:.4f}, lr {lr:.1e}")
        if since_best >= optim.patience:
            result.stop_reason = "early_stopping"
            break
        if lr < optim.min_lr * (1 + 1e-9):
            result.stop_reason = "min_lr"
            break
        if time.perf_counter() - t_start > optim.max_time_s:
            result.stop_reason = "time_budget"
            break
    bar.close()
    model.mlp.load_state_dict(best_state)
    model.eval()
    result.time_s = time.perf_counter() - t_start
    return result


def predict_camera_frame(model: DeformationForceNet, samples: SampleSet, batch: int = 65536) -> np.ndarray:
    """Predictions as ``[f_c; alpha_c]`` (N, 6); world-frame models rotated with the true ``R_w_c``.

    ``"D+rate"`` models get ``samples.xi_D`` (``ValueError`` if it is None).
    """
    xi = None
    if model.uses_deformation_rate:
        if samples.xi_D is None:
            raise ValueError("a 'D+rate' spring model needs the deformation rate xi_D of the samples (SampleSet.xi_D is None)")
        xi = samples.xi_D
    parts = [
        model.predict(samples.D[i : i + batch], None if xi is None else xi[i : i + batch])
        for i in range(0, len(samples), batch)
    ]
    y = np.concatenate(parts) if parts else np.zeros((0, 6))
    return model.to_camera_frame(y, samples.R_w_c)


def axis_stats(err_abs: np.ndarray) -> dict:
    """``{"linear": {"x": {mean, median, std}, ...}, "angular": {...}}`` of (N, 6) absolute errors."""
    out: dict = {}
    for part, off in (("linear", 0), ("angular", 3)):
        out[part] = {
            ax: {
                "mean": float(np.mean(err_abs[:, off + k])),
                "median": float(np.median(err_abs[:, off + k])),
                "std": float(np.std(err_abs[:, off + k])),
            }
            for k, ax in enumerate(AXES)
        }
    return out


def error_table(model: DeformationForceNet, samples: SampleSet, against: str = "targets") -> dict:
    """Per-axis absolute-error statistics of ``model`` on ``samples`` in the camera frame.

    ``against="targets"``: the spline-derived targets ``y_c`` (what real data
    offers); ``"truth"``: the simulator's exact ``y_true_c``.
    Units: linear m/s^2, angular rad/s^2.
    """
    ref = samples.y_c if against == "targets" else samples.y_true_c
    if ref is None:
        raise ValueError("samples carry no simulator truth")
    err = np.abs(predict_camera_frame(model, samples) - ref)
    table = axis_stats(err)
    table["n_samples"] = int(len(samples))
    return table


def constant_error_table(train: SampleSet, samples: SampleSet, against: str = "targets") -> dict:
    """The same statistics for the constant predictor (training mean of ``y_c``), a baseline."""
    ref = samples.y_c if against == "targets" else samples.y_true_c
    err = np.abs(ref - train.y_c.mean(0))
    table = axis_stats(err)
    table["n_samples"] = int(len(samples))
    return table


def markdown_table(rows: dict[str, dict], stat: str = "mean") -> str:
    """Seed-style table: one row per variant, columns linear x/y/z (m/s^2), angular x/y/z (rad/s^2)."""
    head = "| variant | lin x | lin y | lin z | ang x | ang y | ang z |\n|---|---|---|---|---|---|---|"
    lines = [head]
    for name, t in rows.items():
        vals = [t["linear"][a][stat] for a in AXES] + [t["angular"][a][stat] for a in AXES]
        lines.append(f"| {name} | " + " | ".join(f"{v:.3f}" for v in vals) + " |")
    return "\n".join(lines)
