"""Section 9 as an error decomposition: which mechanism a tracking error shows.

The error e(t) over the evaluation window is split into centred, mutually orthogonal terms

    e = e_0 + g (y_r - <y_r>) + tau d(t) + r(t),    <e^2> = e_0^2 + <(g y_c)^2> + <(tau d)^2> + <r^2>

- offset e_0 [m]: the window mean of e (bias, unobservable drift, charge constant, and the share of a
  static-gain error on y_r's 0.7 um mean: a gain error off by 1 % moves the offset by 7 nm);
- gain g [-]: the static-gain error seen on the scan's variation y_c = y_r - <y_r> (a triangle);
- lag tau [s]: the error of a position that lags the reference by tau (latency, a velocity error, a
  du/dt with the wrong sign: on a triangle all show as a square wave in phase with -dy_r/dt); d is
  -dy_r/dt with its mean and its projection on y_c removed (Gram-Schmidt in the order offset, gain,
  lag), so tau equals the least-squares coefficient of -dy_r/dt in the joint fit;
- residual r: what none of them explains (hysteresis left, noise, turn-around transients), orthogonal
  to the three.

The squares of the four RMS terms add up to the total's (orthogonality, tested to 1e-9). The previous
split fitted (1, y_r, -dy_r/dt) uncentred: its "gain" term g y_r carried y_r's mean and could exceed the
total (13.5 nm of a 9.04 nm error, issue 23).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Decomposition:
    offset: float          # e_0 [m], the window mean of e
    gain: float            # g [-], on the centred reference
    lag: float             # tau [s] (positive: the position lags the reference)
    residual_rms: float    # RMS of r [m]
    rms: float             # RMS of e [m]
    gain_rms: float = math.nan   # RMS of the gain term g y_c [m]
    lag_rms: float = math.nan    # RMS of the lag term tau d [m]

    @property
    def offset_rms(self) -> float:
        """RMS of the offset term [m]: |e_0|."""
        return abs(self.offset)

    def parts_rms(self) -> tuple[float, float, float, float]:
        """RMS [m] of the offset, gain, lag and residual terms; their squares sum to rms**2."""
        return self.offset_rms, self.gain_rms, self.lag_rms, self.residual_rms


_NAN = Decomposition(math.nan, math.nan, math.nan, math.nan, math.nan)


def decompose(e: np.ndarray, yr: np.ndarray, dyr: np.ndarray) -> Decomposition:
    """Orthogonal split of e [m] into offset, gain on y_r - <y_r> [m], lag on -dy_r/dt [m/s] (module
    docstring), over the given samples."""
    e = np.asarray(e, dtype=float)
    if len(e) < 3 or not np.all(np.isfinite(e)):
        return _NAN
    yc = np.asarray(yr, dtype=float) - np.mean(yr)
    d = -np.asarray(dyr, dtype=float)
    d = d - np.mean(d)
    syy = float(yc @ yc)
    if syy > 0:
        d = d - (float(d @ yc) / syy) * yc
    sdd = float(d @ d)
    e0 = float(np.mean(e))
    ec = e - e0
    g = float(ec @ yc) / syy if syy > 0 else 0.0
    tau = float(ec @ d) / sdd if sdd > 0 else 0.0
    r = ec - g * yc - tau * d
    n = len(e)
    return Decomposition(e0, g, tau, float(np.sqrt(r @ r / n)), float(np.sqrt(e @ e / n)),
                         gain_rms=abs(g) * math.sqrt(syy / n), lag_rms=abs(tau) * math.sqrt(sdd / n))


def of_result(r, signal: str = "error") -> Decomposition:
    """Decomposition of a ScenarioResult's error signal over its evaluation window."""
    if not r.ran:
        return _NAN
    w = r.window

    def split() -> Decomposition:
        return decompose(r.signal(signal)[w], r.signal("yr")[w], r.signal("dyr")[w])
    memo = getattr(r, "memo", None)   # a ScenarioResult keeps it (ScenarioResult.slim)
    return memo(("of_result", signal), split) if memo else split()
