"""Diagnosis outputs (analysis/report.py): strict JSON, what report.md says, plots that show the misfit,
and the viewer recording decimated by default."""

import json
from types import SimpleNamespace

import numpy as np
import pytest

from piezorun.analysis import report
from piezorun.analysis.noise import NoiseEstimate
from piezorun.analysis.residual import describe_residual


def fake_result(n=20000, fs=5000.0, nan=False):
    """A 20 um, 2 Hz drive with a 0.3 um misfit in the nominal model and 5 nm in the augmented one."""
    t = np.arange(n) / fs
    u = 75 + 75 * np.sin(2 * np.pi * 2.0 * t)
    x = 20e-6 * (u / 150) + 5e-9 * np.random.default_rng(0).standard_normal(n)
    before = x + 0.15e-6 * np.sin(2 * np.pi * 4.0 * t)
    after = x + 5e-9 * np.sin(2 * np.pi * 4.0 * t)
    run = SimpleNamespace(t=t, u=u, x=x, T=1 / fs, path="lab/run.csv")
    pb = SimpleNamespace(run=run, x=x, valid=(np.arange(n) // 500) % 2 == 1)
    nominal = SimpleNamespace(model=before, effect="nominal")
    chosen = SimpleNamespace(model=after, effect="creep")
    res = {
        "file": "lab/run.csv", "effect": "creep", "reason": "creep lowers the residual",
        "residual_rms_before": 1.06e-7, "residual_rms_after": 3.5e-9, "noise_rms": 5e-9,
        "whiteness_before": 40.0, "whiteness_after": 1.1, "cross_correlation_before": {"u": 0.1},
        "candidates": [{"effect": "creep", "residual_rms": 3.5e-9, "bic_gain": 900.0,
                        "params": {"a": 0.04, "creep_tau_1": 0.5}, "coefficients": {}}],
        "nominal": {"params": {"a": 0.04, "a0bar": 1.2e8}, "coefficients": {"b0bar*c": 9.7}},
        "augmented": {"effect": "creep", "params": {}, "coefficients": {}},
        "hysteresis": {"identified_from": "displacement alone (no current column)",
                       "b0bar": float("nan") if nan else 1.0},
        "samples": n, "sample_rate_hz": fs,
        "segments": {"identification_samples": n // 2, "validation_samples": n // 2},
        "warnings": ["a warning"],
        "_fits": {"problem": pb, "nominal": nominal, "chosen": chosen},
    }
    return res


def test_json_is_strict(tmp_path):
    res = fake_result(nan=True)
    res["noise"] = NoiseEstimate(5e-9, "periods", "variance over periods")
    res["extra"] = {"arr": np.arange(3), "inf": np.float64("inf"), "flag": np.bool_(True)}
    report.write_outputs(res, tmp_path, record=False)
    text = (tmp_path / "diagnosis.json").read_text()

    def refuse(c):
        raise ValueError(c)

    d = json.loads(text, parse_constant=refuse)     # no NaN / Infinity tokens
    assert d["hysteresis"]["b0bar"] is None and d["extra"] == {"arr": [0, 1, 2], "inf": None, "flag": True}
    assert d["noise"]["method"] == "periods" and "_fits" not in d


def test_report_says_bounds_rejections_noise_and_where_the_residual_lives(tmp_path):
    res = fake_result()
    res["at_bound"] = {"a0bar": {"value": 5.85e7, "bound": "lower"}}
    res["rejected"] = {"second_resonance": "linear coefficients cancel (b0bar*c 1634 vs mode -1620)"}
    res["model"] = "quasi-static: static gain x hysteresis"
    res["noise"] = {"sigma": 5e-9, "method": "band", "detail": "noise spectrum above the excited band"}
    a = report.arrays_of(res)
    res["residual_description"] = describe_residual(a.model_before - a.x, a.u, a.t, a.fs, x=a.x)
    report.write_outputs(res, tmp_path, record=False)
    md = (tmp_path / "report.md").read_text()
    assert "all parameters free" not in md and "## Parameters at a bound" in md and "a0bar" in md
    assert "## Rejected candidates" in md and "linear coefficients cancel" in md
    assert "noise floor estimator: `band`" in md and "quasi-static" in md
    assert "## Where the residual lives" in md and "repeats with the drive period" in md
    for p in ("x_vs_u.png", "residual_phase.png", "measured_vs_model.png", "residual_spectrum.png"):
        assert (tmp_path / p).stat().st_size > 10000 and f"![{p}]({p})" in md
    none = fake_result()
    none["at_bound"] = []
    assert "No parameter ended within 1 % of a bound" in report.report_markdown(none, [])


def test_time_series_plot_shows_a_small_misfit_on_a_large_signal():
    """20 um of signal, 0.3 um peak-to-peak misfit: the residual panel is in nm and spans the misfit."""
    import matplotlib.pyplot as plt

    figs = report.figures(report.arrays_of(fake_result()))
    ax = figs["measured_vs_model.png"].axes
    assert "[µm]" in ax[0].get_ylabel() and "[nm]" in ax[1].get_ylabel()
    before = ax[1].get_lines()[0].get_ydata()
    assert np.ptp(before) == pytest.approx(300, rel=0.05)       # nm
    lo, hi = ax[1].get_ylim()
    assert hi - lo < 1000                                        # the misfit fills the panel
    loop = figs["x_vs_u.png"].axes
    assert "u [V]" in loop[0].get_xlabel() and len(loop[0].get_lines()) == 3
    assert "phase" in figs["residual_phase.png"].axes[0].get_xlabel()
    for f in figs.values():
        plt.close(f)


def test_envelope_keeps_every_extreme():
    rng = np.random.default_rng(2)
    v = rng.standard_normal(100003)
    idx, m = report.envelope(len(v), 1000)
    e = report.envelope_values(v, m)
    assert len(idx) == len(e) <= 1002 and e.max() == v.max() and e.min() == v.min()
    assert report.envelope(500, 1000)[1] == 1


def test_drive_phase_follows_the_period():
    fs = 1000.0
    t = np.arange(5000) / fs
    phase, m, what = report.drive_phase(np.sin(2 * np.pi * 2 * t), fs)
    assert "0.5 s" in what and m == 1 and phase[250] == pytest.approx(0.5)


def test_drive_phase_of_segments_at_two_frequencies():
    """No common period: the analytic signal's phase runs one cycle per cycle of each segment."""
    fs = 1000.0
    t = np.arange(4000) / fs
    u = np.where(t < 2, -np.cos(2 * np.pi * 5 * t), -np.cos(2 * np.pi * 20 * t)) + 3.0
    phase, m, what = report.drive_phase(u, fs)
    assert "instantaneous" in what
    mid = slice(500, 1500)                    # the 5 Hz segment away from its ends
    ref = np.mod(5 * t[mid], 1.0)             # -cos: minimum at 0
    err = np.angle(np.exp(2j * np.pi * (phase[mid] - ref))) / (2 * np.pi)
    assert np.max(np.abs(err)) < 0.02


def test_recording_decimated_by_default_full_rate_on_request(tmp_path, monkeypatch):
    from piezorun.io.inspect import inspect

    monkeypatch.setattr(report, "VIEWER_ROWS", 2000)
    a = report.arrays_of(fake_result())
    report.recording(a, tmp_path)
    assert inspect(tmp_path / "diagnosis.rrd").samples <= 2002
    report.recording(a, tmp_path, full_rate=True)
    assert inspect(tmp_path / "diagnosis.rrd").samples == len(a.t)
