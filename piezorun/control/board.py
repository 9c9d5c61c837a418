"""What runs on the real-time board each sample: identification, reduced model, controllers, observer.

:func:`board_step` takes the DAQ's readings of one sample and leaves the command for the DAC in the
board's memory (:func:`board_command`); it reads nothing of the truth plant. Per sample, in order:

1. :func:`applied_voltage`: the voltage the actuator saw over the last sample (the command rings,
   after the computation delay), passed through the board's model of the hardware filters (BF),
2. :func:`measured_charge`: the readings corrected by the quiet segment's biases, W(s) q,
3. :func:`effect_reference`: the augmented model's effect estimator (DE) and reference prediction,
4. :func:`identification`: online identification, section 6: regressors, three normalised
   least-squares updates (Table 2) with projection, and beta_hat >= varsigma (section 9) (with the
   rate-aware model, the rate term of (15) moved to the measured current),
5. the controller: :func:`feedforward_control` (section 7.2) or :func:`iss_control` (25) on the
   reduced model (24), with the soft start of the identified charge constant,
6. :func:`hysteresis_compensation` (27), (29)-(31) (rate-aware with that augmented model), the
   prefilter of the augmented model (PF),
7. :func:`iss_charge_model`: the charge deviation for the next sample's reduced model and the
   board's model of the observer's position; :func:`report`; the observer (20);
8. (after the DAQ's next readings, :func:`board_charge`) the board's charge integral.

Each step is compiled inline into :func:`board_step` (numba IR inlining): one kernel, no calls or
allocations per sample; the state stays in the declared blocks. The closed loop calls it as a kernel
of its own (:data:`board_call`), as it calls the chain.

The blocks are flat float arrays with declared layouts (piezorun/layout.py), collected in one
:class:`Board` named tuple; :class:`BoardDesign` packs them.
"""

from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..jit import loop_kernel
from ..lti import ContinuousLTI, discretize, lti_layout, pack_lti
from ..layout import declare
from ..lti import foh, foh_step2, pack_foh, state_space
from ..lti import FOH2
from ..signals import COL
from . import rls
from .effect_compensation import (DE_CHAIN, DE_CREEP, DE_DRIFT, DE_DRIFT_BLOCK, DE_NONE_BLOCK, PF_ACT_BLOCK, PF_ACTUATOR, PF_AFTER_HC, PF_BLOCK, PF_RATE_HC, actuator_estimate, actuator_voltage, delay_check, effect_chain, effect_estimate,
                                  prefilter,
                                  rate_compensate, rate_current)
from .feedforward import feedforward, static_gain
from .charge import charge_increment
from .hysteresis_compensation import compensate, qh_hat_step
from .iss import lowpass, position_estimate, reduced_loop
from .observer import OB, XH, ObserverDesign, observer_step
from .observer import pack as pack_observer
from .rls import p_norm, project_box, project_hysteresis, rls_step

DIVERGED_VOLTS = 1.0e3  # |u*| beyond 5x the DAC's reach (200 V) means the loop has blown up
RING = 8                # length of the command rings: the longest loop delay the board can model [samples]
THETA_BOX = (0.5, 2.0)  # the scaled gains are held in this box (projection); offsets are free

# switches of the board (1 on); the last three exist for benchmarks/ablate_loop.py
FLAGS = declare("FLAGS", use_iss=1, use_hc=1, identify=1, delay=1, d_board=1,
                board_filter=1, compensator_step=1, observer=1)
# constants of the controllers and the identification
CP = declare(
    "CP", a0bar=1, a0p=1, c1=1, kappa1=1, varsigma=1, lam=1, r0=1, rate=1, zs_i=1, zs_q=1, zs_x=1, T=1,
    amp=1, margin=1, du_chk=1, a_chk=1, b0_chk=1, xb0=1, ib0=1, qb0=1, inv_qgain=1,
)
# the board's memory: rings of u, u* and the DAC command (u* after the prefilter), the last u,
# q_h_hat, the last applied u* (its derivative without a filter model), the sample counter
CT = declare("CT", u=RING, u_star=RING, cmd=RING, u_prev=1, qh_hat=1, us_f_prev=1, k=1)
# the estimates in use and their nominal values (scales of the regressors), SI
E = declare("E", alpha=1, beta=1, gamma=1, kq=1, q0=1, b0bar=1)
# the reduced model (24): x1 [m] (integrated exactly with its law, control/iss.reduced_loop); the previous corrected charge for W(s) q [C];
# the low-passed charge deviation [C] and its exp(-w_d T); the ISS on estimated states (control/iss.py):
# the position correction e [m] and exp(-w_c T) of its crossover, the slow bias b_slow [m] and
# exp(-w_b T) of the bias crossover; with the creep model, its displacement below f_b [m]
RED = declare("RED", x1=1, q_prev=1, d_lp=1, phi_d=1, e=1, phi_c=1, b_slow=1, phi_b=1, fx_slow=1)
# W(s) blocks (exact FOH, plant/stage.FOH2): W(s) of the measured charge (identification, effect
# residual), then the board's model of the observer's position (the ISS's model charge through W(s))
WS = declare("WS", q=FOH2.size, model=FOH2.size)
# the board's filter model: offsets of the filter for u*, for u, of (C A, C B), of the column ranges
# of the nonzero entries (each row of the discretised A, then C, then C A); the blocks follow
BF = declare("BF", o_us=1, o_u=1, o_d=1, o_rng=1)
# the estimators of (alpha, beta, gamma), (K_q, q0), (b0bar, displacement offset), and the
# components of their theta and phi
RH, RK, RB = rls.layout(3), rls.layout(2), rls.layout(2)
HYST = rls.HYST
KQ = declare("KQ", kq=1, q0=1)
B0 = declare("B0", b0bar=1, offset=1)

