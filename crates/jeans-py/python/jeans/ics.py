"""Initial conditions of Jeans's built-in problems as dicts of numpy arrays
(``pos`` (N, 3), ``vel`` (N, 3), ``mass`` (N,), and ``u`` (N,) for gas), made by the same
Rust generators as the runs and ``jeans ic`` (the same particles for the same seed and
parameters).
"""

from typing import Dict

import numpy as np

from . import _jeans

__all__ = ["plummer", "uniform_sphere", "evrard", "uniform_gas_sphere", "polytrope", "turbulent_cloud"]

Particles = Dict[str, np.ndarray]


def plummer(n: int, mass: float = 1.0, a: float = 1.0, r_max: float = 100.0, seed: int = 1) -> Particles:
    """A Plummer sphere in virial equilibrium (G = 1): positions, velocities, masses."""
    return _jeans.ics_plummer(n, mass, a, r_max, seed)


def uniform_sphere(n: int, mass: float = 1.0, radius: float = 1.0, seed: int = 1) -> Particles:
    """``n`` equal masses at random in a sphere, at rest."""
    return _jeans.ics_uniform_sphere(n, mass, radius, seed)


def evrard(n: int, u0: float = 0.05, seed: int = 1) -> Particles:
    """The Evrard (1988) sphere, M = R = G = 1, rho = 1/(2 pi r), at rest, u = u0 (about n
    particles on a stretched glass)."""
    return _jeans.ics_gas_sphere("evrard", n, u0, seed)


def uniform_gas_sphere(n: int, u0: float = 0.05, seed: int = 1) -> Particles:
    """A uniform glass sphere of gas, M = R = 1, at rest, u = u0 (about n particles)."""
    return _jeans.ics_gas_sphere("uniform", n, u0, seed)


def polytrope(n: int, seed: int = 1) -> Particles:
    """The n = 1 polytrope, M = R = G = 1, P = K rho^2 with K = 2/pi, at rest (u from the
    Lane-Emden profile)."""
    return _jeans.ics_gas_sphere("polytrope", n, 0.0, seed)


def turbulent_cloud(particles: int = 30000, mass: float = 1.0, radius: float = 1.0,
                    virial_parameter: float = 2.0, spectral_index: float = 4.0,
                    solenoidal_fraction: float = 1.0, turbulence_grid: int = 64,
                    omega: float = 0.0, seed: int = 1, G: float = 1.0, u: float = 0.0,
                    threads: int = 0) -> Particles:
    """The turbulent cloud of ``kind = "turbulent_cloud"`` (Bate, Bonnell & Bromm 2003): about
    ``particles`` equal masses in a uniform sphere on a glass, a Gaussian random velocity field
    with ``P(k) ~ k^-spectral_index`` (``solenoidal_fraction`` 1: divergence-free .. 0:
    compressive) drawn on ``turbulence_grid`` cells per side, without net momentum, scaled to
    ``2 E_kin / |E_grav| = virial_parameter`` with ``E_grav = -3/5 G mass^2 / radius``; then a
    solid-body rotation ``omega`` about z. The keywords are the ``[initial_conditions]`` keys
    (``G`` is ``[gravity] g``; ``u`` the specific internal energy of every particle), in code
    units. Returns ``pos``, ``vel``, ``mass``, ``u``; the same bits for any ``threads``."""
    return _jeans.ics_turbulent_cloud(
        particles, mass, radius, virial_parameter, spectral_index, solenoidal_fraction,
        turbulence_grid, omega, seed, G, u, threads,
    )
