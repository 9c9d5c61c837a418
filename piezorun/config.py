"""Experiment configuration: TOML -> validated pydantic models -> SI parameters.

Built once at the edge (CLI) and passed down as typed objects. Every field states
its unit. Table 3's hysteresis parameters are given in the charge unit they were
identified in (``charge_unit``) and converted to coulombs once, in :func:`load`.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator


class ConfigError(ValueError):
    """A config that cannot be used; ``str()`` is one line naming file, key and problem."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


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
        ..., description="charge unit in which beta and gamma were identified"
    )
    alpha: float = _pos("alpha of (8) [1/V]")
    beta: float = _pos("beta of (8) [charge_unit/V]")
    gamma: float = Field(..., description="gamma of (8) [charge_unit/V^2]")
    U_star: float = _pos("coercive voltage U* of the relaxed bound, section 2.3 [V]")
    qh0: float = Field(0.0, description="initial hysteretic charge q_h(0) [charge_unit]")

    @model_validator(mode="after")
    def _bounds(self) -> "HysteresisConfig":
        ratio = self.gamma / self.alpha
        if not ratio > self.beta:
            raise ValueError(
                f"gamma/alpha = {ratio:.6g} must exceed beta = {self.beta:.6g} (section 2.3)"
            )
        relaxed = self.beta / (1.0 - math.exp(-2.0 * self.alpha * self.U_star))
        if not ratio - self.beta < relaxed:
            raise ValueError(
                f"gamma/alpha - beta = {ratio - self.beta:.6g} violates the relaxed bound "
                f"beta/(1-exp(-2 alpha U*)) = {relaxed:.6g} (section 2.3)"
            )
        if abs(self.qh0) > (ratio - self.beta) / self.alpha:
            raise ValueError("|qh0| must not exceed b/a (Proposition 1 / section 4)")
        return self


class AmplifierConfig(_Strict):
    gain: float = _pos("voltage gain [V/V] (PDL200: 20)")
    bandwidth_hz: float = Field(
        0.0, ge=0, description="first-order -3 dB bandwidth with the stack load [Hz]; 0 = ideal"
    )


class ConverterConfig(_Strict):
    """dSPACE DS1103 DAC/ADC (section 7.1)."""

    bits: int = Field(16, ge=2, le=32, description="resolution [bit]")
    v_min: float = Field(-10.0, description="lower end of the range [V]")
    v_max: float = Field(10.0, description="upper end of the range [V]")

    @model_validator(mode="after")
    def _range(self) -> "ConverterConfig":
        if not self.v_max > self.v_min:
            raise ValueError("v_max must exceed v_min")
        return self

    @property
    def lsb(self) -> float:
        """Quantisation step [V]."""
        return (self.v_max - self.v_min) / 2**self.bits


class SensorConfig(_Strict):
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
            raise ValueError("gain must be non-zero")
        return self


class FilterConfig(_Strict):
    """Analog Butterworth filter designed by scipy.signal.butter(analog=True)."""

    order: int = Field(..., ge=0, le=8, description="filter order [-]; 0 = no filter")
    cutoff_hz: float = _pos("-3 dB cut-off frequency [Hz]")


class DaqConfig(_Strict):
    sample_rate_hz: float = _pos("controller / converter sample rate [Hz]")
    substeps: int = Field(..., ge=1, le=1000, description="plant integration substeps per sample [-]")
    dac: ConverterConfig = ConverterConfig()
    adc: ConverterConfig = ConverterConfig()
    reconstruction: FilterConfig
    anti_aliasing: FilterConfig


class SensorsConfig(_Strict):
    interferometer: SensorConfig
    current: SensorConfig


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
            raise ValueError("varsigma_ratio must be <= 1: varsigma is a lower bound of |beta|")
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
        True, description="identify online; false: estimates stay at truth * (1 + initial_error) (section 9)"
    )

    @model_validator(mode="after")
    def _p0(self) -> "IdentificationConfig":
        if self.P0 * math.sqrt(3.0) > self.R0:
            raise ValueError("P0 must satisfy ||P(0)|| <= R0 (Table 2)")
        return self


