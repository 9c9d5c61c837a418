"""The Table 4 experiment: four scenarios, the section 9 study, and their summary tables."""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from .fig3 import LOOP_FINALS, LOOP_SIGNALS, voltage_charge_loop
from .. import __version__, trim_heap
from ..config import Config, config_hash
from ..io.tables import CSV_DIGITS, Records, write_table
from .runner import ScenarioResult, run_inputs, run_scenario, scenario_errors
from .latency import budget, preview, scan_speed
from .scenarios import PREVIEW_OF, RUN, TABLE4, Scenario, parameter_error_study
from .section9 import of_result

NM = 1e9  # metres -> nanometres: the tables' unit for positions and errors (as the figures and viewer)
UM = 1e6  # metres -> micrometres, for velocities [µm/s]
PARAMS = (("alpha_hat", "alpha"), ("beta_hat", "beta"), ("gamma_hat", "gamma"), ("kq_hat", "K_q"), ("b0bar_hat", "b0bar"))
# what the tables and figures read of a result (its recording holds every signal): whole signals,
# and the estimates' final values
TABLE_SIGNALS = ("error", "error_measured", "yr", "dyr", "x1", "x1b_true") + LOOP_SIGNALS   # Figs. 4-8, Fig. 3, the walk's share
CLAMP_SIGNALS = ("u", "qh_hat", "alpha_hat", "beta_hat", "gamma_hat")   # where the compensator's guards can act
STUDY_SIGNALS = ("error", "error_measured", "u", "du", "xh_x2", "x2", "yr", "dyr")
FINALS = tuple(p for p, _ in PARAMS)


@dataclass
class Table4Run:
    results: list[ScenarioResult]
    study: list[ScenarioResult]
    checks: list[tuple[str, bool, str]]
    # scenario -> the earlier scenario of the run with the same run inputs, whose run (and recordings) it reports
    same_run: dict[str, str] = field(default_factory=dict)


def _pct(r: ScenarioResult, name: str) -> float:
    return (r.final(name) / r.truth[name] - 1.0) * 100.0 if r.ran else math.nan


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2))) if len(x) else math.nan


def lab_columns(r: ScenarioResult) -> dict[str, float]:
    """The lab proxy of a result beside its true RMS [nm] (no controller state in any of them):

    - ``rms_measured_nm``: interferometer minus its mean over the quiet segment, minus y_r;
    - ``rms_measured_centred_nm``, ``measured_mean_nm``: the same with the window's mean removed, and that mean;
    - ``walk_share_nm``: RMS of the interferometer's true bias change since the quiet segment (what the
      proxy carries that the stage did not do; nan if ``x1b_true`` is not kept);
    - ``other_share_nm``: RMS of proxy - true error - that bias change (noise, anti-aliasing lag, LSB).
    """
    out = {"rms_nm": r.rms * NM, "rms_measured_nm": r.rms_measured * NM,
           "rms_measured_centred_nm": r.rms_measured_centred * NM, "measured_mean_nm": r.measured_mean * NM}
    return {**out, **_memo(r, "walk_shares", lambda: _walk_shares(r))}


def _memo(r, key, fn):
    """``fn()`` kept on a ScenarioResult (ScenarioResult.memo: still there after ``slim``); computed for others."""
    memo = getattr(r, "memo", None)
    return memo(key, fn) if memo else fn()


def _walk_shares(r: ScenarioResult) -> dict[str, float]:
    out = {"walk_share_nm": math.nan, "other_share_nm": math.nan}
    cols = r.columns
    if r.ran and (cols is None or "x1b_true" in cols):
        w = r.window
        walk = r.signal("x1b_true")[w] - r.bias_zero
        out["walk_share_nm"] = _rms(walk) * NM
        out["other_share_nm"] = _rms(r.signal("error_measured")[w] - r.signal("error")[w] - walk) * NM
    return out


def clamp_counts(r: ScenarioResult, near: float = 1e-9) -> tuple[int, int, int]:
    """How often the guards of control/hysteresis_compensation.qh_hat_step can act in a run (HC scenarios):
    (samples, Y0 <= ``near``: q_h_hat at or beyond its bound -s b/a, where the step snaps it to the bound,
    Y0 > 1 - 1e-12: the clip of Y0 into W0's domain). Y0 = (s a q_h_hat + b)/c from the logged q_h_hat and
    estimates of the previous sample and the sign s of the increment of u (map (16)); (0, 0, 0) if the
    signals are not kept or the scenario has no HC."""
    return _memo(r, ("clamp_counts", near), lambda: _clamp_counts(r, near))


