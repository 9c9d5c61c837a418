"""PNG figures in the style of the paper: Figs. 4-8 (reference, position, error) and Fig. 3 (loop)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ..analysis.fig3 import voltage_charge_loop  # noqa: E402

UM = 1e6


def _save(fig, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=110, metadata={"Software": None})
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.unlink(tmp)


def time_series(results, path: Path, periods: float = 2.0, frequency_hz: float = 10.0) -> None:
    """One row per scenario: reference and position (left), tracking error (right), last periods."""
    ok = [r for r in results if r.status == "ok"]
    if not ok:
        return
    height = 2.3 * len(ok)   # [in]
    fig, axes = plt.subplots(len(ok), 2, figsize=(11, height), squeeze=False, sharex=True)
    for (ax_y, ax_e), r in zip(axes, ok):
        w = r.t >= r.t[-1] - periods / frequency_hz
        t = r.t[w] - r.t[w][0]
        ax_y.plot(t, r.signal("yr")[w] * UM, "k--", lw=1, label="reference")
        ax_y.plot(t, r.signal("x1")[w] * UM, lw=1, label="position")
        ax_y.set_ylabel("[um]")
        ax_y.set_title(r.scenario.label, fontsize=9, loc="left")
        ax_e.plot(t, r.signal("error")[w] * UM * 1e3, lw=0.8, color="tab:red")
        ax_e.set_ylabel("error [nm]")
        ax_e.set_title(f"RMS {r.rms * UM * 1e3:.3g} nm", fontsize=9, loc="right")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    # fixed margins [in]: tight_layout drew every text twice, about half the figure's time
    fig.subplots_adjust(left=0.07, right=0.985, bottom=0.5 / height, top=1 - 0.25 / height, wspace=0.2,
                        hspace=0.35)
    _save(fig, path)


def hysteresis_loop(result, path: Path, frequency_hz: float) -> None:
    """Fig. 3: applied voltage vs measured charge, and vs the model with the identified parameters."""
    if result.status != "ok":
        return
    u, measured, model = voltage_charge_loop(result, frequency_hz)
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    ax.plot(u, measured * UM, lw=1.2, label="measured (integrated current)")
    ax.plot(u, model * UM, "--", lw=1, label="model (15), identified parameters")
    ax.set_xlabel("actuator voltage u [V]")
    ax.set_ylabel("charge q [uC]")
    ax.set_title(f"Voltage vs charge ({result.scenario.label})", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
