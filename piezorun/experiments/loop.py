"""The closed loop: simulated hardware + what runs on the board, one sample at a time.

All state lives here, in plain arrays; the blocks are the pure kernels of plant/, daq/
and control/. Every signal is written into one preallocated log (rows = samples,
columns = ``LOG_SIGNALS``) that the table and recording writers consume in bulk.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..control.feedforward import feedforward, static_gain
from ..control.hysteresis_compensation import compensate, qh_hat_step
from ..control.charge import charge_increment
from ..control.iss import lowpass, position_estimate, reduced_loop
from ..control.observer import O_XH, observer_step
from ..control.rls import offsets, p_norm, project_box, project_hysteresis, rls_step
from ..control.effect_compensation import DE_CREEP, effect_estimate, prefilter
from ..daq.chain import (C_DAC_LSB, C_DAC_MIN, C_DAC_TOP, C_GI, C_GX, C_MECH, C_O_REC, N_SIG, SIG_X1, SIG_XFX,
                         chain_sample)
from ..daq.converter import quantize_steps
from ..daq.filters import lti_layout, lti_output, lti_step
from ..jit import loop_kernel
from ..plant.mechanics import foh_step2
from ..signals import COL, LOG, N_LOG

# (name, unit, group) of every logged column (the schema is piezorun/signals.py)
LOG_SIGNALS: tuple[tuple[str, str, str], ...] = tuple((s.name, s.unit, s.group) for s in LOG)
# column indices as module constants (numba freezes global ints; it cannot read a dict)
L_P_NORM_B0BAR = COL["P_norm_b0bar"]
L_P_NORM_HYST = COL["P_norm_hyst"]
L_P_NORM_KQ = COL["P_norm_kq"]
L_ALPHA_HAT = COL["alpha_hat"]
L_B0BAR_HAT = COL["b0bar_hat"]
L_BETA_HAT = COL["beta_hat"]
L_BETA_ISS_HAT = COL["beta_iss_hat"]
L_DU = COL["du"]
L_DU_STAR = COL["du_star"]
L_DYR = COL["dyr"]
L_ERROR = COL["error"]
L_ERROR_MEASURED = COL["error_measured"]
L_GAMMA_HAT = COL["gamma_hat"]
L_I_MEAS = COL["i_meas"]
L_IB_TRUE = COL["ib_true"]
L_KQ_HAT = COL["kq_hat"]
L_M2_B0BAR = COL["m2_b0bar"]
L_M2_HYST = COL["m2_hyst"]
L_M2_KQ = COL["m2_kq"]
L_PROJECTION = COL["projection"]
L_Q0_HAT = COL["q0_hat"]
L_Q_MEAS = COL["q_meas"]
L_QH_HAT = COL["qh_hat"]
L_S1 = COL["s1"]
L_U = COL["u"]
L_U_STAR = COL["u_star"]
L_V_DAC = COL["v_dac"]
L_X1B_TRUE = COL["x1b_true"]
L_X_MEAS = COL["x_meas"]
L_X_REDUCED = COL["x_reduced"]
L_XH_X1 = COL["xh_x1"]
L_YR = COL["yr"]
L_Z1 = COL["z1"]
L_EFFECT_HAT = COL["effect_hat"]
L_U_CMD = COL["u_cmd"]

# controller parameter vector indices
(CP_A0BAR, CP_A1, CP_A0P, CP_C1, CP_KAPPA1, CP_VARSIGMA, CP_LAMBDA, CP_R0, CP_RATE,
 CP_ZS_I, CP_ZS_Q, CP_ZS_X, CP_T, CP_GX, CP_GI, CP_AMP, CP_MARGIN, CP_DUCHK, CP_ACHK,
 CP_B0CHK, CP_XB0, CP_IB0, CP_QB0, CP_INV_QGAIN) = range(24)
N_CP = 24

# controller memory layout: rings of 8 for u, u*, du*/dt, then scalars, then the ring of the
# DAC command (u* after the prefilter)
CT_UPREV, CT_QHHAT, CT_USFPREV, CT_K = 24, 25, 26, 27
CT_CMD = 28
N_CTRL = 36

# estimate vector: alpha, beta, gamma, kq, q0, b0bar (SI)
# second W(s) block in WM (the ISS's model of the observer's position)
WM_AL = 10
E_ALPHA, E_BETA, E_GAMMA, E_KQ, E_Q0, E_B0BAR = range(6)


@njit(cache=True, inline="always")
def board_derivative(BF: np.ndarray, L, od: int, u: float) -> float:
    """Exact time derivative C (A x + B u) of the board filter block of layout L (its D is 0);
    (C A, C B) at od."""
    n, xs = L[0], L[5]
    y = BF[od + n] * u
    for i in range(n):
        y += BF[od + i] * BF[xs + i]
    return y


@loop_kernel
def closed_loop(flags, cp, ctrl, est, est_nom, Rh, Rk, Rb, O, WM, red, yr, dyr, yc, dyc, soft, ex, ei, ed,
                x1b_true, ib_true, BF, PF, DE, CH, meas, log):
    """Run the loop over len(yr) samples; returns the sample index where it diverged, or -1.

    Blocks (each one flat array, constants and state): Rh, Rk, Rb the estimators of (alpha,
    beta, gamma), (K_q, q0), (b0bar, x offset); O the observer; WM the W(s) filter of the
    b0bar regressor; BF the board's model of the hardware filters for u* and u; CH the
    simulated hardware, ed its displacement disturbance; yc, dyc the reference the controllers
    aim at (y_r, or its prefiltered and previewed version of the augmented model); PF and DE
    the compensators of the augmented model (control/effect_compensation.py; mode 0: none).
    flags: (use_iss, use_hc, identify, delay, truth plant's extra loop delay, the board's model
    of that delay) [samples], log every signal (0: only the tracking errors, and every signal
    in the last row; for sweeps that need the RMS and the final estimates).
    meas = (q_meas, i_meas_prev, x_meas, i_meas): carried over from the quiet segment;
    Row 0's chain record (truth at t_k0) is CH's record of the previous sample, so a run continued
    call by call (in chunks) logs what a run in one call logs.
    red = (reduced-model x1 [m], exp(-a0bar' T), previous q for W(s) q [C],
           low-passed charge deviation [C], its exp(-w_d T),
           [ISS on estimated states, control/iss.py] position correction e [m], exp(-w_c T),
           slow bias b_slow [m], exp(-w_b T)); WM holds a second W(s) block at WM_AL (the board's
           model of the observer's position: b0bar_hat W(s) of the model charge).
    """
    use_iss, use_hc, identify, delay = flags[0], flags[1], flags[2], flags[3]
    d_plant, d_board = flags[4], flags[5]
    log_all = flags[6] != 0
    pf_mode = int(PF[0])
    de_mode = int(DE[0])
    T = cp[CP_T]
    n = yr.shape[0]
    k0 = int(ctrl[CT_K])
    gx, gi = CH[C_GX], CH[C_GI]
    dac_min, dac_lsb, dac_top = CH[C_DAC_MIN], CH[C_DAC_LSB], CH[C_DAC_TOP]
    orec = int(CH[C_O_REC])
    Ls, Lu = lti_layout(BF, int(BF[0])), lti_layout(BF, int(BF[1]))   # u* and u
    o_d = int(BF[2])
    have_filter = Ls[0] > 0
    _, th_h, _, ph_h, _, _, _, _ = offsets(Rh)
    _, th_k, _, ph_k, _, _, _, _ = offsets(Rk)
    _, th_b, _, ph_b, _, _, _, _ = offsets(Rb)
    m2h = m2k = m2b = 1.0
    # constant scales as reciprocals: multiplications in the loop
    inv_zs, inv_zq, inv_zx = 1.0 / cp[CP_ZS_I], 1.0 / cp[CP_ZS_Q], 1.0 / cp[CP_ZS_X]
    inv_a0bar, inv_a0p, inv_amp = 1.0 / cp[CP_A0BAR], 1.0 / cp[CP_A0P], 1.0 / cp[CP_AMP]
    # controller memory (rings of 8 for u, u*, du*/dt), in ctrl so that a run can be continued
    u_prev = ctrl[CT_UPREV]
    qh_hat = ctrl[CT_QHHAT]
    us_f_prev = ctrl[CT_USFPREV]
    if n > 0 and (log_all or n == 1):
        for j in range(N_SIG):
            log[0, j] = CH[orec + j]
    for kk in range(n):
        k = k0 + kk
        full = log_all or kk == n - 1
        q_m, x_m, i_m = meas[0], meas[2], meas[3]
        # ---- parameter estimates in use (SI) ----
        alpha, beta, gamma = est[E_ALPHA], est[E_BETA], est[E_GAMMA]
        a_h = alpha
        inv_alpha = 1.0 / alpha
        b_h = (gamma - alpha * beta) * inv_alpha
        c_h = gamma * inv_alpha
        kq_h = est[E_KQ]
        b0_h = est[E_B0BAR]
        beta_iss = b0_h * kq_h * inv_a0p
        # ---- what the actuator saw over the last sample (after the computation delay) ----
        ia = (k - 1 - delay - d_board) % 8
        u_app = ctrl[ia] if k - 1 - delay - d_board >= 0 else 0.0
        us_app = ctrl[8 + ia] if k - 1 - delay - d_board >= 0 else 0.0
        # the voltage the actuator and sensors respond to: the board's own output passed
        # through its model of the hardware filters (drive + anti-aliasing), so regressors,
        # observer input and charge deviation line up in time with the measurements
        lti_step(BF, Ls, us_app, us_app)
        u_f = u_app   # u filtered is the ISS's (its charge deviation), the feedforward needs u* only
        if use_iss:
            lti_step(BF, Lu, u_app, u_app)
            if have_filter:
                u_f = lti_output(BF, Lu, u_app)
        if have_filter:
            us_f = lti_output(BF, Ls, us_app)
            dus_f = board_derivative(BF, Ls, o_d, us_app)
        else:
            us_f = us_app
            dus_f = (us_app - us_f_prev) / T
        us_f_prev = us_app
        # ---- online identification, section 6 ----
        # sensor biases for identification: from the quiet segment, extrapolated (the
        # observer's bias states depend on the very estimates being identified)
        i_corr = i_m - cp[CP_IB0]
        q_corr = q_m - (cp[CP_QB0] + cp[CP_IB0] * k * T)
        # W(s) q by exact FOH of the nominal mechanics: the b0bar regressor, and the board's
        # model displacement b0bar W(s) q against which the effect estimator sees the residual
        if identify or de_mode > 0:
            foh_step2(WM, 0, red[2], q_corr)
            red[2] = q_corr
        # the commanded reference: the scan y_r, or with an augmented model y_r through its
        # reference filter (inverse creep, notch) and ahead by the delays it knows
        yr_k, dyr_k = yc[kk], dyc[kk]
        x_fx = 0.0
        if de_mode > 0:
            r_x = x_m - cp[CP_XB0] - b0_h * WM[8]
            x_fx, d_pred, dd_pred = effect_estimate(DE, r_x, us_f, k * T, T)
            if de_mode == DE_CREEP:
                x_fx *= b0_h * kq_h * inv_a0bar   # creep model: volts of the static gain -> m
            else:
                # disturbance: the controllers track y_r minus its prediction at the actuator
                yr_k -= d_pred
                dyr_k -= dd_pred
        if identify:
            dt = cp[CP_RATE] * T
            adu = abs(dus_f)
            Rh[ph_h] = -q_corr * adu * est_nom[E_ALPHA] * inv_zs
            Rh[ph_h + 1] = dus_f * est_nom[E_BETA] * inv_zs
            Rh[ph_h + 2] = adu * us_f * est_nom[E_GAMMA] * inv_zs
            eps, m2h = rls_step(Rh, i_corr * inv_zs, dt, cp[CP_LAMBDA], cp[CP_R0])
            hit = project_box(Rh, 0, 3)
            hit = project_hysteresis(Rh, cp[CP_MARGIN]) or hit
            Rk[ph_k] = us_f * est_nom[E_KQ] * inv_zq
            Rk[ph_k + 1] = est_nom[E_Q0] * inv_zq
            eps, m2k = rls_step(Rk, q_corr * inv_zq, dt, cp[CP_LAMBDA], cp[CP_R0])
            hit = project_box(Rk, 0, 1) or hit
            # b0bar from x1 = b0bar W(s) q (minus the augmented model's effect displacement)
            Rb[ph_b] = WM[8] * est_nom[E_B0BAR] * inv_zx
            Rb[ph_b + 1] = 1.0  # slow displacement offset (bias walk since the quiet segment)
            eps, m2b = rls_step(Rb, (x_m - cp[CP_XB0] - x_fx) * inv_zx, dt, cp[CP_LAMBDA], cp[CP_R0])
            hit = project_box(Rb, 0, 1) or hit
            # beta_hat >= varsigma (section 9): b0bar K_q / a0bar' >= varsigma
            bmin = cp[CP_VARSIGMA] * cp[CP_A0P] / (Rk[th_k] * est_nom[E_KQ])
            if Rb[th_b] * est_nom[E_B0BAR] < bmin:
                Rb[th_b] = bmin / est_nom[E_B0BAR]
                hit = True
            est[E_ALPHA] = Rh[th_h] * est_nom[E_ALPHA]
            est[E_BETA] = Rh[th_h + 1] * est_nom[E_BETA]
            est[E_GAMMA] = Rh[th_h + 2] * est_nom[E_GAMMA]
            est[E_KQ] = Rk[th_k] * est_nom[E_KQ]
            est[E_Q0] = Rk[th_k + 1] * est_nom[E_Q0]
            est[E_B0BAR] = Rb[th_b] * est_nom[E_B0BAR]
            if full:
                log[kk, L_PROJECTION] = 1.0 if hit else 0.0
                log[kk, L_P_NORM_HYST] = p_norm(Rh)
                log[kk, L_P_NORM_KQ] = p_norm(Rk)
                log[kk, L_P_NORM_B0BAR] = p_norm(Rb)
                log[kk, L_M2_HYST] = m2h
                log[kk, L_M2_KQ] = m2k
                log[kk, L_M2_B0BAR] = m2b
        # ---- controller ----
        g = static_gain(b0_h, kq_h, cp[CP_A0BAR])
        # (22) with the identified constant: c u + q_h ~ K_q u + q0. With compensation,
        # (27) makes the charge K_q u through the origin, so q0 is not used there.
        # soft start: the constant is phased in with the reference's ramp from rest, so the
        # first sample does not step the voltage (that current spike would clip the ADC)
        q0 = 0.0 if use_hc else est[E_Q0] * soft[kk]
        if use_iss:
            # ---- ISS on estimated states (control/iss.py): below f_c the observer's position ----
            red[7] = lowpass(O[O_XH + 3], red[7], red[8])
            x_pos = position_estimate(O[O_XH], O[O_XH + 3], red[7])
            # with the augmented model's disturbance estimator (drift, pickup) the estimator aims y_r at the
            # disturbance instead: its residual is referred to the quiet segment's bias, the observer's
            # position to the tracked one, and both together would correct the slow part twice
            if de_mode == 0 or de_mode == DE_CREEP:
                red[5] = lowpass(x_pos - b0_h * WM[WM_AL + 8], red[5], red[6])
            # reduced model (24) closed by (25), integrated exactly over the sample (next state in red[0])
            x_red = red[0]
            u, du, s1, z1, red[0] = reduced_loop(
                x_red, yr_k, dyr_k, red[5], b0_h * inv_a0bar * red[3], cp[CP_A0P], beta_iss,
                max(beta_iss, cp[CP_VARSIGMA]), cp[CP_VARSIGMA], cp[CP_C1], cp[CP_KAPPA1], T)
            u -= q0 / kq_h
        else:
            if use_hc:
                u, du = feedforward(yr_k, dyr_k, g)
            else:
                # charge from integrated current has an unknown constant: q = K_q u + q0
                u, du = feedforward(yr_k - b0_h * inv_a0bar * q0, dyr_k, g)
            s1 = 0.0
            z1 = 0.0
            x_red = 0.0
        # ---- hysteresis compensation (27), (29)-(31) ----
        if use_hc:
            qh_hat = qh_hat_step(qh_hat, u_prev, u, du, a_h, b_h, c_h, kq_h)
            u_star, du_star = compensate(u, du, qh_hat, a_h, b_h, c_h, kq_h)
        else:
            u_star, du_star = u, du
        if not (math.isfinite(u_star) and abs(u_star) < 1e3):
            log[kk, L_U_STAR] = u_star
            return kk
        # ---- augmented model: actuator lead after the compensator ----
        u_cmd = u_star
        if pf_mode == 2:
            u_cmd = prefilter(PF, u_star)
        u_prev = u
        ctrl[k % 8] = u
        ctrl[8 + k % 8] = u_star
        ctrl[16 + k % 8] = du_star
        ctrl[CT_CMD + k % 8] = u_cmd
        # ---- charge deviation for the next sample's reduced model ----
        if use_iss:
            # the observer's deviation from K_q u, low-passed: its high-frequency part is mostly
            # the misalignment of u with the filtered, delayed charge, not hysteresis
            d_hat = c_h * us_f + O[O_XH + 2] - (kq_h * u_f + q0)
            red[3] = lowpass(d_hat, red[3], red[4])
            # the board's model of the observer's position: the model charge through W(s), on the
            # observer's timeline (the same filtered, delayed voltage, held over the sample)
            q_al = kq_h * u_f + q0 + red[3]
            foh_step2(WM, WM_AL, q_al, q_al)
        # ---- log what is known at t_k ----
        if full:
            log[kk, L_YR] = yr[kk]
            log[kk, L_DYR] = dyr[kk]
            log[kk, L_X_MEAS] = x_m
            log[kk, L_I_MEAS] = i_m
            log[kk, L_Q_MEAS] = q_m
            for j in range(6):
                log[kk, L_XH_X1 + j] = O[O_XH + j]
            log[kk, L_X1B_TRUE] = x1b_true[kk]
            log[kk, L_IB_TRUE] = ib_true[kk]
            log[kk, L_U] = u
            log[kk, L_DU] = du
            log[kk, L_U_STAR] = u_star
            log[kk, L_DU_STAR] = du_star
            log[kk, L_QH_HAT] = qh_hat
            log[kk, L_X_REDUCED] = x_red
            log[kk, L_S1] = s1
            log[kk, L_Z1] = z1
            log[kk, L_EFFECT_HAT] = x_fx
            log[kk, L_U_CMD] = u_cmd
            log[kk, L_ALPHA_HAT] = est[E_ALPHA]
            log[kk, L_BETA_HAT] = est[E_BETA]
            log[kk, L_GAMMA_HAT] = est[E_GAMMA]
            log[kk, L_KQ_HAT] = est[E_KQ]
            log[kk, L_Q0_HAT] = est[E_Q0]
            log[kk, L_B0BAR_HAT] = est[E_B0BAR]
            log[kk, L_BETA_ISS_HAT] = beta_iss
        # true position at t_k: the chain's record of the last sample (mechanics + effects)
        log[kk, L_ERROR] = CH[orec + SIG_X1] + CH[orec + SIG_XFX] - yr[kk]
        log[kk, L_ERROR_MEASURED] = (x_m - O[O_XH + 3]) - yr[kk]
        # ---- observer (20): uses y_k and the voltage applied over the last sample ----
        observer_step(O, x_m, q_m, us_f, dus_f, b0_h, a_h, b_h, c_h, cp[CP_B0CHK], cp[CP_ACHK], cp[CP_DUCHK])
        # ---- DAC output for this sample: the command from `delay` (+ the plant's) samples ago ----
        idx = k - delay - d_plant
        v_cmd = ctrl[CT_CMD + idx % 8] * inv_amp if idx >= 0 else 0.0
        v_dac = quantize_steps(v_cmd, dac_min, dac_lsb, dac_top)
        if full:
            log[kk, L_V_DAC] = v_dac
        ax_, ai_ = chain_sample(k, v_dac, CH, ex, ei, ed)
        # the chain's record is the truth at the END of the sample: it belongs to row k+1
        if kk + 1 < n and (log_all or kk + 2 == n):
            for j in range(N_SIG):
                log[kk + 1, j] = CH[orec + j]
        if not math.isfinite(CH[C_MECH + 8]):
            return kk
        i_new = gi * ai_
        meas[0] = q_m + charge_increment(i_m, i_new, T, cp[CP_IB0], cp[CP_INV_QGAIN])   # control/charge.py
        meas[1] = i_m
        meas[2] = gx * ax_
        meas[3] = i_new
        ctrl[CT_K] = k + 1
        ctrl[CT_UPREV] = u_prev
        ctrl[CT_QHHAT] = qh_hat
        ctrl[CT_USFPREV] = us_f_prev
    return -1
