"""The closed loop (experiments/loop.py) and the declared layouts of the blocks it runs on."""

import inspect
import re

import numpy as np
import pytest

from piezorun.control import board as bd
from piezorun.control import effect_compensation as ec
from piezorun.control import observer as ob
from piezorun.control import rls
from piezorun.daq import chain as ch
from piezorun.experiments import loop as lp
from piezorun.experiments.runner import prepare
from piezorun.experiments.scenarios import TABLE4
from piezorun import lti
from piezorun.plant import truth_effects as te
from piezorun.signals import COL, LOG, N_LOG

# (layout, {module: names the kernels use for it}, fields read elsewhere)
LAYOUTS = [
    (bd.CP, {bd: ["CP"]}, ()),
    (bd.CT, {bd: ["CT"]}, ()),
    (bd.E, {bd: ["E"]}, ()),
    (bd.RED, {bd: ["RED"]}, ()),
    (bd.WS, {bd: ["WS"]}, ()),
    (bd.BF, {bd: ["BF"]}, ()),
    (bd.FLAGS, {bd: ["FLAGS"]}, ()),
    # the reported signals go to the log whole (OUT_COLUMNS); the loop reads u_star
    (bd.OUT, {bd: ["OUT"], lp: ["OUT"]}, bd.BOARD_SIGNALS),
    (rls.layout(3), {rls: ["L"], bd: ["RH", "RK", "RB"]}, ()),
    (rls.HYST, {rls: ["HYST"], bd: ["HYST"]}, ()),
    (bd.KQ, {bd: ["KQ"]}, ()),
    # the displacement offset is a nuisance parameter: its regressor and estimate are read only by
    # rls_step's loops over the whole phi and theta
    (bd.B0, {bd: ["B0"]}, ("offset",)),
    (ob.OB, {ob: ["OB"], bd: ["OB"]}, ()),
    (ob.XH, {bd: ["XH"]}, ()),
    (ch.CH, {ch: ["CH"], lp: ["CH"]}, ()),
    (ch.MEAS, {ch: ["MEAS"], lp: ["MEAS"]}, ()),
    (te.FX, {te: ["FX"], ch: ["FX"]}, ()),
    (te.CREEP, {te: ["CREEP"]}, ()),
    # Phi, G0, G1 are read by plant/mechanics.foh_step2
    (lti.FOH2, {lti: ["FOH2"], ch: ["FOH2"], te: ["FOH2"], bd: ["FOH2"]}, ()),
    (ec.PF_BLOCK, {ec: ["PF_BLOCK"], bd: ["PF_BLOCK"]}, ()),
    (ec.DE_NONE_BLOCK, {ec: ["DE_NONE_BLOCK"], bd: ["DE_NONE_BLOCK"]}, ()),
    # every DE block's mode is read through the common head DE_NONE_BLOCK.mode (offset 0)
    (ec.DE_DRIFT_BLOCK, {ec: ["B"], bd: ["DE_DRIFT_BLOCK"]}, ("mode",)),   # board.py reads the gate's share
    (ec.DE_PICKUP_BLOCK, {ec: ["P"]}, ("mode",)),
    # the creep's scale in use is read by the tests (tests/test_plant_effect_noharm.py), not a kernel
    (ec.DE_CREEP_BLOCK, {ec: ["DE_CREEP_BLOCK", "B"]}, ("mode", "used")),
    (ec.PF_ACT_BLOCK, {ec: ["A", "PF_ACT_BLOCK"], bd: ["PF_ACT_BLOCK"]}, ("mode",)),
    (ec.CREEP_ELEMENT, {ec: ["E"]}, ()),
]


def _kernel_sources(module) -> list[str]:
    """Source lines of the module's compiled kernels (numba dispatchers)."""
    lines = []
    for name, obj in vars(module).items():
        if hasattr(obj, "py_func") and obj.py_func.__module__ == module.__name__:
            lines += inspect.getsource(obj.py_func).splitlines()
    return lines


