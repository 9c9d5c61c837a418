"""Experiment configuration: TOML -> validated pydantic models -> SI parameters.

Built once at the edge (CLI) and passed down as typed objects; every field states its unit in
its description. Validation is strict: every float is finite, a string is never read as a number
nor a boolean as one (TOML ``"50000"`` or ``true`` for a rate is a type error); an integer is
accepted where a float is expected, and a float with an integral value where an integer is.
Table 3's hysteresis parameters are given in the charge unit they were identified in
(``charge_unit``) and converted to coulombs once (plant/parameters.py).

A config that cannot be used raises :class:`ConfigError` with every problem found, one line
each: ``<file>: <section.key>: <constraint>``. A config whose run would not fit in memory
(:func:`estimate_memory`, :func:`check_resources`) is refused by the same validation.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
import tomllib
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator

from . import effects as fx
from .effects import EffectConfig, MeasurementEffectConfig, NoEffect
from .effects._base import Int, Problems as _Problems, Strict as _Strict
from .closed_forms import modified_from_original, operating_kq, static_gain


class ConfigError(ValueError):
    """A config that cannot be used.

    ``str()`` is one line per problem, each ``<file>: <section.key>: <constraint>``; ``lines``
    holds the same lines as a tuple.
    """

    def __init__(self, lines: list[str] | tuple[str, ...] | str):
        self.lines = (lines,) if isinstance(lines, str) else tuple(lines)
        super().__init__("\n".join(self.lines))


class DesignError(ValueError):
    """A design computed from a valid config failed (a Riccati equation without a stabilising
    solution, a filter that cannot be discretised): ``key`` names the config field to change;
    ``str()`` is one line ``<key>: <what failed>``. The CLI prints it after the config's path, exit 2."""

    def __init__(self, key: str, message: str):
        self.key = key
        super().__init__(f"{key}: {message}")


def _raise(problems: list[tuple[str | None, str]]) -> None:
    if problems:
        raise _Problems(problems)


def _pos(desc: str, default: float | None = None):
    if default is None:
        return Field(..., gt=0, description=desc)
    return Field(default, gt=0, description=desc)


class PlantConfig(_Strict):
    """Table 1: parameters of models (4), (5) and (6)."""

    b0: float = _pos("input gain of (5) [m/(s^2 V)]")
    b0bar: float = _pos("input gain of (6), charge input [m/(s^2 C)]")
    a0: float = _pos("stiffness term of (5) [1/s^2]")
    a0bar: float = _pos("stiffness term of (6) [1/s^2]")
    a1: float = _pos("damping term of (5)/(6) [1/s]")
    Ca: float = _pos("stack capacitance C_a [F]")
    Ka: float = _pos("stack force/charge coefficient K_a [N/V = C/m]")


class HysteresisConfig(_Strict):
    """Table 3: Coleman-Hodgdon parameters of (8), in ``charge_unit``."""

    charge_unit: Literal["C", "mC", "uC", "nC"] = Field(
        ..., description="charge unit in which beta, gamma and qh0 are given [-]: C, mC, uC or nC"
    )
    alpha: float = _pos("alpha of (8) [1/V]")
    beta: float = _pos("beta of (8) [charge_unit/V]")
    gamma: float = Field(..., description="gamma of (8) [charge_unit/V^2]")
    U_star: float = _pos("coercive voltage U* of the relaxed bound, section 2.3 [V]")
    qh0: float = Field(0.0, description="initial hysteretic charge q_h(0) [charge_unit]")

    @property
    def abc(self) -> tuple[float, float, float]:
        """(a [1/V], b [charge_unit/V], c [charge_unit/V]) of (15) via map (16)."""
        return modified_from_original(self.alpha, self.beta, self.gamma)

    @property
    def coulombs_per_unit(self) -> float:
        """C per ``charge_unit`` (plant/parameters.StageParams.from_config reads Table 3 in C with it)."""
        return charge_scale(self.charge_unit)

    @model_validator(mode="after")
    def _bounds(self) -> "HysteresisConfig":
        a, b, c = self.abc
        # c = gamma/alpha and b = c - beta by (16)
        if not c > self.beta:
            raise ValueError(f"gamma/alpha = {c:.6g} must exceed beta = {self.beta:.6g} (section 2.3)")
        # 1 - exp(-2 alpha U*) by expm1: exact for small alpha U*, and 0 (no bound) only below 1e-308
        gap = -math.expm1(-2.0 * self.alpha * self.U_star)
        relaxed = self.beta / gap if gap > 0 else math.inf
        if not b < relaxed:
            raise ValueError(
                f"gamma/alpha - beta = {b:.6g} violates the relaxed bound "
                f"beta/(1-exp(-2 alpha U*)) = {relaxed:.6g} (section 2.3)"
            )
        if abs(self.qh0) > b / a:
            raise _Problems([("qh0", f"|qh0| = {abs(self.qh0):.6g} must not exceed b/a = {b / a:.6g} "
                                     "(Proposition 1 / section 4)")])
        return self