def _clamp_counts(r: ScenarioResult, near: float) -> tuple[int, int, int]:
    cols = r.columns
    if not r.ran or not r.scenario.use_hc or (cols is not None and not all(c in cols for c in CLAMP_SIGNALS)):
        return 0, 0, 0
    u, qh = r.signal("u"), r.signal("qh_hat")
    al, be, ga = (r.signal(n)[:-1] for n in ("alpha_hat", "beta_hat", "gamma_hat"))
    a, b, c = al, (ga - al * be) / al, ga / al
    s = np.where(np.diff(u) >= 0.0, 1.0, -1.0)
    y0 = (s * a * qh[:-1] + b) / c
    ok = np.isfinite(y0)
    return int(ok.sum()), int(np.sum(y0[ok] <= near)), int(np.sum(y0[ok] > 1.0 - 1e-12))


def summary_table(cfg: Config, results: Iterable[ScenarioResult]):
    """One row per scenario (a pandas DataFrame): RMS [nm] of the true position and of the lab proxy
    (:func:`lab_columns`), Table 4's value, estimate errors [%], final and true estimates [SI]."""
    import pandas as pd

    return pd.DataFrame(summary_rows(cfg, results))


def summary_rows(cfg: Config, results: Iterable[ScenarioResult]) -> list[dict]:
    """The rows of :func:`summary_table`, one dict per scenario (no pandas: what `run` writes)."""
    rows = []
    for r in results:
        s = r.scenario
        paper = s.paper_rms
        row = {"scenario": s.name, "label": s.label, "status": r.status, **lab_columns(r),
               "paper_rms_nm": paper * NM if paper else math.nan,
               "ratio_to_paper": r.rms / paper if paper else math.nan,
               "measured_ratio_to_paper": r.rms_measured / paper if paper else math.nan}
        row.update({f"{p}_err_pct": _pct(r, p) for p, _ in PARAMS})
        row.update({f"{p}_{u}": r.final(p) for (p, _), u in zip(PARAMS, _SI_UNITS)})
        row.update({f"{p.replace('_hat', '_true')}_{u}": r.truth[p] for (p, _), u in zip(PARAMS, _SI_UNITS)})
        row.update({"seed": cfg.seed, "message": r.message})
        rows.append(row)
    return rows


_SI_UNITS = ("per_V", "C_per_V", "C_per_V2", "C_per_V", "m_per_s2C")   # column suffixes of PARAMS


def _du_sign_mismatch(r: ScenarioResult) -> float:
    """Percentage of window samples where sign(du/dt estimate) disagrees with the increment of u."""
    if not r.ran:
        return math.nan

    def share() -> float:
        u = r.signal("u")
        du = r.signal("du")
        inc = np.diff(u)
        w = r.window[1:]
        bad = np.sign(du[1:][w]) != np.sign(inc[w])
        return float(np.mean(bad) * 100.0)
    return _memo(r, "du_sign_mismatch", share)


def _velocity_error(r: ScenarioResult) -> float:
    """RMS of the observer's velocity error over the window [m/s] (nan if diverged)."""
    if not r.ran:
        return math.nan

    def rms() -> float:
        e = (r.signal("xh_x2") - r.signal("x2"))[r.window]
        return float(np.sqrt(np.mean(e**2)))
    return _memo(r, "velocity_error", rms)


def study_table(results: list[ScenarioResult]):
    """Section 9 (a pandas DataFrame): RMS [nm], degradation against exact estimates, du/dt sign mismatch
    [%], velocity error RMS [µm/s], and the error's orthogonal decomposition (section9.py): offset [nm],
    gain error [%] and its term's RMS [nm], lag [µs] and its term's RMS [nm], residual [nm]."""
    import pandas as pd

    return pd.DataFrame(study_rows(results))


def study_rows(results: list[ScenarioResult]) -> list[dict]:
    """The rows of :func:`study_table`, one dict per scenario."""
    exact = {r.scenario.name.replace("_exact", ""): r.rms for r in results if r.scenario.name.endswith("_exact")}
    rows = []
    for r in results:
        key = r.scenario.name.replace("_exact", "").replace("_err", "")
        ref = exact.get(key, math.nan)
        d = of_result(r)
        rows.append({"scenario": r.scenario.name, "label": r.scenario.label, "status": r.status,
                     "rms_nm": r.rms * NM, "degradation": r.rms / ref,
                     "du_sign_mismatch_pct": _du_sign_mismatch(r), "velocity_err_rms_um_per_s": _velocity_error(r) * UM,
                     "offset_nm": d.offset * NM, "gain_err_pct": d.gain * 100, "gain_rms_nm": d.gain_rms * NM,
                     "lag_us": d.lag * UM, "lag_rms_nm": d.lag_rms * NM, "residual_nm": d.residual_rms * NM})
    return rows


# Table 4 of the paper: ISS+HC 1.55 nm, FF+HC 1.53 nm: ISS+HC marginally worse
PAPER_ISS_HC_OVER_FF_HC = 1.55 / 1.53


