"""The Typer command-line interface; no physics here.

Importing this package is CLI use: it applies :func:`piezorun.configure_process` (one BLAS
thread, the source-keyed numba cache) before any command imports numpy or a kernel.
"""

from .. import configure_process

configure_process()
