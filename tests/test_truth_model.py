"""The fit's model (analysis/model.py, analysis/bases.py) against the truth plant it diagnoses (the chain
of daq/chain.py that `piezorun simulate` runs), on the same actuator voltage, to 1e-9 relative.

What is compared: the chain is run open loop on a measured-run unit (``simulate.truth_unit``, spread
Tables 1/3) with every sensor error zero, after the unit rested at 0 V (its transient from q_h(0)
decayed); its record gives the truth displacement ``x1`` [m], the effect displacement ``x_effect``
[m] and the actuator voltage ``u_act`` [V] at the end of every sample. The model is evaluated with the
same unit's parameters on that ``u_act`` (linear between samples, as the chain's stage sees it).
"""

import numpy as np
import pytest

from piezorun import config
from piezorun.analysis import model as mo
from piezorun.effects.second_resonance import mode
from piezorun.daq.chain import N_SIG, SIGNALS, ChainModel, _open_loop, dac_command
from piezorun.experiments.simulate import REST, excitation, recording_config, truth_unit, with_effect
from piezorun.lti import interpolate, lowpass

from .conftest import ROOT

COL = {name: k for k, (name, _) in enumerate(SIGNALS)}
EXCITATION = [
    {"kind": "triangle", "amplitude_v": 20.0, "offset_v": 30.0, "frequency_hz": 20.0, "duration": 0.1},
    {"kind": "steps", "levels_v": [10.0, 45.0], "duration": 0.03, "ramp": 0.005},
    {"kind": "multisine", "amplitude_v": 2.0, "offset_v": 30.0, "f_min_hz": 50.0, "f_max_hz": 3000.0, "duration": 0.05},
]


def _config(effect: dict, fine: int = 1):
    d = config.load(ROOT / "configs" / "measured_run.toml").model_dump()
    d["measurement"]["excitation"] = EXCITATION
    d["measurement"]["fine"] = fine
    return with_effect(config.from_dict(d), effect, 3)


def _chain_run(cfg):
    """(record after the rest, truth unit, chain model): the chain without sensor errors."""
    m = cfg.measurement
    rng = np.random.default_rng(7)
    u = excitation([config.ExcitationConfig(**s) for s in EXCITATION], m.sample_rate_hz, rng)
    truth = truth_unit(cfg, m, rng)
    assert u[0] == 0.0 and abs(truth.qh0) > 0.05 * truth.qh_bound   # the rest must remove a real transient
    rc = recording_config(cfg)
    model = ChainModel.from_config(rc, truth, m.effect)
    rest = int(REST * rc.daq.sample_rate_hz)
    cmd = np.r_[np.zeros(rest), interpolate(u, m.fine)]
    z = np.zeros(len(cmd) * rc.daq.substeps + 1)   # no sensor noise, bias or disturbance
    rec = np.empty((len(cmd), N_SIG))
    _open_loop(dac_command(model, cmd), model.pack(truth.qh0), z, z, z, rec, np.empty(len(cmd)), model.T)
    return rec[rest - 1:], truth, model, model.amp_gain * dac_command(model, cmd)[rest - 1:]


@pytest.mark.parametrize("fine", [1, 4])
def test_model_displacement_equals_the_chains_stage(fine):
    rec, truth, model, _ = _chain_run(_config({"name": "none"}, fine))
    x = mo.displacement(rec[:, COL["u_act"]], model.h, 1, truth)
    ref = rec[:, COL["x1"]]
    assert np.ptp(ref) > 5e-7
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-9 * np.max(np.abs(ref)))


def test_fit_path_from_the_recorded_voltage_equals_the_chain():
    """At fine = 1 the recorded u (DAC output x gain) is the chain's actuator voltage at the samples, and
    drive_path/charge_basis/mechanics (what diagnose calls) give the chain's displacement."""
    rec, truth, model, u_cmd = _chain_run(_config({"name": "none"}))
    cols, h = mo.charge_basis(u_cmd, model.T, 1, truth.a)
    x = mo.mechanics(cols, h, truth.a0bar, truth.a1, 1) @ mo.products(truth)
    ref = rec[:, COL["x1"]]
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-9 * np.max(np.abs(ref)))


