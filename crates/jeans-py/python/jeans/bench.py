"""``python -m jeans.bench``: jeans.gravity against pytreegrav, jeans.density against a scipy
cKDTree density estimate, on a Plummer sphere (M = a = G = 1, jeans.ics.plummer) at
N = 1e5 and 1e6 (``--n``), printed as a Markdown table.

- Gravity: ``jeans.gravity`` (accelerations and potentials in one call) at the
  ``--gravity ORDER,THETA[,PRECISION]`` settings (by default its own p = 5, theta = 0.55,
  three with theta 0.7 or 0.8 and the fastest found with ``precision="mixed"``), against pytreegrav's ``Accel`` and ``Potential``
  (``theta=0.7, parallel=True, method="tree"``: its tree on all numba threads; and
  ``Accel`` with ``parallel=False``, pytreegrav's default, on one thread). No
  softening, so both codes approximate the same Newtonian sum; each one's force error is
  measured against that sum, computed exactly in float64 by numpy (in chunks) for a random
  subsample of ``--targets`` particles, and reported as the 50th and 99th percentiles of
  ``|a - a_exact| / |a_exact|``.
- Density: ``jeans.density`` (Wendland C2, eta = 1.3, the h-rho solve to 1e-4) against the
  standard cKDTree estimate at the same neighbour number k (jeans's mean number of particles
  within 2h, self included): the k nearest (``workers=threads``), h from the k-th
  (support 2h = its distance), ``rho = sum m W(r, h)``, vectorised numpy in chunks.
- Times: each side is run ``--repeats`` times, the two alternating, and the minimum is kept
  (the machine may be shared and noisy); pytreegrav's numba compilation is done before.
  ``--threads`` (default: all cores) for jeans and scipy; pytreegrav's parallel=True takes
  numba's thread count (NUMBA_NUM_THREADS, all cores by default).

Missing pytreegrav or scipy: that side is left out of the table.
"""

import argparse
import datetime
import os
import platform
import sys
import time

import numpy as np

from . import _jeans


def _peer(name):
    try:
        return __import__(name)
    except ImportError:
        return None


def _version(dist):
    try:
        from importlib.metadata import version

        return version(dist)
    except Exception:
        return "?"


def direct_accel(pos, mass, targets, chunk=4096):
    """Newtonian accelerations at ``pos[targets]`` from every other particle, in float64
    (the pair at r = 0, the target itself, excluded)."""
    t = pos[targets]
    acc = np.zeros((len(targets), 3))
    for a in range(0, len(pos), chunk):
        d = pos[None, a:a + chunk, :] - t[:, None, :]
        r2 = np.einsum("ijk,ijk->ij", d, d)
        with np.errstate(divide="ignore"):
            w = np.where(r2 > 0, mass[None, a:a + chunk] / (r2 * np.sqrt(r2)), 0.0)
        acc += np.einsum("ij,ijk->ik", w, d)
    return acc


def percentiles(acc, ref):
    e = np.linalg.norm(acc - ref, axis=1) / np.linalg.norm(ref, axis=1)
    return float(np.percentile(e, 50)), float(np.percentile(e, 99))


def wendland_c2(r, h):
    """W(r, h) of support 2h, as jeans.density's default kernel."""
    H = 2.0 * h
    q = r / H
    t = np.clip(1.0 - q, 0.0, None)
    return 21.0 / (2.0 * np.pi) * t**4 * (1.0 + 4.0 * q) / H**3


