"""What every command shares: the one error line, warnings on stderr, config loading, output paths."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import NoReturn

import typer

from .. import config as configmod

# a config name or file stem used as a folder name: no separators, no leading dot, not empty
SAFE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]*")


def fail(message: str, code: int = 2) -> NoReturn:
    """``error: `` and the message on stderr (every line of a multi-line message prefixed, one
    problem per line), then exit with ``code`` (2: bad input). Usage errors look the same."""
    typer.echo(prefixed("error", message), err=True)
    raise typer.Exit(code)


def prefixed(kind: str, message: str) -> str:
    """``message`` with ``kind: `` before each of its lines."""
    return "\n".join(f"{kind}: {line}" for line in str(message).splitlines() or [""])


def warn(message: str) -> None:
    """A warning on stderr (each line prefixed ``warning: ``)."""
    typer.echo(prefixed("warning", message), err=True)


def loaded(*modules: str) -> None:
    """Import the modules (relative to piezorun) a command will use, then ``gc.freeze()`` all that is
    loaded: the run's full collections then scan only what the run allocates, not the ~1e6 objects
    of numba, scipy, rerun and matplotlib (0.1-0.2 s per collection, several per run). The root
    callback unfreezes when the command ends."""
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


def safe_name(name: str, what: str) -> str:
    """``name`` if it can be a single folder or file name (no separator, not '', '.', '..')."""
    if not SAFE_NAME.fullmatch(name) or name in (".", ".."):
        fail(f"{what} {name!r} cannot name a folder: use letters, digits, '.', '_' and '-' only, "
             "or give --out")
    return name


def _nearest_existing(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def writable_dir(path: Path, option: str = "--out") -> Path:
    """Check, before anything runs, that ``path`` is or can become a folder this process can write
    into; one line and exit 2 otherwise. Creates nothing."""
    if path.exists() and not path.is_dir():
        fail(f"{option} {path}: exists and is not a folder")
    base = _nearest_existing(path)
    if not base.is_dir():
        fail(f"{option} {path}: {base} is a file, not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        fail(f"{option} {path}: {base} is not writable")
    return path


def writable_file(path: Path, option: str) -> Path:
    """Check that the file ``path`` can be written (its folder writable or creatable); exit 2 otherwise."""
    if path.is_dir():
        fail(f"{option} {path}: is a folder, not a file")
    if path.exists() and not os.access(path, os.W_OK):
        fail(f"{option} {path}: is not writable")
    writable_dir(path.parent, option)
    return path
