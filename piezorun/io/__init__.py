"""Readers and writers: atomic files (atomic.py), run folders (outdir.py), summary tables
(tables.py), figures (figures.py), recordings (recorder.py, rerun_writer.py, mcap_writer.py),
inspect.py, compare.py and load.py (recordings as DataFrames, export). io imports no
experiments or analysis: callers pass plain arrays and result objects."""

from .outdir import OutputBusyError  # noqa: F401 - the CLI maps it to exit 2


class RecordingWriteError(RuntimeError):
    """A recording could not be written (its files are kept as ``<scenario>.interrupted.*``).
    Here, not in recorder.py, so the CLI can catch it without importing the Rerun SDK."""
