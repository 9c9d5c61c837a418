"""Compare two summary tables (CI gate): RMS per scenario within a relative tolerance.

Reads both formats: RMS in nm (``rms_nm``, ``rms_measured_nm``, full precision) and the older
µm columns (``rms_um``, ``rms_measured_um``, 4 significant digits), compared in nm."""

from __future__ import annotations

import math
from pathlib import Path

from .tables import read_csv

RMS_COLUMNS = ("rms_nm", "rms_measured_nm")
# older tables: column -> (the column it stands for, factor to nm)
LEGACY = {"rms_um": ("rms_nm", 1e3), "rms_measured_um": ("rms_measured_nm", 1e3)}


class CompareError(ValueError):
    """Unreadable input; one line naming the file."""


def _load(path: Path) -> tuple[dict[str, dict[str, str]], dict[str, tuple[str, float]]]:
    """Rows by scenario, and for each RMS column the file's column and its factor to nm."""
    try:
        cols, rows = read_csv(path)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise CompareError(f"{path}: cannot read: {exc}") from None
    where = {c: (c, 1.0) for c in RMS_COLUMNS if c in cols}
    where.update({new: (old, f) for old, (new, f) in LEGACY.items() if old in cols and new not in where})
    for c in ("scenario", *RMS_COLUMNS):
        if c not in cols and c not in where:
            raise CompareError(f"{path}: not a piezorun summary table (no column '{c}')")
    return {r["scenario"]: r for r in rows}, where


def _num(path: Path, scenario: str, col: str, text: str) -> float:
    if text == "":
        return math.nan
    try:
        return float(text)
    except ValueError:
        raise CompareError(f"{path}: scenario {scenario}, column {col}: not a number: {text!r}") from None


def compare_tables(a: str | Path, b: str | Path, rtol: float) -> tuple[list[str], bool]:
    """Printable lines and whether every RMS agrees within rtol and the scenario sets match."""
    a, b = Path(a), Path(b)
    (ta, wa), (tb, wb) = _load(a), _load(b)
    import pandas as pd

    rows = []
    same = True
    for sc in sorted(set(ta) | set(tb), key=lambda s: (s not in ta, s)):
        row: dict[str, object] = {"scenario": sc}
        if sc not in ta or sc not in tb:
            same = False
            row["note"] = f"only in {'A' if sc in ta else 'B'}"
            rows.append(row)
            continue
        for c in RMS_COLUMNS:
            va = _num(a, sc, wa[c][0], ta[sc][wa[c][0]]) * wa[c][1]
            vb = _num(b, sc, wb[c][0], tb[sc][wb[c][0]]) * wb[c][1]
            if math.isnan(va) and math.isnan(vb):
                rel, ok = 0.0, True
            elif math.isnan(va) or math.isnan(vb):
                rel, ok = math.inf, False
            else:
                rel = abs(vb - va) / max(abs(va), 1e-300)
                ok = rel <= rtol
            same &= ok
            row[f"{c} A"], row[f"{c} B"] = f"{va:.6g}", f"{vb:.6g}"
            row[f"{c} rel diff"] = f"{rel:.2%}" + ("" if ok else " !")
        rows.append(row)
    # pandas pads every column to its widest cell, header included (the hand-padded header ran together)
    cols = ["scenario"] + [f"{c} {k}" for c in RMS_COLUMNS for k in ("A", "B", "rel diff")]
    if any("note" in r for r in rows):
        cols.append("note")
    lines = pd.DataFrame(rows, columns=cols).fillna("").to_string(index=False).splitlines()
    from .outdir import file_note

    lines += [f"note: {label}: {n}" for label, p in (("A", a), ("B", b)) if (n := file_note(p)) is not None]
    lines.append("same within rtol" if same else f"DIFFERENT (rtol {rtol:g})")
    return lines, same
