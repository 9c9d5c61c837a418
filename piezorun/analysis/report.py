"""Diagnosis outputs: diagnosis.json (strict JSON), report.md, PNG plots and a Rerun recording.

Plots (positions in µm, misfits in nm so that a 0.3 µm misfit on a 20 µm signal shows):
``measured_vs_model.png`` (measured and model x [µm] over time, residual before/after [nm] below),
``residual_time.png``, ``residual_spectrum.png``, ``x_vs_u.png`` (measured, model before, model after
[µm] against u, and the residuals [nm] against u) and ``residual_phase.png`` (residual [nm] against the
drive's phase: the input's period when it repeats, else its strongest frequency).

Long records are drawn from their min/max envelope (at most ``PLOT_POINTS`` per line; the x-vs-u
plots from every k-th sample, at most ``PLOT_POINTS``) and the recording is decimated for the viewer
the same way (``VIEWER_ROWS`` rows, the min and max of each block) unless ``full_rate``; report.md
says which. Residuals of long records are formed chunk by chunk (``CHUNK`` samples), and their
spectrum is the length-weighted mean of the chunks' Welch spectra.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import residual as rs

NM = 1e9
UM = 1e6
PLOT_POINTS = 20000
VIEWER_ROWS = 200_000
PHASE_BINS = 36
LOOP_LINE_STEP = 10   # x vs u: samples drawn every step-th joined by lines up to this step


@dataclass
class DiagnosisArrays:
    """What the plots and the recording show, SI: t [s], u [V], x [m], the nominal and chosen models [m]."""

    t: np.ndarray
    u: np.ndarray
    x: np.ndarray
    model_before: np.ndarray
    model_after: np.ndarray
    valid: np.ndarray
    effect: str
    fs: float
    key: str


def arrays_of(result: dict) -> DiagnosisArrays:
    """The arrays of a diagnosis result (its private ``_fits``: problem, nominal and chosen fits)."""
    f = result["_fits"]
    pb, nom, ch = f["problem"], f["nominal"], f["chosen"]
    name = " + ".join(getattr(ch, "effects", None) or [ch.effect])   # every chosen effect, not the last only
    if "record" in f:   # a long record: fitted on a subset, evaluated on all of it
        run = f["record"]
        return DiagnosisArrays(run.t, run.u, run.x, f["model_before"], f["model_after"], f["valid"], name,
                               1.0 / run.T, str(run.path))
    run = pb.run
    valid = getattr(pb, "valid", None)
    if valid is None:
        valid = np.ones(len(run.t), bool)
    return DiagnosisArrays(run.t, run.u, pb.x, nom.model, ch.model, valid, name, 1.0 / run.T, str(run.path))


# ----- strict JSON -----

def _plain(v):
    """JSON-ready value: numpy scalars/arrays to Python, non-finite floats to None (strict JSON)."""
    if hasattr(v, "as_dict"):
        return _plain(v.as_dict())
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return [_plain(x) for x in v.tolist()]
    if isinstance(v, (np.bool_, bool)):
        return bool(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return v if math.isfinite(v) else None
    if isinstance(v, Path):
        return str(v)
    return v


def to_json(result: dict) -> str:
    """diagnosis.json text: the result without its private keys, strict (no NaN/inf: they become null)."""
    clean = {k: v for k, v in result.items() if not str(k).startswith("_")}
    return json.dumps(_plain(clean), indent=2, allow_nan=False) + "\n"


# ----- decimation -----

def envelope(n: int, rows: int) -> tuple[np.ndarray, int]:
    """(sample indices, block length m): every sample when n <= rows, else for each block of m samples
    the index of its first sample twice (min and max go there)."""
    if n <= rows:
        return np.arange(n), 1
    m = int(math.ceil(n / (rows // 2)))
    starts = np.arange(0, n, m)
    return np.repeat(starts, 2), m


def envelope_values(v: np.ndarray, m: int) -> np.ndarray:
    """Min and max of each block of m samples, interleaved (v itself when m = 1)."""
    v = np.asarray(v)
    if m == 1:
        return v
    n = len(v)
    full = (n // m) * m
    blocks = v[:full].reshape(-1, m)
    lo, hi = blocks.min(axis=1), blocks.max(axis=1)
    if full < n:
        lo, hi = np.r_[lo, v[full:].min()], np.r_[hi, v[full:].max()]
    return np.stack([lo, hi], axis=1).ravel()


CHUNK = 1 << 21   # samples per chunk of the residuals drawn from a long record (no full-length temporaries)


def _chunks(n: int, m: int = 1) -> list[tuple[int, int]]:
    """[start, stop) chunks of about CHUNK samples, each a whole number of blocks of m samples."""
    size = max(m, (CHUNK // m) * m)
    return [(s, min(n, s + size)) for s in range(0, n, size)]


def residual_envelope(model: np.ndarray, x: np.ndarray, m: int) -> np.ndarray:
    """:func:`envelope_values` of model - x, chunk by chunk."""
    return np.concatenate([envelope_values(model[s:e] - x[s:e], m) for s, e in _chunks(len(x), m)])


def residual_means(model: np.ndarray, x: np.ndarray, m: int) -> np.ndarray:
    """Block means (m samples) of model - x, chunk by chunk (residual.decimate_mean)."""
    return np.concatenate([rs.decimate_mean(model[s:e] - x[s:e], m) for s, e in _chunks(len(x), m)])


def residual_spectrum(model: np.ndarray, x: np.ndarray, valid: np.ndarray, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """Welch PSD [m^2/Hz] of the validation samples of model - x (residual.spectrum); a long record's
    as the length-weighted mean of the Welch PSDs of its chunks (the same segment length)."""
    parts = _chunks(len(x))
    if len(parts) == 1:
        return rs.spectrum((model - x)[valid], fs)
    acc, total, f = None, 0, None
    for s, e in parts:
        r = (model[s:e] - x[s:e])[valid[s:e]]
        if len(r) < 2:
            continue
        f_, p = rs.spectrum(r, fs)
        if f is not None and len(f_) != len(f):
            continue      # a short last chunk with a shorter segment length
        f, acc, total = f_, (p * len(r) if acc is None else acc + p * len(r)), total + len(r)
    return f, acc / total


# ----- plots -----

def drive_phase(u: np.ndarray, fs: float, points: int = 1 << 20) -> tuple[np.ndarray, int, str]:
    """(phase of the drive in [0, 1) per block of m samples, m, what it refers to).

    The input's period when it repeats (analysis/noise.py); else the instantaneous phase of u about
    its mean (angle of the analytic signal, scipy.signal.hilbert), which follows each segment's own
    cycle (a 5 Hz and a 20 Hz triangle both run 0-360 deg per cycle). Long records: on block means of
    m samples (about ``points`` of them), the period found in the first ``CHUNK`` samples."""
    from scipy.signal import hilbert

    from .noise import input_period

    n = len(u)
    m = max(1, n // points)
    # a long record: the period as its first CHUNK samples show it (input_period holds a few
    # copies of what it is given)
    P = input_period(u if n <= CHUNK else u[:CHUNK])
    if P is not None:
        k = np.arange(0, (n // m) * m, m) + 0.5 * (m - 1)
        return np.mod(k, P) / P, m, f"phase in the input's period ({P / fs:.4g} s)"
    w = rs.decimate_mean(np.asarray(u, dtype=np.float64), m)
    # the analytic signal of cos(wt) has angle wt: a cycle's minimum (angle pi) is put at 0
    phase = np.mod(np.angle(hilbert(w - w.mean())) / (2 * np.pi) + 0.5, 1.0)
    return phase, m, "instantaneous phase of u (analytic signal), 0 deg at each cycle's minimum"


def figures(a: DiagnosisArrays, noise_sigma: float | None = None) -> dict[str, object]:
    """The report's matplotlib figures by file name (not saved)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # residuals model - x are formed chunk by chunk where they are drawn (a long record: no
    # full-length temporaries); r0, r1 stand for the models they are the residuals of
    r0, r1 = a.model_before, a.model_after
    idx, m = envelope(len(a.t), PLOT_POINTS)
    tt = a.t[idx]
    env = lambda v: envelope_values(v, m)  # noqa: E731
    renv = lambda model: residual_envelope(model, a.x, m)  # noqa: E731
    after = f"after ({a.effect})"
    # with nothing chosen (none / unexplained) the "after" model is the nominal one: drawn once
    same = a.model_after is a.model_before or np.array_equal(a.model_after, a.model_before)
    pairs = ((r0, "before (nominal)", "tab:red"),) + (() if same else ((r1, after, "tab:green"),))
    figs = {}

    fig, ax = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    ax[0].plot(tt, env(a.x) * UM, lw=0.6, label="measured")
    ax[0].plot(tt, env(a.model_after) * UM, lw=0.6, ls="--", label=f"model ({a.effect})")
    ax[0].set_ylabel("displacement x [µm]")
    ax[0].legend(fontsize=8)
    for r, lab, c in pairs:
        ax[1].plot(tt, renv(r) * NM, lw=0.5, color=c, label=f"residual {lab}")
    ax[1].set_ylabel("model - measured [nm]")
    ax[1].set_xlabel("time t [s]")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    figs["measured_vs_model.png"] = fig

    fig, ax = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    ax[0].plot(tt, renv(r0) * NM, lw=0.5, label="nominal model")
    ax[0].set_ylabel("residual [nm]")
    ax[0].legend(fontsize=8)
    ax[1].plot(tt, renv(r1) * NM, lw=0.5, color="tab:green", label=f"augmented: {a.effect}")
    ax[1].set_ylabel("residual [nm]")
    ax[1].set_xlabel("time t [s]")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    figs["residual_time.png"] = fig

    fig, ax = plt.subplots(figsize=(8, 4))
    for r, lab, c in pairs:
        fr, p = residual_spectrum(r, a.x, a.valid, a.fs)
        ax.loglog(fr[1:], np.sqrt(p[1:]) * NM, lw=0.8, color=c, label=lab)
    if noise_sigma:
        ax.axhline(noise_sigma * NM / math.sqrt(a.fs / 2), color="k", ls="--", lw=0.8,
                   label="noise floor (white equivalent)")
    ax.set_xlabel("frequency f [Hz]")
    ax.set_ylabel("residual ASD [nm/sqrt(Hz)]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    figs["residual_spectrum.png"] = fig

    step = max(1, len(a.u) // PLOT_POINTS)
    # one sample in each block of step, at a golden-ratio offset within it: a plain stride can be
    # commensurate with the drive's period and show a few voltages only
    k = np.arange(len(a.u) // step)
    sel = k * step + np.floor(np.mod(k * 0.6180339887498949, 1.0) * step).astype(np.int64)
    pick = lambda v: np.asarray(v[sel], dtype=np.float64)  # noqa: E731
    uu = pick(a.u)
    # every step-th sample: joined by lines while they follow the loop (step <= LOOP_LINE_STEP),
    # else as dots (lines between far-apart points would cross the loop, and cost the renderer GBs)
    line = step <= LOOP_LINE_STEP
    sty = lambda ls: dict(lw=0.6, ls=ls) if line else dict(ls="none", marker=".", ms=1)  # noqa: E731
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    ax[0].plot(uu, pick(a.x) * UM, label="measured", **sty("-"))
    ax[0].plot(uu, pick(a.model_before) * UM, label="model before (nominal)", **sty(":"))
    if not same:
        ax[0].plot(uu, pick(a.model_after) * UM, label=f"model {after}", **sty("--"))
    ax[0].set_xlabel("actuator voltage u [V]")
    ax[0].set_ylabel("displacement x [µm]")
    ax[0].legend(fontsize=8)
    for r, lab, c in pairs:
        ax[1].plot(uu, (pick(r) - pick(a.x)) * NM, ".", ms=1, color=c, label=lab)
    ax[1].set_xlabel("actuator voltage u [V]")
    ax[1].set_ylabel("model - measured [nm]")
    ax[1].legend(fontsize=8, markerscale=8)
    fig.tight_layout()
    figs["x_vs_u.png"] = fig

    phase, pm, what = drive_phase(a.u, a.fs)
    fig, ax = plt.subplots(figsize=(8, 4))
    edges = np.linspace(0.0, 1.0, PHASE_BINS + 1)
    which = np.minimum((phase * PHASE_BINS).astype(int), PHASE_BINS - 1)
    count = np.bincount(which, minlength=PHASE_BINS)
    pstep = max(1, len(phase) // PLOT_POINTS)
    for r, lab, c in pairs:
        rb = residual_means(r, a.x, pm)[: len(phase)]
        ax.plot(phase[::pstep] * 360, rb[::pstep] * NM, ".", ms=1, color=c, alpha=0.3)
        mean = np.bincount(which, weights=rb, minlength=PHASE_BINS) / np.maximum(count, 1)
        ax.plot(0.5 * (edges[1:] + edges[:-1]) * 360, mean * NM, "-", lw=1.5, color=c, label=f"{lab}: mean per bin")
    ax.set_xlabel(f"drive phase [deg] ({what})")
    ax.set_ylabel("model - measured [nm]")
    ax.set_xlim(0, 360)
    ax.legend(fontsize=8)
    fig.tight_layout()
    figs["residual_phase.png"] = fig
    return figs


def plots(a: DiagnosisArrays, out: Path, noise_sigma: float | None = None) -> list[str]:
    """Write the report's PNG plots into ``out``; their file names."""
    from ..io.figures import save_figure

    names = []
    for name, fig in figures(a, noise_sigma).items():
        save_figure(fig, out / name, dpi=110, svg=False)
        names.append(name)
    return names


def recording(a: DiagnosisArrays, out: Path, *, full_rate: bool = False) -> Path:
    """diagnosis.rrd; decimated to ``VIEWER_ROWS`` rows (block min/max) unless ``full_rate``."""
    n = len(a.t)
    idx, m = envelope(n, n if full_rate else VIEWER_ROWS)
    env = lambda v: envelope_values(v, m)  # noqa: E731
    t = a.t if m == 1 else a.t[idx]       # full rate: the grid itself (a long record's is computed per chunk)
    fr, pb = residual_spectrum(a.model_before, a.x, a.valid, a.fs)
    _, pa = residual_spectrum(a.model_after, a.x, a.valid, a.fs)
    props = {"samples": str(n), "rows": str(len(idx)),
             "decimation": "none (full rate)" if m == 1 else f"min and max of each block of {m} samples"}
    from ..io.rerun_writer import write_diagnosis

    return write_diagnosis(out / "diagnosis.rrd", t=t, x=env(a.x), u=env(a.u),
                            model_nominal=env(a.model_before), model_augmented=env(a.model_after), effect=a.effect,
                            validation=env(a.valid), frequency=fr, asd_before=np.sqrt(pb),
                            asd_after=np.sqrt(pa), key=a.key, properties=props)


# ----- report.md -----

def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.6g}" if math.isfinite(v) else "-"
    if isinstance(v, dict):
        return ", ".join(f"{k} {_fmt(x)}" for k, x in v.items())
    return str(v)


def _noise_lines(result: dict) -> list[str]:
    noise = result.get("noise")
    if hasattr(noise, "as_dict"):
        noise = noise.as_dict()
    if isinstance(noise, dict) and noise.get("method"):
        return [f"- noise floor estimator: `{noise['method']}`: {noise.get('detail', '')}"]
    if "noise_method" in result:
        return [f"- noise floor estimator: `{result['noise_method']}`"]
    return []


def _at_bound_lines(result: dict) -> list[str]:
    ab = result.get("at_bound")
    if ab is None:
        return []
    if not ab:
        return ["", "No parameter ended within 1 % of a bound of its search."]
    lines = ["", "## Parameters at a bound (not identified: the search ended at its limit)", ""]
    items = ab.items() if isinstance(ab, dict) else ((k, None) for k in ab)
    for k, v in items:
        lines.append(f"- {k}" + (f": {_fmt(v)}" if v is not None else ""))
    return lines


def _rejected_lines(result: dict) -> list[str]:
    rej = result.get("rejected")
    if not rej:
        return []
    lines = ["", "## Rejected candidates", ""]
    items = rej.items() if isinstance(rej, dict) else ((str(r), None) for r in rej)
    for k, v in items:
        lines.append(f"- `{k}`" + (f": {_fmt(v)}" if v is not None else ""))
    return lines


def _description_lines(result: dict) -> list[str]:
    d = result.get("residual_description")
    if not isinstance(d, dict):
        return []
    lines = ["", "## Where the residual lives", "", d.get("summary", "") + ".", ""]
    bands = d.get("coherent_bands") or []
    if bands:
        lines += ["| band [Hz] | max squared coherence with u | share of residual power |", "|---|---|---|"]
        lines += [f"| {b['f_lo_hz']:.4g}-{b['f_hi_hz']:.4g} | {b['coherence_max']:.3f} | "
                  f"{100 * b['residual_power_share']:.1f} % |" for b in bands]
        lines.append("")
    corr = d.get("correlation") or {}
    if corr:
        lines += ["| correlation with | r | p |", "|---|---|---|"]
        lines += [f"| {k.replace('|', chr(92) + '|')} | {v['r']:.3f} | {v['p']:.2g} |" for k, v in corr.items()]
    per = d.get("periodic") or {}
    if per.get("share") is not None:
        lines += ["", f"Repeats with the drive period ({per['period_s']:.4g} s, {per['periods']} periods): "
                      f"{100 * per['share']:.0f} % of its variance."]
    um = d.get("unmeasured_input") or {}
    if um.get("likely"):
        lines += ["", f"Unmeasured input: {um['why']}."]
    return lines


def _decision_rule(result: dict) -> list[str]:
    if "decision_rule" in result:
        return ["", "## Decision rule", "", str(result["decision_rule"])]
    from .diagnose import decision as dc

    return ["", "## Decision rule", "",
            f"Forward selection from the nominal fit: each round fits every admissible remaining effect jointly with "
            f"those chosen and adds the one with the largest validation BIC gain (N ln(RSS/N) + k ln N), if that gain "
            f"is at least {dc.BIC_MIN_GAIN:g} and it removes at least {100 * dc.MIN_EXCESS_SHARE:.0f} % of the excess "
            f"residual power over the noise floor; it stops when the residual is within {dc.NOISE_FACTOR_NONE:g} x the "
            f"noise floor, after {dc.MAX_EFFECTS} effects, or when two candidates meet the rule within "
            f"{dc.BIC_MIN_GAIN:g} of each other (a specific effect is preferred to the creep bank). `none` when nothing "
            f"is named and the nominal residual is within {dc.NOISE_FACTOR_NONE:g} x the noise floor; a static function "
            f"of x is the answer (`unexplained`) only when nothing is named and it removes at least "
            f"{100 * dc.STATIC_MIN_SHARE:.0f} % of the excess; `unexplained` otherwise."]


def decimation_lines(n: int, record: bool, full_rate: bool) -> list[str]:
    """What the plots and diagnosis.rrd show of a record of n samples (report.md)."""
    _, m = envelope(n, PLOT_POINTS)
    step = max(1, n // PLOT_POINTS)
    dots = "" if step <= LOOP_LINE_STEP else " (dots)"
    lines = [f"Plots of {n} samples: " + ("every sample" if m == 1 else
             f"time series as the min and max of each block of {m} samples, x vs u one sample in every {step}{dots}, "
             "residual spectrum (Welch) from every validation sample") + "."]
    if record:
        _, mv = envelope(n, n if full_rate else VIEWER_ROWS)
        lines.append("diagnosis.rrd: " + ("every sample" + (" (--full-rate)" if full_rate else "") if mv == 1 else
                     f"min and max of each block of {mv} samples ({VIEWER_ROWS} rows; --full-rate for every "
                     "sample)") + ".")
    return lines


def report_markdown(result: dict, plot_names: list[str], decimation: list[str] | None = None) -> str:
    """report.md text; ``decimation``: what the plots and the recording show (decimation_lines)."""
    nm = lambda v: f"{v * NM:.4g} nm" if isinstance(v, (int, float)) and math.isfinite(v) else "-"  # noqa: E731
    seg = result.get("segments", {})
    lines = [
        f"# Diagnosis of `{result['file']}`",
        "",
        f"**Effect: `{result['effect']}`**. {result['reason']}.",
        "",
        f"- samples: {result['samples']} at {result['sample_rate_hz']:g} Hz; identification/validation "
        f"samples: {seg.get('identification_samples', '-')}/{seg.get('validation_samples', '-')}",
    ]
    if isinstance(seg.get("fit_subset"), dict):
        fsub = seg["fit_subset"]
        lines.append(f"- long record: {fsub['rule']}; the fit saw {fsub['identification_samples']} identification "
                     f"samples")
    diag = result.get("_diagnosis")
    if diag is not None:
        # model and why, first look, bounds, identifiability, refused candidates, per-record residuals
        lines += diag.report_lines()
    elif "model" in result:
        lines.append(f"- model: {_fmt(result['model'])}")
    lines += [
        f"- residual RMS on the validation segment: before {nm(result['residual_rms_before'])}, after "
        f"{nm(result['residual_rms_after'])}; sensor noise floor from the data {nm(result['noise_rms'])}",
        *_noise_lines(result),
    ]
    if "whiteness_before" in result:
        lines.append(f"- whiteness (Ljung-Box Q / lags, ~1 if white): before {result['whiteness_before']:.3g}, "
                     f"after {result.get('whiteness_after', float('nan')):.3g}")
    hyst = result.get("hysteresis", {})
    if hyst:
        lines.append(f"- hysteresis identified from {hyst.get('identified_from', '-')}")
    lines += ["", "## Candidates", "", "| effect | residual RMS [nm] | BIC gain | parameters |", "|---|---|---|---|"]
    nominal_keys = set(result.get("nominal", {}).get("params", {}))
    for c in result.get("candidates", []):
        extra = {k: v for k, v in c["params"].items() if k not in nominal_keys}
        par = ", ".join(f"{k} = {v:.4g}" for k, v in extra.items()) or "-"
        lines.append(f"| {c['effect']} | {c['residual_rms'] * NM:.4g} | {c['bic_gain']:.1f} | {par} |")
    if diag is None:
        lines += _rejected_lines(result)
    ab = result.get("at_bound")
    title = "Nominal fit (paper's model)" if ab is None else (
        "Nominal fit (paper's model; no parameter at a bound)" if not ab else "Nominal fit (paper's model; some "
        f"parameters at a bound, see {'above' if diag is not None else 'below'})")
    lines += ["", f"## {title}", "",
              *[f"- {k} = {v:.6g}" if isinstance(v, float) else f"- {k} = {v}"
                for k, v in result["nominal"]["params"].items()],
              *[f"- {k} = {v:.6g}" for k, v in result["nominal"].get("coefficients", {}).items()]]
    if diag is None:
        lines += _at_bound_lines(result)
    if "cross_correlation_before" in result:
        lines += ["", "## Cross-correlation of the nominal residual", "",
                  *[f"- {k}: {v:.3f}" for k, v in result["cross_correlation_before"].items()]]
    lines += _description_lines(result)
    lines += _decision_rule(result)
    lines += ["", "## Plots", "", *([" ".join(decimation), ""] if decimation else []),
              *[f"![{p}]({p})" for p in plot_names]]
    if result.get("warnings"):
        lines += ["", "## Warnings", "", *[f"- {w}" for w in result["warnings"]]]
    return "\n".join(lines) + "\n"


def write_outputs(result, out, record: bool = True, *, full_rate: bool = False) -> None:
    """diagnosis.json, report.md, the plots and (``record``) diagnosis.rrd (decimated for the viewer
    unless ``full_rate``) into the folder ``out``. ``result``: a Diagnosis, or a report dict."""
    from ..io.tables import atomic_write
    from .diagnosis import Diagnosis

    diag = result if isinstance(result, Diagnosis) else result.get("_diagnosis")
    view = result.as_report_dict() if isinstance(result, Diagnosis) else result
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    a = arrays_of(view)
    names = plots(a, out, view.get("noise_rms"))
    if record:
        recording(a, out, full_rate=full_rate)
    atomic_write(out / "diagnosis.json", diag.to_json() if isinstance(diag, Diagnosis) else to_json(view))
    atomic_write(out / "report.md", report_markdown(view, names, decimation_lines(len(a.t), record, full_rate)))