def test_creep_basis_equals_the_chains_creep():
    """diagnose's creep columns are lowpass(u, T, tau); the chain's creep is sum_i k_i g LP_tau_i(u_act)
    with g the operating static gain."""
    eff = {"name": "creep", "creep_gains": [0.02, 0.015], "creep_taus": [0.01, 0.05]}
    cfg = _config(eff)
    rec, truth, model, _ = _chain_run(cfg)
    u = np.ascontiguousarray(rec[:, COL["u_act"]])   # lowpass's one layout (diagnose passes contiguous columns)
    r = cfg.reference
    g = truth.operating_gain(r.offset - r.amplitude, r.offset + r.amplitude)
    xc = sum(k * g * lowpass(u, model.T, tau) for k, tau in zip(eff["creep_gains"], eff["creep_taus"]))
    ref = rec[:, COL["x_effect"]]
    assert np.ptp(ref) > 1e-9
    np.testing.assert_allclose(xc, ref, rtol=0, atol=1e-9 * np.max(np.abs(ref)))


def test_second_mode_basis_equals_the_chains_second_mode():
    """The chain's second mode is k2 b0bar/a0bar w2^2/(s^2 + 2 zeta w2 s + w2^2) q; the fit's basis is
    mode() of the charge columns [u, h1, h0] weighted by (c, b, q_h0)."""
    eff = {"name": "second_resonance", "resonance_hz": 3000.0, "resonance_zeta": 0.02, "resonance_gain": 0.1}
    rec, truth, model, _ = _chain_run(_config(eff))
    u = rec[:, COL["u_act"]]
    cols = mo.charge_columns(u, mo.total_variation(u), truth.a)
    x2 = eff["resonance_gain"] * truth.b0bar / truth.a0bar * (
        mode(cols, model.h, eff["resonance_hz"], eff["resonance_zeta"]) @ [truth.c, truth.b, truth.qh0])
    ref = rec[:, COL["x_effect"]]
    assert np.ptp(ref) > 1e-9
    np.testing.assert_allclose(x2, ref, rtol=0, atol=1e-9 * np.max(np.abs(ref)))


def test_fit_drive_of_the_amplifier_is_the_continuous_amplifier_half_a_sample_after_the_chains():
    """An amplifier of finite bandwidth (actuator_dynamics). The fit's drive path for u linear between samples is
    the continuous first-order amplifier's response (scipy.signal.lsim of the linear input: exact) at the fine
    grid's points. The chain (daq/chain.py) discretises its amplifier at the samples on the command held over
    the sample before: the continuous amplifier half a sample later, which the record's fitted u->x timing
    takes (0.26 % of the voltage's range apart at fine 4, 0.72 % without the half sample); the chain's
    displacement is the model's mechanics on the chain's actuator voltage."""
    from scipy import signal as sg

    eff = {"name": "actuator_dynamics", "actuator_bandwidth_hz": 900.0}
    rec, truth, model, u_cmd = _chain_run(_config(eff))
    fine, T = 4, model.T
    uf, _ = mo.drive_path(u_cmd, T, fine, mo.Drive(0, eff["actuator_bandwidth_hz"]))
    tau = 1.0 / (2 * np.pi * eff["actuator_bandwidth_hz"])
    tf = np.arange(len(uf)) * T / fine
    _, ref, _ = sg.lsim(([1.0], [tau, 1.0]), interpolate(u_cmd, fine), tf, X0=[u_cmd[0] * tau], interp=True)
    np.testing.assert_allclose(uf, ref, rtol=0, atol=1e-9 * np.ptp(ref))
    u_act = rec[:, COL["u_act"]]
    assert np.max(np.abs(u_act - u_cmd)) > 1.0          # the bandwidth matters
    half, _ = mo.drive_path(u_cmd, T, fine, mo.Drive(0, eff["actuator_bandwidth_hz"], shift=-0.5 * fine))
    assert np.max(np.abs(half[::fine] - u_act)) < 0.003 * np.ptp(u_act)
    assert np.max(np.abs(uf[::fine] - u_act)) > 0.005 * np.ptp(u_act)
    x = mo.mechanics(mo.charge_columns(u_act, mo.total_variation(u_act), truth.a), T, truth.a0bar, truth.a1, 1) \
        @ mo.products(truth)
    ref = rec[:, COL["x1"]]
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-9 * np.max(np.abs(ref)))


