"""The board step (control/board.py) against its equations written with numpy matrices.

A prepared scenario is run for a while (so every estimator and filter holds a non-trivial state),
then one more sample of ``board_step`` is compared with the same sample computed in plain numpy:
the board's filter model (ZOH of the drive + anti-aliasing filters, its derivative C (A x + B u)),
the regressors and Table 2 in matrix form with the projections, the controllers, the ISS's position
correction and bias crossover, the reduced loop (24)+(25) integrated over the sample by the matrix
exponential of its augmented system, the board's W(s) model of the observer's position, and the
observer (20) as Phi x + Gam ((B_hat - L D_hat) u2 + L y).
"""

import numpy as np
import pytest
from scipy.linalg import expm

from piezorun.control import board as bd
from piezorun.control import observer as ob
from piezorun.control.hysteresis_compensation import compensate, qh_hat_step
from piezorun.control.iss import iss_law
from piezorun.control.rls import layout
from piezorun.daq.chain import MEAS
from piezorun.lti import discretize, lti_layout, lti_output, lti_step
from piezorun.experiments.runner import board_model, prepare
from piezorun.experiments.scenarios import TABLE4
from piezorun.lti import FOH2


def _rls(R, phi, z, dt, lam, r0):
    """Table 2 (one Euler step) in matrix form on a copy of block R."""
    L = layout(int(R[0]))
    n = int(R[0])
    th, P = R[L.span("theta")].copy(), R[L.span("P")].reshape(n, n).copy()
    m2 = 1.0 + phi @ P @ phi
    eps = (z - th @ phi) / m2
    th = th + dt * P @ phi * eps
    if np.linalg.norm(P) <= r0:
        P = P + dt * (lam * P - np.outer(P @ phi, P @ phi) / m2)
    return th, P, m2


def _box(th, R, count):
    L = layout(int(R[0]))
    lo, hi = R[L.span("lo")], R[L.span("hi")]
    out = th.copy()
    out[:count] = np.clip(th[:count], lo[:count], hi[:count])
    return out, bool(np.any(out != th))


def _hysteresis_projection(th, sc, lo_beta, hi_gamma, margin):
    """gamma/alpha >= (1 + margin) beta: beta lowered (to its bound), then gamma raised, then alpha."""
    al, be, ga = th * sc
    k = 1 + margin
    if ga >= k * al * be:
        return th, False
    be = max(ga / (k * al), lo_beta * sc[1])
    if ga < k * al * be:
        ga = min(k * al * be, hi_gamma * sc[2])
        if ga < k * al * be:
            al = ga / (k * be)
    return np.array([al, be, ga]) / sc, True


