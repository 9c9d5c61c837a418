"""Closing the loop: the Table 4 scenarios on a stage with an effect the paper's model lacks.

Each scenario runs three times: on the nominal stage (the Table 4 run), on the stage with the
effect with the compensators of the nominal model ("before"), and with the compensators built on
the model augmented with the effect ("after"; control/effect_compensation.py):

- ``creep``: inverse creep operator on the reference, and the creep model in the b0bar regression
- ``second_resonance``: notch on the reference at the mode, aimed ahead by its group delay
- ``actuator_dynamics``: discrete lead after the hysteresis compensator (the drive then behaves
  as the nominal one) and the loop delay aimed ahead on the scan and known to the regressors
- ``rate_dependent_hysteresis``: the hysteresis compensator and the identification of (8) on the
  rate-aware model (the width of (15) at the board's own du*/dt, the model's rate term)
- ``drift``, ``periodic_disturbance``: an estimator on the residual of the board's model (measured
  position minus b0bar W(s) q_meas): the controllers track y_r minus its prediction

The augmented model's parameters are the truth plant's (an exact model of the effect) unless a
``diagnosis.json`` of `piezorun diagnose` supplies them (the fitted model of a measured run).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import pandas as pd

from ..analysis.diagnosis import (ActuatorDynamics, Creep, Diagnosis, PeriodicDisturbance, RateDependentHysteresis,
                                  SecondResonance)
from ..config import Config, PlantEffectConfig, from_dict
from ..io.tables import write_table
from .runner import ERROR_SIGNALS, ScenarioResult, scenario_errors
from .scenarios import TABLE4, Scenario

NM = 1e9   # metres -> nanometres, the unit of the tables
EFFECT_NAMES = ("creep", "second_resonance", "actuator_dynamics", "drift", "periodic_disturbance",
                "rate_dependent_hysteresis")

# Plausible closed-loop parameters of each effect (used when the config has no [plant_effect] of
# that name): creep gains as fractions of the static gain, delay in controller samples.
TYPICAL: dict[str, dict] = {
    "creep": {"creep_gains": [0.02, 0.015], "creep_taus": [0.3, 3.0]},
    "second_resonance": {"resonance_hz": 3000.0, "resonance_zeta": 0.01, "resonance_gain": 0.15},
    "actuator_dynamics": {"actuator_bandwidth_hz": 800.0, "actuator_delay": 2},
    "drift": {"drift_walk": 1e-9, "drift_quadratic": 30e-9},
    "periodic_disturbance": {"pickup_hz": 50.2, "pickup_amplitudes": [3e-9, 1e-9, 0.5e-9]},
    "rate_dependent_hysteresis": {"rate_width": 2e-4},
}


# What the augmented model changes on the board, per effect (control/effect_compensation.py).
COMPENSATOR: dict[str, str] = {
    "creep": "inverse creep operator on the reference; the creep model subtracted in the b0bar regression",
    "second_resonance": "notch at the mode on the reference, aimed ahead by the notch's group delay",
    "actuator_dynamics": "discrete lead after the hysteresis compensator (the slow drive then samples like the "
                         "nominal one); the extra delay aimed ahead on the scan and known to the regressors",
    "drift": "tracking estimator of the drift on the residual x_meas - b0bar W(s) q_meas; the controllers track "
             "y_r minus it (a sensor bias walk cannot be told from stage drift: it stays)",
    "periodic_disturbance": "harmonic LMS estimator of the hum on the residual x_meas - b0bar W(s) q_meas; the "
                            "controllers track y_r minus its prediction at the actuator",
    "rate_dependent_hysteresis": "the hysteresis compensator on the rate-aware model: the width of (15) at the "
                                 "board's own du*/dt, and the rate term known to the identification of (8) (no "
                                 "effect without hysteresis compensation; on the triangle scan |du/dt| is constant, "
                                 "so b (1 + w |du/dt|) is one constant b that the nominal board's online "
                                 "identification absorbs as well)",
}


class DiagnosisError(ValueError):
    """A diagnosis.json that cannot supply the augmented model (one line, with the file)."""


def effect_config(cfg: Config, name: str) -> PlantEffectConfig:
    """The closed-loop truth effect ``name``: the config's [plant_effect] if it is that effect, else
    the [measurement.effect] of the same name (the unit a recording came from; its delay converted
    to controller samples), else the typical parameters."""
    if cfg.plant_effect is not None and cfg.plant_effect.name == name:
        return cfg.plant_effect
    knobs = cfg.plant_effect.model_dump(include={"drift_bandwidth_hz", "pickup_harmonics", "pickup_bandwidth_hz"}) \
        if cfg.plant_effect is not None else {}
    m = cfg.measurement
    if m is not None and m.effect.name == name:
        params = m.effect.model_dump(exclude={"name", "quadratic"})
        params["actuator_delay"] = int(round(m.effect.actuator_delay * cfg.daq.sample_rate_hz / m.sample_rate_hz))
        return PlantEffectConfig(name=name, **params, **knobs)
    return PlantEffectConfig(name=name, **TYPICAL[name], **knobs)


def with_plant_effect(cfg: Config, effect: PlantEffectConfig | None) -> Config:
    """``cfg`` with its closed-loop truth plant effect replaced (validated again)."""
    d = cfg.model_dump()
    d["plant_effect"] = effect.model_dump() if effect is not None else None
    return from_dict(d, f"<{cfg.name} with plant_effect {effect.name if effect else 'none'}>")


def model_from_diagnosis(path: Path, truth: PlantEffectConfig, cfg: Config) -> PlantEffectConfig:
    """The augmented model's effect parameters from `piezorun diagnose`'s diagnosis.json (a Diagnosis).

    Creep gains [m/V] become fractions of the fitted small-loop static gain b0bar (c - b) / a0bar;
    a delay in samples of the recording becomes controller samples (rounded); the drift estimator
    needs no parameter from the fit; the pickup's frequency is the fitted one.
    """
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise DiagnosisError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        diag = Diagnosis.from_json(text)
    except (json.JSONDecodeError, KeyError, TypeError, AttributeError) as exc:
        raise DiagnosisError(f"{path}: not a diagnosis.json of piezorun diagnose ({exc!r})") from None
    eff = diag.effect
    if eff != truth.name:
        raise DiagnosisError(f"{path}: the diagnosis names '{eff}', not the plant effect '{truth.name}'")
    model, stage = diag.augmented.effect, diag.augmented.stage
    if eff in ("creep", "second_resonance", "actuator_dynamics", "periodic_disturbance",
               "rate_dependent_hysteresis") and model is None:
        raise DiagnosisError(f"{path}: diagnosis of '{eff}' carries no fitted model of it")
    upd: dict = {}
    if isinstance(model, Creep):
        g = stage.static_gain
        if not g:
            raise DiagnosisError(f"{path}: diagnosis of 'creep' has a zero static gain")
        upd = {"creep_gains": [k / g for k in model.gains], "creep_taus": list(model.taus)}
    elif isinstance(model, SecondResonance):
        upd = {"resonance_hz": model.resonance_hz, "resonance_zeta": model.zeta, "resonance_gain": model.gain}
    elif isinstance(model, ActuatorDynamics):
        upd = {"actuator_bandwidth_hz": model.bandwidth_hz,
               "actuator_delay": int(round(model.delay_s * cfg.daq.sample_rate_hz))}
    elif isinstance(model, PeriodicDisturbance):
        upd = {"pickup_hz": model.pickup_hz}
    elif isinstance(model, RateDependentHysteresis):
        upd = {"rate_width": model.width}
    try:
        return PlantEffectConfig.model_validate({**truth.model_dump(), **upd})
    except ValueError as exc:
        raise DiagnosisError(f"{path}: fitted '{eff}' model is not usable: {str(exc).splitlines()[-1]}") from None


@dataclass
class EffectRun:
    effect: PlantEffectConfig
    model: PlantEffectConfig
    model_source: str
    base: list[ScenarioResult]
    before: list[ScenarioResult]
    after: list[ScenarioResult]


def describe(e: PlantEffectConfig) -> str:
    """The effect's parameters in words (SI, with units)."""
    if e.name == "creep":
        els = ", ".join(f"{g:.4g} with tau {t:.4g} s" for g, t in zip(e.creep_gains, e.creep_taus))
        return f"creep elements (fraction of the static gain): {els}"
    if e.name == "second_resonance":
        return f"second mode {e.resonance_hz:.5g} Hz, damping {e.resonance_zeta:.3g}, gain {e.resonance_gain:.3g} of the first"
    if e.name == "actuator_dynamics":
        return f"amplifier bandwidth with the load {e.actuator_bandwidth_hz:.4g} Hz, extra loop delay {e.actuator_delay} samples"
    if e.name == "rate_dependent_hysteresis":
        return f"width of (15) b (1 + w |du/dt|), w = {e.rate_width * 1e6:.4g} us/V"
    if e.name == "drift":
        return (f"thermal drift {e.drift_quadratic * 1e9:.3g} nm (quadratic, at the end) plus a random walk "
                f"{e.drift_walk * 1e9:.3g} nm/sqrt(s); estimator bandwidth {e.drift_bandwidth_hz:g} Hz")
    amps = ", ".join(f"{a * 1e9:.3g}" for a in e.pickup_amplitudes)
    return (f"mains hum at {e.pickup_hz:.5g} Hz, harmonics {amps} nm; estimator: {e.pickup_harmonics} harmonics, "
            f"{e.pickup_bandwidth_hz:g} Hz")


