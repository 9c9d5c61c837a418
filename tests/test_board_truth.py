"""No estimated parameter of the truth plant reaches the simulated board: two truth plants that differ
in every parameter the board estimates (alpha, beta, gamma, b0bar, and b0, Ca, Ka through K_q), started
from the same board estimates, give the board the same constants, gains, designs and initial state
(byte for byte).

What does reach the board by design, and is therefore not varied here: the fixed nominal a0bar, a1
and a0bar' (section 6.4: the mechanics are not identified online), the board's models of the
reconstruction and anti-aliasing filters and of the amplifier (the same config values as the
simulated hardware: a board knows its own DAQ), the sample rate, and the quiet segment's
measurements (R, the sensor biases)."""

import numpy as np
import pytest

from piezorun import config
from piezorun.experiments.runner import prepare
from piezorun.experiments.scenarios import TABLE4

from .conftest import ROOT

# the simulated hardware and the run's bookkeeping; everything else in the loop's arguments is the board
# (x_zero, bias_zero: what the log's lab proxy is zeroed with and the true bias it is compared with; not
# given to the board)
TRUTH_SIDE = {"CH", "ex", "ei", "ed", "xb", "ib", "log", "yr", "dyr", "x_zero", "bias_zero"}


def _truth_variant():
    d = config.load(ROOT / "configs" / "ci_short.toml").model_dump()
    h = d["hysteresis"]
    h["alpha"] *= 1.07
    h["beta"] *= 0.96
    h["gamma"] *= 1.05
    d["plant"]["b0bar"] *= 1.04
    d["plant"]["b0"] *= 0.97
    d["plant"]["Ka"] *= 1.02
    return config.from_dict(d)


@pytest.mark.parametrize("scenario", TABLE4, ids=lambda s: s.name)
def test_board_does_not_read_the_truth_plant(scenario):
    a = config.load(ROOT / "configs" / "ci_short.toml")
    b = _truth_variant()
    start = np.array([0.041, 4.5e-7, 2.1e-8, 4.6e-7, -1.0e-6, 6.4e6])
    la = prepare(a, scenario, initial=start)
    lb = prepare(b, scenario, initial=start)
    assert not np.array_equal(la.args["CH"], lb.args["CH"])   # the truth plants differ
    for k, v in la.args.items():
        if k in TRUTH_SIDE or k == "board":
            continue
        assert np.array_equal(v, lb.args[k]), k
    for k, v in la.board._asdict().items():   # every block of the board (control/board.Board)
        assert np.array_equal(v, getattr(lb.board, k), equal_nan=True), f"board.{k}"
    for f in ("K", "Phi", "Gam"):
        assert np.array_equal(getattr(la.observer, f), getattr(lb.observer, f)), f


@pytest.mark.parametrize("scenario", [s for s in TABLE4 if s.use_hc], ids=lambda s: s.name)
def test_creep_estimator_does_not_read_the_truth_creep(scenario):
    """The creep compensator's estimator block (its model and the online estimate of its scale,
    control/effect_compensation.pack_creep_model) is the same byte for byte on a stage without creep,
    on one with the diagnosed creep and on one with twice it (and other identified parameters): it
    starts from the diagnosis and learns only from the measurements."""
    from piezorun.experiments import plant_effect as pe

    a = config.load(ROOT / "configs" / "ci_short.toml")
    diagnosed = pe.effect_config(a, "creep")
    double = diagnosed.model_copy(update={"creep_gains": [2 * g for g in diagnosed.creep_gains]})
    stages = [a, pe.with_plant_effect(a, diagnosed), pe.with_plant_effect(_truth_variant(), double)]
    start = np.array([0.041, 4.5e-7, 2.1e-8, 4.6e-7, -1.0e-6, 6.4e6])
    loops = [prepare(c, scenario, initial=start, augmented=diagnosed) for c in stages]
    _same_board(loops)


def _same_board(loops) -> None:
    """Every board block and the board's reference (yc, dyc) of each loop equal the first's byte for byte."""
    for other in loops[1:]:
        for k, v in loops[0].board._asdict().items():
            assert np.array_equal(v, getattr(other.board, k), equal_nan=True), f"board.{k}"
        for k in ("yc", "dyc"):
            assert np.array_equal(loops[0].args[k], other.args[k]), k


@pytest.mark.parametrize("scenario", [s for s in TABLE4 if s.use_hc], ids=lambda s: s.name)
def test_actuator_estimator_does_not_read_the_truth_drive(scenario):
    """The actuator compensator's block (the slow drive's model and the online estimate of its share,
    the delay check's window, ring and share: control/effect_compensation.pack_actuator, delay_check) is
    the same byte for byte on a stage with the nominal drive, on one with the diagnosed slow drive and
    delay (and other identified parameters) and on one with the slow drive but no delay: the board starts
    from the diagnosis and learns the shares only from the measured current."""
    from piezorun.experiments import plant_effect as pe

    a = config.load(ROOT / "configs" / "ci_short.toml")
    diagnosed = pe.effect_config(a, "actuator_dynamics")
    assert diagnosed.actuator_delay > 0 and diagnosed.actuator_bandwidth_hz > 0
    start = np.array([0.041, 4.5e-7, 2.1e-8, 4.6e-7, -1.0e-6, 6.4e6])
    stages = (a, pe.with_plant_effect(_truth_variant(), diagnosed),
              pe.with_plant_effect(a, diagnosed.model_copy(update={"actuator_delay": 0})))
    loops = [prepare(c, scenario, initial=start, augmented=diagnosed) for c in stages]
    _same_board(loops)
