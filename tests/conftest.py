from pathlib import Path

import piezorun

# as the piezorun command does: numba's cache keyed on the package's sources (a kernel cached before an
# edit of an inlined callee in another file would otherwise run the callee's old code)
piezorun.configure_process()

import os  # noqa: E402
import time  # noqa: E402
from collections import defaultdict  # noqa: E402

import pytest  # noqa: E402
from numba.core import event as _numba_event  # noqa: E402

from piezorun import config  # noqa: E402
from piezorun.plant.parameters import StageParams  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "configs" / "table4.toml"


@pytest.fixture(scope="session")
def cfg():
    return config.load(DEFAULT)


@pytest.fixture(scope="session")
def params(cfg):
    return StageParams.from_config(cfg)


class _CompileClock(_numba_event.Listener):
    """Seconds (wall and thread CPU) numba spends compiling each kernel (cache misses only: a kernel loaded from the cache
    sends no event), its callees' own compiles subtracted, and the test that was running."""

    def __init__(self):
        self.stack = []                   # [dispatcher, start, seconds of nested compiles]
        self.seconds = defaultdict(float)
        self.cpu = defaultdict(float)     # thread-CPU seconds, the same split
        self.where = {}
        self.compiles = []                # (kernel, seconds, test, argument types)
        self.test = "collection"

    def on_start(self, event):
        self.stack.append([event.data["dispatcher"], time.perf_counter(), 0.0, time.thread_time(), 0.0])

    def on_end(self, event):
        disp, t0, nested, c0, cnested = self.stack.pop()
        took = time.perf_counter() - t0
        cpu = time.thread_time() - c0   # numba compiles in the calling thread: its CPU, not the load's
        if self.stack:
            self.stack[-1][2] += took
            self.stack[-1][4] += cpu
        name = f"{disp.py_func.__module__}.{disp.py_func.__qualname__}"
        self.seconds[name] += took - nested
        self.cpu[name] += cpu - cnested
        self.where.setdefault(name, self.test)
        self.compiles.append((name, took - nested, self.test, tuple(map(str, event.data["args"]))))


_COMPILES = _CompileClock()
_numba_event.register("numba:compile", _COMPILES)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _COMPILES.test = item.nodeid
    yield


def _kernels():
    """Every numba dispatcher defined in piezorun's loaded modules."""
    import sys

    from numba.core.dispatcher import Dispatcher

    seen = {}
    for mod_name, mod in list(sys.modules.items()):
        if mod_name.startswith("piezorun") and mod is not None:
            for v in vars(mod).values():
                if isinstance(v, Dispatcher):
                    seen[id(v)] = v
    return list(seen.values())


def pytest_terminal_summary(terminalreporter):
    """One line of numba compile time (the suite's largest fixed cost on a fresh cache), the five
    largest with the test that compiled them, and any kernel with more than one signature."""
    if _COMPILES.seconds:
        top = sorted(_COMPILES.seconds.items(), key=lambda kv: -kv[1])
        terminalreporter.write_line(
            f"numba: {len(top)} kernels compiled in {sum(_COMPILES.seconds.values()):.1f} s; largest: "
            + "; ".join(f"{n.rsplit('.', 1)[-1]} {s:.1f} s ({_COMPILES.where[n]})" for n, s in top[:5]))
    for k in _kernels():
        if len(k.signatures) > 1:
            name = f"{k.py_func.__module__}.{k.py_func.__qualname__}"
            where = [f"{s:.1f} s in {t}: {', '.join(a)}" for n, s, t, a in _COMPILES.compiles if n == name]
            terminalreporter.write_line(f"numba: {name} has {len(k.signatures)} signatures"
                                        + (" (compiled: " + " | ".join(where) + ")" if where else ""))
    report = os.environ.get("PIEZORUN_COMPILE_REPORT")
    if report and _COMPILES.seconds:   # every compiled kernel, for benchmarks/README.md's tables
        with open(report, "w") as f:
            f.write("kernel\tcompiles\twall_s\tthread_cpu_s\tfirst_test\n")
            for n, s in sorted(_COMPILES.seconds.items(), key=lambda kv: -kv[1]):
                count = sum(1 for c in _COMPILES.compiles if c[0] == n)
                f.write(f"{n}\t{count}\t{s:.2f}\t{_COMPILES.cpu[n]:.2f}\t{_COMPILES.where[n]}\n")


def pytest_sessionfinish(session, exitstatus):
    """Fail the run when a loop kernel was compiled for a second signature (another array layout or
    dtype): each one costs a full compile of the loop (20-90 s on a fresh cache) and means some caller
    passes arrays the command never does."""
    from piezorun.jit import LOOP_KERNELS

    extra = {k.py_func.__qualname__: k.signatures for k in LOOP_KERNELS if len(k.signatures) > 1}
    if extra:
        reporter = session.config.pluginmanager.get_plugin("terminalreporter")
        for name, sigs in extra.items():
            msg = f"loop kernel {name} compiled for {len(sigs)} signatures: " + "; ".join(map(str, sigs))
            (reporter.write_line if reporter else print)(f"FAILED signature check: {msg}")
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
