"""The Table 4 experiment: four scenarios, the section 9 study, and their summary tables."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import pandas as pd

from .fig3 import LOOP_FINALS, LOOP_SIGNALS, voltage_charge_loop
from .. import __version__
from ..config import Config, config_hash
from ..io.tables import write_table
from .runner import ScenarioResult, run_scenario, scenario_errors
from .latency import budget, preview, scan_speed
from .scenarios import PREVIEW_OF, RUN, TABLE4, Scenario, parameter_error_study
from .section9 import of_result

NM = 1e9  # metres -> nanometres: the tables' unit for positions and errors (as the figures and viewer)
UM = 1e6  # metres -> micrometres, for velocities [µm/s]
PARAMS = (("alpha_hat", "alpha"), ("beta_hat", "beta"), ("gamma_hat", "gamma"), ("kq_hat", "K_q"), ("b0bar_hat", "b0bar"))
# what the tables and figures read of a result (its recording holds every signal): whole signals,
# and the estimates' final values
TABLE_SIGNALS = ("error", "error_measured", "yr", "dyr", "x1") + LOOP_SIGNALS   # Figs. 4-8 and the Fig. 3 loop
STUDY_SIGNALS = ("error", "error_measured", "u", "du", "xh_x2", "x2", "yr", "dyr")
FINALS = tuple(p for p, _ in PARAMS)


@dataclass
class Table4Run:
    results: list[ScenarioResult]
    study: list[ScenarioResult]
    checks: list[tuple[str, bool, str]]


def _pct(r: ScenarioResult, name: str) -> float:
    return (r.final(name) / r.truth[name] - 1.0) * 100.0 if r.status == "ok" else math.nan


def summary_table(cfg: Config, results: Iterable[ScenarioResult]) -> pd.DataFrame:
    """One row per scenario: RMS [nm] (true position and measured), Table 4's value, estimate
    errors [%], final and true estimates [SI]."""
    rows = []
    for r in results:
        s = r.scenario
        paper = s.paper_rms
        row = {"scenario": s.name, "label": s.label, "status": r.status, "rms_nm": r.rms * NM,
               "rms_measured_nm": r.rms_measured * NM, "paper_rms_nm": paper * NM if paper else math.nan,
               "ratio_to_paper": r.rms / paper if paper else math.nan,
               "measured_ratio_to_paper": r.rms_measured / paper if paper else math.nan}
        row.update({f"{p}_err_pct": _pct(r, p) for p, _ in PARAMS})
        row.update({f"{p}_{u}": r.final(p) for (p, _), u in zip(PARAMS, _SI_UNITS)})
        row.update({f"{p.replace('_hat', '_true')}_{u}": r.truth[p] for (p, _), u in zip(PARAMS, _SI_UNITS)})
        row.update({"seed": cfg.seed, "message": r.message})
        rows.append(row)
    return pd.DataFrame(rows)


_SI_UNITS = ("per_V", "C_per_V", "C_per_V2", "C_per_V", "m_per_s2C")   # column suffixes of PARAMS


def _du_sign_mismatch(r: ScenarioResult) -> float:
    """Percentage of window samples where sign(du/dt estimate) disagrees with the increment of u."""
    if r.status != "ok":
        return math.nan
    u = r.signal("u")
    du = r.signal("du")
    inc = np.diff(u)
    w = r.window[1:]
    bad = np.sign(du[1:][w]) != np.sign(inc[w])
    return float(np.mean(bad) * 100.0)


def _velocity_error(r: ScenarioResult) -> float:
    if r.status != "ok":
        return math.nan
    e = (r.signal("xh_x2") - r.signal("x2"))[r.window]
    return float(np.sqrt(np.mean(e**2)))


def study_table(results: list[ScenarioResult]) -> pd.DataFrame:
    """Section 9: RMS [nm], degradation against exact estimates, du/dt sign mismatch [%], velocity
    error RMS [µm/s], and the error's decomposition (section9.py): offset [nm], gain error [%],
    lag [µs], residual [nm]."""
    exact = {r.scenario.name.replace("_exact", ""): r.rms for r in results if r.scenario.name.endswith("_exact")}
    rows = []
    for r in results:
        key = r.scenario.name.replace("_exact", "").replace("_err", "")
        ref = exact.get(key, math.nan)
        d = of_result(r)
        rows.append({"scenario": r.scenario.name, "label": r.scenario.label, "status": r.status,
                     "rms_nm": r.rms * NM, "degradation": r.rms / ref,
                     "du_sign_mismatch_pct": _du_sign_mismatch(r), "velocity_err_rms_um_per_s": _velocity_error(r) * UM,
                     "offset_nm": d.offset * NM, "gain_err_pct": d.gain * 100, "lag_us": d.lag * UM,
                     "residual_nm": d.residual_rms * NM})
    return pd.DataFrame(rows)


def claims(rms: dict[str, float], preview: bool = False) -> list[tuple[str, bool, str]]:
    """The paper's qualitative claims on RMS errors [m] by scenario name; ``preview``: with the
    *_preview rows in place of FF+HC and ISS+HC (compared with their Table 4 rows). Empty if a
    scenario is missing."""
    hc = {"ff_hc": "ff_hc", "iss_hc": "iss_hc"}
    if preview:
        hc = {PREVIEW_OF[p]: p for p in PREVIEW_OF}
    names = {"ff": "ff", "iss": "iss", **hc}
    if not all(n in rms for n in names.values()):
        return []
    ff, ffhc, iss, isshc = (rms[names[k]] for k in ("ff", "ff_hc", "iss", "iss_hc"))
    ok = all(math.isfinite(v) for v in (ff, ffhc, iss, isshc))
    a, b = ("FF+HC", "ISS+HC") if not preview else ("FF+HC preview", "ISS+HC preview")
    out = [(f"ordering FF > ISS > max({a}, {b})", ok and ff > iss > max(ffhc, isshc),
            f"{ff * NM:.4g} > {iss * NM:.4g} > max({ffhc * NM:.4g}, {isshc * NM:.4g}) nm"),
           (f"FF / ({a}) >= 10 (more than an order of magnitude)", ok and ff / ffhc >= 10, f"{ff / ffhc:.3g}"),
           (f"{b} within 50 % of {a}", ok and abs(isshc / ffhc - 1) <= 0.5, f"{isshc / ffhc:.3g}")]
    for s in TABLE4:
        name = names[s.name]
        ratio = rms[name] / s.paper_rms
        row = "" if name == s.name else f" ({s.name} row)"
        out.append((f"{name} within a factor 2 of Table 4{row}", bool(0.5 <= ratio <= 2.0), f"{ratio:.3g}"))
    return out


def checks(results: list[ScenarioResult], measured: bool = True, preview: bool = False) -> list[tuple[str, bool, str]]:
    """The paper's qualitative claims (:func:`claims`), on the measured position (interferometer minus
    the observer's bias estimate: all the paper could measure) or, ``measured`` False, on the true position."""
    return claims({r.scenario.name: (r.rms_measured if measured else r.rms) for r in results}, preview)


