"""The one progress display of every command, on stderr (stdout keeps the results).

On a terminal: a bar with steps done, elapsed time and ETA, removed when the command ends.
Otherwise (CI logs, pipes): one line per step, ``<label> 3/8: iss: ok (12.1 s, eta 20 s)``, and
while a step runs a line at least every ``HEARTBEAT`` s naming the phase (``phase()``: compile,
simulate, write), so a log never sits silent. The ETA is the measured throughput of the steps
after the first (the first compiles the numba kernels), so none is shown before two steps are done.
"""

from __future__ import annotations

import sys
import threading
import time
from types import TracebackType

HEARTBEAT = 10.0
"""Seconds without a line after which the off-terminal display prints the running phase [s]."""


class Progress:
    """``with Progress("scenarios", 4) as p: ... p.step("ff: ok")``; ``total`` may be set later."""

    def __init__(self, label: str, total: int | None = None, heartbeat: float = HEARTBEAT) -> None:
        self.label = label
        self.total = total
        self.done = 0
        self.heartbeat = heartbeat
        self._t0 = time.monotonic()
        self._t_first: float | None = None    # when the first step ended (compilation included)
        self._done_first = 0
        self._phase = "starting"
        self._last = self._t0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._bar = None
        self._task = None

    def _beat(self) -> None:
        while not self._stop.wait(min(1.0, self.heartbeat / 4)):
            with self._lock:
                now = time.monotonic()
                if now - self._last >= self.heartbeat:
                    of = f"/{self.total}" if self.total else ""
                    self._print(f"{self.label} {self.done}{of}: {self._phase} ... ({now - self._t0:.1f} s)")

    def _print(self, line: str) -> None:
        print(line, file=sys.stderr, flush=True)
        self._last = time.monotonic()

    def phase(self, name: str) -> None:
        """Name what runs now (``compiling and simulating ff``, ``writing tables``): the heartbeat
        line and the bar show it."""
        with self._lock:
            self._phase = name
        if self._bar is not None:
            self._bar.update(self._task, description=f"{self.label}: {name}")

    def __enter__(self) -> "Progress":
        self._t0 = self._last = time.monotonic()
        if sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress as Bar, TextColumn,
                                       TimeElapsedColumn, TimeRemainingColumn)

            self._bar = Bar(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                            TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(),
                            console=Console(stderr=True), transient=True)
            self._bar.start()
            self._task = self._bar.add_task(self.label, total=self.total)
        elif self.heartbeat > 0:
            self._thread = threading.Thread(target=self._beat, name="progress-heartbeat", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.stop()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._bar is not None:
            self._bar.stop()
            self._bar = None

    def _eta(self, elapsed: float) -> str:
        # throughput of the steps after the first: the first includes compiling the kernels
        if not self.total or self._t_first is None or self.done >= self.total or self.done <= self._done_first:
            return ""
        rate = (elapsed - self._t_first) / (self.done - self._done_first)
        return f", eta {rate * (self.total - self.done):.0f} s"

    def step(self, description: str, advance: int = 1) -> None:
        """``advance`` steps are done; ``description`` says which (and how it ended)."""
        self.update(self.done + advance, self.total, description)

    def update(self, done: int, total: int | None, description: str) -> None:
        """Absolute position (the sweep reports done/total itself)."""
        elapsed = time.monotonic() - self._t0
        with self._lock:
            if self._t_first is None and done > 0:
                self._t_first, self._done_first = elapsed, done
            self.done, self.total = done, total
            if self._bar is not None:
                self._bar.update(self._task, completed=done, total=total, description=f"{self.label}: {description}")
                return
            of = f"/{total}" if total else ""
            self._print(f"{self.label} {done}{of}: {description} ({elapsed:.1f} s{self._eta(elapsed)})")

    def warn(self, message: str) -> None:
        """A warning line on stderr (above the bar on a terminal)."""
        if self._bar is not None:
            self._bar.console.print(f"warning: {message}", style="yellow", markup=False, highlight=False)
        else:
            with self._lock:
                self._print(f"warning: {message}")
