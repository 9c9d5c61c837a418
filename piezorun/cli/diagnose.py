"""`piezorun diagnose`: fit the paper's model to a measured run and name what it lacks."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import fail, loaded, warn, writable_dir
from .progress import Progress

app = typer.Typer()


@app.command()
def diagnose(
    file: Annotated[Path, typer.Argument(metavar="FILE", help="measured run: CSV(.gz) with t, u, x[, i], or a piezorun .mcap")],
    out: Annotated[Path, typer.Option(help="output folder")],
    record: Annotated[bool, typer.Option(help="write diagnosis.rrd")] = True,
) -> None:
    """Fit the paper's model, test the residual, name the missing effect (creep, second_resonance,
    actuator_dynamics, drift, periodic_disturbance, none, unexplained), and report before/after."""
    from ..analysis.diagnose import diagnose as run_diagnosis
    from ..analysis.measured import MeasuredError, read_run
    from ..analysis.report import write_outputs

    writable_dir(out)
    try:
        run = read_run(file)
    except MeasuredError as exc:
        fail(str(exc))
    loaded()
    for w in run.warnings:
        warn(w)
    with Progress("diagnose") as bar:
        result = run_diagnosis(run, progress=lambda done, total, what: bar.update(done, total, what))
        write_outputs(result, out, record=record)
    nm = 1e9
    typer.echo(f"effect: {result['effect']}")
    typer.echo(f"  {result['reason']}")
    typer.echo(f"  residual RMS before {result['residual_rms_before'] * nm:.4g} nm, after "
               f"{result['residual_rms_after'] * nm:.4g} nm, noise floor {result['noise_rms'] * nm:.4g} nm")
    typer.echo(f"wrote {out / 'diagnosis.json'}, report.md, plots" + (" and diagnosis.rrd" if record else ""))
