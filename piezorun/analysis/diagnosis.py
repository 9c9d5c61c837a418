"""The result of `piezorun diagnose`: a typed Diagnosis carrying the augmented model (issue 13).

Every quantity is SI; the unit of each float field is in its metadata (``unit``) and in the JSON
under ``units``. ``to_json`` writes strict JSON (no NaN/inf: a non-finite value becomes null and its
path is listed under ``nulls`` with the reason); ``from_json`` reads it back. The next stage
(experiments/plant_effect.py) takes the effect's parameters from the typed fields, never from
coefficient names.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any, Union

from .. import effects as fx
from ..closed_forms import vanishing_loop_gain
from ..effects._base import unit as _u
from ..effects import ActuatorDynamics, Creep, Drift, PeriodicDisturbance, RateDependentHysteresis, SecondResonance  # noqa: F401


# ----------------------------------------------------------------------------- the stage (paper's model)

@dataclass(frozen=True, kw_only=True)
class StageModel:
    """The paper's measured-run model fitted to the record(s): (6) + (15) + offsets.

    ``model`` is "dynamic" (mechanics (6) identified) or "quasi_static" (static gain x hysteresis:
    the record cannot resolve the mechanics; a0bar, a1 are then None). Gains are the static ones
    (divided by a0bar) so both models share them: x_static = gain_c u + gain_b h1 + gain_qh0 h0,
    behind the lag a1 / a0bar (quasi-static: 1 / (1 + s lag), all a slow record resolves).
    """

    model: str
    a: float = _u("1/V")                       # hysteresis rate of (15)
    a0bar: float | None = _u("1/s^2", None)    # mechanics (6)
    a1: float | None = _u("1/s", None)
    lag: float | None = _u("s", None)          # a1 / a0bar: the mechanics' delay below the resonance
    gain_c: float = _u("m/V")                  # b0bar c / a0bar
    gain_b: float = _u("m/V")                  # b0bar b / a0bar
    gain_qh0: list[float] = _u("m", default_factory=list)   # b0bar q_h0 / a0bar, per record
    x_offset: list[float] = _u("m", default_factory=list)   # sensor offset, per record
    delay_s: float = _u("s", 0.0)              # u->x delay of the record (diagnose/delay.py): a nuisance, not an effect
    u_held: bool = False                       # u taken as a hold DAC's staircase (else linear between samples): ditto
    antialias_cutoff_hz: float = _u("Hz", 0.0)  # x's anti-aliasing low-pass (diagnose/antialias.py; 0: none): ditto
    antialias_span_samples: int = 0            # ... its span [samples]

    @property
    def resonance_hz(self) -> float | None:
        return math.sqrt(self.a0bar) / (2 * math.pi) if self.a0bar else None

    @property
    def zeta(self) -> float | None:
        return self.a1 / (2 * math.sqrt(self.a0bar)) if self.a0bar and self.a1 is not None else None

    @property
    def static_gain(self) -> float:
        """Small-loop static gain b0bar (c - b) / a0bar [m/V]."""
        return vanishing_loop_gain(self.gain_c, self.gain_b)


# ----------------------------------------------------------------------------- the effects
# each effect's Result lives in its module (effects/); the registry lists them
EFFECT_TYPES: dict[str, type] = fx.result_types()
Effect = Union[tuple(EFFECT_TYPES.values())]


@dataclass(frozen=True, kw_only=True)
class AugmentedModel:
    """The stage model plus the effects found, in the order chosen (``effect``: the first, None for
    ``none`` / ``unexplained``, for readers of one effect)."""

    stage: StageModel
    effect: Effect | None = None
    effects: list = field(default_factory=list)

    @property
    def effect_name(self) -> str:
        return self.effect.name if self.effect is not None else "nominal"


# ----------------------------------------------------------------------------- the diagnosis

@dataclass(frozen=True, kw_only=True)
class Candidate:
    effect: str
    residual_rms: float = _u("m")          # validation blocks
    bic_gain: float = _u("-")
    params: dict[str, float] = _u("SI, see the effect type", default_factory=dict)
    rejected: str = ""                     # why the candidate is refused ("" = admissible)


@dataclass(frozen=True, kw_only=True)
class ChosenEffect:
    """One step of the forward selection: the effect added, its parameters (fitted jointly with the
    effects of the final model) and the validation residual before / after its step."""

    effect: str
    params: Any = None                       # the effect's typed result (see the effect type)
    residual_rms_before: float = _u("m")
    residual_rms_after: float = _u("m")
    bic_gain: float = _u("-")
    excess_share: float = _u("-")            # share of the excess power over the noise floor it removed


@dataclass(frozen=True, kw_only=True)
class RecordResidual:
    file: str
    samples: int
    sample_rate_hz: float = _u("Hz")
    residual_rms_before: float = _u("m")
    residual_rms_after: float = _u("m")


@dataclass(frozen=True, kw_only=True)
class Diagnosis:
    """What `piezorun diagnose` found (diagnosis.json). SI units; see ``units`` in the JSON."""

    files: list[str]
    effect: str
    reason: str
    model: str                                   # "dynamic" or "quasi_static"
    model_reason: str
    residual_rms_before: float = _u("m")
    residual_rms_after: float = _u("m")
    noise_rms: float = _u("m")
    noise_method: str = ""                       # analysis/noise.py's estimator: periods, band, first_difference
    noise_detail: str = ""
    whiteness_before: float = _u("-")
    whiteness_after: float = _u("-")
    cross_correlation_before: dict[str, float] = _u("-", default_factory=dict)
    nominal: StageModel
    augmented: AugmentedModel
    candidates: list[Candidate] = field(default_factory=list)
    rejected: dict[str, str] = field(default_factory=dict)       # effect -> reason
    at_bound: dict[str, str] = field(default_factory=dict)       # parameter -> which bound
    not_identified: dict[str, str] = field(default_factory=dict)  # parameter -> why
    relative_std_error: dict[str, float] = _u("-", default_factory=dict)
    first_look: dict[str, Any] = field(default_factory=dict)
    hysteresis: dict[str, Any] = field(default_factory=dict)
    samples: int = 0
    sample_rate_hz: float = _u("Hz", 0.0)
    segments: dict[str, Any] = field(default_factory=dict)
    records: list[RecordResidual] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    # for ``unexplained``: where the residual lives (residual.describe_residual, strict-JSON data)
    residual_description: dict[str, Any] = field(default_factory=dict)
    # the forward selection (issue 22): the verdict (none / the chosen names joined by " + " /
    # unexplained), the chosen effects in order, each round's candidates, fitted values flagged as
    # outside physics
    verdict: str = ""
    effects: list[ChosenEffect] = field(default_factory=list)
    selection: list[dict[str, Any]] = field(default_factory=list)
    flags: list[str] = field(default_factory=list)
    # not serialised: the fits for plots and recordings
    fits: Any = field(default=None, compare=False, repr=False)

    @property
    def file(self) -> str:
        return self.files[0] if len(self.files) == 1 else ", ".join(self.files)

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict:
        d = {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self) if f.name != "fits"}
        d["file"] = self.file
        d["augmented"] = {"effect": self.augmented.effect_name, "stage": _plain(self.augmented.stage),
                          "params": _plain(self.augmented.effect) if self.augmented.effect else {},
                          "effects": [{"effect": e.name, "params": _plain(e)} for e in self.augmented.effects]}
        d["effects"] = [dict(_plain(e), params=_plain(e.params) if e.params is not None else {}) for e in self.effects]
        if self.augmented.effect is not None and not self.effects:
            # a Diagnosis built with the one effect only (older callers): the lists say the same
            one = {"effect": self.augmented.effect.name, "params": _plain(self.augmented.effect)}
            d["augmented"]["effects"] = d["augmented"]["effects"] or [one]
            d["effects"] = [one]
        elif not self.effects and self.effect not in ("none", "unexplained", ""):
            d["effects"] = [self.effect]      # named without a fitted model (readers say so)
        d["units"] = _units(type(self))
        return d

    def to_json(self) -> str:
        nulls: dict[str, str] = {}
        clean = _finite(self.to_dict(), "", nulls)
        if nulls:
            clean["nulls"] = nulls
        return json.dumps(clean, indent=2, allow_nan=False) + "\n"

    @classmethod
    def from_json(cls, text: str) -> "Diagnosis":
        d = json.loads(text)
        aug = d["augmented"]
        stage = StageModel(**aug["stage"])
        eff_t = EFFECT_TYPES.get(aug["effect"])
        effect = eff_t(**aug["params"]) if eff_t is not None else None
        typed = lambda name, p: EFFECT_TYPES[name](**p) if name in EFFECT_TYPES else None  # noqa: E731
        more = [typed(e["effect"], e["params"]) for e in aug.get("effects", [])]
        chosen = [ChosenEffect(**dict(e, params=typed(e["effect"], e["params"]))) for e in d.get("effects", [])
                  if isinstance(e, dict) and "residual_rms_before" in e]
        kw = {f.name: d[f.name] for f in dataclasses.fields(cls)
              if f.name in d and f.name not in ("nominal", "augmented", "candidates", "records", "fits", "effects")}
        return cls(**kw, nominal=StageModel(**d["nominal"]), effects=chosen,
                   augmented=AugmentedModel(stage=stage, effect=effect, effects=[e for e in more if e is not None]),
                   candidates=[Candidate(**c) for c in d.get("candidates", [])],
                   records=[RecordResidual(**r) for r in d.get("records", [])])

    # ------------------------------------------------------------------ the report's view
    def as_report_dict(self) -> dict:
        """The keys analysis/report.py reads today (plus ``_fits`` for its plots)."""
        d = self.to_dict()
        d["candidates"] = [{"effect": c.effect, "residual_rms": c.residual_rms, "bic_gain": c.bic_gain,
                            "params": c.params, "rejected": c.rejected} for c in self.candidates]
        d["nominal"] = {"params": _stage_params(self.nominal), "coefficients": {}}
        d["noise"] = {"sigma": self.noise_rms, "method": self.noise_method, "detail": self.noise_detail}
        d["_fits"] = self.fits
        d["_diagnosis"] = self
        return d

    def __getitem__(self, key: str):
        # compatibility with the dict the CLI and analysis/report.py read (issue 13 moves them to attributes)
        return self.as_report_dict()[key]

    def selection_lines(self) -> list[str]:
        """report.md's selection path: each round's candidates, their BIC gain and share of the excess."""
        return _selection_lines(self.selection)

    def report_lines(self) -> list[str]:
        """Lines report.md must print beyond today's: model, bounds, identifiability, refusals, records."""
        out = [f"- model: `{self.model}` ({self.model_reason})"]
        fl = self.first_look
        if fl:
            out.append(f"- first look ({fl.get('method')}): static gain {fl.get('static_gain', float('nan')):.4g} m/V, "
                       f"resonance {_fmt(fl.get('resonance_hz'))} Hz, damping {_fmt(fl.get('zeta'))}; "
                       f"peaks {', '.join(f'{p:.4g}' for p in fl.get('peaks_hz', [])) or '-'} Hz")
        if self.at_bound:
            out.append("- at a bound (not free): " + "; ".join(f"{k} ({v})" for k, v in self.at_bound.items()))
        else:
            out.append("- no parameter ended within 1 % of a bound")
        if self.not_identified:
            out.append("- not identified by this record: " + "; ".join(f"{k} ({v})" for k, v in self.not_identified.items()))
        for k, v in self.rejected.items():
            out.append(f"- rejected `{k}`: {v}")
        for v in self.flags:
            out.append(f"- flagged: {v}")
        out += self.selection_lines()
        if len(self.records) > 1:
            out += ["", "| record | samples | residual before [nm] | after [nm] |", "|---|---|---|---|"]
            out += [f"| {r.file} | {r.samples} | {r.residual_rms_before * 1e9:.4g} | {r.residual_rms_after * 1e9:.4g} |"
                    for r in self.records]
        return out


