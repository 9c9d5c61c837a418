"""Synthetic stages unlike the paper's, made through configs (issue 14): first resonance 0.5-3.5 kHz,
damping 0.01-0.08, static gain x0.3-3 and Coleman-Hodgdon parameters x0.6-1.6 of Tables 1/3;
recorded at 5/10/20 kHz with a slow sine, a 5 Hz triangle or the shipped mixed design, with or
without the current column. ``simulate_run(cfg)`` makes the record.

Used by tests/test_diagnose.py and benchmarks/bench_diagnose.py.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from piezorun import config
from piezorun.plant.parameters import StageParams

ROOT = Path(__file__).resolve().parents[1]
MEASURED = ROOT / "configs" / "measured_run.toml"
DRIVES = ("sine_1hz", "sine_2hz", "triangle_5hz", "mixed")
RATES = (5000.0, 10000.0, 20000.0)


def excitation(drive: str, fs: float, scale: float = 1.0) -> list[dict]:
    """Excitation segments of ``drive``; ``scale`` shortens the record (CI speed)."""
    if drive.startswith("sine_"):
        f = float(drive[5:-2])
        # a multisine whose lines all sit within 1 ppm of f is a sine of f (random phases only
        # change its amplitude, normalised by the generator)
        return [{"kind": "multisine", "amplitude_v": 20.0, "offset_v": 30.0, "f_min_hz": f, "f_max_hz": f * (1 + 1e-6),
                 "duration": max(4.0 * scale, 3.0 / f)}]
    if drive == "triangle_5hz":
        return [{"kind": "triangle", "amplitude_v": 20.0, "offset_v": 30.0, "frequency_hz": 5.0, "duration": 4.0 * scale}]
    segs = config.load(MEASURED).model_dump()["measurement"]["excitation"]
    for s in segs:
        s["duration"] *= scale
        if s["kind"] == "multisine":
            s["f_max_hz"] = min(s["f_max_hz"], 0.4 * fs)
    return segs


def random_stage(rng: np.random.Generator) -> dict:
    """Multipliers and values of a random stage: f1 [Hz], zeta [-], static-gain factor, Duhem factors."""
    return {"f1": float(rng.uniform(500.0, 3500.0)), "zeta": float(rng.uniform(0.01, 0.08)),
            "gain": float(np.exp(rng.uniform(math.log(0.3), math.log(3.0)))),
            "duhem": [float(v) for v in rng.uniform(0.6, 1.6, 3)]}


def stage_config(stage: dict, *, fs: float, drive: str, current: bool = True, scale: float = 1.0,
                 effect: dict | None = None, seed: int = 1) -> config.Config:
    """The shipped measured-run config with the stage's plant/hysteresis sections and the record's
    rate, drive and columns replaced. Duhem factors that break section 2.3 are pulled towards 1."""
    d = config.load(MEASURED).model_dump()
    base = StageParams.from_config(config.from_dict(d))
    a, b, c = base.abc
    g_base = base.b0bar * (c - b) / base.a0bar
    h = d["hysteresis"]
    al, be, ga = h["alpha"], h["beta"], h["gamma"]
    kd = list(stage["duhem"])
    for _ in range(20):
        h.update(alpha=al * kd[0], beta=be * kd[1], gamma=ga * kd[2])
        try:
            config.HysteresisConfig.model_validate(h)
            break
        except ValueError:
            kd = [1 + 0.7 * (k - 1) for k in kd]
    w = 2 * math.pi * stage["f1"]
    d["plant"]["a0bar"] = w * w
    d["plant"]["a1"] = 2 * stage["zeta"] * w
    probe = StageParams.from_config(config.from_dict(d))
    a2, b2, c2 = probe.abc
    d["plant"]["b0bar"] = stage["gain"] * g_base * w * w / (c2 - b2)
    # a lab sizes the interferometer's range to the stroke: the stroke grows with the static gain
    # (x3 clipped the shipped +-2.4 um range; simulate refuses a clipped record)
    d["sensors"]["interferometer"]["gain"] *= max(1.0, 1.5 * stage["gain"])
    m = d["measurement"]
    m.update(sample_rate_hz=fs, record_current=current, excitation=excitation(drive, fs, scale),
             effect=effect or {"name": "none"})
    d["seed"] = seed
    return config.from_dict(d)


def truth_values(tr) -> dict[str, float]:
    """The parameters a diagnosis reports, from a simulate.Truth (SI)."""
    return {"a": tr.a, "resonance_hz": math.sqrt(tr.a0bar) / (2 * math.pi), "zeta": tr.a1 / (2 * math.sqrt(tr.a0bar)),
            "gain_c": tr.b0bar * tr.c / tr.a0bar, "gain_b": tr.b0bar * tr.b / tr.a0bar, "lag": tr.a1 / tr.a0bar}


def fitted_values(stage) -> dict[str, float]:
    """The same parameters from a diagnosis' StageModel."""
    out = {"a": stage.a, "gain_c": stage.gain_c, "gain_b": stage.gain_b, "lag": stage.lag}
    if stage.a0bar is not None:
        out.update(resonance_hz=stage.resonance_hz, zeta=stage.zeta)
    return out


