"""Is a measured run fit to be diagnosed? Checks before any fitting (issue 16: degenerate records).

Refused, one line each (:class:`MeasuredError`): values outside a physical range, a constant or zero
input (nothing excites the stage), a constant displacement (a dead sensor), a displacement that does
not respond to the input. A dead current column is dropped with a warning: the displacement alone
still identifies the model.

"Responds" is a test against independence, right for slow sines, multisines and steps alike: x is
accepted when, in the band u excites, its squared coherence with u exceeds what independent signals
reach with probability 1e-3 (Carter 1973, K independent segments, Bonferroni over the band's bins), or
when its correlation with u or with du/dt is significant (each at 5e-4) with the sample count reduced
for autocorrelation (Bretherton et al. 1999). The correlations catch records whose input is a few
steps and holds, or a drive slower than the spectra resolve (the current follows du/dt).
"""

from __future__ import annotations

import numpy as np

from . import residual as rs
from .measured import MeasuredError, MeasuredRun

# a physical range: beyond it the column is not in the unit the file promises (or is garbage)
LIMITS = {"x": (1.0, "m"), "u": (1e4, "V"), "i": (10.0, "A")}
ALPHA = 1e-3


def _limit(run: MeasuredRun, name: str, v: np.ndarray) -> None:
    lim, unit = LIMITS[name]
    over = np.abs(v) > lim
    if over.any():
        k = int(np.argmax(over))
        raise MeasuredError(f"{run.path}: {run.where(k)}: column {name}: {v[k]:.6g} {unit} is outside a physical "
                            f"range (|{name}| <= {lim:g} {unit}); {name} must be in {unit}")


def _constant(v: np.ndarray) -> bool:
    """Every sample equal to the first, to rounding."""
    span = float(np.ptp(v))
    return span <= 1e-12 * max(float(np.max(np.abs(v))), 1e-300) or span == 0.0


def responds(run: MeasuredRun, y: np.ndarray) -> tuple[bool, str]:
    """(does y depend on u?, what was measured): coherence in the excited band or correlation."""
    sp = rs.cross_spectra(run.u, y, run.fs)
    band = rs.excited_bins(sp.paa)
    coh = sp.coherence
    m = int(band.sum())
    crit = rs.coherence_threshold(sp.segments, m, ALPHA)
    best = int(np.argmax(np.where(band, coh, -1.0))) if m else 0
    if m and coh[best] > crit:
        return True, f"squared coherence {coh[best]:.3f} at {sp.f[best]:.4g} Hz"
    # u itself (displacement) and its rate (current, a lag), each at half the level; on block means
    # of long records (the test's own resolution), so no full-length temporaries
    m = max(1, len(y) // rs.CORRELATION_POINTS)
    ud, yd = rs.decimate_mean(run.u, m), rs.decimate_mean(y, m)
    r, neff, p = rs.correlation_test(ud, yd)
    if p < ALPHA / 2:
        return True, f"correlation with u {r:.3f} (p = {p:.2g})"
    rd, neffd, pd = rs.correlation_test(np.gradient(ud), yd)
    if pd < ALPHA / 2:
        return True, f"correlation with du/dt {rd:.3f} (p = {pd:.2g})"
    return False, (f"largest squared coherence with u {coh[best]:.3f} at {sp.f[best]:.4g} Hz in the band u excites "
                   f"({crit:.3f} needed with {sp.segments} segments), correlation with u {r:.3f} (p = {p:.2g} "
                   f"with {neff:.0f} effective samples), with du/dt {rd:.3f} (p = {pd:.2g})")


def check_record(run: MeasuredRun) -> list[str]:
    """Warnings for what is usable with a change (run.i may be set to None); MeasuredError for a
    record that cannot be fitted, naming the file, the row or column and the reason."""
    warn: list[str] = []
    _limit(run, "x", run.x)
    _limit(run, "u", run.u)
    if run.i is not None:
        _limit(run, "i", run.i)
    if not np.any(run.u):
        raise MeasuredError(f"{run.path}: column u is zero in every row: nothing excites the stage")
    if _constant(run.u):
        raise MeasuredError(f"{run.path}: column u is constant ({run.u[0]:.6g} V in every row): nothing excites "
                            "the stage (u must be the actuator voltage that drives it)")
    for name, v in zip(run.drives.names, run.drives.values.T):
        # another drive of the unit, checked as u is (finite: by the reader)
        over = np.abs(v) > LIMITS["u"][0]
        if over.any():
            k = int(np.argmax(over))
            raise MeasuredError(f"{run.path}: {run.where(k)}: column {name}: {v[k]:.6g} V is outside a physical "
                                f"range (|{name}| <= {LIMITS['u'][0]:g} V); other drives must be in V")
        if _constant(v):
            raise MeasuredError(f"{run.path}: column {name} is constant ({v[0]:.6g} V in every row): an other drive "
                                "that does not move carries nothing (leave the column out)")
    if _constant(run.x):
        raise MeasuredError(f"{run.path}: column x is constant ({run.x[0]:.6g} m in every row): a dead or "
                            "disconnected displacement sensor")
    ok, how = responds(run, run.x)
    if not ok:
        raise MeasuredError(f"{run.path}: column x does not respond to u: {how}; is x the displacement of the "
                            "stage that u drives?")
    if run.i is not None:
        why = None
        if not np.any(run.i):
            why = "is zero in every row"
        elif _constant(run.i):
            why = f"is constant ({run.i[0]:.6g} A in every row)"
        else:
            ok, how = responds(run, run.i)
            if not ok:
                why = f"does not respond to u ({how})"
        if why:
            warn.append(f"current column i {why}: a dead or unconnected current channel; dropped, the hysteresis "
                        "is identified from the displacement alone")
            run.i = None
    return warn
