"""The simulated DAQ chain around the stage, one controller sample at a time.

DAC (quantised, zero-order hold) -> reconstruction filter -> amplifier -> stage
-> interferometer / current sensor (+ noise + bias) -> anti-aliasing filters -> ADC,
and the measured charge as the running integral of the measured current (section 3),
so a current bias integrates into a charge ramp.

The kernel :func:`chain_sample` works on one flat array (``ChainModel.pack()``, layout ``CH``):
the constants and the state of every block, owned by the loop. One array per call keeps numba's
reference counting out of the per-sample loop. The truth plant's effects beyond the paper's model
(creep, second mode, disturbance, rate-dependent hysteresis) are plant/truth_effects.py's; this module keeps the DAQ.
"""

from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from ..config import Config
from ..jit import loop_kernel
from ..layout import declare
from ..lti import (FOH2, DiscreteLTI, FohDiscretization, butterworth, discretize, foh, pack_foh, pack_sampled,
                   sampled_add, sampled_begin, sampled_end, sampled_hold_advance, sampled_layout, sampled_node_output,
                   sampled_output, sampled_state, state_space)
from .. import effects as fx
from ..plant.parameters import StageParams
from ..plant.stage import stage_substep
from ..plant.truth_effects import FX, TruthEffects, as_list, displacement, effects_substep, rate_width
from ..signals import CHAIN
from .amplifier import drive
from .converter import clipped, converter_steps, quantize_steps
from .sensors import disturbance

# the per-sample truth/DAQ record chain_sample writes (the schema: piezorun/signals.py)
REC = declare("REC", **{sig.name: 1 for sig in CHAIN})
N_SIG = REC.size
SIGNALS = tuple((sig.name, sig.unit) for sig in CHAIN)
# the record's rows under their older names (readers of record arrays: tests/test_plant_effect.py)
(SIG_X1, SIG_X2, SIG_Q, SIG_QH, SIG_I, SIG_UACT, SIG_VX, SIG_VI, SIG_YX, SIG_YI, SIG_ADCX, SIG_ADCI, SIG_XFX) = (
    REC.x1, REC.x2, REC.q, REC.qh, REC.i, REC.u_act, REC.v_interferometer, REC.v_current, REC.v_interferometer_aa,
    REC.v_current_aa, REC.adc_interferometer, REC.adc_current, REC.x_effect)

# The packed chain array: constants, the state scalars, the mechanics block, the record, then the
# filter and effects blocks (their sizes depend on the config) at the offsets stored in o_*.
CH = declare(
    "CH", a=1, b=1, c=1, h=1, T=1, gx=1, gi=1, S=1, o_drive=1, o_aax=1, o_aai=1, o_fx=1,
    # b/a of (15) and the reciprocals of h and of the sensor gains: no division in the kernel's
    # substeps (each the IEEE quotient the kernel would take, so the same values to the bit)
    ba=1, inv_h=1, inv_gx=1, inv_gi=1,
    adc_min=1, adc_lsb=1, adc_top=1, dac_min=1, dac_lsb=1, dac_top=1,
    qh=1, u=1, q=1, vx=1, vi=1, mech=FOH2.size, rec=REC.size,
    # samples a converter saturated (its input outside its range): DAC, interferometer ADC, current ADC
    n_dac_clip=1, n_adcx_clip=1, n_adci_clip=1,
)
# what the DAQ hands the board each sample: the measured displacement [m], current [A] and
# charge (running integral of the current) [C]
MEAS = declare("MEAS", x=1, i=1, q=1)