def latency_table(cfg: Config, results: Iterable[ScenarioResult]) -> tuple[pd.DataFrame, list[str]]:
    """Per scenario: the latency budget (experiments/latency.py) and the section 9 decomposition of
    its true and measured error: how much of the RMS the budget's lag and the static-gain error explain."""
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
    return pd.DataFrame(rows, columns=cols), notes


def mechanism_notes(cfg: Config, study: list[ScenarioResult]) -> list[str]:
    """Which term of the decomposition the parameter error moves, per scenario pair (exact, err)."""
    by = {r.scenario.name: r for r in study}
    r_ = cfg.reference
    yr_rms = math.sqrt(r_.offset**2 + r_.amplitude**2 / 3.0)   # RMS of y_r on the triangle
    out = []
    for key in ("ff_hc", "iss_hc"):
        a, b = by.get(f"{key}_exact"), by.get(f"{key}_err")
        if a is None or b is None or a.status != "ok" or b.status != "ok":
            continue
        da, db = of_result(a), of_result(b)
        parts = {"offset": abs(db.offset - da.offset), "static gain": abs(db.gain - da.gain) * yr_rms,
                 "lag (velocity / du/dt sign)": abs(db.lag - da.lag) * scan_speed(cfg),
                 "residual": math.sqrt(abs(db.residual_rms**2 - da.residual_rms**2))}
        top = max(parts, key=parts.get)
        out.append(f"{key}: RMS {da.rms * 1e9:.3g} -> {db.rms * 1e9:.3g} nm; change by term [nm]: "
                   + ", ".join(f"{k} {v * 1e9:.3g}" for k, v in parts.items()) + f": {top}")
    return out


