"""`piezorun compare`: two summary tables side by side."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import fail

app = typer.Typer()


@app.command()
def compare(
    a: Annotated[Path, typer.Argument(metavar="A", help="reference summary.csv")],
    b: Annotated[Path, typer.Argument(metavar="B", help="summary.csv to check")],
    rtol: Annotated[float, typer.Option(min=0.0, help="relative tolerance on the RMS columns")] = 0.05,
) -> None:
    """Side-by-side RMS of two summary tables; exit 1 if they differ beyond RTOL or scenarios differ,
    2 on unreadable input."""
    from ..io.compare import CompareError, compare_tables

    try:
        lines, same = compare_tables(a, b, rtol)
    except CompareError as exc:
        fail(str(exc))
    for line in lines:
        typer.echo(line)
    raise typer.Exit(0 if same else 1)
