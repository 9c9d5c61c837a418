"""`piezorun simulate`: a measured run (t, u, x, i) of the truth plant, recorded as a lab would.

The truth plant is the one the closed loop runs against: an open-loop run of the compiled chain
(daq/chain.py: DAC, drive, stage (15)+(6) with the effect, sensors with noise and bias, ADC) on a
unit that differs from Tables 1/3 by a few percent (``measurement.spread``) and starts with some
hysteretic charge. The measured run's DAQ (:func:`recording_config`): the signal generator updates
the DAC ``measurement.fine`` times per recorded sample, joining its samples linearly, and the plant
is integrated on that grid, without analog filters; the recording keeps every ``fine``-th sample of
the actuator voltage command (DAC output times amplifier gain), the interferometer and the current
sensor. The file holds only what a lab records: nothing about the truth.

The effects of ``[measurement.effect]`` and ``[[measurement.effects]]`` (effects/, each module's
truth contribution) run in the chain: those on the charge and the mechanics and the amplifier
bandwidth in its substep; a displacement not caused by the input (plant/truth_effects.displacement,
over the recording) as its disturbance. A loop delay is a delay of the DAC command behind the
recorded one; a sensor effect is a static map of the interferometer's reading.

Creep gains are fractions of the operating static gain b0bar K_q / a0bar, K_q (19) on the loop of
``[reference]`` (``StageParams.operating_gain``), as in the closed loop's ``[plant_effect]``: one
truth plant, one definition. (This module used b0bar (c - b) / a0bar, ``small_signal_gain``: the
same quantity for a vanishing loop, K_q -> c - b = beta; right for small excursions around a
working point, while a scan or a measured run's triangles and steps drive large loops, whose
secant slope K_q is larger: 3.7 % for the Table 3 unit on the reference's loop.)
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Callable

import numpy as np

from ..config import Config, ConfigError, ExcitationConfig, MeasurementConfig, from_dict
from ..daq.chain import N_SIG, SIGNALS, ChainModel, SensorErrors, _open_loop, dac_command
from ..lti import interpolate
from .. import effects as fx
from ..plant.truth_effects import displacement
from ..plant.hysteresis import original_from_modified
from ..plant.parameters import StageParams

NOISE_STREAM = 2     # the sensor noise's seed: SeedSequence([seed, NOISE_STREAM])
# inverting transimpedance stage of 1 kOhm (V = -R i): +-10 mA at the ADC's +-10 V, above the ~5 mA
# that a measured run's steps and multisine draw (a 10 kOhm stage would clip at 1 mA)
RECORDING_CURRENT_GAIN = -1.0e-3   # A/V
# the unit rests at the first voltage this long before the recording starts: the transient of its
# initial hysteretic charge (mechanics, second mode; time constants of a few ms) decays
REST = 0.1            # s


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


def truth_unit(cfg: Config, m: MeasurementConfig, rng: np.random.Generator) -> StageParams:
    """The simulated unit: Tables 1/3 with each of a, b, c, a0bar, a1, b0bar off by up to
    ``m.spread`` and q_h(0) up to ``m.qh0_fraction`` of b/a (b0, a0, C_a, K_a of (4)/(5) as tabled:
    the stage (15) + (6) does not read them)."""
    p = StageParams.from_config(cfg)
    s = lambda: 1.0 + m.spread * rng.uniform(-1, 1)  # noqa: E731
    a_t, c_t = p.a * s(), p.c * s()
    b_t = min(p.b * s(), 0.45 * c_t)  # keep gamma/alpha < 2 beta (section 2.3)
    alpha, beta, gamma = original_from_modified(a_t, b_t, c_t)
    return StageParams(
        b0=p.b0, a0=p.a0, Ca=p.Ca, Ka=p.Ka,
        a0bar=p.a0bar * s(), a1=p.a1 * s(), b0bar=p.b0bar * s(), alpha=alpha, beta=beta, gamma=gamma,
        qh0=m.qh0_fraction * rng.uniform(-1, 1) * b_t / a_t,
    )


def recording_config(cfg: Config, seed: int | None = None) -> Config:
    """The chain's config for a measured run of ``cfg``: the lab's recording DAQ around the same unit.

    - The generator updates the DAC ``measurement.fine`` times per recorded sample, and the plant is
      integrated on that grid with one substep: the actuator voltage is linear between updates.
    - No reconstruction or anti-aliasing filter: the fit of `diagnose` models the stage alone, so a
      filter it does not know would read as an effect.
    - An ideal amplifier: a finite bandwidth with the load is an effect (effects/, the actuator side).
    - Constant sensor biases: slow drift of a reading is the ``drift`` effect.
    - The current stage ``RECORDING_CURRENT_GAIN``: the steps and the multisine draw milliamperes.
    - The sensor noise seeded from ``seed`` (default ``cfg.seed``) in a stream of its own.

    Converters, amplifier gain, sensor gains (but the current's), noise densities and biases are
    ``cfg``'s; the measurement's effect goes to the chain in :func:`simulate_run`.
    """
    m = cfg.measurement
    rate = m.sample_rate_hz * m.fine
    d = cfg.model_dump()
    daq = d["daq"]
    daq["sample_rate_hz"], daq["substeps"] = rate, 1
    for f in ("reconstruction", "anti_aliasing"):
        daq[f] = {"order": 0, "cutoff_hz": rate / 4}      # order 0: a unit gain, the cut-off unused
    d["amplifier"]["bandwidth_hz"] = 0.0
    for s in ("interferometer", "current"):
        d["sensors"][s]["bias_random_walk"] = 0.0
    d["sensors"]["current"]["gain"] = RECORDING_CURRENT_GAIN
    d["seed"] = int(np.random.SeedSequence([cfg.seed if seed is None else seed, NOISE_STREAM]).generate_state(1)[0])
    d["plant_effect"], d["plant_effects"] = None, []
    return from_dict(d, f"{cfg.name}: the measured run's DAQ at measurement.sample_rate_hz x fine = {rate:g} Hz")


def simulate_run(cfg: Config, seed: int | None = None, *, progress: Callable[[int, int, str], None] | None = None,
                 ) -> tuple[dict[str, np.ndarray], StageParams]:
    """(columns t [s], u [V], x [m][, i [A]], the truth unit) of a measured run of ``cfg.measurement``;
    ``progress(done, total, step)`` after each step."""
    m = cfg.measurement
    if m is None:
        raise ValueError("the config has no [measurement] section")
    seed = cfg.seed if seed is None else seed
    rng = np.random.default_rng(seed)   # excitation, unit, then the effect's disturbance
    fs, R = m.sample_rate_hz, m.fine
    u = excitation(m.excitation, fs, rng)
    n = len(u)
    truth = truth_unit(cfg, m, rng)
    rc = recording_config(cfg, seed)
    effects = m.truth_effects
    model = ChainModel.from_config(rc, truth, effects)
    rest = max(int(math.ceil(REST * fs * R)), 1)
    # chain sample j ends on plant node j + 1; recorded sample k is chain sample rest - 1 + k R
    cmd = np.concatenate([np.full(rest - 1, u[0]), interpolate(u, R)])
    at = rest - 1 + R * np.arange(n)
    v_cmd = dac_command(model, cmd)
    _refuse_active(cfg, effects, u, fs)
    v = v_cmd
    parts = fx.truth_parts(effects, stage=truth, gain=math.nan, h=model.h)
    delay = sum(part.delay for part in parts)
    if delay > 0:
        lag = delay * R
        v = np.concatenate([np.full(lag, v_cmd[0]), v_cmd[:-lag]])
    errors = SensorErrors.generate(rc, len(cmd))
    if model.effects.disturbance:
        # the stage's drift or pickup over the recording (the unit rests undisturbed before it)
        d = displacement(effects, len(cmd) + 1 - rest, model.h, rng)
        errors = replace(errors, d=np.concatenate([np.zeros(rest), d]))
    if progress:
        progress(1, 3, "excitation and unit")
    rec = np.empty((len(cmd), N_SIG))
    _open_loop(v, model.pack(truth.qh0), errors.x, errors.i, errors.d, rec, np.empty(len(cmd)), model.T)
    if progress:
        progress(2, 3, "truth plant")
    col = {name: k for k, (name, _) in enumerate(SIGNALS)}
    _refuse_saturation(cfg, rec[at, col["adc_interferometer"]], model.adc)
    x = model.gain_x * rec[at, col["adc_interferometer"]]
    for part in parts:
        if part.sensor is not None:
            x = part.sensor(x)
    out = {"t": np.arange(n) / fs, "u": model.amp_gain * v_cmd[at], "x": x}
    if m.record_current:
        out["i"] = model.gain_i * rec[at, col["adc_current"]]
    if progress:
        progress(3, 3, "sensors")
    return out, truth


def _refuse_active(cfg: Config, effects, u: np.ndarray, fs: float) -> None:
    """ConfigError when an effect makes the stage active over the drive drawn (the rate term of (15):
    b (1 + w |du/dt|) <= c / 2, the rate-dependent hysteresis module of effects/), one line."""
    _, b, c = cfg.hysteresis.abc
    du_max = float(np.max(np.abs(np.diff(u)))) * fs if len(u) > 1 else 0.0
    for e in effects:
        for key, msg in fx.checks(e, b_over_c=b / c, du_max=du_max, nyquist_hz=math.inf, computation_delay=0):
            if key == "rate_width":
                raise ConfigError(f"{cfg.name}: measurement.effect.{key}: {msg}")


def _refuse_saturation(cfg: Config, v: np.ndarray, adc: tuple[float, float, int]) -> None:
    """ConfigError when the interferometer's ADC reading [V] reaches its range: a clipped record is no
    measurement of the stage (a lab sizes the sensor range to the stroke)."""
    lo, hi, bits = adc
    lsb = (hi - lo) / 2**bits
    sat = (v >= hi - 1.5 * lsb) | (v <= lo + 0.5 * lsb)
    if sat.any():
        g = cfg.sensors.interferometer.gain
        raise ConfigError(f"{cfg.name}: sensors.interferometer.gain: the measured run's displacement reaches the "
                          f"interferometer's range {lo * g:.3g} .. {hi * g:.3g} m in {int(sat.sum())} of {len(v)} "
                          "samples (clipped): raise the gain [m/V] or lower the drive")


def random_effect(name: str, rng: np.random.Generator) -> dict:
    """Physically plausible random parameters of an effect (for the undeclared-effect tests and benchmark)."""
    return fx.random_params(name, rng) if name in fx.REGISTRY else {"name": "none"}


def with_effect(cfg: Config, effect: dict, seed: int | None = None) -> Config:
    """``cfg`` with its measurement's truth effect (and optionally the seed) replaced."""
    d = cfg.model_dump()
    d["measurement"]["effect"] = effect
    if seed is not None:
        d["seed"] = seed
    return from_dict(d)
