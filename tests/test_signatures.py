"""One signature per kernel: the callers that swap a loop's arrays keep their numba types
(another layout would compile the closed loop a second time; the whole suite is also checked at its
end, tests/conftest.py)."""

import numba
import numpy as np

from piezorun.experiments import stability
from piezorun.experiments.runner import prepare
from piezorun.experiments.scenarios import TABLE4
from piezorun.jit import LOOP_KERNELS


def _types(loop):
    return {k: numba.typeof(v) for k, v in loop.args.items() if isinstance(v, np.ndarray)}


def test_noiseless_loop_keeps_the_closed_loop_signature(cfg):
    """stability's noiseless loop (zeros_like of the loop's arrays) and a one-sample chunk (a slice of
    one element is C-contiguous whatever its parent) pass the arrays types the loop always gets."""
    loop = prepare(cfg, TABLE4[3])
    before = _types(loop)
    stability._noiseless(loop)
    assert _types(loop) == before
    assert all(numba.typeof(loop.args[k]).layout == "C" for k in ("ex", "ei", "ed", "xb", "ib", "yr"))
    for k in ("ex", "ei", "xb", "ib"):
        assert not loop.args[k].any()


def test_loop_kernels_are_registered():
    names = {k.py_func.__name__ for k in LOOP_KERNELS}
    assert {"closed_loop", "_open_loop"} <= names


def test_simulate_compiles_one_layout_for_a_column_view():
    """lti.simulate hands its kernel a contiguous input: a column of a 2-D array (a strided view) and a
    plain array give the one signature (the suite also checks, at its end, every kernel that is called
    rather than inlined: tests/conftest.py)."""
    from piezorun import lti

    A, B = lti.state_space(1.17e8, 491.0, 2.0)
    U = np.cumsum(np.random.default_rng(0).standard_normal((50, 2)), axis=0)
    t = np.arange(50) * 2.5e-5
    col = lti.simulate(A, B, t, U[:, 1])
    assert np.array_equal(col, lti.simulate(A, B, t, U[:, 1].copy()))
    assert [a.layout for a in lti._sim_loop.signatures[0][:2]] == ["C", "C"]
    assert len(lti._sim_loop.signatures) == 1, lti._sim_loop.signatures
