"""Physical effects beyond the paper's model in the truth plant.

The effects a diagnosis can name (``EFFECTS``) and how the truth plant runs them:

- ``creep``: first-order creep elements on the actuator voltage, x_c = sum_i k_i LP_tau_i(u_act) [m]
- ``second_resonance``: a second, lightly damped mode driven by the same charge,
  x_2 = k2 b0bar/a0bar w2^2 / (s^2 + 2 zeta2 w2 s + w2^2) q   [m]
- ``actuator_dynamics``: the amplifier's first-order bandwidth with the capacitive load, and a loop
  delay of whole samples between the commanded and the actuator voltage
- ``drift``: slow thermal drift of the stage, not caused by the input [m]
- ``periodic_disturbance``: mains pickup, harmonics of f0 [m]
- ``rate_dependent_hysteresis``: the loop widens with the drive rate: a rate term in the width of
  the Coleman-Hodgdon (Duhem) model (15), dq_h/dt = -b (1 + w |v|) v - a q_h |v|, v = du_act/dt,
  w [s/V] (plant/hysteresis.rate_b); w = 0 is the paper's (15). Rate-dependent hysteresis models of
  piezo stages are surveyed in Gu, Zhu, Su, Ding, Fatikow, "Modeling and control of piezo-actuated
  nanopositioning stages: a survey", IEEE Trans. Autom. Sci. Eng. 13(1), 2016. (A lag before the
  operator, q = c u + q_h(LP(u)), was tried first: with q_h's negative slope it narrows the loop.)

Creep, the second mode, the rate term of rate-dependent hysteresis and the amplifier bandwidth run
in the chain's substep kernel (daq/chain.py:
``ChainModel.from_config`` with an effect, ``effects_substep``); the displacement not caused by the
input is generated here (:func:`displacement_disturbance`). The bases the fit adds for each effect
live in analysis/bases.py.
"""

from __future__ import annotations

import math

import numpy as np

EFFECTS = ("creep", "second_resonance", "actuator_dynamics", "drift", "periodic_disturbance",
           "rate_dependent_hysteresis")

def periodic(t: np.ndarray, f0: float, amplitudes, phases) -> np.ndarray:
    """Mains pickup sum_k A_k sin(2 pi k f0 t + phi_k) [m]."""
    out = np.zeros(len(t))
    for k, (a, p) in enumerate(zip(amplitudes, phases), start=1):
        out += a * np.sin(2 * np.pi * k * f0 * t + p)
    return out


def displacement_disturbance(effect, n: int, h: float, rng: np.random.Generator) -> np.ndarray:
    """Real stage displacement not caused by the input, on n grid nodes of step h [m].

    ``drift``: thermal drift effect.drift_quadratic (t/t_end)^2 plus a random walk of intensity
    effect.drift_walk [m/sqrt(s)]; ``periodic_disturbance``: mains hum effect.pickup_amplitudes at the
    harmonics of effect.pickup_hz with random phases. Other effects: zeros.
    """
    t = np.arange(n) * h
    if effect.name == "drift":
        walk = np.cumsum(rng.standard_normal(n)) * effect.drift_walk * math.sqrt(h)
        walk -= walk[0]
        return walk + effect.drift_quadratic * (t / max(t[-1], h)) ** 2
    if effect.name == "periodic_disturbance":
        phases = rng.uniform(0, 2 * np.pi, len(effect.pickup_amplitudes))
        return periodic(t, effect.pickup_hz, effect.pickup_amplitudes, phases)
    return np.zeros(n)
