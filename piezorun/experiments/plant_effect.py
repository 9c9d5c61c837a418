"""Closing the loop: the Table 4 scenarios on a stage with effects the paper's model lacks.

Each scenario runs on the nominal stage (the Table 4 run), on the stage with the effects with the
compensators of the nominal model ("before"), and with the compensators built on the model
augmented with the effects ("after"): each effect's compensator is its module's (effects/,
``compensator``; the board's kernels in control/effect_compensation.py), merged when there are
several. A stage with several effects is also run with each effect alone (its own compensator).

Two more runs keep the table from flattering: the augmented compensators on the stage *without*
the effects ("no harm": FAIL when worse than the nominal by more than NO_HARM_LIMIT), and "before"
with the online identification off, the board's estimates frozen at the nominal model's true values,
beside the nominal stage run the same way ("frozen"): the identification cannot absorb the effect
there. (Frozen at the declared 5 % start instead, FF+HC reads ~42 nm on either stage on ci_short and
the effect's share cannot be read off: with creep it reads lower than without.)

The augmented model's parameters are the truth plant's (an exact model of the effect) unless a
``diagnosis.json`` of `piezorun diagnose` supplies them (the fitted model of a measured run).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import pandas as pd

from .. import effects as fx
from ..config import Config, from_dict
from ..io.tables import write_table
from ..plant.truth_effects import as_list
from .runner import ERROR_SIGNALS, ScenarioResult, scenario_errors
from .scenarios import TABLE4, Scenario

NM = 1e9   # metres -> nanometres, the unit of the tables
EFFECT_NAMES = fx.names()
# the no-harm check (issue 23): an augmented compensator on the stage without its effect may cost at most
# 10 % of the nominal board's true RMS
NO_HARM_LIMIT = 1.1


class DiagnosisError(ValueError):
    """A diagnosis.json that cannot supply the augmented model (one line, with the file)."""


def effect_config(cfg: Config, name: str):
    """The closed-loop truth effect ``name``: the config's [plant_effect] / [[plant_effects]] of that
    name, else the [measurement.effect(s)] of the same name (the unit a recording came from, as the
    closed loop runs it: a delay in controller samples), else its module's typical parameters."""
    for e in cfg.truth_effects:
        if e.name == name:
            return e
    m = cfg.measurement
    if m is not None:
        for e in m.truth_effects:
            if e.name == name:
                return fx.closed_loop(e, cfg.daq.sample_rate_hz / m.sample_rate_hz)
    return fx.typical(name)


def with_plant_effect(cfg: Config, effect) -> Config:
    """``cfg`` with its closed-loop truth plant effects replaced (one, a list, or None; validated again):
    one effect as [plant_effect], several as [[plant_effects]]."""
    es = as_list(effect)
    d = cfg.model_dump()
    d["plant_effect"] = es[0].model_dump() if len(es) == 1 else None
    d["plant_effects"] = [e.model_dump() for e in es] if len(es) > 1 else []
    return from_dict(d, f"<{cfg.name} with plant_effect {label(es) if es else 'none'}>")


def frozen(cfg: Config) -> Config:
    """``cfg`` with the online identification off and no initial error: the board's estimates stay at
    the nominal model's true values (prepare's start with identification.initial_error = 0)."""
    d = cfg.model_dump()
    d["identification"]["enabled"] = False
    d["identification"]["initial_error"] = 0.0
    return from_dict(d, f"<{cfg.name} with identification off, exact estimates>")


def label(effects) -> str:
    """``a+b`` of the effects' names (registry order): the table's name."""
    return "+".join(e.name for e in fx.ordered(as_list(effects)))