def ckdtree_density(pos, mass, k, workers, chunk=100_000):
    """The standard cKDTree SPH density: h_a from the distance to the k-th nearest (self
    included, support 2h), rho_a = sum over the k of m_b W(r_ab, h_a)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(pos)
    rho = np.empty(len(pos))
    h = np.empty(len(pos))
    for a in range(0, len(pos), chunk):
        d, i = tree.query(pos[a:a + chunk], k=k, workers=workers)
        hh = 0.5 * d[:, -1]
        rho[a:a + chunk] = np.sum(mass[i] * wendland_c2(d, hh[:, None]), axis=1)
        h[a:a + chunk] = hh
    return rho, h


def timed(f):
    t0, c0 = time.perf_counter(), time.process_time()
    out = f()
    return time.perf_counter() - t0, time.process_time() - c0, out


#: CPU seconds (all threads) of the fastest run of each side, filled by best_of.
CPU = {}


def best_of(repeats, sides):
    """``sides``: name -> callable. Runs them in turn ``repeats`` times; the minimum wall
    times (and the CPU time of that run, in CPU) and the last results."""
    times = {k: float("inf") for k in sides}
    results = {}
    for _ in range(repeats):
        for k, f in sides.items():
            t, c, results[k] = timed(f)
            if t < times[k]:
                times[k], CPU[k] = t, c
    return times, results


#: jeans.gravity's own (order, theta).
DEFAULT_SETTING = (5, 0.55)

#: The (order, theta[, precision]) settings of jeans.gravity timed by default: its
#: defaults, and the fastest at p99 <= 1e-3 found on the 1e6 Plummer sphere, in double and
#: mixed precision (docs/python.md).
SETTINGS = (DEFAULT_SETTING, (6, 0.7), (5, 0.7), (7, 0.8), (7, 0.8, "mixed"))


def run(ns=(100_000, 1_000_000), repeats=3, targets=1000, threads=0, seed=1, peers=True, log=None,
        settings=SETTINGS):
    """The benchmark's rows: dicts of N, task, code, settings, time and cpu (s), p50, p99,
    ratio. ``settings``: the (order, theta) pairs of jeans.gravity to time."""
    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    ptg = _peer("pytreegrav") if peers else None
    scipy = _peer("scipy") if peers else None
    workers = threads or os.cpu_count() or 1
    rows = []
    if ptg is not None:  # numba compiles on the first calls: not timed
        p = _jeans.ics_plummer(2000, 1.0, 1.0, 100.0, 5)
        ptg.Accel(p["pos"], p["mass"], None, theta=0.7, parallel=True, method="tree")
        ptg.Potential(p["pos"], p["mass"], None, theta=0.7, parallel=True, method="tree")
        ptg.Accel(p["pos"], p["mass"], None, theta=0.7, parallel=False, method="tree")
    for n in ns:
        p = _jeans.ics_plummer(n, 1.0, 1.0, 100.0, seed)
        pos, mass = p["pos"], p["mass"]
        idx = np.random.default_rng(seed).choice(n, size=min(targets, n), replace=False)
        log(f"N = {n}: direct sum at {len(idx)} targets")
        ref = direct_accel(pos, mass, idx)
        # ---- gravity
        sides = {}
        for setting in settings:
            order, theta, precision = _full(setting)
            sides[("jeans",) + tuple(setting)] = (
                lambda o=order, t=theta, pr=precision: _jeans.gravity(
                    pos, mass, order=o, theta=t, threads=threads, precision=pr))
        if ptg is not None:
            kw = dict(theta=0.7, parallel=True, method="tree")
            sides["ptg accel"] = lambda: ptg.Accel(pos, mass, None, **kw)
            sides["ptg pot"] = lambda: ptg.Potential(pos, mass, None, **kw)
            # pytreegrav's default: one thread.
            sides["ptg serial"] = lambda: ptg.Accel(pos, mass, None, theta=0.7, parallel=False,
                                                    method="tree")
        log(f"N = {n}: gravity, {repeats} alternating repeats")
        times, res = best_of(repeats, sides)
        peer_t = times.get("ptg accel")
        both_t = None if ptg is None else peer_t + times["ptg pot"]
        serial_t = times.get("ptg serial")
        for setting in settings:
            order, theta, precision = _full(setting)
            key = ("jeans",) + tuple(setting)
            label = f"p = {order}, theta = {theta:g}"
            if precision != "double":
                label += f", {precision}"
            if (order, theta, precision) == _full(DEFAULT_SETTING):
                label += " (defaults)"
            label += ", acc + pot"
            p50, p99 = percentiles(res[key][0][idx], ref)
            rows.append(dict(n=n, task="gravity", code="jeans.gravity", settings=label,
                             time=times[key], cpu=CPU[key], p50=p50, p99=p99,
                             ratio=None if peer_t is None else
                             f"{peer_t / times[key]:.1f} ({both_t / times[key]:.1f}); "
                             f"{serial_t / times[key]:.1f} serial"))
        if ptg is not None:
            p50, p99 = percentiles(res["ptg accel"][idx], ref)
            rows.append(dict(n=n, task="gravity", code=f"pytreegrav {_version('pytreegrav')}",
                             settings="Accel, theta = 0.7, parallel=True", time=peer_t,
                             cpu=CPU["ptg accel"],
                             p50=p50, p99=p99, ratio=1.0))
            p50s, p99s = percentiles(res["ptg serial"][idx], ref)
            rows.append(dict(n=n, task="gravity", code="pytreegrav",
                             settings="Accel, theta = 0.7, parallel=False (its default)",
                             time=serial_t, cpu=CPU["ptg serial"], p50=p50s, p99=p99s,
                             ratio=None))
            rows.append(dict(n=n, task="gravity", code="pytreegrav",
                             settings="Accel + Potential (what jeans.gravity returns)",
                             time=both_t, cpu=CPU["ptg accel"] + CPU["ptg pot"], p50=None,
                             p99=None, ratio=None))
        # ---- density
        log(f"N = {n}: density")
        rho, h = _jeans.density(pos, mass, threads=threads)
        k = None
        if scipy is not None:
            from scipy.spatial import cKDTree

            sub = idx
            counts = cKDTree(pos).query_ball_point(pos[sub], r=2 * h[sub], return_length=True,
                                                   workers=workers)
            k = int(round(float(np.mean(counts))))
        sides = {"jeans": lambda: _jeans.density(pos, mass, threads=threads)}
        if k is not None:
            sides["ckdtree"] = lambda: ckdtree_density(pos, mass, k, workers)
        times, res = best_of(repeats, sides)
        peer_t = times.get("ckdtree")
        rows.append(dict(n=n, task="density", code="jeans.density",
                         settings="Wendland C2, eta = 1.3, h-rho solve" + (f" (mean {k} within 2h)" if k else ""),
                         time=times["jeans"], cpu=CPU["jeans"], p50=None, p99=None,
                         ratio=None if peer_t is None else peer_t / times["jeans"]))
        if peer_t is not None:
            rho_c = res["ckdtree"][0]
            dev = np.abs(rho_c / res["jeans"][0] - 1)
            rows.append(dict(n=n, task="density", code=f"scipy {_version('scipy')} cKDTree",
                             settings=f"k = {k} nearest, workers = {workers}, h = r_k / 2, sum m W",
                             time=peer_t, cpu=CPU["ckdtree"], p50=float(np.percentile(dev, 50)),
                             p99=float(np.percentile(dev, 99)), ratio=1.0))
    return rows


def table(rows):
    def f(v, fmt):
        return "" if v is None else v if isinstance(v, str) else format(v, fmt)

    out = ["| N | task | code | settings | time (s) | CPU (s) | p50 | p99 | speed-up |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['n']:.0e} | {r['task']} | {r['code']} | {r['settings']} | "
                   f"{r['time']:.3f} | {r['cpu']:.3f} | {f(r['p50'], '.1e')} | {f(r['p99'], '.1e')} | "
                   f"{f(r['ratio'], '.1f')} |")
    return "\n".join(out)


def _full(setting):
    """(order, theta[, precision]) -> (order, theta, precision)."""
    return tuple(setting) + ("double",) * (3 - len(setting))


def _setting(text):
    """``ORDER,THETA[,PRECISION]`` -> (int, float[, str]), for --gravity."""
    try:
        parts = text.split(",")
        if len(parts) == 3 and parts[2] in ("double", "mixed"):
            return int(parts[0]), float(parts[1]), parts[2]
        order, theta = parts
        return int(order), float(theta)
    except ValueError:
        pass
    raise argparse.ArgumentTypeError(
        f"expected ORDER,THETA[,double|mixed] (e.g. 6,0.7 or 7,0.8,mixed), got {text!r}")


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m jeans.bench", description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=float, nargs="+", default=[1e5, 1e6], help="particle numbers")
    ap.add_argument("--repeats", type=int, default=3, help="alternating repeats (minimum kept)")
    ap.add_argument("--targets", type=int, default=1000, help="force-error subsample")
    ap.add_argument("--threads", type=int, default=0, help="jeans and scipy threads (0: all)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-peers", action="store_true", help="jeans alone")
    ap.add_argument("--gravity", nargs="+", metavar="ORDER,THETA[,PRECISION]", type=_setting,
                    default=list(SETTINGS), help="jeans.gravity settings to time "
                    "(default: " + " ".join(",".join(f"{v:g}" if isinstance(v, float) else str(v)
                                                     for v in s) for s in SETTINGS) + ")")
    a = ap.parse_args(argv)
    rows = run([int(n) for n in a.n], a.repeats, a.targets, a.threads, a.seed, not a.no_peers,
               settings=a.gravity)
    print(f"python -m jeans.bench {' '.join(argv if argv is not None else sys.argv[1:])}"
          f" ({datetime.date.today()}, {platform.machine()}, {os.cpu_count()} cores, "
          f"jeans {_jeans.__version__}, numpy {np.__version__})\n\n"
          "time: the fastest wall-clock time; CPU: the CPU time of that run, all threads "
          "(below 2 x time when the cores were shared); speed-up: the peer's time over this row's (gravity: pytreegrav's Accel, and in "
          "brackets its Accel + Potential, which is what one jeans.gravity call returns; then its Accel with parallel=False, its default); "
          "p50/p99: relative force error against the direct sum at the subsample, or for "
          "cKDTree the relative difference of its density from jeans.density's.\n")
    print(table(rows))
    return rows


if __name__ == "__main__":
    main()
