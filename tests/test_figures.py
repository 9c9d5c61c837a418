"""io/figures.envelope: a line drawn from the min/max per pixel column is the picture of every sample."""

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from piezorun.io import figures  # noqa: E402


def _signal(n=10_000):
    rng = np.random.default_rng(3)
    t = np.arange(n) * 2e-5
    tri = 2 * np.abs((t * 10) % 1 - 0.5) - 0.5
    return t, 1e3 * tri + 3 * rng.standard_normal(n) + np.where(np.arange(n) == 4321, 60.0, 0.0)   # one spike


def test_envelope_keeps_each_columns_extremes_in_time_order():
    t, y = _signal()
    tt, yy = figures.envelope(t, y, 950)
    assert len(yy) < len(y) / 4
    assert np.all(np.diff(tt) >= 0)
    assert yy.max() == y.max() and yy.min() == y.min()      # the spike survives
    k = len(y) // 950
    for c in range(len(y) // k):
        seg = y[c * k:(c + 1) * k]
        kept = yy[(tt >= t[c * k]) & (tt <= t[(c + 1) * k - 1])]
        assert kept.max() == seg.max() and kept.min() == seg.min()
    short = y[:100]
    assert figures.envelope(t[:100], short, 950)[1] is short   # fewer than 4 samples per column: as is


def _png(t, y, style):
    fig, ax = plt.subplots(figsize=(5.5, 2.3))
    fig.subplots_adjust(left=0.1, right=0.98, bottom=0.15, top=0.95)
    ax.plot(t, y, style, lw=0.8)
    ax.set_xlim(t[0], t[-1])
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=figures.DPI)
    plt.close(fig)
    buf.seek(0)
    return plt.imread(buf)


def test_a_line_from_the_envelope_looks_like_the_full_line():
    """At the figure's dpi the two PNGs differ in few pixels (measured: 0.13 % solid, 0.34 % dashed, of
    pixels off by more than a quarter of full scale: anti-aliasing at the line's edges)."""
    t, y = _signal()
    fig, ax = plt.subplots(figsize=(5.5, 2.3))
    fig.subplots_adjust(left=0.1, right=0.98, bottom=0.15, top=0.95)
    cols = figures._columns(fig, ax)
    plt.close(fig)
    for style in ("-", "k--"):
        full, env = _png(t, y, style), _png(*figures.envelope(t, y, cols), style)
        diff = np.abs(full - env).max(axis=2)
        assert full.shape == env.shape
        assert np.mean(diff > 0.25) < 0.005, style


def _shown(n_periods=3, fs=50_000.0, f=10.0, spikes=()):
    """A result as the time-series figure reads it (experiments.table4.Shown's fields): y_r a triangle
    [m], x1 = y_r + error, error noise with single-sample ``spikes`` (index, value [m])."""
    from types import SimpleNamespace

    rng = np.random.default_rng(7)
    n = int(n_periods * fs / f)
    t = np.arange(n) / fs
    yr = 1e-6 * (2 * np.abs((t * f) % 1 - 0.5) - 0.5)
    err = 2e-9 * rng.standard_normal(n)
    for i, v in spikes:
        err[i] = v
    rows = {"yr": yr, "x1": yr + err, "error": err}
    return SimpleNamespace(status="ok", rms=float(np.sqrt(np.mean(err ** 2))), t=t, signal=rows.__getitem__,
                           scenario=SimpleNamespace(label="test"))


def test_a_single_sample_spike_survives_into_the_plotted_data():
    """The figure's lines are decimated (min/max per pixel column), and a one-sample spike up and one
    down, inside the 2 periods drawn, are points of the error line and of the position line."""
    n = 15_000   # 3 periods at 50 kHz; the figure draws the last 2 (from sample 5000 on)
    up, down = (9_001, 40e-9), (12_345, -35e-9)
    r = _shown(spikes=(up, down))
    fig = figures.time_series_figure([r, _shown()], periods=2.0, frequency_hz=10.0)
    (ax_y, ax_e) = fig.axes[:2]
    err = ax_e.lines[0].get_ydata()
    assert len(err) < (n - 5_000) / 4                          # decimated: under a quarter of the samples
    assert err.max() == up[1] * figures.NM and err.min() == down[1] * figures.NM   # both spikes drawn
    x1 = ax_y.lines[1].get_ydata()
    shown = r.signal("x1")[r.t >= r.t[-1] - 0.2] * figures.NM
    assert len(x1) < len(shown) / 4
    assert x1.max() == shown.max() and x1.min() == shown.min()
    i = int(np.argmax(err))
    assert abs(ax_e.lines[0].get_xdata()[i] - (r.t[up[0]] - r.t[r.t >= r.t[-1] - 0.2][0])) < 1e-12   # at its time


def test_png_bytes_hold_the_pixels_savefig_writes():
    """figures.png_bytes: an opaque figure stored as RGB, the same pixels and dpi as savefig's RGBA PNG,
    no Software stamp."""
    from PIL import Image

    fig = figures.time_series_figure([_shown(spikes=((9_001, 40e-9),))])
    ref = io.BytesIO()
    fig.savefig(ref, format="png", dpi=figures.DPI, metadata={"Software": None})
    a, b = Image.open(io.BytesIO(ref.getvalue())), Image.open(io.BytesIO(figures.png_bytes(fig)))
    assert b.mode == "RGB" and a.size == b.size and a.info == b.info
    assert np.array_equal(np.asarray(a.convert("RGB")), np.asarray(b))
    assert np.all(np.asarray(a)[..., 3] == 255)
