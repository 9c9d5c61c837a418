"""piezorun command line: parses arguments, calls the library, maps errors to exit codes."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from .. import config as configmod

app = typer.Typer(
    help="Batch experiment runner for piezoelectric nanopositioner tracking control.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root() -> None:
    """piezorun: simulate, run and diagnose piezo nanopositioner control experiments."""


def fail(message: str, code: int = 2) -> None:
    """One line on stderr, then exit with ``code`` (2: bad input)."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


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


def main() -> None:
    try:
        app()
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        sys.exit(130)
