"""Interferometer and current sensor: measured quantity + white noise + bias (constant + random walk).

Noise is generated up front for the whole run on the plant grid (step h) from one seeded
generator, so the per-sample loop only reads arrays and the run is deterministic.
"""

from __future__ import annotations

import numpy as np

from ..config import SensorConfig


def white_sigma(noise_density: float, h: float) -> float:
    """Per-sample std [unit] of white noise of density [unit/sqrt(Hz)] sampled at 1/h (one-sided band 1/(2h))."""
    return noise_density * np.sqrt(0.5 / h)


def bias_path(cfg: SensorConfig, n: int, h: float, rng: np.random.Generator) -> np.ndarray:
    """Constant bias plus a Wiener process of intensity bias_random_walk [unit/sqrt(s)]."""
    walk = np.zeros(n)
    if cfg.bias_random_walk > 0:
        steps = rng.standard_normal(n - 1) * (cfg.bias_random_walk * np.sqrt(h))
        walk[1:] = np.cumsum(steps)
    return cfg.bias + walk


def disturbance(cfg: SensorConfig, n: int, h: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(bias, bias + white noise) of a sensor on the plant grid [unit of the measured quantity]."""
    noise = rng.standard_normal(n) * white_sigma(cfg.noise_density, h)
    bias = bias_path(cfg, n, h, rng)
    return bias, bias + noise
