"""Section 9 as an error decomposition: which mechanism a tracking error shows.

The error e(t) over the evaluation window is fitted by least squares as

    e = e_0 + g y_r - tau dy_r/dt + r(t)

- offset e_0 [m]: a constant the scan does not scale (bias, unobservable drift, charge constant);
- gain g [-]: a static-gain error of the loop (an estimate off by g scales the whole scan, its
  0.7 um mean included: 1 % is 7 nm of offset-like error);
- lag tau [s]: the error of a position that lags the reference by tau (latency, a velocity error,
  a du/dt with the wrong sign: on a triangle all show as a square wave in phase with dy_r/dt);
- residual r: what none of them explains (hysteresis left, noise, turn-around transients).

A gain error and a velocity error are told apart because on a triangle y_r - mean is a triangle and
dy_r/dt a square wave: the two are orthogonal over whole periods; the offset and the gain are told
apart by y_r's variation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Decomposition:
    offset: float          # e_0 [m]
    gain: float            # g [-]
    lag: float             # tau [s] (positive: the position lags the reference)
    residual_rms: float    # RMS of r [m]
    rms: float             # RMS of e [m]

    def parts_rms(self, yr: np.ndarray, dyr: np.ndarray) -> tuple[float, float, float]:
        """RMS [m] of the offset, gain and lag terms on the reference (yr, dyr)."""
        g = self.gain * yr
        lag = self.lag * dyr
        return abs(self.offset), float(np.sqrt(np.mean(g**2))), float(np.sqrt(np.mean(lag**2)))


def decompose(e: np.ndarray, yr: np.ndarray, dyr: np.ndarray) -> Decomposition:
    """Least-squares fit of e [m] on (1, y_r [m], -dy_r/dt [m/s]) over the given samples."""
    e = np.asarray(e, dtype=float)
    if len(e) < 3 or not np.all(np.isfinite(e)):
        return Decomposition(math.nan, math.nan, math.nan, math.nan, math.nan)
    X = np.column_stack([np.ones_like(e), np.asarray(yr, dtype=float), -np.asarray(dyr, dtype=float)])
    coef, *_ = np.linalg.lstsq(X, e, rcond=None)
    r = e - X @ coef
    return Decomposition(float(coef[0]), float(coef[1]), float(coef[2]), float(np.sqrt(np.mean(r**2))),
                         float(np.sqrt(np.mean(e**2))))


def of_result(r, signal: str = "error") -> Decomposition:
    """Decomposition of a ScenarioResult's error signal over its evaluation window."""
    if r.status != "ok":
        return Decomposition(math.nan, math.nan, math.nan, math.nan, math.nan)
    w = r.window
    return decompose(r.signal(signal)[w], r.signal("yr")[w], r.signal("dyr")[w])
