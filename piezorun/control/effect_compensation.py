"""Compensators built on the augmented model (closing the loop with a diagnosed effect).

Two board blocks, each one flat array like the other kernels' blocks:

- the prefilter PF, a discrete filter on the voltage after the hysteresis compensator: ``PF`` (its
  mode: PF_NONE, PF_AFTER_HC) then the packed filter; or (PF_RATE_HC, rate-dependent hysteresis) the
  rate term of the model's width of (15), with which the hysteresis compensator and the identification
  of (8) run on the rate-aware model; or (PF_ACTUATOR, actuator dynamics) the slow drive's model at the
  share the board estimates from the measured current (:func:`pack_actuator`).
- the effect estimator DE, which runs on the residual r = x_meas - x_bias - b0bar W(s) q_meas of
  the board's nominal model (6), driven by the measured charge (DE_DRIFT, DE_PICKUP), or a model of
  the effect's displacement (DE_CREEP) that the identification subtracts. Each mode declares its
  own block (``DE_DRIFT_BLOCK``, ...); all start with the mode.

Filters of the reference (the notch) act on the known scan before every controller, outside the ISS
loop (which would otherwise undo them): they are applied to the whole scan when a run is prepared
(:func:`filter_reference`); the notch is aimed ahead by its low-frequency group delay. The inverse
creep runs on the board instead (DE_CREEP: the scan minus the creep model at the scale the board
estimates, :func:`pack_creep_model`), as does the slow drive's aim ahead (PF_ACTUATOR).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..layout import declare
from .hysteresis_compensation import compensate, qh_hat_step
from ..lti import (ContinuousLTI, DiscreteLTI, controllable_form, discretize, lti_layout, lti_output, lti_simulate,
                   lti_step, pack_lti)

PF_NONE, PF_AFTER_HC, PF_RATE_HC, PF_ACTUATOR = 0, 2, 3, 4
DE_NONE, DE_DRIFT, DE_PICKUP, DE_CREEP, DE_CHAIN = 0, 1, 2, 3, 4

# the prefilter block: its mode, then the packed filter (variable size) at PF_BLOCK.filter
PF_BLOCK = declare("PF_BLOCK", mode=1, filter=1)
# the rate-aware hysteresis model: its rate term of the width of (15) [s/V], the board's last du*/dt [V/s]
PF_RATE_BLOCK = declare("PF_RATE_BLOCK", mode=1, width=1, dus=1)
ACT_RING = 8   # measured currents kept for the delay's check: shifts 0 .. 7 samples (>= MAX_LOOP_DELAY + 1)
# the slow drive's model and the online estimate of how much of it the stage has: the diagnosed extra
# time constant tau_d = tau_a - tau_n [s], the slow drive's tau_a [s] and exp(-T/tau_a) [-], the diagnosed
# extra delay [s], the board's low-passed du*/dt [V/s] and its last du*/dt [V/s], the Kalman filter's state x
# (theta_a, theta_d: the shares of the diagnosed slow drive and delay [-], the current's offset over
# ACT_SCALE [-]), its covariance P (3 x 3), process noise q [1/s] of each, the white residual's variance r
# [-], the gate (standard deviations) and its width, the shares in use [-]; then the delay's check
# (:func:`delay_check`): the diagnosed delay in samples [-], the window's forgetting factor per sample [-] and
# the samples before the check is used [-], the samples seen [-], rings of the board's voltage model without
# the extra delay (u filtered, u* filtered [V], its rate [V/s]), of the current (8) predicts of it and of the
# slow drive's regressor (both over ACT_SCALE [-]), of the reference aimed ahead by the diagnosed delay [m]
# and its slope [m/s], the low-pass of the rate for that regressor [V/s]; the
# window's weighted sums (over ACT_SCALE^2) per candidate delay m of the regressor squared and alone, of 1,
# and of the current's residual squared, times the regressor, alone; the delay's share the data support [-]
# and the delay in use [samples]
PF_ACT_BLOCK = declare("PF_ACT_BLOCK", mode=1, tau_d=1, tau_a=1, decay=1, delay=1, lp=1, du_prev=1, x=3, P=9, q=3,
                       r=1, gate=1, gate_width=1, used_a=1, used_d=1, n_delay=1, lam=1, warm=1, n=1,
                       v_u=ACT_RING, v_us=ACT_RING, v_dus=ACT_RING, v_i=ACT_RING, v_a=ACT_RING, v_yc=ACT_RING,
                       v_dyc=ACT_RING, lp0=1,
                       s_aa=ACT_RING, s_a=ACT_RING, s_1=1, s_ee=ACT_RING, s_ea=ACT_RING, s_e=ACT_RING,
                       share_d=1, shift=1)
# the effect estimator blocks, one per mode, each starting with the mode
DE_NONE_BLOCK = declare("DE_NONE_BLOCK", mode=1)
# tracking filter of the drift: bandwidth w [rad/s], prediction lead [s], the gate (the assumed bias walk's
# variance at t = 0 [m^2] and intensity [m^2/s], its start and width in standard deviations [-]), then the
# filter's level [m] and rate [m/s] and the share of it the gate passed last [-]
DE_DRIFT_BLOCK = declare("DE_DRIFT_BLOCK", mode=1, w=1, lead=1, var0=1, walk=1, gate=1, gate_width=1, level=1,
                         rate=1, share=1)
# harmonic LMS: fundamental w0 [rad/s], step mu [-], lead [s], harmonics H, offset [m], then
# (sin, cos) amplitudes [m] of each harmonic (2 H values from ``coef``)
DE_PICKUP_BLOCK = declare("DE_PICKUP_BLOCK", mode=1, w0=1, mu=1, lead=1, harmonics=1, offset=1, coef=1)
# creep model and the online estimate of its scale: number of elements; the Kalman filter's state x
# (theta: the diagnosed creep's scale [-], beta: b0bar over the board's estimate [-], offset: the
# interferometer's bias since the quiet segment over CREEP_SCALE [-]), its covariance P (3 x 3), process
# noise intensities q [1/s] of each, the white residual's variance r [-] (all over CREEP_SCALE), the bound
# theta_max [-], the gate (in standard deviations of theta) and its width, then the scale in use [-] and
# the creep it gave last [m]; then one CREEP_ELEMENT each from ``elements``
DE_CREEP_BLOCK = declare("DE_CREEP_BLOCK", mode=1, n=1, x=3, P=9, q=3, r=1, theta_max=1, gate=1, gate_width=1,
                         used=1, last=1, elements=1)
CREEP_ELEMENT = declare("CREEP_ELEMENT", kappa=1, decay=1, y=1)
# several estimators on one residual (several effects): their number, then each block from ``blocks``
DE_CHAIN_BLOCK = declare("DE_CHAIN_BLOCK", mode=1, n=1, blocks=1)
DE_DRIFT_SIZE, DE_NONE_SIZE = DE_DRIFT_BLOCK.size, DE_NONE_BLOCK.size
CREEP_ELEMENT_SIZE = CREEP_ELEMENT.size   # a plain int: numba reads a tuple's fields, not its class
NOTCH_DAMPING = 0.7  # damping of the notch's poles: a well-damped replacement for the cancelled mode


def _tf(num: np.ndarray, den: np.ndarray) -> ContinuousLTI:
    return ContinuousLTI(*controllable_form(num, den))   # scipy.signal.tf2ss's form (tests/test_lti.py)


def creep_inverse(kappas, taus) -> ContinuousLTI:
    """Inverse creep operator P(s) = 1 / (1 + sum_i kappa_i / (1 + s tau_i)) [-].

    The creep of plant/effects.py adds g sum_i kappa_i LP_tau_i(u) to the displacement g u; with
    u = P(s) u_c the stage moves g u_c. Stable for sum kappa_i > -1 (its poles lie between the taus).
    """
    den_all = np.array([1.0])
    for tau in taus:
        den_all = np.polymul(den_all, [tau, 1.0])
    total = den_all.copy()
    for i, k in enumerate(kappas):
        others = np.array([1.0])
        for j, tau in enumerate(taus):
            if j != i:
                others = np.polymul(others, [tau, 1.0])
        total = np.polyadd(total, k * others)
    return _tf(den_all, total)


def resonance_notch(f_hz: float, zeta: float) -> ContinuousLTI:
    """Notch (s^2 + 2 zeta w s + w^2) / (s^2 + 2 NOTCH_DAMPING w s + w^2), w = 2 pi f_hz; unit DC gain.

    Its zeros cancel the lightly damped poles of the second mode, so the feedforward no longer
    rings it at the triangle's corners.
    """
    w = 2 * math.pi * f_hz
    return _tf(np.array([1.0, 2 * zeta * w, w * w]), np.array([1.0, 2 * NOTCH_DAMPING * w, w * w]))


def actuator_lead(bandwidth_hz: float, nominal_bandwidth_hz: float, T: float) -> DiscreteLTI:
    """Discrete lead K (z - e_a) / (z - e_n), e = exp(-w T), K = (1 - e_n) / (1 - e_a).

    It is G_n(z) / G_a(z) of the two first-order drives sampled behind the DAC's hold, so that the
    drive of bandwidth w_a then gives, at every sample, the voltage of the nominal one w_n. (A
    continuous lead (1 + s/w_a)/(1 + s/w_n) held by the DAC would not: its time constant is
    comparable to T.) With an ideal nominal amplifier (0 Hz), w_n = 10 w_a.
    """
    wa = 2 * math.pi * bandwidth_hz
    wn = 2 * math.pi * nominal_bandwidth_hz if nominal_bandwidth_hz > 0 else 10 * wa
    ea, en = math.exp(-wa * T), math.exp(-wn * T)
    K = (1 - en) / (1 - ea)
    return DiscreteLTI(np.array([[en]]), np.array([1.0]), np.zeros(1), np.array([K * (en - ea)]), K)


def group_delay(sys: ContinuousLTI) -> float:
    """Low-frequency group delay -d(phase)/d(omega) at 0 of a unit-DC-gain filter [s]."""
    w = 1e-3
    return -float(np.angle(sys.response(np.array([w / (2 * np.pi)]))[0])) / w


def filter_reference(sys: ContinuousLTI, t: np.ndarray, y: np.ndarray, dy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sys y, sys dy/dt) of a reference that starts at rest (y(0) = 0): exact for y linear between
    samples (FOH); the rate is the filtered rate (d/dt commutes with an LTI filter at rest)."""
    D = discretize(sys, float(t[1] - t[0]), "foh")
    return lti_simulate(D, y), lti_simulate(D, dy)


