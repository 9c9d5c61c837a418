"""piezorun: batch experiment runner for piezoelectric nanopositioner tracking control.

Importing piezorun changes nothing in the process: a notebook keeps its own BLAS threads and
numba settings. What a library user then gets from numba: piezorun's kernels are cached on disk
where numba's own settings say (by default ``__pycache__`` beside each source file), and numba
keys a cached kernel on its own file only, although it carries the inlined code of kernels in
other files. After editing piezorun's sources in place (an editable install), a kernel whose own
file did not change can load with the old code of a callee. Call :func:`configure_process`
before importing piezorun's modules to get what the ``piezorun`` command does (one BLAS thread,
a cache folder per source state), or set ``NUMBA_CACHE_DIR`` yourself.
"""

from __future__ import annotations

__version__ = "0.1.0"


def source_hash() -> str:
    """First 16 hex digits of the SHA-256 of piezorun's sources (paths and contents)."""
    import hashlib
    from pathlib import Path

    src = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for p in sorted(src.rglob("*.py")):
        h.update(p.relative_to(src).as_posix().encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def configure_process() -> None:
    """The ``piezorun`` command's process settings; call before numpy and piezorun's kernels load.

    - One OpenBLAS thread unless the caller set ``OPENBLAS_NUM_THREADS``: piezorun's matrices are
      at most 12 x 12, BLAS worker threads never help and busy-wait after every call, taking a
      core from the recording writers and the sweep workers. No effect once numpy has loaded.
    - numba's cache in a folder named by :func:`source_hash` (under ``NUMBA_CACHE_DIR``, else
      ``$XDG_CACHE_HOME/piezorun/numba``): one folder per source state, so a cached kernel never
      runs an edited callee's old code. Kernels decorated before this call keep their cache.

    - OpenBLAS's Haswell kernels (AVX2 + FMA) unless the caller set ``OPENBLAS_CORETYPE``, on an
      x86-64 CPU that has them: OpenBLAS picks its kernels per CPU, and on an AVX-512 CPU its SkylakeX
      kernels round the observer design's products differently; ISS+HC amplifies that to 1e-4
      relative (ci_short iss_hc 0.94380649 against 0.94370971 nm), so the committed tables would
      hold only on the CPUs they came from. With the Haswell kernels an AVX-512 machine reproduces
      them byte for byte (README: Reproducing the tables). No effect once numpy has loaded.
    - At most two malloc arenas (glibc, unless the caller set ``MALLOC_ARENA_MAX``): each recording
      writer thread otherwise gets an arena of its own, whose freed chunk buffers stay mapped (a 10 s
      ``run``: 766 MB peak against 662 MB with two).

    Both go into ``os.environ`` as well, so worker processes (the sweep's Dask cluster) inherit
    them. Calling it again changes nothing.
    """
    import os
    import sys

    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    if "OPENBLAS_CORETYPE" not in os.environ and _has_cpu_flags("avx2", "fma"):
        os.environ["OPENBLAS_CORETYPE"] = BLAS_CORETYPE
    if "MALLOC_ARENA_MAX" not in os.environ:
        os.environ["MALLOC_ARENA_MAX"] = "2"   # read by glibc at a process start: children
        _malloc_arenas(2)                      # this process: before its writer threads start
    digest = source_hash()
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "piezorun", "numba")
    path = base if os.path.basename(os.path.normpath(base)) == digest else os.path.join(base, digest)
    os.environ["NUMBA_CACHE_DIR"] = path
    numba = sys.modules.get("numba")
    if numba is not None:   # numba read the environment at its import
        numba.config.CACHE_DIR = path


BLAS_CORETYPE = "Haswell"   # OpenBLAS kernels the committed tables were computed with


def _has_cpu_flags(*flags: str) -> bool:
    """Does this x86-64 Linux CPU list all ``flags`` in /proc/cpuinfo? False elsewhere (another
    architecture's OpenBLAS has no Haswell kernels)."""
    import platform

    if platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    have = set(line.split(":", 1)[1].split())
                    return all(fl in have for fl in flags)
    except OSError:
        pass
    return False


def _malloc_arenas(n: int) -> None:
    """glibc's mallopt(M_ARENA_MAX, n); nothing where there is no glibc."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").mallopt(-8, int(n))   # M_ARENA_MAX (malloc.h)
    except (OSError, AttributeError):
        pass


def trim_heap() -> None:
    """Give the heap's free memory back to the system (glibc ``malloc_trim(0)``; nothing without glibc).

    A long run frees large temporaries (the sensor errors' draw, a finished scenario's log) that glibc
    keeps mapped for reuse; `run` calls this between scenarios, where nothing is being allocated."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def load(path):
    """A recording (.mcap or .rrd) as a pandas DataFrame: ``t`` [s] and every signal in SI units
    (``df.attrs["units"]``). See :func:`piezorun.io.load.load`."""
    from .io.load import load as _load

    return _load(path)
