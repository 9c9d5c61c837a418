"""The ISS on estimated states (control/iss.py): below the crossover f_c the loop tracks the
observer's position estimate, so stage displacement the model does not explain (an offset, creep)
is rejected; below the bias crossover f_b it is taken as the interferometer's bias (section 9);
interferometer noise reaches the position by the loop's noise gain (experiments/noise_gain.py)."""

from dataclasses import replace

import numpy as np
import pytest

from piezorun import config
from piezorun.daq.chain import CH
from piezorun.daq.converter import converter_steps
from piezorun.experiments.noise_gain import noise_rms
from piezorun.experiments.runner import COL, prepare, scenario_errors
from piezorun.experiments.scenarios import by_name

from .conftest import ROOT

OFFSET = 10e-9   # m: a stage displacement that appears when the scan starts


def _cfg(**over):
    d = config.load(ROOT / "configs" / "ci_short.toml").model_dump()
    for path, v in over.items():
        cur = d
        *head, last = path.split("__")
        for p in head:
            cur = cur[p]
        cur[last] = v
    return config.from_dict(d)


def _run(cfg, name, offset=0.0, exact=False, wide=False):
    """Error [m] (true, measured) over the window of ``name``; a constant stage displacement ``offset``
    from the scan's start (the truth plant's displacement disturbance)."""
    s = by_name(name)
    if exact:
        s = replace(s, parameter_error=0.0)
    loop = prepare(cfg, s, scenario_errors(cfg))
    if offset:
        loop.args["ed"] = np.full_like(loop.args["ed"], offset)
    if wide:   # no quantisation: the noise test compares two runs sample by sample
        F = loop.args["CH"]
        F[[CH.adc_min, CH.dac_min]] = -1e3
        F[[CH.adc_lsb, CH.adc_top]] = F[[CH.dac_lsb, CH.dac_top]] = converter_steps(-1e3, 1e3, 52)
    assert loop.advance(len(loop.t)) < 0
    log = loop.args["log"][loop.window]
    return log[:, COL["error"]], log[:, COL["error_measured"]], loop


# an interferometer without bias walk isolates the mechanism; the drift effect (walk 0) switches the
# truth plant's displacement disturbance on
NO_WALK = dict(sensors__interferometer__bias_random_walk=0.0,
               plant_effect={"name": "drift", "drift_walk": 0.0, "drift_quadratic": 0.0})


@pytest.mark.parametrize("name", ["iss", "iss_hc"])
def test_a_constant_displacement_offset_is_rejected(name):
    """f_b = 0 (the bias is the quiet segment's): the offset's steady-state error is below 10 % of the
    feedforward's (which keeps all of it)."""
    cfg = _cfg(iss__bias_crossover_hz=0.0, **NO_WALK)
    e_ff = _run(cfg, "ff_hc", OFFSET)[0] - _run(cfg, "ff_hc")[0]
    e_iss = _run(cfg, name, OFFSET)[0] - _run(cfg, name)[0]
    assert np.mean(e_ff) == pytest.approx(OFFSET, rel=0.02)
    assert abs(np.mean(e_iss)) < 0.1 * abs(np.mean(e_ff))


def test_below_the_bias_crossover_an_offset_is_sensor_bias():
    """With the default f_b (1 Hz, experiments/bias_crossover.py) a constant offset is, after
    1/(2 pi f_b) = 0.16 s, indistinguishable from the interferometer's bias (paper, section 9): the ISS
    keeps it like the feedforward. The lab proxy (the interferometer zeroed over the quiet segment, no
    observer state) shows it too: the offset came after the zero (the old "measured" error subtracted the
    observer's bias estimate and hid it, issue 23)."""
    cfg = _cfg(**NO_WALK)
    e_iss, m_iss, _ = _run(cfg, "iss_hc", OFFSET)
    e0, m0, _ = _run(cfg, "iss_hc")
    assert np.mean(e_iss - e0) == pytest.approx(OFFSET, rel=0.1)
    assert np.mean(m_iss - m0) == pytest.approx(OFFSET, rel=0.1)


def test_creep_is_rejected():
    """The creep plant effect (creep elements 2 % / 0.3 s and 1.5 % / 3 s of the static gain): the error
    it adds to ISS is below 20 % of what it adds to the feedforward (RMS over the window, f_b = 0)."""
    base = dict(iss__bias_crossover_hz=0.0, sensors__interferometer__bias_random_walk=0.0)
    creep = _cfg(plant_effect={"name": "creep", "creep_gains": [0.02, 0.015], "creep_taus": [0.3, 3.0]}, **base)
    none = _cfg(**base)
    added = {}
    for name in ("ff_hc", "iss_hc", "iss"):
        d = _run(creep, name)[0] - _run(none, name)[0]
        added[name] = np.sqrt(np.mean(d**2))
    assert added["ff_hc"] > 10e-9
    assert added["iss_hc"] < 0.2 * added["ff_hc"]
    assert added["iss"] < 0.2 * added["ff_hc"]