def pack_prefilter(sys: DiscreteLTI | None, mode: int) -> np.ndarray:
    """PF block of a filter at the sample rate; None: no prefilter (an empty filter)."""
    if sys is None or mode == PF_NONE:
        return np.array([float(PF_NONE), 0.0])
    return np.concatenate([[float(mode)], pack_lti(sys)])


@njit(cache=True, inline="always")
def prefilter(F: np.ndarray, u: float) -> float:
    """Output of the PF block for the input u held over this sample; then one step."""
    L = lti_layout(F, PF_BLOCK.filter)
    y = lti_output(F, L, u)
    lti_step(F, L, u, u)
    return y


# CALIBRATION: the actuator estimator's constants (not the paper's): amperes of one unit of its offset
ACT_SCALE = 1e-4
# CALIBRATION: prior standard deviation of the slow drive's share: the diagnosis may be wholly wrong
ACT_THETA_SD0 = 1.0
# CALIBRATION: the current residual's white part per sample: 1e-6 A (the current sensor's floor is ~1.6e-8 A
# at 50 kHz; the rest is the hysteresis model's error of (8) while it is identified); larger is slower
ACT_RESIDUAL_SD = 1e-6
# CALIBRATION: the current's offset may walk 1e-7 A/sqrt(s) (10x the declared current-sensor walk)
ACT_OFFSET_WALK = 1e-7


