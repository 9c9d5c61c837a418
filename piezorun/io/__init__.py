"""Writers: summary tables (atomic), recordings."""


class RecordingWriteError(RuntimeError):
    """A recording could not be written (its files are kept as ``<scenario>.interrupted.*``).
    Here, not in recorder.py, so the CLI can catch it without importing the Rerun SDK."""
