"""Measured-run files: CSV (optionally gzip) with t [s], u [V], x [m] and optional i [A]; or piezorun MCAP.

A file that breaks the contract raises :class:`MeasuredError` with one line naming the file,
the row (1-based line number in the file) and the problem. Suspicious units give warnings.
"""

from __future__ import annotations

import gzip
import io
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REQUIRED = ("t", "u", "x")
MIN_SAMPLES = 2000


class MeasuredError(ValueError):
    """A measured-run file that cannot be used."""


@dataclass
class MeasuredRun:
    path: Path
    t: np.ndarray
    u: np.ndarray
    x: np.ndarray
    i: np.ndarray | None
    warnings: list[str] = field(default_factory=list)

    @property
    def T(self) -> float:
        return float(self.t[1] - self.t[0])


def _open_text(path: Path):
    raw = path.read_bytes()
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError) as exc:
            raise MeasuredError(f"{path}: corrupt gzip data ({exc})") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        raise MeasuredError(f"{path}: not a text (CSV) file") from None


def read_csv(path: Path) -> MeasuredRun:
    text = _open_text(path)
    header = None
    rows: list[list[float]] = []
    cols_idx: dict[str, int] = {}
    for lineno, line in enumerate(io.StringIO(text), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        cells = [c.strip() for c in s.split(",")]
        if header is None:
            header = cells
            missing = [c for c in REQUIRED if c not in header]
            if missing:
                raise MeasuredError(f"{path}: row {lineno}: missing column(s) {', '.join(missing)} "
                                    f"(need t [s], u [V], x [m]; optional i [A])")
            cols_idx = {c: header.index(c) for c in ("t", "u", "x", "i") if c in header}
            continue
        if len(cells) != len(header):
            raise MeasuredError(f"{path}: row {lineno}: {len(cells)} cells, header has {len(header)}")
        vals = []
        for name, j in cols_idx.items():
            try:
                v = float(cells[j])
            except ValueError:
                raise MeasuredError(f"{path}: row {lineno}: column {name}: not a number: {cells[j]!r}") from None
            if not math.isfinite(v):
                raise MeasuredError(f"{path}: row {lineno}: column {name}: {cells[j]} is not a finite number")
            vals.append(v)
        rows.append(vals)
        if len(rows) == 1:
            first_row = lineno
    if header is None:
        raise MeasuredError(f"{path}: no header row")
    if not rows:
        raise MeasuredError(f"{path}: no data rows")
    a = np.array(rows)
    data = {name: a[:, k] for k, name in enumerate(cols_idx)}
    return _check(path, data, first_row)


def read_mcap(path: Path) -> MeasuredRun:
    from ..io.mcap_writer import read

    try:
        names, values, _ = read(path)
    except Exception as exc:  # noqa: BLE001
        raise MeasuredError(f"{path}: not a readable piezorun MCAP recording ({exc})") from None
    col = {n: k for k, n in enumerate(names)}
    for need in ("t", "u_act", "x_meas"):
        if need not in col:
            raise MeasuredError(f"{path}: MCAP recording has no field {need}")
    data = {"t": values[:, col["t"]], "u": values[:, col["u_act"]], "x": values[:, col["x_meas"]]}
    if "i_meas" in col:
        data["i"] = values[:, col["i_meas"]]
    keep = np.all(np.isfinite(np.stack(list(data.values()), axis=1)), axis=1)
    data = {k: v[keep] for k, v in data.items()}
    return _check(path, data, 1)


def _check(path: Path, data: dict[str, np.ndarray], first_row: int) -> MeasuredRun:
    t = data["t"]
    n = len(t)
    if n < MIN_SAMPLES:
        raise MeasuredError(f"{path}: too short to fit: {n} samples (need at least {MIN_SAMPLES})")
    dt = np.diff(t)
    bad = np.nonzero(dt <= 0)[0]
    if len(bad):
        raise MeasuredError(f"{path}: row {first_row + bad[0] + 1}: time is not increasing")
    T = np.median(dt)
    off = np.nonzero(np.abs(dt - T) > 1e-3 * T + 1e-12)[0]
    if len(off):
        raise MeasuredError(f"{path}: row {first_row + off[0] + 1}: non-uniform sampling "
                            f"(step {dt[off[0]]:.6g} s, expected {T:.6g} s)")
    if 1.0 / T < 999.0:
        raise MeasuredError(f"{path}: sample rate {1 / T:.6g} Hz is below 1 kHz")
    warn = []
    xr = np.ptp(data["x"])
    if xr > 1e-3:
        warn.append(f"displacement spans {xr:.3g} 'm': it looks like micrometres; x must be in metres")
    if "i" in data and np.max(np.abs(data["i"])) > 0.1:
        warn.append(f"current reaches {np.max(np.abs(data['i'])):.3g} 'A': it looks like microamperes; i must be in amperes")
    if np.max(np.abs(data["u"])) < 1e-3:
        warn.append("voltage never exceeds 1 mV: is u in volts (actuator voltage, DAC output times amplifier gain)?")
    return MeasuredRun(path, t, data["u"], data["x"], data.get("i"), warn)


def read_run(path: str | Path) -> MeasuredRun:
    path = Path(path)
    if not path.is_file():
        raise MeasuredError(f"{path}: no such file")
    if path.suffix == ".mcap":
        return read_mcap(path)
    return read_csv(path)


def write_csv(path: str | Path, cols: dict[str, np.ndarray], comment: str = "") -> None:
    """Atomic CSV (gzip if the name ends in .gz) with a header row; full double precision."""
    path = Path(path)
    names = list(cols)
    arr = np.stack([cols[n] for n in names], axis=1)
    buf = io.StringIO()
    if comment:
        for line in comment.splitlines():
            buf.write(f"# {line}\n")
    buf.write(",".join(names) + "\n")
    np.savetxt(buf, arr, delimiter=",", fmt="%.17g")
    data = buf.getvalue().encode()
    if path.name.endswith(".gz"):
        data = gzip.compress(data, mtime=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)
