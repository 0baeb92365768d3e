"""jeans.smooth against SPH sums in numpy, and the linear-exact form on linear fields."""

import numpy as np
import pytest

import jeans
from reference import kernel_w


def dw_dr(name, r, h):
    """dW/dr for the kernels of support 2h (written from W, not from the Rust code)."""
    H = 2.0 * h
    q = r / H
    t = np.clip(1.0 - q, 0.0, None)
    if name == "wendland_c2":  # d/dq (1-q)^4 (1+4q) = -20 q (1-q)^3
        return 21 / (2 * np.pi) * (-20 * q * t**3) / H**4
    if name == "cubic_spline":
        u = r / h
        du = np.where(u < 1, -3 * u + 2.25 * u**2, -0.75 * np.clip(2 - u, 0, None) ** 2)
        return du / (np.pi * h**4)
    raise ValueError(name)


def set_up(n=800, seed=1, kernel="wendland_c2"):
    rng = np.random.default_rng(seed)
    pos = rng.random((n, 3))
    mass = rng.uniform(0.5, 1.5, n) / n
    rho, h = jeans.density(pos, mass, kernel=kernel)
    return pos, mass, rho, h


@pytest.mark.parametrize("kernel", ["wendland_c2", "cubic_spline", "wendland_c6"])
def test_value_matches_numpy(kernel):
    pos, mass, rho, h = set_up(kernel=kernel)
    field = np.stack([np.sin(3 * pos[:, 0]), pos[:, 1] ** 2], axis=1)
    got = jeans.smooth(pos, mass, field, h=h, rho=rho, kernel=kernel)
    ref = np.empty_like(field)
    for a in range(len(pos)):
        r = np.linalg.norm(pos - pos[a], axis=1)
        w = mass / rho * kernel_w(kernel, r, h[a])
        ref[a] = w @ field
    assert got.shape == field.shape and np.allclose(got, ref, rtol=1e-12, atol=1e-14)
    one = jeans.smooth(pos, mass, field[:, 0], h=h, rho=rho, kernel=kernel)
    assert one.shape == (len(pos),) and np.allclose(one, ref[:, 0], rtol=1e-12, atol=1e-14)
    # rho itself, smoothed, gives back the summation density of the kernel (less its
    # Wendland self-correction): sum_b m_b W_ab
    rho_sum = jeans.smooth(pos, mass, rho, h=h, rho=rho, kernel=kernel)
    assert np.allclose(rho_sum, jeans.density(pos, mass, kernel=kernel, bias_correction=False)[0],
                       rtol=2e-2)


