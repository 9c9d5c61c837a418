"""The machine's yardstick: the reference kernel of ``../shared/tools/reference_kernel.py`` (a
representative compiled chain step: 6-state observer, 2-state plant with 10 exact substeps, exact
Duhem step, 3-parameter RLS, a Lambert W), loaded into this process and timed in chunks beside
piezorun's loops, so that every figure is also a ratio to it.

The file runs its own benchmark at import; only its constants, imports and functions are taken
(parsed, not edited), so the kernel timed here is the file's own code.
"""

from __future__ import annotations

import ast
import os
import time
from pathlib import Path

import numpy as np

# ../shared/tools beside the checkout (worktrees sit beside main in /work); PIEZORUN_REFERENCE_KERNEL overrides
_CANDIDATES = [Path(__file__).resolve().parents[2] / "shared" / "tools" / "reference_kernel.py",
               Path("/work/shared/tools/reference_kernel.py")]


def kernel_path() -> Path:
    env = os.environ.get("PIEZORUN_REFERENCE_KERNEL")
    for p in ([Path(env)] if env else []) + _CANDIDATES:
        if p.is_file():
            return p
    raise SystemExit("reference kernel not found: set PIEZORUN_REFERENCE_KERNEL to reference_kernel.py")


def _definitions(source: str) -> ast.Module:
    """The file's imports, functions and the constants assigned before its first timing loop."""
    tree = ast.parse(source)
    keep = []
    timing_started = False
    for node in tree.body:
        if isinstance(node, (ast.For, ast.While, ast.Try)):
            timing_started = True
        if isinstance(node, (ast.Import, ast.ImportFrom, ast.FunctionDef)):
            keep.append(node)
        elif isinstance(node, ast.Assign) and not timing_started:
            keep.append(node)
    return ast.Module(body=keep, type_ignores=[])


class ReferenceKernel:
    """``run_nb`` of the reference file on its own matrices, timed one chunk at a time."""

    def __init__(self, chunk: int = 10_000):
        import numba

        path = kernel_path()
        ns: dict = {"numba": numba, "__name__": "reference_kernel"}
        exec(compile(_definitions(path.read_text()), str(path), "exec"), ns)
        self.path = path
        self.ns = ns
        self.chunk = chunk
        self.out = np.empty(chunk)
        self.run()   # compiles

    def run(self) -> tuple[float, float]:
        """(wall, thread CPU) time of one chunk [s]."""
        ns = self.ns
        w0, c0 = time.perf_counter(), time.thread_time()
        ns["run_nb"](self.chunk, ns["Ad"], ns["Bd"], ns["Ao"], ns["Bo"], ns["Lo"], self.out)
        return time.perf_counter() - w0, time.thread_time() - c0