def long_record(seconds: float, fs: float = 10000.0):
    """A MeasuredRun of ``seconds`` at ``fs`` built cheaply: whole periods of a simulated 5 Hz
    triangle run (a stage like the paper's, no effect; its first period, the start, left out)
    repeated to the length, with fresh white sensor noise of the run's own level on every copy;
    a long one without a time column (the uniform grid, as read_run gives it)."""
    from piezorun.analysis.measured import LAZY_TIME_SAMPLES, MeasuredRun, UniformTime
    from piezorun.analysis.noise import noise_floor
    from piezorun.experiments.simulate import simulate_run

    stage = {"f1": 1500.0, "zeta": 0.03, "gain": 1.0, "duhem": [1.0, 1.0, 1.0]}
    cols, _ = simulate_run(stage_config(stage, fs=fs, drive="triangle_5hz", current=False, scale=0.5, seed=7))
    P = int(round(fs / 5.0))
    M = len(cols["u"]) // P
    u0, x0 = cols["u"][P:M * P], cols["x"][P:M * P]
    sigma = noise_floor(x0, u0, fs).sigma
    n = int(seconds * fs)
    reps = -(-n // len(u0))
    rng = np.random.default_rng(1)
    u = np.tile(u0, reps)[:n]
    x = np.tile(x0, reps)[:n]
    for s in range(0, n, 1 << 20):      # in blocks: no noise array of the record's length
        e = min(n, s + (1 << 20))
        x[s:e] += sigma * rng.standard_normal(e - s)
    t = UniformTime(0.0, 1 / fs, n) if n > LAZY_TIME_SAMPLES else np.arange(n) / fs
    return MeasuredRun(Path(f"long_{seconds:g}s"), t, u, x, None, sample_time=1 / fs)


_DIAGNOSED: dict = {}


def diagnosed(cfg: config.Config, folder: Path):
    """(diagnose of the record ``simulate_run(cfg)`` writes, read back from its CSV in ``folder``: the file
    only, nothing of the truth; the truth). Once per config in a test session: tests that check
    different things of one record share its diagnosis (issue 24 item 6)."""
    from piezorun.analysis.diagnose import diagnose
    from piezorun.analysis.measured import read_run, write_csv
    from piezorun.experiments.simulate import simulate_run

    key = cfg.model_dump_json()
    if key not in _DIAGNOSED:
        cols, truth = simulate_run(cfg)
        write_csv(folder / "run.csv", cols)
        _DIAGNOSED[key] = diagnose(read_run(folder / "run.csv")), truth
    return _DIAGNOSED[key]


def duhem_charge(u, a, b, c, widen=None):
    """Charge of the Coleman-Hodgdon hysteresis (15): q = c u + q_h, dq_h = -b du - a q_h |du|, exact for
    u monotone between points (tests' own generator, not the package's); ``widen``: per point, a factor on
    b over the step into it (a rate-dependent width)."""
    qh, h, prev, ba = np.empty_like(u), 0.0, u[0], b / a
    for k, v in enumerate(u):
        d = v - prev
        if widen is not None:
            ba = b * widen[k] / a
        if d > 0:
            h = -ba + (h + ba) * math.exp(-a * d)
        elif d < 0:
            h = ba + (h - ba) * math.exp(a * d)
        qh[k], prev = h, v
    return c * u + qh


def multisine(t: np.ndarray, f_max: float, U: float, rng) -> np.ndarray:
    """u [V] in [0, U] over the times t [s]: 20 log-spaced sines to f_max [Hz] of random phase, repeating 4 times
    over the record."""
    f0 = 4 / (len(t) * (t[1] - t[0]))
    ks = np.unique(np.round(np.geomspace(1, f_max / f0, 20)).astype(int))
    s = sum(np.sin(2 * np.pi * k * f0 * t + p) for k, p in zip(ks, rng.uniform(0, 2 * np.pi, len(ks))))
    return U * (0.5 + 0.5 * s / np.max(np.abs(s)))


def zoh_mode(f1: float, zeta: float, gain: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(Ad, Bd) of the mode (6) x'' = -w^2 x - 2 zeta w x' + gain w^2 q (f1 [Hz], gain [m/C]) for q held over
    steps of dt [s] (exact ZOH); state (x [m], x' [m/s])."""
    from scipy import signal

    w = 2 * np.pi * f1
    A = np.array([[0, 1], [-w * w, -2 * zeta * w]])
    B = np.array([[0], [gain * w * w]])
    Ad, Bd, *_ = signal.cont2discrete((A, B, np.eye(2), np.zeros((2, 1))), dt, method="zoh")
    return Ad, Bd[:, 0]


def amplified_record(*, fs=10000.0, n=10000, f1=450.0, zeta=0.01, fa=150.0, delay=1, U=100.0, noise=0.5e-9,
                     current=False, seed=5):
    """Columns t, u, x (and i with ``current``) of a stage driven through a ZOH DAC, ``delay`` samples of
    latency and a first-order amplifier of bandwidth ``fa`` [Hz] (tests' own generator, not the
    package's): on a grid 8x finer, the amplifier exact for the held input, q of (15), the mode (6)
    exact (ZOH) per fine step; i = dq/dt per sample (8) with 1 % noise; x with white noise [m]; a
    multisine to 0.2 fs repeating 4 times."""
    from scipy import signal

    rng = np.random.default_rng(seed)
    R, T = 8, 1 / fs
    t = np.arange(n) * T
    u = multisine(t, 0.2 * fs, U, rng)
    uf = np.repeat(np.r_[np.full(delay, u[0]), u[:n - delay]], R)
    e = math.exp(-2 * math.pi * fa * T / R)
    v = signal.lfilter([1 - e], [1, -e], uf, zi=[e * uf[0]])[0]
    a, c = 1.5 / U, 1e-6
    q = duhem_charge(v, a, 0.1 * 1.5 * c, c)
    gain = 10e-6 / (c * U)                  # [m/C]: a 10 um stroke
    Ad, Bd = zoh_mode(f1, zeta, gain, T / R)
    xs, st = np.empty(n), np.array([gain * q[0], 0.0])
    for k in range(n * R):
        if k % R == 0:
            xs[k // R] = st[0]
        st = Ad @ st + Bd * q[k]
    cols = {"t": t, "u": u, "x": xs + noise * rng.standard_normal(n)}
    if current:
        qs = q[::R]
        i = np.diff(qs, prepend=qs[0]) / T
        cols["i"] = i + 0.01 * np.std(i) * rng.standard_normal(n)
    return cols
