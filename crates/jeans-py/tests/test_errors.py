"""Bad arguments raise ValueError or TypeError naming the argument and the value."""

import numpy as np
import pytest

import jeans
import jeans.pytreegrav as ptg

N = 50
POS = np.random.default_rng(0).random((N, 3))
MASS = np.full(N, 1.0 / N)


def nan_at(i):
    p = POS.copy()
    p[i, 1] = np.nan
    return p


CASES = [
    # (call, exception, message fragment)
    (lambda f: f(POS[:, :2], MASS), ValueError, "pos: expected an array of shape (N, 3), got shape (50, 2)"),
    (lambda f: f(POS.ravel(), MASS), ValueError, "got shape (150,)"),
    (lambda f: f(POS.astype(np.int64), MASS), TypeError, "pos: expected an array of floats"),
    (lambda f: f(POS.astype(complex), MASS), TypeError, "got dtype complex128"),
    (lambda f: f(POS, MASS > 0), TypeError, "mass: expected an array of floats (float64; float32 is converted), got dtype bool"),
    (lambda f: f("positions", MASS), TypeError, "pos: cannot be read as an array of floats"),
    (lambda f: f(nan_at(7), MASS), ValueError, "pos: particle 7 has position [0."),
    (lambda f: f(POS, MASS[:-1]), ValueError, "mass: expected shape (50,), one value per row of pos, got shape (49,)"),
    (lambda f: f(POS, np.r_[MASS[:3], -1.0, MASS[4:]]), ValueError, "mass: particle 3 has mass = -1"),
    (lambda f: f(POS, np.r_[np.inf, MASS[1:]]), ValueError, "mass: particle 0 has mass = inf"),
    (lambda f: f(POS, MASS, threads=-2), ValueError, "threads = -2 must be >= 0"),
]

GRAVITY_CASES = [
    (lambda: jeans.gravity(POS, MASS, softening=-0.1), ValueError, "gravity softening = -0.1 must be finite and >= 0"),
    (lambda: jeans.gravity(POS, MASS, softening=np.r_[np.nan, np.zeros(N - 1)]), ValueError,
     "softening: particle 0 has softening = NaN"),
    (lambda: jeans.gravity(POS, MASS, softening=np.zeros(3)), ValueError, "softening: expected shape (50,)"),
    (lambda: jeans.gravity(POS, MASS, softening=object()), TypeError, "softening: expected a number or an array"),
    (lambda: jeans.gravity(POS, MASS, theta=1.0), ValueError, "gravity: theta = 1 must be in (0, 1) and order = 5 in 1..=8"),
    (lambda: jeans.gravity(POS, MASS, order=9), ValueError, "order = 9 in 1..=8"),
    (lambda: jeans.gravity(POS, MASS, order=0), ValueError, "order = 0 in 1..=8"),
    (lambda: jeans.gravity(POS, MASS, theta=float("nan")), ValueError, "theta = NaN"),
    (lambda: jeans.gravity(POS, MASS, tolerance=-1e-3), ValueError, "gravity: tolerance = -0.001 must be finite and > 0"),
    (lambda: jeans.gravity(POS, MASS, G=float("inf")), ValueError, "G = inf must be finite"),
    (lambda: jeans.gravity(POS, MASS, precision="half"), ValueError,
     'precision = "half": must be one of "double", "mixed"'),
    (lambda: jeans.gravity(POS, MASS, precision=32), TypeError, 'precision = 32: expected "double" or "mixed"'),
    (lambda: jeans.gravity(POS, MASS, leaf_size=0), ValueError, "gravity: leaf_size = 0 must be in 1..=4096"),
    (lambda: jeans.gravity(POS, MASS, theta="wide"), TypeError, "theta = 'wide': expected a number, got str"),
    (lambda: jeans.gravity(POS, MASS, order=2.5), TypeError, "order = 2.5: expected an integer, got float"),
    (lambda: jeans.gravity_direct(POS, MASS, G="1"), TypeError, "G = '1': expected a number, got str"),
    (lambda: jeans.gravity_direct(POS, MASS, softening=-1.0), ValueError, "gravity softening = -1 must be finite"),
]

DENSITY_CASES = [
    (lambda: jeans.density(POS, np.r_[0.0, MASS[1:]]), ValueError, "mass: particle 0 has mass = 0 (must be finite and positive)"),
    (lambda: jeans.density(POS, MASS, kernel="gauss"), ValueError,
     'kernel = "gauss": must be one of "cubic_spline", "wendland_c2", "wendland_c4", "wendland_c6"'),
    (lambda: jeans.density(POS, MASS, eta=0.0), ValueError, "eta = 0 must be finite and > 0"),
    (lambda: jeans.density(POS, MASS, kernel=2), TypeError, "kernel = 2: expected a kernel name (str)"),
    (lambda: jeans.density(POS, MASS, threads=1.5), TypeError, "threads = 1.5: expected an integer"),
    (lambda: jeans.density(POS, MASS, box=[1.0, 2.0]), ValueError, "box = [1.0, 2.0] must be one side length or three"),
    (lambda: jeans.density(POS, MASS, box=-1.0), ValueError, "box = -1.0: side lengths must be finite and > 0"),
    (lambda: jeans.density(POS, MASS, box="big"), TypeError, "box = 'big' must be None"),
]

PYTREEGRAV_CASES = [
    (lambda: ptg.Accel(POS, MASS, method=3), TypeError, "Invalid method type"),
    (lambda: ptg.Potential(POS, MASS, method="fmm"), ValueError, "Invalid method fmm. Must be one of"),
    (lambda: ptg.Accel(POS, -MASS), ValueError, "m: particle 0 has mass = -0.02"),
    (lambda: ptg.Accel(POS, MASS, softening=-MASS), ValueError, "softening: particle 0 has softening = -0.02"),
    (lambda: ptg.Accel(POS, MASS, softening=np.ones(4)), ValueError, "softening: expected shape (50,)"),
    (lambda: ptg.Accel(POS, MASS, theta=1.5, method="tree"), ValueError, "theta = 1.5: Jeans's FMM takes an opening angle in (0, 1)"),
    (lambda: ptg.Accel(POS, MASS, tree=object()), TypeError, "tree: jeans.pytreegrav does not reuse trees"),
    (lambda: ptg.AccelTarget(POS, POS, MASS[:3]), ValueError, "m_source: expected shape (50,)"),
    (lambda: ptg.PotentialTarget(POS[:, :2], POS, MASS), ValueError, "pos_target: expected an array of shape (N, 3)"),
]


@pytest.mark.parametrize("f", [jeans.gravity, jeans.gravity_direct, jeans.density])
@pytest.mark.parametrize("case", range(len(CASES)))
def test_common_arguments(f, case):
    call, exc, fragment = CASES[case]
    with pytest.raises(exc) as e:
        call(f)
    assert fragment in str(e.value)


@pytest.mark.parametrize("case", GRAVITY_CASES + DENSITY_CASES + PYTREEGRAV_CASES)
def test_specific_arguments(case):
    call, exc, fragment = case
    with pytest.raises(exc) as e:
        call()
    assert fragment in str(e.value)
