"""`piezorun export`: a recording as a table a notebook reads in one line."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from .choices import ExportFormat
from .common import fail, writable_dir

app = typer.Typer()


@app.command()
def export(
    file: Annotated[Path, typer.Argument(metavar="FILE", help="recording (.mcap, or .rrd where the SDK allows)")],
    to: Annotated[ExportFormat, typer.Option(help="table format")],
    out: Annotated[Optional[Path], typer.Option(help="output folder [default: the recording's folder]")] = None,
) -> None:
    """Write FILE's signals as one table, FILE's name with .parquet or .csv, one column per signal."""
    from ..io.load import export as export_table

    folder = writable_dir(out if out is not None else file.parent)
    target = folder / f"{file.stem}.{to.value}"
    try:
        written = export_table(file, to.value, target)
    except (OSError, ValueError) as exc:
        # the loader's errors name the file already (LoadError: "<file>: ..."); an OSError may not
        msg = str(exc)
        fail(msg if msg.startswith(f"{file}: ") else f"{file}: {msg}")
    typer.echo(f"wrote {written or target}")
