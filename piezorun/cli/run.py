"""`piezorun run`: the Table 4 scenarios (and, with --plant-effect, closing the loop)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from .. import config as configmod
from .choices import EffectName, ScenarioName
from .common import fail, load_config, loaded, safe_name, writable_dir
from .progress import Progress

app = typer.Typer()


def with_seed(cfg: configmod.Config, seed: int | None, source: Path) -> configmod.Config:
    """``cfg`` with its seed replaced (validated again); unchanged for None."""
    if seed is None:
        return cfg
    d = cfg.model_dump()
    d["seed"] = seed
    try:
        return configmod.from_dict(d, f"{source} (--seed {seed})")
    except configmod.ConfigError as exc:
        fail(str(exc))


def design_failure(source: Path, exc: BaseException) -> str:
    """The one line of a design that failed on a valid config: a :class:`~piezorun.config.DesignError`
    names its key; a numerical failure elsewhere (a filter or an exponential of absurd values) names
    what failed and that a value is far outside its physical range."""
    if isinstance(exc, configmod.DesignError):
        return f"{source}: {exc}"
    msg = (str(exc).strip().splitlines() or [""])[0]
    return (f"{source}: the run's designs failed on this config ({type(exc).__name__}: {msg}): a value far "
            "outside its physical range? (`piezorun check` lists the resolved parameters)")


# what a design (Riccati, filter discretisation, exponentials) raises on a config no stage has
DESIGN_FAILURES = (configmod.DesignError, ArithmeticError, ValueError)


def out_folder(cfg: configmod.Config, out: Path | None) -> Path:
    """--out, else results/<config name>/; checked writable before anything runs."""
    return writable_dir(out if out is not None else Path("results") / safe_name(cfg.name, "config name"))


@app.command()
def run(
    config: Annotated[Path, typer.Argument(metavar="CONFIG", help="experiment config (TOML)")],
    scenario: Annotated[
        Optional[list[ScenarioName]], typer.Option("--scenario", "-s", help="run only this scenario (repeatable)")
    ] = None,
    out: Annotated[Optional[Path], typer.Option(help="output folder [default: results/<config name>/]")] = None,
    seed: Annotated[Optional[int], typer.Option(help="noise seed, instead of the config's seed")] = None,
    study: Annotated[bool, typer.Option(help="also run the section 9 parameter-error study")] = True,
    record: Annotated[bool, typer.Option(help="write <scenario>.rrd and .mcap recordings")] = True,
    record_every: Annotated[int, typer.Option(min=1, help="keep every N-th sample in the recordings (tables use all)")] = 1,
    plant_effect: Annotated[
        Optional[list[EffectName]], typer.Option(help="closing the loop: put this effect in the truth plant and compare "
                                                 "nominal and augmented compensators (repeatable: several effects at "
                                                 "once); parameters from the config's [plant_effect] / "
                                                 "[[plant_effects]], [measurement] or typical")
    ] = None,
    diagnosis: Annotated[
        Optional[Path], typer.Option(help="build the augmented model of every diagnosed effect on this diagnosis.json "
                                     "of `piezorun diagnose` instead of the truth plant's parameters (without "
                                     "--plant-effect or a [plant_effect]: the truth plant carries the diagnosed effects)")
    ] = None,
    strict: Annotated[
        bool, typer.Option(help="exit 1 if a scenario diverges or a Table 4 claim FAILs (checked when all four "
                           "scenarios run), or with --plant-effect a no-harm check FAILs; --no-strict reports them "
                           "and exits 0")
    ] = True,
) -> None:
    """Run the Table 4 scenarios of CONFIG and write summary tables.

    With all four scenarios the paper's claims are checked and printed as PASS/FAIL; by default
    (--strict) a FAIL makes the exit code 1, after the tables are written, so CI can gate on the
    run. Exit 2: bad input (nothing runs); 130: interrupted.

    With --plant-effect NAME (repeatable; or [plant_effect] / [[plant_effects]] in CONFIG) the stage
    has those effects: the four scenarios run with the nominal and with the augmented compensators
    and plant_effect_NAME.csv/.md (NAME a+b for several, with rows for each alone and all) show the
    tracking RMS before and after, the augmented compensators on the stage without the effect (no harm:
    exit 1 if worse than the nominal by more than 10 %) and the nominal board with frozen estimates.
    """
    from ..experiments.scenarios import RUN, by_name

    cfg = with_seed(load_config(config), seed, config)
    chosen = [by_name(s.value) for s in scenario] if scenario else list(RUN)
    out_dir = out_folder(cfg, out)
    recorder = [".io.recorder"] if record else []
    if plant_effect or cfg.truth_effects or diagnosis is not None:
        loaded(".experiments.plant_effect", *recorder)
        names = list(dict.fromkeys(e.value for e in plant_effect)) if plant_effect else [e.name for e in cfg.truth_effects]
        _run_plant_effect(cfg, chosen, out_dir, names, diagnosis, record, record_every, config, strict)
        return
    loaded(".experiments.table4", ".io.figures", *recorder)
    _run_table4(cfg, chosen, out_dir, study and not scenario, record, record_every, strict, config)


def interrupted_files(out_dir: Path) -> list[str]:
    """The ``*.interrupted.*`` files an interrupted run left in ``out_dir`` (paths as printed)."""
    return sorted(str(p) for p in out_dir.glob("*.interrupted.*")) if out_dir.is_dir() else []


def _run_table4(cfg, chosen, out_dir: Path, do_study: bool, record: bool, record_every: int, strict: bool,
                source: Path) -> None:
    from ..experiments.table4 import run_table4
    from ..io import RecordingWriteError

    if record:
        from ..io.rerun_writer import arrow_without_pandas

        arrow_without_pandas()   # this process converts no pandas object: ~0.6 s of importing pandas saved

    steps = [f"simulating {s.name}" for s in chosen] + [f"section 9 study, run {k + 1} of 4" for k in range(4 if do_study else 0)]
    with Progress("run", len(steps)) as bar:
        bar.phase(f"compiling the kernels (cached after the first run) and {steps[0]}" if steps else "starting")

        def step(name, res):
            bar.step(f"{name}: {res.status}")
            if res.status != "ok":
                bar.warn(res.message)
            bar.phase(steps[bar.done] if bar.done < len(steps) else "writing tables, figures and the manifest")

        try:
            result = run_table4(cfg, out_dir, chosen, do_study, step, record=record, record_every=record_every)
        except KeyboardInterrupt:
            bar.stop()
            kept = interrupted_files(out_dir)
            typer.echo("interrupted: " + (f"recordings so far kept as {', '.join(kept)}" if kept else
                                          "no partial recording left") + "; no summary table written", err=True)
            raise typer.Exit(130)
        except DESIGN_FAILURES as exc:
            bar.stop()
            fail(design_failure(source, exc))
        except RecordingWriteError as exc:
            bar.stop()
            kept = interrupted_files(out_dir)
            typer.echo(f"error: {exc}; " + (f"kept {', '.join(kept)}; " if kept else "")
                       + "no summary table written", err=True)
            raise typer.Exit(1)
    width = max((len(r.scenario.name) for r in result.results), default=8)
    for r in result.results:
        rms = (f"{r.rms * 1e9:.4g} nm" + ("" if r.status == "ok" else f" ({r.status})")
               if r.status in ("ok", "saturated") else r.status)
        twin = result.same_run.get(r.scenario.name)
        same = f" (the run of {twin}: the same inputs, run once" + (f", recorded as {twin}.*)" if record else ")") \
            if twin else ""
        typer.echo(f"  {r.scenario.name:{width}s} RMS {rms}{same}")   # aligned on the longest name (ff_hc_preview)
    for name, ok, detail in result.checks:
        typer.echo(f"  {'PASS' if ok else 'FAIL'}  {name}: {detail}")
    typer.echo(f"wrote {out_dir / 'summary.csv'} and summary.md" + (" and parameter_error.*" if do_study else ""))
    failed = [name for name, ok, _ in result.checks if not ok]
    bad = [f"{r.scenario.name} {r.status}" for r in result.results if r.status != "ok"]
    if bad and strict:
        typer.echo(f"FAIL: {len(bad)} of {len(result.results)} scenarios saturated or diverged "
                   f"({', '.join(bad)}); exit 1 (--no-strict to exit 0)", err=True)
        raise typer.Exit(1)
    if failed and strict:
        typer.echo(f"FAIL: {len(failed)} of {len(result.checks)} Table 4 claims; exit 1 "
                   "(--no-strict to exit 0)", err=True)
        raise typer.Exit(1)


def _run_plant_effect(cfg, chosen, out_dir: Path, names: list[str], diagnosis: Path | None, record: bool,
                      record_every: int, source_path: Path, strict: bool = True) -> None:
    from ..experiments import plant_effect as pe

    if not names:   # --diagnosis alone: the truth plant carries the diagnosed effects
        names = _diagnosed(pe, diagnosis)
    effects = [pe.effect_config(cfg, n) for n in names]
    try:
        pe.with_plant_effect(cfg, effects)
    except configmod.ConfigError as exc:
        fail(str(exc))
    model, source = effects, "the truth plant's parameters"
    if diagnosis is not None:
        try:
            model = pe.model_from_diagnosis(diagnosis, effects, cfg)
        except pe.DiagnosisError as exc:
            fail(str(exc))
        source = f"the diagnosis {diagnosis}"
    # per scenario: the nominal stage (identified, frozen), then per truth plant nominal, augmented, no harm, frozen
    n_runs = len(chosen) * (2 + 4 * (len(effects) + 1 if len(effects) > 1 else 1))
    with Progress("run", n_runs) as bar:
        bar.phase("compiling the kernels (cached after the first run) and simulating")

        def step(label, res):
            bar.step(f"{label}: {res.status}")
            if res.status != "ok":
                bar.warn(res.message)
            bar.phase("simulating" if bar.done < bar.total else "writing the plant-effect table")

        try:
            run = pe.run_plant_effect(cfg, effects, out_dir, model, source, chosen, step, record, record_every)
        except KeyboardInterrupt:
            bar.stop()
            typer.echo("interrupted: no plant-effect table written", err=True)
            raise typer.Exit(130)
        except DESIGN_FAILURES as exc:
            bar.stop()
            fail(design_failure(source_path, exc))
    typer.echo(f"plant effect: {pe.describe(effects)}")
    typer.echo(f"augmented model from {source}")
    fmt = lambda r: (f"{r.rms * 1e9:.4g}" + ("" if r.status == "ok" else f" ({r.status})")  # noqa: E731
                     if r.status in ("ok", "saturated") else r.status)
    width = max((len(b.scenario.name) for b in run.base), default=8)
    for v in run.variants:
        head = f"  [{v.label}]" if len(run.variants) > 1 else ""
        if head:
            typer.echo(head)
        for b0, b, a, nh, f0, bf in zip(run.base, v.before, v.after, v.no_harm, run.base_frozen, v.before_frozen):
            typer.echo(f"  {b.scenario.name:{width}s} RMS [nm]  no effect {fmt(b0)}  nominal {fmt(b)}  augmented {fmt(a)}"
                       f"  no harm {fmt(nh)}  frozen: no effect {fmt(f0)}, nominal {fmt(bf)}")
    failed = pe.no_harm_failures(run)
    for line in failed:
        typer.echo(f"  FAIL  {line}")
    typer.echo(f"wrote {out_dir / f'plant_effect_{pe.label(effects)}.csv'} and .md")
    if failed and strict:
        typer.echo(f"FAIL: {len(failed)} no-harm checks (an augmented compensator worse than the nominal board by more "
                   f"than {100 * (pe.NO_HARM_LIMIT - 1):.0f} % on the stage without its effect); exit 1 "
                   "(--no-strict to exit 0)", err=True)
        raise typer.Exit(1)


def _diagnosed(pe, diagnosis: Path) -> list[str]:
    """The library effects a diagnosis.json names (exit 2 if none)."""
    import json

    from .. import effects

    try:
        named, _, _ = effects.augmented_from_json(json.loads(Path(diagnosis).read_text()))
    except OSError as exc:
        fail(f"{diagnosis}: cannot read: {exc.strerror}")
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        fail(f"{diagnosis}: not a diagnosis.json of piezorun diagnose ({exc!r})")
    names = [n for n in named if n in effects.names()]
    if not names:
        fail(f"{diagnosis}: the diagnosis names no effect ('{', '.join(named)}'): nothing to put in the truth plant")
    return names
