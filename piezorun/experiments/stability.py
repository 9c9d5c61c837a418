"""Linearised discrete closed loop: poles of the sampled chain around an operating point.

The loop (hardware substeps, converters, filters, observer, reduced model, controller,
compensator) is linearised numerically: the per-sample map of the kernel itself is
differentiated by finite differences of its state, with noise, biases and quantisation
removed (the observer keeps the design measured on the noisy quiet segment) and the estimates
frozen at their true values. The state is the blocks' declared dynamic fields
(control/board.state_indices, daq/chain.chain_state_indices). The command rings in the board's
memory are indexed modulo their length RING, so the map over RING samples is the one with a
fixed state layout; its eigenvalues mu give the per-sample poles mu^(1/RING).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..config import Config
from ..control.board import RING
from ..daq.chain import CH
from ..daq.converter import converter_steps
from .runner import prepare
from .scenarios import Scenario

_PERIOD = RING  # the map over one turn of the command rings has a fixed state layout


def _noiseless(loop) -> None:
    """Remove sensor noise, biases and quantisation from a prepared loop (its design stays)."""
    a = loop.args
    for k in ("ex", "ei", "xb", "ib"):
        a[k] = np.zeros_like(a[k])
    F = a["CH"]
    # wide converters whose LSB (2e3 V / 2^52) is far below the finite-difference steps
    lsb, top = converter_steps(-1e3, 1e3, 52)
    F[[CH.adc_min, CH.adc_lsb, CH.adc_top]] = F[[CH.dac_min, CH.dac_lsb, CH.dac_top]] = -1e3, lsb, top


def _fields(loop):
    """(array, index) of every dynamic state entry."""
    return [(loop.block(name), i) for name, idx in loop.state_indices().items() for i in idx]


def _snapshot(loop):
    return {name: loop.block(name).copy() for name in loop.state_indices()}


def _restore(loop, snap):
    for name, v in snap.items():
        loop.block(name)[:] = v


def loop_poles(cfg: Config, scenario: Scenario, t_op: float | None = None, rel: float = 1e-6) -> np.ndarray:
    """Per-sample poles of the linearised closed loop of ``scenario`` at time t_op [s].

    t_op defaults to the middle of a rising ramp after the warm-up.
    """
    loop = prepare(cfg, replace(scenario, parameter_error=0.0))
    _noiseless(loop)
    yr, dyr = loop.args["yr"], loop.args["dyr"]
    if t_op is None:
        r = cfg.reference
        k_start = np.searchsorted(loop.t, cfg.experiment.warmup)
        cand = np.nonzero((dyr[k_start:] > 0) & (np.abs(yr[k_start:] - r.offset) < 0.05 * r.amplitude))[0]
        k_op = int(k_start + cand[0])
    else:
        k_op = int(np.searchsorted(loop.t, t_op))
    k_scale = max(k_op - 500, 0)
    if loop.advance(k_scale) >= 0:
        raise RuntimeError("loop diverged before the operating point")
    fields = _fields(loop)
    hist = []
    for _ in range(k_op - k_scale):
        loop.advance(1)
        hist.append([arr[i] for arr, i in fields])
    scale = np.sqrt(np.mean(np.square(hist), axis=0))
    scale = np.where(scale > 0, scale, 1.0)
    base = _snapshot(loop)
    s0 = np.array([arr[i] for arr, i in fields])
    loop.advance(_PERIOD)
    f0 = np.array([arr[i] for arr, i in fields])
    n = len(fields)
    J = np.empty((n, n))
    for j, (arr, i) in enumerate(fields):
        _restore(loop, base)
        d = rel * max(abs(s0[j]), scale[j])
        arr[i] += d
        loop.advance(_PERIOD)
        f = np.array([a[ii] for a, ii in fields])
        J[:, j] = (f - f0) / scale / (d / scale[j])
    _restore(loop, base)
    mu = np.linalg.eigvals(J)
    # per-sample poles with the phase of the 8-sample map spread evenly
    return np.abs(mu) ** (1.0 / _PERIOD) * np.exp(1j * np.angle(mu) / _PERIOD)