# what the board reports each sample: the log signals it knows, then the bias-corrected position
BOARD_SIGNALS = (
    "xh_x1", "xh_x2", "xh_qh", "xh_x1b", "xh_qb", "xh_ib", "u", "du", "u_star", "du_star", "qh_hat",
    "x_reduced", "s1", "z1", "effect_hat", "u_cmd", "alpha_hat", "beta_hat", "gamma_hat", "kq_hat",
    "q0_hat", "b0bar_hat", "beta_iss_hat", "projection", "P_norm_hyst", "P_norm_kq", "P_norm_b0bar",
    "m2_hyst", "m2_kq", "m2_b0bar",
)
OUT = declare("OUT", **{name: 1 for name in BOARD_SIGNALS})
N_BOARD_SIGNALS = len(BOARD_SIGNALS)
# log column of each reported signal (numba freezes a global array)
OUT_COLUMNS = np.array([COL[name] for name in BOARD_SIGNALS], dtype=np.int64)

Board = namedtuple("Board", "flags cp ctrl est est_nom Rh Rk Rb O WM red BF PF DE out")
# what board_step reads once per call rather than per sample
BoardConstants = namedtuple(
    "BoardConstants",
    "T Ls Lu o_d o_rng have_filter inv_zs inv_zq inv_zx inv_a0bar inv_a0p inv_amp pf_mode de_mode "
    "use_iss use_hc identify delay d_board board_filter compensator_step observer",
)


@dataclass(frozen=True, kw_only=True)
class BoardDesign:
    """Everything the board is built from (SI). ``initial``/``nominal``: estimates by the names of
    ``E`` (nominal: the regressors' scales; its q0 the charge scale)."""

    T: float                    # sample period [s]
    a0bar: float                # nominal mechanics (6) [1/s^2], [1/s]
    a1: float
    a0bar_prime: float          # sqrt(a0bar) of the reduced model (24) [1/s]
    c1: float                   # ISS gains (25) [1/s], [1/(s V^2)]
    kappa1: float
    varsigma: float             # lower bound of beta_hat (section 9) [m/(s V)]
    forgetting: float           # Table 2: lambda [1/s], R0 [-], P0 [-]
    R0: float
    P0: float
    rate: float                 # identification rate relative to the sample rate [-]
    zs_i: float                 # regressor scales: current [A], charge [C], displacement [m]
    zs_q: float
    zs_x: float
    amp_gain: float             # the amplifier's nominal gain [V/V]
    observer: ObserverDesign
    xh0: np.ndarray             # the observer's initial estimate (XH order)
    q_meas0: float              # the measured charge at the start [C]
    disturbance_bandwidth_hz: float   # of the charge deviation driving the reduced model
    position_crossover_hz: float      # f_c: below it the ISS tracks the observer's position (0: off)
    bias_crossover_hz: float          # f_b: below it the observer's bias estimate is sensor bias
    inv_charge_gain: float            # 1 / sampling gain of the charge integral (control/charge.py)
    filter_model: ContinuousLTI  # the board's model of drive + anti-aliasing filters, unit gain
    initial: dict[str, float]
    nominal: dict[str, float]
    PF: np.ndarray               # the augmented model's prefilter and effect estimator blocks
    DE: np.ndarray
    use_iss: bool
    use_hc: bool
    identify: bool
    delay: int                   # computation delay [samples]
    d_board: int = 0             # the board's model of an extra loop delay [samples]
    margin: float = 0.01         # gamma/alpha >= (1 + margin) beta in the projection

    def pack(self) -> Board:
        """The board's blocks at the start of a run."""
        xh = XH.unpack(np.asarray(self.xh0, dtype=float))
        o = self.observer
        cp = CP.pack(
            a0bar=self.a0bar, a0p=self.a0bar_prime, c1=self.c1, kappa1=self.kappa1, varsigma=self.varsigma,
            lam=self.forgetting, r0=self.R0, rate=self.rate, zs_i=self.zs_i, zs_q=self.zs_q, zs_x=self.zs_x,
            T=self.T, amp=self.amp_gain, margin=self.margin, du_chk=o.du_chk, a_chk=o.a_chk, b0_chk=o.b0bar_chk,
            xb0=xh["x1b"], ib0=xh["ib"], qb0=xh["qb"], inv_qgain=self.inv_charge_gain,
        )
        est, nom = E.pack(**self.initial), E.pack(**self.nominal)
        lo, hi = THETA_BOX
        Rh = rls.pack(np.ones(3), self.P0, [lo] * 3, [hi] * 3, nom[[E.alpha, E.beta, E.gamma]])
        Rk = rls.pack([1.0, est[E.q0] / self.zs_q], self.P0, [lo, -np.inf], [hi, np.inf], nom[[E.kq, E.q0]])
        Rb = rls.pack([1.0, 0.0], self.P0, [lo, -np.inf], [hi, np.inf], [nom[E.b0bar], 1.0])
        Aw, Bw = state_space(self.a0bar, self.a1, 1.0)
        red = RED.pack(q_prev=float(self.q_meas0 - xh["qb"]),
                       phi_d=math.exp(-2 * math.pi * self.disturbance_bandwidth_hz * self.T),
                       phi_c=math.exp(-2 * math.pi * self.position_crossover_hz * self.T),
                       b_slow=xh["x1b"], phi_b=math.exp(-2 * math.pi * self.bias_crossover_hz * self.T))
        w = pack_foh(foh(Aw, Bw, self.T))
        flags = np.array(FLAGS.pack(use_iss=int(self.use_iss), use_hc=int(self.use_hc), identify=int(self.identify),
                                    delay=self.delay, d_board=self.d_board, board_filter=1, compensator_step=1,
                                    observer=1), dtype=np.int64)
        return Board(
            flags=flags, cp=cp, ctrl=np.zeros(CT.size), est=est, est_nom=nom, Rh=Rh, Rk=Rk, Rb=Rb,
            O=pack_observer(o, self.xh0), WM=np.concatenate([w, w]), red=red,
            BF=pack_board_filter(self.filter_model, self.T), PF=self.PF, DE=self.DE, out=np.full(OUT.size, np.nan),
        )


