"""Rate-dependent hysteresis (a rate term in the width of (15)) and creep over decades:
the truth plant, the diagnosis, the closed loop and the config (issue 14, item 6)."""

import numpy as np
import pytest
from typer.testing import CliRunner

from piezorun import config
from piezorun.analysis import diagnosis as dg
from piezorun.analysis.diagnose import diagnose
from piezorun.analysis.measured import read_run, write_csv
from piezorun.cli.main import app
from piezorun.control import effect_compensation as ec
from piezorun.daq import chain as ch
from piezorun.experiments import plant_effect as pe
from piezorun.experiments.runner import run_scenario
from piezorun.experiments.scenarios import parameter_error_study
from piezorun.experiments.simulate import simulate_run, with_effect
from piezorun.effects.creep import CREEP_MAX_RECORDS
from piezorun.plant.hysteresis import loop_qh_extremes, qh_path, qh_path_rate, work_per_cycle

from .test_diagnose import MEASURED, short_config
from .test_plant_effect import SHORT, _diag, _open_loop, _three, short  # noqa: F401  (short: a fixture)

RATE = "rate_dependent_hysteresis"


def _triangle(f: float, h: float, periods: int, lo: float = 10.0, hi: float = 50.0) -> np.ndarray:
    t = np.arange(int(round(periods / (f * h))) + 1) * h
    ph = np.mod(t * f, 1.0)
    return lo + (hi - lo) * np.where(ph < 0.5, 2 * ph, 2 - 2 * ph)


def _area(u: np.ndarray, q: np.ndarray) -> float:
    """|closed integral q du| over the loop [J] (trapezoids)."""
    return abs(float(np.sum(0.5 * (q[1:] + q[:-1]) * np.diff(u))))


def _last_loop(f, h, width, a, b):
    u = _triangle(f, h, 8)
    qh = qh_path_rate(u, 0.0, a, b, width, h)
    n = int(round(1 / (f * h)))
    return u[-n - 1:], qh[-n - 1:]


# ---------------------------------------------------------------- truth plant

def test_zero_rate_term_is_the_rate_independent_closed_form(params):
    """w = 0: q_h is (13)/(14); on the periodic loop its extremes and its area are the closed forms."""
    a, b, _ = params.abc
    u, qh = _last_loop(10.0, 2e-5, 0.0, a, b)
    q_lo, q_hi = loop_qh_extremes(10.0, 50.0, a, b)
    assert qh[np.argmin(u)] == pytest.approx(q_lo, rel=1e-9)
    assert qh[np.argmax(u)] == pytest.approx(q_hi, rel=1e-9)
    assert np.array_equal(qh_path_rate(u, 0.0, a, b, 0.0, 2e-5), qh_path(u, 0.0, a, b))
    assert _area(u, qh) == pytest.approx(work_per_cycle(10.0, 50.0, a, b), rel=1e-5)


def test_loop_widens_with_the_drive_rate_and_tends_to_the_rate_independent_one(params):
    a, b, _ = params.abc
    h, w = 2e-5, 2e-4
    area = lambda f, width: _area(*_last_loop(f, h, width, a, b))  # noqa: E731
    slow, fast = area(2.0, w), area(20.0, w)
    assert fast > 1.2 * slow
    # on a triangle |du/dt| = 2 (50 - 10) f is constant: the loop is (13)/(14) with b (1 + w |du/dt|)
    assert fast == pytest.approx(work_per_cycle(10.0, 50.0, a, b * (1 + w * 80.0 * 20.0)), rel=1e-5)
    # w -> 0: the area tends to the rate-independent closed form, monotonically
    ref = work_per_cycle(10.0, 50.0, a, b)
    errs = [abs(area(20.0, v) / ref - 1) for v in (2e-4, 2e-5, 2e-6, 0.0)]
    assert errs[0] > errs[1] > errs[2] > errs[3] and errs[3] < 1e-5


def test_chain_loop_widens_with_the_drive_rate(short):  # noqa: F811
    """In the compiled chain (the truth of simulate and the closed loop): the q-u loop of a faster
    triangle is wider with the rate term, and the same without it."""
    e = config.PlantEffectConfig(name=RATE, rate_width=2e-4)

    def area(effect, f):
        T = 1 / short.daq.sample_rate_hz
        u = _triangle(f, T, 3, 10.0, 40.0)
        rec, _, _ = _open_loop(short, effect, u)
        n = int(round(1 / (f * T)))
        return _area(rec[-n - 1:, ch.SIG_UACT], rec[-n - 1:, ch.SIG_Q])

    assert area(e, 25.0) > 1.15 * area(e, 2.5)
    assert area(None, 25.0) == pytest.approx(area(None, 2.5), rel=0.01)


