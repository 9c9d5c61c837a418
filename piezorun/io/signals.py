"""The recorded signal table: every column of the loop log plus true parameter values.

Both recording writers consume this one table, so Rerun and MCAP carry the same
signals with the same names and units. Entities group signals by subsystem and
quantity, e.g. ``/plant/position`` or ``/estimates/alpha``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..signals import COL, ESTIMATES, LOG

_QUANTITY = {
    "m": "position", "m/s": "velocity", "C": "charge", "A": "current", "V": "voltage", "V/s": "voltage_rate",
    "1/s": "rate", "-": "value",
}


@dataclass(frozen=True)
class Signal:
    name: str
    unit: str
    entity: str      # e.g. /plant/position
    column: int      # column of the loop log, or -1 for a true value


def _entity(name: str, unit: str, group: str) -> str:
    if group == "estimates":
        if name in ESTIMATES:
            return f"/estimates/{ESTIMATES[name]}"
        return "/estimates/rls"
    if group == "observer" and name in ("x1b_true", "ib_true"):
        return f"/observer/{_QUANTITY[unit]}"
    return f"/{group}/{_QUANTITY.get(unit, 'value')}"


def signal_specs() -> tuple[Signal, ...]:
    """Every recorded signal, in table order: the loop log, then the true parameter values."""
    out = [Signal(s.name, s.unit, _entity(s.name, s.unit, s.group), COL[s.name]) for s in LOG]
    for est, par in ESTIMATES.items():
        unit = LOG[COL[est]].unit
        out.append(Signal(f"{par}_true", unit, f"/estimates/{par}", -1))
    return tuple(out)


SPECS = signal_specs()
NAMES = tuple(s.name for s in SPECS)


def table(log: np.ndarray, truth: dict, t: np.ndarray | None = None) -> np.ndarray:
    """(n, len(SPECS)) array: the log's columns followed by constant true-value columns; with ``t``
    [s], (n, 1 + len(SPECS)) with t first (an MCAP message's fields, io/mcap_writer.FIELDS)."""
    n = log.shape[0]
    j0 = 0 if t is None else 1
    out = np.empty((n, j0 + len(SPECS)))
    if t is not None:
        out[:, 0] = t
    m = log.shape[1]
    out[:, j0:j0 + m] = log
    for j, s in enumerate(SPECS[m:], start=m):
        par = s.name[: -len("_true")]
        est = next(k for k, v in ESTIMATES.items() if v == par)
        out[:, j0 + j] = truth.get(est, np.nan)
    return out


def entities() -> dict[str, list[int]]:
    """Entity path -> indices into SPECS, in table order."""
    groups: dict[str, list[int]] = {}
    for j, s in enumerate(SPECS):
        groups.setdefault(s.entity, []).append(j)
    return groups


# what each signal is, in words (the viewer's series names read "words (symbol) [unit]")
WORDS: dict[str, str] = {
    "x1": "stage position", "x2": "stage velocity", "q": "charge", "qh": "hysteretic charge", "i": "current",
    "u_act": "actuator voltage", "v_interferometer": "interferometer output", "v_current": "current sensor output",
    "v_interferometer_aa": "interferometer after anti-aliasing", "v_current_aa": "current sensor after anti-aliasing",
    "adc_interferometer": "interferometer ADC reading", "adc_current": "current ADC reading",
    "x_effect": "displacement of the plant effect", "v_dac": "DAC output", "x_meas": "measured position",
    "i_meas": "measured current", "q_meas": "measured charge", "yr": "reference", "dyr": "reference rate",
    "xh_x1": "estimated position", "xh_x2": "estimated velocity", "xh_qh": "estimated hysteretic charge",
    "xh_x1b": "estimated position sensor bias", "xh_qb": "estimated charge bias", "xh_ib": "estimated current bias",
    "x1b_true": "true position sensor bias", "ib_true": "true current bias", "u": "control signal",
    "du": "control signal rate", "u_star": "compensated command", "du_star": "compensated command rate",
    "qh_hat": "compensator's hysteretic charge", "x_reduced": "reduced model position", "s1": "sliding variable",
    "z1": "ISS state", "error": "tracking error", "error_measured": "measured tracking error",
    "alpha_hat": "hysteresis rate estimate", "beta_hat": "hysteresis width estimate",
    "gamma_hat": "hysteresis slope estimate", "kq_hat": "charge gain estimate", "q0_hat": "charge offset estimate",
    "b0bar_hat": "mechanics gain estimate", "beta_iss_hat": "ISS gain estimate",
    "P_norm_hyst": "hysteresis RLS covariance norm", "P_norm_kq": "charge-gain RLS covariance norm",
    "P_norm_b0bar": "mechanics RLS covariance norm", "m2_hyst": "hysteresis RLS normalisation",
    "m2_kq": "charge-gain RLS normalisation", "m2_b0bar": "mechanics RLS normalisation",
    "projection": "projection active", "effect_hat": "estimated effect", "u_cmd": "effect-compensated command",
}


def label(name: str, unit: str) -> str:
    """Series name in the viewer: ``stage position (x1) [nm]`` (a true value: ``true alpha (alpha_true)``)."""
    words = WORDS.get(name) or (f"true {name[:-len('_true')]}" if name.endswith("_true") else name)
    return f"{words} ({name}) [{unit}]"


def label_name(text: str) -> str:
    """The signal name in a series name of :func:`label` (or of the older ``x1 [nm]``)."""
    head = text.partition(" [")[0]
    if head.endswith(")") and " (" in head:
        return head[head.rindex(" (") + 2:-1]
    return head


# SI unit -> (unit shown in the Rerun viewer, factor): positions and errors in nm, charge in µC,
# current in mA, as the paper's figures read; MCAP and the tables keep SI (and say so)
DISPLAY: dict[str, tuple[str, float]] = {
    "m": ("nm", 1e9), "m/s": ("µm/s", 1e6), "C": ("µC", 1e6), "A": ("mA", 1e3),
}


def display(unit: str) -> tuple[str, float]:
    """(viewer unit, factor from SI) of a signal's SI ``unit``; unchanged if not listed."""
    return DISPLAY.get(unit, (unit, 1.0))


def time_ns(t: np.ndarray) -> np.ndarray:
    """Simulation time as int64 nanoseconds."""
    return np.round(np.asarray(t) * 1e9).astype(np.int64)
