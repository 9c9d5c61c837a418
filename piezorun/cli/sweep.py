"""`piezorun sweep`: grids / random samples of config fields x seeds on Dask."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from .choices import ScenarioName
from .common import fail, safe_name, writable_dir
from .progress import Progress

app = typer.Typer()


@app.command()
def sweep(
    config: Annotated[Path, typer.Argument(metavar="SWEEP", help="sweep config (TOML): base config, axes, seeds, mode")],
    scheduler: Annotated[Optional[str], typer.Option(help="address of a running Dask scheduler, tcp://HOST:PORT")] = None,
    workers: Annotated[int, typer.Option(min=1, help="worker processes of the local cluster")] = 2,
    out: Annotated[Optional[Path], typer.Option(help="output folder [default: results/sweep_<name>/]")] = None,
    seed: Annotated[Optional[int], typer.Option(help="first noise seed, instead of the base config's seed")] = None,
    scenario: Annotated[
        Optional[list[ScenarioName]], typer.Option("--scenario", "-s", help="run only this scenario, instead of "
                                                   "the sweep file's scenarios (repeatable)")
    ] = None,
) -> None:
    """Run a sweep / Monte Carlo of the Table 4 scenarios on Dask; resumes where it stopped
    (cases.parquet, keyed by each case's resolved config)."""
    from ..experiments.sweep import SweepError, default_out, run_sweep

    if out is None:
        safe_name(config.stem, "sweep file name")
        out = default_out(config)
    writable_dir(out)
    with Progress("sweep") as bar:
        def step(done, total, failed):
            bar.update(done, total, f"cases ({failed} failed)")

        try:
            # run_sweep checks every axis and case before it submits anything
            out_dir, ran, skipped = run_sweep(config, out, scheduler, workers, step, seed=seed,
                                              scenarios=[s.value for s in scenario] if scenario else None)
        except SweepError as exc:
            bar.stop()
            fail(str(exc))
        except KeyboardInterrupt:
            bar.stop()
            typer.echo("interrupted: finished cases are in cases.parquet; rerun to resume", err=True)
            raise typer.Exit(130)
    typer.echo(f"{ran} cases run, {skipped} already done; wrote {out_dir / 'cases.parquet'} and summary.csv/.md")
    failed = failed_cases(out_dir / "cases.parquet")
    if (out_dir / "claims.csv").exists():
        import pandas as pd

        from ..experiments.sweep import claim_lines

        typer.echo("the paper's claims per swept point (measured position, mean over seeds; claims.md):")
        for line in claim_lines(pd.read_csv(out_dir / "claims.csv")):
            typer.echo(f"  {line}")
    if failed:
        for line in failed:
            typer.echo(f"error: {line}", err=True)
        typer.echo(f"FAIL: {len(failed)} case(s) failed or were invalid (listed above; their rows are in "
                   "cases.parquet); exit 1", err=True)
        raise typer.Exit(1)


def failed_cases(table: Path) -> list[str]:
    """One line per case and scenario of ``table`` (cases.parquet) whose status is ``error`` or
    ``invalid``: its key, axis values, scenario and why."""
    import pandas as pd

    if not table.exists():
        return []
    df = pd.read_parquet(table)
    if "status" not in df:
        return []
    bad = df[df["status"].isin(["error", "invalid"])]
    axes = [c for c in df.columns if c.startswith("axis:") or c == "seed"]
    out = []
    for _, r in bad.iterrows():
        where = ", ".join(f"{c.removeprefix('axis:')} = {r[c]!r}" for c in axes)
        why = " ".join(str(r.get("error", "")).split())
        out.append(f"case {r['case']} ({where}) {r['scenario']}: {r['status']}: {why}")
    return out
