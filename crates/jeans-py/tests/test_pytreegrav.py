"""jeans.pytreegrav: a port of pytreegrav's own test cases (tests/tree_test.py,
test_plummer.py, test_nonunique_positions.py; the same checks and thresholds, written
afresh, at N = 1e4 where pytreegrav takes 3e4-4e4 so that the brute-force references stay
cheap), then the softening convention and the signatures.

Where pytreegrav's tree marks a known defect (a distinct particle on top of the target is
dropped from its potential: an xfail there), Jeans's answer is checked to be right.
"""

import warnings

import numpy as np
import pytest

from jeans.pytreegrav import H_PER_EPS, Accel, AccelTarget, Potential, PotentialTarget


def rms_rel(a, ref):
    axis = -1 if a.ndim > 1 else 0
    return np.sqrt(np.mean(np.sum((a - ref) ** 2, axis=axis))) / np.sqrt(
        np.mean(np.sum(ref**2, axis=axis))
    )


def plummer(n, seed=42):
    """pytreegrav's sampler: radius from the inverse mass profile, isotropic directions."""
    rng = np.random.default_rng(seed)
    u = rng.random(n)
    r = np.sqrt(u ** (2.0 / 3) * (1 + u ** (2.0 / 3) + u ** (4.0 / 3)) / (1 - u**2))
    d = rng.normal(size=(n, 3))
    pos = d * (r / np.linalg.norm(d, axis=1))[:, None]
    return pos, np.full(n, 1.0 / n), r


# ------------------------------------------------------------ tree_test.py


def test_uniform_cube_tree_vs_bruteforce():
    rng = np.random.default_rng(42)
    n = 10**4
    x = rng.random((n, 3))
    m = np.ones(n) / n
    h = np.repeat(0.01, n)
    a_tree = Accel(x, m, h, method="tree", parallel=True)
    a_bf = Accel(x, m, h, method="bruteforce", parallel=True)
    phi_tree = Potential(x, m, h, method="tree", parallel=True)
    phi_bf = Potential(x, m, h, method="bruteforce", parallel=True)
    acc_error = np.sqrt(np.mean(np.sum((a_tree - a_bf) ** 2, axis=1)))
    phi_error = np.std(phi_tree - phi_bf)
    assert acc_error < 0.02 and phi_error < 0.02
    # Jeans's FMM at pytreegrav's default theta is far inside pytreegrav's bound.
    assert acc_error < 2e-3 * np.sqrt(np.mean(np.sum(a_bf**2, axis=1)))


# ------------------------------------------------------------ test_plummer.py


@pytest.fixture(scope="module")
def plummer_bf():
    pos, m, r = plummer(10**4)
    h = np.zeros_like(m)
    return pos, m, r, h, Accel(pos, m, h, method="bruteforce", parallel=True), Potential(
        pos, m, h, method="bruteforce", parallel=True
    )


@pytest.mark.parametrize("quadrupole", [False, True])
def test_plummer_vs_bruteforce(plummer_bf, quadrupole):
    pos, m, r, h, a_bf, phi_bf = plummer_bf
    a_tree = Accel(pos, m, h, method="tree", parallel=True, quadrupole=quadrupole)
    phi_tree = Potential(pos, m, h, method="tree", parallel=True, quadrupole=quadrupole)
    assert rms_rel(a_tree, a_bf) < 0.02
    assert np.std(phi_tree - phi_bf) / np.std(phi_bf) < 0.02


def test_plummer_vs_analytic(plummer_bf):
    pos, m, r, h, _, _ = plummer_bf
    phi_tree = Potential(pos, m, h, method="tree", parallel=True)
    a_tree = Accel(pos, m, h, method="tree", parallel=True)
    band = (r > 0.2) & (r < 2.0)
    phi_exact = -((1 + r**2) ** -0.5)
    assert abs(np.median(phi_tree[band] / phi_exact[band]) - 1) < 0.03
    g_radial = -np.sum(a_tree * pos, axis=1) / r
    g_exact = r / (1 + r**2) ** 1.5
    assert abs(np.median(g_radial[band] / g_exact[band]) - 1) < 0.05


@pytest.mark.parametrize("theta", [0.3, 0.5, 0.7, 0.9])
def test_plummer_accuracy_at_each_theta(plummer_bf, theta):
    """In place of pytreegrav's group-size variants: every opening angle it documents."""
    pos, m, r, h, a_bf, _ = plummer_bf
    assert rms_rel(Accel(pos, m, h, theta=theta, parallel=True), a_bf) < 0.02


# ------------------------------------------------------------ test_nonunique_positions.py

N_BASE, N_DUP, SOFT = 2000, 200, 0.02


def duplicated(softening):
    rng = np.random.default_rng(3)
    base = rng.random((N_BASE, 3))
    x = np.vstack([base, base[:N_DUP]])
    m = np.repeat(1.0 / len(x), len(x))
    h = np.repeat(softening, len(x))
    is_dup = np.zeros(len(x), bool)
    is_dup[:N_DUP] = is_dup[N_BASE:] = True
    return x, m, h, is_dup


def test_softened_accel_with_duplicates_matches_bruteforce():
    x, m, h, _ = duplicated(SOFT)
    a_tree = Accel(x, m, h, method="tree", parallel=True)
    a_bf = Accel(x, m, h, method="bruteforce", parallel=True)
    assert np.all(np.isfinite(a_tree)) and rms_rel(a_tree, a_bf) < 0.02


