"""The signal schema: every logged signal's name, SI unit and subsystem group, declared once.

The bottom of the package: the loop's log columns, the recorders' entities, the tables and the
Fig. 3 loop all read this one declaration. The first ``N_CHAIN`` signals are the simulated
hardware's per-sample record (daq/chain.py writes them); the rest are written by the loop.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Signal:
    """One logged signal: ``name``, SI ``unit``, subsystem ``group`` (plant, daq, observer, ...)."""

    name: str
    unit: str
    group: str


def _declare(*rows: tuple[str, str, str]) -> tuple[Signal, ...]:
    return tuple(Signal(*r) for r in rows)


# the truth plant and DAQ record of one sample, in the chain's record order
CHAIN: tuple[Signal, ...] = _declare(
    ("x1", "m", "plant"), ("x2", "m/s", "plant"), ("q", "C", "plant"), ("qh", "C", "plant"),
    ("i", "A", "plant"), ("u_act", "V", "daq"),
    ("v_interferometer", "V", "daq"), ("v_current", "V", "daq"), ("v_interferometer_aa", "V", "daq"),
    ("v_current_aa", "V", "daq"), ("adc_interferometer", "V", "daq"), ("adc_current", "V", "daq"),
    ("x_effect", "m", "plant"),
)
N_CHAIN = len(CHAIN)

# every column of the loop log: the chain's record, then what the board and the loop write
LOG: tuple[Signal, ...] = CHAIN + _declare(
    ("v_dac", "V", "daq"),
    ("x_meas", "m", "daq"), ("i_meas", "A", "daq"), ("q_meas", "C", "daq"),
    ("yr", "m", "reference"), ("dyr", "m/s", "reference"),
    ("xh_x1", "m", "observer"), ("xh_x2", "m/s", "observer"), ("xh_qh", "C", "observer"),
    ("xh_x1b", "m", "observer"), ("xh_qb", "C", "observer"), ("xh_ib", "A", "observer"),
    ("x1b_true", "m", "observer"), ("ib_true", "A", "observer"),
    ("u", "V", "control"), ("du", "V/s", "control"), ("u_star", "V", "control"),
    ("du_star", "V/s", "control"), ("qh_hat", "C", "control"), ("x_reduced", "m", "control"),
    ("s1", "1/s", "control"), ("z1", "m", "control"),
    ("error", "m", "error"), ("error_measured", "m", "error"),
    ("alpha_hat", "1/V", "estimates"), ("beta_hat", "C/V", "estimates"), ("gamma_hat", "C/V^2", "estimates"),
    ("kq_hat", "C/V", "estimates"), ("q0_hat", "C", "estimates"), ("b0bar_hat", "m/(s^2 C)", "estimates"),
    ("beta_iss_hat", "m/(s V)", "estimates"),
    ("P_norm_hyst", "-", "estimates"), ("P_norm_kq", "-", "estimates"), ("P_norm_b0bar", "-", "estimates"),
    ("m2_hyst", "-", "estimates"), ("m2_kq", "-", "estimates"), ("m2_b0bar", "-", "estimates"),
    ("projection", "-", "estimates"),
    ("effect_hat", "m", "effect"), ("u_cmd", "V", "effect"),
)
N_LOG = len(LOG)
COL: dict[str, int] = {s.name: k for k, s in enumerate(LOG)}
UNIT: dict[str, str] = {s.name: s.unit for s in LOG}

# estimate column -> the parameter's name (its true value is recorded as ``<name>_true``)
ESTIMATES: dict[str, str] = {
    "alpha_hat": "alpha", "beta_hat": "beta", "gamma_hat": "gamma", "kq_hat": "kq",
    "q0_hat": "q0", "b0bar_hat": "b0bar", "beta_iss_hat": "beta_iss",
}

# logged on every row, whatever else a run keeps (the RMS reads them)
ERROR_SIGNALS = ("error", "error_measured")