def run_plant_effect(
    cfg: Config, effect: PlantEffectConfig, out: Path, model: PlantEffectConfig | None = None,
    model_source: str = "truth", scenarios: Iterable[Scenario] = TABLE4,
    progress: Callable[[str, ScenarioResult], None] | None = None, record: bool = True, record_every: int = 1,
) -> EffectRun:
    """Run ``scenarios`` on the nominal stage, then on the stage with ``effect`` with nominal and
    with augmented compensators; write ``plant_effect_<name>.csv/.md`` (and recordings
    ``<scenario>_<nominal|augmented>.*`` in ``out/plant_effect_<name>/``) to ``out``."""
    from .table4 import run_recorded

    out = Path(out)
    model = model or effect
    cfg_nominal = with_plant_effect(cfg, None)
    cfg_effect = with_plant_effect(cfg, effect)
    rec_dir = out / f"plant_effect_{effect.name}"
    # one draw per config: the sensor noise is the same in every run (the effect's disturbance has its own stream)
    err_nominal, err_effect = scenario_errors(cfg_nominal), scenario_errors(cfg_effect)
    base, before, after = [], [], []
    for s in scenarios:
        for c, aug, variant, bucket, err in ((cfg_nominal, None, "no_effect", base, err_nominal),
                                             (cfg_effect, None, "nominal", before, err_effect),
                                             (cfg_effect, model, "augmented", after, err_effect)):
            name = f"{s.name}_{variant}"
            # the tables read the RMS only; a whole log per run would be ~0.1 GB
            r = run_recorded(c, s, rec_dir if record and variant != "no_effect" else None, name, record_every, aug,
                             errors=err, keep=ERROR_SIGNALS)
            bucket.append(r)
            if progress:
                progress(name, r)
    run = EffectRun(effect, model, model_source, base, before, after)
    write_tables(cfg, run, out)
    return run