def model_from_diagnosis(path: Path, truth, cfg: Config):
    """The augmented model's effect parameters from `piezorun diagnose`'s diagnosis.json.

    ``truth``: the truth plant's effect (or a list); the result has the same shape. Each diagnosed
    effect's fitted Result (the single ``effect``, or a list ``effects``) updates the truth's
    parameters of that effect (its module's ``from_result``: creep gains over the fitted static gain,
    a delay in controller samples, the pickup's fitted frequency, ...). A truth effect the diagnosis
    does not name keeps the nominal compensators (it is left out of the model).
    """
    single = not isinstance(truth, (list, tuple))
    truths = as_list(truth)
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise DiagnosisError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        named, results, static_gain = fx.augmented_from_json(json.loads(text))
    except (json.JSONDecodeError, KeyError, TypeError, AttributeError) as exc:
        raise DiagnosisError(f"{path}: not a diagnosis.json of piezorun diagnose ({exc!r})") from None
    want = [e.name for e in truths]
    if not any(n in want for n in named):
        got = "', '".join(named) or "none"
        raise DiagnosisError(f"{path}: the diagnosis names '{got}', not the plant effect '{label(truths)}'")
    models = []
    for e in truths:
        if e.name not in named:
            continue
        r = results.get(e.name)
        if r is None:
            if getattr(fx.get(e.name).module, "fit_optional", False):
                models.append(e)
                continue
            raise DiagnosisError(f"{path}: diagnosis of '{e.name}' carries no fitted model of it")
        try:
            models.append(fx.params_from_result(r, e, static_gain=static_gain, rate_hz=cfg.daq.sample_rate_hz))
        except ValueError as exc:
            raise DiagnosisError(f"{path}: fitted '{e.name}' model is not usable: {str(exc).splitlines()[-1]}") from None
    return models[0] if single else models


@dataclass
class Variant:
    """One truth plant of a plant-effect run: its effects, the augmented model's, and the runs:
    nominal board (``before``), augmented board (``after``), the augmented board on the stage without
    the effects (``no_harm``) and the nominal board with its estimates frozen (``before_frozen``)."""

    effects: list
    models: list
    before: list[ScenarioResult] = field(default_factory=list)
    after: list[ScenarioResult] = field(default_factory=list)
    no_harm: list[ScenarioResult] = field(default_factory=list)
    before_frozen: list[ScenarioResult] = field(default_factory=list)

    @property
    def label(self) -> str:
        return label(self.effects)


@dataclass
class EffectRun:
    """The nominal stage's runs (``base``; ``base_frozen`` with the estimates frozen) and one Variant
    per truth plant: with one effect, that effect; with several, each alone and then all together (the
    last)."""

    effects: list
    models: list
    model_source: str
    base: list[ScenarioResult]
    variants: list[Variant]
    base_frozen: list[ScenarioResult] = field(default_factory=list)

    @property
    def effect(self):
        return self.effects[0] if len(self.effects) == 1 else self.effects

    @property
    def model(self):
        return self.models[0] if len(self.models) == 1 else self.models

    @property
    def before(self) -> list[ScenarioResult]:
        return self.variants[-1].before

    @property
    def after(self) -> list[ScenarioResult]:
        return self.variants[-1].after


def describe(e) -> str:
    """The effect's parameters in words (SI, with units); several joined by '; '."""
    es = as_list(e)
    return "; ".join(fx.describe(x) for x in fx.ordered(es)) if es else "the paper's model"


def run_plant_effect(
    cfg: Config, effect, out: Path, model=None,
    model_source: str = "truth", scenarios: Iterable[Scenario] = TABLE4,
    progress: Callable[[str, ScenarioResult], None] | None = None, record: bool = True, record_every: int = 1,
) -> EffectRun:
    """Run ``scenarios`` on the nominal stage, then on the stage with ``effect`` (one or a list) with
    nominal and with augmented compensators (``model``: the augmented model's effects, default the
    truth's); with several effects also each alone; the augmented compensators on the nominal stage
    (no harm) and the nominal board with frozen estimates on both stages. Write
    ``plant_effect_<label>.csv/.md`` (and recordings ``[<effect>_]<scenario>_<nominal|augmented|no_harm>.*``
    in ``out/plant_effect_<label>/``)."""
    from .table4 import run_recorded

    out = Path(out)
    effects = fx.ordered(as_list(effect))
    models = fx.ordered(as_list(model)) if model is not None else effects
    variants = [Variant(effects, models)]
    if len(effects) > 1:
        variants = [Variant([e], [m for m in models if m.name == e.name]) for e in effects] + variants
    cfg_nominal = with_plant_effect(cfg, None)
    cfg_nominal_frozen = frozen(cfg_nominal)
    rec_dir = out / f"plant_effect_{label(effects)}"
    # one draw per config: the sensor noise is the same in every run (the effect's disturbance has its own stream)
    err_nominal = scenario_errors(cfg_nominal)
    plants = [(v, with_plant_effect(cfg, v.effects)) for v in variants]
    errs = [scenario_errors(c) for _, c in plants]
    base, base_frozen = [], []
    recorded = ("nominal", "augmented", "no_harm")
    for s in scenarios:
        runs = [(cfg_nominal, None, "no_effect", base, err_nominal, ""),
                (cfg_nominal_frozen, None, "no_effect_frozen", base_frozen, err_nominal, "")]
        for (v, c), err in zip(plants, errs):
            prefix = f"{v.label}_" if len(variants) > 1 and v is not variants[-1] else ""
            runs += [(c, None, "nominal", v.before, err, prefix), (c, v.models or None, "augmented", v.after, err, prefix),
                     # the augmented board on the stage without the effects: the same noise as the nominal stage's
                     (cfg_nominal, v.models or None, "no_harm", v.no_harm, err_nominal, prefix),
                     (frozen(c), None, "nominal_frozen", v.before_frozen, err, prefix)]
        for c, aug, variant, bucket, err, prefix in runs:
            name = f"{prefix}{s.name}_{variant}"
            # the tables read the RMS only; a whole log per run would be ~0.1 GB
            r = run_recorded(c, s, rec_dir if record and variant in recorded else None, name, record_every,
                             aug[0] if aug is not None and len(aug) == 1 else aug,
                             errors=err, keep=ERROR_SIGNALS)
            bucket.append(r)
            if progress:
                progress(name, r)
    run = EffectRun(effects, models, model_source, base, variants, base_frozen)
    write_tables(cfg, run, out)
    return run