def _selection_lines(rounds: list[dict]) -> list[str]:
    if not rounds:
        return []
    out = ["", "### Selection path (each round: every remaining effect fitted jointly with those chosen)", ""]
    for j, rnd in enumerate(rounds, 1):
        parent = " + ".join(rnd["parent"]) or "nominal"
        out.append(f"Round {j}, from `{parent}` ({rnd['parent_residual_rms'] * 1e9:.4g} nm): "
                   + (f"**added `{rnd['chosen']}`**" if rnd["chosen"] else "stop") + f": {rnd['reason']}.")
        if rnd["candidates"]:
            out += ["", "| candidate | residual [nm] | BIC gain | share of the excess | rejected |", "|---|---|---|---|---|"]
            for c in rnd["candidates"]:
                res = f"{c['residual_rms'] * 1e9:.4g}" if c["residual_rms"] is not None else "-"
                g = f"{c['bic_gain']:.1f}" if c["bic_gain"] is not None and math.isfinite(c["bic_gain"]) else "-"
                sh = (f"{100 * c['excess_share']:.1f} %" if c["excess_share"] is not None
                      and math.isfinite(c["excess_share"]) else "-")
                out.append(f"| {c['effect']} | {res} | {g} | {sh} | {c['rejected'][:90] or '-'} |")
        out.append("")
    return out


