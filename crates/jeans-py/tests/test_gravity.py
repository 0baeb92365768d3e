"""jeans.gravity (FMM) and jeans.gravity_direct against the numpy direct sum."""

import threading
import time

import numpy as np
import pytest

import jeans
from reference import c2_density, c2_phi_f, direct_gravity, plummer, rel_force_errors

TRAPZ = getattr(np, "trapezoid", None) or getattr(np, "trapz")


def test_reference_kernel_is_the_c2_mass_profile():
    """The reference's force factor is M(<r)/r^3 of the Wendland C2 density, integrated
    numerically here, and its potential integrates the force (so the formulas it is checked
    with are themselves checked)."""
    H = 0.7
    r = np.linspace(0.01, 1.2 * H, 200)
    s = np.linspace(0, 1, 20001)
    for ri in r[::20]:
        q = min(ri / H, 1.0)
        x = s * q
        mu = TRAPZ(4 * np.pi * x**2 * c2_density(x), x)
        assert c2_phi_f(ri, H)[1] == pytest.approx(mu / ri**3, rel=1e-6)
    # -dphi/dr = -r f  (phi is the potential, f the force factor)
    phi, f = c2_phi_f(r, H)
    dphi = np.gradient(phi, r)
    assert np.allclose(dphi[2:-2], (r * f)[2:-2], rtol=2e-3)
    assert c2_phi_f(0.0, H)[0] == pytest.approx(-3.0 / H)  # -G m / eps with H = 3 eps


def test_direct_matches_numpy():
    rng = np.random.default_rng(4)
    n = 300
    pos = rng.normal(size=(n, 3))
    mass = rng.uniform(0.5, 2.0, n) / n
    eps = rng.uniform(0.0, 0.3, n)
    eps[:50] = 0.0  # unsoftened pairs too
    pos[10] = pos[11]  # a coincident softened pair
    acc, pot = jeans.gravity_direct(pos, mass, eps, G=2.5)
    ref_acc, ref_pot = direct_gravity(pos, mass, eps, G=2.5)
    assert np.allclose(acc, ref_acc, rtol=1e-11, atol=1e-13 * np.abs(ref_acc).max())
    assert np.allclose(pot, ref_pot, rtol=1e-12)


@pytest.fixture(scope="module")
def plummer_3000():
    pos, mass, _ = plummer(3000, seed=7)
    eps = np.full(3000, 0.01)
    return pos, mass, eps, direct_gravity(pos, mass, eps)


def test_fmm_default_accuracy(plummer_3000):
    """The documented accuracy: 99th percentile relative force error below 1e-3."""
    pos, mass, eps, (ref_acc, ref_pot) = plummer_3000
    acc, pot = jeans.gravity(pos, mass, softening=eps)
    e = rel_force_errors(acc, ref_acc)
    assert np.percentile(e, 99) < 1e-3
    assert np.max(np.abs(pot / ref_pot - 1)) < 1e-3


def test_fmm_converges_with_order(plummer_3000):
    pos, mass, eps, (ref_acc, _) = plummer_3000
    errs = [np.percentile(rel_force_errors(jeans.gravity(pos, mass, eps, order=p, theta=0.5)[0],
                                           ref_acc), 99) for p in (2, 4, 6, 8)]
    assert all(b < a for a, b in zip(errs, errs[1:])), errs
    assert errs[-1] < 2e-5, errs


def test_tolerance_criterion(plummer_3000):
    pos, mass, eps, (ref_acc, _) = plummer_3000
    loose = jeans.gravity(pos, mass, eps, tolerance=1e-2)[0]
    tight = jeans.gravity(pos, mass, eps, tolerance=1e-5)[0]
    e_loose = np.percentile(rel_force_errors(loose, ref_acc), 99)
    e_tight = np.percentile(rel_force_errors(tight, ref_acc), 99)
    assert e_tight < 1e-4 and e_tight < e_loose / 10, (e_loose, e_tight)


def test_momentum_and_G(plummer_3000):
    pos, mass, eps, _ = plummer_3000
    acc, pot = jeans.gravity(pos, mass, eps)
    scale = np.sum(mass[:, None] * np.abs(acc))
    assert np.all(np.abs(np.sum(mass[:, None] * acc, axis=0)) < 1e-13 * scale)
    acc2, pot2 = jeans.gravity(pos, mass, eps, G=3.0)
    assert np.allclose(acc2, 3 * acc, rtol=1e-14) and np.allclose(pot2, 3 * pot, rtol=1e-14)


def test_two_bodies_and_small_sets():
    pos = np.array([[0.0, 0, 0], [2.0, 0, 0]])
    mass = np.array([1.0, 3.0])
    for f in (jeans.gravity, jeans.gravity_direct):
        acc, pot = f(pos, mass)
        assert np.allclose(acc, [[0.75, 0, 0], [-0.25, 0, 0]], rtol=1e-14)
        assert np.allclose(pot, [-1.5, -0.5], rtol=1e-14)
        acc, pot = f(np.zeros((0, 3)), np.zeros(0))
        assert acc.shape == (0, 3) and pot.shape == (0,)
        acc, pot = f(np.ones((1, 3)), np.ones(1), 0.1)
        assert np.all(acc == 0) and np.all(pot == 0)


