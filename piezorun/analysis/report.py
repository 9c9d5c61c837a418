"""Diagnosis outputs: diagnosis.json, report.md, PNG plots and a Rerun recording of the analysis."""

from __future__ import annotations

import numpy as np

from ..io.figures import _save
from .diagnose import (
    BIC_MIN_GAIN, MIN_REDUCTION, NOISE_FACTOR_NONE, NOISE_FACTOR_OK, write_json,
)
from .residual import spectrum

NM = 1e9


def _plots(result: dict, out) -> list[str]:
    import matplotlib.pyplot as plt

    f = result["_fits"]
    pb, nom, ch = f["problem"], f["nominal"], f["chosen"]
    run = pb.run
    r0 = (nom.model - pb.x)
    r1 = (ch.model - pb.x)
    names = []
    fig, ax = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    ax[0].plot(run.t, r0 * NM, lw=0.5, label="nominal model")
    ax[0].set_ylabel("residual [nm]")
    ax[0].legend(fontsize=8)
    ax[1].plot(run.t, r1 * NM, lw=0.5, color="tab:green", label=f"augmented: {ch.effect}")
    ax[1].set_ylabel("residual [nm]")
    ax[1].set_xlabel("t [s]")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    _save(fig, out / "residual_time.png")
    names.append("residual_time.png")
    fs = 1.0 / run.T
    fig, ax = plt.subplots(figsize=(8, 4))
    for r, lab in ((r0, "before (nominal)"), (r1, f"after ({ch.effect})")):
        fr, p = spectrum(r[pb.valid], fs)
        ax.loglog(fr[1:], np.sqrt(p[1:]) * NM, lw=0.8, label=lab)
    ax.axhline(result["noise_rms"] * NM / np.sqrt(fs / 2), color="k", ls="--", lw=0.8, label="noise floor (white)")
    ax.set_xlabel("f [Hz]")
    ax.set_ylabel("residual ASD [nm/sqrt(Hz)]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, out / "residual_spectrum.png")
    names.append("residual_spectrum.png")
    fig, ax = plt.subplots(figsize=(10, 3.5))
    ax.plot(run.t, pb.x * 1e6, lw=0.6, label="measured")
    ax.plot(run.t, ch.model * 1e6, lw=0.6, ls="--", label="model")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("x [um]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, out / "measured_vs_model.png")
    names.append("measured_vs_model.png")
    return names


def _recording(result: dict, out) -> None:
    import rerun as rr

    from ..io.rerun_writer import APP_ID, recording_id

    f = result["_fits"]
    pb, nom, ch = f["problem"], f["nominal"], f["chosen"]
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id(str(pb.run.path), "diagnosis"), send_properties=False)
    path = out / ".diagnosis.rrd.partial"
    rec.save(str(path))
    rec.send_property("diagnosis", rr.AnyValues(effect=result["effect"], file=result["file"]))
    idx = [rr.TimeColumn("time", duration=np.round(pb.run.t * 1e9).astype("int64").astype("timedelta64[ns]"))]
    series = {
        "/measured": (["x [m]", "u [V]"], np.c_[pb.x, pb.run.u]),
        "/model": (["nominal [m]", f"augmented {ch.effect} [m]"], np.c_[nom.model, ch.model]),
        "/residual": (["before [m]", "after [m]"], np.c_[nom.model - pb.x, ch.model - pb.x]),
        "/segments": (["validation [-]"], pb.valid[:, None].astype(float)),
    }
    for ent, (names, data) in series.items():
        rec.log(ent, rr.SeriesLines(names=names), static=True)
        rec.send_columns(ent, indexes=idx, columns=rr.Scalars.columns(scalars=data))
    rec.flush()
    rec.disconnect()
    path.replace(out / "diagnosis.rrd")


def write_outputs(result: dict, out, record: bool = True) -> None:
    out.mkdir(parents=True, exist_ok=True)
    plots = _plots(result, out)
    if record:
        _recording(result, out)
    write_json(out / "diagnosis.json", result)
    from ..io.tables import atomic_write

    nm = lambda v: f"{v * NM:.4g} nm"  # noqa: E731
    lines = [
        f"# Diagnosis of `{result['file']}`",
        "",
        f"**Effect: `{result['effect']}`**. {result['reason']}.",
        "",
        f"- samples: {result['samples']} at {result['sample_rate_hz']:g} Hz; identification/validation "
        f"samples: {result['segments']['identification_samples']}/{result['segments']['validation_samples']} "
        "(interleaved blocks)",
        f"- residual RMS on the validation segment: before {nm(result['residual_rms_before'])}, after "
        f"{nm(result['residual_rms_after'])}; sensor noise floor from the data {nm(result['noise_rms'])}",
        f"- whiteness (Ljung-Box Q / lags, ~1 if white): before {result['whiteness_before']:.3g}, "
        f"after {result['whiteness_after']:.3g}",
        f"- hysteresis identified from {result['hysteresis']['identified_from']}",
        "",
        "## Candidates",
        "",
        "| effect | residual RMS [nm] | BIC gain | parameters |",
        "|---|---|---|---|",
    ]
    for c in result["candidates"]:
        extra = {k: v for k, v in c["params"].items() if k not in ("a", "a0bar", "a1")}
        par = ", ".join(f"{k} = {v:.4g}" for k, v in extra.items()) or "-"
        lines.append(f"| {c['effect']} | {c['residual_rms'] * NM:.4g} | {c['bic_gain']:.1f} | {par} |")
    lines += [
        "",
        "## Nominal fit (paper's model, all parameters free)",
        "",
        *[f"- {k} = {v:.6g}" for k, v in result["nominal"]["params"].items()],
        *[f"- {k} = {v:.6g}" for k, v in result["nominal"]["coefficients"].items()],
        "",
        "## Cross-correlation of the nominal residual",
        "",
        *[f"- {k}: {v:.3f}" for k, v in result["cross_correlation_before"].items()],
        "",
        "## Decision rule",
        "",
        f"An effect is named when its validation BIC gain is at least {BIC_MIN_GAIN:g} and its residual is within "
        f"{NOISE_FACTOR_OK:g} x the noise floor or at least {MIN_REDUCTION:g} x smaller than the nominal one; "
        f"`none` when no effect is significant and the nominal residual is within {NOISE_FACTOR_NONE:g} x the noise "
        "floor; `unexplained` otherwise.",
        "",
        "## Plots",
        "",
        *[f"![{p}]({p})" for p in plots],
    ]
    if result["warnings"]:
        lines += ["", "## Warnings", "", *[f"- {w}" for w in result["warnings"]]]
    atomic_write(out / "report.md", "\n".join(lines) + "\n")