class AmplifierConfig(_Strict):
    """Voltage amplifier between the DAC and the stack (Piezodrive PDL200, section 7.1)."""

    gain: float = _pos("voltage gain [V/V] (PDL200: 20)")
    bandwidth_hz: float = Field(
        0.0, ge=0, description="first-order -3 dB bandwidth with the stack load [Hz]; 0 = ideal"
    )


class ConverterConfig(_Strict):
    """dSPACE DS1103 DAC/ADC (section 7.1)."""

    bits: Int = Field(16, ge=2, le=32, description="resolution [bit]")
    v_min: float = Field(-10.0, ge=-1e4, le=1e4, description="lower end of the range [V] (|v| <= 10 kV)")
    v_max: float = Field(10.0, ge=-1e4, le=1e4, description="upper end of the range [V] (|v| <= 10 kV)")

    @model_validator(mode="after")
    def _range(self) -> "ConverterConfig":
        if not self.v_max > self.v_min:
            raise _Problems([("v_max", f"{self.v_max:g} V must exceed v_min = {self.v_min:g} V")])
        return self

    @property
    def lsb(self) -> float:
        """Quantisation step [V]."""
        return (self.v_max - self.v_min) / 2**self.bits


class SensorConfig(_Strict):
    """A displacement (interferometer) or current sensor; units are those of the measured quantity."""

    gain: float = Field(..., description="sensitivity: measured quantity per output volt [m/V or A/V]")
    noise_density: float = Field(
        ..., gt=0, description="white noise density of the measured quantity [m/sqrt(Hz) or A/sqrt(Hz)]"
    )
    bias: float = Field(0.0, description="constant bias of the measured quantity [m or A]")
    bias_random_walk: float = Field(
        0.0, ge=0, description="random-walk intensity of the slow bias [m/sqrt(s) or A/sqrt(s)]"
    )

    @model_validator(mode="after")
    def _gain(self) -> "SensorConfig":
        if self.gain == 0:
            raise _Problems([("gain", "must be non-zero")])
        return self


class FilterConfig(_Strict):
    """Analog Butterworth filter designed by scipy.signal.butter(analog=True)."""

    order: Int = Field(..., ge=0, le=8, description="filter order [-]; 0 = no filter")
    cutoff_hz: float = _pos("-3 dB cut-off frequency [Hz]")


class DaqConfig(_Strict):
    """Controller and converter timing, converters and analog filters (section 7.1)."""

    sample_rate_hz: float = _pos("controller / converter sample rate [Hz]")
    substeps: Int = Field(..., ge=1, le=1000, description="plant integration substeps per sample [-]")
    dac: ConverterConfig = Field(ConverterConfig(), description="digital-to-analog converter")
    adc: ConverterConfig = Field(ConverterConfig(), description="analog-to-digital converter")
    reconstruction: FilterConfig = Field(..., description="reconstruction filter after the DAC")
    anti_aliasing: FilterConfig = Field(..., description="anti-aliasing filter before the ADC")

    @property
    def T(self) -> float:
        """Sample period T = 1 / sample_rate_hz [s]."""
        return 1.0 / self.sample_rate_hz

    @property
    def h(self) -> float:
        """Plant integration step h = T / substeps [s]."""
        return self.T / self.substeps


class SensorsConfig(_Strict):
    """The two sensors the board reads (section 7.1)."""

    interferometer: SensorConfig = Field(..., description="displacement sensor (SIOS SP120)")
    current: SensorConfig = Field(..., description="stack current sensor")


class ReferenceConfig(_Strict):
    """Triangle reference y_r (section 1: the scanning signal)."""

    amplitude: float = _pos("peak-to-peak / 2 of the triangle [m]")
    offset: float = Field(..., description="centre of the triangle [m]")
    frequency_hz: float = _pos("fundamental frequency [Hz]")
    duration: float = _pos("experiment length [s]")


class ObserverConfig(_Strict):
    """Process noise of the observer's nominal Kalman design (section 3); R is measured."""

    q_x1: float = Field(..., ge=0, description="process noise intensity on x1 [m^2/s]")
    q_x2: float = Field(..., gt=0, description="process noise intensity on x2 [(m/s)^2/s]")
    q_qh: float = Field(..., gt=0, description="process noise intensity on q_h [C^2/s]")
    q_x1b: float = Field(..., gt=0, description="random-walk intensity of the displacement bias [m^2/s]")
    q_qb: float = Field(..., ge=0, description="process noise intensity on q_b [C^2/s]")
    q_ib: float = Field(..., gt=0, description="random-walk intensity of the current bias [A^2/s]")


