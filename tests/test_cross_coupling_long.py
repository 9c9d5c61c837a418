"""cross_coupling on a long record (issue 22): a 60 s record at 10 kHz (600 000 samples, fitted on
segments, scored on all samples in chunks: analysis/diagnose/long.py) with a second drive u_2 coupled
to x through a known path on the first mode (effects/cross_coupling.truth_paths). Before, the effect
was not admissible on long records (the subset dropped the u_* drives)."""

import time

import numpy as np
import pytest

from piezorun.analysis.diagnose import decision as dc
from piezorun.analysis.diagnose import diagnose
from piezorun.analysis.measured import MeasuredRun
from piezorun.effects import cross_coupling as cc
from piezorun.io.records import OtherDrives

from .synthetic_stages import long_record

FS = 10000.0
GAIN = 8e-9            # [m/V] static gain of u_2's path: 40 nm at 5 V RMS


@pytest.fixture(scope="module")
def coupled():
    base = long_record(60.0, FS)          # the stage of long_record: f1 1500 Hz, zeta 0.03, 5 Hz triangle
    n = len(base.u)
    # u_2 a random-phase multisine periodic with the drive, so that the noise floor from the periods does
    # not count its path as noise, on the even harmonics of 5 Hz (10-200 Hz): the symmetric triangle u has
    # only odd ones, so u_2 is orthogonal to u over every period and u's frequency response stays u's
    P = int(round(FS / 5.0))
    X = np.zeros(P // 2 + 1, complex)
    X[2:41:2] = np.exp(1j * np.random.default_rng(11).uniform(0, 2 * np.pi, 20))
    one = np.fft.irfft(X, P)
    one *= 5.0 / np.sqrt(np.mean(one ** 2))                  # 5 V RMS
    d = np.tile(one, -(-n // P))[:n, None]
    xc = cc.truth_paths(d, 1 / FS, [GAIN], 1500.0, 0.03)
    run = MeasuredRun(base.path, base.t, base.u, base.x + xc, None, sample_time=base.T,
                      drives=OtherDrives(("u_2",), d))
    t0 = time.process_time()
    res = diagnose(run)
    return res, time.process_time() - t0


def test_cross_coupling_is_fitted_and_named_on_a_long_record(coupled):
    res, cpu = coupled
    assert res.samples == 600_000 and "fit_subset" in res.segments
    assert [e.effect for e in res.effects][:1] == ["cross_coupling"], (res.reason, res.rejected)
    assert res.residual_rms_before > 3 * res.noise_rms        # the path is well above the floor
    # scored on all 600 000 samples (chunks, states carried): the path takes all of the excess over the floor
    # but what the record's own sensor bias walk leaves (2 nm/sqrt(s), tiled with the base run: slow, with a
    # jump every 1.8 s), which the floor does not count as noise (noise.py: no drift between periods)
    assert dc.excess_share(res.residual_rms_before, res.residual_rms_after, res.noise_rms) >= 0.99, res.reason
    path = res.effects[0].params.paths[0]
    assert path.drive == "u_2" and path.static_gain == pytest.approx(GAIN, rel=0.05)
    print(f"diagnose, 60 s at 10 kHz with u_2: {cpu:.1f} s process CPU")
