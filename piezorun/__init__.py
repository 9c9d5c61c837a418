"""piezorun: batch experiment runner for piezoelectric nanopositioner tracking control."""

__version__ = "0.1.0"


def _numba_cache_dir() -> None:
    """Point numba's on-disk cache at a folder named by a hash of piezorun's sources.

    numba keys a cached kernel on its own file only, yet a kernel carries the (inlined) code of
    the kernels it calls from other files: after an edit or upgrade of, say, daq/chain.py, the
    cached closed loop of experiments/loop.py would run the old chain on the new data layout.
    One folder per source state makes that impossible. Set before any kernel is decorated.
    """
    import hashlib
    import os
    from pathlib import Path

    import numba

    src = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for p in sorted(src.rglob("*.py")):
        h.update(p.relative_to(src).as_posix().encode())
        h.update(p.read_bytes())
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "piezorun", "numba")
    numba.config.CACHE_DIR = os.path.join(base, h.hexdigest()[:16])


def _single_threaded_blas() -> None:
    """One OpenBLAS thread unless the caller set otherwise (before numpy loads OpenBLAS).

    piezorun's matrices are at most 12 x 12: BLAS worker threads never help, and after every
    call they busy-wait for more work, taking a core from the recording writers and from sweep
    workers. Has no effect if numpy was imported before piezorun."""
    import os

    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


_single_threaded_blas()
_numba_cache_dir()


def load(path):
    """A recording (.mcap or .rrd) as a pandas DataFrame: ``t`` [s] and every signal in SI units
    (``df.attrs["units"]``). See :func:`piezorun.io.load.load`."""
    from .io.load import load as _load

    return _load(path)