def _nonzero_range(row: np.ndarray) -> list[int]:
    """[first, last + 1) of the nonzero entries of ``row`` ([0, 0) if none)."""
    nz = np.flatnonzero(row)
    return [int(nz[0]), int(nz[-1]) + 1] if len(nz) else [0, 0]


def pack_board_filter(sys: ContinuousLTI, T: float) -> np.ndarray:
    """The board's model of drive + anti-aliasing filters (ZOH at T) as one block.

    ``BF`` then two packed filters (u*, u: one model, two states) and C A, C B, which give the exact
    derivative of the filtered voltage, then the column range of the nonzero entries of each row of
    the discretised A, of C and of C A (the series of filters makes A block-triangular: its exact
    zeros are skipped, :func:`board_filter_step`)."""
    d = discretize(sys, T, "zoh")
    blk = pack_lti(d)
    n = sys.order
    CA = sys.C @ sys.A if n else np.zeros(0)
    CB = float(sys.C @ sys.B) if n else 0.0
    rng = [c for i in range(n) for c in _nonzero_range(np.asarray(d.Ad)[i])]
    rng += _nonzero_range(np.asarray(d.C, dtype=float).ravel()) + _nonzero_range(np.asarray(CA, dtype=float).ravel())
    o1 = BF.size
    o2 = o1 + len(blk)
    od = o2 + len(blk)
    orng = od + len(CA) + 1
    return np.concatenate([BF.pack(o_us=o1, o_u=o2, o_d=od, o_rng=orng), blk, blk.copy(), CA, [CB],
                           np.asarray(rng, dtype=float)])


def filter_state_indices(F: np.ndarray, fields=(BF.o_us, BF.o_u)) -> list[int]:
    """Indices of the dynamic state of the board filter block's filters at ``fields`` (for linearisation)."""
    out: list[int] = []
    for field in fields:
        L = lti_layout(F, int(F[field]))
        out += list(range(L[5], L[5] + L[0]))
    return out


def state_indices(b: Board) -> dict[str, list[int]]:
    """The board's dynamic state inside its blocks (for linearisation), by block name: the state its
    switches use (the reduced model and the filter of u only with ISS, q_h_hat and the last u only
    with compensation;
    a state the step never reads nor moves would add a pole at 1 of no meaning)."""
    use_iss, use_hc = b.flags[FLAGS.use_iss] != 0, b.flags[FLAGS.use_hc] != 0
    ctrl = ["u", "u_star", "us_f_prev", "cmd"] + (["u_prev", "qh_hat"] if use_hc else [])
    return {
        "O": [OB.xh + i for i in range(XH.size)],
        "red": RED.indices("x1", "d_lp", "e", "b_slow") if use_iss else [],
        "WM": [WS.model + FOH2.x1, WS.model + FOH2.x2] if use_iss else [],
        "BF": filter_state_indices(b.BF, (BF.o_us, BF.o_u) if use_iss else (BF.o_us,)),
        "ctrl": CT.indices(*ctrl),
    }


@njit(cache=True, inline="always")
def samples_done(b) -> int:
    """Samples the board has run (its clock: the index of its next sample)."""
    return int(b.ctrl[CT.k])


@njit(cache=True, inline="always")
def board_derivative(F: np.ndarray, L, od: int, R: int, u: float) -> float:
    """Exact time derivative C (A x + B u) of the board filter block of layout L (its D is 0);
    (C A, C B) at od, the range of C A's nonzero entries at R + 2 n + 2."""
    n, xs = L[0], L[5]
    y = F[od + n] * u
    for i in range(int(F[R + 2 * n + 2]), int(F[R + 2 * n + 3])):
        y += F[od + i] * F[xs + i]
    return y


