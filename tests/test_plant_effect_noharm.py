"""No harm (issue 23, item 5): the creep compensator learns the creep the stage has from what the board
measures (interferometer and charge) and so does not impose the diagnosed creep on a stage without it.

Numbers: seeded closed-loop runs of configs/ci_short.toml (the no-harm limit NO_HARM_LIMIT = 1.1 of
experiments/plant_effect.py); the creep stage is the module's typical one (2 % and 1.5 % of the static
gain at 0.3 s and 3 s), its truth scaled to test the estimate of the scale.
"""

import pytest

from piezorun import config
from piezorun.control import effect_compensation as ec
from piezorun.experiments import plant_effect as pe
from piezorun.experiments.runner import prepare, run_scenario
from piezorun.experiments.scenarios import by_name

from .conftest import ROOT

SHORT = ROOT / "configs" / "ci_short.toml"


@pytest.fixture(scope="module")
def short():
    return config.load(SHORT)


def _scale_at_end(cfg, diagnosed, truth_scale: float, scenario: str) -> tuple[float, float, float]:
    """(theta_hat, its standard deviation, the scale in use) at the end of a run of the board with the
    creep model ``diagnosed`` on a stage whose creep is ``truth_scale`` x it (0: no creep)."""
    truth = diagnosed.model_copy(update={"creep_gains": [g * truth_scale for g in diagnosed.creep_gains]})
    c = pe.with_plant_effect(cfg, truth if truth_scale else None)
    loop = prepare(c, by_name(scenario), augmented=diagnosed)
    loop.advance(len(loop.t), None)
    D, B = loop.board.DE, ec.DE_CREEP_BLOCK
    return float(D[B.x]), float(D[B.P]) ** 0.5, float(D[B.used])


@pytest.mark.parametrize("scenario", ["ff_hc", "iss_hc"])
def test_creep_scale_goes_to_zero_on_a_creep_free_stage(short, scenario):
    """Started from the diagnosed scale 1, the estimate falls within 2 standard deviations of 0 and the
    gate keeps the inverse creep off (on main the inverse creep was a fixed filter: no estimate)."""
    th, sd, used = _scale_at_end(short, pe.effect_config(short, "creep"), 0.0, scenario)
    assert abs(th) < 2 * sd and sd < 0.2
    assert used == 0.0


@pytest.mark.parametrize("truth_scale", [0.5, 1.0, 2.0])
def test_creep_scale_converges_to_the_stage_creep(short, truth_scale):
    """On a stage with 0.5 / 1 / 2 x the diagnosed creep the estimate ends within 0.2 of the truth
    (the bias walk's share is what theta's standard deviation, ~0.12, allows) and is in use."""
    th, sd, used = _scale_at_end(short, pe.effect_config(short, "creep"), truth_scale, "ff_hc")
    assert th == pytest.approx(truth_scale, abs=0.2)
    assert used == pytest.approx(th)


@pytest.mark.parametrize("scenario", ["ff", "ff_hc", "iss", "iss_hc"])
def test_creep_compensator_does_no_harm_and_still_cuts(short, scenario):
    """No harm: the creep compensator on the stage without creep within NO_HARM_LIMIT of the nominal
    board (on main 1.2x / 11.9x / 3.8x / 17.8x); with creep it still cuts the error: FF+HC 14.8 ->
    1.8 nm, ISS+HC 13.6 -> 1.9 nm (on main 2.85 / 3.19 nm with the fixed inverse)."""
    e = pe.effect_config(short, "creep")
    s = by_name(scenario)
    nominal = run_scenario(short, s).rms
    assert run_scenario(short, s, augmented=e).rms <= pe.NO_HARM_LIMIT * nominal
    c = pe.with_plant_effect(short, e)
    before, after = run_scenario(c, s).rms, run_scenario(c, s, augmented=e).rms
    if scenario.endswith("hc"):
        assert before / after >= 5.0 and after < 2.5 * nominal
    else:
        assert after < before


def test_creep_with_pickup_does_no_harm_and_still_cuts(short):
    """Creep and mains pickup on one stage, both compensators chained (the creep's scale estimated on the
    residual less the pickup's estimate): no harm within NO_HARM_LIMIT (on main FF+HC 13x by the fixed
    inverse creep) and FF+HC 15.1 -> 2.7 nm (a cut of 5x or more)."""
    es = [pe.effect_config(short, "creep"), pe.effect_config(short, "periodic_disturbance")]
    s = by_name("ff_hc")
    assert run_scenario(short, s, augmented=es).rms <= pe.NO_HARM_LIMIT * run_scenario(short, s).rms
    c = pe.with_plant_effect(short, es)
    assert run_scenario(c, s).rms / run_scenario(c, s, augmented=es).rms >= 5.0


# ---------------------------------------------------------------- actuator dynamics: the slow drive checked online

