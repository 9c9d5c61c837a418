"""Where a closed-loop sample's time goes: the loop with one block removed, against the loop itself.

    python benchmarks/ablate_loop.py [--scenarios ff_hc,iss_hc]

The board's blocks are switched off through its own switches (control/board.FLAGS: identify,
board_filter, compensator_step, observer); 'no chain' is the sample loop rebuilt here from the same
blocks (board_step, DAC, log) with the chain replaced by a stand-in reading. All variants of all
scenarios are prepared first and advanced in interleaved 10 000-sample chunks; the best chunk of
each is reported in ns/sample of thread CPU time, so a contended moment of this shared machine hits every variant
alike. A removed block's cost is its difference to `base` (marginal: the rest of the sample may
overlap part of it, and without it the data differ). A variant whose loop diverges (e.g. ISS
without its observer) is reported as diverged at its sample, never timed: a stopped loop reads a few ns.
"""

from __future__ import annotations

import sys as _sys
from pathlib import Path as _Path

# this checkout's piezorun, not the installed one (from a worktree the editable install is another tree's)
_sys.path.insert(0, str(_Path(__file__).resolve().parents[1]))

import piezorun  # noqa: E402

piezorun.configure_process()   # as the command: BLAS threads, numba cache keyed on the sources

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from numba import njit  # noqa: E402

from piezorun import config  # noqa: E402
from piezorun.control.board import (FLAGS, N_BOARD_SIGNALS, OUT, OUT_COLUMNS, board_command,  # noqa: E402
                                    board_constants, board_step, samples_done)
from piezorun.daq.chain import MEAS, dac_output, measure  # noqa: E402
from piezorun.experiments import runner  # noqa: E402
from piezorun.experiments.loop import LC  # noqa: E402
from piezorun.experiments.scenarios import TABLE4  # noqa: E402
from piezorun.jit import _OPTIONS, index_as_is  # noqa: E402


def _loop_without_chain(board, F, ex, ei, ed, ref, meas, log, d_plant, log_all, x_zero):
    """experiments/loop.closed_loop with the chain's sample replaced by a reading of the DAC output."""
    K = board_constants(board)
    out = board.out
    every = log_all != 0
    n = ref.yr.shape[0]
    k0 = samples_done(board)
    for kk in range(n):
        k = k0 + kk
        full = every or kk == n - 1
        x_m, i_m, q_m = meas[MEAS.x], meas[MEAS.i], meas[MEAS.q]
        if not board_step(board, K, k, ref.yc[kk], ref.dyc[kk], ref.soft[kk], x_m, i_m, q_m, full):
            return kk
        if full:
            for j in range(N_BOARD_SIGNALS):
                log[kk, OUT_COLUMNS[j]] = out[j]
        log[kk, LC.error_measured] = x_m - x_zero - ref.yr[kk]   # the lab proxy
        v_dac = dac_output(F, board_command(board, K, k - d_plant))
        measure(F, meas, v_dac * 0.1, v_dac * 0.01)
    return -1


# variant -> board switches turned off (or the loop without the chain)
VARIANTS: dict[str, tuple[str, ...]] = {
    "base": (),
    "no chain": (),
    "no identification": ("identify",),
    "no board filter": ("board_filter",),
    "no compensator step": ("compensator_step",),
    "no observer": ("observer",),
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenarios", default="ff_hc,iss_hc")
    ap.add_argument("--chunks", type=int, default=13)
    args = ap.parse_args()
    names = args.scenarios.split(",")
    cfg = config.load(ROOT / "configs" / "table4.toml")
    opts = {k: v for k, v in _OPTIONS.items() if k != "cache"}
    # as the loop kernels: no negative-index wraparound (piezorun/jit.py), else 'no chain' would time
    # a slower board than the loop's
    no_chain = njit(**opts)(index_as_is(_loop_without_chain))
    loops = {}
    for s in TABLE4:
        if s.name not in names:
            continue
        for v, off in VARIANTS.items():
            lp = runner.prepare(cfg, s, log_all=False)
            for flag in off:
                lp.board.flags[getattr(FLAGS, flag)] = 0
            loops[(s.name, v)] = lp
    kernel = {v: no_chain if v == "no chain" else runner.closed_loop for v in VARIANTS}
    original = runner.closed_loop
    diverged: dict[tuple[str, str], int] = {}   # a loop that stopped times nothing: reported, never timed

    def advance(key, lp, n):
        if key in diverged:
            return
        kf = lp.advance(n)
        if kf >= 0:
            diverged[key] = kf

    try:
        for key, lp in loops.items():
            runner.closed_loop = kernel[key[1]]
            advance(key, lp, 1000)       # compiles
        best = {key: float("inf") for key in loops}
        for _ in range(args.chunks):
            for key, lp in loops.items():
                if key in diverged:
                    continue
                runner.closed_loop = kernel[key[1]]
                c0 = time.thread_time()
                advance(key, lp, 10_000)
                if key not in diverged:   # a chunk cut short by a divergence is not a chunk's time
                    best[key] = min(best[key], (time.thread_time() - c0) / 10_000 * 1e9)
    finally:
        runner.closed_loop = original

    def cell(key):
        if key in diverged:
            return f"diverged at sample {diverged[key]}"
        return f"{best[key]:.0f}"

    print("Best 10 000-sample chunk, thread CPU time [ns/sample]; a variant whose loop diverged is not timed.")
    print("| variant | " + " | ".join(f"{s} [ns/sample]" for s in names) + " |")
    print("|---|" + "---|" * len(names))
    for v in VARIANTS:
        print(f"| {v} | " + " | ".join(cell((s, v)) for s in names) + " |")
    if diverged:
        print("diverged: " + ", ".join(f"{s}/{v} at sample {k}" for (s, v), k in diverged.items()))


if __name__ == "__main__":
    main()