@njit(cache=True, inline="always")
def board_output(F: np.ndarray, L, R: int, u: float) -> float:
    """y = C x + D u of the board filter block of layout L (lti.lti_output over C's nonzero range,
    at R + 2 n: the same value to the bit)."""
    n, _, _, _, c, xs, _ = L
    y = F[c + n] * u
    for i in range(int(F[R + 2 * n]), int(F[R + 2 * n + 1])):
        y += F[c + i] * F[xs + i]
    return y


@njit(cache=True, inline="always")
def board_filter_step(F: np.ndarray, Ls, Lu, R: int, us: float, u: float, both: bool) -> None:
    """The board's filter model (section 7.1: drive + anti-aliasing, ZOH) one sample on for u* (state
    of layout Ls) and, if ``both``, for u (Lu: the same model, its own state), in one pass over A.

    Each input is held over the sample, so the step's B1 (u1 - u0) term is 0; the products with A's
    exact zeros (outside each row's nonzero range at R) are left out: lti.lti_step's values to the bit."""
    n, a, b0, _, _, xs, ts = Ls
    xu, tu = Lu[5], Lu[6]
    for i in range(n):
        lo, hi = int(F[R + 2 * i]), int(F[R + 2 * i + 1])
        acc = F[b0 + i] * us
        if both:
            acc_u = F[b0 + i] * u
            for j in range(lo, hi):
                aij = F[a + i * n + j]
                acc += aij * F[xs + j]
                acc_u += aij * F[xu + j]
            F[tu + i] = acc_u
        else:
            for j in range(lo, hi):
                acc += F[a + i * n + j] * F[xs + j]
        F[ts + i] = acc
    for i in range(n):
        F[xs + i] = F[ts + i]
    if both:
        for i in range(n):
            F[xu + i] = F[tu + i]


@njit(cache=True, inline="always")
def board_constants(b) -> BoardConstants:
    """What :func:`board_step` reads once per call: filter layouts, reciprocal scales, switches."""
    cp, fl, F = b.cp, b.flags, b.BF
    Ls = lti_layout(F, int(F[BF.o_us]))
    return BoardConstants(
        cp[CP.T], Ls, lti_layout(F, int(F[BF.o_u])), int(F[BF.o_d]), int(F[BF.o_rng]), Ls[0] > 0,
        # constant scales as reciprocals: multiplications in the loop
        1.0 / cp[CP.zs_i], 1.0 / cp[CP.zs_q], 1.0 / cp[CP.zs_x], 1.0 / cp[CP.a0bar], 1.0 / cp[CP.a0p], 1.0 / cp[CP.amp],
        int(b.PF[PF_BLOCK.mode]), int(b.DE[DE_NONE_BLOCK.mode]),
        fl[FLAGS.use_iss], fl[FLAGS.use_hc], fl[FLAGS.identify], fl[FLAGS.delay], fl[FLAGS.d_board],
        fl[FLAGS.board_filter], fl[FLAGS.compensator_step], fl[FLAGS.observer],
    )


@njit(cache=True, inline="always")
def board_command(b, K, k: int) -> float:
    """The DAC voltage [V] the board commands during sample k: its command of ``delay`` samples
    before, over the amplifier's gain (0 before the first)."""
    j = k - K.delay
    return b.ctrl[CT.cmd + j % RING] * K.inv_amp if j >= 0 else 0.0


@njit(cache=True, inline="always")
def applied_voltage(b, K, k: int) -> tuple[float, float, float, float]:
    """What the actuator saw over the last sample (after the computation delay and the board's model
    of an extra delay), through the board's model of the hardware filters (drive + anti-aliasing), so
    regressors, observer input and charge deviation line up in time with the measurements (section 7.1).

    Returns (u_f [V]: u filtered, the ISS's charge deviation; us_f [V] and dus_f [V/s]: u* filtered
    and its exact derivative; us_app [V]: u* applied, the next sample's previous value)."""
    ctrl, BFb = b.ctrl, b.BF
    j = k - 1 - K.delay - K.d_board
    ia = j % RING
    u_app = ctrl[CT.u + ia] if j >= 0 else 0.0
    us_app = ctrl[CT.u_star + ia] if j >= 0 else 0.0
    if K.board_filter:
        # u filtered is the ISS's (its charge deviation), the feedforward needs u* only
        board_filter_step(BFb, K.Ls, K.Lu, K.o_rng, us_app, u_app, K.use_iss != 0)
    u_f = u_app
    if K.use_iss and K.have_filter:
        u_f = board_output(BFb, K.Lu, K.o_rng, u_app)
    if K.have_filter:
        us_f = board_output(BFb, K.Ls, K.o_rng, us_app)
        dus_f = board_derivative(BFb, K.Ls, K.o_d, K.o_rng, us_app)
    else:
        us_f = us_app
        dus_f = (us_app - ctrl[CT.us_f_prev]) / K.T
    return u_f, us_f, dus_f, us_app


