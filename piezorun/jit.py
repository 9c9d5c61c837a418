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
"""

from __future__ import annotations

from numba import njit
from numba.core.cpu import CPUTargetOptions

_OPTIONS: dict = dict(cache=True, error_model="numpy", fastmath={"contract"}, nogil=True)
if hasattr(CPUTargetOptions, "_nrt"):
    _OPTIONS["_nrt"] = False


# every loop kernel made here: each is meant to compile for one signature (one array layout); the
# tests check that none got a second one (tests/conftest.py), which would be a second compile
LOOP_KERNELS: list = []


def loop_kernel(fn):
    """Compile ``fn`` (a per-sample loop over preallocated arrays) with the options above."""
    kernel = njit(**_OPTIONS)(fn)
    LOOP_KERNELS.append(kernel)
    return kernel
