"""jeans.pytreegrav: a port of pytreegrav's own test cases (pytreegrav 1.5.0, its tests/
folder: tree_test.py, test_plummer.py, test_nonunique_positions.py, test_quadrupole.py,
test_target_self_potential.py, test_tree_quadrupole_mismatch.py, test_bruteforce_symmetric.py,
test_tree_reuse_and_ordering.py, test_field.py; the same checks and thresholds, written
afresh, at N = 1e4 where pytreegrav takes 3e4-4e4 so that the brute-force references stay
cheap), then the softening convention and the signatures.

Every case that goes through Accel, Potential, AccelTarget or PotentialTarget is here. Left
out, as they test what jeans.pytreegrav does not have: the Octree and its builds
(ConstructTree, node moments, radix and dynamic builds, subtree walks, Morton order, the
coincident-point warnings of the build), a supplied ``tree=`` (refused with a TypeError),
numba's kernels and thread settings, ColumnDensity, TidalTensor, Field, the correlation
functions and CUDA. Where pytreegrav's tree marks a known defect (a distinct particle on
top of the target is dropped from its potential: an xfail there), Jeans's answer is checked
to be right.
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
    """Every opening angle pytreegrav documents."""
    pos, m, r, h, a_bf, _ = plummer_bf
    assert rms_rel(Accel(pos, m, h, theta=theta, parallel=True), a_bf) < 0.02


def test_plummer_group_size_consistency(plummer_bf):
    """group_size 1, 8, 16 all accurate (here it has no effect: the same bits)."""
    pos, m, r, h, a_bf, _ = plummer_bf
    first = None
    for gs in (1, 8, 16):
        a = Accel(pos, m, h, method="tree", parallel=True, group_size=gs)
        assert rms_rel(a, a_bf) < 0.02
        first = a if first is None else first
        assert np.array_equal(a, first)


# ------------------------------------------------------------ test_quadrupole.py


@pytest.mark.parametrize("theta", [0.4, 0.7])
def test_higher_order_beats_lower_order(theta):
    """pytreegrav: the quadrupole walk beats the monopole one at fixed theta. Here
    ``quadrupole`` has no effect (the expansion is of order 5), so the same property is
    checked of the expansion order: order 2 (quadrupole) beats order 1 (monopole), and the
    default beats both; quadrupole=True and False give the same bits."""
    pos, m, _ = plummer(10**4)
    h = np.zeros(len(m))
    a_exact = Accel(pos, m, h, method="bruteforce", parallel=True)
    phi_exact = Potential(pos, m, h, method="bruteforce", parallel=True)

    def rms(a):
        return np.sqrt(np.mean(np.sum((a - a_exact) ** 2, axis=-1)))

    kw = dict(method="tree", parallel=True, theta=theta)
    a1, a2, a5 = (Accel(pos, m, h, order=p, **kw) for p in (1, 2, 5))
    assert rms(a5) < rms(a2) < rms(a1)
    p1, p2 = (Potential(pos, m, h, order=p, **kw) for p in (1, 2))
    assert np.std(p2 - phi_exact) < np.std(p1 - phi_exact)
    assert np.array_equal(Accel(pos, m, h, quadrupole=True, **kw), a5)
    assert np.array_equal(Potential(pos, m, h, quadrupole=True, **kw),
                          Potential(pos, m, h, quadrupole=False, **kw))


# ------------------------------------------------------------ test_target_self_potential.py


def self_data(n=400, seed=11):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)), rng.random(n) / n, np.repeat(0.1, n)


def test_target_bruteforce_matches_tree_on_coincident_points():
    x, m, h = self_data()
    xt, ht = x[:16].copy(), h[:16].copy()
    bf = PotentialTarget(xt, x, m, ht, h, method="bruteforce")
    tr = PotentialTarget(xt, x, m, ht, h, method="tree", theta=0.1)
    assert np.allclose(bf, tr, rtol=2e-3)


def test_adaptive_threshold_does_not_change_the_answer():
    x, m, h = self_data(n=4000)
    below = PotentialTarget(x[:200], x, m, h[:200], h, theta=0.1)  # 8e5 pairs: brute force
    above = PotentialTarget(x[:400], x, m, h[:400], h, theta=0.1)  # 1.6e6: the tree
    assert np.allclose(below[:200], above[:200], rtol=2e-3)


def test_potential_target_reproduces_potential():
    """PotentialTarget(x, x, ...) is the self-potential: the coincident source is the
    target itself."""
    x, m, h = self_data()
    ref = Potential(x, m, h, method="bruteforce")
    assert np.allclose(PotentialTarget(x, x, m, h, h, method="bruteforce"), ref, rtol=1e-12)
    assert np.allclose(PotentialTarget(x, x, m, h, h, method="tree", theta=0.1), ref, rtol=2e-3)
    # ...while a coincident source does not change the force at all.
    assert np.allclose(AccelTarget(x, x, m, h, h, method="bruteforce"),
                       Accel(x, m, h, method="bruteforce"), rtol=1e-12, atol=1e-15)


# ------------------------------------------------------------ test_tree_quadrupole_mismatch.py


def test_every_entry_point_honours_quadrupole_and_refuses_a_tree():
    """pytreegrav: a quadrupole walk of a monopole tree raises, of a quadrupole tree (or
    its own) works. Here there is no tree to pass (TypeError naming it); with the tree
    built inside, quadrupole=True works at all four entry points."""
    rng = np.random.default_rng(7)
    x, m, h = rng.normal(size=(500, 3)), rng.random(500) / 500, np.repeat(0.05, 500)
    xt, ht = x[:50], h[:50]
    kw = dict(quadrupole=True, method="tree")
    assert np.all(np.isfinite(Potential(x, m, h, **kw)))
    assert np.all(np.isfinite(Accel(x, m, h, **kw)))
    assert np.all(np.isfinite(PotentialTarget(xt, x, m, ht, h, **kw)))
    assert np.all(np.isfinite(AccelTarget(xt, x, m, ht, h, **kw)))
    for call in (lambda: Potential(x, m, h, tree=object(), **kw),
                 lambda: Accel(x, m, h, tree=object(), **kw),
                 lambda: PotentialTarget(xt, None, None, ht, tree=object(), **kw),
                 lambda: AccelTarget(xt, None, None, ht, tree=object(), **kw)):
        with pytest.raises(TypeError, match="does not reuse trees"):
            call()


# ------------------------------------------------------------ test_bruteforce_symmetric.py


def random_particles(n, softened, seed=42):
    rng = np.random.default_rng(seed)
    x = rng.random((n, 3))
    m = rng.random(n) / n
    h = rng.random(n) * 0.05 if softened else np.zeros(n)
    return x, m, h


def max_rel(a, ref):
    scale = np.max(np.abs(ref))
    return np.max(np.abs(a - ref)) / scale if scale > 0 else np.max(np.abs(a - ref))


@pytest.mark.parametrize("n", [1, 2, 3, 17, 64, 65, 200, 1000])
@pytest.mark.parametrize("softened", [False, True])
def test_bruteforce_matches_the_serial_pair_sum(n, softened):
    """pytreegrav checks its parallel brute force against its serial one to 1e-12; here
    both thread counts against an independent numpy pair sum with the same kernel
    (tests/reference.py: Wendland C2, eps = h / 2.8, a pair the mean of its kernels)."""
    from reference import direct_gravity

    x, m, h = random_particles(n, softened)
    acc_ref, pot_ref = direct_gravity(x, m, h / H_PER_EPS)
    for parallel in (False, True):
        a = Accel(x, m, h, method="bruteforce", parallel=parallel)
        p = Potential(x, m, h, method="bruteforce", parallel=parallel)
        assert max_rel(p, pot_ref) < 1e-12 and max_rel(a, acc_ref) < 1e-12


def test_bruteforce_thread_count_independence():
    x, m, h = random_particles(500, softened=True)
    for f in (Accel, Potential):
        assert np.array_equal(f(x, m, h, method="bruteforce", parallel=False),
                              f(x, m, h, method="bruteforce", parallel=True))


def test_bruteforce_momentum_conservation():
    x, m, h = random_particles(500, softened=True)
    a = Accel(x, m, h, method="bruteforce", parallel=True)
    net = np.abs((m[:, None] * a).sum(axis=0)).max()
    assert net < 1e-14 * np.abs(m[:, None] * a).sum()


def test_bruteforce_coincident_particles():
    """Overlapping unsoftened particles exert nothing on each other: zero, not NaN."""
    x, m, h = np.zeros((4, 3)), np.ones(4), np.zeros(4)
    for method in ("bruteforce", "tree"):
        assert np.array_equal(Potential(x, m, h, method=method), np.zeros(4))
        assert np.array_equal(Accel(x, m, h, method=method), np.zeros((4, 3)))


def test_G_scaling():
    x, m, h = random_particles(200, softened=True)
    for method in ("bruteforce", "tree"):
        assert max_rel(Potential(x, m, h, 3.0, method=method), 3.0 * Potential(x, m, h, method=method)) < 1e-12
        assert max_rel(Accel(x, m, h, 3.0, method=method), 3.0 * Accel(x, m, h, method=method)) < 1e-12


# ------------------------------------------------------------ test_tree_reuse_and_ordering.py


@pytest.mark.parametrize("fn", [Potential, Accel])
def test_target_order_independence(fn):
    """Any permutation of the particles gives the correspondingly permuted answer (there,
    with a supplied tree; here the tree is rebuilt from the permuted input)."""
    rng = np.random.default_rng(42)
    n = 8000
    x = rng.normal(size=(n, 3))
    m, h = np.ones(n) / n, np.full(n, 2.0 * n ** (-1 / 3))
    perm = np.random.default_rng(0).permutation(n)
    ref = fn(x, m, h, parallel=True)
    got = fn(np.ascontiguousarray(x[perm]), m, np.ascontiguousarray(h[perm]), parallel=True)
    assert max_rel(got, np.take(ref, perm, axis=0)) < 1e-14


# ------------------------------------------------------------ test_field.py


def test_single_particle():
    """N = 1 has no self-interaction (pytreegrav's Field case, through the functions)."""
    for method in ("bruteforce", "tree"):
        a, p = Accel([[0.0, 0.0, 0.0]], [1.0], method=method), Potential([[0.0, 0.0, 0.0]], [1.0], method=method)
        assert a.shape == (1, 3) and p.shape == (1,) and not a.any() and not p.any()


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
    """Brute force skips coincident unsoftened pairs; in Jeans the tree does too (where
    pytreegrav's tree gives garbage and warns about it: no warning is needed here)."""
    x, m, h, _ = duplicated(0.0)
    for method in ("bruteforce", "tree"):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            a = Accel(x, m, h, method=method, parallel=True)
            p = Potential(x, m, h, method=method, parallel=True)
        assert np.all(np.isfinite(a)) and np.all(np.isfinite(p))
        assert np.abs(a).max() < 1e3
    # ...and the tree agrees with brute force, duplicates and all.
    a_bf = Accel(x, m, h, method="bruteforce", parallel=True)
    assert rms_rel(Accel(x, m, h, method="tree", parallel=True), a_bf) < 0.02


def test_build_survives_duplicates_and_keeps_the_mass():
    """pytreegrav: its build keeps every particle and the mass. Here, through the field: far
    away, the duplicated set pulls as its whole mass (a probe at 1000 sides' distance)."""
    x, m, h, _ = duplicated(SOFT)
    probe = np.array([[1000.0, 0.5, 0.5]])
    for method in ("bruteforce", "tree"):
        a = AccelTarget(probe, x, m, softening_source=h, method=method)
        assert -a[0, 0] * np.sum((probe[0] - np.average(x, axis=0, weights=m)) ** 2) == pytest.approx(m.sum(), rel=1e-6)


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


def test_group_size_and_device_arguments():
    pos, m, _ = plummer(2000, seed=2)
    a = Accel(pos, m, None, 1.0, 0.7, None, False, False, "adaptive", False, 4, "cpu")
    assert np.array_equal(a, Accel(pos, m))
    with pytest.raises(ValueError, match="device = 'cuda': jeans.pytreegrav runs on the CPU"):
        Potential(pos, m, device="cuda")
    with pytest.raises(ValueError, match="group_size = 0 must be an integer >= 1"):
        AccelTarget(pos[:3], pos, m, group_size=0)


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
