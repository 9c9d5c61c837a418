"""The simulated DAQ chain around the stage, one controller sample at a time.

DAC (quantised, zero-order hold) -> reconstruction filter -> amplifier -> stage
-> interferometer / current sensor (+ noise + bias) -> anti-aliasing filters -> ADC,
and the measured charge as the running integral of the measured current (section 3),
so a current bias integrates into a charge ramp.

The kernel :func:`chain_sample` works on one flat array (``ChainModel.pack()``): the
constants and the state of every block at fixed offsets, owned by the loop. One array per
call keeps numba's reference counting out of the per-sample loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from ..config import Config
from ..jit import loop_kernel
from ..plant.mechanics import MECH_SIZE, FohDiscretization, foh, pack_foh, state_space
from ..plant.effects import displacement_disturbance
from ..plant.mechanics import foh_step2
from ..plant.parameters import StageParams, operating_kq
from ..plant.stage import stage_substep
from .amplifier import drive
from .converter import converter_steps, quantize_steps
from .filters import (DiscreteLTI, butterworth, discretize, pack_sampled, sampled_add, sampled_begin, sampled_end,
                      sampled_hold_advance, sampled_layout, sampled_node_output, sampled_output, sampled_state)
from ..signals import CHAIN
from .sensors import disturbance

# Rows of the per-sample truth/DAQ record written by chain_sample.
(SIG_X1, SIG_X2, SIG_Q, SIG_QH, SIG_I, SIG_UACT, SIG_VX, SIG_VI, SIG_YX, SIG_YI, SIG_ADCX, SIG_ADCI,
 SIG_XFX) = range(13)
N_SIG = 13
SIGNALS = tuple((s.name, s.unit) for s in CHAIN)   # the schema: piezorun/signals.py


# Layout of the packed chain array: scalars first, then the blocks at the offsets stored in it.
(C_A, C_B, C_C, C_H, C_GX, C_GI, C_ADC_MIN, C_ADC_MAX, C_ADC_BITS, C_S, C_O_DRIVE, C_O_AAX, C_O_AAI,
 C_QH, C_U, C_Q, C_VX, C_VI, C_DAC_MIN, C_DAC_MAX, C_DAC_BITS, C_O_REC, C_O_FX,
 C_ADC_LSB, C_ADC_TOP, C_DAC_LSB, C_DAC_TOP) = range(27)
C_MECH = 27                       # mechanics block (10)
# Effects block (plant/effects.py in the truth plant; C_O_FX = 0: none):
#   [n_creep, has_mode2, has_disturbance, (G [m/V], exp(-h/tau), ramp gain, state) * n_creep, mode-2 FOH block]
FX_HEAD = 3
C_STATE_SCALARS = (C_QH, C_U, C_Q, C_VX, C_VI)


def operating_kq_of(cfg: Config, p: StageParams) -> float:
    """K_q (19) on the reference's loop [C/V]."""
    r = cfg.reference
    return operating_kq(p, r.offset - r.amplitude, r.offset + r.amplitude)[0]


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
    creep: tuple[tuple[float, float], ...] = ()   # (gain [m/V], tau [s]) per creep element on u_act
    mode2: FohDiscretization | None = None         # second mode driven by the charge [m per C]
    disturbance: bool = False                      # a displacement disturbance path ed [m] is added

    @property
    def h(self) -> float:
        return self.T / self.substeps

    @classmethod
    def from_config(cls, cfg: Config, params: StageParams | None = None, effect=None) -> "ChainModel":
        """The chain of ``cfg``; ``effect`` (a PlantEffectConfig) adds an effect to the truth plant:
        creep on the actuator voltage, a second mode driven by the charge, the amplifier's
        bandwidth with the load (its loop delay is the loop's), or a displacement disturbance."""
        p = params or StageParams.from_config(cfg)
        T = 1.0 / cfg.daq.sample_rate_hz
        S = cfg.daq.substeps
        h = T / S
        A, B = state_space(p.a0bar, p.a1, p.b0bar)
        a, b, c = p.abc
        aa = cfg.daq.anti_aliasing
        conv = lambda k: (k.v_min, k.v_max, k.bits)  # noqa: E731
        amp = cfg.amplifier
        name = effect.name if effect is not None else "none"
        creep, mode2 = (), None
        if name == "actuator_dynamics" and effect.actuator_bandwidth_hz > 0:
            amp = amp.model_copy(update={"bandwidth_hz": effect.actuator_bandwidth_hz})
        elif name == "creep":
            g = p.b0bar * operating_kq_of(cfg, p) / p.a0bar
            creep = tuple((k * g, tau) for k, tau in zip(effect.creep_gains, effect.creep_taus))
        elif name == "second_resonance":
            w2 = 2 * math.pi * effect.resonance_hz
            A2, B2 = state_space(w2 * w2, 2 * effect.resonance_zeta * w2, effect.resonance_gain * p.b0bar / p.a0bar * w2 * w2)
            mode2 = foh(A2, B2, h)
        return cls(
            T=T, substeps=S, mech=foh(A, B, h), a=a, b=b, c=c, creep=creep, mode2=mode2,
            disturbance=name in ("drift", "periodic_disturbance"),
            drive=discretize(drive(cfg.daq.reconstruction, amp), h, "zoh"),
            aa_x=discretize(butterworth(aa.order, aa.cutoff_hz), h, "foh"),
            aa_i=discretize(butterworth(aa.order, aa.cutoff_hz), h, "zoh"),
            gain_x=cfg.sensors.interferometer.gain, gain_i=cfg.sensors.current.gain,
            amp_gain=cfg.amplifier.gain, dac=conv(cfg.daq.dac), adc=conv(cfg.daq.adc),
        )

    def pack(self, qh0: float = 0.0) -> np.ndarray:
        """The chain array at rest (q_h = qh0): constants, block offsets, state, record row."""
        S = self.substeps
        drive_, aax, aai = pack_sampled(self.drive, S), pack_sampled(self.aa_x, S), pack_sampled(self.aa_i, S)
        o_drive = C_MECH + MECH_SIZE
        o_aax = o_drive + len(drive_)
        o_aai = o_aax + len(aax)
        o_rec = o_aai + len(aai)
        head = np.zeros(C_MECH)
        head[[C_A, C_B, C_C, C_H, C_GX, C_GI]] = self.a, self.b, self.c, self.h, self.gain_x, self.gain_i
        head[[C_ADC_MIN, C_ADC_MAX, C_ADC_BITS]] = self.adc
        head[[C_DAC_MIN, C_DAC_MAX, C_DAC_BITS]] = self.dac
        head[[C_ADC_LSB, C_ADC_TOP]] = converter_steps(*self.adc)
        head[[C_DAC_LSB, C_DAC_TOP]] = converter_steps(*self.dac)
        head[[C_S, C_O_DRIVE, C_O_AAX, C_O_AAI, C_O_REC]] = self.substeps, o_drive, o_aax, o_aai, o_rec
        head[C_QH] = head[C_Q] = qh0
        blocks = [head, pack_foh(self.mech), drive_, aax, aai, np.zeros(N_SIG)]
        if self.creep or self.mode2 is not None or self.disturbance:
            head[C_O_FX] = o_rec + N_SIG
            fxb = [float(len(self.creep)), float(self.mode2 is not None), float(self.disturbance)]
            for g, tau in self.creep:
                e = math.exp(-self.h / tau)
                fxb += [g, e, 1.0 - tau / self.h * (1.0 - e), 0.0]   # exact for a ramp, as effects.lowpass
            blocks.append(np.array(fxb))
            if self.mode2 is not None:
                blocks.append(pack_foh(self.mode2))
        return np.concatenate(blocks)