def _ratio(a: float, b: float) -> float:
    return a / b if math.isfinite(a) and math.isfinite(b) and b > 0 else math.nan


def write_tables(cfg: Config, run: EffectRun, out: Path) -> None:
    """``plant_effect_NAME.csv`` (full precision, RMS in nm) and ``.md`` (4 digits)."""
    name = run.effect.name
    rows = []
    for b0, b, a in zip(run.base, run.before, run.after):
        rows.append({"scenario": b.scenario.name, "label": b.scenario.label, "rms_no_effect_nm": b0.rms * NM,
                     "rms_nominal_nm": b.rms * NM, "rms_augmented_nm": a.rms * NM,
                     "nominal_over_augmented": _ratio(b.rms, a.rms), "augmented_over_no_effect": _ratio(a.rms, b0.rms),
                     "status_nominal": b.status, "status_augmented": a.status, "seed": cfg.seed})
    df = pd.DataFrame(rows)
    md_cols = {"scenario": "scenario", "rms_no_effect_nm": "no effect [nm]",
               "rms_nominal_nm": "effect, nominal model [nm]", "rms_augmented_nm": "effect, augmented model [nm]",
               "nominal_over_augmented": "nominal / augmented", "status_nominal": "status (nominal)",
               "status_augmented": "status (augmented)"}
    notes = [
        f"config `{cfg.name}`, seed {cfg.seed}; RMS of the true tracking error over t >= {cfg.experiment.warmup:g} s",
        f"truth plant: {describe(run.effect)}",
        f"augmented model from {run.model_source}: {describe(run.model)}",
        "'nominal model': the compensators of the paper's model; 'augmented model': those plus "
        f"{COMPENSATOR[name]}",
    ]
    notes += [f"{r.scenario.name}: {r.message}" for r in run.before + run.after if r.status != "ok"]
    title = f"Closing the loop: {name.replace('_', ' ')} in the truth plant"
    write_table(df, out / f"plant_effect_{name}.csv", out / f"plant_effect_{name}.md", md_columns=md_cols,
                title=title, notes=notes)
