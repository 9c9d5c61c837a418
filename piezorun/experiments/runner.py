"""Run one scenario: quiet segment, observer design, closed loop, metrics.

Timeline (section 3 and 7): ``experiment.quiet`` s with u = 0 (the measured variances
give R); then the triangle starts, the scenario's controller and the online
identification run together; the RMS tracking error is taken over the window after
``experiment.warmup`` s of that (identification converged), to the end.
The tracking error is the true stage position minus the reference; beside it the lab's
proxy ``error_measured``: the interferometer reading zeroed by its mean over the quiet
segment, minus the reference (no controller state in it: a lab can compute it), and the
same with the evaluation window's mean removed.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace

import numpy as np

from .. import effects as fx
from ..config import AmplifierConfig, Config
from ..control.board import DIVERGED_VOLTS, E, Board, BoardDesign, samples_done, state_indices
from ..control.charge import sampling_gain
from ..control.feedforward import static_gain
from ..control.iss import varsigma_of
from ..control.observer import ObserverDesign, design
from ..control.reference import scan
from ..daq.amplifier import drive
from ..daq.chain import (ChainModel, SensorErrors, chain_state_indices, clip_counts, open_loop, readings,
                         readings_state_indices)
from ..lti import butterworth, series
from ..plant.hysteresis import loop_qh_extremes
from ..plant.parameters import StageParams, operating_kq
from ..plant.truth_effects import as_list
from ..signals import COL, ERROR_SIGNALS, N_LOG
from .latency import preview as latency_preview
from .loop import Reference, closed_loop
from .scenarios import Scenario

__all__ = ["DIVERGED_VOLTS", "ERROR_SIGNALS", "Loop", "ScenarioResult", "prepare", "run_inputs", "run_scenario",
           "scenario_errors", "scenario_preview", "scenario_samples", "truth_of"]


@dataclass(kw_only=True)
class ScenarioResult:
    """One scenario's run: the log of every signal (SI units of piezorun/signals.py) on the time grid."""

    scenario: Scenario
    t: np.ndarray                 # [s], time since the reference started
    log: np.ndarray               # (n, N_LOG) [SI], columns of piezorun/signals.LOG (or ``columns``)
    window: np.ndarray            # bool mask of the evaluation window
    status: str                   # "ok", "saturated" (a converter clipped: ``saturation``) or "diverged"
    message: str = ""
    saturation: dict = field(default_factory=dict)   # converter -> share of the scan's samples it clipped [-]
    truth: dict = field(default_factory=dict)   # true values of the estimates [SI], by log column name
    observer: ObserverDesign | None = None
    columns: dict[str, int] | None = None   # after ``compact``: the kept signals' columns in log
    finals: dict[str, float] | None = None  # after ``compact``: signals kept as their last value only [SI]
    x_zero: float = 0.0           # [m] the interferometer's mean over the quiet segment (the proxy's zero)
    bias_zero: float = 0.0        # [m] the interferometer's true bias averaged over the quiet segment
    # numbers computed from the log (RMS, decompositions, ...: :meth:`memo`), kept when :meth:`slim` drops it
    derived: dict = field(default_factory=dict)

    def memo(self, key, fn):
        """``fn()``, computed once per result and kept under ``key`` (also after :meth:`slim`)."""
        if key not in self.derived:
            self.derived[key] = fn()
        return self.derived[key]

    def slim(self) -> "ScenarioResult":
        """The result without its log, time grid and window: what :meth:`memo` computed before stays
        readable (the tables read only those), every signal is gone; a long run's results then need not
        be held until the end (t alone is 4 MB per result of a 10 s scan)."""
        return replace(self, t=self.t[:0].copy(), log=np.empty((0, 0)), window=self.window[:0].copy(), columns={},
                       finals=dict(self.finals or {}), derived=dict(self.derived))

    def signal(self, name: str) -> np.ndarray:
        """The column of signal ``name`` [its SI unit]."""
        cols = COL if self.columns is None else self.columns
        if name not in cols:
            raise KeyError(f"signal '{name}' is not kept in this result (compact)")
        return self.log[:, cols[name]]

    def compact(self, names: Iterable[str], finals: Iterable[str] = ()) -> "ScenarioResult":
        """The result with only the named signals (same units), and the last value of ``finals``
        (for :meth:`final`); the full log can then be freed, so the next scenario's log reuses its
        memory instead of faulting in fresh pages."""
        keep = tuple(dict.fromkeys(names))
        last = {n: float(self.signal(n)[-1]) if len(self.t) else math.nan for n in finals}
        log = np.stack([self.signal(n) for n in keep], axis=1) if keep else np.empty((len(self.t), 0))
        return replace(self, log=log, columns={n: k for k, n in enumerate(keep)},
                       finals={**(self.finals or {}), **last}, derived=dict(self.derived))

    @property
    def ran(self) -> bool:
        """The loop ran to the end (``ok``, or ``saturated``: a converter clipped, the numbers are still
        the run's and the status says so); False if it diverged or failed."""
        return self.status in ("ok", "saturated")

    def _window_rms(self, name: str) -> float:
        if not self.ran:
            return math.nan
        return self.memo(("rms", name), lambda: float(np.sqrt(np.mean(self.signal(name)[self.window] ** 2))))

    @property
    def rms(self) -> float:
        """RMS of the true tracking error over the evaluation window [m] (nan if diverged)."""
        return self._window_rms("error")

    @property
    def rms_measured(self) -> float:
        """RMS of the lab proxy over the window [m]: interferometer minus its quiet-segment mean minus
        the reference (nan if diverged)."""
        return self._window_rms("error_measured")

    @property
    def measured_mean(self) -> float:
        """Mean of the lab proxy over the window [m] (nan if diverged)."""
        if not self.ran:
            return math.nan
        return self.memo("measured_mean", lambda: float(np.mean(self.signal("error_measured")[self.window])))

    @property
    def rms_measured_centred(self) -> float:
        """RMS of the lab proxy with the window's mean removed [m] (nan if diverged)."""
        if not self.ran:
            return math.nan

        def centred() -> float:
            e = self.signal("error_measured")[self.window]
            return float(np.sqrt(np.mean((e - np.mean(e)) ** 2)))
        return self.memo("rms_measured_centred", centred)

    def final(self, name: str) -> float:
        """Last value of a signal [its SI unit] (nan if diverged)."""
        if not self.ran:
            return math.nan
        if self.finals is not None and name in self.finals:
            return self.finals[name]
        return float(self.signal(name)[-1])