# CALIBRATION: the delay check's window: 0.2 s (four corners of the 10 Hz triangle; a delay shows only where
# du*/dt turns)
ACT_DELAY_WINDOW = 0.2
# CALIBRATION: the diagnosed delay is used for the first 0.25 windows (0.05 s, the first corner). Sensitive on
# ISS+HC: its model's voltage jumps by the delay it drops while the identification converges; on ci_short
# ISS+HC without the effect reads 0.934 / 1.119 / 1.072 nm at 0.05 / 0.1 / 0.2 s against the nominal 0.944
# (configs/table4.toml at 0.2 s: 1.043 against 1.233); the shares it finds and the effect stage's rows did
# not change
ACT_DELAY_WARM = 0.25
# CALIBRATION: the diagnosed delay is kept unless its window residual exceeds the best candidate's by this
# factor: with the diagnosed slow drive on the stage a delay and more slow drive fit alike (ci_short: 13.97
# against 13.57 with no delay), without it the diagnosed delay's residual is 3.1-12x the best (the nominal
# drive, the slow drive alone; with the delay alone the diagnosed delay is the best): any factor in
# (1.04, 3.1) decides these the same
ACT_DELAY_REJECT = 1.5


def pack_actuator(bandwidth_hz: float, nominal_bandwidth_hz: float, delay: int, T: float, gate: float = 3.0,
                  gate_width: float = 0.5) -> np.ndarray:
    """PF block of the slow drive's and extra delay's compensator with an online check of the diagnosis.

    The board's model of the applied voltage us_f (u* through its nominal drive) is taken s_d D late,
    s_d the share of the diagnosed delay D = delay T [s] the measured current supports
    (:func:`delay_check`: the model's current (8) shifted by each whole sample up to D, the slow drive
    fitted at each), and becomes, with the share theta_a of the diagnosed slow drive (time constant
    tau_a, the nominal's tau_n), to first order in tau_d = tau_a - tau_n: us_f - theta_a tau_d
    LP_tau_a(dus_f/dt) (its rate likewise): the identification of (8), the observer and the charge then
    see the voltage the stage gets. theta_a is estimated by a Kalman filter of the measured current
    against the current (8) predicts of that voltage: a slow drive shows at the scan's corners, where
    dus_f/dt turns within tau_a; a hysteresis model error does not turn with it. As the drift's gate
    (:func:`drift_gate`), it is used beyond ``gate`` standard deviations, clipped to [0, 1].
    The scan is aimed ahead by D (the runner: BoardPart.preview) and the board steps it back by
    (1 - s_d) D; the feedforward's is aimed ahead by theta_a tau_d (a smooth signal known ahead, no lead
    on the voltage, whose high-frequency gain ~10 made a stage with the nominal drive clip its current
    ADC)."""
    if delay + 1 > ACT_RING:
        raise ValueError(f"actuator_delay {delay} beyond the board's delay check ({ACT_RING - 1} samples)")
    tau_a = 1.0 / (2 * math.pi * bandwidth_hz) if bandwidth_hz > 0 else 0.0
    tau_n = 1.0 / (2 * math.pi * nominal_bandwidth_hz) if nominal_bandwidth_hz > 0 else 0.0
    r = (ACT_RESIDUAL_SD / ACT_SCALE) ** 2
    # the delay's share is not in the Kalman filter (prior variance 0, used_d 1: its voltage model is already
    # delay_check's, at the delay the current supports): linearised there, a 2-sample shift of a corner that is
    # itself ~2 samples wide and the slow drive's corner signature were not told apart (both free, a stage
    # with neither gave shares 0.83 / 0.56 on ci_short, and ISS+HC 8.8 nm); delay_check shifts exactly
    P0 = np.diag([ACT_THETA_SD0 ** 2 if tau_a > 0 else 0.0, 0.0, r])
    z = np.zeros(ACT_RING)   # each ring starts empty (pack copies it)
    return PF_ACT_BLOCK.pack(mode=PF_ACTUATOR, tau_d=max(tau_a - tau_n, 0.0), tau_a=max(tau_a, T),
                             decay=math.exp(-T / max(tau_a, T)), delay=delay * T,
                             x=[1.0 if tau_a > 0 else 0.0, 1.0 if delay > 0 else 0.0, 0.0], P=P0.ravel(),
                             q=[0.0, 0.0, (ACT_OFFSET_WALK / ACT_SCALE) ** 2], r=r, gate=gate,
                             gate_width=gate_width, used_a=1.0 if tau_a > 0 else 0.0, used_d=1.0 if delay > 0 else 0.0,
                             n_delay=float(delay), lam=math.exp(-T / ACT_DELAY_WINDOW),
                             warm=ACT_DELAY_WARM * ACT_DELAY_WINDOW / T, n=0.0, v_u=z, v_us=z, v_dus=z, v_i=z,
                             v_a=z, v_yc=z, v_dyc=z, lp0=0.0, s_aa=z, s_a=z, s_1=0.0, s_ee=z, s_ea=z, s_e=z,
                             share_d=1.0 if delay > 0 else 0.0, shift=float(delay))


@njit(cache=True)   # not inlined: only the actuator compensator calls it (inlined, the nominal loop slowed 11-25 %)
def actuator_voltage(PF: np.ndarray, us_f: float, dus_f: float, T: float) -> tuple[float, float, float, float]:
    """(the applied voltage [V] and its rate [V/s] at the shares in use, the rate's correction per unit
    share of the slow drive and of the delay [V/s]) from the board's nominal model us_f, dus_f
    (:func:`pack_actuator`); one step of the low-pass of dus_f."""
    A = PF_ACT_BLOCK
    d = PF[A.decay]
    lp = d * PF[A.lp] + (1.0 - d) * dus_f
    PF[A.lp] = lp
    # d/dt LP(dus_f) = (dus_f - LP) / tau_a; d/dt dus_f by the last sample
    dd_a = -PF[A.tau_d] * (dus_f - lp) / PF[A.tau_a]
    dd_d = -PF[A.delay] * (dus_f - PF[A.du_prev]) / T
    PF[A.du_prev] = dus_f
    ua, ud = PF[A.used_a], PF[A.used_d]
    u = us_f - ua * PF[A.tau_d] * lp + (1.0 - ud) * PF[A.delay] * dus_f
    du = dus_f + ua * dd_a - (1.0 - ud) * dd_d
    return u, du, dd_a, dd_d


@njit(cache=True)   # not inlined: only the actuator compensator calls it (inlined, the nominal loop slowed 11-25 %)
def actuator_estimate(PF: np.ndarray, i_meas: float, i_model: float, di_a: float, di_d: float, T: float) -> None:
    """One Kalman step of the shares (theta_a, theta_d) from the measured current i_meas [A] against
    i_model [A], the current (8) predicts at the shares in use, and di_a, di_d [A] its change per unit
    share: z = i_meas - i_model + used_a di_a + used_d di_d = theta_a di_a + theta_d di_d + offset."""
    A = PF_ACT_BLOCK
    inv_s = 1.0 / ACT_SCALE
    h = (di_a * inv_s, di_d * inv_s, 1.0)
    z = (i_meas - i_model + PF[A.used_a] * di_a + PF[A.used_d] * di_d) * inv_s
    x, P = A.x, A.P
    for i in range(3):
        PF[P + 4 * i] += PF[A.q + i] * T
    ph0 = PF[P] * h[0] + PF[P + 1] * h[1] + PF[P + 2] * h[2]
    ph1 = PF[P + 3] * h[0] + PF[P + 4] * h[1] + PF[P + 5] * h[2]
    ph2 = PF[P + 6] * h[0] + PF[P + 7] * h[1] + PF[P + 8] * h[2]
    S = h[0] * ph0 + h[1] * ph1 + h[2] * ph2 + PF[A.r]
    e = z - (PF[x] * h[0] + PF[x + 1] * h[1] + PF[x + 2] * h[2])
    ph = (ph0, ph1, ph2)
    for i in range(3):
        PF[x + i] += ph[i] * e / S
    for i in range(3):
        for j in range(i, 3):
            v = PF[P + 3 * i + j] - ph[i] * ph[j] / S
            PF[P + 3 * i + j] = v
            PF[P + 3 * j + i] = v
    for i, f in ((0, A.used_a), (1, A.used_d)):
        if PF[P + 4 * i] > 0.0:
            share = drift_gate(PF[x + i], PF[P + 4 * i], PF[A.gate], PF[A.gate_width])
            PF[f] = share * min(max(PF[x + i], 0.0), 1.0)


@njit(cache=True, inline="always")
def _delay_residual(PF: np.ndarray, m: int) -> float:
    """The window's residual [-] at candidate delay m after the least-squares slow drive's share and
    offset: S_ee - [S_ea S_e] M^-1 [S_ea S_e]', M = [[S_aa, S_a], [S_a, S_1]]."""
    A = PF_ACT_BLOCK
    saa, sa, s1 = PF[A.s_aa + m], PF[A.s_a + m], PF[A.s_1]
    see, sea, se = PF[A.s_ee + m], PF[A.s_ea + m], PF[A.s_e + m]
    det = saa * s1 - sa * sa
    if det <= 0.0:
        return see
    return see - (s1 * sea * sea - 2.0 * sa * sea * se + saa * se * se) / det