@njit(cache=True, inline="always")
def measured_charge(b, K, k: int, i_m: float, q_m: float) -> tuple[float, float]:
    """(i [A], q [C]) corrected by the quiet segment's sensor biases, the charge's extrapolated (the
    observer's bias states depend on the very estimates being identified); W(s) q of the nominal
    mechanics (6) by exact FOH: the b0bar regressor (section 6) and the effect estimator's model."""
    cp, red, WM = b.cp, b.red, b.WM
    i_corr = i_m - cp[CP.ib0]
    q_corr = q_m - (cp[CP.qb0] + cp[CP.ib0] * k * K.T)
    if K.identify or K.de_mode > 0:
        foh_step2(WM, WS.q, red[RED.q_prev], q_corr)
        red[RED.q_prev] = q_corr
    return i_corr, q_corr


@njit(cache=True, inline="always")
def effect_reference(b, K, k: int, yc: float, dyc: float, x_m: float, us_f: float, b0_h: float,
                     g: float) -> tuple[float, float, float]:
    """The augmented model's effect estimator (DE, control/effect_compensation.py) on the residual
    x - b0bar W(s) q (g [m/V]: the static gain of the estimates): (y_r [m], dy_r/dt [m/s]) the
    controllers aim at (the scan minus the predicted disturbance) and x_fx [m], the creep model's
    displacement (0 without an augmented model)."""
    cp, WM = b.cp, b.WM
    yr_k, dyr_k = yc, dyc
    x_fx = 0.0
    if K.de_mode > 0:
        T = K.T
        wq = b0_h * WM[WS.q + FOH2.x1]
        r_x = x_m - cp[CP.xb0] - wq
        if K.de_mode == DE_CHAIN:
            # several effects: creep model and disturbance estimators on one residual
            x_fx, d_pred, dd_pred = effect_chain(b.DE, r_x, us_f, k * T, T, g, wq)
        else:
            x_fx, d_pred, dd_pred = effect_estimate(b.DE, r_x, us_f, k * T, T, g, wq)
        # disturbance: the controllers track y_r minus its prediction at the actuator; creep: minus the
        # creep of the applied voltage at the estimated scale (the inverse creep operator, online)
        yr_k -= d_pred
        dyr_k -= dd_pred
    return yr_k, dyr_k, x_fx


@njit(cache=True, inline="always")
def identification(b, K, x_m: float, i_corr: float, q_corr: float, us_f: float, dus_f: float, b_h: float,
                   x_fx: float, full: bool) -> None:
    """Online identification, section 6 (Table 2): regressors over their scales, three normalised
    least-squares updates with projection (alpha, beta, gamma from the current (8); K_q, q0 from the
    charge (22); b0bar, offset from x1 = b0bar W(s) q), beta_hat >= varsigma (section 9); the new
    estimates into b.est."""
    cp, est, est_nom, WM, out = b.cp, b.est, b.est_nom, b.WM, b.out
    Rh, Rk, Rb = b.Rh, b.Rk, b.Rb
    dt = cp[CP.rate] * K.T
    # with the rate-aware model the rate term of (15) moves to the measured current
    i_h = rate_current(b.PF, i_corr, dus_f, b_h) if K.pf_mode == PF_RATE_HC else i_corr
    adu = abs(dus_f)
    # regressors of (alpha, beta, gamma), (K_q, q0), (b0bar, offset), each over its scale
    Rh[RH.phi + HYST.alpha] = -q_corr * adu * est_nom[E.alpha] * K.inv_zs
    Rh[RH.phi + HYST.beta] = dus_f * est_nom[E.beta] * K.inv_zs
    Rh[RH.phi + HYST.gamma] = adu * us_f * est_nom[E.gamma] * K.inv_zs
    eps, m2h = rls_step(Rh, RH, i_h * K.inv_zs, dt, cp[CP.lam], cp[CP.r0])
    hit = project_box(Rh, RH, 0, 3)
    hit = project_hysteresis(Rh, RH, cp[CP.margin]) or hit
    Rk[RK.phi + KQ.kq] = us_f * est_nom[E.kq] * K.inv_zq
    Rk[RK.phi + KQ.q0] = est_nom[E.q0] * K.inv_zq
    eps, m2k = rls_step(Rk, RK, q_corr * K.inv_zq, dt, cp[CP.lam], cp[CP.r0])
    hit = project_box(Rk, RK, 0, 1) or hit
    # b0bar from x1 = b0bar W(s) q (minus the augmented model's effect displacement)
    Rb[RB.phi + B0.b0bar] = WM[WS.q + FOH2.x1] * est_nom[E.b0bar] * K.inv_zx
    Rb[RB.phi + B0.offset] = 1.0  # slow displacement offset (bias walk since the quiet segment)
    eps, m2b = rls_step(Rb, RB, (x_m - cp[CP.xb0] - x_fx) * K.inv_zx, dt, cp[CP.lam], cp[CP.r0])
    hit = project_box(Rb, RB, 0, 1) or hit
    # beta_hat >= varsigma (section 9): b0bar K_q / a0bar' >= varsigma
    bmin = cp[CP.varsigma] * cp[CP.a0p] / (Rk[RK.theta + KQ.kq] * est_nom[E.kq])
    if Rb[RB.theta + B0.b0bar] * est_nom[E.b0bar] < bmin:
        Rb[RB.theta + B0.b0bar] = bmin / est_nom[E.b0bar]
        hit = True
    est[E.alpha] = Rh[RH.theta + HYST.alpha] * est_nom[E.alpha]
    est[E.beta] = Rh[RH.theta + HYST.beta] * est_nom[E.beta]
    est[E.gamma] = Rh[RH.theta + HYST.gamma] * est_nom[E.gamma]
    est[E.kq] = Rk[RK.theta + KQ.kq] * est_nom[E.kq]
    est[E.q0] = Rk[RK.theta + KQ.q0] * est_nom[E.q0]
    est[E.b0bar] = Rb[RB.theta + B0.b0bar] * est_nom[E.b0bar]
    if full:
        out[OUT.projection] = 1.0 if hit else 0.0
        out[OUT.P_norm_hyst] = p_norm(Rh, RH)
        out[OUT.P_norm_kq] = p_norm(Rk, RK)
        out[OUT.P_norm_b0bar] = p_norm(Rb, RB)
        out[OUT.m2_hyst] = m2h
        out[OUT.m2_kq] = m2k
        out[OUT.m2_b0bar] = m2b


