from pathlib import Path

import piezorun

# as the piezorun command does: numba's cache keyed on the package's sources (a kernel cached before an
# edit of an inlined callee in another file would otherwise run the callee's old code)
piezorun.configure_process()

import pytest  # noqa: E402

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