def truth_of(cfg: Config, p: StageParams) -> dict:
    """True values of the estimated parameters (SI); K_q of (19) on the reference's loop."""
    r = cfg.reference
    kq, um, uM = operating_kq(p, r.offset - r.amplitude, r.offset + r.amplitude)
    a, b, c = p.abc
    q_lo, _ = loop_qh_extremes(um, uM, a, b)
    return {
        "q0_hat": c * um + q_lo - kq * um,
        "alpha_hat": p.alpha, "beta_hat": p.beta, "gamma_hat": p.gamma, "kq_hat": kq,
        "b0bar_hat": p.b0bar, "beta_iss_hat": p.b0bar * kq / p.a0bar_prime,
    }


def _variance_floor(x: np.ndarray, lsb: float) -> float:
    t = np.arange(len(x))
    resid = x - np.polyval(np.polyfit(t, x, 1), t)
    return max(float(np.var(resid)), lsb**2 / 12.0)


def board_model(cfg: Config):
    """The board's (nominal) model of drive + anti-aliasing filters, unit gain (continuous)."""
    aa = cfg.daq.anti_aliasing
    return series(drive(cfg.daq.reconstruction, AmplifierConfig(gain=1.0, bandwidth_hz=cfg.amplifier.bandwidth_hz)),
                  butterworth(aa.order, aa.cutoff_hz))


