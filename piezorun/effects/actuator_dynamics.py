"""Actuator dynamics: the amplifier's first-order bandwidth with the capacitive load, and a loop delay
of whole samples between the commanded and the actuator voltage (before (15)).

Compensation: the board's model of the applied voltage at the shares of the diagnosed delay and slow drive
it finds in the measured current (online, control/effect_compensation.pack_actuator, delay_check), the
reference aimed ahead by the delay's share and the feedforward's also by the slow drive's share of its
extra lag. (A discrete lead after the hysteresis compensator, ``actuator_lead``, made the slow drive
sample like the nominal one, but its high-frequency gain ~10 clipped the current ADC of a stage with the
nominal drive on 27-42 % of the samples: no harm FAILed by 140-780x.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from ._base import BoardContext, BoardPart, Int, Strict, TruthPart, unit
from ._fit import QUASI_STATIC_REASON, EffectFit, NLParam, bounds, grid_best  # noqa: F401  (the fit side, below)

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
COMPENSATOR = ("the board's model of the applied voltage at the share of the slow drive it finds in the measured "
               "current (Kalman filter), the feedforward aimed ahead by that share of its lag; the extra delay "
               "at the share the measured current supports (the model's current shifted by each whole sample "
               "of it, the slow drive fitted at each), the reference aimed ahead by that share")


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


def frequencies(p: Params) -> list[tuple[str, float, str]]:
    """The amplifier's bandwidth is an analog frequency of the truth plant (0 = ideal, not checked)."""
    return [("actuator_bandwidth_hz", p.actuator_bandwidth_hz, "grid")]


def check(p: Params, *, computation_delay: int | None, **_) -> list[tuple[str, str]]:
    """The board's delay line (closed loop only: computation_delay None for a recording)."""
    if computation_delay is not None and computation_delay + p.actuator_delay > MAX_LOOP_DELAY:
        return [("actuator_delay", f"experiment.computation_delay + actuator_delay must be at most {MAX_LOOP_DELAY} samples")]
    return []


def compensator(p: Params, ctx: BoardContext) -> BoardPart:
    """The slow drive and the delay checked online (control/effect_compensation.pack_actuator: the
    board's model of the applied voltage at the shares of the diagnosed drive and delay it finds in the
    measured current; the reference aimed ahead by the delay's share, the feedforward's also by the slow
    drive's share of its extra lag)."""
    ec = ctx.ec
    if p.actuator_bandwidth_hz <= 0 and p.actuator_delay == 0:
        return BoardPart()
    pf = ec.pack_actuator(p.actuator_bandwidth_hz, ctx.amplifier_bandwidth_hz, p.actuator_delay, ctx.T)
    # the delay is the PF block's (control/effect_compensation.delay_check: the board's voltage model at the
    # share of it the measured current supports), not the board's rings; the scan is aimed ahead by the
    # diagnosed delay and the board steps its reference back by the unsupported share
    return BoardPart(PF=pf, delay=0, preview=p.actuator_delay * ctx.T)


def from_result(r: ActuatorDynamics, *, static_gain: float, rate_hz: float) -> dict:
    """Bandwidth [Hz]; the delay [s] in controller samples at ``rate_hz`` (rounded)."""
    return {"actuator_bandwidth_hz": r.bandwidth_hz, "actuator_delay": int(round(r.delay_s * rate_hz))}


def describe(p: Params) -> str:
    return f"amplifier bandwidth with the load {p.actuator_bandwidth_hz:.4g} Hz, extra loop delay {p.actuator_delay} samples"


def random(rng) -> dict:
    return {"actuator_bandwidth_hz": float(rng.uniform(300, 2000)), "actuator_delay": int(rng.integers(0, 3))}


# ----------------------------------------------------------------------------- fit side (analysis/diagnose)

TAU_IDEAL = 1e-7   # [s] the amplifier's time constant at which it counts as ideal (a pure delay remains)
TAU_MAX = 3e-3     # [s] search bound of the amplifier's time constant
TAU_PHYSICAL = 3e-2  # [s] physical bound (a 5 Hz amplifier)
DELAYS = range(4)  # whole samples of delay screened first
DELAY_MAX = 32     # [samples] the screen goes on, DELAYS' length at a time, while a refined start's delay is its largest
TAU_SCREEN = (TAU_IDEAL, 3e-5, 1e-4, 2e-4, 4e-4, 8e-4)   # [s] time constants screened per delay and timing
# [s] time constants screened on the measured current (linear solves, no mechanics), 1.27x apart
# (calibration: a start within 13 % of the amplifier's time constant; the joint fit refines it)
TAU_CURRENT = (TAU_IDEAL,) + tuple(float(t) for t in np.geomspace(1e-5, TAU_MAX, 25))


