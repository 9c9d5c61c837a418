"""Declared block layouts (piezorun/layout.py): offsets, pack/unpack, numba constants."""

import numpy as np
import pytest
from numba import njit

from piezorun.layout import LayoutError, declare

L = declare("L", a=1, ring=3, b=1)


def test_offsets_follow_declaration():
    assert (L.a, L.ring, L.b, L.size) == (0, 1, 4, 5)
    assert L.indices("ring", "b") == [1, 2, 3, 4]


def test_pack_unpack_roundtrip():
    blk = L.pack(a=2.0, ring=[1, 2, 3])
    assert blk.tolist() == [2.0, 1.0, 2.0, 3.0, 0.0]
    u = L.unpack(blk)
    assert u["a"] == 2.0 and u["b"] == 0.0 and u["ring"].tolist() == [1, 2, 3]


def test_pack_rejects_wrong_size_and_unknown_field():
    with pytest.raises(LayoutError, match=r"L\.ring: 2 values"):
        L.pack(ring=[1, 2])
    with pytest.raises(LayoutError, match="no field 'c'"):
        L.pack(c=1.0)


@njit(cache=False)
def _read(x):
    return x[L.b] + x[L.ring + 2]


def test_numba_reads_offsets_as_constants():
    x = np.arange(5.0)
    assert _read(x) == 4.0 + 3.0
