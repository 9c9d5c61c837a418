from pathlib import Path

import pytest

from piezorun import config

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "configs" / "table4.toml"


@pytest.fixture(scope="session")
def cfg():
    return config.load(DEFAULT)


@pytest.fixture(scope="session")
def params(cfg):
    return config.stage_params(cfg)
