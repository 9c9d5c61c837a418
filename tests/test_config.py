"""Config validation, the paper's consistency checks, and `piezorun check`."""

import tomllib

import pytest
from typer.testing import CliRunner

from piezorun import config
from piezorun.cli.main import app

from .conftest import DEFAULT


def _data():
    return tomllib.loads(DEFAULT.read_text())


def test_check_7_holds_within_rounding(params):
    """(7): a0bar = a0 + b0 Ka/Ca and b0bar = b0/Ca, with Table 1 given to three digits."""
    # b0bar: 6.235e6 from (7) vs 6.24e6 in Table 1, 0.08 % (within the last digit)
    assert abs(params.b0bar_from_7 / params.b0bar - 1) < 1e-3
    # a0bar: 1.1648e8 vs 1.17e8, 0.44 %: explained by a0 = 1.08e8 +- 0.005e8 alone
    assert abs(params.a0bar_from_7 / params.a0bar - 1) < 5e-3
    assert abs(params.a0bar_from_7 - params.a0bar) <= 0.005e8 + 0.005e8


def test_table3_charge_unit_is_microcoulomb(params):
    """(17): K_q ~ beta must be close to C_a + K_a G(0); true only with beta in uC/V."""
    ratio = params.beta / params.charge_gain_linear
    assert 0.8 < ratio < 1.5  # 0.432 / 0.358 = 1.21
    assert params.beta == pytest.approx(0.432e-6)


def test_shipped_config_is_valid(cfg):
    assert cfg.name == "table4"
    r = cfg.reference
    # the triangle stays inside the interferometer's +-10 V range
    assert r.offset + r.amplitude < 10 * cfg.sensors.interferometer.gain


@pytest.mark.parametrize(
    "edit,needle",
    [
        (lambda d: d["plant"].update(mass=1.0), "plant.mass: unknown key"),
        (lambda d: d["plant"].pop("a1"), "plant.a1: required key missing"),
        (lambda d: d["plant"].update(a1="fast"), "plant.a1"),
        (lambda d: d["plant"].update(Ca=-1e-9), "plant.Ca: Input should be greater than 0"),
        (lambda d: d["hysteresis"].update(beta=0.6), "hysteresis: gamma/alpha = 0.520202 must exceed beta"),
        (lambda d: d["hysteresis"].update(alpha=-0.1), "hysteresis.alpha"),
        (lambda d: d["daq"]["anti_aliasing"].update(cutoff_hz=30000.0), "daq.anti_aliasing.cutoff_hz: 30000 Hz must be below Nyquist (daq.sample_rate_hz / 2 = 25000 Hz)"),
        (lambda d: d["reference"].update(frequency_hz=30000.0), "reference.frequency_hz"),
        (lambda d: d["sensors"]["current"].update(noise_density=0.0), "sensors.current.noise_density"),
        (lambda d: d["sensors"]["current"].update(gain=0.0), "sensors.current.gain: must be non-zero"),
        (lambda d: d.update(colour="red"), "colour: unknown key"),
    ],
)
def test_bad_config_names_key_and_constraint(edit, needle):
    d = _data()
    edit(d)
    with pytest.raises(config.ConfigError) as exc:
        config.from_dict(d, "x.toml")
    msg = str(exc.value)
    assert msg.startswith("x.toml: ")
    assert needle in msg
    assert "\n" not in msg


def test_relaxed_upper_bound_of_section_2_3():
    """gamma/alpha - beta < beta / (1 - exp(-2 alpha U*)): 0.5 fails for U* = 100 V, passes for 5 V."""
    d = _data()
    d["hysteresis"].update(gamma=0.0396 * (0.432 + 0.5), U_star=100.0)
    with pytest.raises(config.ConfigError, match="relaxed bound"):
        config.from_dict(d)
    d["hysteresis"].update(U_star=5.0)
    assert config.from_dict(d).hysteresis.U_star == 5.0


def test_cli_check_valid_and_invalid(tmp_path):
    runner = CliRunner()
    ok = runner.invoke(app, ["check", str(DEFAULT)])
    assert ok.exit_code == 0, ok.output
    assert "K_q (19)" in ok.output and "C/V" in ok.output and "resonance frequency" in ok.output
    bad = tmp_path / "bad.toml"
    bad.write_text(DEFAULT.read_text().replace("a1 = 491.0", "a1 = 491.0\nm = 3"))
    res = runner.invoke(app, ["check", str(bad)])
    assert res.exit_code == 2
    assert "bad.toml: plant.m: unknown key" in res.output
    assert "Traceback" not in res.output
    broken = tmp_path / "broken.toml"
    broken.write_text("seed = ")
    res = runner.invoke(app, ["check", str(broken)])
    assert res.exit_code == 2 and "not valid TOML" in res.output
