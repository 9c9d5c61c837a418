"""The bias crossover f_b of the ISS on estimated states (control/iss.py): a calibration from the
interferometer's own bias walk, and its price in slow displacement (section 9 of the paper).

Below f_b the ISS takes the observer's bias estimate x1b_hat as sensor bias, above it as stage
position. The interferometer's bias walk (density sigma [m/sqrt(s)]) enters the measurement as noise
does, so it reaches the true position through the loop's noise transfer H (experiments/noise_gain.py)
with the walk's one-sided PSD sigma^2 / (2 pi^2 f^2): a lower f_b lets more of the walk in
(~ sigma / sqrt(4 pi f_b), an Ornstein-Uhlenbeck process that is stationary after ~1/(4 pi f_b),
well inside a run's warm-up for f_b >~ 0.1 Hz).

Rule (the default of configs/table4.toml): f_b is a decade below the scan frequency (what is slower
than ten scan periods is bias), checked against the walk: its share in the true position at f_b must
stay below the interferometer's white noise in its measurement band (density x sqrt(noise bandwidth of
the anti-aliasing filter)). That floor alone would allow f_b down to :func:`lowest_crossover`
(0.375 Hz at the default walk); below 1 Hz the walk's share grows (0.58 -> 0.91 nm) while a run still
keeps most of a settled creep (93 -> 83 %), so the ISS's own error grows for little
(results/sweep_bias_crossover).

The price: a displacement offset that appears at t = 0 and stays (an offset, creep settled within a
few seconds) is seen as position only for ~1/(2 pi f_b); in a window from t_w on the ISS keeps the
fraction 1 - exp(-2 pi f_b t_w) of it, as the feedforward keeps all of it. Rejecting it within a
run needs f_b << 1/(2 pi t_w) (0.08 Hz for the 2 s warm-up), where the walk's contribution is
several times the noise floor.
"""

from __future__ import annotations

import math

import numpy as np

from ..config import Config
from ..lti import butterworth
from .noise_gain import noise_transfer


def walk_rms(sigma: float, Phi, Gam, K, T: float, f_c: float, f_b: float, f_d: float, g_q: float,
             n_freq: int = 4001) -> float:
    """Stationary RMS [m] of the true position error from an interferometer bias walk of density
    ``sigma`` [m/sqrt(s)] through the ISS loop (noise_gain.noise_transfer's arguments)."""
    f = np.geomspace(1e-4 * max(f_b, 1e-3), 0.5 / T, n_freq)
    H = noise_transfer(Phi, Gam, K, T, f_c, f_b, f_d, g_q, f)
    psd = sigma**2 / (2.0 * math.pi**2 * f**2)
    return float(math.sqrt(np.trapezoid(np.abs(H) ** 2 * psd, f)))


def noise_floor(cfg: Config) -> float:
    """RMS [m] of the interferometer's white noise in its measurement band: density x sqrt of the
    anti-aliasing filter's noise bandwidth (the Nyquist band without a filter)."""
    aa = cfg.daq.anti_aliasing
    n = cfg.sensors.interferometer.noise_density
    if not aa.order:
        return n * math.sqrt(0.5 * cfg.daq.sample_rate_hz)
    f = np.linspace(0.0, 100.0 * aa.cutoff_hz, 20001)
    h = butterworth(aa.order, aa.cutoff_hz).response(f)
    return n * math.sqrt(float(np.trapezoid(np.abs(h) ** 2, f)))


def _walk(cfg: Config, observer, f_b: float) -> float:
    i = cfg.iss
    o = observer
    return walk_rms(cfg.sensors.interferometer.bias_random_walk, o.Phi, o.Gam, o.K, o.T, i.position_crossover_hz,
                    f_b, i.disturbance_bandwidth_hz, cfg.plant.b0bar / cfg.plant.a0bar)


def default_crossover(cfg: Config) -> float:
    """f_b [Hz] of the rule (module docstring): a decade below the scan frequency."""
    return 0.1 * cfg.reference.frequency_hz


def walk_share(cfg: Config, observer, f_b: float) -> float:
    """RMS [m] of the bias walk's share in the true position at f_b [Hz] (``walk_rms`` with the
    config's loop); ``observer`` the ISS's ObserverDesign (runner.prepare(...).observer)."""
    return _walk(cfg, observer, f_b)


def lowest_crossover(cfg: Config, observer) -> float:
    """The lowest f_b [Hz] (to 1 %) whose walk share is at most :func:`noise_floor`."""
    floor = noise_floor(cfg)
    lo, hi = 1e-3, 0.5 * cfg.iss.position_crossover_hz
    if _walk(cfg, observer, lo) <= floor:
        return lo
    while hi / lo > 1.01:
        mid = math.sqrt(lo * hi)
        lo, hi = (lo, mid) if _walk(cfg, observer, mid) <= floor else (mid, hi)
    return hi


def offset_kept(f_b: float, t_w: float) -> float:
    """Fraction of a displacement offset that appeared at t = 0 the ISS keeps at t_w [s]."""
    return 1.0 - math.exp(-2.0 * math.pi * f_b * t_w)