def _ratio(a: float, b: float) -> float:
    return a / b if math.isfinite(a) and math.isfinite(b) and b > 0 else math.nan


def added(rms: float, rms_without: float) -> float:
    """What an effect adds to an RMS, in quadrature: sign(d) sqrt(|d|), d = rms^2 - rms_without^2 [same
    unit]; negative when the stage with the effect tracks better."""
    d = rms * rms - rms_without * rms_without
    return math.copysign(math.sqrt(abs(d)), d) if math.isfinite(d) else math.nan


def no_harm_failures(run: EffectRun) -> list[str]:
    """One line per row whose augmented board on the stage without the effects has a true RMS above
    NO_HARM_LIMIT x the nominal board's (or did not run): the effects, the scenario and the ratio."""
    lines = []
    for v in run.variants:
        for b0, nh in zip(run.base, v.no_harm):
            q = _ratio(nh.rms, b0.rms)
            if not q <= NO_HARM_LIMIT:
                lines.append(f"no-harm FAIL: {v.label}'s augmented compensator on the stage without it, "
                             f"{b0.scenario.name}: {nh.rms * NM:.4g} nm against the nominal {b0.rms * NM:.4g} nm "
                             f"({q:.3g}x, limit {NO_HARM_LIMIT:g}x)")
    return lines


