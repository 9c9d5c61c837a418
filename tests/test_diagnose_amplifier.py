"""A slow amplifier behind a ZOH DAC (issue 22, brief actdrive): the drive path's amplifier is integrated
on the fine grid for the held input (analysis/model.amplifier_held), not at the samples and then held.
A 150 Hz amplifier behind one sample of latency on a 450 Hz mode (10 kHz, with the current column (8)):
at the samples the fit stopped at 138 Hz with no latency of its own (the record's timing took a sample)
and the actuator step left 16 % of the residual RMS (43 of 266 nm, 85x the 0.5 nm floor)."""

from piezorun.analysis.diagnose import diagnose
from piezorun.analysis.measured import read_run, write_csv

from .synthetic_stages import amplified_record


def test_a_slow_amplifier_behind_a_zoh_dac(tmp_path):
    path = tmp_path / "amp.csv"
    write_csv(path, amplified_record(current=True))
    res = diagnose(read_run(path))
    assert res.effects and res.effects[0].effect == "actuator_dynamics", res.reason
    eff = res.augmented.effect
    assert 0.95 * 150.0 <= eff.bandwidth_hz <= 1.05 * 150.0, eff
    assert eff.delay_samples == 1, eff
    step = res.effects[0]
    assert step.residual_rms_after <= 0.05 * step.residual_rms_before, step


def _latency_triangle(tmp_path, fs=40000.0, seconds=0.5, f1=2900.0, zeta=0.022, fa=3400.0, delay=4, U=11.5,
                      noise=0.6e-9, seed=5):
    """CSV of a 63 Hz triangle (1.4 .. 12.9 V) behind a ZOH DAC, ``delay`` samples of latency and a first-order
    amplifier of bandwidth ``fa`` [Hz] (both at the sample rate, exact for the held input), (15) and (6) exact
    per sample; a 1 um stroke, white noise [m]."""
    import math

    import numpy as np
    from scipy import signal

    from .synthetic_stages import duhem_charge, zoh_mode

    rng = np.random.default_rng(seed)
    T = 1 / fs
    n = int(round(seconds * fs))
    t = np.arange(n) * T
    u = 1.4 + U * 0.5 * (1 + signal.sawtooth(2 * np.pi * 63.0 * t, 0.5))
    e = math.exp(-2 * math.pi * fa * T)
    ud = np.r_[np.full(delay, u[0]), u[:n - delay]]
    v = signal.lfilter([1 - e], [1, -e], ud, zi=[e * ud[0]])[0]
    a, c = 0.8 / U, 1e-6
    q = duhem_charge(v, a, 0.09 * c, c)
    gain = 1e-6 / (c * U)
    Ad, Bd = zoh_mode(f1, zeta, gain, T)
    X = np.zeros((n, 2))
    X[0, 0] = gain * q[0]
    for k in range(n - 1):
        X[k + 1] = Ad @ X[k] + Bd * q[k]
    path = tmp_path / "latency.csv"
    write_csv(path, {"t": t, "u": u, "x": X[:, 0] + noise * rng.standard_normal(n)})
    return read_run(path)


def test_an_amplifier_behind_four_samples_of_latency_on_a_triangle(tmp_path):
    """A latency beyond the record's timing range read as a sharp hysteresis turn in the nominal fit (its rate
    a = 5.9 /V against the generator's 0.07), and every candidate started there: a pickup, the amplifier (3
    samples, 818 Hz) and a second mode (zeta 0.74) were named. The nominal restarted from the rate's scale
    (diagnose/restart.py) and the amplifier's delay screened past 3 samples: the amplifier alone, at the floor."""
    res = diagnose(_latency_triangle(tmp_path))
    assert "hysteresis rate refitted from its scale" in res.model_reason, res.model_reason
    assert res.nominal.a < 0.2, res.nominal
    assert res.verdict == "actuator_dynamics", res.reason
    assert res.augmented.effect.delay_samples >= 4, res.augmented.effect
    assert res.residual_rms_after <= 1.15 * res.noise_rms, (res.residual_rms_after, res.noise_rms)


def _fast_amplifier_record(tmp_path, fs=20000.0, n=20000, f1=3000.0, zeta=0.02, fa=7000.0, U=20.0, noise=0.1e-9,
                           seed=7):
    """CSV of a stage whose u is linear between samples (no hold DAC) behind a first-order amplifier of
    bandwidth ``fa`` [Hz] (0.35 fs), continuous (scipy.signal.lsim of the linear input, exact), q of (15) and
    the mode (6) on a grid 8x finer (lsim, the charge linear between its points); a multisine to 0.1 fs, a
    0.1 um stroke, white noise [m] (own generator, not the package's)."""
    import numpy as np
    from scipy import signal

    from .synthetic_stages import duhem_charge, multisine

    rng = np.random.default_rng(seed)
    R, T = 8, 1 / fs
    t = np.arange(n) * T
    u = multisine(t, 0.1 * fs, U, rng)
    tf = np.arange((n - 1) * R + 1) * T / R
    uf = np.interp(tf, t, u)
    tau = 1 / (2 * np.pi * fa)
    _, v, _ = signal.lsim(([1.0], [tau, 1.0]), uf, tf, X0=[u[0] * tau], interp=True)
    a, c = 1.5 / U, 1e-6
    q = duhem_charge(v, a, 0.15 * c, c)
    gain = 0.1e-6 / (c * U)
    w = 2 * np.pi * f1
    mode = signal.StateSpace([[0, 1], [-w * w, -2 * zeta * w]], [[0], [gain * w * w]], [[1, 0]], [[0]])
    _, x, _ = signal.lsim(mode, q, tf, X0=[gain * q[0], 0.0], interp=True)
    path = tmp_path / "fast_amp.csv"
    write_csv(path, {"t": t, "u": u, "x": x[::R] + noise * rng.standard_normal(n)})
    return path


def test_a_fast_amplifier_on_u_linear_between_samples_is_named_at_its_bandwidth(tmp_path):
    """A 7 kHz amplifier at 20 kHz on u linear between samples (blindC dev2 rec00: 12 kHz at 31.7 kHz): the
    drive path integrates it on the fine grid (analysis/model.amplifier_linear). Filtered at the samples on
    u[k] held over the sample before and joined linearly (main 0f58893), it was named at 16.2 kHz (dev2 rec00:
    not at all, the nominal's delay and anti-aliasing low-pass had taken its lag)."""
    res = diagnose(read_run(_fast_amplifier_record(tmp_path)))
    assert res.effect == "actuator_dynamics", res.reason
    eff = res.augmented.effect
    assert 0.95 * 7000.0 <= eff.bandwidth_hz <= 1.05 * 7000.0, eff
    assert res.residual_rms_after <= 1.15 * res.noise_rms, (res.residual_rms_after, res.noise_rms)
