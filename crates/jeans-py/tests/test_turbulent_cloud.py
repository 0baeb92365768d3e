"""jeans.ics.turbulent_cloud: the run's turbulent cloud, checked against its definition."""

import os
import subprocess

import numpy as np
import pytest

import jeans
import jeans.ics

SMALL = dict(particles=3000, turbulence_grid=16)


def kinetic(c):
    return 0.5 * np.sum(c["mass"] * np.sum(c["vel"] ** 2, axis=1))


@pytest.fixture(scope="module")
def cloud():
    return jeans.ics.turbulent_cloud(mass=50.0, radius=0.2, virial_parameter=1.3, G=4.3e-3,
                                     u=0.7, seed=3, **SMALL)


def test_mass_radius_and_internal_energy(cloud):
    n = len(cloud["mass"])
    assert cloud["pos"].shape == cloud["vel"].shape == (n, 3) and cloud["u"].shape == (n,)
    assert abs(n / 3000 - 1) < 0.05  # the glass holds about the asked number
    assert cloud["mass"].sum() == pytest.approx(50.0, rel=1e-13)
    assert np.all(cloud["mass"] == cloud["mass"][0])
    r = np.linalg.norm(cloud["pos"], axis=1)
    assert r.max() <= 0.2 and r.max() > 0.19
    assert np.all(cloud["u"] == 0.7)


def test_virial_parameter_and_momentum(cloud):
    """The scaling is exact by construction (compensated sums): 2 E_kin / |E_grav| is the
    virial parameter to round-off, with the uniform sphere's E_grav = -3/5 G M^2 / R."""
    e_grav = -0.6 * 4.3e-3 * 50.0**2 / 0.2
    assert 2 * kinetic(cloud) / abs(e_grav) == pytest.approx(1.3, rel=1e-12)
    p = np.sum(cloud["mass"][:, None] * cloud["vel"], axis=0)
    scale = np.sum(cloud["mass"] * np.linalg.norm(cloud["vel"], axis=1))
    assert np.all(np.abs(p) < 1e-13 * scale), p


def test_rotation_is_added_after_the_scaling():
    still = jeans.ics.turbulent_cloud(**SMALL)
    spun = jeans.ics.turbulent_cloud(omega=2.5, **SMALL)
    x, y = still["pos"][:, 0], still["pos"][:, 1]
    dv = spun["vel"] - still["vel"]
    assert np.array_equal(spun["pos"], still["pos"])
    assert np.allclose(dv, np.stack([-2.5 * y, 2.5 * x, 0 * x], axis=1), rtol=0, atol=1e-14)
    assert 2 * kinetic(still) / 0.6 == pytest.approx(2.0, rel=1e-12)  # defaults: alpha 2, G M R 1


def test_same_bits_on_one_and_two_threads():
    one = jeans.ics.turbulent_cloud(threads=1, **SMALL)
    two = jeans.ics.turbulent_cloud(threads=2, **SMALL)
    for k in ("pos", "vel", "mass", "u"):
        assert np.array_equal(one[k], two[k]), k


def test_seed_and_field_parameters_change_the_field():
    base = jeans.ics.turbulent_cloud(**SMALL)
    for kw in (dict(seed=2), dict(solenoidal_fraction=0.0), dict(spectral_index=2.0)):
        other = jeans.ics.turbulent_cloud(**SMALL, **kw)
        assert not np.array_equal(other["vel"], base["vel"]), kw
    # zeta = 1: divergence-free on the grid; zeta = 0: curl-free. The SPH divergence of the
    # compressive field is far larger against its curl than the solenoidal one's.
    def div_over_curl(c):
        rho, h = jeans.density(c["pos"], c["mass"])
        inner = np.linalg.norm(c["pos"], axis=1) < 0.7
        div = jeans.smooth(c["pos"], c["mass"], c["vel"], "divergence", h=h, rho=rho)
        curl = jeans.smooth(c["pos"], c["mass"], c["vel"], "curl", h=h, rho=rho)
        return np.std(div[inner]) / np.std(np.linalg.norm(curl[inner], axis=1))
    comp = jeans.ics.turbulent_cloud(solenoidal_fraction=0.0, **SMALL)
    assert div_over_curl(comp) > 3 * div_over_curl(base)


JEANS_BIN = os.environ.get("JEANS_BIN")


@pytest.mark.skipif(not JEANS_BIN, reason="JEANS_BIN (the jeans binary) is not set")
def test_same_cloud_as_jeans_ic(tmp_path):
    """`jeans ic turbulent_cloud` with these [initial_conditions]: the same particles (the
    file's positions are stored about a shift: 1 ulp), u = 3/2 c_s^2 of its isothermal gas."""
    params = tmp_path / "cloud.toml"
    params.write_text('[initial_conditions]\nkind = "turbulent_cloud"\nparticles = 3000\n'
                      'turbulence_grid = 16\nseed = 5\nvirial_parameter = 0.5\n')
    out = tmp_path / "cloud.hdf5"
    subprocess.run([JEANS_BIN, "ic", "turbulent_cloud", "--params", str(params), "-o", str(out)],
                   check=True, capture_output=True)
    s = jeans.read_snapshot(out)
    c = jeans.ics.turbulent_cloud(seed=5, virial_parameter=0.5, u=1.5, **SMALL)
    assert np.allclose(s["pos"], c["pos"], rtol=0, atol=4e-16)
    assert np.array_equal(s["mass"], c["mass"]) and np.array_equal(s["u"], c["u"])


@pytest.mark.parametrize("kw, exc, fragment", [
    (dict(particles=50), ValueError, "particles = 50 must be 100 to 1000000000"),
    (dict(particles=2.5), TypeError, "particles = 2.5: expected an integer"),
    (dict(mass=-1.0), ValueError, "mass = -1 must be finite and > 0"),
    (dict(radius=0.0), ValueError, "radius = 0 must be finite and > 0"),
    (dict(radius=float("inf")), ValueError, "radius = inf must be finite and > 0"),
    (dict(virial_parameter=-0.5), ValueError, "virial_parameter = -0.5 must be finite and >= 0"),
    (dict(spectral_index=float("nan")), ValueError, "spectral_index = NaN must be finite"),
    (dict(solenoidal_fraction=1.5), ValueError, "solenoidal_fraction = 1.5 must be in [0, 1]"),
    (dict(turbulence_grid=4), ValueError, "turbulence_grid = 4 must be 8 to 1024"),
    (dict(omega=float("inf")), ValueError, "omega = inf must be finite"),
    (dict(seed=-1), ValueError, "seed = -1 must be >= 0"),
    (dict(G=0.0), ValueError, "G = 0 must be finite and > 0"),
    (dict(u=-1.0), ValueError, "u = -1 must be finite and >= 0"),
    (dict(mass="heavy"), TypeError, "mass = 'heavy': expected a number, got str"),
    (dict(threads=-1), ValueError, "threads = -1 must be >= 0"),
    (dict(particles=200_000, turbulence_grid=8), ValueError,
     "turbulence_grid = 8: too coarse for 200000 particles"),
])
def test_bad_arguments(kw, exc, fragment):
    with pytest.raises(exc) as e:
        jeans.ics.turbulent_cloud(**kw)
    assert fragment in str(e.value)