def claims(rms: dict[str, float], preview: bool = False) -> list[tuple[str, bool, str]]:
    """The paper's qualitative claims on RMS errors [m] by scenario name; ``preview``: with the
    *_preview rows in place of FF+HC and ISS+HC (compared with their Table 4 rows). Empty if a
    scenario is missing. ISS+HC / FF+HC: the paper's Table 4 has ISS+HC marginally worse (1.55 / 1.53, a
    1 % difference) and its text "about the same error" once converged, the ISS scheme smaller with
    parameter error present; the claim is "about the same, within 50 %", and the line always states
    the sign against Table 4's (a reversal is printed as such, with its cause in iss_hc_budget)."""
    hc = {"ff_hc": "ff_hc", "iss_hc": "iss_hc"}
    if preview:
        hc = {PREVIEW_OF[p]: p for p in PREVIEW_OF}
    names = {"ff": "ff", "iss": "iss", **hc}
    if not all(n in rms for n in names.values()):
        return []
    ff, ffhc, iss, isshc = (rms[names[k]] for k in ("ff", "ff_hc", "iss", "iss_hc"))
    ok = all(math.isfinite(v) for v in (ff, ffhc, iss, isshc))
    a, b = ("FF+HC", "ISS+HC") if not preview else ("FF+HC preview", "ISS+HC preview")
    ratio = isshc / ffhc if ok else math.nan
    sign = ("REVERSED against Table 4's sign: ISS+HC better" if ratio < 1.0 else
            "Table 4's sign" if ratio <= 1.5 else "ISS+HC more than 50 % worse")
    out = [(f"ordering FF > ISS > max({a}, {b})", ok and ff > iss > max(ffhc, isshc),
            f"{ff * NM:.4g} > {iss * NM:.4g} > max({ffhc * NM:.4g}, {isshc * NM:.4g}) nm"),
           (f"FF / ({a}) >= 10 (more than an order of magnitude)", ok and ff / ffhc >= 10, f"{ff / ffhc:.3g}"),
           (f"{b} about the same as {a}, within 50 % (Table 4: {PAPER_ISS_HC_OVER_FF_HC:.3g}, marginally worse)",
            ok and abs(ratio - 1.0) <= 0.5, f"{ratio:.3g}: {sign}")]
    for s in TABLE4:
        name = names[s.name]
        r = rms[name] / s.paper_rms
        row = "" if name == s.name else f" ({s.name} row)"
        out.append((f"{name} within a factor 2 of Table 4{row}", bool(0.5 <= r <= 2.0), f"{r:.3g}"))
    return out


# the quantities a claim can be judged on: ScenarioResult attribute, and what it is
QUANTITIES = {
    "true": ("rms", "the true stage position (the primary table)"),
    "lab": ("rms_measured", "the lab proxy: interferometer zeroed over the quiet segment"),
    "lab_centred": ("rms_measured_centred", "the lab proxy with the window's mean removed"),
}


def checks(results: list[ScenarioResult], quantity: str = "true", preview: bool = False) -> list[tuple[str, bool, str]]:
    """The paper's qualitative claims (:func:`claims`) judged on ``quantity`` (a key of QUANTITIES)."""
    attr = QUANTITIES[quantity][0]
    return claims({r.scenario.name: getattr(r, attr) for r in results}, preview)


def _centred_parts(r: ScenarioResult) -> dict[str, float]:
    """The lab proxy's parts [nm] each without its window mean (what the centred proxy holds of them): the
    true error, the interferometer's bias walk since the quiet segment, and the rest (noise, anti-aliasing
    lag, LSB); nan if ``x1b_true`` is not kept."""
    def parts() -> dict[str, float]:
        out = {"true": math.nan, "walk": math.nan, "other": math.nan}
        if r.ran and (r.columns is None or "x1b_true" in r.columns):
            w = r.window
            e = r.signal("error")[w]
            walk = r.signal("x1b_true")[w] - r.bias_zero
            other = r.signal("error_measured")[w] - e - walk
            out = {k: _rms(x - np.mean(x)) * NM for k, x in (("true", e), ("walk", walk), ("other", other))}
        return out
    return _memo(r, "centred_parts", parts)


def _parts(r: ScenarioResult, quantity: str) -> tuple[float, float, float, float]:
    """(the proxy's RMS, its true, bias-walk and other parts' RMS) [nm] on ``quantity`` ("lab" or
    "lab_centred"; the centred proxy's parts each without its window mean)."""
    c = lab_columns(r)
    if quantity == "lab":
        return c["rms_measured_nm"], c["rms_nm"], c["walk_share_nm"], c["other_share_nm"]
    p = _centred_parts(r)
    return c["rms_measured_centred_nm"], p["true"], p["walk"], p["other"]


