"""Sample arrays ``(D, xi_D, y)`` of the spring model and their split into train/val/test."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from springgraph.training.model import TargetFrame


@dataclass(frozen=True)
class SampleSet:
    """Samples at times ``t`` (N,) s, from recordings ``names[recording[i]]``.

    ``D`` (N, 4, 4): ``T_w_b^-1 T_w_c``. ``y_c`` (N, 6): ``[f_c (m/s^2);
    alpha_c (rad/s^2)]``, camera frame. ``y_w`` (N, 6): ``[a_w - g_w; alpha_w]``,
    world frame. ``R_w_c`` (N, 3, 3). ``y_true_c`` (N, 6) or None: the
    simulator's exact ``[f_c; alpha_c]`` where the recording has truth;
    ``D_true`` (N, 4, 4) or None: the noise-free deformation there.
    ``xi_D`` (N, 6) or None: the deformation rate ``vee(D^-1 dD/dt) =
    [omega_D (rad/s); v_D (m/s)]`` from the same splines as ``D``
    (:mod:`springgraph.deformation`); ``xi_D_true`` (N, 6) or None: the
    noise-free rate where the truth allows it.
    """

    t: np.ndarray
    D: np.ndarray
    y_c: np.ndarray
    y_w: np.ndarray
    R_w_c: np.ndarray
    recording: np.ndarray
    names: tuple[str, ...] = ()
    y_true_c: np.ndarray | None = None
    D_true: np.ndarray | None = None
    xi_D: np.ndarray | None = None
    xi_D_true: np.ndarray | None = None
    info: tuple[dict, ...] = field(default=(), compare=False)

    def __len__(self) -> int:
        return len(self.t)

    def targets(self, frame: str) -> np.ndarray:
        """Regression targets for a model of ``target_frame == frame``."""
        return self.y_c if TargetFrame(frame) is TargetFrame.CAMERA else self.y_w

    def subset(self, idx: np.ndarray) -> "SampleSet":
        """Samples at an index array or boolean mask (names kept)."""
        return replace(
            self,
            t=self.t[idx],
            D=self.D[idx],
            y_c=self.y_c[idx],
            y_w=self.y_w[idx],
            R_w_c=self.R_w_c[idx],
            recording=self.recording[idx],
            y_true_c=None if self.y_true_c is None else self.y_true_c[idx],
            D_true=None if self.D_true is None else self.D_true[idx],
            xi_D=None if self.xi_D is None else self.xi_D[idx],
            xi_D_true=None if self.xi_D_true is None else self.xi_D_true[idx],
        )

    def of_recordings(self, names: list[str] | tuple[str, ...]) -> "SampleSet":
        """Samples of the named recordings."""
        ids = [self.names.index(n) for n in names]
        return self.subset(np.isin(self.recording, ids))

    @staticmethod
    def concatenate(sets: list["SampleSet"]) -> "SampleSet":
        """Join sets, renumbering recordings; truth and rates (``None`` fields) kept only if all sets have them."""
        names: list[str] = []
        info: list[dict] = []
        rec = []
        for s in sets:
            rec.append(s.recording + len(names))
            names += list(s.names)
            info += list(s.info) if s.info else [{} for _ in s.names]

        def _join(name: str) -> np.ndarray | None:
            if any(getattr(s, name) is None for s in sets):
                return None
            return np.concatenate([getattr(s, name) for s in sets])

        return SampleSet(
            t=np.concatenate([s.t for s in sets]),
            D=np.concatenate([s.D for s in sets]),
            y_c=np.concatenate([s.y_c for s in sets]),
            y_w=np.concatenate([s.y_w for s in sets]),
            R_w_c=np.concatenate([s.R_w_c for s in sets]),
            recording=np.concatenate(rec).astype(np.int64),
            names=tuple(names),
            y_true_c=_join("y_true_c"),
            D_true=_join("D_true"),
            xi_D=_join("xi_D"),
            xi_D_true=_join("xi_D_true"),
            info=tuple(info),
        )


@dataclass(frozen=True)
class Split:
    """Index arrays into one :class:`SampleSet`, plus a description for the metrics."""

    train: np.ndarray
    val: np.ndarray
    test: np.ndarray
    description: dict


def split_blocks(
    samples: SampleSet,
    block_s: float = 4.0,
    val_fraction: float = 0.15,
    test_fraction: float = 0.15,
    guard_s: float = 0.15,
    seed: int = 0,
) -> Split:
    """Cut every recording into contiguous blocks of ``block_s`` s and deal them to train/val/test.

    In each recording the blocks are dealt so that val and test blocks are
    spread over the recording (seeded). Samples within ``guard_s`` of a block
    boundary are dropped, so no spline support is shared between splits.
    """
    rng = np.random.default_rng(seed)
    labels = np.full(len(samples), -1, dtype=np.int64)  # 0 train, 1 val, 2 test
    for r in range(len(samples.names)):
        idx = np.nonzero(samples.recording == r)[0]
        if len(idx) == 0:
            continue
        t = samples.t[idx]
        rel = t - t[0]
        n_blocks = max(3, int(np.ceil((rel[-1] + 1e-9) / block_s)))
        edges = np.linspace(0.0, rel[-1] + 1e-9, n_blocks + 1)
        block = np.clip(np.searchsorted(edges, rel, side="right") - 1, 0, n_blocks - 1)
        n_test = max(1, int(round(test_fraction * n_blocks)))
        n_val = max(1, int(round(val_fraction * n_blocks)))
        order = rng.permutation(n_blocks)
        kind = np.zeros(n_blocks, dtype=np.int64)
        kind[order[:n_test]] = 2
        kind[order[n_test : n_test + n_val]] = 1
        lab = kind[block]
        # only guard boundaries between blocks of different kinds
        left_diff = np.r_[False, kind[1:] != kind[:-1]]
        right_diff = np.r_[kind[:-1] != kind[1:], False]
        near_left = (rel - edges[block]) < guard_s
        near_right = (edges[block + 1] - rel) < guard_s
        drop = (near_left & left_diff[block]) | (near_right & right_diff[block])
        lab = np.where(drop, -1, lab)
        labels[idx] = lab
    return Split(
        train=np.nonzero(labels == 0)[0],
        val=np.nonzero(labels == 1)[0],
        test=np.nonzero(labels == 2)[0],
        description={
            "mode": "blocks",
            "block_s": block_s,
            "val_fraction": val_fraction,
            "test_fraction": test_fraction,
            "guard_s": guard_s,
            "seed": seed,
        },
    )


def split_recordings(
    samples: SampleSet,
    val: list[str] | None = None,
    test: list[str] | None = None,
    val_fraction: float = 0.15,
    test_fraction: float = 0.15,
    seed: int = 0,
) -> Split:
    """Whole recordings per split: given by name, or drawn (seeded) by fraction."""
    names = list(samples.names)
    if test is None or val is None:
        if len(names) < 3:
            raise ValueError("split by recording needs at least 3 recordings; use split mode 'blocks'")
        order = [names[i] for i in np.random.default_rng(seed).permutation(len(names))]
        n_test = max(1, int(round(test_fraction * len(names))))
        n_val = max(1, int(round(val_fraction * len(names))))
        test = order[:n_test] if test is None else test
        rest = [n for n in order if n not in test]
        val = rest[:n_val] if val is None else val
    for n in list(val) + list(test):
        if n not in names:
            raise ValueError(f"unknown recording {n!r} in split")
    ids_val = [names.index(n) for n in val]
    ids_test = [names.index(n) for n in test]
    is_val = np.isin(samples.recording, ids_val)
    is_test = np.isin(samples.recording, ids_test)
    return Split(
        train=np.nonzero(~is_val & ~is_test)[0],
        val=np.nonzero(is_val)[0],
        test=np.nonzero(is_test)[0],
        description={"mode": "recording", "val": list(val), "test": list(test), "seed": seed},
    )
