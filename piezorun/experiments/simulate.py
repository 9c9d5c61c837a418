"""`piezorun simulate`: a measured run (t, u, x, i) from the simulated stage and sensors.

The truth unit differs from Tables 1/3 by a few percent (``measurement.spread``) and starts
with some hysteretic charge; it may carry one effect of plant/effects.py. The file holds
only what a lab records: time, commanded actuator voltage, measured displacement and
(optionally) current, nothing about the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..analysis.model import Drive, charge_basis, mechanics, resonance_basis
from ..config import Config, ExcitationConfig, MeasurementConfig
from ..plant import effects as fx
from ..plant.parameters import StageParams


def excitation(segments: list[ExcitationConfig], fs: float, rng: np.random.Generator) -> np.ndarray:
    """Commanded voltage [V] at the samples: the segments one after another, joined by short ramps."""
    parts: list[np.ndarray] = []
    last = 0.0

    def ramp_to(v, t_ramp=0.02):
        n = max(int(t_ramp * fs), 2)
        parts.append(np.linspace(last, v, n, endpoint=False))
        return v

    for seg in segments:
        n = int(round(seg.duration * fs))
        t = np.arange(n) / fs
        if seg.kind == "triangle":
            phase = np.mod(t * seg.frequency_hz, 1.0)
            tri = np.where(phase < 0.5, 4 * phase - 1, 3 - 4 * phase)
            u = seg.offset_v + seg.amplitude_v * tri
            last = ramp_to(u[0])
            parts.append(u)
        elif seg.kind == "steps":
            for level in seg.levels_v:
                last = ramp_to(level, seg.ramp)
                parts.append(np.full(n, level))
        else:  # multisine with random phases (Schroeder-like flat spectrum)
            freqs = np.geomspace(seg.f_min_hz, seg.f_max_hz, 40)
            ph = rng.uniform(0, 2 * np.pi, len(freqs))
            ms = np.sum(np.sin(2 * np.pi * freqs[:, None] * t[None, :] + ph[:, None]), axis=0)
            u = seg.offset_v + seg.amplitude_v * ms / np.max(np.abs(ms))
            last = ramp_to(u[0])
            parts.append(u)
        last = parts[-1][-1]
    return np.concatenate(parts)


@dataclass(frozen=True)
class Truth:
    """The simulated unit (SI)."""

    a0bar: float
    a1: float
    b0bar: float
    a: float
    b: float
    c: float
    qh0: float
    x_bias: float
    i_bias: float


def truth_unit(cfg: Config, m: MeasurementConfig, rng: np.random.Generator) -> Truth:
    p = StageParams.from_config(cfg)
    a, b, c = p.abc
    s = lambda: 1.0 + m.spread * rng.uniform(-1, 1)  # noqa: E731
    a_t, c_t = a * s(), c * s()
    b_t = min(b * s(), 0.45 * c_t)  # keep gamma/alpha < 2 beta (section 2.3)
    return Truth(
        a0bar=p.a0bar * s(), a1=p.a1 * s(), b0bar=p.b0bar * s(), a=a_t, b=b_t, c=c_t,
        qh0=m.qh0_fraction * rng.uniform(-1, 1) * b_t / a_t,
        x_bias=cfg.sensors.interferometer.bias, i_bias=cfg.sensors.current.bias,
    )


def simulate_run(cfg: Config, seed: int | None = None, *, progress: Callable[[int, int, str], None] | None = None,
                 ) -> tuple[dict[str, np.ndarray], Truth]:
    """(columns t, u, x[, i], truth) of a measured run of ``cfg.measurement``; ``progress(done, total,
    step)`` after each step."""
    m = cfg.measurement
    if m is None:
        raise ValueError("the config has no [measurement] section")
    rng = np.random.default_rng(cfg.seed if seed is None else seed)
    fs = m.sample_rate_hz
    T = 1.0 / fs
    u = excitation(m.excitation, fs, rng)
    n = len(u)
    t = np.arange(n) * T
    tr = truth_unit(cfg, m, rng)
    if progress:
        progress(1, 3, "excitation")
    e = m.effect
    drive = Drive(e.actuator_delay, e.actuator_bandwidth_hz) if e.name == "actuator_dynamics" else Drive()
    cols, h = charge_basis(u, T, m.fine, tr.a, drive)
    q_fine = tr.c * cols[:, 0] + tr.b * cols[:, 1] + tr.qh0 * cols[:, 2]
    xb = mechanics(q_fine[:, None], h, tr.a0bar, tr.a1, m.fine)[:, 0] * tr.b0bar
    x = xb.copy()
    if progress:
        progress(2, 3, "truth plant")
    static_gain = tr.b0bar * (tr.c - tr.b) / tr.a0bar   # ~ m/V for small loops
    if e.name == "creep":
        x += fx.creep(u, T, [g * static_gain for g in e.creep_gains], e.creep_taus)
    elif e.name == "second_resonance":
        r = resonance_basis(u, T, m.fine, tr.a, e.resonance_hz, e.resonance_zeta, drive)
        # the second mode sees the same charge: c u + b h1 (q_h0's decay is negligible here)
        x += e.resonance_gain * tr.b0bar / tr.a0bar * (tr.c * r[:, 0] + tr.b * r[:, 1])
    elif e.name == "drift":
        walk = np.cumsum(rng.standard_normal(n)) * e.drift_walk * math.sqrt(T)
        x += walk + e.drift_quadratic * ((t - t[0]) / max(t[-1] - t[0], T)) ** 2
    elif e.name == "periodic_disturbance":
        phases = rng.uniform(0, 2 * np.pi, len(e.pickup_amplitudes))
        x += fx.periodic(t, e.pickup_hz, e.pickup_amplitudes, phases)
    elif e.name == "sensor_quadratic":
        x += e.quadratic * x**2 / 1e-6
    s_x = cfg.sensors.interferometer
    sigma_x = s_x.noise_density * math.sqrt(fs / 2)
    x_meas = x + tr.x_bias + sigma_x * rng.standard_normal(n)
    lsb = cfg.daq.adc.lsb * abs(s_x.gain)
    x_meas = np.round(x_meas / lsb) * lsb
    out = {"t": t, "u": u, "x": x_meas}
    if m.record_current:
        q = q_fine[:: m.fine]
        i = np.diff(q, prepend=q[0]) / T
        s_i = cfg.sensors.current
        out["i"] = i + tr.i_bias + s_i.noise_density * math.sqrt(fs / 2) * rng.standard_normal(n)
    if progress:
        progress(3, 3, "sensors")
    return out, tr


def random_effect(name: str, rng: np.random.Generator) -> dict:
    """Physically plausible random parameters of an effect (for the undeclared-effect tests and benchmark)."""
    if name == "creep":
        return {"name": name, "creep_gains": list(rng.uniform(0.01, 0.03, 2)),
                "creep_taus": [float(rng.uniform(0.1, 0.5)), float(rng.uniform(1.5, 5.0))]}
    if name == "second_resonance":
        return {"name": name, "resonance_hz": float(rng.uniform(2500, 4000)),
                "resonance_zeta": float(rng.uniform(0.01, 0.04)), "resonance_gain": float(rng.uniform(0.05, 0.15))}
    if name == "actuator_dynamics":
        return {"name": name, "actuator_bandwidth_hz": float(rng.uniform(300, 2000)),
                "actuator_delay": int(rng.integers(0, 3))}
    if name == "drift":
        # thermal drift: smooth (tens of nm over the record) plus a slow random walk
        return {"name": name, "drift_walk": float(rng.uniform(0.5e-9, 2e-9)),
                "drift_quadratic": float(rng.choice([-1, 1]) * rng.uniform(10e-9, 50e-9))}
    if name == "periodic_disturbance":
        return {"name": name, "pickup_hz": float(rng.choice([50.0, 60.0]) + rng.uniform(-0.3, 0.3)),
                "pickup_amplitudes": [float(rng.uniform(1e-9, 4e-9)), float(rng.uniform(0, 1.5e-9)),
                                      float(rng.uniform(0, 1e-9))]}
    if name == "sensor_quadratic":
        return {"name": name, "quadratic": float(rng.choice([-1, 1]) * rng.uniform(0.01, 0.03))}
    return {"name": "none"}


def with_effect(cfg: Config, effect: dict, seed: int | None = None) -> Config:
    """``cfg`` with its measurement's truth effect (and optionally the seed) replaced."""
    from ..config import from_dict

    d = cfg.model_dump()
    d["measurement"]["effect"] = effect
    if seed is not None:
        d["seed"] = seed
    return from_dict(d)
