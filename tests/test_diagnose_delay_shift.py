"""A whole-sample delay screened as the path delayed by one sample read later (Problem.delays_as_shifts,
actuator_dynamics' guess): the same columns (the stage's, and the current's charge) as integrated, but for
rounding and the last sample, on a record started mid-motion; where it does not hold, integrated."""

import numpy as np

from piezorun.analysis.diagnose.pipeline import _problem
from piezorun.analysis.diagnose.problem import delayed_rows
from piezorun.analysis.measured import read_run, write_csv
from piezorun.analysis.model import Drive, charge_columns, drive_path

from .test_diagnose_free_start import _triangle_record


def _problem_mid_motion(tmp_path):
    t, u, x = _triangle_record(cut_s=0.0123, seconds=0.2)     # u not at rest at the record's start
    i = np.r_[0.0, np.diff(u)] * 2e-3 + 1e-7 * np.random.default_rng(1).standard_normal(len(t))
    path = tmp_path / "mid.csv"
    write_csv(path, {"t": t, "u": u, "x": x, "i": i})
    pb, _, _ = _problem((read_run(path),), 1 / (t[1] - t[0]), 4)
    return pb


def test_delayed_columns_are_the_integrated_ones_but_for_rounding_and_the_last_sample(tmp_path):
    """Every row but the last within 1e-13 of each column's peak, u held or linear, x a sample early to late,
    with and without an amplifier; a first sample's delay, x earlier than a sample: integrated as they are."""
    pb = _problem_mid_motion(tmp_path)
    a, a0bar, a1 = 0.015, (2 * np.pi * 1000.0) ** 2, 2 * 0.03 * 2 * np.pi * 1000.0
    for hold in (False, True):
        for shift in (-pb.fine, -1.6, 0.0, 1.3):     # x early by a sample (the most the prefix allows) to late
            for bw in (0.0, 3000.0):
                for d in (2, 5):
                    drive = Drive(d, bw, shift, hold)
                    X = pb._stage(0, a, a0bar, a1, drive)
                    with pb.delays_as_shifts():
                        Y = pb._stage(0, a, a0bar, a1, drive)
                    assert Y is not X
                    err = np.abs(X - Y)[:-1].max(axis=0) / np.abs(X).max(axis=0)
                    assert err.max() < 1e-13, (hold, shift, bw, d, err)
                    # the current's charge at the samples (current_sse's columns), integrated and delayed
                    r = pb.runs[0]
                    Q = pb._current_charge(r, drive, a)
                    P = delayed_rows(pb._current_charge(r, Drive(1, bw, shift, hold), a), d - 1)
                    assert (np.abs(Q - P)[:-1].max(axis=0) / np.abs(Q).max(axis=0)).max() < 1e-13
    # for the first sample's delay and for x earlier than a sample: integrated (cached), the current likewise
    for drive in (Drive(1, 3000.0, 0.0, False), Drive(3, 3000.0, -pb.fine - 1.0, False)):
        nu = (drive.delay, drive.bandwidth_hz, drive.shift, drive.hold)
        outside = pb.current_sse(nu, a)
        with pb.delays_as_shifts():
            assert pb._stage(0, a, a0bar, a1, drive) is pb._stage(0, a, a0bar, a1, drive)
            assert pb.current_sse(nu, a) == outside
    with pb.delays_as_shifts():
        pb.current_sse((4, 3000.0, 0.0, False), a)
        assert pb._current_q is not None     # the first sample's delay's charge, kept for the next delay
    assert not pb._delays_shifted and pb._current_q is None


def test_charge_keyed_by_whole_fine_steps_and_the_same_numbers(tmp_path):
    """A shift's charge on the grid is that of its whole fine steps (one cached array for 1.3 and 1.7), the
    numbers of drive_path and charge_columns; the stage's columns and current_sse (remembered per drive path
    and a, inside and outside delays_as_shifts) bit for bit those of a problem that made them first."""
    pb, other = _problem_mid_motion(tmp_path), _problem_mid_motion(tmp_path)
    r = pb.runs[0]
    a, a0bar, a1 = 0.015, (2 * np.pi * 1000.0) ** 2, 2 * 0.03 * 2 * np.pi * 1000.0
    for hold in (False, True):
        for bw in (0.0, 3000.0):
            C = pb.charge(a, Drive(0, bw, 1.3, hold))
            assert pb.charge(a, Drive(0, bw, 1.7, hold)) is C
            assert pb.charge(a, Drive(0, bw, 1.0, hold)) is not C
            assert np.array_equal(C, charge_columns(*drive_path(r.u, r.T, pb.fine, Drive(0, bw, 2.0, hold)), a))
            for d in (0, 3):
                X = pb._stage(0, a, a0bar, a1, Drive(d, bw, 1.7, hold))
                Y = pb._stage(0, a, a0bar, a1, Drive(d, bw, 1.3, hold))
                assert np.array_equal(Y, other._stage(0, a, a0bar, a1, Drive(d, bw, 1.3, hold)))
                assert np.array_equal(X, other._stage(0, a, a0bar, a1, Drive(d, bw, 1.7, hold)))
    nus = [(d, bw, sh, hold) for d in (0, 1, 3) for bw in (0.0, 3000.0) for sh in (0.0, 1.3) for hold in (False, True)]
    got = [pb.current_sse(nu, a) for nu in nus]
    with pb.delays_as_shifts():
        shifted = [pb.current_sse(nu, a) for nu in nus]
    assert [pb.current_sse(nu, a) for nu in nus] == got     # remembered
    assert [other.current_sse(nu, a) for nu in reversed(nus)] == got[::-1]
    with other.delays_as_shifts():
        assert [other.current_sse(nu, a) for nu in nus] == shifted
    assert pb.current_sse(nus[0], 0.02) != got[0]