class IssConfig(_Strict):
    """ISS backstepping controller (25), section 4, on the reduced model of section 4.1."""

    c1: float = _pos("gain c1 [1/s] (section 7.2: 20000)")
    kappa1: float = _pos("nonlinear damping gain kappa1 [1/(s V^2)] (section 7.2: 10)")
    disturbance_bandwidth_hz: float = _pos(
        "bandwidth of the charge-deviation estimate that drives the reduced model [Hz]"
    )
    varsigma_ratio: float = _pos(
        "lower bound varsigma of |beta| as a fraction of the board's initial estimate beta_hat(0) [-] (<= 1)"
    )
    position_crossover_hz: float = Field(
        ..., ge=0, description="crossover f_c below which the loop tracks the observer's position estimate [Hz] (0: off)"
    )
    bias_crossover_hz: float = Field(
        ..., ge=0, description="below f_b the observer's bias estimate is sensor bias, above it stage position [Hz]"
    )

    @model_validator(mode="after")
    def _bound(self) -> "IssConfig":
        if self.varsigma_ratio > 1.0:
            raise _Problems([("varsigma_ratio", f"{self.varsigma_ratio:g} must be <= 1: varsigma is a lower "
                                                "bound of |beta|")])
        if self.bias_crossover_hz >= self.position_crossover_hz > 0:
            raise _Problems([("bias_crossover_hz", f"{self.bias_crossover_hz:g} must be < position_crossover_hz "
                                                   f"({self.position_crossover_hz:g}): below f_b the bias estimate is "
                                                   "sensor bias, up to f_c the loop tracks the estimated position")])
        return self


class IdentificationConfig(_Strict):
    """Online identification, section 6 (Table 2), with projection."""

    initial_error: float = Field(
        ..., gt=-0.5, lt=0.5, description="relative error of every initial estimate [-] (e.g. 0.05 = +5 %)"
    )
    forgetting: float = Field(..., ge=0, description="forgetting factor lambda [1/tau]")
    R0: float = _pos("bound on ||P|| (Frobenius, scaled parameters) [-]")
    P0: float = _pos("initial covariance P(0) = P0 I (scaled parameters) [-]")
    rate: float = Field(
        ..., ge=0, description="time scale of the adaptive laws: Table 2 runs in tau = rate * t [1/s]; 0 = frozen"
    )
    enabled: bool = Field(
        True, description="identify online; false: estimates stay at truth * (1 + initial_error) (section 9) [-]"
    )

    @model_validator(mode="after")
    def _p0(self) -> "IdentificationConfig":
        if self.P0 * math.sqrt(3.0) > self.R0:
            raise ValueError(f"P0 = {self.P0:g} must satisfy ||P(0)|| = sqrt(3) P0 <= R0 = {self.R0:g} (Table 2)")
        return self


class ExperimentConfig(_Strict):
    """Timeline: quiet segment (u = 0, measures R), warm-up (identification converges), evaluation."""

    quiet: float = _pos("quiet segment with u = 0 before the reference starts [s]")
    warmup: float = _pos("time after the quiet segment before the RMS window opens [s]")
    computation_delay: Int = Field(
        1, ge=0, le=4, description="samples between reading the ADC and the DAC output [-]"
    )
    parameter_error_study: float = Field(
        0.01, ge=0, lt=0.5, description="compensator parameter error of the section 9 study [-]"
    )


class RecordingConfig(_Strict):
    """Recordings of a run (optional section)."""

    log_start_ns: Int = Field(
        0, ge=0, le=2**63 - 1,
        description="log time of a recording's first sample [ns since the Unix epoch]; 0 keeps files byte-identical",
    )


class ExcitationConfig(_Strict):
    """One segment of a measured run's commanded voltage."""

    kind: Literal["triangle", "steps", "multisine"] = Field(..., description="segment type [-]: triangle, steps or multisine")
    duration: float = _pos("segment length [s] (steps: hold time per level)")
    amplitude_v: float = Field(0.0, ge=0, description="triangle/multisine amplitude [V]")
    offset_v: float = Field(0.0, description="triangle/multisine centre [V]")
    frequency_hz: float = Field(0.0, ge=0, description="triangle frequency [Hz]")
    levels_v: list[float] = Field(default_factory=list, description="step levels [V], each held `duration` s")
    ramp: float = Field(5e-3, gt=0, description="rise time of a step [s]")
    f_min_hz: float = Field(5.0, gt=0, description="multisine lowest frequency [Hz]")
    f_max_hz: float = Field(2000.0, gt=0, description="multisine highest frequency [Hz]")

    @model_validator(mode="after")
    def _kind(self) -> "ExcitationConfig":
        if self.kind == "triangle" and not (self.frequency_hz > 0 and self.amplitude_v > 0):
            raise ValueError("a triangle needs frequency_hz > 0 and amplitude_v > 0")
        if self.kind == "steps" and not self.levels_v:
            raise ValueError("steps need levels_v")
        if self.kind == "multisine" and not (self.amplitude_v > 0 and self.f_max_hz > self.f_min_hz):
            raise ValueError("a multisine needs amplitude_v > 0 and f_max_hz > f_min_hz")
        return self


