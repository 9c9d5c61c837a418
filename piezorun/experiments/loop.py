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
from ..control.iss import iss_law
from ..control.observer import observer_step
from ..control.rls import project_box, project_hysteresis, rls_step
from ..daq.chain import N_SIG, SIGNALS, chain_sample, integrate_charge
from ..daq.converter import quantize
from ..daq.filters import lti_output, lti_step
from ..plant.mechanics import foh_step2

# (name, unit, entity) of every logged column; the first N_SIG come from the chain.
_ENTITY = {
    "x1": "plant", "x2": "plant", "q": "plant", "qh": "plant", "i": "plant", "u_act": "daq",
    "v_interferometer": "daq", "v_current": "daq", "v_interferometer_aa": "daq",
    "v_current_aa": "daq", "adc_interferometer": "daq", "adc_current": "daq",
}
LOG_SIGNALS: tuple[tuple[str, str, str], ...] = tuple((n, u, _ENTITY[n]) for n, u in SIGNALS) + (
    ("v_dac", "V", "daq"),
    ("x_meas", "m", "daq"), ("i_meas", "A", "daq"), ("q_meas", "C", "daq"),
    ("yr", "m", "reference"), ("dyr", "m/s", "reference"),
    ("xh_x1", "m", "observer"), ("xh_x2", "m/s", "observer"), ("xh_qh", "C", "observer"),
    ("xh_x1b", "m", "observer"), ("xh_qb", "C", "observer"), ("xh_ib", "A", "observer"),
    ("x1b_true", "m", "observer"), ("ib_true", "A", "observer"),
    ("u", "V", "control"), ("du", "V/s", "control"), ("u_star", "V", "control"),
    ("du_star", "V/s", "control"), ("qh_hat", "C", "control"), ("x_reduced", "m", "control"),
    ("s1", "1/s", "control"), ("z1", "m", "control"),
    ("error", "m", "error"), ("error_measured", "m", "error"),
    ("alpha_hat", "1/V", "estimates"), ("beta_hat", "C/V", "estimates"), ("gamma_hat", "C/V^2", "estimates"),
    ("kq_hat", "C/V", "estimates"), ("q0_hat", "C", "estimates"), ("b0bar_hat", "m/(s^2 C)", "estimates"),
    ("beta_iss_hat", "m/(s V)", "estimates"),
    ("P_norm_hyst", "-", "estimates"), ("P_norm_kq", "-", "estimates"), ("P_norm_b0bar", "-", "estimates"),
    ("m2_hyst", "-", "estimates"), ("m2_kq", "-", "estimates"), ("m2_b0bar", "-", "estimates"),
    ("projection", "-", "estimates"),
)
COL = {name: k for k, (name, _, _) in enumerate(LOG_SIGNALS)}
N_LOG = len(LOG_SIGNALS)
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

# controller parameter vector indices
(CP_A0BAR, CP_A1, CP_A0P, CP_C1, CP_KAPPA1, CP_VARSIGMA, CP_LAMBDA, CP_R0, CP_RATE,
 CP_ZS_I, CP_ZS_Q, CP_ZS_X, CP_T, CP_GX, CP_GI, CP_AMP, CP_MARGIN, CP_DUCHK, CP_ACHK,
 CP_B0CHK, CP_XB0, CP_IB0, CP_QB0) = range(23)
N_CP = 23

# controller memory layout (after the three rings of 8)
CT_UPREV, CT_QHHAT, CT_USFPREV, CT_K = 24, 25, 26, 27
N_CTRL = 28

# estimate vector: alpha, beta, gamma, kq, q0, b0bar (SI)
E_ALPHA, E_BETA, E_GAMMA, E_KQ, E_Q0, E_B0BAR = range(6)


@njit(cache=True)
def _fro(P):
    acc = 0.0
    for i in range(P.shape[0]):
        for j in range(P.shape[1]):
            acc += P[i, j] * P[i, j]
    return math.sqrt(acc)