def test_doubled_interferometer_noise_changes_the_error_by_the_loop_noise_gain():
    """Same seed, noise density n and 2 n (no quantisation, estimates exact and frozen): the two errors
    differ by the noise response, whose RMS is the loop's noise gain (experiments/noise_gain.py) times n,
    within the statistics of a 1.5 s window at f_c = 20 Hz (~10 %): 25 %. The feedforward does not
    move at all."""
    n = 1e-11
    runs = {}
    for k in (1, 2):
        cfg = _cfg(sensors__interferometer__noise_density=k * n, reference__duration=2.6)
        for name in ("ff_hc", "iss_hc"):
            runs[k, name] = _run(cfg, name, exact=True, wide=True)
    loop = runs[1, "iss_hc"][2]
    o = loop.observer
    pred = noise_rms(n, o.Phi, o.Gam, o.K, o.T, cfg.iss.position_crossover_hz, cfg.iss.bias_crossover_hz,
                     cfg.iss.disturbance_bandwidth_hz, cfg.plant.b0bar / cfg.plant.a0bar)
    diff = runs[2, "iss_hc"][0] - runs[1, "iss_hc"][0]
    assert np.sqrt(np.mean(diff**2)) == pytest.approx(pred, rel=0.25)
    assert np.max(np.abs(runs[2, "ff_hc"][0] - runs[1, "ff_hc"][0])) < 1e-3 * pred


# ---- the bias crossover's rule and its price (experiments/bias_crossover.py) ----

@pytest.mark.parametrize("name", ["table4.toml", "ci_short.toml"])
def test_the_default_bias_crossover_follows_its_rule(name):
    """f_b of the config is a decade below the scan frequency, and there the bias walk's share in the true
    position is below the interferometer's white noise in its band; that floor would allow f_b down to
    0.375 Hz, where the share reaches it."""
    from piezorun.experiments import bias_crossover as bc

    cfg = config.load(ROOT / "configs" / name)
    obs = prepare(cfg, by_name("iss_hc"), scenario_errors(cfg)).observer
    f_b = cfg.iss.bias_crossover_hz
    assert f_b == pytest.approx(bc.default_crossover(cfg))
    floor = bc.noise_floor(cfg)
    assert 0.8e-9 < floor < 1.1e-9   # 1e-11 m/sqrt(Hz) x sqrt(1.11 x 8 kHz)
    assert bc.walk_share(cfg, obs, f_b) < 0.7 * floor
    low = bc.lowest_crossover(cfg, obs)
    assert 0.3 < low < 0.45
    assert bc.walk_share(cfg, obs, low) <= floor < bc.walk_share(cfg, obs, 0.9 * low)


def test_walk_share_is_the_high_passed_walk():
    """Well below f_c the ISS passes the walk high-passed at f_b: an Ornstein-Uhlenbeck process of RMS
    sigma / sqrt(4 pi f_b)."""
    from piezorun.experiments import bias_crossover as bc

    cfg = _cfg()
    obs = prepare(cfg, by_name("iss_hc"), scenario_errors(cfg)).observer
    sigma = cfg.sensors.interferometer.bias_random_walk
    for f_b in (0.1, 0.4):
        assert bc.walk_share(cfg, obs, f_b) == pytest.approx(sigma / np.sqrt(4 * np.pi * f_b), rel=0.15)


LOW_FB = 0.01   # Hz: 1/(2 pi f_b) = 16 s, far beyond the run


@pytest.mark.parametrize("name", ["iss", "iss_hc"])
def test_an_offset_is_rejected_where_the_bias_crossover_allows_it(name):
    """With the default bias walk at f_b = 0.01 Hz the ISS keeps below 15 % of an offset the feedforward
    keeps entirely (7.8 %; offset_kept predicts 8.1 % at the window's middle); the same noise in both runs, so the walk
    cancels in the difference."""
    from piezorun.experiments.bias_crossover import offset_kept

    cfg = _cfg(iss__bias_crossover_hz=LOW_FB, plant_effect=NO_WALK["plant_effect"])
    e_ff = _run(cfg, "ff_hc", OFFSET)[0] - _run(cfg, "ff_hc")[0]
    e_iss = _run(cfg, name, OFFSET)[0] - _run(cfg, name)[0]
    assert np.mean(e_ff) == pytest.approx(OFFSET, rel=0.02)
    kept = np.mean(e_iss) / np.mean(e_ff)
    assert 0.0 < kept < 0.15
    assert kept == pytest.approx(offset_kept(LOW_FB, 1.35), abs=0.05)


def test_creep_is_rejected_where_the_bias_crossover_allows_it_and_not_at_the_default():
    """The creep effect with the default bias walk: at f_b = 0.01 Hz the error it adds to ISS (+HC) is
    below 15 % of what it adds to FF+HC (6 %); at the default f_b the ISS keeps most of it (94 %) (the trade-off the
    walk forces: at 0.01 Hz the walk's share is ~6x the noise floor)."""
    from piezorun.experiments import bias_crossover as bc

    ce = {"name": "creep", "creep_gains": [0.02, 0.015], "creep_taus": [0.3, 3.0]}
    added = {}
    for f_b in (LOW_FB, None):
        over = {} if f_b is None else {"iss__bias_crossover_hz": f_b}
        creep, none = _cfg(plant_effect=ce, **over), _cfg(**over)
        for name in ("ff_hc", "iss_hc", "iss"):
            d = _run(creep, name)[0] - _run(none, name)[0]
            added[f_b, name] = np.sqrt(np.mean(d**2))
    assert added[LOW_FB, "ff_hc"] > 10e-9
    assert added[LOW_FB, "iss_hc"] < 0.15 * added[LOW_FB, "ff_hc"]
    assert added[LOW_FB, "iss"] < 0.15 * added[LOW_FB, "ff_hc"]
    assert added[None, "iss_hc"] > 0.7 * added[None, "ff_hc"]
    cfg = _cfg(iss__bias_crossover_hz=LOW_FB)
    obs = prepare(cfg, by_name("iss_hc"), scenario_errors(cfg)).observer
    assert bc.walk_share(cfg, obs, LOW_FB) > 4 * bc.noise_floor(cfg)