@dataclass(kw_only=True)
class Loop:
    """Everything the closed-loop kernel reads and writes, prepared for one scenario.

    ``advance`` runs the kernel on from the board's sample count; ``state_indices`` names the
    dynamic state inside the flat blocks (for linearisation).
    """

    scenario: Scenario
    args: dict
    t: np.ndarray
    window: np.ndarray
    truth: dict
    observer: ObserverDesign

    @property
    def board(self) -> Board:
        return self.args["board"]

    def state_indices(self) -> dict[str, list[int]]:
        """Block name (a key of ``args``, or of the board's blocks) -> indices of its dynamic state."""
        return {**state_indices(self.board), "meas": readings_state_indices(),
                "CH": chain_state_indices(self.args["CH"])}

    def block(self, name: str) -> np.ndarray:
        """The array of block ``name`` (as in ``state_indices``)."""
        return getattr(self.board, name) if name in Board._fields else self.args[name]

    def advance(self, n: int, log: np.ndarray | None = None) -> int:
        """Run n samples; returns the index (from the run start) where it diverged, or -1.

        The rows go to the loop's log at the run's sample index, or to the first n rows of ``log``."""
        a = self.args
        k0 = samples_done(self.board)
        sl = slice(k0, k0 + n)
        rows = a["log"][sl] if log is None else log[:n]
        ref = Reference(a["yr"][sl], a["dyr"][sl], a["yc"][sl], a["dyc"][sl], a["soft"][sl], a["xb"][sl], a["ib"][sl])
        kf = closed_loop(self.board, a["CH"], a["ex"], a["ei"], a["ed"], ref, a["meas"], rows, a["d_plant"], a["log_all"],
                         a["x_zero"])
        return -1 if kf < 0 else k0 + kf


def reference_slope(t: np.ndarray, T: float, amplitude: float, offset: float, frequency_hz: float) -> np.ndarray:
    """dy_r/dt [m/s] the board holds over each sample [t, t + T]: the scan's slope at its midpoint."""
    return scan(t + 0.5 * T, amplitude, offset, frequency_hz)[1]


def scenario_samples(cfg: Config) -> tuple[int, int]:
    """(quiet, scan) sample counts of a scenario run of ``cfg``."""
    fs = cfg.daq.sample_rate_hz
    return max(int(round(cfg.experiment.quiet * fs)), 10), int(round(cfg.reference.duration * fs))


def scenario_errors(cfg: Config) -> SensorErrors:
    """The sensor errors of a scenario run of ``cfg``: drawn from ``cfg.seed``, so every scenario of
    one config sees the same noise (generate them once and pass them to each run)."""
    n_q, n = scenario_samples(cfg)
    return SensorErrors.generate(cfg, n_q + n)


def scenario_preview(cfg: Config, scenario: Scenario) -> float:
    """How far ``scenario``'s own preview aims the board's reference ahead [s] (latency.preview; 0 without one)."""
    return latency_preview(cfg, scenario.use_iss) if scenario.preview else 0.0


def run_inputs(cfg: Config, scenario: Scenario) -> tuple:
    """What of ``scenario`` enters its run on the nominal board (:func:`prepare`, :func:`run_scenario`
    with ``augmented`` None): every field but the names, Table 4's value and the preview flag, and the
    preview's lead [s] in their place. Two scenarios of one config with equal run inputs run bit for
    bit the same (iss_hc_preview at 50 kHz, whose preview is 0 samples, is iss_hc:
    tests/test_same_run.py); their names enter only the messages."""
    return replace(scenario, name="", label="", paper_rms=None, preview=False), scenario_preview(cfg, scenario)


