"""The simulated DAQ chain around the stage, one controller sample at a time.

DAC (quantised, zero-order hold) -> reconstruction filter -> amplifier -> stage
-> interferometer / current sensor (+ noise + bias) -> anti-aliasing filters -> ADC,
and the measured charge as the running integral of the measured current (section 3),
so a current bias integrates into a charge ramp.

The kernel :func:`chain_sample` works on plain arrays; all state lives in a
:class:`ChainState` owned by the loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ..config import Config
from ..plant.mechanics import FohDiscretization, foh, state_space
from ..plant.parameters import StageParams
from ..plant.stage import stage_substep
from .amplifier import drive
from .converter import quantize
from .filters import DiscreteLTI, butterworth, discretize, lti_output, lti_step
from .sensors import disturbance

# Rows of the per-sample truth/DAQ record written by chain_sample.
SIG_X1, SIG_X2, SIG_Q, SIG_QH, SIG_I, SIG_UACT, SIG_VX, SIG_VI, SIG_YX, SIG_YI, SIG_ADCX, SIG_ADCI = range(12)
N_SIG = 12
SIGNALS = (
    ("x1", "m"), ("x2", "m/s"), ("q", "C"), ("qh", "C"), ("i", "A"), ("u_act", "V"),
    ("v_interferometer", "V"), ("v_current", "V"), ("v_interferometer_aa", "V"),
    ("v_current_aa", "V"), ("adc_interferometer", "V"), ("adc_current", "V"),
)


@dataclass(frozen=True)
class ChainModel:
    """Everything the kernel needs, discretised once on the plant grid h = T / substeps."""

    T: float
    substeps: int
    mech: FohDiscretization
    a: float
    b: float
    c: float
    drive: DiscreteLTI
    aa_x: DiscreteLTI
    aa_i: DiscreteLTI
    gain_x: float     # m/V
    gain_i: float     # A/V
    amp_gain: float   # V/V
    dac: tuple[float, float, int]
    adc: tuple[float, float, int]

    @property
    def h(self) -> float:
        return self.T / self.substeps

    @classmethod
    def from_config(cls, cfg: Config, params: StageParams | None = None) -> "ChainModel":
        p = params or StageParams.from_config(cfg)
        T = 1.0 / cfg.daq.sample_rate_hz
        S = cfg.daq.substeps
        h = T / S
        A, B = state_space(p.a0bar, p.a1, p.b0bar)
        a, b, c = p.abc
        aa = cfg.daq.anti_aliasing
        conv = lambda k: (k.v_min, k.v_max, k.bits)  # noqa: E731
        return cls(
            T=T, substeps=S, mech=foh(A, B, h), a=a, b=b, c=c,
            drive=discretize(drive(cfg.daq.reconstruction, cfg.amplifier), h, "zoh"),
            aa_x=discretize(butterworth(aa.order, aa.cutoff_hz), h, "foh"),
            aa_i=discretize(butterworth(aa.order, aa.cutoff_hz), h, "zoh"),
            gain_x=cfg.sensors.interferometer.gain, gain_i=cfg.sensors.current.gain,
            amp_gain=cfg.amplifier.gain, dac=conv(cfg.daq.dac), adc=conv(cfg.daq.adc),
        )

    def loop_args(self) -> tuple:
        """:meth:`args` followed by the DAC range and resolution."""
        return self.args() + self.dac

    def args(self) -> tuple:
        """The constant arguments of :func:`chain_sample`, in order."""
        m, d, ax, ai = self.mech, self.drive, self.aa_x, self.aa_i
        return (
            self.substeps, self.h, m.Phi, m.G0, m.G1, self.a, self.b, self.c,
            d.Ad, d.B0, d.C, d.D, ax.Ad, ax.B0, ax.B1, ax.C, ax.D, ai.Ad, ai.B0, ai.C, ai.D,
            self.gain_x, self.gain_i, self.adc[0], self.adc[1], self.adc[2],
        )


@dataclass
class ChainState:
    """Mutable state of the simulated hardware (mechanics, filters, hysteresis, sensor inputs)."""

    xm: np.ndarray    # (x1 [m], x2 [m/s])
    xd: np.ndarray    # drive filter + amplifier states
    xax: np.ndarray   # interferometer anti-aliasing filter
    xai: np.ndarray   # current anti-aliasing filter
    sc: np.ndarray    # scalars: qh [C], u_act [V], q [C], v_x [V], v_i [V]

    @classmethod
    def at_rest(cls, model: ChainModel, qh0: float = 0.0) -> "ChainState":
        sc = np.array([qh0, 0.0, qh0, 0.0, 0.0])
        return cls(
            xm=np.zeros(2), xd=np.zeros(model.drive.Ad.shape[0]),
            xax=np.zeros(model.aa_x.Ad.shape[0]), xai=np.zeros(model.aa_i.Ad.shape[0]), sc=sc,
        )

    def arrays(self) -> tuple:
        return self.xm, self.xd, self.xax, self.xai, self.sc


@dataclass(frozen=True)
class SensorErrors:
    """Additive sensor errors on the plant grid, one entry per substep node [m] and [A]."""

    x: np.ndarray
    i: np.ndarray
    x_bias: np.ndarray
    i_bias: np.ndarray

    @classmethod
    def generate(cls, cfg: Config, n_samples: int, seed: int | None = None) -> "SensorErrors":
        h = 1.0 / (cfg.daq.sample_rate_hz * cfg.daq.substeps)
        n = n_samples * cfg.daq.substeps + 1
        rng = np.random.default_rng(cfg.seed if seed is None else seed)
        xb, x = disturbance(cfg.sensors.interferometer, n, h, rng)
        ib, i = disturbance(cfg.sensors.current, n, h, rng)
        return cls(x=x, i=i, x_bias=xb, i_bias=ib)


@njit(cache=True)
def chain_sample(
    k, v_dac, xm, xd, xax, xai, sc, ex, ei, rec, tmp,
    S, h, Phi, G0, G1, a, b, c, dA, dB, dC, dD, axA, axB0, axB1, axC, axD, aiA, aiB, aiC, aiD,
    gx, gi, adc_min, adc_max, adc_bits,
):
    """Advance the hardware over sample k with DAC output v_dac [V]; fill rec[:N_SIG].

    Returns the ADC readings (interferometer [V], current sensor [V]) at the end of the sample.
    tmp: scratch array at least as long as the longest filter state.
    """
    qh, u, q, vx, vi = sc[0], sc[1], sc[2], sc[3], sc[4]
    base = k * S
    q_start = q
    for j in range(S):
        lti_step(xd, dA, dB, dB, v_dac, v_dac, tmp)  # ZOH: B1 unused (u0 == u1)
        u1 = lti_output(xd, dC, dD, v_dac)
        q0 = q
        qh, q = stage_substep(xm, qh, u, u1, q0, Phi, G0, G1, a, b, c)
        u = u1
        i_avg = (q - q0) / h
        vx1 = (xm[0] + ex[base + j + 1]) / gx
        lti_step(xax, axA, axB0, axB1, vx, vx1, tmp)
        vx = vx1
        vi = (i_avg + ei[base + j]) / gi
        lti_step(xai, aiA, aiB, aiB, vi, vi, tmp)
    yx = lti_output(xax, axC, axD, vx)
    yi = lti_output(xai, aiC, aiD, vi)
    adc_x = quantize(yx, adc_min, adc_max, adc_bits)
    adc_i = quantize(yi, adc_min, adc_max, adc_bits)
    sc[0], sc[1], sc[2], sc[3], sc[4] = qh, u, q, vx, vi
    rec[0] = xm[0]
    rec[1] = xm[1]
    rec[2] = q
    rec[3] = qh
    rec[4] = (q - q_start) / (S * h)  # true current averaged over the sample
    rec[5] = u
    rec[6] = vx
    rec[7] = vi
    rec[8] = yx
    rec[9] = yi
    rec[10] = adc_x
    rec[11] = adc_i
    return adc_x, adc_i


@njit(cache=True)
def integrate_charge(q_prev: float, i_prev: float, i_now: float, T: float) -> float:
    """Measured charge: trapezoidal running integral of the measured current [C]."""
    return q_prev + 0.5 * T * (i_prev + i_now)


@njit(cache=True)
def _open_loop(v_dac, xm, xd, xax, xai, sc, ex, ei, rec, qmeas, T, args):
    (S, h, Phi, G0, G1, a, b, c, dA, dB, dC, dD, axA, axB0, axB1, axC, axD,
     aiA, aiB, aiC, aiD, gx, gi, adc_min, adc_max, adc_bits) = args
    i_prev = 0.0
    q_m = 0.0
    tmp = np.empty(max(xd.shape[0], xax.shape[0], xai.shape[0], 1))
    for k in range(v_dac.shape[0]):
        ax_, ai_ = chain_sample(
            k, v_dac[k], xm, xd, xax, xai, sc, ex, ei, rec[k], tmp,
            S, h, Phi, G0, G1, a, b, c, dA, dB, dC, dD, axA, axB0, axB1, axC, axD,
            aiA, aiB, aiC, aiD, gx, gi, adc_min, adc_max, adc_bits,
        )
        i_now = gi * ai_
        q_m = integrate_charge(q_m, i_prev if k > 0 else i_now, i_now, T)
        i_prev = i_now
        qmeas[k] = q_m


def dac_command(model: ChainModel, u: np.ndarray) -> np.ndarray:
    """Quantised DAC output [V] for a desired actuator voltage u [V] (u / amplifier gain)."""
    lo, hi, bits = model.dac
    from .converter import quantize_array

    return quantize_array(np.asarray(u, dtype=float) / model.amp_gain, lo, hi, bits)


def run_open_loop(cfg: Config, u_cmd: np.ndarray, errors: SensorErrors | None = None) -> dict[str, np.ndarray]:
    """Drive the chain with actuator-voltage commands u_cmd [V] (one per sample).

    Returns the per-sample truth and DAQ signals (see ``SIGNALS``), ``v_dac`` [V],
    ``x_meas`` [m], ``i_meas`` [A] and ``q_meas`` [C].
    """
    model = ChainModel.from_config(cfg)
    n = len(u_cmd)
    errors = errors or SensorErrors.generate(cfg, n)
    state = ChainState.at_rest(model, StageParams.from_config(cfg).qh0)
    v = dac_command(model, u_cmd)
    rec = np.empty((n, N_SIG))
    qmeas = np.empty(n)
    _open_loop(v, *state.arrays(), errors.x, errors.i, rec, qmeas, model.T, model.args())
    out = {name: rec[:, k].copy() for k, (name, _) in enumerate(SIGNALS)}
    out["v_dac"] = v
    out["x_meas"] = model.gain_x * out["adc_interferometer"]
    out["i_meas"] = model.gain_i * out["adc_current"]
    out["q_meas"] = qmeas
    out["t"] = np.arange(1, n + 1) * model.T
    return out