@njit(cache=True, inline="always")
def iss_control(b, K, yr_k: float, dyr_k: float, x_fx: float, b0_h: float, kq_h: float, beta_iss: float,
                q0: float) -> tuple[float, float, float, float, float]:
    """ISS on estimated states, section 8 (control/iss.py): the reduced model (24) closed by (25),
    integrated exactly over the sample, below the crossover f_c on the observer's position (20).
    Returns (u [V], du/dt [V/s], s1, z1 of (25), the reduced model's x1 [m] at t_k)."""
    cp, O, WM, red = b.cp, b.O, b.WM, b.red
    red[RED.b_slow] = lowpass(O[OB.xh + XH.x1b], red[RED.b_slow], red[RED.phi_b])
    x_pos = position_estimate(O[OB.xh + XH.x1], O[OB.xh + XH.x1b], red[RED.b_slow])
    # with the augmented model's disturbance estimator (drift, pickup) the estimator aims y_r at the
    # disturbance instead: its residual is referred to the quiet segment's bias, the observer's
    # position to the tracked one, and both together would correct the slow part twice
    # with the creep model, the observer's bias state takes the creep it does not model, and x_pos its
    # part above f_b; the online inverse creep (y_r minus x_fx) already answers that part of the creep
    # model's displacement x_fx, so it leaves e (else it would be corrected twice)
    if K.de_mode == DE_CREEP:
        red[RED.fx_slow] = lowpass(x_fx, red[RED.fx_slow], red[RED.phi_b])
        x_pos -= x_fx - red[RED.fx_slow]
    if K.de_mode == 0 or K.de_mode == DE_CREEP:
        red[RED.e] = lowpass(x_pos - b0_h * WM[WS.model + FOH2.x1], red[RED.e], red[RED.phi_c])
    elif K.de_mode == DE_DRIFT:
        # the drift estimator's gate closed (its estimate within the assumed bias walk, nothing passed
        # on): the observer's position path as on the nominal board; open: the estimator's alone
        w_e = 1.0 - b.DE[DE_DRIFT_BLOCK.share]
        red[RED.e] = lowpass(w_e * (x_pos - b0_h * WM[WS.model + FOH2.x1]), red[RED.e], red[RED.phi_c])
    # reduced model (24) closed by (25), integrated exactly over the sample (next state in x1)
    x_red = red[RED.x1]
    u, du, s1, z1, red[RED.x1] = reduced_loop(
        x_red, yr_k, dyr_k, red[RED.e], b0_h * K.inv_a0bar * red[RED.d_lp], cp[CP.a0p], beta_iss,
        max(beta_iss, cp[CP.varsigma]), cp[CP.varsigma], cp[CP.c1], cp[CP.kappa1], K.T)
    u -= q0 / kq_h
    return u, du, s1, z1, x_red


@njit(cache=True, inline="always")
def feedforward_control(K, yr_k: float, dyr_k: float, b0_h: float, g: float, q0: float) -> tuple[float, float]:
    """Reference feedforward, section 7.2: (u [V], du/dt [V/s]) = (y_r, dy_r/dt) / g, g the static
    gain of the estimates; without compensation the charge's constant q0 of (22) taken off y_r."""
    if K.use_hc:
        return feedforward(yr_k, dyr_k, g)
    # charge from integrated current has an unknown constant: q = K_q u + q0
    return feedforward(yr_k - b0_h * K.inv_a0bar * q0, dyr_k, g)


