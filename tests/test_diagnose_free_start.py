"""A record cut from a running experiment starts mid-motion (diagnose/free_start.py): the first mode
rings from a state the model started on its first input's equilibrium lacks. On a triangle drive the
corners ring as much, so no start-up transient is left out; the first mode's free response from the
record's initial state is fitted then (and only then: a record that starts at rest keeps none)."""

import numpy as np
from scipy import signal

from piezorun.analysis.diagnose import diagnose
from piezorun.analysis.measured import read_run, write_csv

from .synthetic_stages import duhem_charge, zoh_mode


def _triangle_record(cut_s: float, fs=20000.0, seconds=1.0, f1=1000.0, zeta=0.03, U=100.0, noise=0.3e-9, seed=5):
    """t, u, x of a clean stage behind a ZOH DAC driven by a 50 Hz triangle (own generator: (15) and (6)
    exact at the sample rate), the first ``cut_s`` seconds of the motion not recorded."""
    rng = np.random.default_rng(seed)
    T = 1 / fs
    n0, n = int(round(cut_s * fs)), int(round(seconds * fs))
    t = np.arange(n0 + n) * T
    u = 0.5 * U * (1 + signal.sawtooth(2 * np.pi * 50.0 * t, 0.5))
    a, c = 1.5 / U, 1e-6
    q = duhem_charge(u, a, 0.15 * c, c)
    gain = 10e-6 / (c * U)                  # [m/C]: a 10 um stroke
    Ad, Bd = zoh_mode(f1, zeta, gain, T)
    X = np.zeros((len(t), 2))
    X[0, 0] = gain * q[0]
    for k in range(len(t) - 1):
        X[k + 1] = Ad @ X[k] + Bd * q[k]
    x = X[:, 0] + noise * rng.standard_normal(len(t))
    return t[:n], u[n0:], x[n0:]


def test_a_record_started_mid_motion_gets_the_free_response_and_answers_none(tmp_path):
    t, u, x = _triangle_record(cut_s=0.0123)     # 2.3 ms after a corner: the mode rings at ~60 % of its kick
    path = tmp_path / "mid.csv"
    write_csv(path, {"t": t, "u": u, "x": x})
    res = diagnose(read_run(path))
    assert "free response from the record's initial state fitted" in res.model_reason, res.model_reason
    assert res.effect == "none", res.reason
    assert res.residual_rms_before <= 1.15 * res.noise_rms, (res.residual_rms_before, res.noise_rms)


def test_a_record_started_at_rest_keeps_none(tmp_path):
    t, u, x = _triangle_record(cut_s=0.0)
    path = tmp_path / "rest.csv"
    write_csv(path, {"t": t, "u": u, "x": x})
    res = diagnose(read_run(path))
    assert "started on the static equilibrium" in res.model_reason, res.model_reason
    assert res.effect == "none", res.reason


def test_a_column_that_vanishes_on_the_identification_rows_gets_no_coefficient(tmp_path):
    """A decay that dies out before the first identification row (validation rows before it: the start-up
    transient left out of both sets) is not determined there. Scaled to those rows it fitted their noise
    with a coefficient that multiplied its far larger values on the earlier validation rows (an
    independent generator's record: gain_qh0 1.9e107, a nominal residual of 7.9e18 nm)."""
    from piezorun.analysis.diagnose.pipeline import _problem

    t, u, x = _triangle_record(cut_s=0.0, seconds=0.2)
    path = tmp_path / "rest.csv"
    write_csv(path, {"t": t, "u": u, "x": x})
    run = read_run(path)
    pb, _, _ = _problem((run,), 1 / run.T, 4)
    n = len(t)
    k = np.arange(n)
    pb.ident = k >= n // 2
    pb.valid = (k >= n // 4) & ~pb.ident
    A = np.c_[np.exp(-k / 20.0), np.ones(n), np.sin(k / 7.0)]
    Ai = A[pb.ident]
    ident_max = np.abs(Ai).max(axis=0)
    dead = pb._vanishing(A, ident_max)
    assert dead.tolist() == [True, False, False]
    y = np.random.default_rng(1).standard_normal(pb.ident.sum()) + 3.0 * Ai[:, 1] - 2.0 * Ai[:, 2]
    Xs = Ai / ident_max
    coef = pb._normal_solve((), ["d", "o", "s"], Xs.T @ Xs, Xs.T @ y, Xs, None, y, dead) / ident_max
    ref = np.linalg.lstsq(Ai[:, 1:], y, rcond=None)[0]
    assert coef[0] == 0.0
    np.testing.assert_allclose(coef[1:], ref, rtol=1e-9)
    # without the rule the decay takes a coefficient that blows up on the validation rows
    free = pb._normal_solve((), ["d", "o", "s"], Xs.T @ Xs, Xs.T @ y, Xs, None, y) / ident_max
    assert abs(free[0] * A[pb.valid, 0]).max() > 1e6 * np.abs(y).max()
