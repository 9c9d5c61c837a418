"""Figures in the style of the paper: Figs. 4-8 (reference, position, error) and Fig. 3 (loop).

Every figure is saved as a 200 dpi PNG and an SVG beside it, atomically and byte-reproducibly
(no date or software stamp, fixed SVG ids). Positions and errors in nm, charge in µC.
matplotlib is imported when a figure is drawn (~0.5 s and ~25 MB that a run without figures,
or a run before its end, does not need); figures are matplotlib ``Figure`` objects with an Agg
canvas, not pyplot's, so they can be drawn outside the main thread.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from .atomic import write_bytes

NM = 1e9   # m -> nm
UC = 1e6   # C -> µC
DPI = 200
PNG_COMPRESSION = 1   # zlib level of the PNGs (pixels do not depend on it)


def new_figure(**kw):
    """A matplotlib Figure on an Agg canvas (``kw`` as for ``Figure``), not registered with pyplot."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(**kw)
    FigureCanvasAgg(fig)
    return fig


def png_bytes(fig, dpi: int = DPI) -> bytes:
    """``fig`` as PNG bytes at ``dpi``: the pixels ``savefig(format="png")`` writes, without its
    Software stamp, stored as RGB when every pixel is opaque (a figure's white background: a quarter
    less data to filter and compress than RGBA, ~0.1 s of the time-series figure's 2200 x 2760 pixels,
    a file ~10 % smaller), zlib level PNG_COMPRESSION. ``fig`` on an Agg canvas (:func:`new_figure`'s, or
    pyplot's with an Agg-based backend): its renderer gives the buffer's size."""
    import io

    from PIL import Image, PngImagePlugin

    raw = io.BytesIO()
    fig.savefig(raw, format="raw", dpi=dpi)   # the RGBA buffer the PNG backend would encode
    r = fig.canvas.renderer   # the Agg renderer savefig drew with: its size in pixels
    rgba = np.frombuffer(raw.getbuffer(), np.uint8).reshape(int(r.height), int(r.width), 4)
    img = Image.fromarray(np.ascontiguousarray(rgba[..., :3]) if np.all(rgba[..., 3] == 255) else rgba)
    out = io.BytesIO()
    img.save(out, format="png", dpi=(dpi, dpi), compress_level=PNG_COMPRESSION, pnginfo=PngImagePlugin.PngInfo())
    return out.getvalue()


def render(fig, path: str | Path, *, dpi: int = DPI, svg: bool = True) -> dict[Path, bytes]:
    """The bytes of ``fig`` as ``path`` (PNG, ``dpi``: :func:`png_bytes`) and, with ``svg``, as ``path``
    with suffix .svg, without timestamps (what :func:`save_figure` writes); nothing is written, so a
    figure can be drawn in a background thread and its files written where the caller's order says.
    Releases a pyplot figure."""
    import io

    import matplotlib

    path = Path(path)
    out: dict[Path, bytes] = {}
    try:
        with matplotlib.rc_context({"svg.hashsalt": "piezorun", "svg.fonttype": "none"}):
            # zlib level 1: the same pixels as the default level 6 in about half the encoding time (0.5 s of the
            # Table 4 figures' 1.6 s), files ~20 % larger
            out[path.with_suffix(".png")] = png_bytes(fig, dpi)
            if svg:
                buf = io.BytesIO()
                fig.savefig(buf, format="svg", metadata={"Date": None, "Creator": None})
                out[path.with_suffix(".svg")] = buf.getvalue()
    finally:
        if "matplotlib.pyplot" in sys.modules:   # a pyplot figure (analysis/report.py) is released; others are not held
            sys.modules["matplotlib.pyplot"].close(fig)
    return out


def write(files: dict[Path, bytes]) -> list[Path]:
    """Write rendered figures (:func:`render`) atomically; returns the paths written."""
    for target, data in files.items():
        write_bytes(target, data)
    return list(files)


def save_figure(fig, path: str | Path, *, dpi: int = DPI, svg: bool = True) -> list[Path]:
    """Save ``fig`` as ``path`` (PNG, ``dpi``) and, with ``svg``, as ``path`` with suffix .svg;
    each file written atomically, without timestamps. Closes ``fig``; returns the paths written."""
    return write(render(fig, path, dpi=dpi, svg=svg))


