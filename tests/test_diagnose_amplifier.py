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
