"""Atomic file writes: the one helper every piezorun writer uses.

A file is written under a unique temporary name in its own folder (``<name>.<pid>.<token>.tmp``,
visible in ``ls``), flushed to disk, then renamed over ``path``: a reader sees the old file or
the new one, never half of one, and concurrent writers never share a temporary file. New files
get mode 0666 minus the umask (as ``open`` gives), not mkstemp's 0600.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Callable

# called with each path written (io.outdir enters it into the manifest of a held run folder)
AFTER_WRITE: list[Callable[[Path], None]] = []


def _written(path: Path) -> None:
    for fn in AFTER_WRITE:
        fn(path)


def temp_name(path: str | Path, tag: str = "tmp") -> Path:
    """A fresh name beside ``path``: ``<name>.<pid>.<token>.<tag><suffix>`` (the suffix kept, so a
    library that picks its format from the extension, e.g. matplotlib, still sees it)."""
    path = Path(path)
    return path.with_name(f"{path.name}.{os.getpid()}.{secrets.token_hex(4)}.{tag}{path.suffix}")


def _create(path: Path) -> int:
    """Open a new file exclusively; the kernel applies the umask to 0o666."""
    return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path for a library to write to (``fig.savefig(tmp)``, ``df.to_parquet(tmp)``);
    renamed over ``path`` when the block ends without error, removed otherwise.

    The temporary file exists (empty, mode per umask) when the block starts, so libraries that
    reopen it keep that mode."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_name(path)
    os.close(_create(tmp))
    try:
        yield tmp
        _fsync(tmp)
        os.replace(tmp, path)
        _written(path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8, ``\\n`` line ends) to ``path`` atomically."""
    write_bytes(path, text.encode("utf-8"))
