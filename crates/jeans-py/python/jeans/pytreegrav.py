"""pytreegrav's ``Accel``, ``Potential``, ``AccelTarget`` and ``PotentialTarget`` on Jeans's
solvers: ``from jeans.pytreegrav import Accel, Potential`` in place of
``from pytreegrav import Accel, Potential``.

What matches pytreegrav (its frontend's signatures and conventions):

- the arguments, their order and defaults (``G=1``, ``theta=0.7``, ``method="adaptive"``:
  the tree above 1000 particles, or above 1e6 target-source pairs, brute force below);
- ``softening`` is the *support radius* ``h`` of each particle's softening kernel (None: 0),
  the field is exactly Newtonian beyond ``1.07 h`` (below) and the softened potential
  at ``r = 0`` is ``-2.8 G m / h``, as pytreegrav's M4 spline;
- potentials exclude the particle itself; coincident unsoftened pairs exert nothing; in
  ``PotentialTarget`` a source at exactly a target's position is that target (pytreegrav's
  contract: ``PotentialTarget(x, x, ...)`` is ``Potential(x, ...)``) and adds nothing;
- ``method`` is checked as pytreegrav checks it (TypeError, ValueError).

What differs, honestly:

- the softening kernel: Jeans smears each mass by the Wendland C2 kernel with
  Plummer-equivalent ``eps = h / 2.8`` (same central potential depth), whose support is
  ``3 eps = 1.07 h``; so for ``r < 1.07 h`` the pair force differs from the M4 spline's,
  by at most 7% (as r -> 0; 1.6% at h/2, 0.2% at 0.9 h); beyond it both are Newtonian. A pair of different softenings interacts through the
  mean of its two kernels (pytreegrav: the kernel of ``max(h_a, h_b)``);
- ``theta`` is the opening angle of Jeans's FMM (order 5 by default, ``order=`` to change;
  it must be in (0, 1)), not of a monopole Barnes-Hut walk: at the same theta the errors are
  far smaller (docs/python.md has the numbers);
- ``tree`` (reusing a pytreegrav ``Octree``) is not supported, and ``return_tree=True``
  returns ``None`` as the tree, as pytreegrav's brute force does; ``quadrupole`` is
  accepted and has no effect (the expansion already goes beyond quadrupoles);
- ``group_size`` (the grouping of targets in pytreegrav's walk) is accepted and has no
  effect; ``device`` must be ``"cpu"``;
- ``parallel=False`` runs on one thread, ``parallel=True`` on all cores; the results are
  the same bits either way. Results are float64.
"""

import numpy as np

from . import _jeans

__all__ = ["Accel", "Potential", "AccelTarget", "PotentialTarget", "H_PER_EPS"]

#: pytreegrav's support radius per Jeans's Plummer-equivalent softening: M4's potential at
#: r = 0 is -2.8 m/h, a Plummer sphere's -m/eps.
H_PER_EPS = 2.8

_METHODS = ["adaptive", "bruteforce", "tree"]


def _check_method(method):
    if not isinstance(method, str):
        raise TypeError("Invalid method type %s, must be str" % type(method))
    if method not in _METHODS:
        raise ValueError("Invalid method %s. Must be one of: %s" % (method, str(_METHODS)))


def _eps(softening, n, name):
    """Support radii h (None: 0) as Jeans's Plummer-equivalent eps = h / 2.8, checked."""
    if softening is None:
        return np.zeros(n)
    h = np.asarray(softening)
    if h.dtype.kind not in "fiu":
        raise TypeError(f"{name}: expected floats, got dtype {h.dtype}")
    h = h.astype(np.float64, copy=False)
    if h.ndim == 0:
        h = np.full(n, float(h))
    if h.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), one value per particle, got shape {h.shape}")
    bad = ~(np.isfinite(h) & (h >= 0))
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"{name}: particle {i} has softening = {h[i]} (must be finite and >= 0)")
    return h / H_PER_EPS


def _renamed(err, **names):
    """The library's error with pytreegrav's argument names ('mass:' -> 'm:')."""
    msg = str(err)
    for ours, theirs in names.items():
        if msg.startswith(ours + ":"):
            msg = theirs + msg[len(ours) :]
    return type(err)(msg)


def _solve(pos, m, eps, G, theta, parallel, method, n_pairs, order, names):
    threads = 0 if parallel else 1
    if method == "adaptive":
        method = "tree" if n_pairs else "bruteforce"
    try:
        if method == "bruteforce":
            return _jeans.gravity_direct(pos, m, eps, G=G, threads=threads)
        if not (0.0 < theta < 1.0):
            raise ValueError(
                f"theta = {theta}: Jeans's FMM takes an opening angle in (0, 1) "
                "(its errors at theta = 0.7 are already below pytreegrav's at 0.3)"
            )
        return _jeans.gravity(pos, m, eps, order=order, theta=theta, G=G, threads=threads)
    except (ValueError, TypeError) as e:
        raise _renamed(e, **names) from None


def _no_tree(tree):
    if tree is not None:
        raise TypeError(
            "tree: jeans.pytreegrav does not reuse trees (Jeans builds its own on every call, "
            "in a few ms per 1e5 particles); pass tree=None"
        )


def _n(pos, name):
    shape = np.shape(pos)
    if len(shape) != 2 or shape[1] != 3:
        raise ValueError(f"{name}: expected an array of shape (N, 3), got shape {tuple(shape)}")
    return shape[0]


