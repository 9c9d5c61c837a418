"""The record's u->x timing is a nuisance parameter of the nominal model, not an effect (issue 22):
a clean record whose only change is the timing of u against x (within a sample, or a hold DAC's
staircase) answers `none` with the timing fitted; a latency beyond a sample and an amplifier's
bandwidth are the stage's, named actuator_dynamics."""

import numpy as np
import pytest

from piezorun import config
from piezorun.analysis.diagnose import diagnose
from piezorun.analysis.measured import read_run, write_csv
from piezorun.analysis.model import Drive, drive_path, shift_fine, staircase
from piezorun.experiments import simulate
from piezorun.experiments.simulate import with_effect
from piezorun.lti import interpolate

from .test_diagnose import short_config


FINE = 4   # chain samples per recorded sample: d on a quarter-sample grid


def _diagnose(tmp_path, monkeypatch, effect: dict, seed: int, d_samples: float, hold: bool = False):
    """Diagnose a simulated record whose actuator voltage lags the logged u by d samples: the chain's
    DAC path (u linear between samples, or held over [t_k, t_k + T) with ``hold``; FINE updates per
    sample) delayed by d; u is logged from the same run undelayed (the chain logs the voltage it
    drives: the same seed gives the same noise)."""
    # a quarter of the shipped run's segments (3.5 s): the timing and the amplifier's bandwidth are
    # fitted as closely on it as on the halved record (issue 24 item 6: half the diagnosis time)
    d = short_config(0.25).model_dump()
    d["measurement"]["fine"] = FINE
    cfg = with_effect(config.from_dict(d), effect, seed)
    steps = int(round(d_samples * FINE))
    assert steps == d_samples * FINE
    logged, _ = simulate.simulate_run(cfg)
    path_of = staircase if hold else interpolate
    monkeypatch.setattr(simulate, "interpolate", lambda u, R: shift_fine(path_of(u, R), steps))
    cols, _ = simulate.simulate_run(cfg)
    monkeypatch.undo()
    cols["u"] = logged["u"]
    path = tmp_path / f"run_{effect['name']}_{d_samples:g}_{hold}.csv"
    write_csv(path, cols)
    return diagnose(read_run(path))


def test_shift_moves_the_fine_grid_drive_by_whole_fine_steps():
    u = np.array([0.0, 1.0, 3.0, 2.0])
    base, _ = drive_path(u, 1e-4, 4)
    late, _ = drive_path(u, 1e-4, 4, Drive(shift=2))
    early, _ = drive_path(u, 1e-4, 4, Drive(shift=-3))
    assert np.array_equal(late[2:], base[:-2]) and np.all(late[:2] == u[0])
    assert np.array_equal(early[:-3], base[3:]) and np.all(early[-3:] == u[-1])


def test_staircase_holds_each_sample_over_the_next_sample_time():
    # grid point i holds over [t_i, t_i + T/4) (integrated as a zero-order hold): u[k] from index 4k
    u = np.array([0.0, 1.0, 3.0])
    assert np.array_equal(staircase(u, 4), [0, 0, 0, 0, 1, 1, 1, 1, 3])
    held, _ = drive_path(u, 1e-4, 4, Drive(hold=True, shift=-1))
    assert np.array_equal(held, [0, 0, 0, 1, 1, 1, 1, 3, 3])   # the end value held


@pytest.mark.parametrize("d_samples", [0.0, 0.5, -0.75])
def test_a_record_whose_only_change_is_timing_answers_none_with_its_delay(tmp_path, monkeypatch, d_samples):
    res = _diagnose(tmp_path, monkeypatch, {"name": "none"}, 21, d_samples)
    assert res.effect == "none", res.reason
    assert res.residual_rms_before <= 1.15 * res.noise_rms, (res.residual_rms_before, res.noise_rms)
    # the chain itself has no delay: d is what the record was given, within 1/8 sample
    assert abs(res.nominal.delay_s * res.sample_rate_hz - d_samples) <= 1 / 8, res.nominal.delay_s
    js = res.to_json()
    assert '"delay_s"' in js and res.to_dict()["units"]["StageModel.delay_s"] == "s"