def test_rate_aware_compensator_linearises_the_rate_dependent_stage(params):
    """(27) with b at the board's own |du*/dt| makes c u* + q_h = K_q u on the rate-dependent (15)
    (u* linear between samples); the rate-independent compensator leaves the rate term's error."""
    a, b, c = params.abc
    kq, T, w = c - b, 2e-5, 2e-4
    u = _triangle(10.0, T, 3)
    du = np.gradient(u, T)

    def run(width):
        PF = ec.pack_rate_hysteresis(width)
        qh, up, us = 0.0, u[0], np.empty(len(u))
        for k in range(len(u)):
            us[k], _, qh = ec.rate_compensate(PF, u[k], du[k], qh, up, a, b, c, kq)
            up = u[k]
        q = c * us + qh_path_rate(us, 0.0, a, b, w, T)
        late = slice(len(u) // 3, None)
        return float(np.sqrt(np.mean((q - kq * u)[late] ** 2)))

    aware, nominal = run(w), run(0.0)
    assert aware < 0.02 * nominal, (aware, nominal)


# ---------------------------------------------------------------- diagnosis

def test_diagnosis_names_rate_dependent_hysteresis_and_recovers_its_rate_term(tmp_path):
    """The shipped design drives triangles at 5 and 20 Hz (two rates): w within 2 %."""
    w = 1e-4
    cfg = with_effect(short_config(), {"name": RATE, "rate_width": w}, 13)
    cols, _ = simulate_run(cfg)
    path = tmp_path / "run.csv"
    write_csv(path, cols)
    res = diagnose(read_run(path))
    assert res.effect == RATE, res.reason
    assert isinstance(res.augmented.effect, dg.RateDependentHysteresis)
    assert res.augmented.effect.width == pytest.approx(w, rel=0.02)
    assert res.residual_rms_before / res.residual_rms_after >= 2
    back = dg.Diagnosis.from_json(res.to_json())
    assert back.augmented.effect == res.augmented.effect
    assert res.to_dict()["units"][f"{RATE}.width"] == "s/V"


def test_diagnosis_names_creep_spanning_five_decades(tmp_path):
    """Creep of 5 ms, 0.5 s and 50 s (a 56 s record at 1 kHz): the fixed log-spaced bank names it,
    its time constants distinct by construction, and leaves the residual near the noise floor."""
    d = config.load(MEASURED).model_dump()
    m = d["measurement"]
    m["sample_rate_hz"] = 1000.0
    m["excitation"] = [
        {"kind": "triangle", "amplitude_v": 20.0, "offset_v": 30.0, "frequency_hz": 5.0, "duration": 4.0},
        {"kind": "steps", "levels_v": [10.0, 45.0, 20.0, 40.0, 25.0], "duration": 10.0, "ramp": 0.005},
        {"kind": "triangle", "amplitude_v": 8.0, "offset_v": 25.0, "frequency_hz": 20.0, "duration": 2.0}]
    m["effect"] = {"name": "creep", "creep_gains": [0.02, 0.015, 0.03], "creep_taus": [0.005, 0.5, 50.0]}
    d["seed"] = 3
    cols, _ = simulate_run(config.from_dict(d))
    path = tmp_path / "creep.csv"
    write_csv(path, cols)
    res = diagnose(read_run(path))
    assert res.effect == "creep", res.reason
    taus = res.augmented.effect.taus
    assert len(set(taus)) == len(taus) and min(taus) <= 0.005 and max(taus) >= 10.0
    # 3 samples .. the bank's reach past the record (a creep slower than the record: effects/creep.py)
    assert all(t >= 3e-3 for t in taus) and max(taus) <= CREEP_MAX_RECORDS * 56.0
    cand = next(c for c in res.candidates if c.effect == "creep")
    # the BIC counts one parameter per element: more elements than the two free taus of before
    assert len([k for k in cand.params if k.startswith("creep_tau")]) == len(taus)
    assert res.residual_rms_after <= 1.5 * res.noise_rms, (res.residual_rms_after, res.noise_rms)


# ---------------------------------------------------------------- closed loop

def test_rate_aware_compensator_beats_the_nominal_one(short):  # noqa: F811
    """With frozen exact estimates (section 9's ff_hc_exact) the rate-aware compensator removes the
    effect; with online identification the nominal board already absorbs it on a triangle (its
    |du/dt| is constant, so b (1 + w |du/dt|) is one constant b) and the augmented one is no worse."""
    e = pe.effect_config(short, RATE)
    c = pe.with_plant_effect(short, e)
    exact = next(s for s in parameter_error_study(0.0) if s.name == "ff_hc_exact")
    base, before, after = (run_scenario(short, exact).rms, run_scenario(c, exact).rms,
                           run_scenario(c, exact, augmented=e).rms)
    assert before / after >= 3.0, (base, before, after)
    assert after < 1.2 * base
    _, before, after = _three(short, RATE, "ff_hc")
    assert after <= 1.05 * before


def test_diagnosis_supplies_the_rate_term(tmp_path, short):  # noqa: F811
    p = _diag(tmp_path, RATE, dg.RateDependentHysteresis(width=1.5e-4))
    m = pe.model_from_diagnosis(p, pe.effect_config(short, RATE), short)
    assert m.name == RATE and m.rate_width == 1.5e-4


@pytest.mark.parametrize("value, needle", [("-1e-3", "rate_width"), ("nan", "rate_width"), ("2.0", "rate_width"),
                                           ('"fast"', "rate_width")])
def test_config_rejects_a_bad_lag_in_one_line(tmp_path, value, needle):
    bad = tmp_path / "bad.toml"
    bad.write_text(SHORT.read_text() + f'\n[plant_effect]\nname = "{RATE}"\nrate_width = {value}\n')
    res = CliRunner().invoke(app, ["run", str(bad), "--out", str(tmp_path / "o"), "--no-record"])
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in res.output, res.output
