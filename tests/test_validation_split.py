"""Identification / validation blocks that cannot lock to the drive (analysis/validation.py, issue 14 item 4)."""

import numpy as np
import pytest

from piezorun.analysis.diagnose import Problem
from piezorun.analysis.frequency_response import first_look
from piezorun.analysis.measured import MeasuredRun
from piezorun.analysis.validation import blocks, phase_histograms


def _drive(kind, f, fs, dur):
    t = np.arange(int(dur * fs)) / fs
    u = np.sin(2 * np.pi * f * t) if kind == "sine" else 2 * np.abs(2 * ((t * f + 0.25) % 1) - 1) - 1
    return t, 30 + 20 * u


@pytest.mark.parametrize("fs", [5000.0, 10000.0])
@pytest.mark.parametrize("dur", [10.0, 30.0])
@pytest.mark.parametrize("kind, f", [("sine", 1.0), ("sine", 2.0), ("sine", 10.0), ("triangle", 5.0)])
def test_both_sets_cover_every_phase_of_the_drive(kind, f, fs, dur):
    t, u = _drive(kind, f, fs, dur)
    x = 1e-8 * u     # the split depends on the drive only
    look = first_look(u, x, fs)
    pb = Problem([MeasuredRun(None, t, u, x, None)], look=look)
    # histograms over the drive's true phase (the method found the period from the data)
    a, b = phase_histograms(t, pb.ident, 1.0 / f, bins=20)
    np.testing.assert_array_less(np.abs(a - b) / (0.5 * (a + b)), 0.10)
    assert pb.ident.sum() == pytest.approx(pb.valid.sum(), rel=0.1)


def test_blocks_of_half_a_period_lock_to_the_drive():
    """What the split avoids: 0.25 s blocks on a 1 Hz drive give the two sets disjoint phases."""
    t, _ = _drive("sine", 1.0, 5000.0, 10.0)
    a, b = phase_histograms(t, blocks(len(t), 1250), 1.0, bins=20)
    assert np.all((a == 0) | (b == 0))
