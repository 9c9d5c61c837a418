"""Figures in the style of the paper: Figs. 4-8 (reference, position, error) and Fig. 3 (loop).

Every figure is saved as a 200 dpi PNG and an SVG beside it, atomically and byte-reproducibly
(no date or software stamp, fixed SVG ids). Positions and errors in nm, charge in µC.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .atomic import atomic_path  # noqa: E402

NM = 1e9   # m -> nm
UC = 1e6   # C -> µC
DPI = 200


def save_figure(fig, path: str | Path, *, dpi: int = DPI, svg: bool = True) -> list[Path]:
    """Save ``fig`` as ``path`` (PNG, ``dpi``) and, with ``svg``, as ``path`` with suffix .svg;
    each file written atomically, without timestamps. Closes ``fig``; returns the paths written."""
    path = Path(path)
    written = []
    try:
        targets = [(path.with_suffix(".png"), {"dpi": dpi, "metadata": {"Software": None}})]
        if svg:
            targets.append((path.with_suffix(".svg"), {"metadata": {"Date": None, "Creator": None}}))
        with plt.rc_context({"svg.hashsalt": "piezorun", "svg.fonttype": "none"}):
            for target, kw in targets:
                with atomic_path(target) as tmp:
                    fig.savefig(tmp, format=target.suffix[1:], **kw)
                written.append(target)
    finally:
        plt.close(fig)
    return written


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
    """One row per scenario: reference and position (left), tracking error (right), last periods.

    ``results``: objects with ``status``, ``t`` [s], ``signal(name)`` (``yr``, ``x1``, ``error``
    [m]), ``rms`` [m] and ``scenario.label``. Each line is drawn from its min/max per pixel column
    of the 200 dpi PNG (``envelope``): the picture of every sample, a fraction of the points."""
    ok = [r for r in results if r.status in ("ok", "saturated")]
    if not ok:
        return []
    height = 2.3 * len(ok)   # [in]
    fig, axes = plt.subplots(len(ok), 2, figsize=(11, height), squeeze=False, sharex=True)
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
        ax_y.set_title(r.scenario.label, fontsize=9, loc="left")
        ax_e.plot(*envelope(t, r.signal("error")[w] * NM, cols), lw=0.8, color="tab:red")
        ax_e.set_ylabel("tracking error [nm]")
        ax_e.set_title(f"RMS {r.rms * NM:.3g} nm", fontsize=9, loc="right")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("time t [s]")
    axes[-1, 1].set_xlabel("time t [s]")
    return save_figure(fig, path)


def hysteresis_loop(u: np.ndarray, q_measured: np.ndarray, q_model: np.ndarray, path: Path, *,
                    label: str) -> list[Path]:
    """Fig. 3: actuator voltage ``u`` [V] against measured and model charge [C] (the caller
    computes the loop, e.g. experiments.fig3.voltage_charge_loop); ``label`` names the scenario."""
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    ax.plot(u, q_measured * UC, lw=1.2, label="measured (integrated current)")
    ax.plot(u, q_model * UC, "--", lw=1, label="model (15), identified parameters")
    ax.set_xlabel("actuator voltage u [V]")
    ax.set_ylabel("charge q [µC]")
    ax.set_title(f"Voltage vs charge ({label})", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)