@njit(cache=True, inline="always")
def _ring_at(PF: np.ndarray, o: int, n: int, delay: float) -> float:
    """The ring at offset o ``delay`` samples before sample n (linear between whole samples)."""
    m0 = int(math.floor(delay))
    f = delay - m0
    v = PF[o + (n - m0) % ACT_RING]
    if f > 0.0:
        v += f * (PF[o + (n - m0 - 1) % ACT_RING] - v)
    return v


@njit(cache=True)   # not inlined: only the actuator compensator calls it
def delay_check(PF: np.ndarray, u_f: float, us_f: float, dus_f: float, i_meas: float, i_base: float,
                di_du: float, yc: float, dyc: float) -> tuple[float, float, float, float, float]:
    """The board's voltage model (u_f, us_f [V], dus_f [V/s]: the board's filters without the extra delay)
    at the share of the diagnosed delay n T the measured current supports.

    i_base [A]: the current (8) predicts of that model without the slow drive, di_du [A s/V] its slope in
    du. For each candidate delay m in 0 .. n whole samples, least squares over the window (forgetting lam)
    of r_m(k) = i_meas(k) - i_base(k - m) = theta a(k - m) + c, a the slow drive's regressor (the current
    per unit share of it) and c an offset, both fitted per m: the slow drive (a first-order lag) is told
    from the delay by shape: its regressor starts at each corner of du*/dt and decays with tau_a, a delay
    moves the whole corner, its onset included, which no theta mimics, except where both are on the stage
    (then a delay and more slow drive fit alike: the diagnosis is kept). Unless the diagnosed m = n leaves
    ACT_DELAY_REJECT x the least residual, s = 1; else the m with the least residual (a parabola through
    its neighbours for the fraction) gives the share s = m / n in [0, 1]; the diagnosed delay (s = 1)
    until ``warm`` samples are in. Returns the model s n samples late and the reference yc [m], dyc
    [m/s] (aimed ahead by n samples) (1 - s) n samples late (linear between whole samples)."""
    A = PF_ACT_BLOCK
    nd = int(PF[A.n_delay])
    if nd <= 0:
        return u_f, us_f, dus_f, yc, dyc
    inv_s = 1.0 / ACT_SCALE
    d = PF[A.decay]
    lp0 = d * PF[A.lp0] + (1.0 - d) * dus_f
    PF[A.lp0] = lp0
    n = int(PF[A.n])
    o = n % ACT_RING
    PF[A.v_u + o] = u_f
    PF[A.v_us + o] = us_f
    PF[A.v_dus + o] = dus_f
    PF[A.v_i + o] = i_base * inv_s
    PF[A.v_a + o] = -di_du * PF[A.tau_d] * (dus_f - lp0) / PF[A.tau_a] * inv_s
    PF[A.v_yc + o] = yc
    PF[A.v_dyc + o] = dyc
    lam = PF[A.lam]
    z = i_meas * inv_s
    PF[A.s_1] = lam * PF[A.s_1] + 1.0
    for m in range(nd + 1):
        j = (n - m) % ACT_RING   # before the first sample the rings hold 0: the board commanded nothing
        a = PF[A.v_a + j]
        e = z - PF[A.v_i + j]
        PF[A.s_aa + m] = lam * PF[A.s_aa + m] + a * a
        PF[A.s_a + m] = lam * PF[A.s_a + m] + a
        PF[A.s_ee + m] = lam * PF[A.s_ee + m] + e * e
        PF[A.s_ea + m] = lam * PF[A.s_ea + m] + e * a
        PF[A.s_e + m] = lam * PF[A.s_e + m] + e
    PF[A.n] = n + 1
    if n + 1 >= PF[A.warm]:
        best, jb = 0, 0.0
        for m in range(nd + 1):
            j = _delay_residual(PF, m)
            if m == 0 or j < jb:
                best, jb = m, j
        if _delay_residual(PF, nd) <= ACT_DELAY_REJECT * jb:
            best = nd
        shift = float(best)
        if 0 < best < nd:
            jm, jp = _delay_residual(PF, best - 1), _delay_residual(PF, best + 1)
            curv = jm - 2.0 * jb + jp
            if curv > 0.0:
                shift += 0.5 * (jm - jp) / curv
        shift = min(max(shift, 0.0), float(nd))
        PF[A.shift] = shift
        PF[A.share_d] = shift / nd
    dl = PF[A.shift]
    # the reference's ring only reaches back to the run's start: the share is 1 (dl = nd) until warm >= n
    back = min((1.0 - PF[A.share_d]) * nd, float(n))
    return (_ring_at(PF, A.v_u, n, dl), _ring_at(PF, A.v_us, n, dl), _ring_at(PF, A.v_dus, n, dl),
            _ring_at(PF, A.v_yc, n, back), _ring_at(PF, A.v_dyc, n, back))


def pack_rate_hysteresis(width: float) -> np.ndarray:
    """PF block of the rate-aware hysteresis compensator: the model's rate term of the width of (15)
    [s/V] (b -> b (1 + width |du*/dt|)), the last du*/dt at rest."""
    return PF_RATE_BLOCK.pack(mode=PF_RATE_HC, width=width)


