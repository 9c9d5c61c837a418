"""The ISS loop's gain from interferometer noise to the true position error (linear, sampled).

Noise n on the interferometer reaches the true position through two board paths (control/iss.py):
- the position correction e = LP_c(P y): P is the observer's map from its displacement input to
  the position estimate x1_hat + (x1b_hat - LP_b x1b_hat); the loop moves the stage by -e;
- the charge deviation: q_h_hat's response to y (observer gain), low-passed (w_d), drives the
  reduced model as a displacement Q y = g LP_d(H_qh y); the loop moves the stage by -Q y, and the
  position correction sees that move (the model of the observer's position does not) and takes
  back its part below f_c: -(1 - LP_c) Q y.
So the error is -(LP_c P + (1 - LP_c) Q) y at frequencies well below the inner loop's bandwidth
((beta/varsigma) c1 ~ 6 kHz), where the stage follows the reduced model. With a white density n
[m/sqrt(Hz)] (one-sided), its variance is n^2 int_0^{fs/2} |H|^2 df.
"""

from __future__ import annotations

import math

import numpy as np


def _lp(z: np.ndarray, phi: float) -> np.ndarray:
    """x_k = phi x_{k-1} + (1 - phi) y_k (control/iss.py lowpass)."""
    return (1.0 - phi) / (1.0 - phi / z)


def noise_transfer(Phi: np.ndarray, Gam: np.ndarray, K: np.ndarray, T: float, f_c: float, f_b: float,
                   f_d: float, g_q: float, f: np.ndarray) -> np.ndarray:
    """H(f) from interferometer noise [m] to the true position error [m] (module docstring).

    Phi, Gam, K: the observer's discretisation and gain (control/observer.py); f_c, f_b, f_d [Hz]:
    position, bias and charge-deviation crossovers; g_q = b0bar/a0bar [m/C]; f [Hz] grid."""
    z = np.exp(2j * math.pi * f * T)
    b = Gam @ K[:, 0]
    n = Phi.shape[0]
    H = np.empty((len(f), n), dtype=complex)
    for i, zi in enumerate(z):
        H[i] = np.linalg.solve(zi * np.eye(n) - Phi, b)
    lp_c = _lp(z, math.exp(-2 * math.pi * f_c * T))
    lp_b = _lp(z, math.exp(-2 * math.pi * f_b * T))
    lp_d = _lp(z, math.exp(-2 * math.pi * f_d * T))
    P = H[:, 0] + H[:, 3] * (1.0 - lp_b)
    Q = g_q * lp_d * H[:, 2]
    return -(lp_c * P + (1.0 - lp_c) * Q)


def noise_rms(density: float, Phi, Gam, K, T: float, f_c: float, f_b: float, f_d: float, g_q: float,
              n_freq: int = 20001) -> float:
    """Predicted RMS [m] of the true position error from white interferometer noise of ``density``."""
    f = np.linspace(0.0, 0.5 / T, n_freq)[1:]
    H = noise_transfer(Phi, Gam, K, T, f_c, f_b, f_d, g_q, f)
    return float(density * np.sqrt(np.trapezoid(np.abs(H) ** 2, f)))
