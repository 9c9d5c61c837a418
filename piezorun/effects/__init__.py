"""The physical effects beyond the paper's model: one module per effect, and this registry.

Each module declares in one place its ``Params`` (pydantic, units and bounds in the field
descriptions, typical values in ``TYPICAL``), its ``side`` in the chain, its ``Result`` (what
`diagnose` reports), its truth contribution ``truth(params, stage=, gain=, h=)``, its compensator
on the board ``compensator(params, BoardContext)``, ``from_result`` (diagnosis -> params) and
``describe``. Adding an effect: one module, its test, one line in ``_MODULES``.

Several effects in one truth plant act in the chain's physical order (``SIDES``): on the actuator
side between the DAC/amplifier and the piezo voltage (the drive's bandwidth, a loop delay), on the
charge (the width of (15)), on the mechanics (displacement from voltage or charge: creep, a second
mode), on the displacement (drift, pickup added to x), on the sensor (a static map of the reading).
Effects are always taken in this registry's order (so a list's order in a config changes nothing:
random draws too follow it).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import ModuleType
from typing import Annotated, Iterable, Literal, Union

from pydantic import Field, TypeAdapter

from ..closed_forms import vanishing_loop_gain
from . import (actuator_dynamics, creep, drift, periodic_disturbance, rate_dependent_hysteresis, second_resonance,
               sensor_quadratic)
from ._base import BoardContext, BoardPart, Strict, TruthPart

# the diagnosis' result types, by class name (analysis/diagnosis.py)
Creep = creep.Result
SecondResonance = second_resonance.Result
ActuatorDynamics = actuator_dynamics.Result
Drift = drift.Result
PeriodicDisturbance = periodic_disturbance.Result
RateDependentHysteresis = rate_dependent_hysteresis.Result

SIDES = ("actuator", "charge", "mechanics", "displacement", "sensor")

_MODULES: tuple[ModuleType, ...] = (creep, second_resonance, actuator_dynamics, drift, periodic_disturbance,
                                    rate_dependent_hysteresis, sensor_quadratic)


@dataclass(frozen=True)
class EffectSpec:
    """One registered effect: its module and what it declares."""

    name: str
    module: ModuleType
    side: str
    library: bool            # in the diagnosis library (and the closed loop); False: simulate only

    @property
    def Params(self):
        return self.module.Params

    @property
    def Result(self):
        return self.module.Result


REGISTRY: dict[str, EffectSpec] = {m.NAME: EffectSpec(m.NAME, m, m.side, m.library) for m in _MODULES}
assert all(s.side in SIDES for s in REGISTRY.values())


class NoEffect(Strict):
    """[measurement.effect] default: the paper's model alone."""

    name: Literal["none"] = Field("none", description="effect in the truth plant [-]")


def names(library_only: bool = True) -> tuple[str, ...]:
    """Registered effect names in registry order (the diagnosis library's unless ``library_only`` False)."""
    return tuple(n for n, s in REGISTRY.items() if s.library or not library_only)


def get(name: str) -> EffectSpec:
    return REGISTRY[name]


_LIB = tuple(s.Params for s in REGISTRY.values() if s.library)
_ALL = tuple(s.Params for s in REGISTRY.values())
EffectConfig = Annotated[Union[_LIB], Field(discriminator="name")]
"""An effect of the closed-loop truth plant (``[plant_effect]``, ``[[plant_effects]]``), by ``name``."""
MeasurementEffectConfig = Annotated[Union[(NoEffect, *_ALL)], Field(discriminator="name")]
"""An effect of a measured run's truth plant (``[measurement.effect(s)]``), ``none`` included."""

_ADAPTER = TypeAdapter(MeasurementEffectConfig)


def parse(**fields):
    """The Params of ``fields['name']`` (validated)."""
    return _ADAPTER.validate_python(fields)


def ordered(effects: Iterable) -> list:
    """``effects`` (Params; None and ``none`` dropped) in registry (physical and draw) order."""
    order = list(REGISTRY)
    es = [e for e in effects if e is not None and e.name != "none"]
    return sorted(es, key=lambda e: order.index(e.name))


