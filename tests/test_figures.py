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