def test_softened_potential_with_duplicates_matches_bruteforce():
    """pytreegrav's xfail(strict): its tree drops the coincident partner. Jeans keeps it."""
    x, m, h, is_dup = duplicated(SOFT)
    p_tree = Potential(x, m, h, method="tree", parallel=True)
    p_bf = Potential(x, m, h, method="bruteforce", parallel=True)
    assert np.std(p_tree - p_bf) / np.std(p_bf) < 0.02
    # ...and the partner's softened potential, -2.8 m / h, is in both (no offset left).
    self_pair = m[0] * H_PER_EPS / SOFT
    assert abs(np.mean((p_tree - p_bf)[is_dup])) < 0.02 * self_pair


def test_unsoftened_duplicates_stay_finite():
    """Brute force skips coincident unsoftened pairs; in Jeans the tree does too."""
    x, m, h, _ = duplicated(0.0)
    for method in ("bruteforce", "tree"):
        a = Accel(x, m, h, method=method, parallel=True)
        p = Potential(x, m, h, method=method, parallel=True)
        assert np.all(np.isfinite(a)) and np.all(np.isfinite(p))
        assert np.abs(a).max() < 1e3


def test_duplicates_at_the_origin():
    x = np.array([[0.0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    m, h = np.repeat(0.2, 5), np.repeat(0.1, 5)
    for method in ("bruteforce", "tree"):
        a = Accel(x, m, h, method=method)
        assert np.all(np.isfinite(a)) and np.allclose(a[0], a[1])


def test_lattice_positions_do_not_warn():
    g = np.arange(20) * 1.0
    x = np.ascontiguousarray(np.stack(np.meshgrid(g, g, g), -1).reshape(-1, 3))
    m = np.repeat(1.0 / len(x), len(x))
    h = np.repeat(0.1, len(x))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        a = Accel(x, m, h)
    centre = np.all(x == 10.0, axis=1)  # the lattice is symmetric about (9.5, 9.5, 9.5)
    assert np.all(np.isfinite(a)) and np.all(a[centre] < 0)


# ------------------------------------------------------------ softening and signatures


def m4_potential(r, h):
    """pytreegrav's M4 softened potential per unit G m (support h), from its docs' formula."""
    q = r / h
    if q <= 0.5:
        return (-2.8 + q * q * (16.0 / 3.0 + q * q * (6.4 * q - 9.6))) / h
    if q <= 1.0:
        return (-3.2 + 1.0 / (15.0 * q) + q * q * (32.0 / 3.0 + q * (-16.0 + q * (9.6 - 32.0 / 15.0 * q)))) / h
    return -1.0 / r


def test_softening_is_the_support_radius():
    # Coincident pair: the central depth -2.8 G m / h of pytreegrav's M4, exactly.
    x = np.zeros((2, 3))
    m = np.array([1.0, 2.0])
    h = np.array([0.5, 0.5])
    assert np.allclose(Potential(x, m, h), [-2.8 * 2 / 0.5, -2.8 * 1 / 0.5], rtol=1e-14)
    assert m4_potential(0.0, 0.5) == pytest.approx(-2.8 / 0.5)
    # Beyond 1.07 h (Jeans's support 3 eps = 3 h / 2.8) both are Newtonian.
    for r in (0.54, 0.8, 3.0):
        x = np.array([[0.0, 0, 0], [r, 0, 0]])
        assert Potential(x, m, h)[0] == pytest.approx(m4_potential(r, 0.5) * 2, rel=1e-14)
        assert Accel(x, m, h)[0, 0] == pytest.approx(2.0 / r**2, rel=1e-14)
    # Inside, the two kernels differ by a few per cent in the potential.
    x = np.array([[0.0, 0, 0], [0.25, 0, 0]])
    assert Potential(x, m, h)[0] == pytest.approx(m4_potential(0.25, 0.5) * 2, rel=0.05)


def test_target_functions_match_the_self_functions():
    pos, m, _ = plummer(3000, seed=1)
    h = np.full(3000, 0.05)
    targets = np.array([[0.1, 0.2, 0.3], [2.0, -1.0, 0.5], [0.0, 0.0, 0.0]])
    for method in ("bruteforce", "tree"):
        a_t = AccelTarget(targets, pos, m, softening_source=h, method=method, parallel=True)
        p_t = PotentialTarget(targets, pos, m, softening_source=h, method=method)
        # The same points as massless members of the set, through the self functions.
        allpos, allm, allh = np.vstack([pos, targets]), np.r_[m, 0, 0, 0], np.r_[h, 0, 0, 0]
        a_s = Accel(allpos, allm, allh, method="bruteforce")[-3:]
        p_s = Potential(allpos, allm, allh, method="bruteforce")[-3:]
        tol = 1e-12 if method == "bruteforce" else 2e-3
        assert np.allclose(a_t, a_s, rtol=tol, atol=tol * np.abs(a_s).max())
        assert np.allclose(p_t, p_s, rtol=tol)
        assert a_t.shape == (3, 3) and p_t.shape == (3,)


def test_return_tree_and_defaults():
    pos, m, _ = plummer(2000, seed=2)
    a, tree = Accel(pos, m, return_tree=True)
    assert tree is None and a.shape == (2000, 3)
    p, tree = Potential(pos, m, return_tree=True)
    assert tree is None and p.shape == (2000,)
    # softening=None is 0; adaptive is the tree above 1000 particles, brute force below
    assert np.allclose(Accel(pos, m), Accel(pos, m, np.zeros(2000), method="tree"), rtol=0, atol=0)
    small = pos[:500], m[:500]
    assert np.array_equal(Accel(*small), Accel(*small, method="bruteforce"))
    assert np.array_equal(Accel(pos, m, G=2.0), 2.0 * Accel(pos, m))
    # parallel or not: the same bits
    assert np.array_equal(Accel(pos, m, parallel=True), Accel(pos, m, parallel=False))
