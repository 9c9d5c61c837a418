"""`piezorun check`: validate a config and print what it resolves to."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import fail, load_config

app = typer.Typer()


@app.command()
def check(config: Annotated[Path, typer.Argument(metavar="CONFIG", help="experiment config (TOML)")]) -> None:
    """Validate CONFIG and print the resolved parameters with units. Exit 0 valid, 2 invalid."""
    from ..experiments.describe import resolved

    cfg = load_config(config)
    rows = resolved(cfg)
    import math

    bad = [f"{config}: derived {name} = {value} {unit} is not finite: a value is far outside its physical range"
           for name, value, unit in rows if not math.isfinite(value)]
    if bad:
        fail("\n".join(bad))
    typer.echo(f"{config}: valid (experiment '{cfg.name}', seed {cfg.seed})")
    width = max(len(n) for n, _, _ in rows)
    for name, value, unit in rows:
        typer.echo(f"  {name:<{width}}  {value:>14.6g}  {unit}")
    from ..experiments.describe import calibrations

    tags = calibrations(Path(config).read_text(encoding="utf-8"))
    typer.echo(f"calibrations (the project's choices, not the paper's; # CALIBRATION in {config}): {len(tags)}")
    for key, why in tags:
        typer.echo(f"  {key}: {why}")
