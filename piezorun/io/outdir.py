"""A run's output folder: held by one run at a time, described by its manifest.

``RunFolder(path, config_hash=...)`` is a context manager that

- takes an exclusive lock (``fcntl.flock`` on ``path/.piezorun.lock``): a second run into a
  held folder, from any process, gets :class:`OutputBusyError` (one line) before it writes
  anything. Within one process the folder is re-entrant (a command may hold it around a library
  call that holds it too); the outermost holder writes the final manifest;
- keeps ``path/manifest.json`` (written atomically after every file): the config hash, every
  file the run wrote (size; SHA-256 of tables and figures, recordings carry their own CRCs) and
  ``status``: ``incomplete`` while the run goes or after it failed, ``complete`` when it ended.
  A run with the same config hash carries the files of the previous manifest over; a run with
  another config removes the files that manifest lists (piezorun wrote them for that config),
  and files in the folder that no manifest accounts for are listed under ``stale``.

Files written with :mod:`piezorun.io.atomic` into a held folder (or a folder below it) are
entered in its manifest as they are written; the recorder enters its recordings.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path

from . import atomic

MANIFEST = "manifest.json"
LOCK = ".piezorun.lock"
FORMAT = 1
_RECORDING = (".rrd", ".mcap")


class OutputBusyError(RuntimeError):
    """The output folder is held by another run; ``str()`` is one line naming the folder."""


@dataclass
class Manifest:
    """What ``manifest.json`` of a run folder says."""

    config_hash: str
    config_name: str = ""
    status: str = "incomplete"
    files: dict[str, dict] = field(default_factory=dict)    # relative path -> {"bytes", ["sha256"]}
    stale: list[str] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)
    version: str = ""
    # scenario -> the scenario whose recordings hold its run (the same run inputs: run and recorded once)
    same_run: dict[str, str] = field(default_factory=dict)

    def to_json(self) -> str:
        d = {"format": FORMAT, "piezorun_version": self.version, "config_hash": self.config_hash,
             "config_name": self.config_name, "status": self.status,
             "files": dict(sorted(self.files.items())), "stale": sorted(self.stale),
             "removed": sorted(self.removed)}
        if self.same_run:
            d["same_run"] = dict(sorted(self.same_run.items()))
        return json.dumps(d, indent=2, allow_nan=False) + "\n"

    @classmethod
    def from_json(cls, text: str) -> "Manifest":
        d = json.loads(text)
        return cls(config_hash=str(d["config_hash"]), config_name=str(d.get("config_name", "")),
                   status=str(d.get("status", "incomplete")), files=dict(d.get("files", {})),
                   stale=list(d.get("stale", [])), removed=list(d.get("removed", [])),
                   version=str(d.get("piezorun_version", "")),
                   same_run={str(k): str(v) for k, v in dict(d.get("same_run", {})).items()})


def read_manifest(folder: str | Path) -> Manifest | None:
    """The manifest of ``folder`` (None if it has none or it is unreadable)."""
    p = Path(folder) / MANIFEST
    try:
        return Manifest.from_json(p.read_text())
    except (OSError, ValueError, KeyError, TypeError):
        return None


def file_entry(path: Path) -> dict:
    """Manifest entry of a written file: its size, and the SHA-256 of anything but a recording."""
    entry: dict = {"bytes": path.stat().st_size}
    if path.suffix not in _RECORDING:
        entry["sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    return entry


def verify(folder: str | Path) -> list[str]:
    """Problems of a run folder against its manifest (empty: every listed file is there with its
    size and hash, and the run completed)."""
    folder = Path(folder)
    m = read_manifest(folder)
    if m is None:
        return [f"{folder}: no readable {MANIFEST}"]
    out = [] if m.status == "complete" else [f"{folder}: the run is {m.status}"]
    for rel, entry in sorted(m.files.items()):
        p = folder / rel
        if not p.is_file():
            out.append(f"{p}: listed in the manifest, missing")
        elif p.stat().st_size != entry.get("bytes"):
            out.append(f"{p}: {p.stat().st_size} bytes, the manifest says {entry.get('bytes')}")
        elif "sha256" in entry and hashlib.sha256(p.read_bytes()).hexdigest() != entry["sha256"]:
            out.append(f"{p}: content differs from the manifest's SHA-256")
    return out


_held: dict[Path, "RunFolder"] = {}
_held_lock = threading.Lock()


def holder(path: str | Path) -> "RunFolder | None":
    """The folder this process holds that contains ``path`` (None: none)."""
    p = Path(path).resolve()
    with _held_lock:
        for d in (p, *p.parents):
            if d in _held:
                return _held[d]
    return None


def note_written(path: str | Path) -> None:
    """Enter a file just written into the manifest of the held folder containing it, if any."""
    f = holder(Path(path).parent)
    if f is not None:
        f.add(path)


def note_same_run(folder: str | Path, scenario: str, recorded_as: str) -> None:
    """Enter into the manifest of the held ``folder`` that ``scenario``'s run is recorded as ``recorded_as``'s
    (the same run inputs: one run, one pair of recordings); nothing if no run holds the folder."""
    f = holder(folder)
    if f is not None:
        f.same_run(scenario, recorded_as)


class RunFolder:
    """The output folder of one run (see the module docstring). Keyword-only besides ``path``."""

    def __init__(self, path: str | Path, *, config_hash: str, config_name: str = "", version: str = ""):
        self.path = Path(path)
        self.config_hash = config_hash
        self.config_name = config_name
        self.version = version
        self.manifest: Manifest | None = None
        self._fd: int | None = None
        self._depth = 0
        self._owner: RunFolder | None = None
        self._mutex = threading.Lock()

    # -- holding --------------------------------------------------------------------------------
    def __enter__(self) -> "RunFolder":
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputBusyError(f"{self.path}: cannot create the output folder ({exc.strerror})") from None
        key = self.path.resolve()
        with _held_lock:
            owner = _held.get(key)
        if owner is not None:
            if owner.config_hash != self.config_hash:
                raise OutputBusyError(f"{self.path}: held by this process's run of another config")
            owner._depth += 1
            self._owner = owner
            self.manifest = owner.manifest
            return self
        self._lock()
        try:
            self._begin()
        except BaseException:
            self._unlock()
            raise
        with _held_lock:
            _held[key] = self
        self._depth = 1
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._owner is not None:
            self._owner._depth -= 1
            self._owner = None
            return
        self._depth -= 1
        with _held_lock:
            _held.pop(self.path.resolve(), None)
        try:
            self._finish(complete=exc_type is None)
        finally:
            self._unlock()

    def _lock(self) -> None:
        lock = self.path / LOCK
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as exc:
            raise OutputBusyError(f"{self.path}: cannot write into the output folder ({exc.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                pid = os.pread(fd, 32, 0).decode(errors="replace").strip()
            finally:
                os.close(fd)
            who = f" (pid {pid})" if pid.isdigit() else ""
            raise OutputBusyError(f"{self.path}: another piezorun run{who} is writing into this folder; "
                                  "wait for it or choose another --out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd

    def _unlock(self) -> None:
        if self._fd is not None:
            os.ftruncate(self._fd, 0)
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    # -- the manifest ---------------------------------------------------------------------------
    def _begin(self) -> None:
        old = read_manifest(self.path)
        m = Manifest(config_hash=self.config_hash, config_name=self.config_name, version=self.version)
        if old is not None and old.config_hash == self.config_hash:
            m.files = {k: v for k, v in old.files.items() if (self.path / k).is_file()}
            m.same_run = dict(old.same_run)
        elif old is not None:
            for rel in old.files:
                p = self.path / rel
                if p.is_file():
                    p.unlink()
                    m.removed.append(rel)
        self.manifest = m
        self._write()

    def add(self, path: str | Path) -> None:
        """Enter ``path`` (a file in this folder or below it, complete) into the manifest."""
        target = self._owner or self
        p = Path(path)
        rel = p.resolve().relative_to(target.path.resolve()).as_posix()
        if rel == MANIFEST:
            return
        with target._mutex:
            target.manifest.files[rel] = file_entry(p)
            target.manifest.stale = [s for s in target.manifest.stale if s != rel]
            if "/" not in rel and rel.endswith(_RECORDING):   # <scenario>.<ext>: recorded on its own now
                target.manifest.same_run.pop(rel.split(".", 1)[0], None)
            target._write()

    def same_run(self, scenario: str, recorded_as: str) -> None:
        """Enter that ``scenario``'s run is recorded as ``recorded_as``'s (see :func:`note_same_run`)."""
        target = self._owner or self
        with target._mutex:
            target.manifest.same_run[scenario] = recorded_as
            target.manifest.same_run.pop(recorded_as, None)   # recorded in this run: its own files
            target._write()

    def _finish(self, complete: bool) -> None:
        m = self.manifest
        root = self.path.resolve()
        present = {p.resolve().relative_to(root).as_posix() for p in self.path.rglob("*") if p.is_file()}
        m.stale = sorted(present - set(m.files) - {MANIFEST, LOCK})
        m.status = "complete" if complete else "incomplete"
        self._write()

    def _write(self) -> None:
        atomic.write_text(self.path / MANIFEST, self.manifest.to_json())


atomic.AFTER_WRITE.append(note_written)


def _manifest_of(path: Path) -> tuple[Manifest, str] | None:
    """The nearest manifest in the file's folder or the one above, and the file's path relative to it."""
    for d in (path.parent, path.parent.parent):
        m = read_manifest(d)
        if m is not None:
            return m, path.resolve().relative_to(d.resolve()).as_posix()
    return None


def listing(folder: str | Path, suffix: str = ".rrd", scenario: str | None = None,
            follow: bool = True) -> tuple[list[Path], list[str]]:
    """Recordings (files ending in ``suffix``) of a run folder that its manifest lists, and notes
    for the reader (run incomplete, stale files beside them). A ``scenario`` the manifest lists as the
    same run as another (``same_run``) gets that one's recordings, with a note. Without a manifest (a
    folder of an older piezorun), every ``*suffix`` file not hidden, with a note saying so."""
    folder = Path(folder)
    m = read_manifest(folder)
    # a plant-effect run keeps its recordings one level down, plant_effect_<name>/<scenario>_<variant>.rrd:
    # listed when the folder holds none of its own
    top = (lambda n: n == f"{scenario}{suffix}") if scenario else (lambda n: n.endswith(suffix))
    nested = (lambda n: n.startswith(f"{scenario}_") and n.endswith(suffix)) if scenario else top

    def want(rel: str) -> bool:
        parts = rel.split("/")
        return top(rel) if len(parts) == 1 else (len(parts) == 2 and parts[0].startswith("plant_effect_")
                                                  and nested(parts[1]))

    def own_first(rels: list[str]) -> list[str]:
        flat = [r for r in rels if "/" not in r]
        return flat or rels

    if m is None:
        rels = [p.relative_to(folder).as_posix() for p in [*folder.glob(f"*{suffix}"), *folder.glob(f"plant_effect_*/*{suffix}")]
                if not p.name.startswith(".")]
        files = sorted(folder / r for r in own_first([r for r in rels if want(r)]))
        return files, ([f"{folder}: no {MANIFEST}; listing every {suffix} file"] if files else [])
    files = sorted(folder / rel for rel in own_first([r for r in m.files if want(r)]) if (folder / rel).is_file())
    twin = m.same_run.get(scenario) if scenario and follow else None
    if not files and twin:
        files, notes = listing(folder, suffix, twin, follow=False)
        return files, [f"{folder}: {scenario} is the same run as {twin} (the same inputs), recorded once as "
                       f"{twin}{suffix}"] + notes
    notes = []
    if m.status != "complete":
        notes.append(f"{folder}: the run that wrote this folder is {m.status}")
    stale = [s for s in m.stale if s.endswith(suffix)]
    if stale:
        notes.append(f"{folder}: not listed (stale, from another run): {', '.join(stale)}")
    return files, notes


def file_note(path: str | Path) -> str | None:
    """What the folder's manifest says of one file, when that is a warning (else None)."""
    path = Path(path)
    found = _manifest_of(path)
    if found is None:
        return None
    m, rel = found
    if rel in m.stale or rel not in m.files:
        return f"{rel} is not a file of the run in {MANIFEST} (config {m.config_hash}): stale or foreign"
    if m.status != "complete":
        return f"the run that wrote {rel} is {m.status} ({MANIFEST})"
    if m.files[rel].get("bytes") != path.stat().st_size:
        return f"{rel} has {path.stat().st_size} bytes, {MANIFEST} says {m.files[rel].get('bytes')}"
    return None


def manifest_line(path: str | Path) -> str | None:
    """What the folder's manifest says of one file, always (None without a manifest): listed or not,
    its recorded size against the file's, the run's status and config."""
    path = Path(path)
    found = _manifest_of(path)
    if found is None:
        return None
    m, rel = found
    run = f"run {m.status}, config {m.config_name or '?'} ({m.config_hash})"
    if rel in m.stale:
        return f"{MANIFEST}: {rel} is stale (from another run); {run}"
    if rel not in m.files:
        return f"{MANIFEST}: {rel} is not listed; {run}"
    size, listed = path.stat().st_size, m.files[rel].get("bytes")
    same = "matching the file" if size == listed else f"the file has {size}"
    return f"{MANIFEST}: {rel} listed, {listed} bytes ({same}); {run}"
