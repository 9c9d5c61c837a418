"""DAQ chain: converters, filters, sensors and the measured charge."""

import numpy as np
import pytest

from piezorun import config
from piezorun.daq import chain as ch
from piezorun.daq.converter import quantize, quantize_array
from piezorun.lti import butterworth, discretize, lti_simulate
from piezorun.daq.sensors import white_sigma


def test_quantization_step_equals_lsb(cfg):
    adc = cfg.daq.adc
    v = np.linspace(-1.0, 1.0, 200001)
    q = quantize_array(v, adc.v_min, adc.v_max, adc.bits)
    steps = np.diff(np.unique(q))
    np.testing.assert_allclose(steps, adc.lsb, rtol=1e-9)
    assert np.max(np.abs(q - v)) <= adc.lsb / 2 * (1 + 1e-9)
    assert quantize(0.0, adc.v_min, adc.v_max, adc.bits) == 0.0
    # saturation at the ends of the range
    assert quantize(50.0, adc.v_min, adc.v_max, adc.bits) == pytest.approx(adc.v_max - adc.lsb)
    assert quantize(-50.0, adc.v_min, adc.v_max, adc.bits) == adc.v_min


@pytest.mark.parametrize("order,fc", [(1, 2000.0), (2, 8000.0), (4, 5000.0)])
def test_filter_minus_3db_point_is_its_cutoff(order, fc):
    sys = butterworth(order, fc)
    assert abs(sys.response(fc)[0]) == pytest.approx(1 / np.sqrt(2), rel=1e-12)
    # measured on the discretised filter: steady sine at fc
    h = 1.0 / (fc * 2000)
    t = np.arange(0, 40 / fc, h)
    y = lti_simulate(discretize(sys, h, "foh"), np.sin(2 * np.pi * fc * t))
    tail = t > 20 / fc
    amp = 2 * np.abs(np.mean(y[tail] * np.exp(-2j * np.pi * fc * t[tail])))
    assert amp == pytest.approx(1 / np.sqrt(2), rel=1e-3)


def _quiet(cfg, **current):
    data = cfg.model_dump()
    data["sensors"]["interferometer"].update(noise_density=1e-18, bias=0.0, bias_random_walk=0.0)
    data["sensors"]["current"].update(noise_density=1e-18, bias_random_walk=0.0, **current)
    return config.from_dict(data)


def test_constant_current_bias_integrates_to_a_charge_ramp(cfg):
    lsb_a = cfg.daq.adc.lsb * abs(cfg.sensors.current.gain)
    bias = 10 * lsb_a  # a whole number of ADC codes, so quantisation is exact
    c = _quiet(cfg, bias=bias)
    n = 4000
    out = ch.run_open_loop(c, np.zeros(n))
    slope = np.polyfit(out["t"][100:], out["q_meas"][100:], 1)[0]
    assert slope == pytest.approx(bias, rel=1e-9)


def test_chain_passes_the_stage_static_gain(cfg, params):
    """Slow ramp through the quiet chain: x follows b0bar q / a0bar, i = dq/dt, x_meas = x."""
    c = _quiet(cfg, bias=0.0)
    fs = c.daq.sample_rate_hz
    n = int(0.2 * fs)
    u = np.linspace(0.0, 40.0, n)
    out = ch.run_open_loop(c, u)
    k = n // 2
    assert out["x1"][k] == pytest.approx(params.b0bar / params.a0bar * out["q"][k], rel=2e-3)
    assert np.mean(out["i"][k:]) == pytest.approx((out["q"][-1] - out["q"][k - 1]) / (out["t"][-1] - out["t"][k - 1]), rel=1e-3)
    lsb_m = c.daq.adc.lsb * c.sensors.interferometer.gain
    # anti-aliasing lag of a 2nd-order Butterworth: sqrt(2)/w_c times the slope
    lag = np.sqrt(2) / (2 * np.pi * c.daq.anti_aliasing.cutoff_hz) * np.gradient(out["x1"], out["t"])[k]
    assert abs(out["x_meas"][k] - (out["x1"][k] - lag)) < lsb_m


def test_noise_level_matches_density(cfg):
    h = 1e-5
    assert white_sigma(1e-11, h) == pytest.approx(1e-11 * np.sqrt(1 / (2 * h)))
    err = ch.SensorErrors.generate(cfg, 20000)
    s = cfg.sensors.interferometer
    resid = np.diff(err.x)  # the bias walk is negligible over one step
    h = 1 / (cfg.daq.sample_rate_hz * cfg.daq.substeps)
    assert np.std(resid) / np.sqrt(2) == pytest.approx(white_sigma(s.noise_density, h), rel=0.02)
    assert np.mean(err.x) == pytest.approx(s.bias, abs=5 * s.bias_random_walk)


def test_same_seed_same_noise(cfg):
    a = ch.SensorErrors.generate(cfg, 100)
    b = ch.SensorErrors.generate(cfg, 100)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.i, b.i)


@pytest.mark.parametrize("hold", ["foh", "zoh"])
def test_sampled_block_equals_the_substep_recursion(hold):
    """A filter advanced a whole sample at once is the S-step recursion, to rounding."""
    from piezorun import lti as fl

    S, h = 4, 5e-6
    sys = fl.discretize(fl.series(butterworth(2, 8000.0), fl.first_order(1.0, 3000.0)), h, hold)
    ref = fl.pack_lti(sys)
    blk = fl.pack_sampled(sys, S)
    L, Lr = fl.sampled_layout(blk, 0), fl.lti_layout(ref, 0)
    xs, xb = fl.lti_state(ref, 0), fl.sampled_state(blk, 0)
    rng = np.random.default_rng(3)
    v0 = 0.0
    for _ in range(50):
        nodes = np.r_[v0, rng.standard_normal(S)]
        held = rng.standard_normal()
        # node outputs of an input held over the sample (the drive), from the state at its start
        tmp = ref.copy()
        want = []
        for j in range(S):
            fl.lti_step(tmp, Lr, held, held)
            want.append(fl.lti_output(tmp, Lr, held))
        got = [fl.sampled_node_output(blk, L, j + 1, held) for j in range(S)]
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)
        # ... and its state at the end of the sample (sum of the W_j)
        held_blk = blk.copy()
        fl.sampled_hold_advance(held_blk, L, held)
        np.testing.assert_allclose(held_blk[xb:xb + 3], tmp[xs:xs + 3], rtol=1e-12, atol=1e-14)
        # a sample of node inputs (FOH) / held substep inputs (ZOH)
        # FOH: node 0 enters at the start; ZOH: substep j's held value enters as input j
        fl.sampled_begin(blk, L, nodes[0] if hold == "foh" else 0.0)
        for j in range(S):
            a, b = (nodes[j], nodes[j + 1]) if hold == "foh" else (nodes[j + 1], nodes[j + 1])
            fl.lti_step(ref, Lr, a, b)
            fl.sampled_add(blk, L, j + 1, nodes[j + 1]) if hold == "foh" else fl.sampled_add(blk, L, j, nodes[j + 1])
        fl.sampled_end(blk, L)
        np.testing.assert_allclose(blk[xb:xb + 3], ref[xs:xs + 3], rtol=1e-12, atol=1e-14)
        assert fl.sampled_output(blk, L, nodes[-1]) == pytest.approx(fl.lti_output(ref, Lr, nodes[-1]), rel=1e-12, abs=1e-14)
        v0 = nodes[-1]
