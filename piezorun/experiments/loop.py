"""The closed loop, one sample at a time: board -> DAC -> chain -> log.

The board (control/board.py) computes the command from the DAQ's readings; the DAC outputs it
(after the loop delays); the simulated hardware (daq/chain.py) advances the truth plant over the
sample and reads the sensors; every signal goes into one preallocated log (rows = samples, columns
= ``LOG`` of piezorun/signals.py) that the table and recording writers consume in bulk.
"""

from __future__ import annotations

from collections import namedtuple

from ..control.board import (N_BOARD_SIGNALS, OUT, OUT_COLUMNS, board_charge, board_command, board_constants,
                             board_call, samples_done)
from ..daq.chain import CH, MEAS, N_SIG, REC, chain_call, chain_layout, dac_output, diverged, measure
from ..jit import loop_kernel
from ..layout import declare
from ..signals import LOG

# (name, unit, group) of every logged column (the schema is piezorun/signals.py)
LOG_SIGNALS: tuple[tuple[str, str, str], ...] = tuple((s.name, s.unit, s.group) for s in LOG)
# the log's columns by name (numba folds LC.error into a constant)
LC = declare("LC", **{s.name: 1 for s in LOG})

# the per-sample inputs of a run: the scan y_r [m], dy_r/dt [m/s] (what the error is taken
# against), the reference the controllers aim at (yc, dyc), the soft start [0, 1], and the
# sensors' true biases (logged beside the observer's estimates)
Reference = namedtuple("Reference", "yr dyr yc dyc soft x1b_true ib_true")


@loop_kernel
def closed_loop(board, F, ex, ei, ed, ref, meas, log, d_plant, log_all, x_zero):
    """Run the loop over len(ref.yr) samples; returns the sample index where it diverged, or -1.

    board: the board's blocks (control/board.Board); F the simulated hardware (daq/chain.CH), ex,
    ei, ed its sensor errors and displacement disturbance on the plant grid; meas the DAQ's
    readings (MEAS), carried over from the quiet segment; d_plant the truth plant's extra loop
    delay [samples]; log_all 0: only the tracking errors, and every signal in the last row (for
    sweeps that need the RMS and the final estimates); x_zero [m] the interferometer's mean over the
    quiet segment (what a lab zeroes its reading with).
    Row 0's chain record (truth at t_k0) is F's record of the previous sample, so a run continued
    call by call (in chunks) logs what a run in one call logs.
    """
    K = board_constants(board)
    CL = chain_layout(F)
    out = board.out
    every = log_all != 0
    n = ref.yr.shape[0]
    k0 = samples_done(board)
    # the chain's record is the log's first N_SIG columns (piezorun/signals.py)
    if n > 0 and (every or n == 1):
        for j in range(N_SIG):
            log[0, j] = F[CH.rec + j]
    for kk in range(n):
        k = k0 + kk
        full = every or kk == n - 1
        x_m, i_m, q_m = meas[MEAS.x], meas[MEAS.i], meas[MEAS.q]
        if not board_call(board, K, k, ref.yc[kk], ref.dyc[kk], ref.soft[kk], x_m, i_m, q_m, full):
            log[kk, LC.u_star] = out[OUT.u_star]
            return kk
        # ---- log what is known at t_k ----
        if full:
            for j in range(N_BOARD_SIGNALS):
                log[kk, OUT_COLUMNS[j]] = out[j]
            log[kk, LC.yr] = ref.yr[kk]
            log[kk, LC.dyr] = ref.dyr[kk]
            log[kk, LC.x_meas] = x_m
            log[kk, LC.i_meas] = i_m
            log[kk, LC.q_meas] = q_m
            log[kk, LC.x1b_true] = ref.x1b_true[kk]
            log[kk, LC.ib_true] = ref.ib_true[kk]
        # true position at t_k: the chain's record of the last sample (mechanics + effects)
        log[kk, LC.error] = F[CH.rec + REC.x1] + F[CH.rec + REC.x_effect] - ref.yr[kk]
        # the lab's proxy: the interferometer zeroed over the quiet segment, no controller state in it
        log[kk, LC.error_measured] = x_m - x_zero - ref.yr[kk]
        # ---- DAC output for this sample: the board's command, `d_plant` samples later still ----
        v_dac = dac_output(F, board_command(board, K, k - d_plant))
        if full:
            log[kk, LC.v_dac] = v_dac
        ax_, ai_ = chain_call(k, v_dac, F, ex, ei, ed, CL)
        # the chain's record is the truth at the END of the sample: it belongs to row k+1
        if kk + 1 < n and (every or kk + 2 == n):
            for j in range(N_SIG):
                log[kk + 1, j] = F[CH.rec + j]
        if diverged(F):
            return kk
        i_prev, q_prev = meas[MEAS.i], meas[MEAS.q]
        measure(F, meas, ax_, ai_)
        # the charge is the board's integral of the measured current (its sampling gain corrected)
        meas[MEAS.q] = q_prev + board_charge(board, K, i_prev, meas[MEAS.i])
    return -1