def write_tables(cfg: Config, run: EffectRun, out: Path) -> None:
    """``plant_effect_LABEL.csv`` (8 digits, RMS in nm: true and lab proxy) and ``.md`` (4 digits); with several
    effects a first column ``plant`` says which effects the truth plant carries in that row."""
    name = label(run.effects)
    several = len(run.variants) > 1
    rows = []
    for v in run.variants:
        for b0, b, a, nh, f0, bf in zip(run.base, v.before, v.after, v.no_harm, run.base_frozen, v.before_frozen):
            row = {"plant": v.label} if several else {}
            q = _ratio(nh.rms, b0.rms)
            row.update({"scenario": b.scenario.name, "label": b.scenario.label, "rms_no_effect_nm": b0.rms * NM,
                        "rms_nominal_nm": b.rms * NM, "rms_augmented_nm": a.rms * NM,
                        "nominal_over_augmented": _ratio(b.rms, a.rms), "augmented_over_no_effect": _ratio(a.rms, b0.rms),
                        # the lab proxy beside the true RMS (table4.lab_columns: the interferometer zeroed over
                        # the quiet segment, no controller state), and with the window's mean removed
                        "rms_no_effect_lab_nm": b0.rms_measured * NM, "rms_nominal_lab_nm": b.rms_measured * NM,
                        "rms_augmented_lab_nm": a.rms_measured * NM,
                        "rms_nominal_lab_centred_nm": b.rms_measured_centred * NM,
                        "rms_augmented_lab_centred_nm": a.rms_measured_centred * NM,
                        # the mean the centred proxy removed (issue 23: reported with that mean)
                        "augmented_lab_mean_nm": a.measured_mean * NM,
                        # no harm: the augmented board on the stage without the effects
                        "rms_no_harm_nm": nh.rms * NM, "rms_no_harm_lab_nm": nh.rms_measured * NM,
                        "no_harm_over_no_effect": q, "no_harm": "pass" if q <= NO_HARM_LIMIT else "FAIL",
                        # the nominal board with its estimates frozen at the nominal model's true values, both stages
                        "rms_no_effect_frozen_nm": f0.rms * NM, "rms_nominal_frozen_nm": bf.rms * NM,
                        "added_nominal_nm": added(b.rms, b0.rms) * NM,
                        "added_nominal_frozen_nm": added(bf.rms, f0.rms) * NM,
                        "status_nominal": b.status, "status_augmented": a.status, "status_no_harm": nh.status,
                        "status_nominal_frozen": bf.status, "seed": cfg.seed})
            rows.append(row)
    df = pd.DataFrame(rows)
    md_cols = {"plant": "truth plant"} if several else {}
    md_cols.update({"scenario": "scenario", "rms_no_effect_nm": "no effect [nm]",
                    "rms_nominal_nm": "effect, nominal model [nm]", "rms_augmented_nm": "effect, augmented model [nm]",
                    "nominal_over_augmented": "nominal / augmented", "rms_no_effect_lab_nm": "lab: no effect [nm]",
                    "rms_nominal_lab_nm": "lab: nominal [nm]", "rms_augmented_lab_nm": "lab: augmented [nm]",
                    "rms_augmented_lab_centred_nm": "lab centred: augmented [nm]",
                    "augmented_lab_mean_nm": "lab window mean: augmented [nm]",
                    "rms_no_harm_nm": "no harm: augmented, no effect [nm]", "no_harm_over_no_effect": "no harm / no effect",
                    "no_harm": "no harm", "rms_no_effect_frozen_nm": "frozen: no effect [nm]",
                    "rms_nominal_frozen_nm": "frozen: nominal [nm]", "added_nominal_nm": "effect adds: identified [nm]",
                    "added_nominal_frozen_nm": "effect adds: frozen [nm]", "status_nominal": "status (nominal)",
                    "status_augmented": "status (augmented)"})
    comp = "; ".join(fx.compensator_text(e.name) for e in run.effects)
    notes = [
        f"config `{cfg.name}`, seed {cfg.seed}; RMS of the true tracking error over t >= {cfg.experiment.warmup:g} s; "
        "'lab': the interferometer reading minus its mean over the quiet segment, minus y_r (no controller state; "
        "'lab centred' with the window's mean removed): what a lab could check",
        f"truth plant: {describe(run.effects)}",
        f"augmented model from {run.model_source}: {describe(run.models)}",
        "'nominal model': the compensators of the paper's model; 'augmented model': those plus "
        f"{comp}",
    ]
    notes += [
        f"'no harm': the augmented model's compensators on the stage without the effect, against the nominal board "
        f"there ('no effect'): FAIL above {NO_HARM_LIMIT:g}x (true RMS)",
        "'frozen': the nominal board with online identification off, its estimates frozen at the nominal model's true "
        "values, on the stage without and with the effect: there the identification cannot absorb the effect; "
        "'effect adds': sqrt(RMS^2 - RMS(no effect)^2) of the nominal board, identified and frozen (negative: the "
        "effect's stage tracks better)",
    ]
    if several:
        notes.append("'no effect': the nominal stage; each effect alone (with its own compensator), then all of "
                     "them (with all compensators together)")
    notes += no_harm_failures(run)
    # which run a status message is of (the md shows the nominal and augmented runs' status; the csv all four)
    notes += [f"{v.label}, {kind}: {r.message}" if several else f"{kind}: {r.message}" for v in run.variants
              for kind, rs in (("nominal model", v.before), ("augmented model", v.after),
                               ("no harm (augmented, no effect)", v.no_harm), ("frozen, nominal", v.before_frozen))
              for r in rs if r.status != "ok"]
    title = f"Closing the loop: {name.replace('_', ' ').replace('+', ' + ')} in the truth plant"
    write_table(df, out / f"plant_effect_{name}.csv", out / f"plant_effect_{name}.md", md_columns=md_cols,
                title=title, notes=notes)
