"""Summary tables: CSV for CI diffs and Markdown for people, written atomically.

:func:`write_table` writes a pandas DataFrame or a :class:`Records` table (the same rows without
pandas: `piezorun run` then never imports it, ~0.3 s and ~40 MB): the CSV at CSV_DIGITS significant
digits (NaN as an empty cell), the Markdown rounded to ``digits`` significant digits, the same bytes
for both kinds of table (tests/test_tables_records.py). Both are byte-identical for the same config and
seed. ``to_csv`` and ``to_markdown`` (rows as lists, 4 significant digits everywhere) serve the tables of
other modules until they move to write_table.
"""

from __future__ import annotations

import csv
import io
import math
import numbers
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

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


def _is_nan(v: Any) -> bool:
    return v is None or (isinstance(v, numbers.Real) and not isinstance(v, numbers.Integral) and math.isnan(v))


def _kind(values: Sequence[Any]) -> str:
    """A column's kind as a pandas DataFrame built from the same rows infers its dtype: ``bool`` (all
    booleans), ``int`` (all integers), ``float`` (numbers, NaN or None among them: integers become
    floats), else ``object`` (text; None and NaN are missing)."""
    if values and all(isinstance(v, (bool, np.bool_)) for v in values):
        return "bool"
    if any(isinstance(v, (bool, np.bool_)) for v in values):
        return "object"
    if values and all(isinstance(v, numbers.Integral) for v in values):
        return "int"
    if all(isinstance(v, numbers.Real) or v is None for v in values) and any(v is not None for v in values):
        return "float"
    return "object"


@dataclass(frozen=True)
class Records:
    """A table as rows of Python values, for :func:`write_table` without pandas: ``columns`` in order,
    ``rows`` one sequence of values per row; each column's values take the kind a pandas DataFrame of the
    same rows would give them (:func:`_kind`), so the files come out the same."""

    columns: tuple[str, ...]
    rows: tuple[tuple[Any, ...], ...]

    @classmethod
    def from_dicts(cls, rows: Sequence[Mapping[str, Any]]) -> "Records":
        """Rows as dicts (as ``pandas.DataFrame(rows)``): the columns in order of first appearance, a key
        a row lacks is missing (NaN) there."""
        cols = list(dict.fromkeys(k for r in rows for k in r))
        return cls(tuple(cols), tuple(tuple(r.get(c) for c in cols) for r in rows))

    @classmethod
    def from_rows(cls, rows: Sequence[Sequence[Any]], columns: Sequence[str]) -> "Records":
        """Rows as lists in the order of ``columns`` (as ``pandas.DataFrame(rows, columns=columns)``)."""
        return cls(tuple(columns), tuple(tuple(r) for r in rows))

    def column(self, name: str) -> tuple[str, list[Any]]:
        """(kind, values) of column ``name``: the values as that kind holds them (float: every value a
        float, NaN for missing; object: None for missing)."""
        j = self.columns.index(name)
        values = [r[j] for r in self.rows]
        kind = _kind(values)
        if kind == "float":
            return kind, [math.nan if v is None else float(v) for v in values]
        if kind == "int":
            return kind, [int(v) for v in values]
        if kind == "bool":
            return kind, [bool(v) for v in values]
        return kind, [None if _is_nan(v) else v for v in values]

    def csv(self, digits: int = CSV_DIGITS) -> str:
        """The CSV text: pandas' ``to_csv(index=False, na_rep="", lineterminator="\\n",
        float_format=f"%.{digits}g")`` of the same rows (the csv module's minimal quoting, as pandas')."""
        cells = []
        for name in self.columns:
            kind, values = self.column(name)
            if kind == "float":
                cells.append(["" if math.isnan(v) else f"%.{digits}g" % v for v in values])
            else:
                cells.append(["" if v is None else str(v) for v in values])
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n", quoting=csv.QUOTE_MINIMAL)
        w.writerow(self.columns)
        w.writerows(zip(*cells))
        return buf.getvalue()


def write_table(df, csv_path: str | Path, md_path: str | Path | None = None, *,
                md_columns: dict[str, str] | None = None, title: str = "", notes: Sequence[str] = (),
                digits: int = 4) -> None:
    """``df`` (a pandas DataFrame or :class:`Records`) as ``csv_path`` (every column, floats to CSV_DIGITS
    significant digits) and, if given, ``md_path``: the columns ``md_columns`` (CSV name -> Markdown
    heading, in that order; default all) rounded to ``digits`` significant digits, with ``title`` and ``notes``."""
    if isinstance(df, Records):
        atomic_write(csv_path, df.csv())
    else:
        with atomic_path(csv_path) as tmp:
            df.to_csv(tmp, index=False, na_rep="", lineterminator="\n", float_format=f"%.{CSV_DIGITS}g")
    if md_path is None:
        return
    cols = md_columns or {c: c for c in df.columns}
    if isinstance(df, Records):
        rows = [[_cell(v, digits) for v in r] for r in zip(*(df.column(c)[1] for c in cols))]
    else:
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
    import pandas as pd

    df = pd.read_csv(path, dtype=str, keep_default_na=False)
    return list(df.columns), df.to_dict("records")
