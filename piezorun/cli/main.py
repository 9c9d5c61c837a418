"""piezorun command line: parses arguments, calls the library, maps errors to exit codes."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from .. import config as configmod

app = typer.Typer(
    help="Batch experiment runner for piezoelectric nanopositioner tracking control.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root(ctx: typer.Context) -> None:
    """piezorun: simulate, run and diagnose piezo nanopositioner control experiments."""
    import gc

    # a command's gc.freeze (see loaded) ends with it, also when the CLI is called in-process
    ctx.call_on_close(gc.unfreeze)


def fail(message: str, code: int = 2) -> None:
    """One line on stderr, then exit with ``code`` (2: bad input)."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def loaded(*modules: str) -> None:
    """Import the modules (relative to piezorun) a command will use, then ``gc.freeze()`` all that is
    loaded: the run's full collections then scan only what the run allocates, not the ~1e6 objects
    of numba, scipy, rerun and matplotlib (0.1-0.2 s per collection, several per run)."""
    import gc
    import importlib

    for m in modules:
        importlib.import_module(m, "piezorun")
    gc.freeze()


def load_config(path: Path) -> configmod.Config:
    """The single config loader of every command."""
    try:
        return configmod.load(path)
    except configmod.ConfigError as exc:
        fail(str(exc))


@app.command()
def check(config: Annotated[Path, typer.Argument(help="experiment config (TOML)")]) -> None:
    """Validate CONFIG and print the resolved parameters with units."""
    from ..experiments.describe import resolved

    cfg = load_config(config)
    typer.echo(f"{config}: valid (experiment '{cfg.name}', seed {cfg.seed})")
    width = max(len(n) for n, _, _ in resolved(cfg))
    for name, value, unit in resolved(cfg):
        typer.echo(f"  {name:<{width}}  {value:>14.6g}  {unit}")


