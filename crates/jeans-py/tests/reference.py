"""Independent numpy references, written from the formulas (not from the Rust code).

Gravity: the Wendland C2 softening of Jeans (Dehnen & Aly 2012 normalisation; SWIFT's
Plummer-equivalent convention, support H = 3 eps), a pair taking the mean of its two
kernels. Density: SPH summation with each kernel's W(r, h) of support 2h, the Wendland
self-contribution correction of Dehnen & Aly (2012, eq. 18).
"""

import numpy as np

# ---------------------------------------------------------------- gravity


def c2_density(q):
    """Wendland C2 mass density per unit mass and H^-3: 21/(2 pi) (1-q)^4 (1+4q), q < 1."""
    t = np.clip(1.0 - q, 0.0, None)
    return 21.0 / (2.0 * np.pi) * t**4 * (1.0 + 4.0 * q)


def c2_phi_f(r, H):
    """Potential per unit G m and force factor f (acc = -G m f dx) at distance r, support H.
    H = 0 is Newtonian, with nothing from r = 0."""
    r = np.asarray(r, float)
    H = np.broadcast_to(np.asarray(H, float), r.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.where(H > 0, r / np.where(H > 0, H, 1.0), np.inf)
        inside = q < 1.0
        Hs = np.where(H > 0, H, 1.0)
        phi_in = -(3 - 7 * q**2 + 21 * q**4 - 28 * q**5 + 15 * q**6 - 3 * q**7) / Hs
        f_in = (14 - 84 * q**2 + 140 * q**3 - 90 * q**4 + 21 * q**5) / Hs**3
        phi_out = np.where(r > 0, -1.0 / r, 0.0)
        f_out = np.where(r > 0, 1.0 / r**3, 0.0)
    return np.where(inside, phi_in, phi_out), np.where(inside, f_in, f_out)


def direct_gravity(pos, mass, eps, G=1.0, targets=None):
    """Accelerations and potentials (self excluded) by an O(N^2) numpy sum."""
    pos = np.asarray(pos, float)
    n = len(pos)
    eps = np.broadcast_to(np.asarray(eps, float), (n,))
    idx = np.arange(n) if targets is None else np.asarray(targets)
    acc = np.zeros((len(idx), 3))
    pot = np.zeros(len(idx))
    for k, a in enumerate(idx):
        d = pos[a] - pos
        r = np.sqrt(np.sum(d * d, axis=1))
        p1, f1 = c2_phi_f(r, 3 * eps[a])
        p2, f2 = c2_phi_f(r, 3 * eps)
        phi, f = 0.5 * (p1 + p2), 0.5 * (f1 + f2)
        phi[a] = f[a] = 0.0
        acc[k] = -G * np.sum((mass * f)[:, None] * d, axis=0)
        pot[k] = G * np.sum(mass * phi)
    return acc, pot


def plummer(n, seed):
    """n equal masses from a Plummer sphere (M = a = 1), by the inverse mass profile."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(0.0, 0.999, n)
    r = 1.0 / np.sqrt(u ** (-2.0 / 3.0) - 1.0)
    d = rng.normal(size=(n, 3))
    pos = d / np.linalg.norm(d, axis=1)[:, None] * r[:, None]
    return pos, np.full(n, 1.0 / n), r


def rel_force_errors(a, ref):
    return np.linalg.norm(a - ref, axis=1) / np.linalg.norm(ref, axis=1)


# ---------------------------------------------------------------- density


def kernel_w(name, r, h):
    """W(r, h) of support H = 2h, each normalised to unit volume integral in 3D."""
    H = 2.0 * h
    q = r / H
    t = np.clip(1.0 - q, 0.0, None)
    if name == "cubic_spline":  # Monaghan 1992, u = r/h
        u = r / h
        w = np.where(u < 1, 1 - 1.5 * u**2 + 0.75 * u**3, 0.25 * np.clip(2 - u, 0, None) ** 3)
        return w / (np.pi * h**3)
    if name == "wendland_c2":
        return 21 / (2 * np.pi) * t**4 * (1 + 4 * q) / H**3
    if name == "wendland_c4":
        return 495 / (32 * np.pi) * t**6 * (1 + 6 * q + 35 / 3 * q**2) / H**3
    if name == "wendland_c6":
        return 1365 / (64 * np.pi) * t**8 * (1 + 8 * q + 25 * q**2 + 32 * q**3) / H**3
    raise ValueError(name)


DEFAULT_ETA = {"cubic_spline": 1.2, "wendland_c2": 1.3, "wendland_c4": 1.4, "wendland_c6": 1.5}


def self_correction(name, eta):
    """Dehnen & Aly (2012) eq. 18: the fraction of the self-contribution removed."""
    n_h = 4.0 / 3.0 * np.pi * (2.0 * eta) ** 3 / 100.0
    a, b = {"wendland_c2": (0.0294, 0.977), "wendland_c4": (0.01342, 1.579),
            "wendland_c6": (0.0116, 2.236)}.get(name, (0.0, 0.0))
    return a * n_h ** (-b)


def summation_density(pos, mass, h, name, eta, box=None, correct=True):
    """rho_a = sum_b m_b W(r_ab, h_a), self included (less the correction), brute force."""
    pos = np.asarray(pos, float)
    rho = np.empty(len(pos))
    eps = self_correction(name, eta) if correct else 0.0
    for a in range(len(pos)):
        d = pos - pos[a]
        if box is not None:
            L = np.broadcast_to(np.asarray(box, float), (3,))
            d -= L * np.round(d / L)
        r = np.sqrt(np.sum(d * d, axis=1))
        w = mass * kernel_w(name, r, h[a])
        w[a] *= 1.0 - eps
        rho[a] = np.sum(w)
    return rho
