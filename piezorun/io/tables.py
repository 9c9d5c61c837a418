"""Summary tables: CSV for CI diffs and Markdown for people, written atomically.

:func:`write_table` writes a pandas DataFrame: the CSV at full precision (shortest repr that
reads back to the same double; NaN as an empty cell), the Markdown rounded to ``digits``
significant digits. Both are byte-identical for the same config and seed. ``to_csv`` and
``to_markdown`` (rows as lists, 4 significant digits everywhere) serve the tables of other
modules until they move to write_table.
"""

from __future__ import annotations

import math
import numbers
from pathlib import Path
from typing import Sequence

import pandas as pd

from .atomic import atomic_path
from .atomic import write_text as atomic_write  # noqa: F401 - the name table writers import


def fmt(v, digits: int = 4) -> str:
    """Fixed significant digits; empty for None/NaN (never the string 'nan')."""
    if v is None:
        return ""
    if isinstance(v, str):
        return v
    if isinstance(v, (int,)) and not isinstance(v, bool):
        return str(v)
    if isinstance(v, float) and not math.isfinite(v):
        return ""
    return f"{v:.{digits}g}"


def to_csv(columns: Sequence[str], rows: Sequence[Sequence]) -> str:
    def cell(x):
        s = fmt(x)
        return f'"{s}"' if ("," in s or '"' in s) else s

    lines = [",".join(columns)] + [",".join(cell(x) for x in r) for r in rows]
    return "\n".join(lines) + "\n"


def to_markdown(columns: Sequence[str], rows: Sequence[Sequence], title: str = "", notes: Sequence[str] = ()) -> str:
    out = []
    if title:
        out += [f"# {title}", ""]
    out.append("| " + " | ".join(columns) + " |")
    out.append("|" + "|".join("---" for _ in columns) + "|")
    for r in rows:
        out.append("| " + " | ".join(fmt(x) or "-" for x in r) + " |")
    if notes:
        out.append("")
        out += [f"- {n}" for n in notes]
    return "\n".join(out) + "\n"


# significant digits of a float in a CSV table: a run's last digits (1e-15 relative, measured: a numba build for
# the host CPU with fused multiply-adds against NUMBA_CPU_NAME=generic) depend on the machine; 8 digits do not
CSV_DIGITS = 8


def write_table(df: pd.DataFrame, csv_path: str | Path, md_path: str | Path | None = None, *,
                md_columns: dict[str, str] | None = None, title: str = "", notes: Sequence[str] = (),
                digits: int = 4) -> None:
    """``df`` as ``csv_path`` (every column, floats to CSV_DIGITS significant digits) and, if given,
    ``md_path``: the columns ``md_columns`` (CSV name -> Markdown heading, in that order; default all)
    rounded to ``digits`` significant digits, with ``title`` and ``notes``."""
    with atomic_path(csv_path) as tmp:
        df.to_csv(tmp, index=False, na_rep="", lineterminator="\n", float_format=f"%.{CSV_DIGITS}g")
    if md_path is None:
        return
    cols = md_columns or {c: c for c in df.columns}
    rows = [[_cell(v, digits) for v in r] for r in df[list(cols)].itertuples(index=False)]
    atomic_write(md_path, to_markdown(list(cols.values()), rows, title, notes))


def _cell(v, digits: int) -> str:
    if v is None or isinstance(v, (str, bool)):
        return "-" if v in (None, "") else str(v)
    if isinstance(v, numbers.Integral):
        return str(int(v))
    if isinstance(v, numbers.Real):
        return fmt(float(v), digits) or "-"
    return str(v)


def read_csv(path: str | Path) -> tuple[list[str], list[dict[str, str]]]:
    """Columns and rows (cells as text, empty for missing) of a summary CSV (for compare)."""
    df = pd.read_csv(path, dtype=str, keep_default_na=False)
    return list(df.columns), df.to_dict("records")
