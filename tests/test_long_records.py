"""Long records (issue 14 item 10): fitted on segments spread over the record, scored on all of it
in chunks, in memory that does not grow with the design (analysis/diagnose.py, flow item 6)."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from piezorun.analysis import diagnose as dgn
from piezorun.analysis.measured import UniformTime

from .conftest import ROOT
from .synthetic_stages import long_record

EFFECTS = ["nominal", "creep", "second_resonance", "drift", "periodic_disturbance"]


@pytest.fixture(scope="module")
def record():
    return long_record(6.0)        # 60 000 samples at 10 kHz: a short record


def _nl(pb, effect):
    a = math.log(pb.a_scale)
    nl = [a, math.log(1500.0), math.log(0.03)]
    return np.array(nl + {"second_resonance": [math.log(3200.0), math.log(0.02)],
                          "periodic_disturbance": [50.0]}.get(effect, []))


def _spec(effect):
    return () if effect == "nominal" else (dgn.by_name(effect),)


def test_one_segment_subset_is_the_whole_record(record):
    """A subset of one segment covering the record gives the plain record's design, column for column
    (creep's low-pass over the source, the drift's hats of the source's span, the same blocks)."""
    plain = dgn.Problem([record])
    n = len(record.u)
    sub = dgn.Subset(record, np.array([0]), np.array([n]), np.array([0]), plain.blocks[0])
    pb = dgn.Problem([sub.run()], subsets=[sub])
    assert np.array_equal(pb.ident, plain.ident) and np.array_equal(pb.valid, plain.valid)
    drift = dgn.by_name("drift")
    assert pb.data(drift)["degrees"] == plain.data(drift)["degrees"]
    for effect in EFFECTS:
        X0, S0, n0 = plain.columns(_spec(effect), _nl(plain, effect), {})
        X1, S1, n1 = pb.columns(_spec(effect), _nl(pb, effect), {})
        assert n0 == n1
        np.testing.assert_allclose(X1, X0, rtol=1e-12, atol=1e-12 * np.abs(X0).max())
        if S0 is not None:
            np.testing.assert_allclose(S1.toarray(), S0.toarray(), rtol=0, atol=1e-9)   # hats of O(1)


@pytest.mark.parametrize("effect", EFFECTS + ["actuator_dynamics"])
def test_whole_record_in_chunks_matches_the_model(record, monkeypatch, effect):
    """The chunked evaluation (warm-ups; the hysteretic charge, the creep's and the amplifier's
    states carried from chunk to chunk) reproduces the model of the record fitted whole."""
    monkeypatch.setattr(dgn.long, "EVAL_CHUNK", 15000)
    plain = dgn.Problem([record])
    n = len(record.u)
    sub = dgn.Subset(record, np.array([0]), np.array([n]), np.array([0]), plain.blocks[0])
    pb = dgn.Problem([sub.run()], subsets=[sub])
    nl, extra = _nl(pb, effect), {}
    if effect == "actuator_dynamics":
        nl, extra = np.r_[nl, math.log(1e-4)], {"actuator_dynamics": {"delay": 1}}
    f = pb.fit(_spec(effect), nl, nl - 1.0, nl + 1.0, extra=extra, max_nfev=0)
    (rss, nv), = dgn.whole_record(pb, f)[0]
    model = dgn.whole_record(pb, f, keep=True)[1][0]
    assert nv == int(pb.valid.sum())
    assert abs(math.sqrt(rss / nv) / f.rms_val - 1) < 1e-9, (math.sqrt(rss / nv), f.rms_val)
    # stored as float32: 1e-7 of the signal, here ~1e-4 of the residual
    assert np.abs(model.astype(float) - f.model).max() < 1e-3 * f.rms_val


def test_short_records_are_fitted_whole(record, monkeypatch):
    """At or below LONG_SAMPLES a record is fitted whole, as before (no subset is taken)."""
    def refuse(*a, **k):
        raise AssertionError("a short record must not be split")
    monkeypatch.setattr(dgn.long, "long_subset", refuse)
    res = dgn.diagnose(record)
    pb = res.fits["problem"]
    assert pb.subsets == [None] and "record" not in res.fits and "fit_subset" not in res.segments
    assert res.segments["identification_samples"] + res.segments["validation_samples"] == len(record.u)
    assert len(record.u) <= dgn.LONG_SAMPLES


CHILD = r"""
import json, resource, sys, time
sys.path.insert(0, {root!r})
from piezorun.analysis import diagnose as dgn
from tests.synthetic_stages import long_record
dgn.long.FIT_SAMPLES, dgn.long.SEGMENTS = 1 << 15, 4      # a small fit: the test is about the whole-record part
run = long_record({seconds})
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
t0 = time.perf_counter()
res = dgn.diagnose(run)
print(json.dumps(dict(n=len(run.u), before=before, peak=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
                      wall=time.perf_counter() - t0, effect=res.effect, segments=res.segments,
                      before_rms=res.residual_rms_before, noise=res.noise_rms)))
"""


def test_long_record_in_bounded_memory():
    """2 M samples: fitted on a subset, every sample scored, and the memory the diagnosis adds stays
    below a fixed 350 MB plus 24 bytes per sample (three float64 copies; the design of the whole
    record at the fine grid alone would be 96 bytes per sample, per cached entry)."""
    seconds = 200.0
    env = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", CHILD.format(root=str(ROOT), seconds=seconds)], capture_output=True,
                         text=True, env=env, cwd=str(ROOT), timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    n = got["n"]
    assert n == int(seconds * 10000) and n > dgn.LONG_SAMPLES
    seg = got["segments"]
    assert "fit_subset" in seg and seg["identification_samples"] + seg["validation_samples"] == n
    assert abs(seg["validation_samples"] / n - 0.5) < 0.01
    assert got["peak"] - got["before"] < 350e6 + 24 * n, got
    # the null record: the nominal residual at the noise floor, scored on every sample
    assert got["before_rms"] < 1.3 * got["noise"], got
    print(got["wall"], (got["peak"] - got["before"]) / 1e6)