@njit(cache=True, inline="always")
def rate_compensate(PF: np.ndarray, u: float, du: float, qh: float, u_prev: float, a: float, b: float, c: float,
                    kq: float) -> tuple[float, float, float]:
    """(u* [V], du*/dt [V/s], q_h_hat [C]) of the hysteresis compensator (27), (29)-(31) on the
    rate-aware model: b of (15) at the rate of the board's own last du*/dt (PF_RATE block)."""
    R = PF_RATE_BLOCK
    b_e = b * (1.0 + PF[R.width] * abs(PF[R.dus]))
    qh1 = qh_hat_step(qh, u_prev, u, du, a, b_e, c, kq)
    u_star, du_star = compensate(u, du, qh1, a, b_e, c, kq)
    PF[R.dus] = du_star
    return u_star, du_star, qh1


@njit(cache=True, inline="always")
def rate_current(PF: np.ndarray, i: float, du: float, b: float) -> float:
    """The current [A] the rate-independent regression of (8) sees under the rate-aware model:
    i + b width |du| du (the rate term's share of dq_h/dt moved to the measured side; b [C/V] the
    estimate in use, du [V/s] the applied voltage's rate)."""
    return i + b * PF[PF_RATE_BLOCK.width] * abs(du) * du


def pack_drift(bandwidth_hz: float, lead: float, walk: float = 0.0, quiet: float = 0.0, gate: float = 3.0,
               gate_width: float = 0.5) -> np.ndarray:
    """DE block of a critically damped tracking estimator of the drift (follows ramps without lag).

    ``walk`` [m^2/s]: the interferometer bias walk the board assumes; its level since the mean over the
    ``quiet`` [s] segment has variance walk (t + quiet/3) at t [s] after it. The estimate reaches the
    controllers only where it exceeds ``gate`` standard deviations of that (fully from gate + gate_width):
    below, stage drift and the sensor's walk cannot be told apart, and moving the stage by the walk is
    what made a clean stage 3.4-4.7x worse. walk = 0: no gate."""
    return DE_DRIFT_BLOCK.pack(mode=DE_DRIFT, w=2 * math.pi * bandwidth_hz, lead=lead, var0=walk * quiet / 3.0,
                               walk=walk, gate=gate, gate_width=gate_width)


@njit(cache=True, inline="always")
def drift_gate(level: float, var: float, gate: float, width: float) -> float:
    """Share [0, 1] of the drift estimate ``level`` [m] passed on: 0 within ``gate`` standard deviations
    of the bias walk (variance ``var`` [m^2]), 1 beyond gate + width, linear between; 1 if var = 0."""
    if var <= 0.0:
        return 1.0
    z = abs(level) / math.sqrt(var)
    return min(max((z - gate) / width, 0.0), 1.0)


def pack_pickup(f_hz: float, harmonics: int, bandwidth_hz: float, T: float, lead: float) -> np.ndarray:
    """DE block of an LMS estimator of the pickup's harmonics of f_hz (plus a slow offset)."""
    head = DE_PICKUP_BLOCK.pack(mode=DE_PICKUP, w0=2 * math.pi * f_hz, mu=2 * math.pi * bandwidth_hz * T,
                                lead=lead, harmonics=harmonics)
    return np.concatenate([head[:DE_PICKUP_BLOCK.coef], np.zeros(2 * harmonics)])


# CALIBRATION: the creep estimator's constants (not the paper's): metres of one unit of its state
CREEP_SCALE = 1e-6
# CALIBRATION: the creep scale may reach 3x the diagnosed creep (a diagnosis off by more is a wrong one)
CREEP_THETA_MAX = 3.0
# CALIBRATION: prior standard deviation of the scale: the diagnosis may be wholly wrong (0) or 2x off
CREEP_THETA_SD0 = 1.0
# CALIBRATION: b0bar's ratio to the board's estimate moves while the identification converges: 5 % per
# second (the declared initial error, 1 s memory), prior 10 %
CREEP_BETA_RATE, CREEP_BETA_SD0 = 0.05, 0.1
# CALIBRATION: the residual's white part per sample: 2 nm (the interferometer's floor ~1.6 nm at 50 kHz,
# plus the model error of x - b0bar W(s) q); larger makes the estimate slower, not biased
CREEP_RESIDUAL_SD = 2e-9