def lab_causes(results: list[ScenarioResult], quantity: str = "lab") -> list[str]:
    """Per scenario, what the lab proxy (``quantity`` "lab", or "lab_centred": each part without its window
    mean) carries beside the true error [nm]: the bias walk since the quiet segment, and the rest (noise,
    anti-aliasing lag, LSB). The parts are RMS of each; they add in quadrature only up to their correlation
    (the ISS's true error holds part of the walk, with the opposite sign), so their root-sum-square is
    printed beside the proxy's RMS."""
    out = []
    for r in results:
        if not r.ran:
            continue
        tot, tr, wk, ot = _parts(r, quantity)
        rss = math.sqrt(tr * tr + wk * wk + ot * ot)
        if quantity == "lab":
            c = lab_columns(r)
            out.append(f"{r.scenario.name}: lab {tot:.4g} nm: true {tr:.4g}, bias walk since the quiet segment "
                       f"{wk:.3g}, noise/anti-aliasing lag {ot:.3g} (RMS of each, not independent: root-sum-square "
                       f"{rss:.4g}; window mean {c['measured_mean_nm']:+.3g}, centred {c['rms_measured_centred_nm']:.4g})")
        else:
            out.append(f"{r.scenario.name}: lab centred {tot:.4g} nm: true {tr:.4g}, bias walk since the quiet "
                       f"segment {wk:.3g}, noise/anti-aliasing lag {ot:.3g} (RMS of each without its window mean, "
                       f"not independent: root-sum-square {rss:.4g})")
    return out


def _claim_rows(index: int, preview: bool) -> tuple[str, ...]:
    """The scenarios claim ``index`` of :func:`claims` compares (its order: ordering, FF/(FF+HC), ISS+HC vs
    FF+HC, then the factor-2 rows of TABLE4)."""
    hc = {"ff_hc": "ff_hc", "iss_hc": "iss_hc"}
    if preview:
        hc = {PREVIEW_OF[p]: p for p in PREVIEW_OF}
    names = {"ff": "ff", "iss": "iss", **hc}
    rows = [("ff", "iss", "ff_hc", "iss_hc"), ("ff", "ff_hc"), ("ff_hc", "iss_hc")] + [(s.name,) for s in TABLE4]
    return tuple(names[n] for n in rows[index])


def claim_lines(results: list[ScenarioResult], quantity: str, preview: bool = False) -> list[str]:
    """The claims (:func:`checks`) on ``quantity`` as summary.md lines; on a lab proxy a failing line also
    gives the same claim's verdict on the true position and, per scenario it compares, the proxy's parts
    [nm] (:func:`lab_causes`): whether the stage or the proxy fails it, and by how much of what."""
    verdicts = checks(results, quantity, preview)
    if quantity == "true":
        return [f"{'PASS' if ok else 'FAIL'}: {name} ({detail})" for name, ok, detail in verdicts]
    true = checks(results, "true", preview)
    by = {r.scenario.name: r for r in results}
    out = []
    for k, ((name, ok, detail), (_, t_ok, t_detail)) in enumerate(zip(verdicts, true)):
        if ok:
            out.append(f"pass: {name} ({detail})")
            continue
        parts = []
        for n in _claim_rows(k, preview):
            tot, tr, wk, ot = _parts(by[n], quantity)
            parts.append(f"{n} {tot:.3g} (true {tr:.3g}, walk {wk:.3g}, rest {ot:.3g})")
        out.append(f"fail: {name} ({detail}; on the true position {t_detail}: {'PASS' if t_ok else 'FAIL'}; "
                   f"RMS parts [nm]: {'; '.join(parts)})")
    return out


def iss_hc_budget(cfg: Config, results: Iterable[ScenarioResult]) -> list[str]:
    """ISS+HC / FF+HC against the paper's sign, with the latency budget that explains it (latency.py)."""
    by = {r.scenario.name: r for r in results}
    a, b = by.get("ff_hc"), by.get("iss_hc")
    if a is None or b is None or not a.ran or not b.ran:
        return []
    v = scan_speed(cfg)
    bf, bi = budget(cfg, False), budget(cfg, True)
    out = []
    for q in ("true", "lab"):
        attr = QUANTITIES[q][0]
        ratio = getattr(b, attr) / getattr(a, attr)
        verdict = "REVERSED against Table 4's sign" if ratio < 1 else "Table 4's sign"
        out.append(f"ISS+HC / FF+HC on {q}: {ratio:.3g} (paper {PAPER_ISS_HC_OVER_FF_HC:.3g}): {verdict}")
    out.append(f"why: FF+HC's true position lags the command by {bf.true * 1e6:.0f} µs ({v * bf.true * NM:.2f} nm "
               f"at {v * UM:g} µm/s); the ISS's reduced model (24) leads by {-bi.iss_lead * 1e6:.0f} µs, so its "
               f"budget is {bi.true * 1e6:+.0f} µs ({v * abs(bi.true) * NM:.2f} nm): the latency the paper's "
               "FF+HC would not have is what ISS+HC wins here")
    return out


def latency_table(cfg: Config, results: Iterable[ScenarioResult]):
    """Per scenario (a pandas DataFrame, and notes): the latency budget (experiments/latency.py) and the
    section 9 decomposition of its true and measured error: how much of the RMS the budget's lag and the
    static-gain error explain."""
    import pandas as pd

    rec, notes = latency_records(cfg, results)
    return pd.DataFrame([list(r) for r in rec.rows], columns=list(rec.columns)), notes


