"""The Table 4 experiment: four scenarios, the section 9 study, and their summary tables."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from ..analysis.fig3 import LOOP_FINALS, LOOP_SIGNALS, voltage_charge_loop
from .. import __version__
from ..config import Config, config_hash
from ..io.tables import atomic_write, to_csv, to_markdown
from .runner import ScenarioResult, run_scenario, scenario_errors
from .scenarios import TABLE4, Scenario, parameter_error_study

UM = 1e6  # metres -> micrometres, for the human-facing tables only
PARAMS = (("alpha_hat", "alpha"), ("beta_hat", "beta"), ("gamma_hat", "gamma"), ("kq_hat", "K_q"), ("b0bar_hat", "b0bar"))
# what the tables and figures read of a result (its recording holds every signal): whole signals,
# and the estimates' final values
TABLE_SIGNALS = ("error", "error_measured", "yr", "x1") + LOOP_SIGNALS   # Figs. 4-8 and the Fig. 3 loop
STUDY_SIGNALS = ("error", "error_measured", "u", "du", "xh_x2", "x2")
FINALS = tuple(p for p, _ in PARAMS)


@dataclass
class Table4Run:
    results: list[ScenarioResult]
    study: list[ScenarioResult]
    checks: list[tuple[str, bool, str]]


def _pct(r: ScenarioResult, name: str) -> float:
    return (r.final(name) / r.truth[name] - 1.0) * 100.0 if r.status == "ok" else math.nan


def summary_rows(cfg: Config, results: Iterable[ScenarioResult]) -> tuple[list[str], list[list]]:
    cols = ["scenario", "label", "status", "rms_um", "rms_measured_um", "paper_rms_um", "ratio_to_paper"]
    cols += [f"{p}_err_pct" for p, _ in PARAMS]
    cols += ["alpha_hat_per_V", "beta_hat_C_per_V", "gamma_hat_C_per_V2", "kq_hat_C_per_V", "b0bar_hat_m_per_s2C"]
    cols += ["alpha_true_per_V", "beta_true_C_per_V", "gamma_true_C_per_V2", "kq_true_C_per_V", "b0bar_true_m_per_s2C"]
    cols += ["seed", "message"]
    rows = []
    for r in results:
        s = r.scenario
        paper = s.paper_rms
        row = [s.name, s.label, r.status, r.rms * UM, r.rms_measured * UM, paper * UM if paper else None,
               r.rms / paper if paper else None]
        row += [_pct(r, p) for p, _ in PARAMS]
        row += [r.final(p) for p, _ in PARAMS]
        row += [r.truth[p] for p, _ in PARAMS]
        row += [cfg.seed, r.message]
        rows.append(row)
    return cols, rows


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


def study_rows(results: list[ScenarioResult]) -> tuple[list[str], list[list]]:
    cols = ["scenario", "label", "status", "rms_um", "degradation", "du_sign_mismatch_pct", "velocity_err_rms_um_per_s"]
    exact = {r.scenario.name.replace("_exact", ""): r.rms for r in results if r.scenario.name.endswith("_exact")}
    rows = []
    for r in results:
        key = r.scenario.name.replace("_exact", "").replace("_err", "")
        ref = exact.get(key, math.nan)
        rows.append([r.scenario.name, r.scenario.label, r.status, r.rms * UM, r.rms / ref,
                     _du_sign_mismatch(r), _velocity_error(r) * UM])
    return cols, rows


def checks(results: list[ScenarioResult]) -> list[tuple[str, bool, str]]:
    """The paper's qualitative claims, evaluated on the simulated RMS values."""
    rms = {r.scenario.name: r.rms for r in results}
    out = []
    if not all(k in rms for k in ("ff", "ff_hc", "iss", "iss_hc")):
        return out
    ff, ffhc, iss, isshc = rms["ff"], rms["ff_hc"], rms["iss"], rms["iss_hc"]
    ok = all(math.isfinite(v) for v in (ff, ffhc, iss, isshc))
    out.append(("ordering FF > ISS > max(FF+HC, ISS+HC)", ok and ff > iss > max(ffhc, isshc),
                f"{ff * UM:.4g} > {iss * UM:.4g} > max({ffhc * UM:.4g}, {isshc * UM:.4g}) um"))
    out.append(("FF / (FF+HC) >= 10 (more than an order of magnitude)", ok and ff / ffhc >= 10, f"{ff / ffhc:.3g}"))
    out.append(("ISS+HC within 50 % of FF+HC", ok and abs(isshc / ffhc - 1) <= 0.5, f"{isshc / ffhc:.3g}"))
    for r in results:
        p = r.scenario.paper_rms
        if p:
            ratio = r.rms / p
            out.append((f"{r.scenario.name} within a factor 2 of Table 4", 0.5 <= ratio <= 2.0, f"{ratio:.3g}"))
    return out


