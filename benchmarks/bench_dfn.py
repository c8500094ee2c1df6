"""DFN timing: one batched forward + Jacobian dN/dD of 8000 samples (target < 0.5 s), and training time.

    python benchmarks/bench_dfn.py [--model springgraph/data/dfn_default.pt] [--threads 2]

The Jacobian is the one the estimator takes: ``torch.func.vmap(torch.func.jacrev(model))``
on (8000, 4, 4) float64 poses -> (8000, 6, 4, 4); for a damping-aware
(``"D+rate"``) model also ``dN/dxi_D`` (8000, 6, 6), from
``jacrev(model, argnums=(0, 1))`` with rates ``xi_D`` (8000, 6) drawn around the
model's training statistics. Training time is read from the model's metrics
(the run that produced it).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from springgraph.lie import se3_exp
from springgraph.training import DeformationForceNet, default_model_path, load_model


def bench_jacobian(model: DeformationForceNet, n: int = 8000, repeats: int = 3) -> float:
    rng = np.random.default_rng(0)
    xi = rng.normal(0, 1, (n, 6)) * np.array([0.1, 0.1, 0.1, 0.01, 0.01, 0.01])
    D = torch.tensor(se3_exp(xi) @ model.nominal_deflection(), dtype=torch.float64)
    if model.uses_deformation_rate:
        m = model.input_mean.detach().double().numpy()[9:15]
        s = model.input_std.detach().double().numpy()[9:15]
        rate = torch.tensor(m + s * rng.normal(0, 1, (n, 6)), dtype=torch.float64)
        args = (D, rate)
        f = torch.func.vmap(torch.func.jacrev(model, argnums=(0, 1)))
    else:
        args = (D,)
        f = torch.func.vmap(torch.func.jacrev(model))
    f(*(a[:16] for a in args))  # warm-up
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        y = model(*args)
        J = f(*args)
        best = min(best, time.perf_counter() - t0)
    J_D = J[0] if isinstance(J, tuple) else J
    assert y.shape == (n, 6) and J_D.shape == (n, 6, 4, 4)
    if isinstance(J, tuple):
        assert J[1].shape == (n, 6, 6)
    return best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default=str(default_model_path()))
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model = load_model(args.model, dtype=torch.float64)
    t = bench_jacobian(model)
    arch = model.architecture
    wrt = "dN/dD and dN/dxi_D" if model.uses_deformation_rate else "dN/dD"
    print(f"forward + vmap(jacrev) Jacobian ({wrt}), 8000 samples, float64, "
          f"MLP {arch.n_in}-{arch.hidden}x{arch.depth}-6 (inputs {arch.inputs}), {args.threads} threads: {t:.3f} s")
    timing = (model.meta.get("metrics") or {}).get("timing_s")
    if timing:
        print(f"training time of this model (recorded): dataset {timing['dataset']:.1f} s, total {timing['total']:.1f} s")


if __name__ == "__main__":
    main()