def prepare(cfg: Config, scenario: Scenario, errors: SensorErrors | None = None, augmented=None,
            log_all: bool = True, log_rows: int | None = None, initial: np.ndarray | None = None) -> Loop:
    """Quiet segment, observer design and initial estimates for ``scenario``: a ready Loop.

    The truth plant carries ``cfg.truth_effects`` (if any); ``augmented`` (effects/ Params, one or a
    list) builds the compensators on the model augmented with those effects, None on the nominal model.
    ``log_all`` False: the log keeps the tracking errors and the last row only (RMS and final
    estimates; every other signal is nan). ``log_rows``: the log is a buffer of that many rows
    (a chunk, passed to ``advance``) instead of one row per sample of the run.
    ``initial``: the board's starting estimates (alpha, beta, gamma, K_q, q0, b0bar; SI); None: the
    experiment's declared start, the truth times (1 + initial error). Everything else on the board is
    computed from these, the fixed nominal a0bar, a1 (section 6.4) and the quiet segment's measurements.
    """
    p = StageParams.from_config(cfg)
    model = ChainModel.from_config(cfg, p, cfg.truth_effects)
    T = model.T
    S = model.substeps
    n_q, n = scenario_samples(cfg)
    errors = errors or scenario_errors(cfg)
    CH = model.pack(p.qh0)

    # ---- quiet segment, u = 0 ----
    quiet = open_loop(model, CH, np.zeros(n_q), errors)
    x_q, i_q, qm_q = quiet["x_meas"], quiet["i_meas"], quiet["q_meas"]
    lsb = cfg.daq.adc.lsb
    R = np.diag([
        _variance_floor(x_q, lsb * abs(model.gain_x)) * T,
        _variance_floor(qm_q, lsb * abs(model.gain_i) * T) * T,
    ])

    # ---- initial estimates ----
    truth = truth_of(cfg, p)
    if scenario.parameter_error is None:
        err, identify = cfg.identification.initial_error, cfg.identification.enabled
    else:
        err, identify = scenario.parameter_error, False
    est = {"alpha": p.alpha * (1 + err), "beta": p.beta * (1 + err), "gamma": p.gamma * (1 + err),
           "kq": truth["kq_hat"] * (1 + err), "q0": 0.0 if identify else truth["q0_hat"] * (1 + err),
           "b0bar": p.b0bar * (1 + err)}
    if initial is not None:
        est = dict(zip(E._fields, (float(v) for v in initial)))
    r = cfg.reference
    a_i = est["alpha"]
    g_i = static_gain(est["b0bar"], est["kq"], p.a0bar)   # the board's own (control/feedforward.py)
    du_nom = 4.0 * r.amplitude * r.frequency_hz / g_i      # |du/dt| of the feedforward
    u_mid = r.offset / g_i
    zs_i = est["kq"] * du_nom
    zs_q = est["kq"] * u_mid

    # ---- observer: steady-state Kalman gain of the nominal model ----
    o = cfg.observer
    Q = np.diag([o.q_x1, o.q_x2, o.q_qh, o.q_x1b, o.q_qb, o.q_ib])
    obs = design(a0bar=p.a0bar, a1=p.a1, b0bar=est["b0bar"], a=a_i, du_nominal=du_nom, Q=Q, R=R, T=T)
    xh = np.array([0.0, 0.0, 0.0, float(np.mean(x_q)), float(qm_q[-1]), float(np.mean(i_q))])

    t = np.arange(n) * T
    yr, dyr = scan(t, r.amplitude, r.offset, r.frequency_hz)
    t_ramp = max(r.offset - r.amplitude, 0.0) / (4 * r.amplitude * r.frequency_hz)
    soft = np.clip(t / t_ramp, 0.0, 1.0) if t_ramp > 0 else np.ones(n)
    log = np.full((n if log_rows is None else min(log_rows, n), N_LOG), np.nan)
    meas = readings(x_q[-1], i_q[-1], qm_q[-1])
    base = n_q * S
    d_plant = sum(part.delay for part in fx.truth_parts(cfg.truth_effects, stage=p, gain=math.nan, h=T / S))
    aug = augmented_blocks(cfg, augmented, T)
    # [preview rows] the reference aimed ahead by the board's nominal latency budget of the scenario, in
    # whole samples (the triangle's corners stay on samples: the reduced loop integrates y_r as a ramp
    # over a sample, and a corner inside one makes u turn back for a sample, a minor loop the
    # compensator follows and the filtered plant does not)
    lead = aug.preview + scenario_preview(cfg, scenario)
    yc = scan(t + lead, r.amplitude, r.offset, r.frequency_hz)[0] if lead else yr
    # the slope the board holds over sample k is that of [t_k, t_k + T], read at its midpoint: at a corner
    # sample t_k + lead lands on either side of the corner by rounding, and the old slope there makes
    # the reduced loop (which integrates y_r as a ramp over the sample) overshoot the corner for one
    # sample: a minor loop in u that biased the online identification (alpha, gamma +3 %) and through
    # the observer the ISS's position by 3 nm (iss_hc_preview at 20 kHz, issue 15)
    dyc = reference_slope(t + lead, T, r.amplitude, r.offset, r.frequency_hz)
    if aug.reference_filters:
        from ..control.effect_compensation import filter_reference

        for rf in aug.reference_filters:   # in registry order (the notch; the inverse creep runs on the board)
            yc, dyc = filter_reference(rf, t, yc, dyc)
    ic = cfg.identification
    bm = board_model(cfg)   # the board's nominal filters (also the sampling gain of its charge integral)
    board = BoardDesign(
        T=T, a0bar=p.a0bar, a1=p.a1, a0bar_prime=p.a0bar_prime, c1=cfg.iss.c1, kappa1=cfg.iss.kappa1,
        # varsigma from the board's own initial estimate of beta, never from the truth
        varsigma=varsigma_of(est["b0bar"] * est["kq"] / p.a0bar_prime, cfg.iss.varsigma_ratio),
        forgetting=ic.forgetting, R0=ic.R0, P0=ic.P0, rate=ic.rate, zs_i=zs_i, zs_q=zs_q, zs_x=r.amplitude,
        amp_gain=cfg.amplifier.gain, observer=obs, xh0=xh, q_meas0=float(qm_q[-1]),
        disturbance_bandwidth_hz=cfg.iss.disturbance_bandwidth_hz, filter_model=bm,
        position_crossover_hz=cfg.iss.position_crossover_hz, bias_crossover_hz=cfg.iss.bias_crossover_hz,
        inv_charge_gain=1.0 / sampling_gain(bm.A, bm.B, bm.C, T),
        initial=est, nominal={**est, "q0": zs_q}, PF=aug.PF, DE=aug.DE, use_iss=scenario.use_iss,
        use_hc=scenario.use_hc, identify=identify, delay=cfg.experiment.computation_delay, d_board=aug.delay,
    )
    args = dict(
        board=board.pack(), yr=yr, dyr=dyr, yc=yc, dyc=dyc, soft=soft,
        ex=errors.x[base:], ei=errors.i[base:], ed=errors.d[base:] if len(errors.d) > 1 else errors.d,
        # the biases on the controller grid (SensorErrors keeps them there), contiguous: a strided view is
        # another layout than its 1-sample slice or a zeros_like copy (stability.py), each a second compile
        # of closed_loop
        xb=errors.x_bias[n_q:], ib=errors.i_bias[n_q:],
        CH=CH, meas=meas, log=log,
        d_plant=int(d_plant), log_all=int(log_all), x_zero=float(np.mean(x_q)),
        # the true bias over the quiet segment: what the proxy's zero removed of it (for the walk's share)
        bias_zero=float(np.mean(errors.x_bias[:n_q])),
    )
    window = t >= cfg.experiment.warmup
    return Loop(scenario=scenario, args=args, t=t, window=window, truth=truth, observer=obs)


