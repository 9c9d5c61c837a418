from pathlib import Path

import piezorun

# as the piezorun command does: numba's cache keyed on the package's sources (a kernel cached before an
# edit of an inlined callee in another file would otherwise run the callee's old code)
piezorun.configure_process()

import pytest  # noqa: E402

from piezorun import config  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "configs" / "table4.toml"


@pytest.fixture(scope="session")
def cfg():
    return config.load(DEFAULT)


@pytest.fixture(scope="session")
def params(cfg):
    return config.stage_params(cfg)