@njit(cache=True, inline="always")
def hysteresis_compensation(b, K, u: float, du: float, qh_hat: float, u_prev: float, a_h: float, b_h: float,
                            c_h: float, kq_h: float) -> tuple[float, float, float]:
    """Hysteresis compensation (27), q_h_hat by the exact step of (15) and u* by (29)-(31)
    (rate-aware with the augmented model's rate term); without compensation u* = u.
    Returns (u* [V], du*/dt [V/s], q_h_hat [C])."""
    if K.use_hc and K.pf_mode == PF_RATE_HC:
        # the rate-aware model: the width of (15) at the board's own last du*/dt
        return rate_compensate(b.PF, u, du, qh_hat, u_prev, a_h, b_h, c_h, kq_h)
    if K.use_hc:
        if K.compensator_step:
            qh_hat = qh_hat_step(qh_hat, u_prev, u, du, a_h, b_h, c_h, kq_h)
        u_star, du_star = compensate(u, du, qh_hat, a_h, b_h, c_h, kq_h)
        return u_star, du_star, qh_hat
    return u, du, qh_hat


@njit(cache=True, inline="always")
def iss_charge_model(b, u_f: float, us_f: float, c_h: float, kq_h: float, q0: float) -> None:
    """The charge deviation for the next sample's reduced model (24), section 8: the observer's
    deviation of c u + q_h from K_q u (19), low-passed (its high-frequency part is mostly the
    misalignment of u with the filtered, delayed charge, not hysteresis); and the board's model of
    the observer's position, that model charge through W(s) on the observer's timeline."""
    O, WM, red = b.O, b.WM, b.red
    d_hat = c_h * us_f + O[OB.xh + XH.qh] - (kq_h * u_f + q0)
    red[RED.d_lp] = lowpass(d_hat, red[RED.d_lp], red[RED.phi_d])
    q_al = kq_h * u_f + q0 + red[RED.d_lp]
    foh_step2(WM, WS.model, q_al, q_al)


@njit(cache=True, inline="always")
def report(b, u: float, du: float, u_star: float, du_star: float, qh_hat: float, x_red: float, s1: float,
           z1: float, x_fx: float, u_cmd: float, beta_iss: float) -> None:
    """What the board knows at t_k into b.out (OUT)."""
    O, est, out = b.O, b.est, b.out
    out[OUT.xh_x1] = O[OB.xh + XH.x1]
    out[OUT.xh_x2] = O[OB.xh + XH.x2]
    out[OUT.xh_qh] = O[OB.xh + XH.qh]
    out[OUT.xh_x1b] = O[OB.xh + XH.x1b]
    out[OUT.xh_qb] = O[OB.xh + XH.qb]
    out[OUT.xh_ib] = O[OB.xh + XH.ib]
    out[OUT.u] = u
    out[OUT.du] = du
    out[OUT.u_star] = u_star
    out[OUT.du_star] = du_star
    out[OUT.qh_hat] = qh_hat
    out[OUT.x_reduced] = x_red
    out[OUT.s1] = s1
    out[OUT.z1] = z1
    out[OUT.effect_hat] = x_fx
    out[OUT.u_cmd] = u_cmd
    out[OUT.alpha_hat] = est[E.alpha]
    out[OUT.beta_hat] = est[E.beta]
    out[OUT.gamma_hat] = est[E.gamma]
    out[OUT.kq_hat] = est[E.kq]
    out[OUT.q0_hat] = est[E.q0]
    out[OUT.b0bar_hat] = est[E.b0bar]
    out[OUT.beta_iss_hat] = beta_iss


@njit(cache=True, inline="always")
def _current_8(alpha: float, beta: float, gamma: float, q: float, us: float, dus: float) -> tuple[float, float]:
    """The current (8) [A] of the voltage us [V] at the rate dus [V/s] and charge q [C], and its d i / d du
    [A s/V] (the terms in |du| change sign with du at the corners)."""
    adu = abs(dus)
    return (-alpha * q * adu + beta * dus + gamma * adu * us,
            beta + (gamma * us - alpha * q) * (1.0 if dus >= 0.0 else -1.0))


@njit(cache=True)   # a call, not inlined: the nominal loop never takes it (inlined, it slowed ff ~12 %)
def actuator_step(b, K, u_f: float, us_f: float, dus_f: float, i_corr: float, q_corr: float, yc: float,
                  dyc: float) -> tuple[float, float, float, float, float]:
    """(u filtered [V], applied voltage [V], its rate [V/s], the reference [m] and its slope [m/s]) with the
    extra delay and the slow drive at the shares the board has found in the measured current
    (effect_compensation.pack_actuator, delay_check) from its model without either (u_f, us_f, dus_f)."""
    est = b.est
    alpha, beta, gamma = est[E.alpha], est[E.beta], est[E.gamma]
    # (8) of the model without the extra delay
    i_base, di_base = _current_8(alpha, beta, gamma, q_corr, us_f, dus_f)
    u_f, us_f, dus_f, yc, dyc = delay_check(b.PF, u_f, us_f, dus_f, i_corr, i_base, di_base, yc, dyc)
    us_f, dus_f, dd_a, dd_d = actuator_voltage(b.PF, us_f, dus_f, K.T)
    i_model, di_du = _current_8(alpha, beta, gamma, q_corr, us_f, dus_f)
    actuator_estimate(b.PF, i_corr, i_model, di_du * dd_a, di_du * dd_d, K.T)
    # the reference: the runner aims it ahead by the diagnosed delay (BoardPart.preview), delay_check takes
    # it back by the share the current does not support (the reference of that many samples before: a
    # first-order step back turned dyc at the corners before yc, ISS+HC 17.5x on ci_short); the
    # feedforward's aimed ahead by the slow drive's extra lag in use (the ISS closes its loop on the position)
    if not K.use_iss:
        yc = yc + b.PF[PF_ACT_BLOCK.used_a] * b.PF[PF_ACT_BLOCK.tau_d] * dyc
    return u_f, us_f, dus_f, yc, dyc