@njit(cache=True)
def closed_loop(
    flags, cp, ctrl, est, est_nom, th_h, P_h, th_k, P_k, th_b, P_b, lo_s, hi_s,
    xh, K, oPhi, oGam, wPhi, wG0, wG1, xw, red, yr, dyr, soft, ex, ei, x1b_true, ib_true,
    xf_s, xf_u, fA, fB, fC, fD, fCA, fCB,
    xm, xd, xax, xai, sc, meas, log, chain_args,
):
    """Run the loop over len(yr) samples; returns the sample index where it diverged, or -1.

    flags: (use_iss, use_hc, identify, delay). State arrays are updated in place.
    meas = (q_meas, i_meas_prev, x_meas, i_meas): carried over from the quiet segment;
    log[0, :N_SIG] must hold the chain record at t_0.
    red = (reduced-model x1 [m], exp(-a0bar' T), previous q for W(s) q [C],
           low-passed charge deviation [C], its exp(-w_d T)).
    """
    (S, h, Phi, G0, G1, a_t, b_t, c_t, dA, dB, dC, dD, axA, axB0, axB1, axC, axD,
     aiA, aiB, aiC, aiD, gx, gi, adc_min, adc_max, adc_bits, dac_min, dac_max, dac_bits) = chain_args
    use_iss, use_hc, identify, delay = flags[0], flags[1], flags[2], flags[3]
    T = cp[CP_T]
    n = yr.shape[0]
    # controller memory, in the caller's array so that a run can be continued
    hist_u = ctrl[0:8]        # ring of commands: pre-compensation u, actuator u*, du*/dt
    hist_us = ctrl[8:16]
    hist_dus = ctrl[16:24]
    k0 = int(ctrl[CT_K])
    phi3 = np.empty(3)
    phi2 = np.empty(2)
    phi1 = np.empty(2)
    rec = np.empty(N_SIG)
    # scratch for the blocks (allocated once: no allocation inside the per-sample loop)
    tmp = np.empty(max(xd.shape[0], xax.shape[0], xai.shape[0], xf_s.shape[0], 1))
    sc3 = np.empty(3)
    sc6a = np.empty(6)
    sc6b = np.empty(6)
    m2h = m2k = m2b = 1.0
    u_prev = ctrl[CT_UPREV]
    qh_hat = ctrl[CT_QHHAT]
    us_f_prev = ctrl[CT_USFPREV]
    for kk in range(n):
        k = k0 + kk
        q_m, i_prev, x_m, i_m = meas[0], meas[1], meas[2], meas[3]
        # ---- parameter estimates in use (SI) ----
        alpha, beta, gamma = est[E_ALPHA], est[E_BETA], est[E_GAMMA]
        a_h = alpha
        b_h = (gamma - alpha * beta) / alpha
        c_h = gamma / alpha
        kq_h = est[E_KQ]
        b0_h = est[E_B0BAR]
        beta_iss = b0_h * kq_h / cp[CP_A0P]
        # ---- what the actuator saw over the last sample (after the computation delay) ----
        ia = (k - 1 - delay) % 8
        u_app = hist_u[ia] if k - 1 - delay >= 0 else 0.0
        us_app = hist_us[ia] if k - 1 - delay >= 0 else 0.0
        # the voltage the actuator and sensors respond to: the board's own output passed
        # through its model of the hardware filters (drive + anti-aliasing), so regressors,
        # observer input and charge deviation line up in time with the measurements
        lti_step(xf_s, fA, fB, fB, us_app, us_app, tmp)
        lti_step(xf_u, fA, fB, fB, u_app, u_app, tmp)
        if fA.shape[0] > 0:
            us_f = lti_output(xf_s, fC, fD, us_app)
            u_f = lti_output(xf_u, fC, fD, u_app)
            dus_f = lti_output(xf_s, fCA, fCB, us_app)
        else:
            us_f = us_app
            u_f = u_app
            dus_f = (us_app - us_f_prev) / T
        us_f_prev = us_app
        # ---- online identification, section 6 ----
        # sensor biases for identification: from the quiet segment, extrapolated (the
        # observer's bias states depend on the very estimates being identified)
        i_corr = i_m - cp[CP_IB0]
        q_corr = q_m - (cp[CP_QB0] + cp[CP_IB0] * k * T)
        if identify:
            dt = cp[CP_RATE] * T
            zs = cp[CP_ZS_I]
            adu = abs(dus_f)
            phi3[0] = -q_corr * adu * est_nom[E_ALPHA] / zs
            phi3[1] = dus_f * est_nom[E_BETA] / zs
            phi3[2] = adu * us_f * est_nom[E_GAMMA] / zs
            eps, m2h = rls_step(th_h, P_h, phi3, i_corr / zs, dt, cp[CP_LAMBDA], cp[CP_R0], sc3)
            hit = project_box(th_h, lo_s[:3], hi_s[:3])
            hit = project_hysteresis(th_h, est_nom[:3], cp[CP_MARGIN], lo_s[:3], hi_s[:3]) or hit
            zq = cp[CP_ZS_Q]
            phi2[0] = us_f * est_nom[E_KQ] / zq
            phi2[1] = est_nom[E_Q0] / zq
            eps, m2k = rls_step(th_k, P_k, phi2, q_corr / zq, dt, cp[CP_LAMBDA], cp[CP_R0], sc3[:2])
            hit = project_box(th_k[:1], lo_s[3:4], hi_s[3:4]) or hit
            # b0bar from x1 = b0bar W(s) q: W(s) q by exact FOH of the nominal mechanics
            foh_step2(xw, wPhi, wG0, wG1, red[2], q_corr)
            red[2] = q_corr
            zx = cp[CP_ZS_X]
            phi1[0] = xw[0] * est_nom[E_B0BAR] / zx
            phi1[1] = 1.0  # slow displacement offset (bias walk since the quiet segment)
            eps, m2b = rls_step(th_b, P_b, phi1, (x_m - cp[CP_XB0]) / zx, dt, cp[CP_LAMBDA], cp[CP_R0], sc3[:2])
            hit = project_box(th_b[:1], lo_s[5:6], hi_s[5:6]) or hit
            # beta_hat >= varsigma (section 9): b0bar K_q / a0bar' >= varsigma
            bmin = cp[CP_VARSIGMA] * cp[CP_A0P] / (th_k[0] * est_nom[E_KQ])
            if th_b[0] * est_nom[E_B0BAR] < bmin:
                th_b[0] = bmin / est_nom[E_B0BAR]
                hit = True
            est[E_ALPHA] = th_h[0] * est_nom[E_ALPHA]
            est[E_BETA] = th_h[1] * est_nom[E_BETA]
            est[E_GAMMA] = th_h[2] * est_nom[E_GAMMA]
            est[E_KQ] = th_k[0] * est_nom[E_KQ]
            est[E_Q0] = th_k[1] * est_nom[E_Q0]
            est[E_B0BAR] = th_b[0] * est_nom[E_B0BAR]
            log[kk, L_PROJECTION] = 1.0 if hit else 0.0
            log[kk, L_P_NORM_HYST] = _fro(P_h)
            log[kk, L_P_NORM_KQ] = _fro(P_k)
            log[kk, L_P_NORM_B0BAR] = _fro(P_b)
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
            # reduced model (24) driven by the charge estimate c_hat u* + q_h_hat(observer)
            x_red = red[0]
            u, du, s1, z1 = iss_law(x_red, xh[1], yr[kk], dyr[kk], cp[CP_A0P], max(beta_iss, cp[CP_VARSIGMA]),
                                    cp[CP_VARSIGMA], cp[CP_C1], cp[CP_KAPPA1])
            u -= q0 / kq_h
        else:
            if use_hc:
                u, du = feedforward(yr[kk], dyr[kk], g)
            else:
                # charge from integrated current has an unknown constant: q = K_q u + q0
                u, du = feedforward(yr[kk] - b0_h / cp[CP_A0BAR] * q0, dyr[kk], g)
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
        u_prev = u
        hist_u[k % 8] = u
        hist_us[k % 8] = u_star
        hist_dus[k % 8] = du_star
        # ---- reduced model for the next sample (exact ZOH over T) ----
        if use_iss:
            phi_r = red[1]
            # charge over the next sample: K_q u plus the observer's deviation from K_q u
            # observer's deviation from K_q u, low-passed: its high-frequency part is mostly
            # the misalignment of u with the filtered, delayed charge, not hysteresis
            d_hat = c_h * us_f + xh[2] - (kq_h * u_f + q0)
            red[3] += (1.0 - red[4]) * (d_hat - red[3])
            q_est = kq_h * u + q0 + red[3]
            red[0] = phi_r * red[0] + (1.0 - phi_r) * (b0_h / cp[CP_A0BAR]) * q_est
        # ---- log what is known at t_k ----
        row = log[kk]
        row[L_YR] = yr[kk]
        row[L_DYR] = dyr[kk]
        row[L_X_MEAS] = x_m
        row[L_I_MEAS] = i_m
        row[L_Q_MEAS] = q_m
        for j in range(6):
            row[L_XH_X1 + j] = xh[j]
        row[L_X1B_TRUE] = x1b_true[kk]
        row[L_IB_TRUE] = ib_true[kk]
        row[L_U] = u
        row[L_DU] = du
        row[L_U_STAR] = u_star
        row[L_DU_STAR] = du_star
        row[L_QH_HAT] = qh_hat
        row[L_X_REDUCED] = x_red
        row[L_S1] = s1
        row[L_Z1] = z1
        row[L_ALPHA_HAT] = est[E_ALPHA]
        row[L_BETA_HAT] = est[E_BETA]
        row[L_GAMMA_HAT] = est[E_GAMMA]
        row[L_KQ_HAT] = est[E_KQ]
        row[L_Q0_HAT] = est[E_Q0]
        row[L_B0BAR_HAT] = est[E_B0BAR]
        row[L_BETA_ISS_HAT] = beta_iss
        row[L_ERROR] = xm[0] - yr[kk]
        row[L_ERROR_MEASURED] = (x_m - xh[3]) - yr[kk]
        # ---- observer (20): uses y_k and the voltage applied over the last sample ----
        observer_step(xh, x_m, q_m, us_f, dus_f, b0_h, a_h, b_h, c_h, K, oPhi, oGam,
                      cp[CP_B0CHK], cp[CP_ACHK], cp[CP_DUCHK], sc6a, sc6b)
        # ---- DAC output for this sample: the command from `delay` samples ago ----
        idx = k - delay
        v_cmd = hist_us[idx % 8] / cp[CP_AMP] if idx >= 0 else 0.0
        v_dac = quantize(v_cmd, dac_min, dac_max, dac_bits)
        row[L_V_DAC] = v_dac
        ax_, ai_ = chain_sample(
            k, v_dac, xm, xd, xax, xai, sc, ex, ei, rec, tmp,
            S, h, Phi, G0, G1, a_t, b_t, c_t, dA, dB, dC, dD, axA, axB0, axB1, axC, axD,
            aiA, aiB, aiC, aiD, gx, gi, adc_min, adc_max, adc_bits,
        )
        # the chain's record is the truth at the END of the sample: it belongs to row k+1
        if kk + 1 < n:
            for j in range(N_SIG):
                log[kk + 1, j] = rec[j]
        if not math.isfinite(xm[0]):
            return kk
        i_new = gi * ai_
        meas[0] = integrate_charge(q_m, i_m, i_new, T)
        meas[1] = i_m
        meas[2] = gx * ax_
        meas[3] = i_new
        ctrl[CT_K] = k + 1
        ctrl[CT_UPREV] = u_prev
        ctrl[CT_QHHAT] = qh_hat
        ctrl[CT_USFPREV] = us_f_prev
    return -1
