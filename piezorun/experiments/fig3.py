"""Fig. 3 of the paper: applied voltage vs measured charge, and vs the model (15) with the identified parameters."""

from __future__ import annotations

import numpy as np

from ..plant.hysteresis import modified_from_original, qh_path


# what voltage_charge_loop reads of a result: whole signals, and final estimates
LOOP_SIGNALS = ("u_act", "q_meas", "xh_qb")
LOOP_FINALS = ("alpha_hat", "beta_hat", "gamma_hat")


def voltage_charge_loop(result, frequency_hz: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(u_act [V], measured charge [C], model charge [C]) over the last period of the window.

    Measured: integrated current minus the observer's charge-bias estimate. Model: (15)
    with the final estimates (alpha, beta, gamma) via (16), driven by the actuator
    voltage from the start of the run (the stage starts in its virgin state).
    """
    u = np.ascontiguousarray(result.signal("u_act"))   # a column of the log: qh_path takes one layout
    a, b, c = modified_from_original(result.final("alpha_hat"), result.final("beta_hat"), result.final("gamma_hat"))
    model = c * u + qh_path(u, 0.0, a, b)
    measured = result.signal("q_meas") - result.signal("xh_qb")
    w = result.window.copy()
    if frequency_hz:
        w &= result.t >= result.t[-1] - 1.0 / frequency_hz
    return u[w], measured[w], model[w]
