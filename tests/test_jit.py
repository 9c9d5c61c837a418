"""The loop kernels' numba options (piezorun/jit.py): an index is taken as it is inside a loop kernel,
with Python's negative-index rule everywhere else."""

import numpy as np
from numba import njit

from piezorun import jit


def _element(a, i):
    return a[i]


def _element_plain(a, i):
    return a[i]


# made once at import: a loop kernel compiles one signature (tests/conftest.py checks it)
_loop_element = jit.loop_kernel(_element)
_plain_element = njit(cache=True)(_element_plain)


def test_a_loop_kernel_takes_an_index_as_it_is_and_other_kernels_wrap_it():
    """On a view one element into its base, index -1 is the base's first element inside a loop kernel
    (no wraparound: the address before the view's data) and the view's last element elsewhere."""
    base = np.array([7.0, 1.0, 2.0])
    view = base[1:]
    assert _loop_element(view, -1) == 7.0
    assert _plain_element(view, -1) == 2.0
    assert _loop_element(view, 1) == _plain_element(view, 1) == 2.0


def test_symbol_prefix_is_the_start_of_numbas_symbol_of_each_compiled_loop_kernel():
    """The switch finds a loop kernel by the symbol numba lowers it under: the prefix must be its start,
    for this module's kernel and for every loop kernel this process compiled."""
    _loop_element(np.zeros(2), 0)
    compiled = [(k, c) for k in jit.LOOP_KERNELS for c in k.overloads.values()]
    assert any(k is _loop_element for k, _ in compiled)
    for k, cres in compiled:
        assert cres.fndesc.mangled_name.startswith(jit.symbol_prefix(k.py_func)), cres.fndesc.mangled_name
