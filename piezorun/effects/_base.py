"""What every effect module declares with: strict parameter models, result fields with units, and the
truth / board contributions the chain and the board merge (effects/__init__.py)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Annotated, Any, Callable

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict


def _integral(v: object) -> object:
    # a float with an integral value counts as the integer (sweep grids produce floats)
    if type(v) is float and math.isfinite(v) and v.is_integer():
        return int(v)
    return v


Int = Annotated[int, BeforeValidator(_integral)]
"""An integer field: strict (no strings, no booleans), but 4.0 reads as 4."""


class Strict(BaseModel):
    """A config table: unknown keys refused, no coercion of strings or booleans, finite numbers."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class Problems(ValueError):
    """Raised by a cross-field validator: (key relative to the model or None, constraint) pairs,
    each reported as its own line by config.from_dict."""

    def __init__(self, items: list[tuple[str | None, str]]):
        self.items = items
        super().__init__("; ".join(m if k is None else f"{k}: {m}" for k, m in items))


def unit(u: str, default: Any = dataclasses.MISSING, **kw):
    """A dataclass field of a Result with its unit in the metadata (diagnosis.json's ``units``)."""
    if default is dataclasses.MISSING and "default_factory" not in kw:
        return field(metadata={"unit": u}, **kw)
    return field(default=default, metadata={"unit": u}, **kw)


@dataclass(frozen=True)
class TruthPart:
    """An effect's contribution to the truth plant (plant/truth_effects.py, daq/chain.py).

    creep: (gain [m/V], tau [s]) per element on the actuator voltage; mode2: FOH of a second mode
    driven by the charge [m per C]; rate_width: rate term of the width of (15) [s/V];
    amplifier_bandwidth_hz: the drive's bandwidth with the load [Hz]; delay: loop delay [samples of
    the chain]; disturbance(n, h, rng): stage displacement not caused by the input [m] on n nodes of
    step h [s]; sensor(x): a static map of the measured position [m -> m].
    """

    creep: tuple[tuple[float, float], ...] = ()
    mode2: Any = None
    rate_width: float | None = None
    amplifier_bandwidth_hz: float | None = None
    delay: int = 0
    disturbance: Callable[[int, float, np.random.Generator], np.ndarray] | None = None
    sensor: Callable[[np.ndarray], np.ndarray] | None = None


@dataclass(frozen=True)
class BoardContext:
    """What a compensator needs of the board (passed in: effects sit below control).

    T [s] controller period; computation_delay [samples]; amplifier_bandwidth_hz the nominal drive's
    [Hz] (0 ideal); lag(f_hz) the board's filters' delay at f [s]; ec the kernels' module
    (control/effect_compensation.py); bias_walk the interferometer bias walk the board assumes (its
    observer's q_x1b) [m^2/s] and quiet the quiet segment its zero is averaged over [s]."""

    T: float
    computation_delay: int
    amplifier_bandwidth_hz: float
    lag: Callable[[float], float]
    ec: Any
    bias_walk: float = 0.0
    quiet: float = 0.0


@dataclass(frozen=True)
class BoardPart:
    """An effect's compensator on the board: a prefilter block PF (after the hysteresis compensator),
    an estimator block DE, the loop delay the board's model knows [samples], a filter of the reference
    (ContinuousLTI) and how far the reference is aimed ahead [s]."""

    PF: np.ndarray | None = None
    DE: np.ndarray | None = None
    delay: int = 0
    reference_filter: Any = None
    preview: float = 0.0