def operating_kq_of(cfg: Config, p: StageParams) -> float:
    """K_q (19) on the reference's loop [C/V]."""
    r = cfg.reference
    return p.operating_kq(r.offset - r.amplitude, r.offset + r.amplitude)[0]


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
    effects: TruthEffects = TruthEffects()        # the truth plant's effects beyond the paper's model

    @property
    def h(self) -> float:
        return self.T / self.substeps

    @property
    def disturbance(self) -> bool:
        """The truth plant adds a displacement disturbance (drift, pickup) to the stage's x1."""
        return self.effects.disturbance

    @classmethod
    def from_config(cls, cfg: Config, params: StageParams | None = None, effect=None) -> "ChainModel":
        """The chain of ``cfg``; ``effect`` (effects/ Params, one, a list or None) adds effects to
        the truth plant, each in its place: the amplifier's bandwidth with the load (actuator side;
        its loop delay is the loop's), a rate term in the width of (15) (charge), creep on the
        actuator voltage and a second mode driven by the charge (mechanics), a displacement
        disturbance (added to x1)."""
        p = params or StageParams.from_config(cfg)
        T = 1.0 / cfg.daq.sample_rate_hz
        S = cfg.daq.substeps
        h = T / S
        A, B = state_space(p.a0bar, p.a1, p.b0bar)
        a, b, c = p.abc
        aa = cfg.daq.anti_aliasing
        conv = lambda k: (k.v_min, k.v_max, k.bits)  # noqa: E731
        amp = cfg.amplifier
        effects = as_list(effect)
        for part in fx.truth_parts(effects, stage=p, gain=math.nan, h=h):
            if part.amplifier_bandwidth_hz is not None:
                amp = amp.model_copy(update={"bandwidth_hz": part.amplifier_bandwidth_hz})
        r = cfg.reference
        gain = p.operating_gain(r.offset - r.amplitude, r.offset + r.amplitude) if effects else math.nan
        return cls(
            T=T, substeps=S, mech=foh(A, B, h), a=a, b=b, c=c, effects=TruthEffects.from_effects(effects, p, gain, h),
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
        o_drive = CH.size
        o_aax = o_drive + len(drive_)
        o_aai = o_aax + len(aax)
        o_fx = o_aai + len(aai)
        adc_lsb, adc_top = converter_steps(*self.adc)
        dac_lsb, dac_top = converter_steps(*self.dac)
        head = CH.pack(
            a=self.a, b=self.b, c=self.c, h=self.h, T=self.T, gx=self.gain_x, gi=self.gain_i, S=S,
            ba=self.b / self.a, inv_h=1.0 / self.h, inv_gx=1.0 / self.gain_x, inv_gi=1.0 / self.gain_i,
            o_drive=o_drive, o_aax=o_aax, o_aai=o_aai, o_fx=o_fx if self.effects.any else 0,
            adc_min=self.adc[0], adc_lsb=adc_lsb, adc_top=adc_top, dac_min=self.dac[0], dac_lsb=dac_lsb,
            dac_top=dac_top, qh=qh0, q=qh0, mech=pack_foh(self.mech),
        )
        blocks = [head, drive_, aax, aai]
        if self.effects.any:
            blocks.append(self.effects.pack(self.h))
        return np.concatenate(blocks)


def chain_state_indices(F: np.ndarray) -> list[int]:
    """Indices of the dynamic state in a packed chain array (for linearisation)."""
    idx = CH.indices("qh", "u", "q", "vx", "vi") + [CH.mech + i for i in FOH2.indices("x1", "x2")]
    for key in (CH.o_drive, CH.o_aax, CH.o_aai):
        o = int(F[key])
        n = int(F[o])
        xs = sampled_state(F, o)
        idx += list(range(xs, xs + n))
    return idx


@dataclass(frozen=True)
class SensorErrors:
    """Additive sensor errors [m] and [A]: ``x``, ``i`` (bias + white noise) and ``d`` on the plant grid,
    one entry per substep node; the true biases ``x_bias``, ``i_bias`` on the controller grid, one entry
    per sample (the plant grid's every ``substeps``-th node: only the log's true-bias columns read them)."""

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
        # own stream: the sensor noise of a run with an effect is that of the run without
        d = displacement(cfg.truth_effects, n, h, np.random.default_rng([cfg.seed if seed is None else seed, 7]))
        # the biases kept at the samples only: at a 10 s scan 2 x 12 MB less for the whole run
        S = cfg.daq.substeps
        return cls(x=x, i=i, x_bias=xb[::S].copy(), i_bias=ib[::S].copy(), d=np.zeros(1) if d is None else d)


# what chain_sample reads of the chain array's layout: the substeps, the effects block's offset (0: none)
# and the layouts of the drive and anti-aliasing filter blocks (lti.sampled_layout)
ChainLayout = namedtuple("ChainLayout", "S ofx Ld Lx Li")


@njit(cache=True, inline="always")
def chain_layout(F) -> ChainLayout:
    """The layout of the chain array F (constant over a run), read once per loop call: inside each
    sample these integers were float reads of F, converted, then read again for each filter's layout,
    one dependent chain at the start of every sample (issue 24 item 2)."""
    return ChainLayout(int(F[CH.S]), int(F[CH.o_fx]), sampled_layout(F, int(F[CH.o_drive])),
                       sampled_layout(F, int(F[CH.o_aax])), sampled_layout(F, int(F[CH.o_aai])))


@njit(cache=True, inline="always")
def chain_sample(k, v_dac, F, ex, ei, ed, CL):
    """Advance the hardware (block F of layout ``CH``, ``CL = chain_layout(F)``) over sample k with
    DAC output v_dac [V].

    Fills the record row of F (``REC``: truth and DAQ signals at the end of the sample)
    and returns the ADC readings (interferometer [V], current sensor [V]). ``ed`` is the truth
    plant's displacement disturbance on the plant grid [m] (read only with such an effect).
    """
    a, b, c, h = F[CH.a], F[CH.b], F[CH.c], F[CH.h]
    S, ofx = CL.S, CL.ofx
    qh, u, q, vx, vi = F[CH.qh], F[CH.u], F[CH.q], F[CH.vx], F[CH.vi]
    base = k * S
    q_start = q
    xe = 0.0
    # multiplications in the substeps (a division is several times slower), the quotients packed
    ba, inv_h, inv_gx, inv_gi = F[CH.ba], F[CH.inv_h], F[CH.inv_gx], F[CH.inv_gi]
    # the filters are linear: each takes its inputs at the substep nodes and advances once per sample
    Ld, Lx, Li = CL.Ld, CL.Lx, CL.Li
    sampled_begin(F, Lx, vx)
    sampled_begin(F, Li, 0.0)
    for j in range(S):
        # ZOH: the DAC output is constant over the sample; the drive's output at node j + 1
        u1 = sampled_node_output(F, Ld, j + 1, v_dac)
        q0 = q
        ba_s = ba
        if ofx > 0 and F[ofx + FX.has_rate] > 0:
            # rate-dependent hysteresis: the width of (15) at this substep's voltage rate
            ba_s = rate_width(F, ofx, b, (u1 - u) * inv_h) / a
        qh, q = stage_substep(F, CH.mech, qh, u, u1, q0, a, ba_s, c)
        if ofx > 0:
            xe = effects_substep(F, ofx, u, u1, q0, q, ed[base + j + 1] if F[ofx + FX.has_disturbance] > 0 else 0.0)
        u = u1
        i_avg = (q - q0) * inv_h
        vx = (F[CH.mech + FOH2.x1] + xe + ex[base + j + 1]) * inv_gx
        sampled_add(F, Lx, j + 1, vx)      # FOH between the nodes
        vi = (i_avg + ei[base + j]) * inv_gi
        sampled_add(F, Li, j, vi)          # ZOH: held over substep j
    sampled_hold_advance(F, Ld, v_dac)
    sampled_end(F, Lx)
    sampled_end(F, Li)
    yx = sampled_output(F, Lx, vx)
    yi = sampled_output(F, Li, vi)
    adc_x = quantize_steps(yx, F[CH.adc_min], F[CH.adc_lsb], F[CH.adc_top])
    adc_i = quantize_steps(yi, F[CH.adc_min], F[CH.adc_lsb], F[CH.adc_top])
    F[CH.n_adcx_clip] += clipped(yx, F[CH.adc_min], F[CH.adc_lsb], F[CH.adc_top])
    F[CH.n_adci_clip] += clipped(yi, F[CH.adc_min], F[CH.adc_lsb], F[CH.adc_top])
    F[CH.qh], F[CH.u], F[CH.q], F[CH.vx], F[CH.vi] = qh, u, q, vx, vi
    r = CH.rec
    F[r + REC.x1] = F[CH.mech + FOH2.x1]
    F[r + REC.x2] = F[CH.mech + FOH2.x2]
    F[r + REC.q] = q
    F[r + REC.qh] = qh
    F[r + REC.i] = (q - q_start) / (S * h)  # true current averaged over the sample
    F[r + REC.u_act] = u
    F[r + REC.v_interferometer] = vx
    F[r + REC.v_current] = vi
    F[r + REC.v_interferometer_aa] = yx
    F[r + REC.v_current_aa] = yi
    F[r + REC.adc_interferometer] = adc_x
    F[r + REC.adc_current] = adc_i
    F[r + REC.x_effect] = xe
    return adc_x, adc_i


# the closed loop calls the chain as a function of its own (the same code, compiled apart rather than
# inlined): inlined beside the board, the one large function spilled to the stack (perf: a 2.7 KB frame,
# its reloads among the hottest instructions); apart, each gets its own registers (issue 24 item 2)
chain_call = loop_kernel(chain_sample.py_func)


@njit(cache=True, inline="always")
def diverged(F) -> bool:
    """True once the truth plant's state is no longer finite."""
    return not math.isfinite(F[CH.mech + FOH2.x1])


@njit(cache=True, inline="always")
def dac_output(F, v: float) -> float:
    """The DAC's output [V] for the board's command v [V] (quantised, clipped; a clipped sample counted)."""
    F[CH.n_dac_clip] += clipped(v, F[CH.dac_min], F[CH.dac_lsb], F[CH.dac_top])
    return quantize_steps(v, F[CH.dac_min], F[CH.dac_lsb], F[CH.dac_top])


@njit(cache=True, inline="always")
def integrate_charge(q_prev: float, i_prev: float, i_now: float, T: float) -> float:
    """Measured charge: trapezoidal running integral of the measured current [C]."""
    return q_prev + 0.5 * T * (i_prev + i_now)


@njit(cache=True, inline="always")
def measure(F, meas, adc_x: float, adc_i: float) -> None:
    """The ADC readings in SI into the block ``meas`` (layout MEAS), the charge integrated on."""
    i_new = F[CH.gi] * adc_i
    meas[MEAS.q] = integrate_charge(meas[MEAS.q], meas[MEAS.i], i_new, F[CH.T])
    meas[MEAS.x] = F[CH.gx] * adc_x
    meas[MEAS.i] = i_new


@loop_kernel
def _open_loop(v_dac, F, ex, ei, ed, rec, qmeas, T):
    i_prev = 0.0
    q_m = 0.0
    gi = F[CH.gi]
    CL = chain_layout(F)
    for k in range(v_dac.shape[0]):
        ax_, ai_ = chain_sample(k, v_dac[k], F, ex, ei, ed, CL)
        for j in range(N_SIG):
            rec[k, j] = F[CH.rec + j]
        i_now = gi * ai_
        q_m = integrate_charge(q_m, i_prev if k > 0 else i_now, i_now, T)
        i_prev = i_now
        qmeas[k] = q_m


def dac_command(model: ChainModel, u: np.ndarray) -> np.ndarray:
    """Quantised DAC output [V] for a desired actuator voltage u [V] (u / amplifier gain)."""
    lo, hi, bits = model.dac
    from .converter import quantize_array

    return quantize_array(np.asarray(u, dtype=float) / model.amp_gain, lo, hi, bits)


def open_loop(model: ChainModel, F: np.ndarray, v_dac: np.ndarray, errors: SensorErrors) -> dict[str, np.ndarray]:
    """Drive the chain array F (of ``model``, from sample 0) with DAC outputs v_dac [V]; F keeps the
    state at the end. The per-sample truth and DAQ signals (``SIGNALS``), ``v_dac`` [V],
    ``x_meas`` [m], ``i_meas`` [A] and ``q_meas`` [C] (integrated from 0)."""
    n = len(v_dac)
    rec = np.empty((n, N_SIG))
    qmeas = np.empty(n)
    _open_loop(v_dac, F, errors.x, errors.i, errors.d, rec, qmeas, model.T)
    out = {name: rec[:, k].copy() for k, (name, _) in enumerate(SIGNALS)}
    out["v_dac"] = v_dac
    out["x_meas"] = model.gain_x * out["adc_interferometer"]
    out["i_meas"] = model.gain_i * out["adc_current"]
    out["q_meas"] = qmeas
    return out


CLIP_COUNTERS = {"DAC": CH.n_dac_clip, "interferometer ADC": CH.n_adcx_clip, "current ADC": CH.n_adci_clip}
"""Converter -> index in the chain array of its count of saturated samples."""


def clip_counts(F: np.ndarray) -> dict[str, int]:
    """Samples each converter has saturated so far in the chain array ``F``."""
    return {name: int(F[k]) for name, k in CLIP_COUNTERS.items()}


def readings(x: float, i: float, q: float) -> np.ndarray:
    """The DAQ's readings block (MEAS): displacement [m], current [A], charge [C]."""
    return MEAS.pack(x=x, i=i, q=q)


def readings_state_indices() -> list[int]:
    """Indices of the dynamic state of the readings block (for linearisation)."""
    return MEAS.indices("q", "x", "i")


def run_open_loop(cfg: Config, u_cmd: np.ndarray, errors: SensorErrors | None = None) -> dict[str, np.ndarray]:
    """Drive the chain with actuator-voltage commands u_cmd [V] (one per sample).

    Returns the per-sample truth and DAQ signals (see ``SIGNALS``), ``v_dac`` [V],
    ``x_meas`` [m], ``i_meas`` [A] and ``q_meas`` [C].
    """
    model = ChainModel.from_config(cfg)
    n = len(u_cmd)
    errors = errors or SensorErrors.generate(cfg, n)
    out = open_loop(model, model.pack(StageParams.from_config(cfg).qh0), dac_command(model, u_cmd), errors)
    out["t"] = np.arange(1, n + 1) * model.T
    return out
