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


def time_series(results, path: Path, periods: float = 2.0, frequency_hz: float = 10.0) -> list[Path]:
    """One row per scenario: reference and position (left), tracking error (right), last periods.

    ``results``: objects with ``status``, ``t`` [s], ``signal(name)`` (``yr``, ``x1``, ``error``
    [m]), ``rms`` [m] and ``scenario.label``."""
    ok = [r for r in results if r.status == "ok"]
    if not ok:
        return []
    height = 2.3 * len(ok)   # [in]
    fig, axes = plt.subplots(len(ok), 2, figsize=(11, height), squeeze=False, sharex=True)
    for (ax_y, ax_e), r in zip(axes, ok):
        w = r.t >= r.t[-1] - periods / frequency_hz
        t = r.t[w] - r.t[w][0]
        ax_y.plot(t, r.signal("yr")[w] * NM, "k--", lw=1, label="reference")
        ax_y.plot(t, r.signal("x1")[w] * NM, lw=1, label="position")
        ax_y.set_ylabel("position [nm]")
        ax_y.set_title(r.scenario.label, fontsize=9, loc="left")
        ax_e.plot(t, r.signal("error")[w] * NM, lw=0.8, color="tab:red")
        ax_e.set_ylabel("tracking error [nm]")
        ax_e.set_title(f"RMS {r.rms * NM:.3g} nm", fontsize=9, loc="right")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("time t [s]")
    axes[-1, 1].set_xlabel("time t [s]")
    # fixed margins [in]: tight_layout drew every text twice, about half the figure's time
    fig.subplots_adjust(left=0.08, right=0.985, bottom=0.5 / height, top=1 - 0.25 / height, wspace=0.22,
                        hspace=0.35)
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