def PlantEffectConfig(**fields):
    """An effect's Params (effects/): the table of ``[plant_effect]`` / ``[measurement.effect]`` by name."""
    return fx.parse(**fields)


class MeasurementConfig(_Strict):
    """`piezorun simulate`: a measured run of the simulated stage and sensors."""

    sample_rate_hz: float = Field(..., ge=1000, description="sample rate of the recording [Hz] (>= 1 kHz)")
    spread: float = Field(0.03, ge=0, lt=0.3, description="relative spread of the unit vs Tables 1/3 [-]")
    qh0_fraction: float = Field(0.3, ge=0, le=1, description="max |q_h(0)| as a fraction of b/a [-]")
    record_current: bool = Field(True, description="write the current column i [-]")
    fine: Int = Field(16, ge=1, le=64, description="integration substeps per sample of the truth [-]")
    excitation: list[ExcitationConfig] = Field(
        ..., min_length=1, description="commanded voltage segments, played one after another")
    effect: MeasurementEffectConfig = Field(NoEffect(), description="effect in the truth plant [-]: a table with its `name` (effects/)")
    effects: list[MeasurementEffectConfig] = Field(
        default_factory=list, description="more effects in the truth plant [-], each a table with its `name` (effects/)")

    @property
    def truth_effects(self) -> list:
        """``effect`` and ``effects`` in the registry's (physical) order, ``none`` dropped."""
        return fx.ordered([self.effect, *self.effects])

    @property
    def T(self) -> float:
        """Sample period of the recording [s]."""
        return 1.0 / self.sample_rate_hz


_SAFE_NAME = re.compile(r"\w[\w.+=,@ -]*")


def _safe_name(v: object) -> object:
    # the name becomes a folder under results/: one path component, portable, not hidden
    if isinstance(v, str) and not (
        len(v) <= 100 and _SAFE_NAME.fullmatch(v) and not v.endswith((" ", "."))
    ):
        raise ValueError(
            f"{v!r} is not a safe folder name (it defaults to the file's stem): use 1-100 letters, digits, "
            "spaces and _ . + = , @ -, starting with a letter, digit or _ (no path separators, no '..')"
        )
    return v


class Config(_Strict):
    """One experiment: the stage, the DAQ chain, the controllers and the timeline."""

    name: Annotated[str, BeforeValidator(_safe_name)] = Field(
        "experiment", description="experiment name: the results folder results/<name>/ [-]")
    seed: Int = Field(..., ge=0, le=2**63 - 1, description="random seed for all noise [-]")
    plant: PlantConfig = Field(..., description="Table 1")
    hysteresis: HysteresisConfig = Field(..., description="Table 3")
    amplifier: AmplifierConfig = Field(..., description="voltage amplifier")
    daq: DaqConfig = Field(..., description="sample rate, converters and filters")
    sensors: SensorsConfig = Field(..., description="interferometer and current sensor")
    reference: ReferenceConfig = Field(..., description="triangle reference")
    observer: ObserverConfig = Field(..., description="observer process noise")
    iss: IssConfig = Field(..., description="ISS controller")
    identification: IdentificationConfig = Field(..., description="online identification")
    experiment: ExperimentConfig = Field(..., description="timeline")
    measurement: MeasurementConfig | None = Field(None, description="`piezorun simulate` only")
    plant_effect: EffectConfig | None = Field(None, description="closing the loop (run --plant-effect): an effect of the truth plant [-] (effects/)")
    plant_effects: list[EffectConfig] = Field(
        default_factory=list, description="closing the loop: more effects of the truth plant [-], each a table with its `name` (effects/)")
    recording: RecordingConfig = Field(default_factory=RecordingConfig, description="recordings (optional)")

    @property
    def run_samples(self) -> tuple[int, int]:
        """(quiet, scan) sample counts of one scenario run [-]: experiment.quiet (at least 10 samples)
        and reference.duration at daq.sample_rate_hz."""
        n_q, n = _run_counts(self)
        return int(round(n_q)), int(round(n))

    @property
    def truth_effects(self) -> list:
        """The closed-loop truth plant's effects: ``plant_effect`` and ``plant_effects`` in the
        registry's (physical) order."""
        return fx.ordered([self.plant_effect, *self.plant_effects])

    @model_validator(mode="after")
    def _consistent(self) -> "Config":
        problems: list[tuple[str | None, str]] = list(_nyquist_problems(self))
        if self.reference.duration * self.reference.frequency_hz < 1.0:
            problems.append(("reference.duration", f"{self.reference.duration:g} s must cover at least one "
                                                   f"period of reference.frequency_hz = {self.reference.frequency_hz:g} Hz"))
        if not self.experiment.warmup < self.reference.duration:
            problems.append(("experiment.warmup", f"{self.experiment.warmup:g} s must be shorter than "
                                                  f"reference.duration = {self.reference.duration:g} s"))
        # the scan must be measurable: at least one interferometer LSB, inside its range
        r, xs, adc = self.reference, self.sensors.interferometer, self.daq.adc
        lsb_x = adc.lsb * abs(xs.gain)
        if not r.amplitude >= lsb_x:
            problems.append(("reference.amplitude", f"{r.amplitude:g} m must be at least one interferometer LSB "
                                                    f"(daq.adc LSB x |sensors.interferometer.gain| = {lsb_x:g} m)"))
        lo, hi = sorted((adc.v_min * xs.gain, adc.v_max * xs.gain))
        if not lo <= r.offset - r.amplitude <= r.offset + r.amplitude <= hi:
            problems.append(("reference.offset", (
                f"the scan {r.offset - r.amplitude:g} .. {r.offset + r.amplitude:g} m (offset -+ amplitude) must lie "
                f"inside the interferometer's range {lo:g} .. {hi:g} m (daq.adc range x sensors.interferometer.gain)")))
        for key, flt in (("daq.reconstruction.cutoff_hz", self.daq.reconstruction),
                         ("daq.anti_aliasing.cutoff_hz", self.daq.anti_aliasing)):
            # the filters must pass the scan: below it the board's models of them (charge sampling
            # gain, W(s)) are singular (8e-297 Hz passed check and failed in the design)
            if r.frequency_hz < self.daq.sample_rate_hz / 2 and not flt.cutoff_hz > r.frequency_hz:   # else Nyquist says it
                problems.append((key, f"{flt.cutoff_hz:g} Hz must be above the scan's reference.frequency_hz = "
                                      f"{r.frequency_hz:g} Hz (the filter must pass the scan)"))
        problems += _effect_problems(self, self.daq.sample_rate_hz / 2)
        _raise(problems)
        check_resources(self)
        return self


def _excitation_rate(m: MeasurementConfig) -> float:
    """Largest |du/dt| of a measured run's triangles and steps [V/s] (experiments/simulate.excitation):
    a triangle's 4 A f, a step's largest jump over its ramp. A multisine's depends on its random
    phases: `simulate` checks the drive it draws (experiments/simulate.py)."""
    rate = 0.0
    for seg in m.excitation:
        if seg.kind == "triangle":
            rate = max(rate, 4.0 * seg.amplitude_v * seg.frequency_hz)
        elif seg.kind == "steps":
            lv = seg.levels_v
            jumps = [abs(b - a) for a, b in zip(lv, lv[1:])]
            rate = max(rate, max(jumps, default=0.0) / seg.ramp)
    return rate


def _operating_gain(cfg: Config, y_min: float, y_max: float) -> float:
    """Static gain b0bar K_q / a0bar [m/V] on the loop of a scan between y_min and y_max [m]
    (plant/parameters.StageParams.operating_gain, here from the config's fields in SI)."""
    p, h = cfg.plant, cfg.hysteresis
    s = h.coulombs_per_unit
    kq = operating_kq(y_min, y_max, b0bar=p.b0bar, a0bar=p.a0bar, alpha=h.alpha, beta=h.beta * s, gamma=h.gamma * s)[0]
    return static_gain(p.b0bar, kq, p.a0bar)


def _effect_problems(cfg: Config, nyq: float) -> list[tuple[str | None, str]]:
    """Each effect of the closed-loop and the measured truth plant checked against the run (its
    module's ``check``: Nyquist, delay line, passivity), and a list holding an effect at most once."""
    problems: list[tuple[str | None, str]] = []
    _, b, c = cfg.hysteresis.abc

    def where(section: str, items: list, single, e) -> str:
        return section if e is single else f"{section}s[{items.index(e)}]"

    pe = [e for e in (cfg.plant_effect, *cfg.plant_effects) if e is not None]
    if pe:
        r = cfg.reference
        g = _operating_gain(cfg, r.offset - r.amplitude, r.offset + r.amplitude)
        ctx = dict(nyquist_hz=nyq, computation_delay=cfg.experiment.computation_delay, b_over_c=b / c,
                   du_max=4.0 * r.amplitude * r.frequency_hz / g)
        for e in pe:
            w = where("plant_effect", cfg.plant_effects, cfg.plant_effect, e)
            problems += [(f"{w}.{k}", msg) for k, msg in fx.checks(e, **ctx)]
        problems += _once("plant_effect", pe)
        pf = [e.name for e in pe if getattr(fx.get(e.name).module, "board_prefilter", False)]
        if len(pf) > 1:
            problems.append(("plant_effects", f"at most one effect with a prefilter on the board per plant, not "
                                              f"{' and '.join(pf)}"))
    m = cfg.measurement
    if m is not None:
        me = [e for e in (m.effect, *m.effects) if e.name != "none"]
        # no Nyquist or delay-line limit: the recording's fine grid and delay are not the board's
        ctx = dict(nyquist_hz=math.inf, computation_delay=None, b_over_c=b / c, du_max=_excitation_rate(m))
        for e in me:
            w = where("measurement.effect", m.effects, m.effect, e)
            problems += [(f"{w}.{k}", msg) for k, msg in fx.checks(e, **ctx)]
        problems += _once("measurement.effect", me)
    return problems


def _once(section: str, es: list) -> list[tuple[str, str]]:
    seen = [e.name for e in es]
    dup = sorted({n for n in seen if seen.count(n) > 1})
    return [(f"{section}s", f"effect '{n}' given more than once") for n in dup]


def _frequencies(cfg: "Config"):
    """(key, value [Hz], kind) of every frequency field of ``cfg`` that is in use (a 0 that means
    "off" or an effect's field of another effect is not). kind: "board" (a frequency the controller
    realises or samples), "grid" (an analog frequency of the closed-loop truth plant),
    "measurement" (sampled by `piezorun simulate`), "measurement grid" (its truth plant)."""
    d, i = cfg.daq, cfg.iss
    yield "daq.reconstruction.cutoff_hz", d.reconstruction.cutoff_hz, "board"
    yield "daq.anti_aliasing.cutoff_hz", d.anti_aliasing.cutoff_hz, "board"
    yield "reference.frequency_hz", cfg.reference.frequency_hz, "board"
    yield "iss.disturbance_bandwidth_hz", i.disturbance_bandwidth_hz, "board"
    yield "iss.position_crossover_hz", i.position_crossover_hz, "board"
    yield "iss.bias_crossover_hz", i.bias_crossover_hz, "board"
    yield "amplifier.bandwidth_hz", cfg.amplifier.bandwidth_hz, "grid"

    for e in cfg.truth_effects:
        w = "plant_effect" if e is cfg.plant_effect else f"plant_effects[{cfg.plant_effects.index(e)}]"
        for key, f, side in fx.frequencies(e):
            yield f"{w}.{key}", f, side
    m = cfg.measurement
    if m is not None:
        for k, seg in enumerate(m.excitation):
            if seg.kind == "triangle":
                yield f"measurement.excitation[{k}].frequency_hz", seg.frequency_hz, "measurement"
            if seg.kind == "multisine":
                yield f"measurement.excitation[{k}].f_max_hz", seg.f_max_hz, "measurement"
        for e in (m.effect, *m.effects):
            if e.name == "none":
                continue
            w = "measurement.effect" if e is m.effect else f"measurement.effects[{m.effects.index(e)}]"
            for key, f, _ in fx.frequencies(e):
                yield f"{w}.{key}", f, "measurement grid"


def _nyquist_problems(cfg: "Config"):
    """The one Nyquist rule: every frequency in use lies below the Nyquist frequency of the
    sampling that realises it (the board's rate for what the controller samples or computes, the
    integration grid for the truth plant's analog dynamics); 0 = off is not checked."""
    fs, S = cfg.daq.sample_rate_hz, cfg.daq.substeps
    limits = {"board": (fs / 2, f"Nyquist (daq.sample_rate_hz / 2 = {fs / 2:g} Hz)"),
              "grid": (fs * S / 2, f"the plant grid's Nyquist (daq.sample_rate_hz * daq.substeps / 2 = {fs * S / 2:g} Hz)")}
    m = cfg.measurement
    if m is not None:
        limits["measurement"] = (m.sample_rate_hz / 2,
                                 f"the measured run's Nyquist (measurement.sample_rate_hz / 2 = {m.sample_rate_hz / 2:g} Hz)")
        g = m.sample_rate_hz * m.fine / 2
        limits["measurement grid"] = (g, "the measured run's truth grid's Nyquist "
                                         f"(measurement.sample_rate_hz * measurement.fine / 2 = {g:g} Hz)")
    for key, f, kind in _frequencies(cfg):
        limit, why = limits[kind]
        if f != 0 and not f < limit:
            what = "the highest harmonic pickup_hz x pickup_harmonics = " if key.endswith("harmonics") else ""
            yield key, f"{what}{f:g} Hz must be below {why}"


# ---- resource limits ----------------------------------------------------------------------------

GRID_DOUBLES = 4
"""float64 arrays per plant-grid node a run holds: the interferometer's and the current sensor's
noise and bias paths (daq/chain.py SensorErrors.generate), drawn once per config and held by
every scenario of it; one more with a displacement disturbance effect (drift, pickup)."""

SAMPLE_DOUBLES = 72
"""float64 values per scan sample at the peak of the heaviest command, ~10 % margin: 65 measured with
tracemalloc for one scenario holding its whole log (N_LOG + 6 = 59) and its reference arrays; ``run``
now 55 (each finished result is digested, experiments/table4.digest; before, 65 with every result
holding its table signals)."""

MEASUREMENT_FINE_DOUBLES = 12
"""float64 arrays per fine-grid node of `piezorun simulate` (experiments/simulate.py: charge
basis, charge, mechanics; 6 measured, 10 with a second resonance, margin)."""

MEASUREMENT_SAMPLE_DOUBLES = 8
"""float64 arrays per recorded sample of `piezorun simulate` (t, u, x, i, noise; 2-4 measured)."""

