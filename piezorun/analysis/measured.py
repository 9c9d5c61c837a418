"""Measured runs: t [s], u [V], x [m] and optional i [A] from a CSV (optionally gzip) or a piezorun MCAP.

The file is read by io/records.py; here the sampling is checked and made uniform. A file that cannot
be used raises :class:`MeasuredError` with one line naming the file, the row (1-based line in the
file, or message number in an MCAP) and the problem; what can be used is used, with a warning.

Sampling: timestamps printed to a limited number of digits are uniform samples rounded to the
printed resolution. The step is estimated by least squares over every timestamp (t_k = t_0 + k T);
deviations from that grid up to half the printed resolution (plus 1e-3 T of clock jitter) are
rounding, larger ones (a gap, a repeated or reordered row, a rate change) refuse the file. The run
then carries the uniform grid, not the rounded timestamps.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..io.records import (
    OtherDrives, RecordColumns, RecordFileError, is_mcap, read_csv_columns, read_mcap_columns, write_csv,
)

__all__ = ["MeasuredError", "MeasuredRun", "OtherDrives", "UniformTime", "read_run", "write_csv", "MIN_SAMPLES",
           "MIN_RATE_HZ"]

MIN_SAMPLES = 500
MIN_RATE_HZ = 1.0       # quasi-static records down to 1 Hz (creep holds at 3.6 Hz, slow testers; issue 22)
JITTER = 1e-3            # clock jitter accepted besides the printed resolution [fraction of T]
_BLOCK = 1 << 20         # samples per block of the regression (bounded temporaries on long records)


LAZY_TIME_SAMPLES = 400_000   # longer records keep no time column: t is the uniform grid, computed on access


class UniformTime(np.lib.mixins.NDArrayOperatorsMixin):
    """The uniform time grid t_k = t0 + T k [s] of a long record, without an array of its length:
    indexing gives the values (t[k], t[a:b], t[mask]); numpy operations see the full grid (made then)."""

    def __init__(self, t0: float, step: float, n: int):
        self.t0, self.step, self.n = float(t0), float(step), int(n)

    def __len__(self) -> int:
        return self.n

    @property
    def shape(self) -> tuple[int]:
        return (self.n,)

    ndim = 1
    dtype = np.dtype(np.float64)

    @property
    def size(self) -> int:
        return self.n

    def __getitem__(self, key):
        if isinstance(key, (int, np.integer)):
            k = int(key) + (self.n if key < 0 else 0)
            if not 0 <= k < self.n:
                raise IndexError(f"index {key} out of range for {self.n} samples")
            return self.t0 + self.step * np.float64(k)
        if isinstance(key, slice):
            k = np.arange(*key.indices(self.n), dtype=np.float64)
        else:
            k = np.arange(self.n, dtype=np.float64)[key] if np.asarray(key).dtype == bool else \
                np.asarray(key, dtype=np.int64).astype(np.float64)
            k = np.where(k < 0, k + self.n, k)
        return self.t0 + self.step * k

    def __array__(self, dtype=None, copy=None):
        t = self.t0 + self.step * np.arange(self.n, dtype=np.float64)
        return t if dtype is None else t.astype(dtype)

    def __getattr__(self, name):
        # any other ndarray attribute (mean, copy, ...): of the full grid
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(np.asarray(self), name)

    def __array_ufunc__(self, ufunc, method, *inputs, **kwargs):
        inputs = tuple(np.asarray(v) if isinstance(v, UniformTime) else v for v in inputs)
        return getattr(ufunc, method)(*inputs, **kwargs)


class MeasuredError(ValueError):
    """A measured-run file that cannot be used; ``str()`` is one line naming the file (and row)."""


@dataclass
class MeasuredRun:
    """A uniformly sampled record. t [s] (uniform grid; of a long record a :class:`UniformTime`),
    u [V], x [m], i [A] or None; ``drives``: the unit's other measured drives (CSV columns / MCAP
    fields ``u_2``, ``u_3``, ... [V], an (n, m) array; empty when none was recorded).

    ``sample_time`` [s] is the step fitted to every timestamp; ``t_origin`` [s] what was subtracted
    from the file's timestamps (an absolute clock), ``row(k)`` the file line / message of sample k.
    """

    path: Path
    t: np.ndarray
    u: np.ndarray
    x: np.ndarray
    i: np.ndarray | None
    warnings: list[str] = field(default_factory=list)
    sample_time: float = 0.0
    t_origin: float = 0.0
    t_resolution: float = 0.0
    source: RecordColumns | None = field(default=None, repr=False)
    drives: OtherDrives = field(default_factory=OtherDrives)

    @property
    def T(self) -> float:
        """Sample time [s]."""
        return float(self.sample_time) if self.sample_time > 0 else float(self.t[1] - self.t[0])

    @property
    def fs(self) -> float:
        """Sample rate [Hz]."""
        return 1.0 / self.T

    def where(self, k: int) -> str:
        """'row N' (CSV line) or 'message N' (MCAP) of sample k."""
        return self.source.where(k) if self.source is not None else f"sample {k + 1}"


def _regression(t: np.ndarray) -> tuple[float, float]:
    """Least-squares line t_k = a + T k over all samples, in blocks (no index array of the record's length)."""
    n = len(t)
    kbar = (n - 1) / 2.0
    tbar = float(np.mean(t))
    sxy = 0.0
    for s in range(0, n, _BLOCK):
        e = min(n, s + _BLOCK)
        sxy += float(np.dot(np.arange(s, e) - kbar, t[s:e] - tbar))
    sxx = n * (n * n - 1) / 12.0
    T = sxy / sxx
    return tbar - T * kbar, T


def printed_resolution(v: np.ndarray) -> np.ndarray:
    """Per value: 10^-d for the fewest decimals d (0-12) that print it exactly; 1e-13 for more."""
    v = np.asarray(v, dtype=np.float64)
    res = np.full(len(v), 1e-13)
    todo = np.ones(len(v), bool)
    for d in range(0, 13):
        s = v[todo] * 10.0**d
        ok = np.abs(s - np.rint(s)) <= 1e-6 + 4 * np.finfo(float).eps * np.abs(s)
        idx = np.nonzero(todo)[0][ok]
        res[idx] = 10.0**-d
        todo[idx] = False
        if not todo.any():
            break
    return res


def uniform_time(cols: RecordColumns) -> tuple[np.ndarray, float, list[str]]:
    """(uniform grid [s], step T [s], notes) of the record's timestamps; MeasuredError if not uniform.
    The grid is written over ``cols.t``.

    Each timestamp may sit up to half its printed resolution (the fewest decimals that print it) plus
    the clock jitter off the fitted grid; a step between two rows up to the sum of theirs."""
    path, t = cols.path, cols.t
    n = len(t)
    a, T = _regression(t)
    if not T > 0:
        raise MeasuredError(f"{path}: time does not advance (first and last timestamps in the wrong order or equal)")
    ulp = 4 * np.finfo(float).eps * max(abs(float(t[0])), abs(float(t[-1])))
    meds = []
    worst = 0.0
    for s in range(0, n, _BLOCK):
        e = min(n, s + _BLOCK)
        lo = max(0, s - 1)
        tb = t[lo:e]
        res = printed_resolution(tb)
        meds.append(float(np.median(res)))
        tol = 0.5 * res * (1 + 1e-6) + JITTER * T + ulp
        dt = np.diff(tb)
        back = np.nonzero((dt < 0) | ((dt == 0) & (res[1:] < T)))[0]
        if len(back):
            k = lo + int(back[0]) + 1
            raise MeasuredError(f"{path}: {cols.where(k)}: time is not increasing "
                                f"(t = {t[k] + cols.t_origin:.10g} s after {t[k - 1] + cols.t_origin:.10g} s)")
        # a single bad step (gap, repeated row) is named where it happens; a slow departure (clock
        # rate change) where it first leaves the grid
        badstep = np.nonzero(np.abs(dt - T) > tol[1:] + tol[:-1])[0]
        dev = np.abs(tb - (a + T * np.arange(lo, e)))
        worst = max(worst, float(dev.max()))
        off = np.nonzero(dev > tol)[0]
        if len(badstep) or len(off):
            k = lo + (int(badstep[0]) + 1 if len(badstep) else int(off[0]))
            j = k - lo
            step = float(t[k] - t[k - 1]) if k > 0 else float(t[1] - t[0])
            printed = f"printed to {res[j]:.3g} s" if res[j] > 1e-13 else "printed in full"
            raise MeasuredError(f"{path}: {cols.where(k)}: non-uniform sampling (step {step:.6g} s, expected "
                                f"{T:.6g} s fitted to all {n} timestamps; this one {printed}, "
                                f"{dev[j]:.3g} s off the grid, {tol[j]:.3g} s accepted)")
    res_med = float(np.median(meds))
    cols.t_resolution = res_med
    notes = []
    if worst > JITTER * T:
        notes.append(f"timestamps are printed to {res_med:.3g} s: sample time {T:.9g} s ({1 / T:.7g} Hz) "
                     f"fitted to all {n} of them")
    if cols.t_origin:
        notes.append(f"timestamps on an absolute clock (first {cols.t_origin:.17g} s): t counted from the first sample")
    # the uniform grid replaces the timestamps in place (no second time column on long records)
    for s in range(0, n, _BLOCK):
        e = min(n, s + _BLOCK)
        t[s:e] = a + T * np.arange(s, e, dtype=np.float64)
    return t, T, notes


def _absmax(v: np.ndarray) -> float:
    """max |v| without a temporary of the record's length."""
    return max(abs(float(np.max(v))), abs(float(np.min(v))))


def from_columns(cols: RecordColumns) -> MeasuredRun:
    """Checks of length and sampling; unit hints as warnings."""
    path = cols.path
    n = len(cols.t)
    if n < MIN_SAMPLES:
        raise MeasuredError(f"{path}: too short to fit: {n} samples (need at least {MIN_SAMPLES})")
    t, T, notes = uniform_time(cols)
    if 1.0 / T < MIN_RATE_HZ * (1 - 1e-9):
        raise MeasuredError(f"{path}: sample rate {1 / T:.6g} Hz is below {MIN_RATE_HZ:g} Hz")
    warn = list(cols.notes) + notes
    xr = float(np.ptp(cols.x))
    if 1e-3 < xr <= 1.0:
        warn.append(f"displacement spans {xr:.3g} 'm': it looks like micrometres; x must be in metres")
    if cols.i is not None:
        imax = _absmax(cols.i)
        if 0.1 < imax <= 10.0:
            warn.append(f"current reaches {imax:.3g} 'A': it looks like microamperes; i must be in amperes")
    umax = _absmax(cols.u)
    if 0 < umax < 1e-3:
        warn.append("voltage never exceeds 1 mV: is u in volts (actuator voltage, DAC output times amplifier gain)?")
    if n > LAZY_TIME_SAMPLES:   # the grid replaces the column (one float64 copy of the record less)
        t = UniformTime(t[0], T, n)
    for name, v in zip(cols.drives.names, cols.drives.values.T):
        vmax = _absmax(v)
        if 0 < vmax < 1e-3:
            warn.append(f"other drive {name} never exceeds 1 mV: is it in volts, like u?")
    run = MeasuredRun(path, t, cols.u, cols.x, cols.i, warn, sample_time=T, t_origin=cols.t_origin,
                      t_resolution=cols.t_resolution, source=cols, drives=cols.drives)
    # the source keeps its row numbers only: a column the checks drop is then freed
    cols.t = cols.u = cols.x = cols.i = None
    cols.drives = OtherDrives()
    return run


def read_run(path: str | Path, *, check: bool = False) -> MeasuredRun:
    """Read a measured run (CSV[.gz] or piezorun .mcap); with ``check``, refuse what cannot be fitted
    (analysis/record_checks.py: dead sensor, unexcited stage, unrelated output, unphysical values) and
    drop a dead current column with a warning."""
    path = Path(path)
    if not path.is_file():
        raise MeasuredError(f"{path}: {'not a file' if path.exists() else 'no such file'}")
    try:
        if is_mcap(path) or path.suffix == ".mcap":
            cols = read_mcap_columns(path)
        else:
            cols = read_csv_columns(path)
    except RecordFileError as exc:
        raise MeasuredError(str(exc)) from None
    except OSError as exc:
        raise MeasuredError(f"{path}: cannot read ({exc.strerror or exc})") from None
    run = from_columns(cols)
    if check:
        from .record_checks import check_record

        run.warnings += check_record(run)
    return run