def run_recorded(cfg: Config, scenario: Scenario, out: Path | None, name: str, every: int = 1,
                 augmented=None, errors=None, keep=None, finals=()) -> ScenarioResult:
    """:func:`run_scenario` recording ``<name>.rrd`` and ``.mcap`` into ``out`` (None: no recording);
    an exception on the way (Ctrl-C included) leaves them as ``<name>.interrupted.*``. The result
    keeps ``keep`` and ``finals`` (see run_scenario), the recordings every signal."""
    from ..io.recorder import ScenarioRecorder

    rec = ScenarioRecorder(out, cfg, name, every=every) if out is not None else None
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
    cfg: Config, out: Path, scenarios: Iterable[Scenario] = TABLE4, study: bool = True,
    progress: Callable[[str, ScenarioResult], None] | None = None,
    record: bool = True, record_every: int = 1, figures: bool = True,
) -> Table4Run:
    """Run the scenarios (and the section 9 study); write recordings, figures and tables to ``out``.

    Per Table 4 scenario: ``<name>.rrd`` and ``<name>.mcap`` (every ``record_every``-th
    sample; tables always use every sample). Then summary.csv/.md, parameter_error.*,
    fig_time_series.png and fig3_loop.png. Tables are written last, so an interrupted
    run never leaves a new table beside unfinished recordings.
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
    cols, rows = summary_rows(cfg, results)
    atomic_write(out / "summary.csv", to_csv(cols, rows))
    md_cols = ["scenario", "RMS sim [um]", "RMS measured [um]", "Table 4 [um]", "sim/paper",
               "alpha err [%]", "beta err [%]", "gamma err [%]", "K_q err [%]", "b0bar err [%]", "status"]
    md_rows = [[r[0], r[3], r[4], r[5], r[6], r[7], r[8], r[9], r[10], r[11], r[2]] for r in rows]
    r_ = cfg.reference
    notes = [
        f"config `{cfg.name}`, seed {cfg.seed}; triangle {r_.amplitude * UM:g} um amplitude around "
        f"{r_.offset * UM:g} um at {r_.frequency_hz:g} Hz; sample rate {cfg.daq.sample_rate_hz:g} Hz",
        f"RMS over t >= {cfg.experiment.warmup:g} s after the reference starts (estimates start "
        f"{cfg.identification.initial_error * 100:+g} % off and are identified online); 'sim' is the true "
        "stage position, 'measured' the interferometer minus the observer's bias estimate",
    ]
    notes += [f"{'PASS' if ok else 'FAIL'}: {name} ({detail})" for name, ok, detail in chk]
    notes += [f"{r.scenario.name}: {r.message}" for r in results if r.status != "ok"]
    atomic_write(out / "summary.md", to_markdown(md_cols, md_rows, "Table 4: RMS tracking error", notes))
    if study_res:
        cols, rows = study_rows(study_res)
        atomic_write(out / "parameter_error.csv", to_csv(cols, rows))
        md = ["scenario", "label", "RMS [um]", "vs exact", "du/dt sign mismatch [%]", "velocity error RMS [um/s]", "status"]
        mrows = [[r[0], r[1], r[3], r[4], r[5], r[6], r[2]] for r in rows]
        pct = cfg.experiment.parameter_error_study * 100
        note = [f"Section 9: every compensator/observer estimate {pct:+g} % off and frozen (no identification), "
                "against the same scenario with exact estimates"]
        atomic_write(out / "parameter_error.md", to_markdown(md, mrows, "Section 9: parameter error study", note))
    return Table4Run(results, study_res, chk)