MULTISINE_DOUBLES = 80
"""Transient float64 values per sample of a multisine segment: its 40 sines evaluated at once."""

OVERHEAD_BYTES = 64 * 2**20
"""What `simulate` allocates whatever its length (see RUN_OVERHEAD_BYTES for a closed-loop run)."""

RUN_OVERHEAD_BYTES = 48 * 2**20
"""What a closed-loop run allocates whatever its length: observer and filter designs, tables, figures
(``run`` of a 1 s ci_short with figures: 50 MB traced in all, 36 MB of it the per-sample terms)."""

MEMORY_CAP = 8 * 2**30
"""A run may use at most this much memory, and at most half of the machine's."""


def _machine_memory() -> int | None:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


def memory_limit() -> int:
    """The most a run may allocate [bytes]: ``MEMORY_CAP`` or half the machine's memory, the smaller."""
    phys = _machine_memory()
    return MEMORY_CAP if not phys else min(MEMORY_CAP, phys // 2)


def _run_counts(cfg: Config) -> tuple[float, float]:
    # in floats: during validation the counts may be astronomically large (or inf)
    fs = cfg.daq.sample_rate_hz
    return max(cfg.experiment.quiet * fs, 10.0), cfg.reference.duration * fs


def _run_bytes(cfg: Config) -> float:
    n_q, n = _run_counts(cfg)
    nodes = (n_q + n) * cfg.daq.substeps + 1
    g = GRID_DOUBLES + (1 if any(fx.get(e.name).side == "displacement" for e in cfg.truth_effects) else 0)
    return 8.0 * (g * nodes + SAMPLE_DOUBLES * n) + RUN_OVERHEAD_BYTES


def estimate_memory(cfg: Config) -> int:
    """Peak memory of a closed-loop run (``run``, a ``sweep`` case, a plant-effect run) of ``cfg`` [bytes].

    With n_q quiet and n scan samples (:attr:`Config.run_samples`) and S = daq.substeps:
    ``8 (G ((n_q + n) S + 1) + SAMPLE_DOUBLES n) + RUN_OVERHEAD_BYTES``, G = ``GRID_DOUBLES`` (+1 with a
    drift or pickup [plant_effect]). tests/test_config.py holds it above the measured peak.
    """
    return math.ceil(_run_bytes(cfg))


def measurement_samples(m: MeasurementConfig) -> float:
    """Samples of the measured run of ``m`` (experiments/simulate.py excitation), ramps included [-]."""
    fs = m.sample_rate_hz
    n = 0.0
    for seg in m.excitation:
        if seg.kind == "steps":
            n += len(seg.levels_v) * (seg.duration * fs + max(seg.ramp * fs, 2.0))
        else:
            n += seg.duration * fs + max(0.02 * fs, 2.0)
    return n


def _measurement_bytes(m: MeasurementConfig) -> float:
    n = measurement_samples(m)
    n_ms = max((s.duration * m.sample_rate_hz for s in m.excitation if s.kind == "multisine"), default=0.0)
    return 8.0 * (MEASUREMENT_FINE_DOUBLES * n * m.fine + MEASUREMENT_SAMPLE_DOUBLES * n
                  + MULTISINE_DOUBLES * n_ms) + OVERHEAD_BYTES


def estimate_measurement_memory(m: MeasurementConfig) -> int:
    """Peak memory of `piezorun simulate` on ``m`` [bytes]: with n samples (:func:`measurement_samples`)
    on a grid ``fine`` times finer, ``8 (MEASUREMENT_FINE_DOUBLES n fine + MEASUREMENT_SAMPLE_DOUBLES n
    + MULTISINE_DOUBLES n_ms) + OVERHEAD_BYTES``, n_ms the longest multisine segment's samples."""
    return math.ceil(_measurement_bytes(m))


def _gib(b: float) -> str:
    g = b / 2**30
    return f"{g:.3g} GiB" if g < 1e3 else f"{g:.3e} GiB" if g >= 1e6 else f"{g:,.0f} GiB"


def check_resources(cfg: Config) -> None:
    """Refuse a config whose run or measured run would not fit in :func:`memory_limit` (one problem
    each, naming the fields); called by :class:`Config`'s validation, so before anything runs."""
    limit = memory_limit()
    problems: list[tuple[str | None, str]] = []
    need = _run_bytes(cfg)
    if not need <= limit:
        n = sum(_run_counts(cfg))
        problems.append(("daq.sample_rate_hz", (
            f"a run of {n:.4g} samples ((experiment.quiet + reference.duration) x daq.sample_rate_hz) "
            f"x {cfg.daq.substeps} daq.substeps needs about {_gib(need)}, above the limit of {_gib(limit)}")))
    m = cfg.measurement
    if m is not None:
        need = _measurement_bytes(m)
        if not need <= limit:
            problems.append(("measurement.sample_rate_hz", (
                f"the measured run of {measurement_samples(m):.4g} samples (measurement.excitation durations x "
                f"measurement.sample_rate_hz) x {m.fine} measurement.fine needs about {_gib(need)}, "
                f"above the limit of {_gib(limit)}")))
    _raise(problems)


# ---- loading --------------------------------------------------------------------------------------

_UNIT = {"C": 1.0, "mC": 1e-3, "uC": 1e-6, "nC": 1e-9}


def charge_scale(unit: str) -> float:
    """Coulombs per ``unit``."""
    return _UNIT[unit]


_EFFECT_TAGS = set(fx.names(library_only=False)) | {"none"}


def _path(loc: tuple) -> str:
    out = ""
    for i, p in enumerate(loc):
        if isinstance(p, str) and p in _EFFECT_TAGS and i > 0 and (
                isinstance(loc[i - 1], int) or loc[i - 1] in ("effect", "plant_effect")):
            continue   # the tag of a union discriminated by `name` (effects/): not a key of the file
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


_TOML_TYPE = {str: "a string", bool: "a boolean", int: "an integer", float: "a float", list: "an array",
              dict: "a table"}


def _shown(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (int, str)):
        return repr(v)
    return _TOML_TYPE.get(type(v), type(v).__name__)


def _is_section(loc: tuple) -> bool:
    """Whether ``loc`` (no list indices) names a table, i.e. a sub-model, of :class:`Config`."""
    model: type[BaseModel] | None = Config
    for p in loc:
        field = model.model_fields.get(p) if model is not None and isinstance(p, str) else None
        if field is None:
            return False
        ann = field.annotation
        model = next((a for a in (ann, *getattr(ann, "__args__", ())) if isinstance(a, type)
                      and issubclass(a, BaseModel)), None)
    return model is not None


def _message(err: dict) -> str:
    kind, v = err["type"], err.get("input")
    if kind == "extra_forbidden":
        return "unknown key"
    if kind == "union_tag_not_found":
        return "required key `name` missing (the effect: " + ", ".join(fx.names(library_only=False)) + ")"
    if kind == "union_tag_invalid":
        return f"name: unknown effect {_shown(err['ctx']['tag'])}: " + err["ctx"]["expected_tags"]
    if kind == "missing":
        return "required section missing" if _is_section(err["loc"]) else "required key missing"
    if kind == "finite_number":
        return f"must be a finite number, not {_shown(v)}"
    if kind in ("float_type", "int_type", "bool_type", "string_type", "list_type", "model_type",
                "dict_type", "int_from_float", "literal_error"):
        got = _TOML_TYPE.get(type(v), type(v).__name__)
        msg = err["msg"].replace("Input should be a valid number", "must be a number")
        msg = msg.replace("Input should be a valid integer", "must be an integer")
        msg = msg.replace("Input should be a valid boolean", "must be true or false")
        msg = msg.replace("Input should be a valid string", "must be a string")
        msg = msg.replace("Input should be a valid dictionary or instance of", "must be a table of")
        msg = msg.replace("Input should be", "must be")
        return f"{msg}, not {got} {_shown(v)}" if isinstance(v, (bool, int, float, str)) else f"{msg}, not {got}"
    msg = err["msg"].removeprefix("Value error, ").replace("Input should be", "must be")
    if isinstance(v, (bool, int, float)) and kind in ("greater_than", "greater_than_equal", "less_than",
                                                       "less_than_equal", "too_short", "too_long"):
        msg = f"{msg}, not {_shown(v)}"
    return msg


def _lines(exc: ValidationError, source: str) -> list[str]:
    lines = []
    for err in exc.errors():
        where = _path(err["loc"])
        cause = (err.get("ctx") or {}).get("error")
        if isinstance(cause, _Problems):
            for key, msg in cause.items:
                path = ".".join(p for p in (where, key) if p) or "(top level)"
                lines.append(f"{source}: {path}: {msg}")
        else:
            lines.append(f"{source}: {where or '(top level)'}: {_message(err)}")
    return list(dict.fromkeys(lines))


def from_dict(data: dict, source: str = "<config>") -> Config:
    """Validate a parsed TOML table; raise :class:`ConfigError` naming the file and every bad key."""
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_lines(exc, source)) from None


def load(path: str | Path) -> Config:
    """Read and validate a TOML experiment config (the name defaults to the file's stem)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    data.setdefault("name", path.stem)
    return from_dict(data, str(path))


def config_hash(cfg: Config) -> str:
    """Stable short hash of the resolved config (for recordings and sweeps)."""
    # a config without the closing-the-loop section, or with the default recording section, hashes
    # as it did before the section existed
    skip: dict = {k: True for k in ("plant_effect", "plant_effects") if not getattr(cfg, k)}
    if cfg.recording == RecordingConfig():
        skip["recording"] = True
    if cfg.measurement is not None and not cfg.measurement.effects:
        skip["measurement"] = {"effects": True}
    return hashlib.sha256(cfg.model_dump_json(exclude=skip).encode()).hexdigest()[:16]