def test_an_amplifier_bandwidth_is_still_actuator_dynamics(tmp_path, monkeypatch):
    # 500 Hz at 10 kHz (0.05 fs): a real bandwidth, not a pure delay
    eff = {"name": "actuator_dynamics", "actuator_bandwidth_hz": 500.0, "actuator_delay": 0}
    res = _diagnose(tmp_path, monkeypatch, eff, 11, 0.0)
    assert res.effect == "actuator_dynamics", res.reason
    bw = res.augmented.effect.bandwidth_hz
    assert 0.8 * 500.0 <= bw <= 1.25 * 500.0, bw


def test_a_hold_dac_record_answers_none_as_held(tmp_path, monkeypatch):
    # u[k] held over [t_k, t_k + T): half a sample late and a staircase's spectrum, no effect
    res = _diagnose(tmp_path, monkeypatch, {"name": "none"}, 21, 0.0, hold=True)
    assert res.effect == "none", res.reason
    assert res.residual_rms_before <= 1.15 * res.noise_rms, (res.residual_rms_before, res.noise_rms)
    assert res.nominal.u_held and abs(res.nominal.delay_s * res.sample_rate_hz) <= 1 / 4, res.nominal
    assert res.to_dict()["nominal"]["u_held"] is True
    assert res.as_report_dict()["nominal"]["params"]["u_between_samples"] == "held"


def test_a_latency_beyond_a_sample_is_the_stages_actuator_dynamics(tmp_path, monkeypatch):
    # 2 samples: outside the sampling conventions' ambiguity (delay.DELAY_RANGE_SAMPLES), so named
    res = _diagnose(tmp_path, monkeypatch, {"name": "none"}, 21, 2.0)
    assert res.effect == "actuator_dynamics", res.reason
    total = res.augmented.effect.delay_samples + res.augmented.stage.delay_s * res.sample_rate_hz
    assert abs(total - 2.0) <= 1 / 4, (res.augmented.effect, res.augmented.stage.delay_s)


def test_the_joint_search_stops_where_the_parabolas_vertex_is_the_best_shift():
    """On a parabola the first interpolation lands on its vertex; the next one repeats it, and the search
    stops there (no golden steps into the far side of the bracket) with the vertex as the answer."""
    from piezorun.analysis.diagnose.delay import joint_refine

    def sse_at(x):
        return (x - 1.6) ** 2 + 1.0

    refits = []

    def refit_at(x, start):
        refits.append(x)
        return sse_at(x)
    fits = {p: sse_at(p) for p in (1.0, 1.74, 2.0)}
    best = joint_refine(fits, lambda e: e, refit_at, -4.0, 4.0)
    assert len(refits) == 1 and abs(refits[0] - 1.6) < 1e-12
    assert best == refits[0]



@pytest.mark.parametrize("shift_samples, tried", [(1.0, [True, False]), (-1.0, [True, False]), (0.5, [True])])
def test_a_fresh_start_tries_both_dac_conventions_when_the_delay_is_at_the_end_of_its_range(
        monkeypatch, shift_samples, tried):
    """The nominal timing may take a hold (half a sample later) for the half sample it adds when the
    latency is beyond the delay's range (blindC dev3 rec10: u linear behind a 1.2-sample amplifier
    delay, read as held with a delay of 1; the amplifier fitted from there at the hold lost to a second
    mode). A candidate's fresh start then tries both conventions and keeps the better; within the range
    only the parent's."""
    from piezorun.analysis.diagnose import selection
    from piezorun.analysis.diagnose.problem import Fit

    class Pb:
        quasi_static, fine, k_nominal, nuisance = False, 4, 3, None

        def keep_data(self, f):
            pass

    seen = []

    def fit_effect(pb, free, eff):
        seen.append(pb.nuisance)
        return Fit("e", {}, {}, None, 0.0, 0.0, 1, 0, bic=0.0 if pb.nuisance[0] else -1.0)
    monkeypatch.setattr(selection, "_fit_effect", fit_effect)
    parent = Fit("nominal", {}, {}, None, 0.0, 0.0, 1, 0, nl=np.zeros(3), nuisance=(True, shift_samples * 4, None))
    pb = Pb()
    got = selection._fit_fresh(pb, parent, None)
    assert [h for h, _, _ in seen] == tried and all(s == 0 and a is None for _, s, a in seen)
    assert got.bic == (-1.0 if len(tried) == 2 else 0.0)     # the better of the two
    assert pb.nuisance == parent.nuisance                    # the parent's put back
