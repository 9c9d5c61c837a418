"""`piezorun view`: open a run's recordings in the Rerun viewer."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from .choices import ScenarioName
from .common import fail

app = typer.Typer()


@app.command()
def view(
    run_dir: Annotated[Path, typer.Argument(metavar="RUN_DIR", help="run folder with <scenario>.rrd files")],
    scenario: Annotated[
        Optional[list[ScenarioName]], typer.Option("--scenario", "-s", help="open only this scenario (repeatable)")
    ] = None,
) -> None:
    """Open a run's recordings in the Rerun viewer (or say how, without a display)."""
    import os
    import shutil
    import subprocess

    from ..io.outdir import listing

    files, notes = [], []
    for name in ([s.value for s in scenario] if scenario else [None]):
        found, why = listing(run_dir, ".rrd", name)
        files += found
        notes += [n for n in why if n not in notes]
        if name is not None and not found:
            fail(f"{run_dir}: no recording {name}.rrd of this run (run `piezorun run CONFIG` with recording on)")
    if not files:
        fail(f"{run_dir}: no .rrd recordings (run `piezorun run CONFIG` with recording on)")
    for n in notes:
        typer.echo(f"warning: {n}", err=True)
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) and sys.platform.startswith("linux"):
        typer.echo("no display here. Open the recordings on a machine with one:")
        typer.echo("  " + " ".join(["rerun", *map(str, files)]))
        typer.echo("or in a browser: rerun --web-viewer " + " ".join(map(str, files)))
        typer.echo("MCAP files (same signals) open in Foxglove: " + " ".join(str(f.with_suffix('.mcap')) for f in files))
        return
    subprocess.Popen([exe, *map(str, files)])
    typer.echo(f"opened {len(files)} recording(s) in the Rerun viewer")