def pack_creep_model(kappas, taus, T: float, walk: float = 0.0, quiet: float = 0.0, gate: float = 3.0,
                     gate_width: float = 0.5) -> np.ndarray:
    """DE block of the board's creep model c = g sum_i kappa_i LP_tau_i(u) [m] of the applied voltage
    (g the static gain of the estimates) and of the online estimate of its scale theta (the creep the
    stage has, over the diagnosed one): a Kalman filter of

        x_m - x_b0 = theta c + beta b0bar_hat W(s) q + o + v,

    the interferometer against the measured charge (the b0bar regression of section 6 with the creep
    as a regressor), theta constant, beta (b0bar over the board's estimate) slowly varying, o the
    interferometer's bias since the quiet segment, a random walk of the intensity ``walk`` [m^2/s] the
    board assumes (its observer's q_x1b) from variance walk quiet/3 (``quiet`` [s]). The walk and the
    creep are told apart by their shapes: c is fixed by the board's own voltage through the diagnosed
    time constants (it rises from 0 after the scan starts and follows its mean), the walk is not
    correlated with it; what the walk can still mimic is in theta's variance. As in the drift's gate
    (:func:`drift_gate`), the scale in use is theta clipped to [0, CREEP_THETA_MAX] times the share of
    theta beyond ``gate`` standard deviations (fully from gate + gate_width): on a stage whose creep
    the data do not show, the inverse creep is not applied."""
    B = DE_CREEP_BLOCK
    s2 = CREEP_SCALE * CREEP_SCALE
    P0 = np.diag([CREEP_THETA_SD0 ** 2, CREEP_BETA_SD0 ** 2, walk * quiet / 3.0 / s2 + CREEP_RESIDUAL_SD ** 2 / s2])
    head = B.pack(mode=DE_CREEP, n=len(kappas), x=[1.0, 1.0, 0.0], P=P0.ravel(),
                  q=[0.0, CREEP_BETA_RATE ** 2, walk / s2], r=CREEP_RESIDUAL_SD ** 2 / s2,
                  theta_max=CREEP_THETA_MAX, gate=gate, gate_width=gate_width)[:B.elements]
    return np.concatenate([head] + [CREEP_ELEMENT.pack(kappa=k, decay=math.exp(-T / tau)) for k, tau in zip(kappas, taus)])


@njit(cache=True, inline="always")   # inlined: as a call its rounding differs from the estimator chain's (1e-13)
def creep_estimate(DE: np.ndarray, o: int, r: float, u_applied: float, T: float, g: float,
                   wq: float) -> tuple[float, float, float]:
    """One sample of the DE_CREEP block at DE[o:] (:func:`pack_creep_model`): the creep model's
    elements on the applied voltage u_applied [V], one Kalman step of its scale on the residual
    r = x_m - x_b0 - wq [m] (wq = b0bar_hat W(s) q [m]), and (creep now [m], the same as the
    prediction [m], its rate [m/s]) at the scale in use. g [m/V]: the static gain of the estimates."""
    B, E = DE_CREEP_BLOCK, CREEP_ELEMENT
    acc = 0.0
    dacc = 0.0
    for i in range(int(DE[o + B.n])):
        p = o + B.elements + CREEP_ELEMENT_SIZE * i
        d = DE[p + E.decay]
        DE[p + E.y] = d * DE[p + E.y] + (1.0 - d) * u_applied
        acc += DE[p + E.kappa] * DE[p + E.y]
        # dy/dt = (u - y)/tau, 1/tau = -ln(decay)/T
        dacc += DE[p + E.kappa] * (u_applied - DE[p + E.y]) * (-math.log(d) / T)
    c = g * acc   # the diagnosed creep [m]
    # Kalman step in units of CREEP_SCALE: z = theta c + beta wq + o
    inv_s = 1.0 / CREEP_SCALE
    h0, h1, h2 = c * inv_s, wq * inv_s, 1.0
    z = (r + wq) * inv_s
    x, P, q = o + B.x, o + B.P, o + B.q
    for i in range(3):
        DE[P + 4 * i] += DE[q + i] * T
    ph0 = DE[P] * h0 + DE[P + 1] * h1 + DE[P + 2] * h2
    ph1 = DE[P + 3] * h0 + DE[P + 4] * h1 + DE[P + 5] * h2
    ph2 = DE[P + 6] * h0 + DE[P + 7] * h1 + DE[P + 8] * h2
    S = h0 * ph0 + h1 * ph1 + h2 * ph2 + DE[o + B.r]
    e = z - (DE[x] * h0 + DE[x + 1] * h1 + DE[x + 2] * h2)
    DE[x] += ph0 * e / S
    DE[x + 1] += ph1 * e / S
    DE[x + 2] += ph2 * e / S
    ph = (ph0, ph1, ph2)
    for i in range(3):
        for j in range(i, 3):
            v = DE[P + 3 * i + j] - ph[i] * ph[j] / S
            DE[P + 3 * i + j] = v
            DE[P + 3 * j + i] = v
    th = DE[x]
    share = drift_gate(th, DE[P], DE[o + B.gate], DE[o + B.gate_width])
    used = share * min(max(th, 0.0), DE[o + B.theta_max])
    DE[o + B.used] = used
    DE[o + B.last] = used * c
    return used * c, used * c, used * g * dacc


def pack_chain(blocks) -> np.ndarray:
    """DE block of several estimators (each a packed DE block of another mode) run in order."""
    head = DE_CHAIN_BLOCK.pack(mode=DE_CHAIN, n=len(blocks))[:DE_CHAIN_BLOCK.blocks]
    return np.concatenate([head, *blocks])


def pack_none() -> np.ndarray:
    return DE_NONE_BLOCK.pack(mode=DE_NONE)


@njit(cache=True, inline="always")
def effect_estimate(DE: np.ndarray, r: float, u_applied: float, t: float, T: float, g: float = 1.0,
                    wq: float = 0.0) -> tuple[float, float, float]:
    """One sample of the DE block: (estimate now, prediction `lead` s ahead, its rate).

    Drift and pickup: the estimate of the displacement disturbance from the residual r [m], at
    time t [s]. Creep: the creep of the applied voltage u_applied [V] at the estimated scale [m]
    (prediction = estimate; g [m/V] the static gain, wq [m] b0bar_hat W(s) q: :func:`creep_estimate`).
    """
    return effect_estimate_at(DE, 0, r, u_applied, t, T, g, wq)


