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


def _one_compiler_per_kernel():
    """One process at a time compiles a given kernel (the suite runs on two pytest-xdist workers).

    Both workers start with tests that run the closed loop; without this each compiles the same
    kernels at once (board_step alone 29-39 s of thread CPU on a fresh cache, benchmarks/README.md). With a lock file per kernel
    in the cache folder, the second waits for the first and then loads its cache entry.
    It also makes the cache's writes safe: numba saves an entry as read the index, give a new
    signature the first free data file number, replace the index, write the data; two processes
    saving different signatures of one kernel from the same old index could both take data file 1
    (a later process would load one signature's machine code for the other). Locks are taken inside
    numba's own compiler lock (one compiling thread per process) and nest only from a caller to its
    callee (no piezorun kernel calls itself), so they cannot deadlock. Without fcntl (not POSIX): no lock."""
    try:
        import fcntl
    except ImportError:
        return

    from numba.core import sigutils
    from numba.core.compiler_lock import global_compiler_lock
    from numba.core.dispatcher import Dispatcher

    compile_ = Dispatcher.compile
    if getattr(compile_, "_piezorun_locked", False):
        return

    def locked(self, sig):
        cache_path = getattr(getattr(self._cache, "_cache_file", None), "_cache_path", None)
        if cache_path is None or tuple(sigutils.normalize_signature(sig)[0]) in self.overloads:
            return compile_(self, sig)   # not cached on disk, or already loaded: nothing to wait for
        with global_compiler_lock:
            os.makedirs(cache_path, exist_ok=True)
            name = f"{self.py_func.__module__}.{self.py_func.__qualname__}.compile.lock"
            with open(os.path.join(cache_path, name), "a") as lock:
                fcntl.flock(lock, fcntl.LOCK_EX)   # released when the file closes
                return compile_(self, sig)

    locked._piezorun_locked = True
    Dispatcher.compile = locked


