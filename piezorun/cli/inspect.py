"""`piezorun inspect`: what a recording holds."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import fail

app = typer.Typer()


@app.command("inspect")
def inspect_cmd(file: Annotated[Path, typer.Argument(metavar="FILE", help="recording (.rrd or .mcap)")]) -> None:
    """List a recording's signals with units, its sample count and duration; recovers the complete
    chunks of a truncated MCAP."""
    from ..io.inspect import RecordingError, inspect

    try:
        info = inspect(file)
    except RecordingError as exc:
        fail(str(exc))
    typer.echo(f"{info.path}: {info.kind}, {info.samples} samples, {info.duration:.6g} s, {len(info.signals)} signals"
               + ("" if info.complete else " (incomplete)"))
    for note in info.notes:
        typer.echo(f"  note: {note}")
    width = max((len(n) for n, _ in info.signals), default=0)
    for name, unit in info.signals:
        typer.echo(f"  {name:<{width}}  [{unit}]")
