"""Per-scenario recordings (Rerun and MCAP) written while the loop runs.

Files are written as ``<scenario>.<ext>.<pid>.partial`` (unique per process, so runs never
share one) and renamed to ``<scenario>.<ext>`` when the scenario completes, then entered in the
manifest of the run folder (io.outdir) if one is held; an interrupted run closes them properly (footer,
MCAP summary) and leaves them as ``<scenario>.interrupted.<ext>``, readable up to
the interruption. A crash leaves the ``.partial`` files, from which
``piezorun inspect`` recovers every complete chunk.

Each file is written by its own thread while the loop (compiled ``nogil``) simulates the next
chunk: the run uses both cores. The queues are short, so memory stays bounded; a writer's
error is raised in the run at the next chunk or at the end.
"""

from __future__ import annotations

import os
import queue
import threading
from pathlib import Path

import numpy as np

from .. import __version__
from ..config import Config, config_hash
from . import RecordingWriteError
from . import signals as sig
from .outdir import note_written
from .mcap_writer import McapWriter
from .rerun_writer import RerunWriter


class _WriterThread:
    """Calls ``fn(*chunk)`` for every queued chunk in its own thread; keeps the first error."""

    def __init__(self, fn, name: str):
        self.fn = fn
        self.queue: queue.Queue = queue.Queue(maxsize=4)
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while (item := self.queue.get()) is not None:
            if self.error is None:
                try:
                    self.fn(*item)
                except BaseException as exc:  # noqa: BLE001 - handed to the run's thread
                    self.error = exc

    def join(self) -> None:
        """Wait until every queued chunk is written."""
        if self.thread.is_alive():
            self.queue.put(None)
            self.thread.join()


class ScenarioRecorder:
    def __init__(self, out: Path, cfg: Config, scenario: str, *, every: int = 1, log_start_ns: int = 0):
        """Record ``scenario`` of ``cfg`` into ``out`` (every ``every``-th sample); the MCAP's log
        times start at ``log_start_ns`` [ns since the Unix epoch] (0: byte-identical files)."""
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.name = scenario
        self.every = max(int(every), 1)
        self.frequency_hz = cfg.reference.frequency_hz
        self.k = 0
        chash = config_hash(cfg)
        props = {"config_hash": chash, "seed": cfg.seed, "version": __version__, "scenario": scenario,
                 "config_name": cfg.name, "record_every": self.every}
        self.paths = {ext: self.out / f"{scenario}.{ext}.{os.getpid()}.partial" for ext in ("rrd", "mcap")}
        self.rerun = RerunWriter(self.paths["rrd"], config_hash=chash, scenario=scenario, properties=props,
                                 settle_s=cfg.experiment.warmup)
        self.mcap = McapWriter(self.paths["mcap"], metadata={
            "piezorun": props, "config": {"toml_json": cfg.model_dump_json()},
            "units": {s.name: s.unit for s in sig.SPECS},
        }, log_start_ns=log_start_ns)
        self._final: dict[str, Path] | None = None
        self._writers = [_WriterThread(lambda rows: self.rerun.write(rows[:, 0], rows[:, 1:]), f"piezorun-rrd-{scenario}"),
                         _WriterThread(self.mcap.write_rows, f"piezorun-mcap-{scenario}")]

    def write(self, t: np.ndarray, log: np.ndarray, truth: dict) -> None:
        """Hand a chunk of rows (t and the signal table in one new array: the loop goes on writing its
        log) to both writer threads; the rows of every ``every``-th sample of the run, as slices."""
        first = (-self.k) % self.every   # the chunk's first row whose run index is a multiple of every
        self.k += len(t)
        self._raise_writer_error()
        if first >= len(t):
            return
        rows = sig.table(log[first::self.every], truth, t=t[first::self.every])
        for w in self._writers:
            w.queue.put((rows,))

    def _raise_writer_error(self) -> None:
        for w in self._writers:
            if w.error is not None:
                raise RecordingWriteError(f"writing the recordings of '{self.name}' failed: {w.error}") from w.error

    def _flush(self) -> None:
        for w in self._writers:
            w.join()

    def _close_as(self, infix: str) -> dict[str, Path]:
        """Close both files and rename them to ``<scenario>{infix}.<ext>`` (once: later calls
        return the names given then)."""
        if self._final is not None:
            return self._final
        self._flush()
        self.rerun.close()
        self.mcap.close()
        final = {}
        for ext, p in self.paths.items():
            dst = self.out / f"{self.name}{infix}.{ext}"
            os.replace(p, dst)
            final[ext] = dst
            note_written(dst)
        self._final = final
        return final

    def finish(self, loop: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> dict[str, Path]:
        """Add the Fig. 3 ``loop`` (u_act [V], measured charge [C], model charge [C], e.g. from
        experiments.fig3.voltage_charge_loop; None: none), close both files and give them their
        final names."""
        self._flush()
        if any(w.error is not None for w in self._writers):
            self.abort()
            self._raise_writer_error()
        if loop is not None:
            u, measured, model = loop
            step = max(1, len(u) // 4000)
            self.rerun.loop(u[::step], measured[::step], model[::step])
        return self._close_as("")

    def abort(self) -> dict[str, Path]:
        """Close what was written and keep it as ``<scenario>.interrupted.<ext>``."""
        return self._close_as(".interrupted")
