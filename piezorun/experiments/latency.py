"""The latency budget of a scenario: how long after the board computes a voltage the stage (and the
interferometer reading) follows it, from the board's nominal model of its chain.

On the triangle's ramps (speed v = 4 A f) a loop that tracks y_r with a lag tau has the error -v tau,
a square wave of RMS v tau: the floor of the compensated scenarios once hysteresis is gone. Parts
(low-frequency group delays, the board's nominal values):
- computation delay: the output waits ``computation_delay`` samples (DS1103: the next interrupt);
- DAC hold: a zero-order hold acts T/2 late on average;
- reconstruction filter and amplifier (the drive), the stage's mechanics a1/a0bar;
- anti-aliasing filter: only the measured position lags by it;
- ISS: the law anticipates its reduced model's lag 1/a0bar' (the model (24) is first order, the
  stage's low-frequency lag is a1/a0bar ~ 4 us): a lead of 1/a0bar'.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import AmplifierConfig, Config
from ..daq.amplifier import drive
from ..lti import butterworth


def group_delay(sys) -> float:
    """-H'(0)/H(0) [s] of a continuous LTI (A, B, C) with D = 0: its low-frequency lag."""
    if sys.order == 0:
        return 0.0
    Ainv_B = np.linalg.solve(sys.A, sys.B)
    h0 = -float(sys.C @ Ainv_B)
    h1 = -float(sys.C @ np.linalg.solve(sys.A, Ainv_B))
    return -h1 / h0


@dataclass(frozen=True)
class Budget:
    delay: float          # computation delay [s]
    hold: float           # DAC zero-order hold [s]
    reconstruction: float # [s]
    amplifier: float      # [s]
    mechanics: float      # [s]
    iss_lead: float       # [s], negative: the ISS law's anticipation of its reduced model
    anti_aliasing: float  # [s], measured position only

    @property
    def true(self) -> float:
        """Lag of the stage position behind the board's command [s]."""
        return self.delay + self.hold + self.reconstruction + self.amplifier + self.mechanics + self.iss_lead

    @property
    def measured(self) -> float:
        """Lag of the interferometer reading [s]."""
        return self.true + self.anti_aliasing


def budget(cfg: Config, use_iss: bool) -> Budget:
    """The latency budget of a scenario of ``cfg`` (ISS or feedforward)."""
    T = 1.0 / cfg.daq.sample_rate_hz
    rc, aa = cfg.daq.reconstruction, cfg.daq.anti_aliasing
    recon = group_delay(drive(rc, AmplifierConfig(gain=1.0, bandwidth_hz=0.0))) if rc.order else 0.0
    full = group_delay(drive(rc, AmplifierConfig(gain=1.0, bandwidth_hz=cfg.amplifier.bandwidth_hz)))
    p = cfg.plant
    return Budget(
        delay=cfg.experiment.computation_delay * T, hold=0.5 * T, reconstruction=recon,
        amplifier=full - recon, mechanics=p.a1 / p.a0bar,
        iss_lead=-1.0 / math.sqrt(p.a0bar) if use_iss else 0.0,
        anti_aliasing=group_delay(butterworth(aa.order, aa.cutoff_hz)) if aa.order else 0.0,
    )


def preview(cfg: Config, use_iss: bool) -> float:
    """How far a *_preview row aims the reference ahead [s]: the budget's lag of the true position in
    whole samples (the triangle's corners stay on samples), never back: a preview advances the
    reference (the ISS at 50 kHz already leads by 14 us: no preview)."""
    T = 1.0 / cfg.daq.sample_rate_hz
    return max(round(budget(cfg, use_iss).true / T), 0) * T


def scan_speed(cfg: Config) -> float:
    """|dy_r/dt| of the triangle [m/s]: 4 A f."""
    r = cfg.reference
    return 4.0 * r.amplitude * r.frequency_hz
