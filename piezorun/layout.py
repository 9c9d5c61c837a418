"""Declared layouts of the packed float blocks the compiled kernels share.

A block (a controller's parameters, an observer's state, the chain's constants) is one flat
float64 array, so a numba kernel takes one argument per block and no reference counting runs
per sample. Its fields are declared once, next to the kernel that reads them::

    CP = declare("CP", a0bar=1, a1=1, rings=24)

``CP`` is a named tuple of the fields' offsets: a kernel reads ``cp[CP.a0bar]`` and numba
folds the offset into a constant (it freezes global tuples). The same declaration gives the
block's size, ``pack``/``unpack`` and the flat indices of any fields (for linearisation), so no
offset is ever typed by hand.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np


class LayoutError(ValueError):
    """A block's values do not match its declared layout (names the block and the field)."""


def declare(name: str, **sizes: int):
    """The layout of block ``name``: fields in the given order, each of the given size (>= 1).

    Returns a named tuple of the fields' offsets with ``size`` (total length), ``sizes``,
    ``pack``, ``unpack``, ``indices`` and ``span``.
    """
    offsets = []
    at = 0
    for field, n in sizes.items():
        if not isinstance(n, int) or n < 1:
            raise LayoutError(f"{name}.{field}: size must be a positive int, got {n!r}")
        offsets.append(at)
        at += n
    base = namedtuple(name, list(sizes))
    frozen = dict(sizes)
    cls = type(name, (base,), {
        "__slots__": (), "size": at, "sizes": frozen,
        "pack": _pack, "unpack": _unpack, "indices": _indices, "span": _span,
    })
    return cls(*offsets)


def _span(self, field: str) -> slice:
    """The slice of ``field`` in the block."""
    o = getattr(self, field)
    return slice(o, o + self.sizes[field])


def _pack(self, **values) -> np.ndarray:
    """The block with the given fields set (others zero); a size-1 field takes a scalar."""
    out = np.zeros(self.size)
    for field, v in values.items():
        if field not in self.sizes:
            raise LayoutError(f"{type(self).__name__}: no field {field!r} (fields: {', '.join(self.sizes)})")
        a = np.atleast_1d(np.asarray(v, dtype=float)).ravel()
        if a.size != self.sizes[field]:
            raise LayoutError(f"{type(self).__name__}.{field}: {a.size} values for a field of size {self.sizes[field]}")
        out[self.span(field)] = a
    return out


def _unpack(self, block: np.ndarray) -> dict:
    """Field name -> value (a float for size-1 fields, else a copy of the slice)."""
    b = np.asarray(block)
    if b.shape[0] < self.size:
        raise LayoutError(f"{type(self).__name__}: block of length {b.shape[0]}, layout needs {self.size}")
    return {f: float(b[getattr(self, f)]) if n == 1 else b[self.span(f)].copy() for f, n in self.sizes.items()}


def _indices(self, *fields: str) -> list[int]:
    """Flat indices of the named fields, in order."""
    out: list[int] = []
    for f in fields:
        s = self.span(f)
        out += list(range(s.start, s.stop))
    return out
