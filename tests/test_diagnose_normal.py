"""The numeric core of the diagnosis' linear solve (analysis/diagnose/problem.py): the normal equations
assembled from the design's blocks, their products kept while the blocks are cached, and the one-pass
identification rows and column peaks."""

import numpy as np

from piezorun.analysis.diagnose.problem import _rows_and_peaks
from piezorun.analysis.model import Drive, charge_columns, drive_path
from piezorun.analysis.measured import read_run, write_csv

from .test_diagnose_free_start import _triangle_record


def test_rows_and_peaks_are_numpys_numbers():
    """A[idx] and max(max, -min) per column over the identification rows and (0 included) over the
    validation rows, bit for bit, NaN propagated."""
    rng = np.random.default_rng(0)
    A = rng.standard_normal((3000, 5))
    A[:, 3] = 0.0
    A[1500:, 4] = -1e-20
    A[17, 2] = np.nan
    mask = (np.arange(3000) // 50) % 2 == 0
    R, peak, v_max = _rows_and_peaks(A, np.flatnonzero(mask), np.flatnonzero(~mask))
    R0, V0 = A[mask], A[~mask]
    assert np.array_equal(R, R0, equal_nan=True)
    assert np.array_equal(peak, np.maximum(R0.max(axis=0), -R0.min(axis=0)), equal_nan=True)
    assert np.array_equal(v_max, np.maximum(V0.max(axis=0, initial=0.0), -V0.min(axis=0, initial=0.0)))
    assert np.isnan(peak[2]) and not np.isnan(v_max[2])


def test_normal_equations_from_cached_blocks_are_the_least_squares_and_never_stale(tmp_path):
    """The coefficients from the blocks' products equal least squares on the joined design; after one
    block is replaced (a search step), the products of the unchanged blocks are reused and the result is
    that of the new design."""
    from piezorun.analysis.diagnose.pipeline import _problem

    t, u, x = _triangle_record(cut_s=0.0, seconds=0.2)
    path = tmp_path / "rest.csv"
    write_csv(path, {"t": t, "u": u, "x": x})
    pb, _, _ = _problem((read_run(path),), 1 / (t[1] - t[0]), 4)
    n = len(t)
    rng = np.random.default_rng(3)
    big = pb.cached("test_big", lambda: rng.standard_normal((n, 20)))     # wide: its products in one
    mid = pb.cached("test_mid", lambda: rng.standard_normal((n, 5)))
    ones = pb.cached("test_ones", lambda: np.ones((n, 1)))
    names = [f"c{j}" for j in range(28)]

    def check(step):
        blocks = [(step, 0, 2), (big, 0, 20), (mid, 0, 5), (ones, 0, 1)]
        coef, rows, _ = pb._coef_ident((), blocks, None, names)
        X = np.concatenate([A[:, j0:j1] for A, j0, j1 in blocks], axis=1)[pb.ident]
        ref = np.linalg.lstsq(X, pb.x[pb.ident], rcond=None)[0]
        np.testing.assert_allclose(coef, ref, rtol=1e-8, atol=1e-12 * np.abs(ref).max())
        assert np.array_equal(np.concatenate([r[:, j0:j1] for r, j0, j1 in rows], axis=1), X)

    check(pb.cached("test_step", lambda: np.c_[np.sin(np.arange(n) / 9.0), np.arange(n) / n]))
    # the products that do not involve the step: the wide block with itself, the narrow ones pairwise
    kept = {k: v[1] for k, v in pb._gram.items() if not any(x is pb._cache.get("test_step") for x in v[0])}
    assert any(k[0][0][0] == id(big) and k[1] is not None and k[1][0][0] == id(big) for k in kept)
    check(pb.cached("test_step2", lambda: np.c_[np.cos(np.arange(n) / 5.0), (np.arange(n) / n) ** 2]))
    assert all(pb._gram[k][1] is v for k, v in kept.items())    # reused, not recomputed


def test_the_charge_at_the_samples_is_the_fine_grid_charge_sampled():
    """The current's screen reads the charge at the samples (charge_columns' ``every``): the fine-grid columns
    sampled, bit for bit, for a linear and a held drive through an amplifier."""
    rng = np.random.default_rng(4)
    u = np.cumsum(rng.standard_normal(3001))
    for drive in (Drive(), Drive(delay=1, bandwidth_hz=700.0, shift=2, hold=True)):
        uf, var = drive_path(u, 1e-4, 4, drive)
        assert np.array_equal(charge_columns(uf, var, 0.03, every=4), charge_columns(uf, var, 0.03)[::4])