_ASSIGN = re.compile(r"(?<![=!<>+\-*/])=(?!=)")


def _uses(lines: list[str], alias: str, field: str) -> tuple[int, int]:
    """(reads, writes) of ``alias.field`` in the lines: an occurrence left of a plain assignment is a
    write, anything else (right-hand sides, conditions, augmented assignments) a read."""
    pat = re.compile(rf"\b{re.escape(alias)}\.{re.escape(field)}\b")
    reads = writes = 0
    for line in lines:
        code = line.split("#")[0]
        m = _ASSIGN.search(code)
        lhs, rhs = (code[:m.start()], code[m.end():]) if m else ("", code)
        writes += len(pat.findall(lhs))
        reads += len(pat.findall(rhs))
    return reads, writes


@pytest.mark.parametrize("layout,where,exempt", LAYOUTS, ids=[type(x[0]).__name__ for x in LAYOUTS])
def test_every_declared_field_is_read_by_a_kernel(layout, where, exempt):
    """A field that a kernel writes (or a pack function fills) and no kernel reads is dead state:
    the scan of the kernels' sources fails on it (as it would have on the du* ring)."""
    for field in layout._fields:
        if field in exempt:
            continue
        reads = sum(_uses(_kernel_sources(m), a, field)[0] for m, aliases in where.items() for a in aliases)
        assert reads > 0, f"{type(layout).__name__}.{field} is declared but no kernel reads it"


def test_every_effect_block_starts_with_its_mode():
    blocks = (ec.DE_NONE_BLOCK, ec.DE_DRIFT_BLOCK, ec.DE_PICKUP_BLOCK, ec.DE_CREEP_BLOCK)
    assert all(b.mode == ec.DE_NONE_BLOCK.mode == 0 for b in blocks)
    for de, mode in ((ec.pack_none(), ec.DE_NONE), (ec.pack_drift(1.0, 0.1), ec.DE_DRIFT),
                     (ec.pack_pickup(50.0, 2, 1.0, 2e-5, 0.1), ec.DE_PICKUP), (ec.pack_creep_model([0.1], [0.2], 2e-5), ec.DE_CREEP)):
        assert de[ec.DE_NONE_BLOCK.mode] == mode


def test_the_scan_sees_writes_and_reads():
    lines = ["    x[CT.a] = y[CT.b]", "    x[CT.c] += 1", "    if x[CT.d] > 0:"]
    assert [_uses(lines, "CT", f) for f in "abcd"] == [(0, 1), (1, 0), (1, 0), (1, 0)]


def test_log_columns_are_the_schema():
    assert lp.LC.size == N_LOG and all(getattr(lp.LC, s.name) == COL[s.name] for s in LOG)
    assert [LOG[c].name for c in bd.OUT_COLUMNS] == list(bd.BOARD_SIGNALS)
    assert [s.name for s in LOG[:ch.N_SIG]] == list(ch.REC._fields)   # the record is the log's first columns


@pytest.mark.parametrize("name", ["ff_hc", "iss_hc"])
def test_a_run_in_chunks_logs_what_one_call_logs(cfg, name):
    s = next(s for s in TABLE4 if s.name == name)
    whole, parts = prepare(cfg, s), prepare(cfg, s)
    n = 4000
    assert whole.advance(n) == -1
    for m in (1, 999, 1000, 2000):
        assert parts.advance(m) == -1
    np.testing.assert_array_equal(whole.args["log"][:n], parts.args["log"][:n])
    for a, b in zip(whole.board, parts.board):
        np.testing.assert_array_equal(a, b)


def test_divergence_returns_the_sample(cfg):
    loop = prepare(cfg, TABLE4[0])
    assert loop.advance(50) == -1
    loop.board.est[bd.E.kq] = 0.0     # u = y_r / g with g = 0: not finite
    assert loop.advance(10) == 50
    assert not np.isfinite(loop.args["log"][50, lp.LC.u_star])
