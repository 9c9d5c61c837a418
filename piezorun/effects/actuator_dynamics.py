"""Actuator dynamics: the amplifier's first-order bandwidth with the capacitive load, and a loop delay
of whole samples between the commanded and the actuator voltage (before (15)).

Compensation: a discrete lead after the hysteresis compensator (the slow drive then samples like the
nominal one), the delay aimed ahead on the scan and known to the regressors.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

from pydantic import Field

from ._base import BoardContext, BoardPart, Int, Strict, TruthPart, unit

NAME = "actuator_dynamics"
side = "actuator"
library = True
board_prefilter = True   # its compensator takes the board's one prefilter block (PF)
MAX_LOOP_DELAY = 6   # computation delay + this delay [controller samples]: the board's delay line


class Params(Strict):
    """In [measurement] the delay counts samples of the recording, in the closed loop controller samples."""

    name: Literal["actuator_dynamics"] = Field(..., description="effect [-]")
    actuator_bandwidth_hz: float = Field(0.0, ge=0, description="amplifier bandwidth with the load [Hz]; 0 = ideal")
    actuator_delay: Int = Field(0, ge=0, le=10, description="loop delay [samples]")

    def closed_loop(self, controller_per_record: float) -> "Params":
        """The same unit in the closed loop: the delay in controller samples (rounded)."""
        return self.model_copy(update={"actuator_delay": int(round(self.actuator_delay * controller_per_record))})


TYPICAL = {"actuator_bandwidth_hz": 800.0, "actuator_delay": 2}
COMPENSATOR = ("discrete lead after the hysteresis compensator (the slow drive then samples like the "
               "nominal one); the extra delay aimed ahead on the scan and known to the regressors")


@dataclass(frozen=True, kw_only=True)
class ActuatorDynamics:
    name: ClassVar[str] = NAME
    bandwidth_hz: float = unit("Hz")       # 0: ideal (a pure delay)
    delay_samples: int = unit("samples of the record")
    sample_rate_hz: float = unit("Hz")

    @property
    def delay_s(self) -> float:
        return self.delay_samples / self.sample_rate_hz



Result = ActuatorDynamics   # what `diagnose` reports of this effect (diagnosis.json)

def truth(p: Params, *, stage, gain: float, h: float) -> TruthPart:
    return TruthPart(amplifier_bandwidth_hz=p.actuator_bandwidth_hz if p.actuator_bandwidth_hz > 0 else None,
                     delay=p.actuator_delay)


def check(p: Params, *, computation_delay: int | None, **_) -> list[tuple[str, str]]:
    """The board's delay line (closed loop only: computation_delay None for a recording)."""
    if computation_delay is not None and computation_delay + p.actuator_delay > MAX_LOOP_DELAY:
        return [("actuator_delay", f"experiment.computation_delay + actuator_delay must be at most {MAX_LOOP_DELAY} samples")]
    return []


def compensator(p: Params, ctx: BoardContext) -> BoardPart:
    ec = ctx.ec
    pf = (ec.pack_prefilter(ec.actuator_lead(p.actuator_bandwidth_hz, ctx.amplifier_bandwidth_hz, ctx.T), ec.PF_AFTER_HC)
          if p.actuator_bandwidth_hz > 0 else None)
    return BoardPart(PF=pf, delay=p.actuator_delay, preview=p.actuator_delay * ctx.T)


def from_result(r: ActuatorDynamics, *, static_gain: float, rate_hz: float) -> dict:
    """Bandwidth [Hz]; the delay [s] in controller samples at ``rate_hz`` (rounded)."""
    return {"actuator_bandwidth_hz": r.bandwidth_hz, "actuator_delay": int(round(r.delay_s * rate_hz))}


def describe(p: Params) -> str:
    return f"amplifier bandwidth with the load {p.actuator_bandwidth_hz:.4g} Hz, extra loop delay {p.actuator_delay} samples"


def random(rng) -> dict:
    return {"actuator_bandwidth_hz": float(rng.uniform(300, 2000)), "actuator_delay": int(rng.integers(0, 3))}
