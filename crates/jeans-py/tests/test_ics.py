"""jeans.ics: the built-in problems' initial conditions, checked against their physics."""

import numpy as np
import pytest

import jeans
import jeans.ics


def test_plummer_is_a_virialised_plummer_sphere():
    p = jeans.ics.plummer(5000, mass=2.0, a=0.5, seed=3)
    pos, vel, m = p["pos"], p["vel"], p["mass"]
    assert pos.shape == vel.shape == (5000, 3) and m.shape == (5000,)
    assert m.sum() == pytest.approx(2.0, rel=1e-12)
    r = np.linalg.norm(pos, axis=1)
    # half-mass radius of a Plummer sphere: a / sqrt(2^(2/3) - 1) = 1.305 a
    assert np.median(r) == pytest.approx(0.5 * 1.3048, rel=0.05)
    acc, pot = jeans.gravity_direct(pos, m)
    kinetic = 0.5 * np.sum(m * np.sum(vel**2, axis=1))
    potential = 0.5 * np.sum(m * pot)
    assert 2 * kinetic / -potential == pytest.approx(1.0, abs=0.05)
    assert np.allclose(np.sum(m[:, None] * pos, axis=0), 0, atol=1e-12)  # centre of mass


def test_seeds_reproduce_and_differ():
    a, b, c = (jeans.ics.plummer(100, seed=s)["pos"] for s in (1, 1, 2))
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_uniform_sphere():
    p = jeans.ics.uniform_sphere(4000, mass=3.0, radius=2.0, seed=5)
    r = np.linalg.norm(p["pos"], axis=1)
    assert r.max() <= 2.0 and p["mass"].sum() == pytest.approx(3.0)
    assert np.mean(r < 1.0) == pytest.approx(1 / 8, abs=0.02)  # mass inside r ~ r^3
    assert np.all(p["vel"] == 0)


def test_evrard_density_profile():
    p = jeans.ics.evrard(4000, u0=0.05)
    assert p["mass"].sum() == pytest.approx(1.0) and np.all(p["u"] == 0.05)
    rho, h = jeans.density(p["pos"], p["mass"])
    r = np.linalg.norm(p["pos"], axis=1)
    band = (r > 0.2) & (r < 0.7)
    assert np.median(rho[band] * 2 * np.pi * r[band]) == pytest.approx(1.0, rel=0.1)


def test_polytrope_internal_energy():
    p = jeans.ics.polytrope(3000)
    r = np.linalg.norm(p["pos"], axis=1)
    x = np.pi * r
    rho_le = np.pi / 4 * np.sin(x) / x
    inner = r < 0.8
    # u = K rho_LE(r) with K = 2/pi (P = K rho^2 for gamma = 2: u = P / rho)
    assert np.allclose(p["u"][inner], 2 / np.pi * rho_le[inner], rtol=1e-9)
    assert p["mass"].sum() == pytest.approx(1.0) and r.max() <= 1.0 + 1e-12


@pytest.mark.parametrize("call, exc, fragment", [
    (lambda: jeans.ics.plummer(0), ValueError, "n = 0 must be >= 1"),
    (lambda: jeans.ics.plummer(10, a=-1.0), ValueError, "a = -1 must be finite and > 0"),
    (lambda: jeans.ics.uniform_sphere(10, radius=0.0), ValueError, "radius = 0 must be finite and > 0"),
    (lambda: jeans.ics.evrard(10, u0=-0.1), ValueError, "u0 = -0.1 must be finite and >= 0"),
])
def test_bad_arguments(call, exc, fragment):
    with pytest.raises(exc) as e:
        call()
    assert fragment in str(e.value)