def _check_extras(group_size, device):
    """pytreegrav's ``group_size`` (no effect here, but an int >= 1) and ``device``."""
    if isinstance(group_size, bool) or not isinstance(group_size, (int, np.integer)) or group_size < 1:
        raise ValueError(f"group_size = {group_size!r} must be an integer >= 1")
    if device != "cpu":
        raise ValueError(f"device = {device!r}: jeans.pytreegrav runs on the CPU (device='cpu')")


def _coincident_potential(pos_target, pos_source, m_source, eps_t, eps_s):
    """Per target, the potential (per unit G) of the sources at exactly its position: a
    coincident pair's softened value at r = 0, the mean of the two kernels' -1/eps (0 for
    an unsoftened one), which pytreegrav's Target functions leave out."""
    pt = np.asarray(pos_target, np.float64).reshape(-1, 3)
    ps = np.asarray(pos_source, np.float64).reshape(-1, 3)
    _, label = np.unique(np.concatenate([pt, ps]), axis=0, return_inverse=True)
    label = label.ravel()
    lt, ls = label[: len(pt)], label[len(pt) :]
    inv = lambda e: np.divide(1.0, e, out=np.zeros_like(e), where=e > 0)
    m = np.asarray(m_source, np.float64)
    mass_at = np.bincount(ls, weights=m, minlength=label.max() + 1)
    inv_at = np.bincount(ls, weights=m * inv(eps_s), minlength=label.max() + 1)
    return -0.5 * (inv(eps_t) * mass_at[lt] + inv_at[lt])


def _self(pos, m, softening, G, theta, tree, return_tree, parallel, method, order, want,
          group_size=8, device="cpu"):
    _check_method(method)
    _no_tree(tree)
    _check_extras(group_size, device)
    n = _n(pos, "pos")
    eps = _eps(softening, n, "softening")
    acc, pot = _solve(pos, m, eps, G, theta, parallel, method, n > 1000, order, {"mass": "m"})
    out = acc if want == "accel" else pot
    return (out, None) if return_tree else out


def _target(
    pos_target, pos_source, m_source, softening_target, softening_source, G, theta, tree,
    return_tree, parallel, method, order, want, group_size=8,
):
    _check_method(method)
    _no_tree(tree)
    _check_extras(group_size, "cpu")
    if pos_source is None or m_source is None:
        raise ValueError("Must pass either pos_source & m_source or source tree.")
    nt, ns = _n(pos_target, "pos_target"), _n(pos_source, "pos_source")
    eps_t = _eps(softening_target, nt, "softening_target")
    eps_s = _eps(softening_source, ns, "softening_source")
    m_source = np.asarray(m_source)
    if m_source.shape != (ns,):
        raise ValueError(
            f"m_source: expected shape ({ns},), one value per row of pos_source, "
            f"got shape {m_source.shape}"
        )
    # Targets are massless probes among the sources: they feel the field and exert none.
    pos = np.concatenate([np.asarray(pos_target, np.float64), np.asarray(pos_source, np.float64)])
    m = np.concatenate([np.zeros(nt), m_source.astype(np.float64)])
    eps = np.concatenate([eps_t, eps_s])
    acc, pot = _solve(pos, m, eps, G, theta, parallel, method, nt * ns > 10**6, order,
                      {"mass": "m_source", "pos": "pos_target/pos_source"})
    if want == "accel":
        out = acc[:nt]  # (a coincident source exerts no force: nothing to take out)
    else:
        out = pot[:nt] - G * _coincident_potential(pos_target, pos_source, m_source, eps_t, eps_s)
    return (out, None) if return_tree else out


def Accel(pos, m, softening=None, G=1.0, theta=0.7, tree=None, return_tree=False,
          parallel=False, method="adaptive", quadrupole=False, group_size=8, device="cpu",
          order=5):
    """Gravitational accelerations (N, 3) of the particles at ``pos`` with masses ``m``;
    ``softening`` is each particle's kernel support radius (pytreegrav's convention)."""
    return _self(pos, m, softening, G, theta, tree, return_tree, parallel, method, order, "accel",
                 group_size, device)


def Potential(pos, m, softening=None, G=1.0, theta=0.7, tree=None, return_tree=False,
              parallel=False, method="adaptive", quadrupole=False, group_size=8, device="cpu",
              order=5):
    """Gravitational potentials (N,) at the particles (self excluded); as :func:`Accel`."""
    return _self(pos, m, softening, G, theta, tree, return_tree, parallel, method, order, "pot",
                 group_size, device)


def AccelTarget(pos_target, pos_source, m_source, softening_target=None, softening_source=None,
                G=1.0, theta=0.7, tree=None, return_tree=False, parallel=False,
                method="adaptive", quadrupole=False, group_size=8, order=5):
    """Accelerations (N, 3) at ``pos_target`` due to the sources."""
    return _target(pos_target, pos_source, m_source, softening_target, softening_source, G,
                   theta, tree, return_tree, parallel, method, order, "accel", group_size)


def PotentialTarget(pos_target, pos_source, m_source, softening_target=None,
                    softening_source=None, G=1.0, theta=0.7, tree=None, return_tree=False,
                    parallel=False, method="adaptive", quadrupole=False, group_size=8, order=5):
    """Potentials (N,) at ``pos_target`` due to the sources (a source at exactly a target's
    position is left out, as in pytreegrav)."""
    return _target(pos_target, pos_source, m_source, softening_target, softening_source, G,
                   theta, tree, return_tree, parallel, method, order, "pot", group_size)