def plain_step(cfg, b: bd.Board, k: int, yc: float, dyc: float, soft: float, x_m: float, i_m: float, q_m: float):
    """One board sample in plain numpy; returns the quantities board_step leaves in its blocks."""
    cp, ct = bd.CP.unpack(b.cp), bd.CT.unpack(b.ctrl)
    est, nom = bd.E.unpack(b.est), bd.E.unpack(b.est_nom)
    fl = {f: int(b.flags[getattr(bd.FLAGS, f)]) for f in bd.FLAGS._fields}
    T = cp["T"]
    a_h, b_h, c_h = est["alpha"], (est["gamma"] - est["alpha"] * est["beta"]) / est["alpha"], est["gamma"] / est["alpha"]
    kq, b0 = est["kq"], est["b0bar"]
    j = k - 1 - fl["delay"] - fl["d_board"]
    u_app = ct["u"][j % bd.RING] if j >= 0 else 0.0
    us_app = ct["u_star"][j % bd.RING] if j >= 0 else 0.0
    # the board's filter model: ZOH of drive + anti-aliasing, state in the BF block
    sys = board_model(cfg)
    D = discretize(sys, T, "zoh")
    n = sys.order

    def state(field):
        L = lti_layout(b.BF, int(b.BF[field]))
        return b.BF[L[5]:L[5] + n]

    xs = D.Ad @ state(bd.BF.o_us) + D.B0 * us_app
    us_f = D.C @ xs + D.D * us_app
    dus_f = sys.C @ (sys.A @ xs + sys.B * us_app)
    xu = D.Ad @ state(bd.BF.o_u) + D.B0 * u_app
    u_f = D.C @ xu + D.D * u_app if fl["use_iss"] else u_app
    i_corr = i_m - cp["ib0"]
    q_corr = q_m - (cp["qb0"] + cp["ib0"] * k * T)
    # W(s) q, FOH of the nominal mechanics
    W = FOH2.unpack(b.WM[bd.WS.span("q")])
    xw = (W["Phi"].reshape(2, 2) @ [W["x1"], W["x2"]] + W["G0"] * b.red[bd.RED.q_prev]
          + W["G1"] * (q_corr - b.red[bd.RED.q_prev]))
    res = {}
    if fl["identify"]:
        dt, lam, r0 = cp["rate"] * T, cp["lam"], cp["r0"]
        adu = abs(dus_f)
        phi_h = np.array([-q_corr * adu * nom["alpha"], dus_f * nom["beta"], adu * us_f * nom["gamma"]]) / cp["zs_i"]
        th_h, P_h, m2h = _rls(b.Rh, phi_h, i_corr / cp["zs_i"], dt, lam, r0)
        th_h, hit = _box(th_h, b.Rh, 3)
        L3 = layout(3)
        th_h, hit2 = _hysteresis_projection(th_h, b.Rh[L3.span("scale")], b.Rh[L3.lo + 1], b.Rh[L3.hi + 2], cp["margin"])
        phi_k = np.array([us_f * nom["kq"], nom["q0"]]) / cp["zs_q"]
        th_k, P_k, m2k = _rls(b.Rk, phi_k, q_corr / cp["zs_q"], dt, lam, r0)
        th_k, hit3 = _box(th_k, b.Rk, 1)
        phi_b = np.array([xw[0] * nom["b0bar"] / cp["zs_x"], 1.0])
        th_b, P_b, m2b = _rls(b.Rb, phi_b, (x_m - cp["xb0"]) / cp["zs_x"], dt, lam, r0)
        th_b, hit4 = _box(th_b, b.Rb, 1)
        bmin = cp["varsigma"] * cp["a0p"] / (th_k[0] * nom["kq"])
        if th_b[0] * nom["b0bar"] < bmin:
            th_b[0] = bmin / nom["b0bar"]
        res.update(P_h=P_h, P_k=P_k, P_b=P_b, m2_hyst=m2h, m2_kq=m2k, m2_b0bar=m2b)
        est = {"alpha": th_h[0] * nom["alpha"], "beta": th_h[1] * nom["beta"], "gamma": th_h[2] * nom["gamma"],
               "kq": th_k[0] * nom["kq"], "q0": th_k[1] * nom["q0"], "b0bar": th_b[0] * nom["b0bar"]}
    g = b0 * kq / cp["a0bar"]
    q0 = 0.0 if fl["use_hc"] else est["q0"] * soft
    xh = b.O[ob.OB.span("xh")]
    red = bd.RED.unpack(b.red)
    Wm = FOH2.unpack(b.WM[bd.WS.span("model")])
    if fl["use_iss"]:
        a0p, vs = cp["a0p"], cp["varsigma"]
        beta_iss = b0 * kq / a0p
        bh = max(beta_iss, vs)
        # the observer's position below f_c: bias crossover f_b, then the correction e
        b_slow = red["b_slow"] + (1 - red["phi_b"]) * (xh[ob.XH.x1b] - red["b_slow"])
        x_pos = xh[ob.XH.x1] + xh[ob.XH.x1b] - b_slow
        e = red["e"] + (1 - red["phi_c"]) * (x_pos - b0 * Wm["x1"] - red["e"])
        res.update(b_slow=b_slow, e=e)
        # (25) at t: u = r - k z1, r = (a0' x + y_r')/beta_hat, k = (c1 + s1)/varsigma
        x = red["x1"]
        xd = b0 / cp["a0bar"] * red["d_lp"]
        r = (a0p * x + dyc) / bh
        k_g = (cp["c1"] + cp["kappa1"] * (x * x + r * r)) / vs
        u = r - k_g * (x + e - yc)
        dx = -a0p * (x - xd) + beta_iss * u
        _, du, _, _ = iss_law.py_func(x, dx, yc, dyc, a0p, bh, vs, cp["c1"], cp["kappa1"], e)
        # the model x' = -a0' (x - xd) + beta u with u of (25) (y_r a ramp, s1 frozen) on (x, 1, t)
        bk = beta_iss * k_g
        A = np.array([[-a0p + beta_iss * a0p / bh - bk, a0p * xd + beta_iss * dyc / bh - bk * (e - yc), bk * dyc],
                      [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        res["x_red"] = (expm(A * T) @ [x, 1.0, 0.0])[0]
        u -= q0 / kq
    elif fl["use_hc"]:
        u, du = yc / g, dyc / g
    else:
        u, du = (yc - b0 / cp["a0bar"] * q0) / g, dyc / g
    if fl["use_hc"]:
        qh = qh_hat_step.py_func(ct["qh_hat"], ct["u_prev"], u, du, a_h, b_h, c_h, kq)
        u_star, _ = compensate.py_func(u, du, qh, a_h, b_h, c_h, kq)
    else:
        u_star = u
    res.update(u=u, u_star=u_star, est=est)
    if fl["use_iss"]:
        d_hat = c_h * us_f + xh[ob.XH.qh] - (kq * u_f + q0)
        d_lp = red["d_lp"] + (1 - red["phi_d"]) * (d_hat - red["d_lp"])
        # the board's model of the observer's position: W(s) of the model charge, held over the sample
        q_al = kq * u_f + q0 + d_lp
        res["d_lp"] = d_lp
        res["wm_model"] = Wm["Phi"].reshape(2, 2) @ [Wm["x1"], Wm["x2"]] + Wm["G0"] * q_al
    # observer (20) in matrix form
    K = b.O[ob.OB.span("K")].reshape(6, 2)
    Phi_o, Gam = b.O[ob.OB.span("Phi")].reshape(6, 6), b.O[ob.OB.span("Gam")].reshape(6, 6)
    Lg = K + ob.t_matrix(b0, cp["b0_chk"], a_h, abs(dus_f), cp["a_chk"], cp["du_chk"])
    u2 = np.array([us_f, dus_f])
    v = (ob.b_matrix(b0, b_h, c_h) - Lg @ ob.d_matrix(c_h)) @ u2 + Lg @ np.array([x_m, q_m])
    res["xh"] = Phi_o @ xh + Gam @ v
    return res


def _prepared(cfg, name, samples=3000):
    s = next(s for s in TABLE4 if s.name == name)
    loop = prepare(cfg, s)
    assert loop.advance(samples) < 0
    return loop


@pytest.mark.parametrize("name", ["ff", "ff_hc", "iss", "iss_hc"])
def test_board_step_is_its_equations_in_matrix_form(cfg, name):
    loop = _prepared(cfg, name)
    b = loop.board
    a = loop.args
    k = bd.samples_done(b)
    m = a["meas"]
    inputs = (k, a["yc"][k], a["dyc"][k], a["soft"][k], m[MEAS.x], m[MEAS.i], m[MEAS.q])
    want = plain_step(cfg, bd.Board(*(x.copy() for x in b)), *inputs)
    # the sample through the closed loop (its board_step, compiled once for the whole suite): after the
    # board's step the loop only reads the board (the command, the charge's constants)
    assert loop.advance(1) < 0
    out = bd.OUT.unpack(b.out)
    rel = dict(rel=1e-12)
    assert out["u"] == pytest.approx(want["u"], **rel)
    assert out["u_star"] == pytest.approx(want["u_star"], **rel)
    for f, v in want["est"].items():
        assert b.est[getattr(bd.E, f)] == pytest.approx(v, **rel), f
    np.testing.assert_allclose(b.O[ob.OB.span("xh")], want["xh"], rtol=1e-12, atol=1e-12 * np.abs(want["xh"]).max())
    if "x_red" in want:
        assert b.red[bd.RED.x1] == pytest.approx(want["x_red"], rel=1e-10)   # expm vs the closed form
        for f in ("e", "b_slow", "d_lp"):
            assert b.red[getattr(bd.RED, f)] == pytest.approx(want[f], **rel), f
        m = bd.WS.model
        np.testing.assert_allclose(b.WM[[m + FOH2.x1, m + FOH2.x2]], want["wm_model"], rtol=1e-12)
    for blk, P, m2 in ((b.Rh, "P_h", "m2_hyst"), (b.Rk, "P_k", "m2_kq"), (b.Rb, "P_b", "m2_b0bar")):
        L = layout(int(blk[0]))
        np.testing.assert_allclose(blk[L.span("P")], want[P].ravel(), rtol=1e-12, atol=1e-12 * np.abs(want[P]).max())
        assert out[m2] == pytest.approx(want[m2], **rel)
    # the command for the DAC: u* now (no prefilter), read back after the computation delay
    K = bd.board_constants(b)
    assert b.ctrl[bd.CT.cmd + k % bd.RING] == out["u_star"]
    assert bd.board_command(b, K, k + cfg.experiment.computation_delay) == pytest.approx(out["u_star"] / cfg.amplifier.gain)


def test_board_derivative_is_c_times_ax_plus_bu(cfg):
    """The derivative of the board's filtered voltage: C (A x + B u) of the continuous model."""
    sys = board_model(cfg)
    T = 1 / cfg.daq.sample_rate_hz
    F = bd.pack_board_filter(sys, T)
    L = lti_layout(F, int(F[bd.BF.o_us]))
    x = np.random.default_rng(1).standard_normal(sys.order)
    F[L[5]:L[5] + sys.order] = x
    assert bd.board_derivative(F, L, int(F[bd.BF.o_d]), int(F[bd.BF.o_rng]), 0.3) == pytest.approx(
        sys.C @ (sys.A @ x + sys.B * 0.3), rel=1e-12)


@pytest.mark.parametrize("both", [True, False])
def test_board_filter_step_is_the_dense_step_to_the_bit(cfg, both):
    """Both board filters in one pass over A's nonzero entries: lti.lti_step's and lti_output's values
    exactly (the discretised series of filters is block-triangular: the skipped products are 0)."""
    sys = board_model(cfg)
    T = 1 / cfg.daq.sample_rate_hz
    F = bd.pack_board_filter(sys, T)
    Ls, Lu = lti_layout(F, int(F[bd.BF.o_us])), lti_layout(F, int(F[bd.BF.o_u]))
    R = int(F[bd.BF.o_rng])
    n = sys.order
    assert sum(int(F[R + 2 * i + 1] - F[R + 2 * i]) for i in range(n)) < n * n   # some products are skipped
    rng = np.random.default_rng(2)
    F[Ls[5]:Ls[5] + n], F[Lu[5]:Lu[5] + n] = rng.standard_normal(n), rng.standard_normal(n)
    G = F.copy()
    for us, u in rng.standard_normal((20, 2)) * 3:
        bd.board_filter_step(F, Ls, Lu, R, us, u, both)
        lti_step(G, Ls, us, us)
        if both:
            lti_step(G, Lu, u, u)
        assert np.array_equal(F, G)
        for L, v in ((Ls, us), (Lu, u)):
            assert bd.board_output(F, L, R, v) == lti_output(G, L, v)


def test_divergence_commits_nothing(cfg):
    """A u* beyond the physical range (here from a K_q estimate near zero) stops the step before
    the rings move."""
    loop = _prepared(cfg, "ff", samples=100)
    b = loop.board
    b.est[bd.E.kq] = 1e-30
    ctrl = b.ctrl.copy()
    k = bd.samples_done(b)
    assert loop.advance(1) == k   # the closed loop's board_step refused the sample
    np.testing.assert_array_equal(b.ctrl, ctrl)
    assert abs(b.out[bd.OUT.u_star]) >= bd.DIVERGED_VOLTS


def test_board_reads_no_truth():
    """The board's module imports nothing of the simulated hardware or the truth plant's state."""
    import inspect

    src = inspect.getsource(bd)
    assert "daq.chain" not in src and "truth_effects" not in src and "experiments" not in src


def test_design_is_keyword_only():
    with pytest.raises(TypeError):
        bd.BoardDesign(1.0)   # the design's fields are keyword-only


def test_board_charge_is_the_trapezoid_over_the_sampling_gain(cfg):
    """The board's charge increment: the trapezoid of the measured current, its part above the quiet
    segment's bias divided by the sampling gain of the filtered pulses (control/charge.py)."""
    from piezorun.control.charge import sampling_gain

    loop = _prepared(cfg, "ff", samples=10)
    b = loop.board
    K = bd.board_constants(b)
    T, ib = b.cp[bd.CP.T], b.cp[bd.CP.ib0]
    sys = board_model(cfg)
    g = sampling_gain(sys.A, sys.B, sys.C, T)
    assert b.cp[bd.CP.inv_qgain] == pytest.approx(1 / g, rel=1e-15)
    i0, i1 = 3e-6, -1e-6
    want = (0.5 * T * (i0 + i1) - ib * T) / g + ib * T
    assert bd.board_charge(b, K, i0, i1) == pytest.approx(want, rel=1e-12)