class ExperimentConfig(_Strict):
    """Timeline: quiet segment (u = 0, measures R), warm-up (identification converges), evaluation."""

    quiet: float = _pos("quiet segment with u = 0 before the reference starts [s]")
    warmup: float = _pos("time after the quiet segment before the RMS window opens [s]")
    computation_delay: int = Field(
        1, ge=0, le=4, description="samples between reading the ADC and the DAC output [-]"
    )
    parameter_error_study: float = Field(
        0.01, ge=0, lt=0.5, description="compensator parameter error of the section 9 study [-]"
    )


class ExcitationConfig(_Strict):
    """One segment of a measured run's commanded voltage."""

    kind: Literal["triangle", "steps", "multisine"] = Field(..., description="segment type")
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


class TruthEffectConfig(_Strict):
    """An effect in the simulated truth plant (piezorun/plant/effects.py); the file does not say which."""

    name: Literal["none", "creep", "second_resonance", "actuator_dynamics", "drift", "periodic_disturbance",
                  "sensor_quadratic"] = Field("none", description="effect in the truth plant")
    creep_gains: list[float] = Field(default_factory=list, description="creep element gains, fraction of the static gain [-]")
    creep_taus: list[float] = Field(default_factory=list, description="creep time constants [s]")
    resonance_hz: float = Field(3500.0, gt=0, description="second mode frequency [Hz]")
    resonance_zeta: float = Field(0.02, gt=0, lt=1, description="second mode damping ratio [-]")
    resonance_gain: float = Field(0.03, description="second mode gain, fraction of the first [-]")
    actuator_bandwidth_hz: float = Field(0.0, ge=0, description="amplifier bandwidth with the load [Hz]; 0 = ideal")
    actuator_delay: int = Field(0, ge=0, le=10, description="loop delay [samples]")
    drift_walk: float = Field(0.0, ge=0, description="random-walk drift intensity [m/sqrt(s)]")
    drift_quadratic: float = Field(0.0, description="quadratic thermal drift reached at the end [m]")
    pickup_hz: float = Field(50.0, gt=0, description="mains frequency [Hz]")
    pickup_amplitudes: list[float] = Field(default_factory=list, description="pickup amplitude per harmonic [m]")
    quadratic: float = Field(0.0, description="sensor nonlinearity x + quadratic * x^2 / 1 um [-] (not in the library)")


class PlantEffectConfig(TruthEffectConfig):
    """Closing the loop: an effect in the closed-loop truth plant, and the knobs of the compensators
    built on the augmented model (experiments/plant_effect.py). Effect parameters as in
    [measurement.effect]; here ``actuator_delay`` counts controller samples, creep gains are fractions
    of the operating static gain b0bar K_q / a0bar, drift and pickup are real stage displacement."""

    name: Literal["creep", "second_resonance", "actuator_dynamics", "drift", "periodic_disturbance"] = Field(
        ..., description="effect in the closed-loop truth plant")
    drift_bandwidth_hz: float = Field(2.0, gt=0, description="bandwidth of the drift estimator [Hz]")
    pickup_harmonics: int = Field(3, ge=1, le=8, description="harmonics of the pickup estimator [-]")
    pickup_bandwidth_hz: float = Field(2.0, gt=0, description="convergence bandwidth of the pickup estimator [Hz]")

    @model_validator(mode="after")
    def _creep(self) -> "PlantEffectConfig":
        if len(self.creep_gains) != len(self.creep_taus):
            raise ValueError("creep_gains and creep_taus need one entry per creep element")
        if any(t <= 0 for t in self.creep_taus):
            raise ValueError("creep_taus must be positive")
        if any(g <= -0.5 for g in self.creep_gains):
            raise ValueError("creep_gains must be above -0.5 (the creep inverse would not be stable)")
        return self


