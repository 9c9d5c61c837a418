"""Voltage amplifier (PDL200, section 7.1): gain [V/V] with an optional first-order bandwidth."""

from __future__ import annotations

from ..config import AmplifierConfig, FilterConfig
from ..lti import ContinuousLTI, butterworth, first_order, series


def amplifier(cfg: AmplifierConfig) -> ContinuousLTI:
    """gain/(1 + s/(2 pi f_a)) with the stack as capacitive load folded into f_a."""
    return first_order(cfg.gain, cfg.bandwidth_hz)


def drive(reconstruction: FilterConfig, amp: AmplifierConfig) -> ContinuousLTI:
    """DAC voltage -> reconstruction filter -> amplifier -> actuator voltage [V/V]."""
    return series(butterworth(reconstruction.order, reconstruction.cutoff_hz), amplifier(amp))
