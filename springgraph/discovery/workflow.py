"""The model-discrepancy loop: name -> add -> refit jointly -> score held out -> repeat.

1. Fit the base grey-box model (the rig with its own effects) on the training
   recordings; build the output metric (:func:`greybox.make_metric`).
2. For every candidate effect not in the model: joint refit on train (chord
   screening, then a full refit when it helps), held-out loss on test.
3. Gates (:mod:`.gates`): bootstrap lower bound of the held-out improvement > 0
   (and above ``min_rel_improvement``), BIC drop, CI excluding zero.
4. Of the passing candidates take the largest held-out improvement. Any other
   passing candidate that is not significantly worse on held-out data and does
   not pass again on top of the best one is confounded with it: the group is
   reported as ambiguous (the best is kept provisionally in the working model so
   the search can go on, but it is neither named nor written to the rig file).
   A candidate that is not confounded must also pass the stability gate
   (:mod:`.stability`: accepted with overlapping CIs on disjoint training subsets,
   every held-out recording improved); if it does not, the next passing candidate is tried.
5. Repeat until nothing passes (or ``max_steps``).
6. Model-form check (:mod:`.modelform`): the held-out residual of the final model against its
   measurement-noise model; ``unexplained`` when structure is left that no accepted effect explains.
   Then (only when unexplained) a sparse residual regression on deformation features
   (:mod:`.fallback`), fitted on train, says how much of the held-out gap is left to a learned term.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import stats as _st

from springgraph.discovery import stats
from springgraph.discovery.data import KinematicsConfig, RecordingKinematics, load_kinematics, prepare_recording
from springgraph.discovery.effects import DEFAULT_LIBRARY, spec
from springgraph.discovery.fallback import FallbackConfig, FallbackResult, fit_fallback
from springgraph.discovery.gates import GateConfig, GateResult, evaluate_gates, significantly_better
from springgraph.discovery.greybox import GreyBoxModel, Metric, make_metric, sample_loss, stack
from springgraph.discovery.identify import Fit, bic_of, fit_extended, fit_full
from springgraph.discovery.modelform import ModelFormConfig, ModelFormResult, check_model_form
from springgraph.discovery.stability import StabilityConfig, check_stability
from springgraph.errors import ConfigError, SpringgraphError
from springgraph.progress import Progress, as_progress, progress_bar
from springgraph.rig import Rig


@dataclass(frozen=True)
class WorkflowConfig:
    """Knobs of the loop. ``screen_gain``: relative train-loss drop after the chord refit above which a
    candidate gets a full joint refit (``full_iter`` LM iterations). ``sys_cutoff_factor``: the accepted
    model is refit with the comparison band's edge scaled by this factor; the parameter change is
    added in quadrature to the statistical sigma of the reported CI (band systematics; 0 disables).
    ``sys_knot_factors``: the accepted model is also refit on the training recordings re-differentiated
    with the spline knot spacing scaled by each factor; the largest parameter change is added in
    quadrature too (differentiation systematics; empty disables). The reported CI uses the Student-t
    quantile with ``G - 1`` degrees of freedom, ``G`` the number of time blocks of the sandwich."""

    kinematics: KinematicsConfig = field(default_factory=KinematicsConfig)
    gates: GateConfig = field(default_factory=GateConfig)
    model_form: ModelFormConfig = field(default_factory=ModelFormConfig)
    stability: StabilityConfig = field(default_factory=StabilityConfig)
    fallback: FallbackConfig = field(default_factory=FallbackConfig)
    library: tuple[str, ...] = DEFAULT_LIBRARY
    max_steps: int = 4
    sys_cutoff_factor: float = 0.5
    sys_knot_factors: tuple[float, ...] = (0.75, 1.5)
    screen_gain: float = 0.01
    full_iter: int = 5
    base_iter: int = 4

    def __post_init__(self) -> None:
        for e in self.library:
            try:
                spec(e)
            except ConfigError as exc:
                raise ConfigError(f"library: {exc}") from None


@dataclass
class Candidate:
    """One candidate effect scored against the current model."""

    effect: str
    fit: Fit
    heldout: list[np.ndarray]
    loss: list[np.ndarray]
    gate: GateResult
    values: dict
    f_rms_after: float

    def to_dict(self) -> dict:
        v = self.values[self.effect]
        return {"effect": self.effect, "value": v["value"], "sigma": v["sigma"], **self.gate.to_dict(),
                "heldout_f_rms_after": self.f_rms_after}


@dataclass
class Step:
    """An accepted (or provisionally kept, ambiguous) effect: ``params``/``ci`` when it was added,
    ``final_params``/``final_ci`` from the final joint fit of all accepted effects."""

    effect: str
    params: dict
    ci: dict
    heldout_rms_before: float
    heldout_rms_after: float
    delta_bic: float
    bootstrap_lb: float
    rel_improvement: float
    ambiguous_with: list[str] = field(default_factory=list)
    final_params: dict = field(default_factory=dict)
    final_ci: dict = field(default_factory=dict)
    stability: dict | None = None

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class DiscoveryResult:
    """Outcome: ``named`` effects, ``ambiguous`` groups, ``steps``, held-out ``gap`` (specific-force RMS, m/s^2)."""

    named: list[str]
    ambiguous: list[list[str]]
    steps: list[Step]
    gap: dict
    rounds: list[list[dict]]
    base_fit: Fit
    final_fit: Fit
    metric: Metric
    train: list[RecordingKinematics]
    test: list[RecordingKinematics]
    rig_in: Rig
    rig_out: Rig
    config: WorkflowConfig
    history: list[Fit] = field(default_factory=list)
    model_form: ModelFormResult | None = None
    warnings: list[str] = field(default_factory=list)
    fallback: FallbackResult | None = None

    @property
    def unexplained(self) -> bool | None:
        """True when the model-form check found structure left in the held-out residual (:mod:`.modelform`);
        None when the check could not run (see ``warnings``)."""
        return None if self.model_form is None else bool(self.model_form.unexplained)

    def to_dict(self) -> dict:
        return {
            "named": list(self.named),
            "unexplained": self.unexplained,
            "model_form": self.model_form.to_dict() if self.model_form is not None else None,
            "fallback": self.fallback.to_dict() if self.fallback is not None else None,
            "ambiguous": [list(g) for g in self.ambiguous],
            "steps": [s.to_dict() for s in self.steps],
            "gap": dict(self.gap),
            "rounds": self.rounds,
        }


def f_rms(metric: Metric, residuals: Sequence[np.ndarray]) -> float:
    """Held-out RMS of the specific-force residual (m/s^2), lateral spring-force noise subspace removed."""
    R = metric.project(np.concatenate(list(residuals), axis=0))
    return float(np.sqrt(np.mean(R[:, :3] ** 2)))


_REKNOT_CACHE: dict = {}


def _reknotted(rec: RecordingKinematics, factor: float, g_w: np.ndarray) -> RecordingKinematics:
    """``rec`` re-differentiated with the spline knot spacing scaled by ``factor`` (cached per recording)."""
    key = (id(rec), float(factor))
    hit = _REKNOT_CACHE.get(key)
    if hit is not None and hit[0] is rec:
        return hit[1]
    if len(_REKNOT_CACHE) > 64:
        _REKNOT_CACHE.clear()
    cfg = replace(rec.cfg, knot_dt=rec.cfg.knot_dt * factor)
    out = prepare_recording(rec.base_traj, rec.camera_traj, g_w, cfg, name=rec.name)
    _REKNOT_CACHE[key] = (rec, out)
    return out


def systematic_shift(fit: Fit, train: Sequence[RecordingKinematics], cfg: WorkflowConfig) -> np.ndarray:
    """Systematic sigma per parameter from refits under other processing choices (same metric).

    ``sqrt(d_band^2 + d_knot^2)``: ``d_band = |x(band edge * sys_cutoff_factor) - x|`` and
    ``d_knot = max_f |x(knot_dt * f) - x|`` over ``sys_knot_factors``. Two independent
    sources added in quadrature; each source's shift is one draw of that systematic.
    """
    total = np.zeros(len(fit.x))
    if cfg.sys_cutoff_factor:
        alt = [r.with_cutoff(r.cfg.cutoff_hz * cfg.sys_cutoff_factor) for r in train]
        f2 = fit_full(fit.model, alt, fit.L, fit.x, n_iter=3, block_s=cfg.gates.block_s)
        total += (f2.x - fit.x) ** 2
    knot = np.zeros(len(fit.x))
    for fac in cfg.sys_knot_factors:
        alt = [_reknotted(r, fac, fit.model.rig.g_w) for r in train]
        f2 = fit_full(fit.model, alt, fit.L, fit.x, n_iter=3, block_s=cfg.gates.block_s)
        knot = np.maximum(knot, np.abs(f2.x - fit.x))
    return np.sqrt(total + knot**2)


def _params_ci(model: GreyBoxModel, fit: Fit, effect: str, z: float, sys: np.ndarray | None = None) -> tuple[dict, dict]:
    cov = fit.cov if sys is None else fit.cov + np.diag(sys**2)
    v = model.effect_values(fit.x, cov)[effect]
    val, sig = np.atleast_1d(v["value"]), np.atleast_1d(v["sigma"])
    names = spec(effect).params if effect != "damping" else ("zeta",)
    if effect == "com_offset":
        names = ("r_x", "r_y", "r_z")
    params = {n: float(a) for n, a in zip(names, val)}
    ci = {n: [float(a - z * s), float(a + z * s)] for n, a, s in zip(names, val, sig)}
    return params, ci


def _round_entry(entries: list[dict], effect: str) -> dict:
    """The round's candidate entry of ``effect``."""
    return next(e for e in entries if e["effect"] == effect)


