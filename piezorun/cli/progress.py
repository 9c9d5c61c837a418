"""The one progress display of every command, on stderr (stdout keeps the results).

On a terminal: a bar with steps done, elapsed time and ETA, removed when the command ends.
Otherwise (CI logs, pipes): one line per step, ``<label> 3/8: iss: ok (12.1 s, eta 20 s)``.
"""

from __future__ import annotations

import sys
import time
from types import TracebackType


class Progress:
    """``with Progress("scenarios", 4) as p: ... p.step("ff: ok")``; ``total`` may be set later."""

    def __init__(self, label: str, total: int | None = None) -> None:
        self.label = label
        self.total = total
        self.done = 0
        self._t0 = time.monotonic()
        self._bar = None
        self._task = None

    def __enter__(self) -> "Progress":
        self._t0 = time.monotonic()
        if sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress as Bar, TextColumn,
                                       TimeElapsedColumn, TimeRemainingColumn)

            self._bar = Bar(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                            TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(),
                            console=Console(stderr=True), transient=True)
            self._bar.start()
            self._task = self._bar.add_task(self.label, total=self.total)
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.stop()

    def stop(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None

    def _eta(self, elapsed: float) -> str:
        if not self.total or not self.done or self.done >= self.total:
            return ""
        return f", eta {elapsed / self.done * (self.total - self.done):.0f} s"

    def step(self, description: str, advance: int = 1) -> None:
        """``advance`` steps are done; ``description`` says which (and how it ended)."""
        self.update(self.done + advance, self.total, description)

    def update(self, done: int, total: int | None, description: str) -> None:
        """Absolute position (the sweep reports done/total itself)."""
        self.done, self.total = done, total
        if self._bar is not None:
            self._bar.update(self._task, completed=done, total=total, description=f"{self.label}: {description}")
            return
        elapsed = time.monotonic() - self._t0
        of = f"/{total}" if total else ""
        print(f"{self.label} {done}{of}: {description} ({elapsed:.1f} s{self._eta(elapsed)})", file=sys.stderr,
              flush=True)

    def warn(self, message: str) -> None:
        """A warning line on stderr (above the bar on a terminal)."""
        if self._bar is not None:
            self._bar.console.print(f"warning: {message}", style="yellow", markup=False, highlight=False)
        else:
            print(f"warning: {message}", file=sys.stderr, flush=True)
