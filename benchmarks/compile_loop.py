#!/usr/bin/env python
# usage: NUMBA_CACHE_DIR=$(mktemp -d) python benchmarks/compile_loop.py [CHECKOUT]
"""Fresh-cache compile of the loop kernels: thread-CPU seconds numba spends on each kernel (its callees'
own compiles subtracted, as tests/conftest.py's clock) while the four Table 4 scenarios run 0.1 s each.
Give NUMBA_CACHE_DIR an empty folder, or the kernels load from the cache and nothing is compiled."""
import sys
import time
from collections import defaultdict
from pathlib import Path

root = sys.argv[1] if len(sys.argv) > 1 else str(Path(__file__).resolve().parents[1])
sys.path.insert(0, root)
import piezorun  # noqa: E402

piezorun.configure_process()   # as the command: numba's cache keyed on the sources
from numba.core import event  # noqa: E402


class Clock(event.Listener):
    def __init__(self):
        self.stack, self.cpu, self.n = [], defaultdict(float), defaultdict(int)

    def on_start(self, e):
        self.stack.append([e.data["dispatcher"], time.thread_time(), 0.0])

    def on_end(self, e):
        d, c0, nested = self.stack.pop()
        took = time.thread_time() - c0   # numba compiles in the calling thread
        if self.stack:
            self.stack[-1][2] += took
        name = f"{d.py_func.__module__}.{d.py_func.__qualname__}"
        self.cpu[name] += took - nested
        self.n[name] += 1


clock = Clock()
event.register("numba:compile", clock)
from piezorun import config  # noqa: E402
from piezorun.experiments.runner import run_scenario  # noqa: E402
from piezorun.experiments.scenarios import TABLE4  # noqa: E402

d = config.load(Path(root) / "configs" / "table4.toml").model_dump()
d["reference"]["duration"] = 0.1
d["experiment"]["warmup"] = 0.05
c = config.from_dict(d)
c0, w0 = time.thread_time(), time.perf_counter()
for s in TABLE4:
    run_scenario(c, s)
print(f"4 scenarios x 0.1 s: thread CPU {time.thread_time() - c0:.1f} s, wall {time.perf_counter() - w0:.1f} s")
for k, v in sorted(clock.cpu.items(), key=lambda kv: -kv[1]):
    if v > 0.2:
        print(f"{v:8.1f} s  x{clock.n[k]}  {k}")
print(f"all {len(clock.cpu)} kernels: {sum(clock.cpu.values()):.1f} s")