class MeasurementConfig(_Strict):
    """`piezorun simulate`: a measured run of the simulated stage and sensors."""

    sample_rate_hz: float = _pos("sample rate of the recording [Hz] (>= 1 kHz)")
    spread: float = Field(0.03, ge=0, lt=0.3, description="relative spread of the unit vs Tables 1/3 [-]")
    qh0_fraction: float = Field(0.3, ge=0, le=1, description="max |q_h(0)| as a fraction of b/a [-]")
    record_current: bool = Field(True, description="write the current column i")
    fine: int = Field(16, ge=1, le=64, description="integration substeps per sample of the truth [-]")
    excitation: list[ExcitationConfig] = Field(..., min_length=1)
    effect: TruthEffectConfig = TruthEffectConfig()

    @model_validator(mode="after")
    def _rate(self) -> "MeasurementConfig":
        if self.sample_rate_hz < 1000:
            raise ValueError("sample_rate_hz must be at least 1 kHz")
        return self


class Config(_Strict):
    name: str = Field("experiment", description="experiment name (output folder)")
    seed: int = Field(..., ge=0, description="random seed for all noise [-]")
    plant: PlantConfig
    hysteresis: HysteresisConfig
    amplifier: AmplifierConfig
    daq: DaqConfig
    sensors: SensorsConfig
    reference: ReferenceConfig
    observer: ObserverConfig
    iss: IssConfig
    identification: IdentificationConfig
    experiment: ExperimentConfig
    measurement: MeasurementConfig | None = None
    plant_effect: PlantEffectConfig | None = None

    @model_validator(mode="after")
    def _nyquist(self) -> "Config":
        nyq = self.daq.sample_rate_hz / 2.0
        for key, f in (
            ("daq.reconstruction.cutoff_hz", self.daq.reconstruction.cutoff_hz),
            ("daq.anti_aliasing.cutoff_hz", self.daq.anti_aliasing.cutoff_hz),
            ("reference.frequency_hz", self.reference.frequency_hz),
        ):
            if not f < nyq:
                raise ValueError(f"{key} = {f:g} Hz must be below Nyquist {nyq:g} Hz")
        if self.reference.duration * self.reference.frequency_hz < 1.0:
            raise ValueError("reference.duration must cover at least one period")
        if not self.experiment.warmup < self.reference.duration:
            raise ValueError("experiment.warmup must be shorter than reference.duration")
        if self.amplifier.bandwidth_hz and not self.amplifier.bandwidth_hz < nyq * self.daq.substeps:
            raise ValueError("amplifier.bandwidth_hz must be below the plant grid's Nyquist")
        pe = self.plant_effect
        if pe is not None:
            if pe.name == "actuator_dynamics" and self.experiment.computation_delay + pe.actuator_delay > 6:
                raise ValueError("plant_effect.actuator_delay: computation_delay + actuator_delay must be at most 6 samples")
            if pe.name == "second_resonance" and not pe.resonance_hz < nyq:
                raise ValueError(f"plant_effect.resonance_hz = {pe.resonance_hz:g} Hz must be below Nyquist {nyq:g} Hz")
        return self


_UNIT = {"C": 1.0, "mC": 1e-3, "uC": 1e-6, "nC": 1e-9}


def charge_scale(unit: str) -> float:
    """Coulombs per ``unit``."""
    return _UNIT[unit]


def _loc(err: dict) -> str:
    return ".".join(str(p) for p in err["loc"] if not isinstance(p, int)) or "(top level)"


def _message(err: dict) -> str:
    kind = err["type"]
    if kind == "extra_forbidden":
        return "unknown key"
    if kind == "missing":
        return "required key missing"
    msg = err["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    return msg


def from_dict(data: dict, source: str = "<config>") -> Config:
    """Validate a parsed TOML table; raise :class:`ConfigError` with file and key."""
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        raise ConfigError(f"{source}: {_loc(err)}: {_message(err)}") from None


def load(path: str | Path) -> Config:
    """Read and validate a TOML experiment config."""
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
    # a config without the closing-the-loop section hashes as it did before the section existed
    skip = {"plant_effect"} if cfg.plant_effect is None else None
    return hashlib.sha256(cfg.model_dump_json(exclude=skip).encode()).hexdigest()[:16]