def test_softening_scalar_and_array_agree(plummer_3000):
    pos, mass, _, _ = plummer_3000
    a1 = jeans.gravity(pos, mass, 0.02)
    for eps in (np.full(len(mass), 0.02), np.float64(0.02), np.array(0.02), [0.02] * len(mass)):
        a2 = jeans.gravity(pos, mass, eps)
        assert np.array_equal(a1[0], a2[0]) and np.array_equal(a1[1], a2[1])


def test_layouts_and_float32_read_the_same():
    rng = np.random.default_rng(2)
    pos = rng.random((2000, 3)).astype(np.float32).astype(np.float64)
    mass = np.full(2000, 2.0**-11)  # exact in float32 too
    ref = jeans.gravity(pos, mass, 0.01)
    for p, m in [(np.asfortranarray(pos), mass), (pos.astype(np.float32), mass.astype(np.float32)),
                 (np.repeat(pos, 2, axis=0)[::2], np.repeat(mass, 2)[::2]), (pos.tolist(), list(mass))]:
        got = jeans.gravity(p, m, 0.01)
        assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])


def test_inputs_are_not_modified():
    rng = np.random.default_rng(3)
    pos, mass = rng.random((5000, 3)), np.full(5000, 2e-4)
    p0, m0 = pos.copy(), mass.copy()
    jeans.gravity(pos, mass, 0.01)
    assert np.array_equal(pos, p0) and np.array_equal(mass, m0)


def test_massless_probes_feel_and_exert_nothing(plummer_3000):
    pos, mass, eps, (ref_acc, _) = plummer_3000
    probes = np.array([[0.3, 0.1, -0.2], [5.0, 0.0, 0.0]])
    allpos, allm, alleps = np.vstack([pos, probes]), np.r_[mass, 0, 0], np.r_[eps, 0, 0]
    acc, pot = jeans.gravity_direct(allpos, allm, alleps)
    assert np.allclose(acc[:-2], ref_acc, rtol=1e-12)
    probe_acc, probe_pot = direct_gravity(allpos, allm, alleps, targets=[3000, 3001])
    assert np.allclose(acc[-2:], probe_acc, rtol=1e-12) and np.allclose(pot[-2:], probe_pot, rtol=1e-12)
    fmm_acc, _ = jeans.gravity(allpos, allm, alleps)
    assert np.all(rel_force_errors(fmm_acc[-2:], probe_acc) < 1e-3)


@pytest.mark.parametrize("f", [jeans.gravity, jeans.gravity_direct])
def test_same_bits_for_any_thread_count(f):
    """Above the FMM's task cut-off (4096) the walk really is split across threads."""
    pos, mass, _ = plummer(20000 if f is jeans.gravity else 3000, seed=11)
    one = f(pos, mass, 0.01, threads=1)
    two = f(pos, mass, 0.01, threads=2)
    assert np.array_equal(one[0], two[0]) and np.array_equal(one[1], two[1])


def test_gil_is_released():
    """While one Python thread is in gravity_direct, another keeps running."""
    pos, mass, _ = plummer(4000, seed=5)
    gaps, done = [], threading.Event()

    def work():
        t0 = time.perf_counter()
        jeans.gravity_direct(pos, mass, threads=1)
        work.seconds = time.perf_counter() - t0
        done.set()

    t = threading.Thread(target=work)
    t.start()
    last = time.perf_counter()
    ticks = 0
    while not done.is_set():
        now = time.perf_counter()
        gaps.append(now - last)
        last = now
        ticks += 1
        time.sleep(0.001)
    t.join()
    assert work.seconds > 0.05, "the call was too short to tell"
    # Held GIL: this loop would stall for the whole call. Released: it ticks throughout.
    assert max(gaps[1:] or [0]) < 0.5 * work.seconds and ticks > 10, (max(gaps), work.seconds)


def test_mixed_precision():
    """precision="mixed" (near leaf pairs in float32) moves the accelerations by ~1e-6 of
    themselves at the same leaf size (float32 rounding over a few hundred pairs; bound
    1e-5), keeps the error against the direct sum, and gives the same bits on 1 and 2
    threads; its default leaves of 64 are no less accurate."""
    p = jeans.ics.plummer(20_000, seed=8)
    pos, mass = p["pos"], p["mass"]
    acc, pot = jeans.gravity(pos, mass, order=7, theta=0.8)
    mixed = [jeans.gravity(pos, mass, order=7, theta=0.8, precision="mixed", leaf_size=32,
                           threads=t) for t in (1, 2)]
    am, pm = mixed[0]
    assert np.array_equal(am, mixed[1][0]) and np.array_equal(pm, mixed[1][1])
    shift = np.linalg.norm(am - acc, axis=1) / np.linalg.norm(acc, axis=1)
    assert shift.max() < 1e-5
    assert np.abs(pm - pot).max() < 1e-5 * np.abs(pot).max()
    idx = np.arange(0, 20_000, 97)
    ref = jeans.bench.direct_accel(pos, mass, idx)
    e_d = np.linalg.norm(acc[idx] - ref, axis=1) / np.linalg.norm(ref, axis=1)
    e_m = np.linalg.norm(am[idx] - ref, axis=1) / np.linalg.norm(ref, axis=1)
    assert np.percentile(e_m, 99) == pytest.approx(np.percentile(e_d, 99), rel=1e-2)
    wide, _ = jeans.gravity(pos, mass, order=7, theta=0.8, precision="mixed")
    e_w = np.linalg.norm(wide[idx] - ref, axis=1) / np.linalg.norm(ref, axis=1)
    assert np.percentile(e_w, 99) <= 1.1 * np.percentile(e_d, 99)
