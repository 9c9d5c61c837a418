"""numba options of the per-sample loops (the closed loop and the open-loop chain).

- No reference counting (``_nrt=False``): the loops allocate nothing and only borrow arrays
  their caller holds, yet numba counted references (atomic increments) around every inlined
  block kernel that loops over its block: about a quarter of a sample's time (perf).
  ``_nrt`` is a numba-internal option; without it the loops run, only slower.
- ``error_model="numpy"``: a division by zero gives inf/nan, which the loop's divergence test
  catches, instead of a zero test and Python exception path on every division.
- ``fastmath={"contract"}``: a*b + c as one fused multiply-add; no reassociation (sums keep
  their order), no assumptions about inf/nan.
- ``nogil``: the recorders encode and write the last chunk in their own thread meanwhile.
- No negative-index wraparound: numba turns every integer index i of an array into
  ``i + len if i < 0`` (three instructions per access; the blocks' offsets are run-time integers,
  so none is folded away: some 900 such sites in the loop kernels' code, many inside the per-row and
  per-substep loops). Their indices are never negative (block offsets and counters; the rings index
  ``k % RING``), so inside the loop kernels (and everything numba inlines into them) an index is
  taken as it is: the same arithmetic on the same elements, 16-24 % less thread CPU per closed-loop
  sample (benchmarks/ab_loop.py, 2026-12-21; benchmarks/README.md).
  numba has no option for it: ``_index_as_is`` replaces its ``arrayobj.fix_integer_index`` (numba
  pinned in pyproject.toml) with one that leaves out the wraparound only while numba lowers a
  function of ``LOOP_KERNELS`` (by its symbol name); every other kernel keeps Python's rule.
"""

from __future__ import annotations

from numba import njit
from numba.core import types
from numba.core.cpu import CPUTargetOptions
from numba.np import arrayobj

_OPTIONS: dict = dict(cache=True, error_model="numpy", fastmath={"contract"}, nogil=True)
if hasattr(CPUTargetOptions, "_nrt"):
    _OPTIONS["_nrt"] = False


# every loop kernel made here: each is meant to compile for one signature (one array layout); the
# tests check that none got a second one (tests/conftest.py), which would be a second compile
LOOP_KERNELS: list = []
# the start of the symbol numba gives each loop kernel's function ("_ZN" then each part of its
# qualified name as <length><part>, then "B" and the ABI tags)
_LOOP_SYMBOLS: list[str] = []


def symbol_prefix(fn) -> str:
    """The start of the symbol numba's lowering gives the function ``fn``."""
    parts = f"{fn.__module__}.{fn.__qualname__}".split(".")
    return "_ZN" + "".join(f"{len(p)}{p}" for p in parts) + "B"


_fix_integer_index = arrayobj.fix_integer_index


def _index_as_is(context, builder, idxty, idx, size):
    """numba's fix_integer_index without the negative-index wraparound inside a loop kernel."""
    if idxty.signed and builder.function.name.startswith(tuple(_LOOP_SYMBOLS)):
        return context.cast(builder, idx, idxty, types.intp)
    return _fix_integer_index(context, builder, idxty, idx, size)


arrayobj.fix_integer_index = _index_as_is


def index_as_is(fn):
    """Mark ``fn`` (a Python function whose array indices are never negative) so that numba lowers it,
    and what it inlines, without the negative-index wraparound; returns ``fn``."""
    _LOOP_SYMBOLS.append(symbol_prefix(fn))
    return fn


def loop_kernel(fn):
    """Compile ``fn`` (a per-sample loop over preallocated arrays, indices never negative) with the
    options above."""
    kernel = njit(**_OPTIONS)(index_as_is(fn))
    LOOP_KERNELS.append(kernel)
    return kernel