@pytest.mark.parametrize("kernel", ["wendland_c2", "cubic_spline"])
def test_difference_operators_match_numpy(kernel):
    pos, mass, rho, h = set_up(kernel=kernel)
    A = np.cos(2 * pos[:, 0]) * pos[:, 2]
    F = np.stack([pos[:, 1] ** 2, np.sin(pos[:, 0]), pos[:, 0] * pos[:, 2]], axis=1)
    grad = jeans.smooth(pos, mass, A, "gradient", h=h, rho=rho, kernel=kernel)
    div = jeans.smooth(pos, mass, F, "divergence", h=h, rho=rho, kernel=kernel)
    curl = jeans.smooth(pos, mass, F, "curl", h=h, rho=rho, kernel=kernel)
    for a in range(0, len(pos), 7):
        d = pos[a] - pos  # r_a - r_b
        r = np.linalg.norm(d, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            g = np.where(r > 0, dw_dr(kernel, r, h[a]) / r, 0.0)
        gw = (mass * g)[:, None] * d  # m_b grad_a W_ab
        J = ((F - F[a]).T @ gw) / rho[a]  # J_ik = dF_i/dx_k
        assert np.allclose(grad[a], ((A - A[a]) @ gw) / rho[a], rtol=1e-10, atol=1e-12)
        assert div[a] == pytest.approx(np.trace(J), rel=1e-10, abs=1e-12)
        assert np.allclose(curl[a], [J[2, 1] - J[1, 2], J[0, 2] - J[2, 0], J[1, 0] - J[0, 1]],
                           rtol=1e-10, atol=1e-12)


def test_linear_exact_form_is_exact_for_linear_fields():
    pos, mass, rho, h = set_up(n=1500, seed=2)
    A = 2.0 * pos[:, 0] - pos[:, 1] + 3.0 * pos[:, 2] + 0.5
    grad = jeans.smooth(pos, mass, A, "gradient", h=h, rho=rho, form="linear_exact")
    assert np.allclose(grad, [2.0, -1.0, 3.0], rtol=1e-10, atol=1e-10)
    F = pos @ np.array([[1.0, 2.0, 0.0], [0.5, -3.0, 1.0], [0.0, 4.0, 0.25]]).T  # F = M x
    div = jeans.smooth(pos, mass, F, "divergence", h=h, rho=rho, form="linear_exact")
    assert np.allclose(div, 1.0 - 3.0 + 0.25, rtol=1e-10, atol=1e-10)
    rot = np.stack([-pos[:, 1], pos[:, 0], np.zeros(len(pos))], axis=1)  # solid rotation
    curl = jeans.smooth(pos, mass, rot, "curl", h=h, rho=rho, form="linear_exact")
    assert np.allclose(curl, [0.0, 0.0, 2.0], atol=1e-10)
    # the difference form is not exact at the open edges of the cube
    plain = jeans.smooth(pos, mass, A, "gradient", h=h, rho=rho)
    assert np.max(np.abs(plain - [2.0, -1.0, 3.0])) > 0.1


def test_periodic_box_and_computed_h_rho():
    rng = np.random.default_rng(3)
    pos = rng.random((3000, 3))
    mass = np.full(3000, 1 / 3000)
    A = np.sin(2 * np.pi * pos[:, 0])
    rho, h = jeans.density(pos, mass, box=1.0)
    given = jeans.smooth(pos, mass, A, "gradient", h=h, rho=rho, box=1.0, form="linear_exact")
    computed = jeans.smooth(pos, mass, A, "gradient", box=1.0, form="linear_exact")
    assert np.array_equal(given, computed)
    exact = 2 * np.pi * np.cos(2 * np.pi * pos[:, 0])
    # random points, (k h)^2 ~ 0.15 of curvature error: 7% RMS measured
    assert np.sqrt(np.mean((given[:, 0] - exact) ** 2)) < 0.1 * np.sqrt(np.mean(exact**2))


def test_same_bits_for_any_thread_count():
    rng = np.random.default_rng(4)
    pos = rng.random((20000, 3))
    mass = np.full(20000, 5e-5)
    F = np.sin(pos)
    one = jeans.smooth(pos, mass, F, "curl", box=1.0, threads=1)
    two = jeans.smooth(pos, mass, F, "curl", box=1.0, threads=2)
    assert np.array_equal(one, two)


@pytest.mark.parametrize("kwargs, exc, fragment", [
    ({"operator": "laplacian"}, ValueError,
     'operator = "laplacian": must be one of "value", "gradient", "divergence", "curl"'),
    ({"operator": "divergence"}, ValueError, 'field: operator "divergence" takes shape (30, 3), got shape (30,)'),
    ({"form": "exact"}, ValueError, 'form = "exact": must be "difference" or "linear_exact"'),
    ({"h": np.ones(30)}, ValueError, "give both h and rho, or neither"),
    ({"h": np.ones(30), "rho": -np.ones(30)}, ValueError, "rho: particle 0 has rho = -1 (must be finite and positive)"),
    ({"h": np.ones(29), "rho": np.ones(30)}, ValueError, "h: expected shape (30,)"),
    ({"kernel": "gauss"}, ValueError, 'kernel = "gauss": must be one of'),
    ({"operator": 3}, TypeError, "operator = 3: expected a str"),
])
def test_bad_arguments(kwargs, exc, fragment):
    pos = np.random.default_rng(5).random((30, 3))
    with pytest.raises(exc) as e:
        jeans.smooth(pos, np.ones(30), np.ones(30), **kwargs)
    assert fragment in str(e.value)


def test_field_must_be_finite():
    pos = np.random.default_rng(6).random((30, 3))
    f = np.ones((30, 3))
    f[4, 2] = np.nan
    with pytest.raises(ValueError, match="field: particle 4 has value NaN"):
        jeans.smooth(pos, np.ones(30), f, "curl")