def chain_state_indices(CH: np.ndarray) -> list[int]:
    """Indices of the dynamic state in a packed chain array (for linearisation)."""
    idx = list(C_STATE_SCALARS) + [C_MECH + 8, C_MECH + 9]
    for key in (C_O_DRIVE, C_O_AAX, C_O_AAI):
        o = int(CH[key])
        n = int(CH[o])
        xs = sampled_state(CH, o)
        idx += list(range(xs, xs + n))
    return idx


@dataclass(frozen=True)
class SensorErrors:
    """Additive sensor errors on the plant grid, one entry per substep node [m] and [A]."""

    x: np.ndarray
    i: np.ndarray
    x_bias: np.ndarray
    i_bias: np.ndarray
    d: np.ndarray = field(default_factory=lambda: np.zeros(1))   # displacement disturbance [m] (effects)

    @classmethod
    def generate(cls, cfg: Config, n_samples: int, seed: int | None = None) -> "SensorErrors":
        h = 1.0 / (cfg.daq.sample_rate_hz * cfg.daq.substeps)
        n = n_samples * cfg.daq.substeps + 1
        rng = np.random.default_rng(cfg.seed if seed is None else seed)
        xb, x = disturbance(cfg.sensors.interferometer, n, h, rng)
        ib, i = disturbance(cfg.sensors.current, n, h, rng)
        pe = cfg.plant_effect
        d = np.zeros(1)
        if pe is not None and pe.name in ("drift", "periodic_disturbance"):
            # own stream: the sensor noise of a run with an effect is that of the run without
            d = displacement_disturbance(pe, n, h, np.random.default_rng([cfg.seed if seed is None else seed, 7]))
        return cls(x=x, i=i, x_bias=xb, i_bias=ib, d=d)


@njit(cache=True, inline="always")
def effects_substep(CH, o, u0, u1, q0, q1, d1):
    """Advance the truth plant's effects block at o over one substep; return their displacement [m]
    at its end: creep elements on the actuator voltage u0 -> u1 [V], the second mode driven by the
    charge q0 -> q1 [C], and the disturbance d1 [m]."""
    nc = int(CH[o])
    xe = d1 if CH[o + 2] > 0 else 0.0
    p = o + FX_HEAD
    for i in range(nc):
        y = CH[p + 1] * CH[p + 3] + (1.0 - CH[p + 1]) * u0 + CH[p + 2] * (u1 - u0)
        CH[p + 3] = y
        xe += CH[p] * y
        p += 4
    if CH[o + 1] > 0:
        foh_step2(CH, p, q0, q1)
        xe += CH[p + 8]
    return xe