def _drive_share_at_end(cfg, diagnosed, truth, scenario: str) -> float:
    """The board's estimate of the share of the diagnosed slow drive at the end of a run on ``truth``."""
    loop = prepare(pe.with_plant_effect(cfg, truth), by_name(scenario), augmented=diagnosed)
    loop.advance(len(loop.t), None)
    return float(loop.board.PF[ec.PF_ACT_BLOCK.x])


@pytest.mark.parametrize("scenario", ["ff_hc", "iss_hc"])
def test_slow_drive_share_is_found_in_the_measured_current(short, scenario):
    """The share of the diagnosed 800 Hz drive the board finds: ~1 on the slow stage (1.06 / 1.05 on
    ci_short), well below on the stage with the nominal 10 kHz drive (0.19 / 0.40 while the diagnosed delay
    was a fixed model: the delay's misfit; 0.00 / 0.02 with the delay checked)."""
    e = pe.effect_config(short, "actuator_dynamics")
    assert _drive_share_at_end(short, e, e, scenario) == pytest.approx(1.0, abs=0.1)
    assert _drive_share_at_end(short, e, None, scenario) < 0.5


@pytest.mark.parametrize("scenario", ["ff", "ff_hc", "iss", "iss_hc"])
def test_actuator_compensator_does_no_harm_and_still_cuts(short, scenario):
    """No harm: the actuator compensator on the stage with the nominal drive within NO_HARM_LIMIT of the
    nominal board and its current ADC clipping at most 1e-4 of the samples (the discrete lead's
    high-frequency gain ~10 made FF+HC 375 nm, ISS+HC 551 nm, the current ADC clipping 27 % / 42 %). With
    the slow drive it still cuts: FF+HC 2.48 -> 1.08 nm, ISS+HC 1.06 -> 0.95, ISS 5.45 -> 5.26, FF 28.5 -> 24.6."""
    e = pe.effect_config(short, "actuator_dynamics")
    s = by_name(scenario)
    nominal = run_scenario(short, s).rms
    nh = run_scenario(short, s, augmented=e)
    assert nh.rms <= pe.NO_HARM_LIMIT * nominal
    assert nh.saturation.get("current ADC", 0.0) <= 1e-4
    c = pe.with_plant_effect(short, e)
    assert run_scenario(c, s, augmented=e).rms < run_scenario(c, s).rms


# ---------------------------------------------------------------- actuator dynamics: the delay checked online

def _delay_share_at_end(cfg, diagnosed, truth, scenario: str) -> tuple[float, float]:
    """(the share of the diagnosed delay the board's delay check finds, the slow drive's share) at the end
    of a run on ``truth`` (None: the nominal drive, no delay)."""
    loop = prepare(pe.with_plant_effect(cfg, truth), by_name(scenario), augmented=diagnosed)
    loop.advance(len(loop.t), None)
    A = ec.PF_ACT_BLOCK
    return float(loop.board.PF[A.share_d]), float(loop.board.PF[A.x])


@pytest.mark.parametrize("scenario", ["ff_hc", "iss_hc"])
def test_delay_share_is_found_in_the_measured_current(short, scenario):
    """The share of the diagnosed 2-sample delay the board's check finds from the measured current against
    its own model of (8) (no truth): ~1 on the stage with the diagnosed delay and slow drive, ~0 on the
    nominal one and on one with the slow drive alone (the confound: a lag the slow drive explains is not
    taken for delay), ~1 on one with the delay alone (on main: no check, the diagnosed delay fixed).
    Measured on ci_short: 1 / 0 / 0 / 1 on both rows, the slow drive's share then 1.06 / 0.00-0.02 /
    1.05 / 0.00-0.01."""
    e = pe.effect_config(short, "actuator_dynamics")
    slow_only = e.model_copy(update={"actuator_delay": 0})
    delay_only = e.model_copy(update={"actuator_bandwidth_hz": 0.0})
    assert _delay_share_at_end(short, e, e, scenario)[0] >= 0.75
    assert _delay_share_at_end(short, e, None, scenario)[0] <= 0.25
    assert _delay_share_at_end(short, e, slow_only, scenario)[0] <= 0.25
    assert _delay_share_at_end(short, e, delay_only, scenario)[0] >= 0.75


def test_preview_row_does_no_harm_with_the_delay_checked(short):
    """ff_hc_preview (the reference aimed ahead by the latency budget and the diagnosed delay) with the
    actuator compensator on the nominal stage within NO_HARM_LIMIT of the nominal board (on main 1.21x on
    ci_short: the diagnosed delay's 40 us aim ahead on a stage without it; now 0.627 against 0.632 nm (main 0.766),
    0.99x); with the effect it still cuts (1.76 -> 0.970 nm)."""
    e = pe.effect_config(short, "actuator_dynamics")
    s = by_name("ff_hc_preview")
    assert run_scenario(short, s, augmented=e).rms <= pe.NO_HARM_LIMIT * run_scenario(short, s).rms
    c = pe.with_plant_effect(short, e)
    assert run_scenario(c, s, augmented=e).rms < 0.75 * run_scenario(c, s).rms
