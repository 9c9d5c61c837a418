"""`piezorun simulate`: a measured run of the simulated unit, as a lab's CSV."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import fail, load_config, warn, writable_file
from .progress import Progress
from .run import with_seed

app = typer.Typer()


@app.command()
def simulate(
    config: Annotated[Path, typer.Argument(metavar="CONFIG", help="config with a [measurement] section")],
    csv: Annotated[Optional[Path], typer.Option(help="measured-run CSV to write (.csv or .csv.gz)  [required]")] = None,
    seed: Annotated[Optional[int], typer.Option(help="noise and excitation seed, instead of the config's seed")] = None,
    out: Annotated[Optional[Path], typer.Option(hidden=True, help="old name of --csv")] = None,
) -> None:
    """Write a measured run (t [s], u [V], x [m], i [A]) of the simulated stage and sensors; the
    config's [measurement] section gives the excitation and the truth plant's effect."""
    from ..analysis.measured import write_csv
    from ..config import ConfigError
    from ..experiments.simulate import simulate_run

    if out is not None:
        if csv is not None:
            fail("--out is the old name of --csv: give one of them")
        warn("simulate --out FILE is now --csv FILE (--out names folders in the other commands)")
        csv = out
    if csv is None:
        fail("simulate needs --csv FILE.csv[.gz]")
    cfg = with_seed(load_config(config), seed, config)
    if cfg.measurement is None:
        fail(f"{config}: measurement: required for simulate (see configs/measured_run.toml)")
    writable_file(csv, "--csv")
    with Progress("simulate") as bar:
        try:
            cols, _ = simulate_run(cfg, progress=lambda done, total, what: bar.update(done, total, what))
        except ConfigError as exc:   # the measured run's recording DAQ derived from the config
            fail(str(exc))
        bar.phase(f"writing {csv}")
        write_csv(csv, cols, comment=f"piezorun simulate {config.name}: t [s], u [V], x [m]" +
                  (", i [A]" if "i" in cols else ""))
    typer.echo(f"wrote {csv}: {len(cols['t'])} samples at {cfg.measurement.sample_rate_hz:g} Hz")