def truth_parts(effects: Iterable, *, stage, gain: float, h: float) -> list[TruthPart]:
    return [get(e.name).module.truth(e, stage=stage, gain=gain, h=h) for e in ordered(effects)]


def board_parts(effects: Iterable, ctx: BoardContext) -> list[BoardPart]:
    return [get(e.name).module.compensator(e, ctx) for e in ordered(effects)]


def checks(e, **ctx) -> list[tuple[str, str]]:
    """(key, constraint) of ``e`` against the run: each module's ``check`` (if it has one)."""
    f = getattr(get(e.name).module, "check", None)
    return f(e, **ctx) if f is not None else []


def frequencies(e) -> list[tuple[str, float, str]]:
    """(key, value [Hz], kind) of each frequency field ``e`` uses, for config's one Nyquist rule: kind
    "board" (the controller realises or samples it) or "grid" (an analog frequency of the truth plant)."""
    f = getattr(get(e.name).module, "frequencies", None)
    return f(e) if f is not None else []


def closed_loop(e, controller_per_record: float):
    """A measured run's effect as the closed loop runs it (e.g. a delay in controller samples)."""
    f = getattr(e, "closed_loop", None)
    return f(controller_per_record) if f is not None else e


def typical(name: str, **knobs):
    return parse(name=name, **get(name).module.TYPICAL, **knobs)


def describe(e) -> str:
    return get(e.name).module.describe(e)


def compensator_text(name: str) -> str:
    return get(name).module.COMPENSATOR


def result_types() -> dict[str, type]:
    """name -> Result dataclass of each library effect (diagnosis.json)."""
    return {n: s.Result for n, s in REGISTRY.items() if s.Result is not None}


def random_params(name: str, rng) -> dict:
    """Plausible random parameters of ``name`` as a config table (tests, benchmark)."""
    return {"name": name, **get(name).module.random(rng)}


def params_from_result(result, base, *, static_gain: float, rate_hz: float):
    """``base`` (Params of the same effect) updated with the fitted ``result``; ValueError if unusable."""
    upd = get(result.name).module.from_result(result, static_gain=static_gain, rate_hz=rate_hz)
    return type(base).model_validate({**base.model_dump(), **upd})


def augmented_from_json(d: dict) -> tuple[list[str], dict, float]:
    """(effects named, {name: fitted Result}, small-loop static gain b0bar (c - b) / a0bar [m/V]) of a
    diagnosis.json (analysis/diagnosis.Diagnosis.to_json): the single ``effect`` / ``augmented.params``,
    or lists ``effects`` / ``augmented.effects`` (each {"effect", "params"}). KeyError/TypeError if
    it is not one."""
    named = [e if isinstance(e, str) else e["effect"] for e in d["effects"]] if "effects" in d else [d["effect"]]
    aug = d["augmented"]
    st = aug["stage"]
    gain = vanishing_loop_gain(float(st["gain_c"]), float(st["gain_b"]))
    entries = aug["effects"] if "effects" in aug else [{"effect": aug["effect"], "params": aug["params"]}]
    types = result_types()
    results = {e["effect"]: types[e["effect"]](**e["params"]) for e in entries if e["effect"] in types}
    return named, results, gain


def fit_candidates() -> tuple:
    """The fit sides (each module's ``FIT``, effects/_fit.EffectFit) of the diagnosis library, in registry order."""
    from . import cross_coupling   # fitted from the record's other drives u_*; not a truth-plant effect of the registry

    return tuple(s.module.FIT for s in REGISTRY.values() if s.library and hasattr(s.module, "FIT")) + (cross_coupling.FIT,)


__all__ = ["fit_candidates", "augmented_from_json", "REGISTRY", "EffectSpec", "EffectConfig", "MeasurementEffectConfig", "NoEffect", "TruthPart", "BoardPart",
           "BoardContext", "names", "get", "parse", "ordered", "truth_parts", "board_parts", "checks", "frequencies", "typical",
           "describe", "compensator_text", "result_types", "random_params", "params_from_result", "SIDES"]
