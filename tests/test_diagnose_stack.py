"""Issue 22's synthetic stack: a stack-like unit (first mode ~950 Hz, a 1 Hz sine up to 150 V and a
voltage step, 5 kHz) with creep *and* rate-dependent hysteresis gives both effects, its residual
near the noise floor. The creep bank's fastest elements trade with the quasi-static lag: the joint
fit drove the lag to its bound, creep was refused for it and drift named in its place."""

import math

from piezorun import config
from piezorun.analysis.diagnose import diagnose, decision
from piezorun.analysis.measured import read_run, write_csv
from piezorun.experiments.simulate import simulate_run

from .synthetic_stages import MEASURED

RATE_WIDTH = 4e-4   # s/V: b (1 + w |du/dt|) 1.18 b at the sine's 440 V/s


def test_stack_with_creep_and_rate_dependent_hysteresis_gives_both(tmp_path):
    d = config.load(MEASURED).model_dump()
    w = 2 * math.pi * 950.0
    g = w * w / d["plant"]["a0bar"]
    d["plant"].update(a0bar=w * w, a0=d["plant"]["a0"] * g, a1=2 * 0.03 * w, b0bar=d["plant"]["b0bar"] * g,
                      b0=d["plant"]["b0"] * g)
    d["sensors"]["interferometer"]["gain"] = 3.0e-6      # +-30 um: the stack's stroke
    d["measurement"].update(
        sample_rate_hz=5000.0, fine=1,
        excitation=[{"kind": "multisine", "amplitude_v": 70.0, "offset_v": 75.0, "f_min_hz": 1.0,
                     "f_max_hz": 1.000001, "duration": 6.0},
                    {"kind": "steps", "levels_v": [40.0, 120.0], "duration": 2.0, "ramp": 0.05}],
        effect={"name": "creep", "creep_gains": [0.03, 0.02], "creep_taus": [0.5, 5.0]},
        effects=[{"name": "rate_dependent_hysteresis", "rate_width": RATE_WIDTH}])
    cols, _ = simulate_run(config.from_dict(d))
    write_csv(tmp_path / "stack.csv", cols)
    res = diagnose(read_run(tmp_path / "stack.csv"))
    assert sorted(e.effect for e in res.effects) == ["creep", "rate_dependent_hysteresis"], res.reason
    # near the noise floor: 99 % of the nominal model's excess power over it removed (13.7 -> 0.72 nm on
    # a 0.57 nm floor here; the rest is the creep bank's half-decade grid against the stage's 0.5 and 5 s)
    assert decision.excess_share(res.residual_rms_before, res.residual_rms_after, res.noise_rms) >= 0.99, res.reason
    rate = next(e for e in res.effects if e.effect == "rate_dependent_hysteresis")
    assert abs(rate.params.width / RATE_WIDTH - 1) < 0.05, rate.params