def latency_records(cfg: Config, results: Iterable[ScenarioResult]) -> tuple[Records, list[str]]:
    """The rows of :func:`latency_table` (io.tables.Records) and its notes."""
    v = scan_speed(cfg)
    cols = ["scenario", "delay_us", "hold_us", "reconstruction_us", "amplifier_us", "mechanics_us", "iss_lead_us",
            "preview_us", "budget_true_us", "anti_aliasing_us", "budget_measured_us", "floor_true_nm",
            "floor_measured_nm", "lag_true_us", "lag_measured_us", "gain_err_pct", "offset_true_nm",
            "residual_true_nm", "rms_true_nm", "rms_measured_nm"]
    rows = []
    for r in results:
        b = budget(cfg, r.scenario.use_iss)
        pre = preview(cfg, r.scenario.use_iss) if r.scenario.preview else 0.0   # as runner.prepare
        dt, dm = of_result(r, "error"), of_result(r, "error_measured")
        rows.append([r.scenario.name, b.delay * 1e6, b.hold * 1e6, b.reconstruction * 1e6, b.amplifier * 1e6,
                     b.mechanics * 1e6, b.iss_lead * 1e6, -pre * 1e6 if pre else 0.0, (b.true - pre) * 1e6, b.anti_aliasing * 1e6,
                     (b.measured - pre) * 1e6, v * abs(b.true - pre) * 1e9, v * abs(b.measured - pre) * 1e9,
                     dt.lag * 1e6, dm.lag * 1e6, dt.gain * 100, dt.offset * 1e9, dt.residual_rms * 1e9,
                     r.rms * 1e9, r.rms_measured * 1e9])
    notes = [
        f"scan speed {v * UM:g} µm/s: a lag tau costs an error square wave of RMS speed x tau (floor_*)",
        "budget: the board's nominal chain (latency.py); lag/gain/offset/residual: least-squares fit of the "
        "error to (-dy_r/dt, y_r, 1) over the window (section9.py)",
        "FF+HC: its RMS is the floor of its budget, plus the static-gain error times y_r's RMS, plus the residual",
    ]
    return Records.from_rows(rows, cols), notes


def mechanism_notes(cfg: Config, study: list[ScenarioResult]) -> list[str]:
    """Per scenario pair (exact, err): the orthogonal terms of the decomposition (section9.py), how much
    of the increase in mean-square error each carries (their squares add up to the total's), and the
    paper's section 9 mechanism (1 % error -> velocity estimate -> du/dt -> tracking) tested on its
    numbers: the velocity error's RMS and the du/dt sign mismatch, exact against 1 % error."""
    by = {r.scenario.name: r for r in study}
    out = []
    for key in ("ff_hc", "iss_hc"):
        a, b = by.get(f"{key}_exact"), by.get(f"{key}_err")
        if a is None or b is None or not a.ran or not b.ran:
            continue
        da, db = of_result(a), of_result(b)
        names = ("offset", "gain", "lag", "residual")
        pa, pb = da.parts_rms(), db.parts_rms()
        inc = db.rms**2 - da.rms**2
        share = [(y**2 - x**2) / inc * 100 if inc else math.nan for x, y in zip(pa, pb)]
        top = names[int(np.nanargmax(share))]
        out.append(f"{key}: RMS {da.rms * NM:.4g} -> {db.rms * NM:.4g} nm; terms [nm] exact -> err: "
                   + ", ".join(f"{n} {x * NM:.3g} -> {y * NM:.3g}" for n, x, y in zip(names, pa, pb))
                   + "; share of the increase in mean square: "
                   + ", ".join(f"{n} {v:+.0f} %" for n, v in zip(names, share)) + f": {top}")
        va, vb = _velocity_error(a) * UM, _velocity_error(b) * UM
        ma, mb = _du_sign_mismatch(a), _du_sign_mismatch(b)
        seen = vb > 1.1 * va and mb > ma + 1.0
        out.append(f"{key}: the paper's mechanism (velocity error -> du/dt): velocity error RMS {va:.3g} -> {vb:.3g} "
                   f"µm/s, du/dt sign mismatch {ma:.2g} -> {mb:.2g} %: "
                   + ("seen" if seen else "not what happens here (the velocity estimate and du/dt do not get worse; "
                      f"the {top} term carries the degradation)"))
    return out