@app.command()
def run(
    config: Annotated[Path, typer.Argument(help="experiment config (TOML)")],
    scenario: Annotated[
        Optional[list[str]], typer.Option("--scenario", "-s", help="run only this scenario (repeatable): ff, ff_hc, iss, iss_hc")
    ] = None,
    out: Annotated[Optional[Path], typer.Option(help="output folder [default: results/<config name>/]")] = None,
    study: Annotated[bool, typer.Option(help="also run the section 9 parameter-error study")] = True,
    record: Annotated[bool, typer.Option(help="write <scenario>.rrd and .mcap recordings")] = True,
    record_every: Annotated[int, typer.Option(min=1, help="keep every N-th sample in the recordings (tables use all)")] = 1,
    plant_effect: Annotated[
        Optional[str], typer.Option(help="closing the loop: put this effect in the truth plant and compare nominal "
                                    "and augmented compensators (creep, second_resonance, actuator_dynamics, drift, "
                                    "periodic_disturbance); parameters from the config's [plant_effect] or typical")
    ] = None,
    diagnosis: Annotated[
        Optional[Path], typer.Option(help="with --plant-effect: build the augmented model on this diagnosis.json "
                                     "of `piezorun diagnose` instead of the truth plant's parameters")
    ] = None,
) -> None:
    """Run the Table 4 scenarios of CONFIG and write summary tables.

    With --plant-effect NAME (or a [plant_effect] section in CONFIG) the stage has that effect: the
    four scenarios run with the nominal and with the augmented compensators and
    plant_effect_NAME.csv/.md show the tracking RMS before and after.
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from ..experiments.scenarios import NAMES, RUN, by_name
    from ..experiments.table4 import run_table4
    from ..io import RecordingWriteError

    cfg = load_config(config)
    if scenario:
        unknown = [s for s in scenario if s not in NAMES]
        if unknown:
            fail(f"--scenario: unknown scenario {unknown[0]!r} (choose from {', '.join(NAMES)})")
        chosen = [by_name(s) for s in scenario]
    else:
        chosen = list(RUN)
    out_dir = out or Path("results") / cfg.name
    recorder = [".io.recorder"] if record else []
    if plant_effect is not None or cfg.plant_effect is not None:
        loaded(".experiments.plant_effect", *recorder)
        _run_plant_effect(cfg, chosen, out_dir, plant_effect, diagnosis, record, record_every)
        return
    if diagnosis is not None:
        fail("--diagnosis needs --plant-effect (or a [plant_effect] section in the config)")
    loaded(".io.figures", *recorder)
    do_study = study and not scenario
    total = len(chosen) + (4 if do_study else 0)
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  transient=True) as bar:
        task = bar.add_task("scenarios", total=total)

        def step(name, res):
            bar.update(task, advance=1, description=f"{name}: {res.status}")
            if res.status != "ok":
                bar.console.print(f"warning: {res.message}", style="yellow")

        try:
            result = run_table4(cfg, out_dir, chosen, do_study, step, record=record, record_every=record_every)
        except KeyboardInterrupt:
            bar.stop()
            typer.echo(f"interrupted: recordings so far kept as {out_dir}/<scenario>.interrupted.*; "
                       "no summary table written", err=True)
            raise typer.Exit(130)
        except RecordingWriteError as exc:
            bar.stop()
            typer.echo(f"error: {exc}; kept as {out_dir}/<scenario>.interrupted.*; no summary table written",
                       err=True)
            raise typer.Exit(1)
    for r in result.results:
        rms = f"{r.rms * 1e6:.4g} um" if r.status == "ok" else r.status
        typer.echo(f"  {r.scenario.name:8s} RMS {rms}")
    for name, ok, detail in result.checks:
        typer.echo(f"  {'PASS' if ok else 'FAIL'}  {name}: {detail}")
    typer.echo(f"wrote {out_dir / 'summary.csv'} and summary.md" + (" and parameter_error.*" if do_study else ""))


def _run_plant_effect(cfg, chosen, out_dir: Path, name: str | None, diagnosis: Path | None, record: bool,
                      record_every: int) -> None:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from ..experiments import plant_effect as pe

    name = name or cfg.plant_effect.name
    if name not in pe.EFFECT_NAMES:
        fail(f"--plant-effect: unknown effect {name!r} (choose from {', '.join(pe.EFFECT_NAMES)})")
    effect = pe.effect_config(cfg, name)
    try:
        pe.with_plant_effect(cfg, effect)
    except configmod.ConfigError as exc:
        fail(str(exc))
    model, source = effect, "the truth plant's parameters"
    if diagnosis is not None:
        try:
            model = pe.model_from_diagnosis(diagnosis, effect, cfg)
        except pe.DiagnosisError as exc:
            fail(str(exc))
        source = f"the diagnosis {diagnosis}"
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  transient=True) as bar:
        task = bar.add_task("scenarios", total=3 * len(chosen))

        def step(label, res):
            bar.update(task, advance=1, description=f"{label}: {res.status}")
            if res.status != "ok":
                bar.console.print(f"warning: {res.message}", style="yellow")

        try:
            run = pe.run_plant_effect(cfg, effect, out_dir, model, source, chosen, step, record, record_every)
        except KeyboardInterrupt:
            bar.stop()
            typer.echo("interrupted: no plant-effect table written", err=True)
            raise typer.Exit(130)
    typer.echo(f"plant effect: {pe.describe(effect)}")
    typer.echo(f"augmented model from {source}")
    for b0, b, a in zip(run.base, run.before, run.after):
        fmt = lambda r: f"{r.rms * 1e6:.4g}" if r.status == "ok" else r.status  # noqa: E731
        typer.echo(f"  {b.scenario.name:8s} RMS [um]  no effect {fmt(b0)}  nominal {fmt(b)}  augmented {fmt(a)}")
    typer.echo(f"wrote {out_dir / f'plant_effect_{name}.csv'} and .md")


@app.command()
def compare(
    a: Annotated[Path, typer.Argument(help="reference summary.csv")],
    b: Annotated[Path, typer.Argument(help="summary.csv to check")],
    rtol: Annotated[float, typer.Option(min=0.0, help="relative tolerance on the RMS columns")] = 0.05,
) -> None:
    """Side-by-side RMS of two summary tables; exit 1 if they differ beyond RTOL or scenarios differ."""
    from ..io.compare import CompareError, compare_tables

    try:
        lines, same = compare_tables(a, b, rtol)
    except CompareError as exc:
        fail(str(exc))
    for line in lines:
        typer.echo(line)
    raise typer.Exit(0 if same else 1)


@app.command("inspect")
def inspect_cmd(file: Annotated[Path, typer.Argument(help="recording (.rrd or .mcap)")]) -> None:
    """List a recording's signals with units, its sample count and duration."""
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