def envelope(t: np.ndarray, y: np.ndarray, columns: int) -> tuple[np.ndarray, np.ndarray]:
    """The samples a line plot of (t, y) shows in ``columns`` pixel columns: each column's minimum and
    maximum in time order (no peak is lost), the first and last samples; unchanged when there are
    fewer than 4 samples per column. t uniform: a column is a run of consecutive samples."""
    n = len(y)
    k = n // max(int(columns), 1)
    if k < 4:
        return t, y
    m = n // k
    Y = y[: m * k].reshape(m, k)
    i0, i1 = Y.argmin(axis=1), Y.argmax(axis=1)
    base = np.arange(m) * k
    idx = np.concatenate([[0], np.c_[base + np.minimum(i0, i1), base + np.maximum(i0, i1)].ravel(),
                          np.arange(m * k, n), [n - 1]])
    return t[idx], y[idx]


def _columns(fig, ax, dpi: int = DPI) -> int:
    """Pixel columns of ``ax`` in the PNG saved at ``dpi``."""
    return int(np.ceil(ax.get_position().width * fig.get_figwidth() * dpi))


def time_series(results, path: Path, periods: float = 2.0, frequency_hz: float = 10.0) -> list[Path]:
    """:func:`time_series_figure` saved as ``path`` (PNG) and SVG; nothing if no result ran."""
    fig = time_series_figure(results, periods, frequency_hz)
    return [] if fig is None else save_figure(fig, path)


def time_series_figure(results, periods: float = 2.0, frequency_hz: float = 10.0):
    """One row per scenario: reference and position (left), tracking error (right), last periods;
    None if no result ran.

    ``results``: objects with ``status``, ``t`` [s], ``signal(name)`` (``yr``, ``x1``, ``error``
    [m]), ``rms`` [m] and ``scenario.label``. Each line is drawn from its min/max per pixel column
    of the 200 dpi PNG (``envelope``): the picture of every sample, a fraction of the points."""
    ok = [r for r in results if r.status in ("ok", "saturated")]
    if not ok:
        return None
    height = 2.3 * len(ok)   # [in]
    fig = new_figure(figsize=(11, height))
    axes = fig.subplots(len(ok), 2, squeeze=False, sharex=True)
    # fixed margins [in]: tight_layout drew every text twice, about half the figure's time
    fig.subplots_adjust(left=0.08, right=0.985, bottom=0.5 / height, top=1 - 0.25 / height, wspace=0.22,
                        hspace=0.35)
    cols = _columns(fig, axes[0, 0])
    for (ax_y, ax_e), r in zip(axes, ok):
        w = r.t >= r.t[-1] - periods / frequency_hz
        t = r.t[w] - r.t[w][0]
        ax_y.plot(*envelope(t, r.signal("yr")[w] * NM, cols), "k--", lw=1, label="reference")
        ax_y.plot(*envelope(t, r.signal("x1")[w] * NM, cols), lw=1, label="position")
        ax_y.set_ylabel("position [nm]")
        ax_y.set_title(r.scenario.label, fontsize=9, loc="left", y=1.0)
        ax_e.plot(*envelope(t, r.signal("error")[w] * NM, cols), lw=0.8, color="tab:red")
        ax_e.set_ylabel("tracking error [nm]")
        ax_e.set_title(f"RMS {r.rms * NM:.3g} nm", fontsize=9, loc="right", y=1.0)
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("time t [s]")
    axes[-1, 1].set_xlabel("time t [s]")
    return fig


def hysteresis_loop(u: np.ndarray, q_measured: np.ndarray, q_model: np.ndarray, path: Path, *,
                    label: str) -> list[Path]:
    """:func:`hysteresis_loop_figure` saved as ``path`` (PNG) and SVG."""
    return save_figure(hysteresis_loop_figure(u, q_measured, q_model, label=label), path)


def hysteresis_loop_figure(u: np.ndarray, q_measured: np.ndarray, q_model: np.ndarray, *, label: str):
    """Fig. 3: actuator voltage ``u`` [V] against measured and model charge [C] (the caller
    computes the loop, e.g. experiments.fig3.voltage_charge_loop); ``label`` names the scenario."""
    fig = new_figure(figsize=(5.5, 4.2))
    ax = fig.subplots()
    ax.plot(u, q_measured * UC, lw=1.2, label="measured (integrated current)")
    ax.plot(u, q_model * UC, "--", lw=1, label="model (15), identified parameters")
    ax.set_xlabel("actuator voltage u [V]")
    ax.set_ylabel("charge q [µC]")
    ax.set_title(f"Voltage vs charge ({label})", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig

