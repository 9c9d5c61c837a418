"""`piezorun diagnose`: fit the paper's model to measured runs of one unit and name what it lacks."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import fail, loaded, warn, writable_dir
from .progress import Progress

app = typer.Typer()


@app.command()
def diagnose(
    files: Annotated[list[Path], typer.Argument(metavar="FILE...", help="measured runs of one unit: CSV(.gz) with "
                                                "t, u, x[, i], or piezorun .mcap files")],
    out: Annotated[Path, typer.Option(help="output folder")],
    record: Annotated[bool, typer.Option(help="write diagnosis.rrd")] = True,
    full_rate: Annotated[bool, typer.Option("--full-rate", help="diagnosis.rrd at every sample (default: "
                                            "decimated for the viewer)")] = False,
) -> None:
    """Fit the paper's model (one set of unit parameters to all records), test the residual, name the
    missing effect (one of the library's, piezorun/effects/; or none, or unexplained), and report
    before/after. Records that cannot be fitted are refused (exit 2)."""
    from ..analysis.diagnose import diagnose as run_diagnosis
    from ..analysis.measured import MeasuredError, read_run
    from ..analysis.report import write_outputs

    writable_dir(out)
    runs = []
    for file in files:
        try:
            runs.append(read_run(file, check=True))
        except MeasuredError as exc:
            fail(str(exc))
    loaded()
    for run in runs:
        for w in run.warnings:
            warn(f"{run.path}: {w}" if len(runs) > 1 else w)
    with Progress("diagnose") as bar:
        try:
            result = run_diagnosis(*runs, progress=lambda done, total, what: bar.update(done, total, what))
        except MeasuredError as exc:
            fail(str(exc))
        bar.phase("writing diagnosis.json, report.md, plots" + (" and diagnosis.rrd" if record else ""))
        write_outputs(result, out, record=record, full_rate=full_rate)
    nm = 1e9
    typer.echo(f"effect: {result.effect}")
    if len(result.effects) > 1:
        typer.echo(f"effects (in the order chosen): {', '.join(e.effect for e in result.effects)}")
    typer.echo(f"  {result.reason}")
    typer.echo(f"  residual RMS before {result.residual_rms_before * nm:.4g} nm, after "
               f"{result.residual_rms_after * nm:.4g} nm, noise floor {result.noise_rms * nm:.4g} nm "
               f"({result.noise_method})")
    typer.echo(f"wrote {out / 'diagnosis.json'}, report.md, plots" + (" and diagnosis.rrd" if record else ""))