def run_recorded(cfg: Config, scenario: Scenario, out: Path | None, name: str, every: int = 1,
                 augmented=None, errors=None, keep=None, finals=()) -> ScenarioResult:
    """:func:`run_scenario` recording ``<name>.rrd`` and ``.mcap`` into ``out`` (None: no recording);
    an exception on the way (Ctrl-C included) leaves them as ``<name>.interrupted.*``. The result
    keeps ``keep`` and ``finals`` (see run_scenario), the recordings every signal."""
    rec = None
    if out is not None:
        # only a recording run imports the writers (Rerun's SDK and pyarrow: ~60 MB, ~1 s of CPU)
        from ..io.recorder import ScenarioRecorder

        rec = ScenarioRecorder(out, cfg, name, every=every, log_start_ns=cfg.recording.log_start_ns)
    if rec is not None and keep is not None:
        # the recording closes with the Fig. 3 loop of the result
        keep, finals = tuple(keep) + LOOP_SIGNALS, tuple(finals) + LOOP_FINALS
    try:
        r = run_scenario(cfg, scenario, sink=rec, augmented=augmented, errors=errors, keep=keep, finals=finals)
        if rec is not None:
            rec.finish(_loop(r, cfg.reference.frequency_hz) if r.ran else None)
    except BaseException:
        if rec is not None:
            rec.abort()
        raise
    return r


def _loop(r: ScenarioResult, frequency_hz: float):
    """experiments.fig3.voltage_charge_loop of ``r`` (its last period), kept on the result."""
    return _memo(r, ("loop", frequency_hz), lambda: voltage_charge_loop(r, frequency_hz))


FIGURE_PERIODS = 2.0   # the time-series figure shows the last 2 scan periods (io/figures.time_series)


@dataclass
class Shown:
    """What the time-series figure (io/figures.time_series) reads of a result: the last periods of the
    reference, the position and the error [m] on their time grid [s], the RMS [m] and the status."""

    scenario: Scenario
    status: str
    rms: float
    t: np.ndarray
    rows: dict[str, np.ndarray]

    def signal(self, name: str) -> np.ndarray:
        return self.rows[name]


def shown(r: ScenarioResult, frequency_hz: float, periods: float = FIGURE_PERIODS) -> Shown:
    """The figure's rows of ``r``: one period more than it shows (it selects its window again on these
    rows, from the same last sample, so it draws the same samples as from the whole result)."""
    k = int(np.searchsorted(r.t, r.t[-1] - (periods + 1.0) / frequency_hz)) if r.ran and len(r.t) else len(r.t)
    rows = {n: r.signal(n)[k:].copy() for n in ("yr", "x1", "error")} if r.ran else {}
    return Shown(r.scenario, r.status, r.rms, r.t[k:].copy(), rows)


def digest(cfg: Config, r: ScenarioResult, study: bool = False) -> ScenarioResult:
    """``r`` without its log (ScenarioResult.slim), after computing every number the tables and figures
    read of it, with the functions that compute them from the log: the same numbers, and a long run's
    results are not all held until the end (each Table 4 result kept ~15 signals, 60 MB at a 10 s scan)."""
    for q in QUANTITIES.values():
        getattr(r, q[0])
    r.measured_mean
    if study:
        of_result(r)
        _du_sign_mismatch(r)
        _velocity_error(r)
    else:
        lab_columns(r)
        _centred_parts(r)
        clamp_counts(r)
        of_result(r, "error")
        of_result(r, "error_measured")
        if r.ran:
            _loop(r, cfg.reference.frequency_hz)
        _memo(r, "shown", lambda: shown(r, cfg.reference.frequency_hz))
    return r.slim()


def as_scenario(r: ScenarioResult, s: Scenario) -> ScenarioResult:
    """The digested result ``r`` reported as that of ``s``, a scenario with the same run inputs
    (runner.run_inputs): the same numbers, ``s``'s name and label (in the figure's row and the message)."""
    derived = dict(r.derived)
    if "shown" in derived:
        derived["shown"] = replace(derived["shown"], scenario=s)
    # run_scenario's messages name their scenario as "scenario '<name>' ..."
    message = r.message.replace(f"scenario '{r.scenario.name}'", f"scenario '{s.name}'", 1)
    return replace(r, scenario=s, message=message, derived=derived, finals=dict(r.finals or {}))


def render_time_series(cfg: Config, results: list[ScenarioResult], out: Path) -> dict[Path, bytes]:
    """The bytes of fig_time_series (PNG + SVG) of digested ``results``; nothing if none ran."""
    from ..io import figures as F

    fig = F.time_series_figure([r.derived["shown"] for r in results], periods=FIGURE_PERIODS,
                               frequency_hz=cfg.reference.frequency_hz)
    return {} if fig is None else F.render(fig, out / "fig_time_series.png")


def loop_result(results: list[ScenarioResult]) -> ScenarioResult | None:
    """The result Fig. 3 shows: ff's, else the first one."""
    return next((r for r in results if r.scenario.name == "ff"), results[0] if results else None)


def render_loop_figure(cfg: Config, r: ScenarioResult | None, out: Path) -> dict[Path, bytes]:
    """The bytes of fig3_loop (PNG + SVG) of the digested result ``r``; nothing if it did not run."""
    from ..io import figures as F

    if r is None or not r.ran:
        return {}
    fig = F.hysteresis_loop_figure(*_loop(r, cfg.reference.frequency_hz), label=r.scenario.label)
    return F.render(fig, out / "fig3_loop.png")


