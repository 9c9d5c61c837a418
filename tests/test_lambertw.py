"""Fast Lambert W0 (Halley) against scipy.special.lambertw on the compensator's domain."""

import numpy as np
from scipy.special import lambertw

from piezorun.control.lambertw import lambertw0, lambertw0_shift


def test_matches_scipy_on_minus_inv_e_to_zero():
    z = np.concatenate([
        np.linspace(-np.exp(-1), 0, 20001),
        -np.exp(-1) + np.logspace(-16, -1, 400),
        -np.logspace(-300, -1, 400),
    ])
    ours = np.array([lambertw0(x) for x in z])
    ref = lambertw(z, 0)
    # float(-exp(-1)) lies just below -1/e: scipy gives nan there, lambertw0 clamps to -1
    outside = ~np.isfinite(ref)
    assert np.all(ours[outside] == -1.0)
    z, ours, ref = z[~outside], ours[~outside], ref[~outside].real
    err = np.abs(ours - ref) / np.maximum(np.abs(ref), 1e-300)
    # condition number of W at z: |z W'/W| = 1/|1 + W|, unbounded at the branch point;
    # the error allowed is a few ulps times it
    cond = 1.0 + 1.0 / np.maximum(np.abs(1.0 + ref), 1e-300)
    near = z < -np.exp(-1) + 1e-12
    assert np.all(err[~near] < 4e-15 * cond[~near] + 1e-15)
    assert np.max(np.abs(ours - ref)[near]) < 5e-6
    assert np.all(ours * np.exp(ours) - z <= 1e-15 + 1e-15 * np.abs(z))


def test_branch_point_and_clamp():
    assert lambertw0(-np.exp(-1)) == -1.0
    assert lambertw0(-1.0) == -1.0   # outside the domain: clamped to the branch point
    assert lambertw0(0.0) == 0.0


def test_warm_start_converges_to_the_same_root():
    """The compensator starts Halley at the last sample's W: same result, to the same tolerance."""
    rng = np.random.default_rng(5)
    z = -rng.uniform(1e-6, np.exp(-1) - 1e-9, 5000)
    ref = lambertw(z, 0).real
    for rel in (1e-6, 1e-3, 0.05):
        start = np.clip(ref * (1 + rel * rng.standard_normal(len(z))), -1 + 1e-12, 0.0)
        ours = np.array([lambertw0(x, s) for x, s in zip(z, start)])
        cond = 1.0 + 1.0 / np.abs(1.0 + ref)
        assert np.all(np.abs(ours - ref) / np.abs(ref) < 4e-15 * cond + 1e-15)


def test_shift_matches_scipy():
    """W0(z0 e^-delta) from w0 = W0(z0), as the compensator steps (30)/(31) sample to sample."""
    w0 = -np.concatenate([np.logspace(-8, -0.05, 60), np.linspace(0.05, 0.999, 60)])
    d = np.concatenate([np.logspace(-14, -0.5, 40), -np.logspace(-14, -0.5, 40), [0.0]])
    W0, D = np.meshgrid(w0, d)
    z = W0 * np.exp(W0 - D)
    ok = z > -np.exp(-1) * (1 - 1e-15)
    W0, D, z = W0[ok], D[ok], z[ok]
    ref = lambertw(z, 0).real
    ours = np.array([lambertw0_shift(w, dd) for w, dd in zip(W0, D)])
    cond = 1.0 + 1.0 / np.abs(1.0 + ref)
    assert len(ref) > 8000
    assert np.all(np.abs(ours - ref) / np.abs(ref) < 4e-15 * cond + 1e-15)
    # the small steps of the default loop (|delta| ~ 6e-4) take the log form
    assert lambertw0_shift(-0.2, 0.0) == -0.2