@njit(cache=True, inline="always")
def board_step(b, K, k: int, yc: float, dyc: float, soft: float, x_m: float, i_m: float, q_m: float,
               full: bool) -> bool:
    """One sample k of the board (module docstring) from the readings x_m [m], i_m [A], q_m [C] and
    the reference the controllers aim at, yc [m], dyc [m/s]; soft in [0, 1] phases in the charge
    constant. Reports into b.out (every signal if ``full``). False if
    u* left the physical range (|u*| >= DIVERGED_VOLTS or not finite): nothing is committed."""
    cp, ctrl, est = b.cp, b.ctrl, b.est
    # the estimates in use (SI), map (16)
    alpha, beta, gamma = est[E.alpha], est[E.beta], est[E.gamma]
    a_h = alpha
    inv_alpha = 1.0 / alpha
    b_h = (gamma - alpha * beta) * inv_alpha
    c_h = gamma * inv_alpha
    kq_h = est[E.kq]
    b0_h = est[E.b0bar]
    beta_iss = b0_h * kq_h * K.inv_a0p
    g = static_gain(b0_h, kq_h, cp[CP.a0bar])
    u_f, us_f, dus_f, us_app = applied_voltage(b, K, k)
    i_corr, q_corr = measured_charge(b, K, k, i_m, q_m)
    if K.pf_mode == PF_ACTUATOR:
        u_f, us_f, dus_f, yc, dyc = actuator_step(b, K, u_f, us_f, dus_f, i_corr, q_corr, yc, dyc)
    yr_k, dyr_k, x_fx = effect_reference(b, K, k, yc, dyc, x_m, us_f, b0_h, g)
    if K.identify:
        identification(b, K, x_m, i_corr, q_corr, us_f, dus_f, b_h, x_fx, full)
    # (22) with the identified constant: c u + q_h ~ K_q u + q0. With compensation,
    # (27) makes the charge K_q u through the origin, so q0 is not used there.
    # soft start: the constant is phased in with the reference's ramp from rest, so the
    # first sample does not step the voltage (that current spike would clip the ADC)
    q0 = 0.0 if K.use_hc else est[E.q0] * soft
    if K.use_iss:
        u, du, s1, z1, x_red = iss_control(b, K, yr_k, dyr_k, x_fx, b0_h, kq_h, beta_iss, q0)
    else:
        u, du = feedforward_control(K, yr_k, dyr_k, b0_h, g, q0)
        s1 = 0.0
        z1 = 0.0
        x_red = 0.0
    u_prev = ctrl[CT.u_prev]
    u_star, du_star, qh_hat = hysteresis_compensation(b, K, u, du, ctrl[CT.qh_hat], u_prev, a_h, b_h, c_h, kq_h)
    if not (math.isfinite(u_star) and abs(u_star) < DIVERGED_VOLTS):
        b.out[OUT.u_star] = u_star
        return False
    # the augmented model's actuator lead after the compensator
    u_cmd = prefilter(b.PF, u_star) if K.pf_mode == PF_AFTER_HC else u_star
    ctrl[CT.u + k % RING] = u
    ctrl[CT.u_star + k % RING] = u_star
    ctrl[CT.cmd + k % RING] = u_cmd
    if K.use_iss:
        iss_charge_model(b, u_f, us_f, c_h, kq_h, q0)
    if full:
        report(b, u, du, u_star, du_star, qh_hat, x_red, s1, z1, x_fx, u_cmd, beta_iss)
    # the observer (20): y_k and the voltage applied over the last sample
    if K.observer:
        observer_step(b.O, x_m, q_m, us_f, dus_f, b0_h, a_h, b_h, c_h, cp[CP.b0_chk], cp[CP.a_chk], cp[CP.du_chk])
    ctrl[CT.u_prev] = u
    ctrl[CT.qh_hat] = qh_hat
    ctrl[CT.us_f_prev] = us_app
    ctrl[CT.k] = k + 1
    return True


# the closed loop calls the board as a function of its own, with the loop's options (piezorun/jit.py), as it
# calls the chain: inlined into closed_loop, numba copied board_step's whole inlined IR into the loop
# (inline_closurecall.copy_ir deep-copies the scope once per block: 54 % of the loop's compile in cProfile),
# 84 s of thread CPU on a fresh cache against 57 s apart; the loop runs as fast (issue 24 item 6)
board_call = loop_kernel(board_step.py_func)


@njit(cache=True, inline="always")
def board_charge(b, K, i_prev: float, i_now: float) -> float:
    """The board's charge over one sample [C] from the measured current at its ends [A]: the
    trapezoid corrected for the sampling gain of the filtered current pulses (control/charge.py)."""
    return charge_increment(i_prev, i_now, K.T, b.cp[CP.ib0], b.cp[CP.inv_qgain])