@dataclass(frozen=True)
class Augmented:
    """The board's side of the model augmented with effects (control/effect_compensation.py)."""

    PF: np.ndarray                 # prefilter after the hysteresis compensator
    DE: np.ndarray                 # effect estimator (a chain of estimators for several)
    delay: int = 0                 # the board's model of an extra loop delay [samples]
    reference_filters: tuple = ()  # ContinuousLTI filters of the reference, applied in order
    preview: float = 0.0           # the reference is aimed this far ahead [s]


def augmented_blocks(cfg: Config, m, T: float) -> Augmented:
    """The compensators built on the model augmented with effects ``m`` (effects/ Params: one, a
    list, or None for the nominal loop): each module's compensator, merged (one prefilter at most,
    the estimators chained, the reference filters in order, delays and previews added)."""
    from ..control import effect_compensation as ec

    none_pf = ec.pack_prefilter(None, ec.PF_NONE)
    models = as_list(m)
    if not models:
        return Augmented(none_pf, ec.pack_none())
    bm = board_model(cfg)

    def lag(f: float) -> float:
        # the board's filters' delay at f [s]: the residual is seen through the anti-aliasing filter
        return -float(np.angle(bm.response(np.array([f]))[0])) / (2 * math.pi * f)

    ctx = fx.BoardContext(T=T, computation_delay=cfg.experiment.computation_delay,
                          amplifier_bandwidth_hz=cfg.amplifier.bandwidth_hz, lag=lag, ec=ec,
                          bias_walk=cfg.observer.q_x1b, quiet=scenario_samples(cfg)[0] * T)
    parts = fx.board_parts(models, ctx)
    pfs = [b.PF for b in parts if b.PF is not None]
    des = [b.DE for b in parts if b.DE is not None]
    if len(pfs) > 1:
        raise ValueError("at most one effect with a prefilter on the board per plant")
    de = ec.pack_none() if not des else des[0] if len(des) == 1 else ec.pack_chain(des)
    preview = 0.0
    for b in parts:
        preview += b.preview
    return Augmented(pfs[0] if pfs else none_pf, de, sum(b.delay for b in parts),
                     tuple(b.reference_filter for b in parts if b.reference_filter is not None), preview)


