"""The simulated DAQ chain (daq/chain.py) and the stage substep against their equations in matrix form."""

import math

import numpy as np
import pytest

from piezorun import config
from piezorun.daq import chain as ch
from piezorun.lti import FOH2, foh, pack_foh, state_space
from piezorun.plant.stage import stage_substep
from piezorun.plant.truth_effects import TruthEffects, effects_substep


def _qh_step(qh0, u0, u1, a, b):
    """(13)/(14) relative to the segment start."""
    if u1 >= u0:
        return -b / a + (qh0 + b / a) * math.exp(-a * (u1 - u0))
    return b / a + (qh0 - b / a) * math.exp(a * (u1 - u0))


def _quantize(v, v_min, v_max, bits):
    lsb = (v_max - v_min) / 2.0**bits
    return v_min + min(max(math.floor((v - v_min) / lsb + 0.5), 0.0), 2.0**bits - 1) * lsb


def test_foh2_layout_is_pack_foh():
    d = foh(*state_space(3.0, 0.5, 2.0), 1e-3)
    blk = FOH2.unpack(pack_foh(d, (4.0, 5.0)))
    np.testing.assert_array_equal(blk["Phi"], d.Phi.ravel())
    np.testing.assert_array_equal(blk["G0"], d.G0[:, 0])
    np.testing.assert_array_equal(blk["G1"], d.G1[:, 0])
    assert (blk["x1"], blk["x2"]) == (4.0, 5.0)


def test_stage_substep_is_15_and_6_in_matrix_form(params):
    """q_h by (13)/(14), q = c u + q_h (15), x <- Phi x + G0 q0 + G1 (q1 - q0) (FOH of (6))."""
    a, b, c = params.abc
    d = foh(*state_space(params.a0bar, params.a1, params.b0bar), 5e-6)
    F = pack_foh(d, (1e-7, 2e-4))
    x = np.array([1e-7, 2e-4])
    rng = np.random.default_rng(4)
    qh, u = 0.0, 0.0
    q = c * u + qh
    for _ in range(200):
        u1 = u + rng.normal(0, 2.0)
        qh_want = _qh_step(qh, u, u1, a, b)
        q1_want = c * u1 + qh_want
        x = d.Phi @ x + d.G0[:, 0] * q + d.G1[:, 0] * (q1_want - q)
        qh, q1 = stage_substep(F, 0, qh, u, u1, q, a, b / a, c)
        assert qh == pytest.approx(qh_want, rel=1e-12, abs=1e-30) and q1 == pytest.approx(q1_want, rel=1e-12)
        np.testing.assert_allclose(F[[FOH2.x1, FOH2.x2]], x, rtol=1e-12, atol=1e-25)
        u, q = u1, q1


def _plain_sample(m: ch.ChainModel, st: dict, k: int, v: float, ex, ei) -> dict:
    """One controller sample of the chain as the substep recursion in matrix form."""
    S, h = m.substeps, m.h
    dr, ax, ai = m.drive, m.aa_x, m.aa_i
    q_start = st["q"]
    for j in range(S):
        st["xd"] = dr.Ad @ st["xd"] + dr.B0 * v                     # ZOH drive: v held over the sample
        u1 = dr.C @ st["xd"] + dr.D * v
        qh1 = _qh_step(st["qh"], st["u"], u1, m.a, m.b)
        q1 = m.c * u1 + qh1
        st["xm"] = m.mech.Phi @ st["xm"] + m.mech.G0[:, 0] * st["q"] + m.mech.G1[:, 0] * (q1 - st["q"])
        i_avg = (q1 - st["q"]) / h
        vx = (st["xm"][0] + ex[k * S + j + 1]) / m.gain_x
        st["xax"] = ax.Ad @ st["xax"] + ax.B0 * st["vx"] + ax.B1 * (vx - st["vx"])   # FOH between nodes
        vi = (i_avg + ei[k * S + j]) / m.gain_i
        st["xai"] = ai.Ad @ st["xai"] + ai.B0 * vi                              # ZOH over substep j
        st.update(u=u1, qh=qh1, q=q1, vx=vx, vi=vi)
    yx = ax.C @ st["xax"] + ax.D * st["vx"]
    yi = ai.C @ st["xai"] + ai.D * st["vi"]
    return {"x1": st["xm"][0], "x2": st["xm"][1], "q": st["q"], "qh": st["qh"], "i": (st["q"] - q_start) / (S * h),
            "u_act": st["u"], "v_interferometer": st["vx"], "v_current": st["vi"], "v_interferometer_aa": yx,
            "v_current_aa": yi, "adc_interferometer": _quantize(yx, *m.adc), "adc_current": _quantize(yi, *m.adc),
            "x_effect": 0.0}