class InBackground:
    """``fn()`` in a daemon thread; :meth:`result` waits for it and returns its value or raises its error."""

    def __init__(self, fn: Callable[[], object], name: str):
        self._fn = fn
        self._value: object = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            self._value = self._fn()
        except BaseException as exc:  # noqa: BLE001 - raised in the caller's thread by result()
            self._error = exc

    def result(self):
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self._value


def run_table4(
    cfg: Config, out: Path, scenarios: Iterable[Scenario] = RUN, study: bool = True,
    progress: Callable[[str, ScenarioResult], None] | None = None,
    record: bool = True, record_every: int = 1, figures: bool = True,
) -> Table4Run:
    """Run the scenarios (and the section 9 study); write recordings, figures and tables to ``out``.

    Per Table 4 scenario: ``<name>.rrd`` and ``<name>.mcap`` (every ``record_every``-th
    sample; tables always use every sample). Then summary.csv/.md, parameter_error.*,
    fig_time_series.png/.svg and fig3_loop.png/.svg. Tables are written last, so an interrupted
    run never leaves a new table beside unfinished recordings. ``out`` is held for the run
    (io.outdir.RunFolder: OutputBusyError if another run holds it; manifest.json).
    """
    out = Path(out)
    from ..io.outdir import RunFolder

    # held for the whole run: a second run into ``out`` is refused before it writes (OutputBusyError)
    with RunFolder(out, config_hash=config_hash(cfg), config_name=cfg.name, version=__version__):
        return _run_table4(cfg, out, scenarios, study, progress, record, record_every, figures)