def _lag_traded(pb, nl: np.ndarray, tau: float, dt: float, nl_lo: np.ndarray, nl_hi: np.ndarray) -> np.ndarray | None:
    """The parent's mechanics with an amplifier of time constant ``tau`` [s] and ``dt`` [s] more pure
    delay than the parent's taken out of them: a fit without the amplifier bends the first mode (6)
    to mimic its lag (zeta 0.068 -> 0.78 at a 4.6 kHz amplifier on a 7.7 kHz mode). Below the mode,
    ln W(s) = -p1 s - (p2 - p1^2 / 2) s^2 + O(s^3) with p1 = 2 zeta / w1, p2 = 1 / w1^2, an amplifier adds
    -tau s + tau^2 s^2 / 2 and a delay -dt s: (p1, p2) are solved so that the candidate's drive path
    and mechanics match the parent's to second order. None on a quasi-static record, for an ideal
    amplifier, or when no damped mode matches (the screen's other mechanics cover it)."""
    if pb.quasi_static or tau <= TAU_IDEAL:
        return None
    _, a0bar, a1 = pb.mech(nl)
    P1, P2 = a1 / a0bar, 1.0 / a0bar
    p1 = P1 - tau - dt
    p2 = P2 - P1 * P1 / 2 + p1 * p1 / 2 + tau * tau / 2
    if not (p1 > 0 and p2 > 0):
        return None
    w1 = 1.0 / math.sqrt(p2)
    out = np.array(nl, dtype=float)
    out[1] = min(max(math.log(w1 / (2 * math.pi)), nl_lo[1]), nl_hi[1])
    out[2] = min(max(math.log(p1 * w1 / 2), nl_lo[2]), nl_hi[2])
    return out