def test_chain_sample_is_the_substep_recursion(cfg):
    """chain_sample (filters advanced a whole sample at once) against the substep recursion of the
    drive, stage (15)/(6), sensors and anti-aliasing filters in matrix form, to 1e-12."""
    m = ch.ChainModel.from_config(cfg)
    F = m.pack(0.0)
    n = 300
    err = ch.SensorErrors.generate(cfg, n)
    st = {"xd": np.zeros(m.drive.Ad.shape[0]), "xax": np.zeros(m.aa_x.Ad.shape[0]),
          "xai": np.zeros(m.aa_i.Ad.shape[0]), "xm": np.zeros(2), "qh": 0.0, "u": 0.0, "q": 0.0, "vx": 0.0, "vi": 0.0}
    v = 0.4 * np.sin(np.arange(n) * 0.05) + 0.1
    got, want = [], []
    CL = ch.chain_layout(F)
    for k in range(n):
        adc = ch.chain_sample(k, v[k], F, err.x, err.i, err.d, CL)
        want.append(list(_plain_sample(m, st, k, v[k], err.x, err.i).values()))
        got.append(F[ch.CH.span("rec")].copy())
        assert adc == (got[-1][ch.REC.adc_interferometer], got[-1][ch.REC.adc_current])
    got, want = np.array(got), np.array(want)
    scale = np.max(np.abs(want), axis=0)
    for j, name in enumerate(ch.REC._fields):
        np.testing.assert_allclose(got[:, j], want[:, j], rtol=0, atol=1e-12 * scale[j], err_msg=name)


def test_effects_substep_in_matrix_form(params):
    """Creep elements (exact first-order lag of u linear over h) and the second mode (FOH of its
    state space, driven by q) against their matrix forms."""
    h = 5e-6
    w2 = 2 * math.pi * 3000.0
    A2, B2 = state_space(w2 * w2, 2 * 0.02 * w2, 0.1 * w2 * w2)
    fx = TruthEffects(creep=((1e-8, 0.01), (2e-9, 0.2)), mode2=foh(A2, B2, h), disturbance=True)
    F = fx.pack(h)
    ys = np.zeros(2)
    x2 = np.zeros(2)
    rng = np.random.default_rng(5)
    u0, q0 = 0.0, 0.0
    for _ in range(100):
        u1, q1, d1 = u0 + rng.normal(), q0 + rng.normal() * 1e-7, rng.normal() * 1e-9
        want = d1
        for i, (g, tau) in enumerate(fx.creep):
            e = math.exp(-h / tau)
            ys[i] = e * ys[i] + (1 - e) * u0 + (1 - tau / h * (1 - e)) * (u1 - u0)
            want += g * ys[i]
        x2 = fx.mode2.Phi @ x2 + fx.mode2.G0[:, 0] * q0 + fx.mode2.G1[:, 0] * (q1 - q0)
        want += x2[0]
        got = effects_substep(F, 0, u0, u1, q0, q1, d1)
        assert got == pytest.approx(want, rel=1e-12, abs=1e-24)
        u0, q0 = u1, q1


def test_chain_with_effects_reads_them_from_plant(cfg):
    """The chain's effects block is plant/truth_effects' (creep of a config's effect)."""
    e = config.PlantEffectConfig(name="creep", creep_gains=[0.02], creep_taus=[0.05])
    m = ch.ChainModel.from_config(cfg, None, e)
    assert len(m.effects.creep) == 1 and m.effects.mode2 is None and not m.effects.disturbance
    F = m.pack()
    assert int(F[ch.CH.o_fx]) > 0
    assert ch.ChainModel.from_config(cfg).pack()[ch.CH.o_fx] == 0