def _run_table4(cfg: Config, out: Path, scenarios: Iterable[Scenario], study: bool,
                progress: Callable[[str, ScenarioResult], None] | None, record: bool, record_every: int,
                figures: bool) -> Table4Run:
    errors = scenario_errors(cfg)   # one draw: every scenario sees the same noise
    trim_heap()   # what the draw's temporaries left mapped (~30 MB at a 10 s scan)
    results = []
    ran: dict[tuple, ScenarioResult] = {}   # runner.run_inputs -> the digested result of this run
    same_run: dict[str, str] = {}
    looping = None   # Fig. 3, drawn in the background once its result (ff's) is digested
    # results keep what the tables and figures read: a whole log per scenario is ~0.1 GB (3 s)
    for s in scenarios:
        key = run_inputs(cfg, s)
        if key in ran:
            # the same inputs, the same run bit for bit (iss_hc_preview where its preview is 0 samples):
            # run and recorded once, reported under both names; the manifest says which recording holds it
            r = as_scenario(ran[key], s)
            same_run[s.name] = ran[key].scenario.name
            if record:
                from ..io.outdir import note_same_run

                note_same_run(out, s.name, ran[key].scenario.name)
        else:
            # digested at once: no name holds the whole result while the next scenario runs
            r = digest(cfg, run_recorded(cfg, s, out if record else None, s.name, record_every, errors=errors,
                                         keep=TABLE_SIGNALS + CLAMP_SIGNALS, finals=FINALS))
            ran[key] = r
            trim_heap()   # the scenario's log and recording buffers, before the next one allocates its own
        results.append(r)
        if figures and looping is None and s.name == "ff":
            # matplotlib's import and Fig. 3 beside the next scenarios, not after them: the time-series
            # figure alone is left to draw beside the study (after it, the other core had been idle)
            looping = InBackground(lambda r=r: render_loop_figure(cfg, r, out), "piezorun-fig3")
        if progress:
            progress(s.name, r)
    if figures and looping is None:
        looping = InBackground(lambda: render_loop_figure(cfg, loop_result(results), out), "piezorun-fig3")
    # the figures are drawn while the study runs (its loops release the GIL: the drawing gets the other
    # core) and written after it, where they were written when drawn here; the time series after Fig. 3
    # (render's rc_context sets and restores global rcParams: two figures at once could mix them)
    drawing = InBackground(lambda: (looping.result(), render_time_series(cfg, results, out))[1],
                           "piezorun-figures") if figures else None
    study_res = []
    if study:
        # an interrupted study leaves the drawing thread (daemon) to end on its own: it writes nothing
        for s in parameter_error_study(cfg.experiment.parameter_error_study):
            r = digest(cfg, run_scenario(cfg, s, errors=errors, keep=STUDY_SIGNALS, finals=FINALS), study=True)
            study_res.append(r)
            if progress:
                progress(s.name, r)
    if drawing is not None:
        from ..io.figures import write

        write(drawing.result())
        write(looping.result())
    chk = checks(results, "true")
    md_cols = {"scenario": "scenario", "rms_nm": "RMS true [nm]", "rms_measured_nm": "RMS lab [nm]",
               "rms_measured_centred_nm": "lab centred [nm]", "measured_mean_nm": "lab window mean [nm]",
               "walk_share_nm": "bias walk in lab [nm]", "paper_rms_nm": "Table 4 [nm]", "ratio_to_paper": "true/paper",
               "measured_ratio_to_paper": "lab/paper", "alpha_hat_err_pct": "alpha err [%]",
               "beta_hat_err_pct": "beta err [%]", "gamma_hat_err_pct": "gamma err [%]",
               "kq_hat_err_pct": "K_q err [%]", "b0bar_hat_err_pct": "b0bar err [%]", "status": "status"}
    r_ = cfg.reference
    notes = [
        f"config `{cfg.name}`, seed {cfg.seed}; triangle {r_.amplitude * NM:g} nm amplitude around "
        f"{r_.offset * NM:g} nm at {r_.frequency_hz:g} Hz; sample rate {cfg.daq.sample_rate_hz:g} Hz",
        f"RMS over t >= {cfg.experiment.warmup:g} s after the reference starts (estimates start "
        f"{cfg.identification.initial_error * 100:+g} % off and are identified online); 'true' is the true "
        "stage position (the primary table); 'lab' the interferometer reading minus its mean over the quiet "
        "segment before the scan, minus y_r (no controller state in it); 'lab centred' the same with the "
        "window's mean (beside it) removed; 'bias walk in lab' the RMS of the interferometer's true bias "
        "change since the quiet segment, which the lab proxy carries and the stage did not do",
        f"summary.csv holds every number to {CSV_DIGITS} significant digits (RMS in nm, estimates in SI units; "
        "the digits beyond depend on the CPU); this table rounds to 4",
    ]
    walk = cfg.sensors.interferometer.bias_random_walk * NM
    for q, (_, what) in QUANTITIES.items():
        verdicts = chk if q == "true" else checks(results, q)
        notes.append(f"the paper's claims on {what}" + (" (these set the exit code):" if q == "true" else ":"))
        notes += claim_lines(results, q)
        if q != "true" and not all(ok for _, ok, _ in verdicts):
            notes.append(f"what the {'lab proxy' if q == 'lab' else 'centred lab proxy'} carries beside the true "
                         f"error, per scenario (the bias walk: sensors.interferometer.bias_random_walk = {walk:g} "
                         "nm/sqrt(s), assumed: a CALIBRATION):")
            notes += lab_causes(results, q)
    notes += iss_hc_budget(cfg, results)
    counts = {r.scenario.name: clamp_counts(r) for r in results if r.scenario.use_hc and r.ran}
    if counts:
        notes.append("the compensator's guards (hysteresis_compensation.qh_hat_step: snap of q_h_hat to its bound "
                     "when Y0 <= 0, clip of Y0 below 1), samples where they can act (Y0 <= 1e-9 / Y0 > 1 - 1e-12) "
                     "of the run: " + "; ".join(f"{k} {n0} / {n1} of {n}" for k, (n, n0, n1) in counts.items()))
    for q in ("true", "lab"):
        chk_pre = checks(results, q, preview=True)
        if chk_pre:
            notes.append("with the preview rows (not in the paper: the reference aimed ahead by the latency the "
                         f"loop does not anticipate, latency.md) in place of FF+HC and ISS+HC, on {QUANTITIES[q][1]}:")
            notes += claim_lines(results, q, preview=True) if q != "true" else [
                f"{'pass' if ok else 'fail'}: {name} ({detail})" for name, ok, detail in chk_pre]
    notes += [f"{r.scenario.name}: {r.message}" for r in results if r.status != "ok"]
    write_table(Records.from_dicts(summary_rows(cfg, results)), out / "summary.csv", out / "summary.md", md_columns=md_cols,
                title="Table 4: RMS tracking error", notes=notes)
    lat, lat_notes = latency_records(cfg, results)
    write_table(lat, out / "latency.csv", out / "latency.md", title="Latency budget and the error it explains",
                notes=lat_notes)
    if study_res:
        md = {"scenario": "scenario", "label": "label", "rms_nm": "RMS [nm]", "degradation": "vs exact",
              "du_sign_mismatch_pct": "du/dt sign mismatch [%]",
              "velocity_err_rms_um_per_s": "velocity error RMS [µm/s]", "offset_nm": "offset [nm]",
              "gain_err_pct": "gain err [%]", "gain_rms_nm": "gain term [nm]", "lag_us": "lag [µs]",
              "lag_rms_nm": "lag term [nm]", "residual_nm": "residual [nm]", "status": "status"}
        pct = cfg.experiment.parameter_error_study * 100
        note = [f"Section 9: every compensator/observer estimate {pct:+g} % off and frozen (no identification), "
                "against the same scenario with exact estimates",
                "error = offset + gain (y_r - mean) + lag term + residual, orthogonal over the window "
                "(section9.py: the squares of the four RMS terms add up to the total's); offset is the window "
                "mean, gain err on the centred reference:"]
        note += mechanism_notes(cfg, study_res)
        write_table(Records.from_dicts(study_rows(study_res)), out / "parameter_error.csv", out / "parameter_error.md", md_columns=md,
                    title="Section 9: parameter error study", notes=note)
    return Table4Run(results, study_res, chk, same_run)