class Fit(EffectFit):
    """The drive path: a delay of whole samples (0-3, screened further while one of the two best is the
    largest, up to DELAY_MAX) and a first-order amplifier (time constant
    TAU_IDEAL .. TAU_MAX, log) before the actuator. The (delay, time constant) grid is screened with
    the mechanics both at the parent's optimum and at the first look's (a nominal fit may have bent
    the mechanics to mimic the lag); the best points of the two best drive paths are refined, the
    best screened point of the parent's mechanics with the lag traded out of them (:func:`_lag_traded`),
    and, with a current column, the drive path that best explains the current (8) (TAU_CURRENT, the
    parent's mechanics with its lag traded out)."""

    name = NAME
    refine = 4   # the two best drive paths as screened, the best of the traded mechanics, the current's
    max_nfev = 30
    refits_nuisances = True   # its gain and phase near 0.45 fs are what the timing and the low-pass shape
    reopens_mechanics = True   # a quasi-static first look's mechanics are judged with this drive path (try_mechanics)

    def admissible(self, pb):
        return QUASI_STATIC_REASON if pb.quasi_static else None

    def nl_params(self, pb):
        return [NLParam("actuator_time_constant")]

    def k_added(self, pb):
        return 2

    def bounds(self, pb, parent):
        return bounds([math.log(TAU_IDEAL)], [math.log(TAU_MAX)], [math.log(TAU_IDEAL)], [math.log(TAU_PHYSICAL)])

    def guess(self, pb, parent, b):
        spec = parent.spec + (self,)
        look = parent.nl.copy()
        nl_t, _, _ = pb.nominal_bounds()
        look[1:pb.k_nominal] = nl_t[1:]
        # per distinct drive path (u held or not, total delay in fine steps): its best screened point;
        # the record's u->x timing (diagnose/delay.py) may have taken up the amplifier's lag, so the
        # candidate re-chooses it among the record's, linear with none, and the record's sub-sample part.
        # One total delay split two ways is one model: the whole samples are the stage's (the smaller shift)
        best_of: dict[tuple[bool, float], tuple[float, np.ndarray, dict]] = {}
        fine = pb.fine
        timings = {(pb.hold, pb.shift), (False, 0), (pb.hold, pb.shift - fine * round(pb.shift / fine))}
        _, nl_lo, nl_hi = pb.nominal_bounds()
        h = pb.T / fine

        def pure(hold: bool, sh: float, d: int = 0) -> float:
            # the drive path's pure delay [s]: a held u is half a sample later than a linear one
            return d * pb.T + sh * h + (pb.T / 2 if hold else 0.0)
        traded = None

        def screen(delays) -> None:
            # the delay innermost: from the second its columns are the first one's read later (Problem.delays_as_shifts),
            # and the charge of a (timing, time constant) serves the three mechanics
            nonlocal traded
            for hold, sh in sorted(timings):
                for tau in TAU_SCREEN:
                    for mech in (look, parent.nl, None):
                        if mech is None and (hold, sh) != (pb.hold, pb.shift):
                            continue   # the traded start is kept at the record's own timing only (below)
                        for d in delays:
                            m = mech if mech is not None else _lag_traded(
                                pb, parent.nl, tau, pure(hold, sh, d) - pure(pb.hold, pb.shift), nl_lo, nl_hi)
                            if m is None:
                                continue
                            s = np.r_[m, math.log(tau)]
                            ch = {"delay": d, "shift": sh, "hold": hold}
                            e = float(np.sum(pb.residual_ident(spec, s, dict(parent.extra, **{self.name: ch})) ** 2))
                            if mech is None:
                                # at the record's own timing (fitted): its share of the lag is not traded
                                if traded is None or e < traded[0]:
                                    traded = (e, s, ch)
                                continue
                            key = (hold, d * fine + sh)
                            old = best_of.get(key)
                            if old is None or e < old[0] or (e == old[0] and abs(sh) < abs(old[2]["shift"])):
                                best_of[key] = (e, s, ch)
        # the screens take a delay's columns from the second as the first one's read later (Problem.delays_as_shifts)
        with pb.delays_as_shifts():
            delays = DELAYS
            screen(delays)
            # a latency beyond the first screen (a DAQ's and an amplifier's together: blindC dev2 rec05, 3.9 samples
            # at 39 kHz, read as creep): screened further while a start refined below (the two best) has the
            # largest delay screened
            while (any(best_of[k][2]["delay"] == max(delays) for k in sorted(best_of, key=lambda k: best_of[k][0])[:2])
                   and max(delays) + 1 < DELAY_MAX):
                delays = range(max(delays) + 1, min(max(delays) + 1 + len(DELAYS), DELAY_MAX))
                screen(delays)
            order = sorted(best_of, key=lambda k: best_of[k][0])
            out = [(best_of[k][1], best_of[k][2]) for k in order][:2]
            # the traded mechanics are refined whatever their screened SSE: with the mechanics held, a start
            # near the amplifier's optimum screens 100x worse than the bent parent (a narrow valley), and from
            # it the joint fit reaches it (nullfp-like stage: 0.60 of the parent's SSE, the truth's start's)
            out += [traded[1:]] if traded is not None else []
            # the measured current (8) sees the drive path but not the mechanics: its best (delay, time
            # constant, timing) is a start independent of how the mechanics bent, the lag traded out of them
            cur = None
            for hold, sh in sorted(timings):
                for tau in TAU_CURRENT:   # the delay innermost: two charges per time constant (delays_as_shifts)
                    for d in range(max(delays) + 1):
                        e = pb.current_sse(self.drive(pb, [math.log(tau)], {"delay": d, "shift": sh, "hold": hold}),
                                           float(np.exp(parent.nl[0])))
                        if e is None:
                            return out
                        if cur is None or e < cur[0]:
                            cur = (e, tau, {"delay": d, "shift": sh, "hold": hold})
        _, tau, ch = cur
        m = _lag_traded(pb, parent.nl, tau, pure(ch["hold"], ch["shift"], ch["delay"]) - pure(pb.hold, pb.shift),
                        nl_lo, nl_hi)
        return out + [(np.r_[parent.nl if m is None else m, math.log(tau)], ch)]

    def drive(self, pb, v, extra):
        # at TAU_IDEAL (its lower bound) the amplifier is ideal: the parent's drive path exactly (the
        # continuous amplifier, model.amplifier_linear, would still lag it by 0.1 us)
        tau = float(np.exp(v[0]))
        return (int(extra.get("delay", 0)), 0.0 if tau <= TAU_IDEAL * (1 + 1e-9) else 1.0 / (2 * math.pi * tau),
                float(extra.get("shift", pb.shift)), bool(extra.get("hold", pb.hold)))

    def bound_is_value(self, label, side, extra):
        # an ideal amplifier behind a whole-sample delay: the lower bound is the value 0
        return label == "actuator_time_constant" and side == "lower" and extra.get("delay", 0) >= 1

    def params(self, pb, v, extra):
        return {"actuator_bandwidth_hz": 1.0 / (2 * math.pi * float(np.exp(v[0]))),
                "actuator_delay": int(extra.get("delay", 0))}

    def result(self, pb, f):
        v = pb.split(f.spec, f.nl)[f.spec.index(self)]
        ideal = v[0] - math.log(TAU_IDEAL) <= math.log1p(0.01)
        return Result(bandwidth_hz=0.0 if ideal else f.params["actuator_bandwidth_hz"],
                                delay_samples=int(f.params["actuator_delay"]), sample_rate_hz=1.0 / pb.T)


FIT = Fit()