class _Scorer:
    def __init__(self, train, test, metric: Metric, cfg: WorkflowConfig, n_eff: float):
        self.train, self.test, self.metric, self.cfg, self.n_eff = train, test, metric, cfg, n_eff
        self.fs = train[0].fs

    def heldout(self, fit: Fit):
        h = fit.model.residuals(self.test, fit.x)
        return h, sample_loss(h, self.metric.L)

    def candidate(self, current: Fit, cur_loss, effect: str) -> Candidate:
        cfg = self.cfg
        fc = fit_extended(current, effect, self.train, n_iter=3, block_s=cfg.gates.block_s)
        if 1.0 - fc.rss / current.rss > cfg.screen_gain:
            fc = fit_full(fc.model, self.train, self.metric.L, fc.x, n_iter=cfg.full_iter, block_s=cfg.gates.block_s)
        h, loss = self.heldout(fc)
        sl = fc.model.effect_slice(effect)
        gate = evaluate_gates(cur_loss, loss, bic_of(current, self.n_eff), bic_of(fc, self.n_eff),
                              fc.x[sl], fc.cov[sl, sl], self.fs, cfg.gates)
        return Candidate(effect, fc, h, loss, gate, fc.model.effect_values(fc.x, fc.cov), f_rms(self.metric, h))


