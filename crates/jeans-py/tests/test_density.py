"""jeans.density against brute-force neighbour sums in numpy."""

import numpy as np
import pytest

import jeans
from reference import DEFAULT_ETA, kernel_w, summation_density

TRAPZ = getattr(np, "trapezoid", None) or getattr(np, "trapz")


@pytest.mark.parametrize("name", sorted(DEFAULT_ETA))
def test_reference_kernels_are_normalised(name):
    r = np.linspace(0, 2.0, 40001)
    assert TRAPZ(4 * np.pi * r**2 * kernel_w(name, r, 1.0), r) == pytest.approx(1.0, rel=1e-6)


def clumpy(n, seed):
    """A uniform cube with a denser blob in it, unequal masses."""
    rng = np.random.default_rng(seed)
    pos = np.vstack([rng.random((n // 2, 3)), 0.5 + 0.05 * rng.normal(size=(n - n // 2, 3))])
    mass = rng.uniform(0.5, 1.5, n) / n
    return pos, mass


@pytest.mark.parametrize("name", sorted(DEFAULT_ETA))
def test_density_matches_brute_force(name):
    pos, mass = clumpy(1500, seed=1)
    rho, h = jeans.density(pos, mass, kernel=name)
    eta = DEFAULT_ETA[name]
    ref = summation_density(pos, mass, h, name, eta)
    assert np.allclose(rho, ref, rtol=1e-11)
    # h and rho satisfy the h-rho relation to the solve's tolerance (1e-4 in h)
    assert np.allclose(h, eta * (mass / rho) ** (1 / 3), rtol=3e-4)


def test_eta_and_no_bias_correction():
    pos, mass = clumpy(1000, seed=2)
    rho, h = jeans.density(pos, mass, kernel="wendland_c4", eta=1.6, bias_correction=False)
    ref = summation_density(pos, mass, h, "wendland_c4", 1.6, correct=False)
    assert np.allclose(rho, ref, rtol=1e-11)
    assert np.allclose(h, 1.6 * (mass / rho) ** (1 / 3), rtol=3e-4)


def test_periodic_box_with_minimum_image_and_wrapping():
    rng = np.random.default_rng(3)
    box = np.array([1.0, 2.0, 1.5])
    pos = rng.random((1200, 3)) * box
    mass = np.full(1200, 1e-3)
    rho, h = jeans.density(pos, mass, box=box)
    ref = summation_density(pos, mass, h, "wendland_c2", 1.3, box=box)
    assert np.allclose(rho, ref, rtol=1e-11)
    shifted = pos + box * rng.integers(-2, 3, size=pos.shape)  # the same points, other images
    rho2, h2 = jeans.density(shifted, mass, box=tuple(box))
    assert np.allclose(rho2, rho, rtol=1e-12) and np.allclose(h2, h, rtol=1e-12)


def test_lattice_has_unit_density():
    g = (np.arange(12) + 0.5) / 12
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    mass = np.full(len(pos), 1.0 / len(pos))
    for name, eta in DEFAULT_ETA.items():
        rho, h = jeans.density(pos, mass, kernel=name, box=1.0)
        assert np.max(np.abs(rho - 1)) < 5e-3, name
        assert np.allclose(h, eta / 12, rtol=3e-3), name  # h = eta (m/rho)^(1/3), spacing 1/12


def test_same_bits_for_any_thread_count():
    rng = np.random.default_rng(4)
    pos, mass = rng.random((20000, 3)), np.full(20000, 5e-5)
    one = jeans.density(pos, mass, box=1.0, threads=1)
    two = jeans.density(pos, mass, box=1.0, threads=2)
    assert np.array_equal(one[0], two[0]) and np.array_equal(one[1], two[1])


def test_too_few_particles_warn():
    # Three particles cannot give 74 neighbours: h stops at the system's size.
    pos = np.random.default_rng(5).random((3, 3))
    with pytest.warns(RuntimeWarning, match="held at the largest h"):
        rho, h = jeans.density(pos, np.ones(3))
    assert np.all(np.isfinite(rho)) and np.all(rho > 0)
