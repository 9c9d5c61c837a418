"""The diagnosis's linear solve keeps the directions its identification rows do not determine at the
parent's values (analysis/diagnose/problem.determined_solve): a pure function of the normal equations,
checked here against plain least squares on a design with two columns that cancel."""

import numpy as np

from piezorun.analysis.diagnose.problem import determined_solve

N_ID = 2000     # identification rows
SIGMA = 0.01    # noise on them [-]


def _design(seed=0):
    """Rows of an offset, a well-determined column and a pair that differs by 1e-7 on the
    identification rows but by O(1) on the others (the validation rows): (X_ident, y_ident, X_valid)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, N_ID)
    a = np.sin(2 * np.pi * 3 * t)
    s = np.cos(2 * np.pi * 7 * t)
    X = np.c_[np.ones(N_ID), s, a, a + 1e-7 * rng.standard_normal(N_ID)]
    y = 0.3 + 0.8 * s + 0.5 * a + SIGMA * rng.standard_normal(N_ID)
    tv = np.linspace(0.0, 1.0, 500)
    av = np.sin(2 * np.pi * 3 * tv)
    Xv = np.c_[np.ones(500), np.cos(2 * np.pi * 7 * tv), av, av + rng.standard_normal(500)]
    return X, y, Xv


def _normal(X, y):
    G, rhs = X.T @ X, X.T @ y
    return G, rhs, np.linalg.solve(G, rhs)


def _args(X, y):
    d = y - y.mean()
    return np.array([True, False, False, False]), float(np.abs(d).max()), float(d @ d), len(y)


def test_a_cancelling_pair_keeps_its_parents_values_and_the_model_stays_bounded():
    X, y, Xv = _design()
    G, rhs, c = _normal(X, y)
    assert np.abs(c[2:]).max() > 1e3            # least squares: the pair cancels at huge coefficients
    free, span, ss, n = _args(X, y)
    c0 = np.array([0.0, 0.0, 0.5, 0.0])       # the parent: the first of the pair alone
    out, Gs, rs = determined_solve(G, rhs, c, free, span, ss, n, c0)
    # the pair's difference (the undetermined direction) is the parent's, its sum least squares
    assert abs((out[2] - out[3]) - 0.5) < 1e-6
    assert abs((out[2] + out[3]) - 0.5) < 0.01
    assert abs(out[1] - 0.8) < 0.01 and abs(out[0] - 0.3) < 0.01
    # the fit on the identification rows is least squares' within the noise; between them it is bounded
    sse_ls, sse = np.sum((X @ c - y) ** 2), np.sum((X @ out - y) ** 2)
    assert sse <= sse_ls * (1 + 1e-3)
    assert np.abs(Xv @ out).max() < 2 * span < np.abs(Xv @ c).max() / 100
    # the stiffened equations give the same answer (the sign-constrained solve uses them)
    assert np.allclose(np.linalg.solve(Gs, rs), out, rtol=0, atol=1e-6)


def test_never_worse_than_the_parent_on_the_identification_rows():
    """Whatever the parent's coefficients, the result fits the identification rows at least as well
    (it minimises over the parent's values plus the determined directions, offsets free)."""
    X, y, _ = _design(1)
    G, rhs, c = _normal(X, y)
    free, span, ss, n = _args(X, y)
    rng = np.random.default_rng(5)
    for _ in range(20):
        c0 = rng.normal(0.0, 1.0, 4)
        out, _, _ = determined_solve(G, rhs, c, free, span, ss, n, c0)
        assert np.sum((X @ out - y) ** 2) <= np.sum((X @ c0 - y) ** 2) * (1 + 1e-12)


def test_a_determined_problem_is_plain_least_squares():
    X, y, _ = _design(2)
    X = X[:, :3]                                # without the pair's second column
    G, rhs, c = _normal(X, y)
    free, span, ss, n = _args(X, y)
    out, Gs, rs = determined_solve(G, rhs, c, free[:3], span, ss, n, np.zeros(3))
    assert out is c and Gs is G and rs is rhs