@njit(cache=True, inline="always")
def chain_sample(k, v_dac, CH, ex, ei, ed):
    """Advance the hardware over sample k with DAC output v_dac [V].

    Fills the record row of CH (``SIGNALS``: truth and DAQ signals at the end of the sample)
    and returns the ADC readings (interferometer [V], current sensor [V]). ``ed`` is the truth
    plant's displacement disturbance on the plant grid [m] (read only with such an effect).
    """
    a, b, c, h, gx, gi = CH[C_A], CH[C_B], CH[C_C], CH[C_H], CH[C_GX], CH[C_GI]
    S = int(CH[C_S])
    od, oax, oai, orec = int(CH[C_O_DRIVE]), int(CH[C_O_AAX]), int(CH[C_O_AAI]), int(CH[C_O_REC])
    ofx = int(CH[C_O_FX])
    qh, u, q, vx, vi = CH[C_QH], CH[C_U], CH[C_Q], CH[C_VX], CH[C_VI]
    base = k * S
    q_start = q
    xe = 0.0
    # multiplications in the substeps (a division is several times slower)
    inv_h, inv_gx, inv_gi = 1.0 / h, 1.0 / gx, 1.0 / gi
    # the filters are linear: each takes its inputs at the substep nodes and advances once per sample
    Ld, Lx, Li = sampled_layout(CH, od), sampled_layout(CH, oax), sampled_layout(CH, oai)
    sampled_begin(CH, Lx, vx)
    sampled_begin(CH, Li, 0.0)
    for j in range(S):
        # ZOH: the DAC output is constant over the sample; the drive's output at node j + 1
        u1 = sampled_node_output(CH, Ld, j + 1, v_dac)
        q0 = q
        qh, q = stage_substep(CH, C_MECH, qh, u, u1, q0, a, b, c)
        if ofx > 0:
            xe = effects_substep(CH, ofx, u, u1, q0, q, ed[base + j + 1] if CH[ofx + 2] > 0 else 0.0)
        u = u1
        i_avg = (q - q0) * inv_h
        vx = (CH[C_MECH + 8] + xe + ex[base + j + 1]) * inv_gx
        sampled_add(CH, Lx, j + 1, vx)      # FOH between the nodes
        vi = (i_avg + ei[base + j]) * inv_gi
        sampled_add(CH, Li, j, vi)          # ZOH: held over substep j
    sampled_hold_advance(CH, Ld, v_dac)
    sampled_end(CH, Lx)
    sampled_end(CH, Li)
    yx = sampled_output(CH, Lx, vx)
    yi = sampled_output(CH, Li, vi)
    adc_x = quantize_steps(yx, CH[C_ADC_MIN], CH[C_ADC_LSB], CH[C_ADC_TOP])
    adc_i = quantize_steps(yi, CH[C_ADC_MIN], CH[C_ADC_LSB], CH[C_ADC_TOP])
    CH[C_QH], CH[C_U], CH[C_Q], CH[C_VX], CH[C_VI] = qh, u, q, vx, vi
    CH[orec + 0] = CH[C_MECH + 8]
    CH[orec + 1] = CH[C_MECH + 9]
    CH[orec + 2] = q
    CH[orec + 3] = qh
    CH[orec + 4] = (q - q_start) / (S * h)  # true current averaged over the sample
    CH[orec + 5] = u
    CH[orec + 6] = vx
    CH[orec + 7] = vi
    CH[orec + 8] = yx
    CH[orec + 9] = yi
    CH[orec + 10] = adc_x
    CH[orec + 11] = adc_i
    CH[orec + 12] = xe
    return adc_x, adc_i


@njit(cache=True, inline="always")
def integrate_charge(q_prev: float, i_prev: float, i_now: float, T: float) -> float:
    """Measured charge: trapezoidal running integral of the measured current [C]."""
    return q_prev + 0.5 * T * (i_prev + i_now)


@loop_kernel
def _open_loop(v_dac, CH, ex, ei, ed, rec, qmeas, T):
    i_prev = 0.0
    q_m = 0.0
    orec = int(CH[C_O_REC])
    gi = CH[C_GI]
    for k in range(v_dac.shape[0]):
        ax_, ai_ = chain_sample(k, v_dac[k], CH, ex, ei, ed)
        for j in range(N_SIG):
            rec[k, j] = CH[orec + j]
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
    CH = model.pack(StageParams.from_config(cfg).qh0)
    v = dac_command(model, u_cmd)
    rec = np.empty((n, N_SIG))
    qmeas = np.empty(n)
    _open_loop(v, CH, errors.x, errors.i, errors.d, rec, qmeas, model.T)
    out = {name: rec[:, k].copy() for k, (name, _) in enumerate(SIGNALS)}
    out["v_dac"] = v
    out["x_meas"] = model.gain_x * out["adc_interferometer"]
    out["i_meas"] = model.gain_i * out["adc_current"]
    out["q_meas"] = qmeas
    out["t"] = np.arange(1, n + 1) * model.T
    return out