def run_scenario(cfg: Config, scenario: Scenario, sink=None, chunk: float = 0.1, augmented=None,
                 log_all: bool = True, errors: SensorErrors | None = None,
                 keep: Iterable[str] | None = None, finals: Iterable[str] = ()) -> ScenarioResult:
    """Simulate ``scenario`` on the stage and DAQ chain of ``cfg``.

    With a ``sink`` (``write(t, log_rows, truth)``), the loop runs in chunks of ``chunk``
    seconds of simulated time and every finished chunk is handed over at once, so
    recordings grow while the run goes and an interruption loses at most one chunk (a hard crash
    also the .rrd batch not yet sent, see RerunWriter). ``errors``: :func:`scenario_errors` of
    ``cfg`` (drawn here if None). ``keep``: the result holds only these signals and the last
    values of ``finals`` (what ``compact(keep, finals)`` of the whole result holds); the loop
    then logs chunk by chunk into one buffer, so memory does not grow with the run's 69 signals.
    """
    chunked = sink is not None or keep is not None
    step = max(int(round(chunk * cfg.daq.sample_rate_hz)), 1)
    # every signal on every row unless only the tracking errors are read (and the last row, finals)
    every_row = sink is not None or (keep is not None and not set(keep) <= set(ERROR_SIGNALS))
    loop = prepare(cfg, scenario, errors, augmented=augmented, log_all=log_all or every_row,
                   log_rows=step if keep is not None else None)
    t, window = loop.t, loop.window
    n = len(t)
    if not chunked:
        step = n
    buf = loop.args["log"] if keep is not None else None
    if keep is not None:
        names = tuple(dict.fromkeys(keep))
        cols = [COL[c] for c in names]
        kept = np.empty((n, len(names)))
        last = {}
    k = 0
    k_fail = -1
    clips0 = clip_counts(loop.args["CH"])   # the quiet segment's are not the loop's
    while k < n:
        m = min(step, n - k)
        if buf is not None:
            buf[:m] = np.nan   # rows the loop leaves unwritten read nan, as in a whole log
        k_fail = loop.advance(m, buf)   # a division by zero shows as a non-finite u* (loop_kernel)
        end = k + m if k_fail < 0 else k_fail
        rows = loop.args["log"][k:end] if buf is None else buf[:end - k]
        if sink is not None:
            sink.write(t[k:end], rows, loop.truth)
        if buf is not None:
            kept[k:end] = rows[:, cols]
            if end > k:
                last = {f: float(rows[-1, COL[f]]) for f in finals}
        if k_fail >= 0:
            break
        k += m
    if keep is None:
        log, columns, last = loop.args["log"], None, None
    else:
        log, columns = kept, {c: j for j, c in enumerate(names)}
    if k_fail >= 0:
        msg = (f"scenario '{scenario.name}' diverged at t = {t[k_fail]:.6f} s: "
               f"u_star left the physical range (|u*| > {DIVERGED_VOLTS:g} V or not finite)")
        return ScenarioResult(scenario=scenario, t=t[:k_fail], log=log[:k_fail], window=window[:k_fail],
                              status="diverged", message=msg, truth=loop.truth, observer=loop.observer,
                              columns=columns, finals=last, **_zeros(loop))
    # a converter that clipped: the loop ran, but not on the hardware the paper assumes
    share = {c: (v - clips0[c]) / max(n, 1) for c, v in clip_counts(loop.args["CH"]).items() if v > clips0[c]}
    status, msg = "ok", ""
    if share:
        status = "saturated"
        msg = (f"scenario '{scenario.name}' saturated: " + ", ".join(f"{c} clipped {100 * v:.3g} % of the samples"
                                                                    for c, v in share.items())
               + " (daq.dac / daq.adc ranges, amplifier.gain, sensor gains)")
    return ScenarioResult(scenario=scenario, t=t, log=log, window=window, status=status, message=msg,
                          saturation=share, truth=loop.truth, observer=loop.observer, columns=columns, finals=last,
                          **_zeros(loop))


def _zeros(loop: Loop) -> dict:
    return {"x_zero": loop.args["x_zero"], "bias_zero": loop.args["bias_zero"]}
