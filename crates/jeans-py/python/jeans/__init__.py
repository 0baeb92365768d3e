"""Jeans's solvers for numpy arrays.

- :func:`gravity`: softened self-gravity by the fast multipole method (accelerations and
  potentials), multi-threaded, the same bits for any thread count;
- :func:`gravity_direct`: the same by compensated direct summation (the reference);
- :func:`density`: SPH summation density solved together with the smoothing length;
- :func:`neighbours`: the k nearest others of every particle, or all within a radius;
- :func:`smooth`: SPH value, gradient, divergence or curl of any particle field;
- :class:`Simulation`: a run of ``jeans run`` from a parameter file, a dict or arrays,
  stepped, read, written and checkpointed from Python (the same bits as ``jeans run``);
- :func:`render`: the pictures of ``jeans render`` (column density, slice, mass-weighted
  field) as arrays; :func:`render_snapshot` and :func:`read_snapshot` for snapshot files;
- :func:`validate`: a problem of ``jeans validate`` (its checks against the exact
  reference, and its figures);
- :mod:`jeans.ics`: initial conditions of the built-in problems (Plummer, Evrard, ...);
- :mod:`jeans.pytreegrav`: ``Accel``/``Potential`` with pytreegrav's signatures.

Every function checks its arguments and raises ``ValueError`` (bad values or shapes) or
``TypeError`` (bad types or dtypes) with a message naming the argument and the value. See
docs/python.md in the repository.
"""

from ._jeans import (
    KERNELS, Simulation, __version__, density, gravity, gravity_direct, neighbours, smooth,
)
from ._jeans import read_snapshot, render, render_snapshot, validate

__all__ = [
    "KERNELS", "Simulation", "__version__", "density", "gravity", "gravity_direct", "neighbours", "pytreegrav",
    "smooth", "ics",
]
__all__ += ["render", "render_snapshot", "read_snapshot", "bench", "validate"]


def __getattr__(name):
    # `jeans.pytreegrav`, `jeans.ics` and `jeans.bench` without importing them eagerly.
    if name in ("pytreegrav", "ics", "bench"):
        import importlib

        return importlib.import_module("." + name, __name__)
    raise AttributeError(f"module 'jeans' has no attribute {name!r}")