@njit(cache=True, inline="always")
def de_size(DE: np.ndarray, o: int) -> int:
    """Length of the DE block at DE[o:] (of a mode other than DE_CHAIN)."""
    mode = int(DE[o])
    if mode == DE_DRIFT:
        return DE_DRIFT_SIZE
    if mode == DE_PICKUP:
        return DE_PICKUP_BLOCK.coef + 2 * int(DE[o + DE_PICKUP_BLOCK.harmonics])
    if mode == DE_CREEP:
        return DE_CREEP_BLOCK.elements + CREEP_ELEMENT_SIZE * int(DE[o + DE_CREEP_BLOCK.n])
    return DE_NONE_SIZE


@njit(cache=True, inline="always")
def effect_chain(DE: np.ndarray, r: float, u_applied: float, t: float, T: float,
                 creep_gain: float, wq: float) -> tuple[float, float, float]:
    """One sample of a DE_CHAIN block: (effects' displacement now [m], the prediction the controllers
    take off the scan [m], its rate [m/s]). Each estimator sees the residual r [m] minus the estimates
    before it; a creep model gets ``creep_gain`` (b0bar K_q / a0bar [m/V]) and wq [m]
    (:func:`creep_estimate`). The disturbance estimators run first, on r minus the creep the creep
    models gave last sample, and the creep models then on r minus the disturbances: the creep's scale
    is estimated on a residual whose white part is what its filter assumes (a 50 Hz pickup is not)."""
    now, pred, rate = 0.0, 0.0, 0.0
    n = int(DE[DE_CHAIN_BLOCK.n])
    creep_last = 0.0
    o = DE_CHAIN_BLOCK.blocks
    for _ in range(n):
        if int(DE[o]) == DE_CREEP:
            creep_last += DE[o + DE_CREEP_BLOCK.last]
        o += de_size(DE, o)
    for creep_pass in range(2):
        o = DE_CHAIN_BLOCK.blocks
        for _ in range(n):
            if (int(DE[o]) == DE_CREEP) == (creep_pass == 1):
                off = now if creep_pass == 1 else now + creep_last
                e_now, e_pred, e_rate = effect_estimate_at(DE, o, r - off, u_applied, t, T, creep_gain, wq)
                now += e_now
                pred += e_pred
                rate += e_rate
            o += de_size(DE, o)
    return now, pred, rate


@njit(cache=True, inline="always")
def effect_estimate_at(DE: np.ndarray, o: int, r: float, u_applied: float, t: float, T: float, g: float,
                       wq: float) -> tuple[float, float, float]:
    """:func:`effect_estimate` of the block at DE[o:]; g [m/V], wq [m]: :func:`creep_estimate`'s."""
    mode = int(DE[o + DE_NONE_BLOCK.mode])   # every DE block starts with its mode (offset 0)
    if mode == DE_DRIFT:
        B = DE_DRIFT_BLOCK
        w = DE[o + B.w]
        e = r - DE[o + B.level]
        DE[o + B.level] += T * (DE[o + B.rate] + 2.0 * w * e)
        DE[o + B.rate] += T * w * w * e
        # the controllers get the drift only where the residual's slow part exceeds the assumed bias
        # walk since the quiet segment (drift_gate); the level itself (what the identification of
        # b0bar leaves out) is the filter's whole estimate: neither walk nor drift is b0bar W(s) q
        g = drift_gate(DE[o + B.level], DE[o + B.var0] + DE[o + B.walk] * t, DE[o + B.gate], DE[o + B.gate_width])
        DE[o + B.share] = g
        return DE[o + B.level], g * (DE[o + B.level] + DE[o + B.rate] * DE[o + B.lead]), g * DE[o + B.rate]
    if mode == DE_PICKUP:
        P = DE_PICKUP_BLOCK
        w0, mu, lead, H = DE[o + P.w0], DE[o + P.mu], DE[o + P.lead], int(DE[o + P.harmonics])
        fit = DE[o + P.offset]
        for h in range(H):
            ph = (h + 1) * w0 * t
            fit += DE[o + P.coef + 2 * h] * math.sin(ph) + DE[o + P.coef + 2 * h + 1] * math.cos(ph)
        e = r - fit
        DE[o + P.offset] += mu * e
        now = 0.0
        pred = 0.0
        rate = 0.0
        for h in range(H):
            wh = (h + 1) * w0
            s, c = math.sin(wh * t), math.cos(wh * t)
            DE[o + P.coef + 2 * h] += 2.0 * mu * e * s
            DE[o + P.coef + 2 * h + 1] += 2.0 * mu * e * c
            a, b = DE[o + P.coef + 2 * h], DE[o + P.coef + 2 * h + 1]
            now += a * s + b * c
            sp, cp = math.sin(wh * (t + lead)), math.cos(wh * (t + lead))
            pred += a * sp + b * cp
            rate += wh * (a * cp - b * sp)
        return now, pred, rate
    if mode == DE_CREEP:
        return creep_estimate(DE, o, r, u_applied, T, g, wq)
    return 0.0, 0.0, 0.0
