"""The diagnosis's creep bank has gains of one sign, the static gain's (issue 22, the blind sets' false
creep): a creeping stage keeps moving the way it was driven (effects/creep.py); a bank of free sign
is a generic slow filter and fitted residuals that are not creep. Short records (a few seconds each)."""

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from piezorun import lti
from piezorun.analysis.diagnose import diagnose
from piezorun.analysis.measured import read_run, write_csv
from piezorun.experiments.simulate import simulate_run

from .synthetic_stages import diagnosed, stage_config

# the creep stage of test_diagnose_stages (stage 0 / creep of the benchmark)
STAGE = {"f1": 708.0, "zeta": 0.066, "gain": 2.7, "duhem": [1.0, 1.17, 0.94]}
CREEP = {"name": "creep", "creep_gains": [0.021, 0.029], "creep_taus": [0.37, 3.7]}


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_signed_solve_is_the_exact_constrained_least_squares(sign):
    from piezorun.analysis.diagnose.problem import signed_solve

    rng = np.random.default_rng(4)
    for _ in range(4):
        A = rng.standard_normal((300, 9))
        A[:, 4:] = np.cumsum(A[:, 4:], axis=0)        # slow, correlated columns (a bank)
        y = rng.standard_normal(300)
        G, rhs = A.T @ A, A.T @ y
        idx = np.arange(4, 9)
        c = signed_solve(G, rhs, np.linalg.solve(G, rhs), idx, sign)
        lo, hi = np.full(9, -np.inf), np.full(9, np.inf)
        (lo if sign > 0 else hi)[idx] = 0.0
        ref = lsq_linear(A, y, bounds=(lo, hi), tol=1e-12, method="bvls").x
        assert np.all(sign * c[idx] >= 0)
        assert np.sum((A @ c - y) ** 2) <= np.sum((A @ ref - y) ** 2) * (1 + 1e-9)
        np.testing.assert_allclose(c, ref, atol=1e-8)


def _record(tmp_path, effect, post=None, name="run.csv"):
    cfg = stage_config(STAGE, fs=5000.0, drive="sine_2hz", current=False, scale=0.5, effect=effect, seed=700)
    if post is None:      # the record as simulated: test_diagnose_stages diagnoses the creep one too
        return diagnosed(cfg, tmp_path)[0]
    cols, _ = simulate_run(cfg)
    cols = dict(cols, x=post(cols["t"], cols["x"]))
    write_csv(tmp_path / name, cols)
    return diagnose(read_run(tmp_path / name))


def _creep_gains(res):
    got = [e for e in res.effects if e.effect == "creep"]
    assert got, res.reason
    return np.array(got[0].params.gains)


@pytest.mark.parametrize("flip", [1.0, -1.0])
def test_a_creep_stage_is_named_creep_with_gains_of_the_static_gains_sign(tmp_path, flip):
    """flip -1: the same record with x = -x (a sensor mounted the other way: static gain negative)."""
    res = _record(tmp_path, CREEP, None if flip > 0 else (lambda t, x: -x))
    assert res.effect == "creep", res.reason
    assert res.residual_rms_after <= 1.25 * res.noise_rms
    g = flip * _creep_gains(res)          # [m/V], the static gain's sign
    assert np.all(g >= 0) and g.max() > 0, g
    assert flip * res.nominal.gain_c > 0
    # the fitted creep (sum of the elements' gains over the static gain) is the truth's 5 % within a factor 2
    total = np.sum(g) / abs(res.nominal.gain_c - res.nominal.gain_b)
    assert 0.025 < total < 0.1, total


def test_a_relaxation_against_the_drive_is_not_creep(tmp_path):
    """A sensor that gives back 4 % of the displacement over 0.4 s (an AC-coupled readout): the step
    response falls where creep's rises. A free-sign bank fits it exactly (named creep before); a creep
    cannot."""
    def ac_coupled(t, x):
        return x - 0.04 * lti.lowpass(np.ascontiguousarray(x - x[0]), t[1] - t[0], 0.4)

    res = _record(tmp_path, {"name": "none"}, ac_coupled)
    assert "creep" not in [e.effect for e in res.effects], res.reason
    cr = next((f for f in res.fits["selection"].first_round.fits if f.effect == "creep"), None)
    if cr is not None:
        g = np.array([v for k, v in cr.coef.items() if k.startswith("creep_gain_")])
        assert np.all(g >= 0), g


def test_sensor_drift_is_not_also_named_creep(tmp_path):
    """A sensor drift (a quadratic ramp plus a random walk) on a stage unlike the paper's, mixed drive:
    the free-sign bank fitted what the drift knots leave and was named after drift (drift + creep)."""
    stage = {"f1": 3309.0, "zeta": 0.0164, "gain": 1.611, "duhem": [1.301, 1.349, 0.909]}
    eff = {"name": "drift", "drift_walk": 1.96e-09, "drift_quadratic": -4.35e-08}
    # scale 0.25 (a 3.5 s record; was 0.5): drift alone still named (half the time)
    cfg = stage_config(stage, fs=10000.0, drive="mixed", current=True, scale=0.25, effect=eff, seed=607)
    cols, _ = simulate_run(cfg)
    write_csv(tmp_path / "run.csv", cols)
    res = diagnose(read_run(tmp_path / "run.csv"))
    assert [e.effect for e in res.effects] == ["drift"], res.reason
