"""Summary tables: CSV for CI diffs and Markdown for people, written atomically.

Numbers are formatted with a fixed number of significant digits so that the same
config and seed give byte-identical files.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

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


def read_csv(path: str | Path) -> tuple[list[str], list[dict[str, str]]]:
    """Columns and rows of a summary CSV (for compare)."""
    import csv

    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
        return list(reader.fieldnames or []), rows