def discover(train: Sequence[RecordingKinematics], test: Sequence[RecordingKinematics], rig: Rig,
             cfg: WorkflowConfig | None = None, progress: Progress | bool | None = None) -> DiscoveryResult:
    """Run the workflow on prepared recordings (:func:`data.prepare_recording`) starting from ``rig``;
    ``progress``: the base fit and each round's candidates (:mod:`springgraph.progress`; default silent)."""
    cfg = cfg or WorkflowConfig()
    progress = as_progress(progress)
    train, test = list(train), list(test)
    model = GreyBoxModel(rig)
    with progress.stage("discover: base model fit"):
        metric = make_metric(model)
        f0 = fit_full(model, train, metric.L, n_iter=cfg.base_iter, block_s=cfg.gates.block_s)
        metric = make_metric(model, f0.train)
        f0 = fit_full(model, train, metric.L, f0.x, n_iter=cfg.base_iter, block_s=cfg.gates.block_s)
    n_eff = sum(stats.effective_n(r @ metric.L) for r in f0.train)
    sc = _Scorer(train, test, metric, cfg, n_eff)
    current = f0
    cur_h, cur_loss = sc.heldout(current)
    gap_before = f_rms(metric, cur_h)
    named: list[str] = []
    ambiguous: list[list[str]] = []
    steps: list[Step] = []
    rounds: list[list[dict]] = []
    excluded: set[str] = set()
    history = [f0]
    n_blocks = sum(int(np.ceil(r.mask.sum() / max(1, round(cfg.gates.block_s * r.fs)))) for r in train)
    z = float(_st.t.ppf(1.0 - cfg.gates.alpha / 2.0, max(1, n_blocks - 1)))  # cluster-robust CI: t(G - 1)
    for k in range(cfg.max_steps):
        cands = [e for e in cfg.library if e not in current.model.effects and e not in excluded]
        scored = [sc.candidate(current, cur_loss, e)
                  for e in progress.iterate(cands, f"discover: round {k + 1}, candidate effects", unit="effect")]
        rounds.append([c.to_dict() for c in scored])
        passing = sorted((c for c in scored if c.gate.passed), key=lambda c: -c.gate.rel_improvement)
        chosen = None
        unstable: set[str] = set()
        for best in passing:  # the best passing candidate that is confounded (ambiguous) or stable
            group = [best.effect]
            for c in passing:
                if c is best or c.effect in unstable or significantly_better(best.loss, c.loss, sc.fs, cfg.gates):
                    continue
                on_top = sc.candidate(best.fit, best.loss, c.effect)
                if not on_top.gate.passed:
                    group.append(c.effect)
            stab = None
            sys_best = systematic_shift(best.fit, train, cfg)
            if len(group) == 1 and cfg.stability.enabled:
                sl = best.fit.model.effect_slice(best.effect)
                stab = check_stability(current, best.fit, best.effect, train, test, cur_loss, best.loss,
                                       cfg.gates, cfg.stability, z, sys_best[sl])
                _round_entry(rounds[-1], best.effect)["stability"] = stab.to_dict()
                if not stab.passed:
                    unstable.add(best.effect)
                    continue
            chosen = (best, group, stab, sys_best)
            break
        if chosen is None:
            break
        best, group, stab, sys_best = chosen
        params, ci = _params_ci(best.fit.model, best.fit, best.effect, z, sys_best)
        step = Step(best.effect, params, ci, f_rms(metric, cur_h), best.f_rms_after, best.gate.delta_bic,
                    best.gate.bootstrap_lb, best.gate.rel_improvement, [g for g in group if g != best.effect],
                    stability=stab.to_dict() if stab is not None else None)
        steps.append(step)
        if len(group) > 1:
            ambiguous.append(sorted(group))
            excluded.update(group)
        else:
            named.append(best.effect)
        current, cur_h, cur_loss = best.fit, best.heldout, best.loss
        history.append(current)
    if steps:  # every accepted effect's parameter from the final joint fit (later effects can shift earlier ones)
        with progress.stage("discover: final parameters"):
            sys_final = systematic_shift(current, train, cfg)
        for st in steps:
            st.final_params, st.final_ci = _params_ci(current.model, current, st.effect, z, sys_final)
    rig_out = current.model.to_rig(current.x, only=named)
    gap = {"before": gap_before, "after": f_rms(metric, cur_h)}
    warnings: list[str] = []
    form = None
    with progress.stage("discover: model-form check"):
        try:  # the analysis above stands whatever happens here
            form = check_model_form(f0.model, f0.x, current.model, current.x, metric, test, rig.g_w, cfg.model_form)
        except (SpringgraphError, ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
            warnings.append(f"model-form check failed ({type(exc).__name__}: {exc}); unexplained is not known")
    fallback = None
    if form is not None and form.unexplained and cfg.fallback.enabled:
        with progress.stage("discover: nonparametric residual model"):
            try:
                fallback = fit_fallback([metric.project(r) for r in current.train], [metric.project(r) for r in cur_h],
                                        train, test, current.model.physics(current.x).time_offset,
                                        form.noise_floor_f_rms**2, cfg.fallback)
            except (SpringgraphError, ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
                warnings.append(f"nonparametric residual model failed ({type(exc).__name__}: {exc})")
    return DiscoveryResult(named, ambiguous, steps, gap, rounds, f0, current, metric, train, test, rig, rig_out, cfg,
                           history, form, warnings, fallback)


def discover_dirs(
    train_dirs: Sequence[str | os.PathLike], test_dirs: Sequence[str | os.PathLike], rig: Rig,
    cfg: WorkflowConfig | None = None, progress: Progress | bool | None = None,
) -> DiscoveryResult:
    """:func:`discover` on recording folders (``base.tum`` + ``camera.tum`` each)."""
    cfg = cfg or WorkflowConfig()
    progress = as_progress(progress)
    dirs = [(d, True) for d in train_dirs] + [(d, False) for d in test_dirs]
    loaded = [(load_kinematics(d, rig.g_w, cfg.kinematics), is_train)
              for d, is_train in progress_bar(dirs, desc="discover: load recordings", unit="rec", progress=progress)]
    train = [r for r, is_train in loaded if is_train]
    test = [r for r, is_train in loaded if not is_train]
    return discover(train, test, rig, cfg, progress)


def whitened_train(result: DiscoveryResult) -> np.ndarray:
    """Whitened training residual vector of the final fit (for diagnostics)."""
    return stack(result.final_fit.train, result.metric.L)