def _fmt(v) -> str:
    return f"{v:.4g}" if isinstance(v, (int, float)) and v is not None and math.isfinite(v) else "-"


def _stage_params(s: StageModel) -> dict[str, float | str]:
    d = {"a": s.a, "gain_c": s.gain_c, "gain_b": s.gain_b, "lag": s.lag, "delay_s": s.delay_s,
         "u_between_samples": "held" if s.u_held else "linear"}
    if s.a0bar is not None:
        d.update(a0bar=s.a0bar, a1=s.a1, resonance_hz=s.resonance_hz, zeta=s.zeta)
    return d


def _plain(v):
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if hasattr(v, "item") and not isinstance(v, (str, bytes)):   # numpy scalar
        return v.item()
    return v


def _finite(v, path: str, nulls: dict[str, str]):
    if isinstance(v, float) and not math.isfinite(v):
        nulls[path] = f"{v} (not a finite number: not estimable from this record)"
        return None
    if isinstance(v, dict):
        return {k: _finite(x, f"{path}.{k}" if path else k, nulls) for k, x in v.items()}
    if isinstance(v, list):
        return [_finite(x, f"{path}[{i}]", nulls) for i, x in enumerate(v)]
    return v


def _units(cls) -> dict[str, str]:
    out = {}
    for c in (cls, StageModel, Candidate, RecordResidual, ChosenEffect, *EFFECT_TYPES.values()):
        prefix = "" if c is cls else f"{getattr(c, 'name', c.__name__)}."
        for f in dataclasses.fields(c):
            if "unit" in f.metadata:
                out[prefix + f.name] = f.metadata["unit"]
    return out