@app.command()
def view(
    run_dir: Annotated[Path, typer.Argument(help="run folder with <scenario>.rrd files")],
    scenario: Annotated[Optional[str], typer.Option(help="open only this scenario")] = None,
) -> None:
    """Open a run's recordings in the Rerun viewer (or say how, without a display)."""
    import os
    import shutil
    import subprocess

    files = sorted(run_dir.glob(f"{scenario}.rrd" if scenario else "*.rrd"))
    files = [f for f in files if not f.name.startswith(".")]
    if not files:
        fail(f"{run_dir}: no {'recording ' + scenario + '.rrd' if scenario else '.rrd recordings'} "
             "(run `piezorun run CONFIG` with recording on)")
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    cmd = [exe, *map(str, files)]
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) and sys.platform.startswith("linux"):
        typer.echo("no display here. Open the recordings on a machine with one:")
        typer.echo("  " + " ".join(["rerun", *map(str, files)]))
        typer.echo("or in a browser: rerun --web-viewer " + " ".join(map(str, files)))
        typer.echo("MCAP files (same signals) open in Foxglove: " + " ".join(str(f.with_suffix('.mcap')) for f in files))
        return
    subprocess.Popen(cmd)
    typer.echo(f"opened {len(files)} recording(s) in the Rerun viewer")


@app.command()
def simulate(
    config: Annotated[Path, typer.Argument(help="config with a [measurement] section")],
    out: Annotated[Path, typer.Option(help="measured-run CSV to write (.csv or .csv.gz)")],
    seed: Annotated[Optional[int], typer.Option(help="override the config's seed")] = None,
) -> None:
    """Write a measured run (t, u, x, i) of the simulated stage and sensors."""
    from ..analysis.measured import write_csv
    from ..experiments.simulate import simulate_run

    cfg = load_config(config)
    if cfg.measurement is None:
        fail(f"{config}: measurement: required for simulate (see configs/measured_run.toml)")
    cols, _ = simulate_run(cfg, seed)
    write_csv(out, cols, comment=f"piezorun simulate {config.name}: t [s], u [V], x [m]" +
              (", i [A]" if "i" in cols else ""))
    typer.echo(f"wrote {out}: {len(cols['t'])} samples at {cfg.measurement.sample_rate_hz:g} Hz")


@app.command()
def diagnose(
    file: Annotated[Path, typer.Argument(help="measured run: CSV(.gz) with t, u, x[, i], or a piezorun .mcap")],
    out: Annotated[Path, typer.Option(help="output folder")],
    record: Annotated[bool, typer.Option(help="write diagnosis.rrd")] = True,
) -> None:
    """Fit the paper's model, test the residual, name the missing effect, and report before/after."""
    from ..analysis.diagnose import diagnose as run_diagnosis
    from ..analysis.measured import MeasuredError, read_run
    from ..analysis.report import write_outputs

    try:
        run = read_run(file)
    except MeasuredError as exc:
        fail(str(exc))
    loaded()
    for w in run.warnings:
        typer.echo(f"warning: {w}", err=True)
    result = run_diagnosis(run)
    write_outputs(result, out, record=record)
    nm = 1e9
    typer.echo(f"effect: {result['effect']}")
    typer.echo(f"  {result['reason']}")
    typer.echo(f"  residual RMS before {result['residual_rms_before'] * nm:.4g} nm, after "
               f"{result['residual_rms_after'] * nm:.4g} nm, noise floor {result['noise_rms'] * nm:.4g} nm")
    typer.echo(f"wrote {out / 'diagnosis.json'}, report.md, plots" + (" and diagnosis.rrd" if record else ""))


@app.command()
def sweep(
    config: Annotated[Path, typer.Argument(help="sweep config (TOML): base config, axes, seeds, mode")],
    scheduler: Annotated[Optional[str], typer.Option(help="address of a running Dask scheduler, tcp://HOST:PORT")] = None,
    workers: Annotated[int, typer.Option(min=1, help="worker processes of the local cluster")] = 2,
    out: Annotated[Optional[Path], typer.Option(help="output folder [default: results/sweep_<name>/]")] = None,
) -> None:
    """Run a sweep / Monte Carlo of the Table 4 scenarios on Dask; resumes where it stopped."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from ..experiments.sweep import SweepError, run_sweep

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  transient=True) as bar:
        task = bar.add_task("cases", total=None)

        def step(done, total, failed):
            bar.update(task, completed=done, total=total, description=f"cases ({failed} failed)")

        try:
            # run_sweep checks every axis and case before it submits anything
            out_dir, ran, skipped = run_sweep(config, out, scheduler, workers, step)
        except SweepError as exc:
            bar.stop()
            fail(str(exc))
        except KeyboardInterrupt:
            typer.echo("interrupted: finished cases are in cases.parquet; rerun to resume", err=True)
            raise typer.Exit(130)
    typer.echo(f"{ran} cases run, {skipped} already done; wrote {out_dir / 'cases.parquet'} and summary.csv/.md")


def main() -> None:
    try:
        app()
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        sys.exit(130)