def run_recorded(cfg: Config, scenario: Scenario, out: Path | None, name: str, every: int = 1,
                 augmented=None, errors=None, keep=None, finals=()) -> ScenarioResult:
    """:func:`run_scenario` recording ``<name>.rrd`` and ``.mcap`` into ``out`` (None: no recording);
    an exception on the way (Ctrl-C included) leaves them as ``<name>.interrupted.*``. The result
    keeps ``keep`` and ``finals`` (see run_scenario), the recordings every signal."""
    from ..io.recorder import ScenarioRecorder

    rec = (ScenarioRecorder(out, cfg, name, every=every, log_start_ns=cfg.recording.log_start_ns)
           if out is not None else None)
    if rec is not None and keep is not None:
        # the recording closes with the Fig. 3 loop of the result
        keep, finals = tuple(keep) + LOOP_SIGNALS, tuple(finals) + LOOP_FINALS
    try:
        r = run_scenario(cfg, scenario, sink=rec, augmented=augmented, errors=errors, keep=keep, finals=finals)
        if rec is not None:
            rec.finish(voltage_charge_loop(r, cfg.reference.frequency_hz) if r.status == "ok" else None)
    except BaseException:
        if rec is not None:
            rec.abort()
        raise
    return r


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
    results = []
    # results keep what the tables and figures read: a whole log per scenario is ~0.1 GB (3 s)
    for s in scenarios:
        r = run_recorded(cfg, s, out if record else None, s.name, record_every, errors=errors,
                         keep=TABLE_SIGNALS, finals=FINALS)
        results.append(r)
        if progress:
            progress(s.name, r)
    study_res = []
    if study:
        for s in parameter_error_study(cfg.experiment.parameter_error_study):
            r = run_scenario(cfg, s, errors=errors, keep=STUDY_SIGNALS, finals=FINALS)
            study_res.append(r)
            if progress:
                progress(s.name, r)
    if figures:
        from ..io.figures import hysteresis_loop, time_series

        time_series(results, out / "fig_time_series.png", frequency_hz=cfg.reference.frequency_hz)
        ff = next((r for r in results if r.scenario.name == "ff"), results[0] if results else None)
        if ff is not None and ff.status == "ok":
            hysteresis_loop(*voltage_charge_loop(ff, cfg.reference.frequency_hz), out / "fig3_loop.png",
                            label=ff.scenario.label)
    chk = checks(results)
    chk_true = checks(results, measured=False)
    md_cols = {"scenario": "scenario", "rms_nm": "RMS sim [nm]", "rms_measured_nm": "RMS measured [nm]",
               "paper_rms_nm": "Table 4 [nm]", "ratio_to_paper": "sim/paper",
               "measured_ratio_to_paper": "measured/paper", "alpha_hat_err_pct": "alpha err [%]",
               "beta_hat_err_pct": "beta err [%]", "gamma_hat_err_pct": "gamma err [%]",
               "kq_hat_err_pct": "K_q err [%]", "b0bar_hat_err_pct": "b0bar err [%]", "status": "status"}
    r_ = cfg.reference
    notes = [
        f"config `{cfg.name}`, seed {cfg.seed}; triangle {r_.amplitude * NM:g} nm amplitude around "
        f"{r_.offset * NM:g} nm at {r_.frequency_hz:g} Hz; sample rate {cfg.daq.sample_rate_hz:g} Hz",
        f"RMS over t >= {cfg.experiment.warmup:g} s after the reference starts (estimates start "
        f"{cfg.identification.initial_error * 100:+g} % off and are identified online); 'sim' is the true "
        "stage position, 'measured' the interferometer minus the observer's bias estimate",
        "summary.csv holds every number at full precision (RMS in nm, estimates in SI units); this table "
        "rounds to 4 significant digits",
    ]
    notes.append("the paper's claims on the measured position (what the paper could measure):")
    notes += [f"{'PASS' if ok else 'FAIL'}: {name} ({detail})" for name, ok, detail in chk]
    notes.append("the same on the true stage position (not measurable in the paper's experiment):")
    notes += [f"{'pass' if ok else 'fail'}: {name} ({detail})" for name, ok, detail in chk_true]
    chk_pre = checks(results, preview=True)
    if chk_pre:
        notes.append("with the preview rows (not in the paper: the reference aimed ahead by the latency the "
                     "loop does not anticipate, latency.md) in place of FF+HC and ISS+HC, measured position:")
        notes += [f"{'PASS' if ok else 'FAIL'}: {name} ({detail})" for name, ok, detail in chk_pre]
    notes += [f"{r.scenario.name}: {r.message}" for r in results if r.status != "ok"]
    write_table(summary_table(cfg, results), out / "summary.csv", out / "summary.md", md_columns=md_cols,
                title="Table 4: RMS tracking error", notes=notes)
    lat, lat_notes = latency_table(cfg, results)
    write_table(lat, out / "latency.csv", out / "latency.md", title="Latency budget and the error it explains",
                notes=lat_notes)
    if study_res:
        md = {"scenario": "scenario", "label": "label", "rms_nm": "RMS [nm]", "degradation": "vs exact",
              "du_sign_mismatch_pct": "du/dt sign mismatch [%]",
              "velocity_err_rms_um_per_s": "velocity error RMS [µm/s]", "offset_nm": "offset [nm]",
              "gain_err_pct": "gain err [%]", "lag_us": "lag [µs]", "residual_nm": "residual [nm]", "status": "status"}
        pct = cfg.experiment.parameter_error_study * 100
        note = [f"Section 9: every compensator/observer estimate {pct:+g} % off and frozen (no identification), "
                "against the same scenario with exact estimates",
                "error = offset + gain y_r - lag dy_r/dt + residual, least squares over the window "
                "(section9.py); the mechanism is the term that grows most (RMS of its change):"]
        note += mechanism_notes(cfg, study_res)
        write_table(study_table(study_res), out / "parameter_error.csv", out / "parameter_error.md", md_columns=md,
                    title="Section 9: parameter error study", notes=note)
    return Table4Run(results, study_res, chk)