_one_compiler_per_kernel()
_numba_event.register("numba:compile", _COMPILES)


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (``--dist loadgroup``, pyproject's addopts) the tests of a module with a
    module-scoped fixture (a fitted record, a recorded run) go to one worker, which builds the fixture
    once; every other test goes to whichever worker is free."""
    if not getattr(config.option, "loadgroup", False):   # set in each worker (the workers collect)
        return
    for item in items:
        defs = getattr(getattr(item, "_fixtureinfo", None), "name2fixturedefs", {})
        if any(d and d[-1].scope == "module" for d in defs.values()):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))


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


def _name(kernel) -> str:
    return f"{kernel.py_func.__module__}.{kernel.py_func.__qualname__}"


def _signatures() -> dict:
    """Each of piezorun's kernels' signatures in this process, as strings (a worker sends them to the controller)."""
    return {_name(k): sorted(map(str, k.signatures)) for k in _kernels() if k.signatures}


def _called() -> list:
    """piezorun's kernels that are called, not inlined into their callers (``inline="always"``): each is
    machine code of its own per signature, so it is meant to have one."""
    return sorted(_name(k) for k in _kernels() if k.targetoptions.get("inline", "never") != "always")


def _worker(config) -> bool:
    """True in a pytest-xdist worker (the suite runs on two, pyproject's addopts)."""
    return hasattr(config, "workerinput")


_FROM_WORKERS = {"compiles": [], "cpu": defaultdict(float), "signatures": defaultdict(set), "called": set()}


@pytest.hookimpl(optionalhook=True)   # pytest-xdist's hook: conftest also loads where it is not installed
def pytest_testnodedown(node, error):
    """Controller side of pytest-xdist: gather each worker's compiles and kernel signatures."""
    out = getattr(node, "workeroutput", {})
    _FROM_WORKERS["compiles"].extend(tuple(c) for c in out.get("piezorun_compiles", []))
    for n, s in out.get("piezorun_cpu", {}).items():
        _FROM_WORKERS["cpu"][n] += s
    for n, sigs in out.get("piezorun_signatures", {}).items():
        _FROM_WORKERS["signatures"][n].update(sigs)
    _FROM_WORKERS["called"].update(out.get("piezorun_called", []))


def _all_compiles():
    """Every compile of the run, this process's and its workers' ((kernel, seconds, test, argument types)), the
    thread-CPU seconds per kernel, and each kernel's signatures over all processes."""
    cpu = defaultdict(float, _COMPILES.cpu)
    for n, s in _FROM_WORKERS["cpu"].items():
        cpu[n] += s
    sigs = defaultdict(set, {n: set(s) for n, s in _signatures().items()})
    for n, s in _FROM_WORKERS["signatures"].items():
        sigs[n] |= s
    return _COMPILES.compiles + _FROM_WORKERS["compiles"], cpu, sigs


def pytest_terminal_summary(terminalreporter):
    """One line of numba compile time (the suite's largest fixed cost on a fresh cache), the five
    largest with the test that compiled them, any kernel with more than one signature and any
    compiled more than once (in two workers, or for two signatures)."""
    if _worker(terminalreporter.config):
        return
    compiles, cpu, sigs = _all_compiles()
    seconds, where, count = defaultdict(float), {}, defaultdict(int)
    for n, s, t, _ in compiles:
        seconds[n] += s
        count[n] += 1
        where.setdefault(n, t)
    if seconds:
        top = sorted(seconds.items(), key=lambda kv: -kv[1])
        terminalreporter.write_line(
            f"numba: {len(top)} kernels compiled in {sum(seconds.values()):.1f} s wall, "
            f"{sum(cpu.values()):.1f} s thread CPU; largest: "
            + "; ".join(f"{n.rsplit('.', 1)[-1]} {s:.1f} s ({where[n]})" for n, s in top[:5]))
    for name, s in sorted(sigs.items()):
        if len(s) > 1:
            at = [f"{t:.1f} s in {w}: {', '.join(a)}" for n, t, w, a in compiles if n == name]
            terminalreporter.write_line(f"numba: {name} has {len(s)} signatures"
                                        + (" (compiled: " + " | ".join(at) + ")" if at else ""))
    twice = sorted(n for n in seconds if n.startswith("piezorun") and count[n] > len(sigs.get(n, ())))
    if twice:
        terminalreporter.write_line("numba: compiled again for a signature it had: "
                                    + ", ".join(f"{n} x{count[n]}" for n in twice))
    report = os.environ.get("PIEZORUN_COMPILE_REPORT")
    if report and seconds:   # every compiled kernel, for benchmarks/README.md's tables
        with open(report, "w") as f:
            f.write("kernel\tcompiles\twall_s\tthread_cpu_s\tfirst_test\n")
            for n, s in sorted(seconds.items(), key=lambda kv: -kv[1]):
                f.write(f"{n}\t{count[n]}\t{s:.2f}\t{cpu[n]:.2f}\t{where[n]}\n")


def pytest_sessionfinish(session, exitstatus):
    """Fail the run when a kernel that is called rather than inlined (the loop kernels, lti's and the
    hysteresis paths) was compiled for a second signature (another array layout or dtype): each is
    a second compile (the loop's 20-90 s on a fresh cache) and means some caller passes arrays the
    others do not. Inlined kernels (``inline="always"``) are exempt: a caller compiles them into
    itself, and rls_step / p_norm take one block type per RLS by design. Under pytest-xdist each
    worker sends its signatures and the controller checks their union (two workers could each
    compile a kernel for another layout)."""
    if _worker(session.config):
        session.config.workeroutput["piezorun_signatures"] = _signatures()
        session.config.workeroutput["piezorun_called"] = _called()
        session.config.workeroutput["piezorun_compiles"] = [list(c) for c in _COMPILES.compiles]
        session.config.workeroutput["piezorun_cpu"] = dict(_COMPILES.cpu)
        return
    from piezorun.jit import LOOP_KERNELS

    sigs = _all_compiles()[2]
    called = set(_called()) | _FROM_WORKERS["called"] | set(map(_name, LOOP_KERNELS))
    extra = {n: sorted(sigs[n]) for n in sorted(called) if len(sigs.get(n, ())) > 1}
    if extra:
        reporter = session.config.pluginmanager.get_plugin("terminalreporter")
        if reporter:
            reporter.ensure_newline()
        for name, s in extra.items():
            msg = f"kernel {name} compiled for {len(s)} signatures: " + "; ".join(s)
            (reporter.write_line if reporter else print)(f"FAILED signature check: {msg}")
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
