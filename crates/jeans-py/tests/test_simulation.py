"""jeans.Simulation: a run from Python is the run of ``jeans run`` to the bit; restarts,
thread counts, arrays in and out, and bad input."""

import csv
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import jeans

# The `jeans` binary of the same build (run_tests.sh sets it); the comparisons with
# `jeans run` need it and are skipped only where it is not given.
JEANS_BIN = os.environ.get("JEANS_BIN")
needs_binary = pytest.mark.skipif(not JEANS_BIN, reason="JEANS_BIN (the jeans binary) not set")

SOD = """
[initial_conditions]
kind = "sod"
resolution = 12
[hydro]
eos = "adiabatic"
gamma = 1.4
[time]
t_end = 0.06
[output]
directory = "out"
snapshot_interval = 0.02
"""

# Individual time steps on three levels: random velocities spread the particles' steps.
BOX = """
[initial_conditions]
kind = "uniform_box"
resolution = 10
velocity_dispersion = 1.0
jitter = 0.1
[hydro]
eos = "adiabatic"
[time]
t_end = 0.1
bins = 3
[output]
directory = "out"
snapshot_interval = 0.05
"""

# Gravity and a barotropic EOS.
COLLAPSE = """
[initial_conditions]
kind = "collapse"
resolution = 12
[hydro]
eos = "barotropic"
sound_speed = 0.3225
rho_crit = 628.5
[gravity]
enabled = true
adaptive_softening = true
[time]
t_end = 0.1
bins = 4
[output]
directory = "out"
snapshot_interval = 0.05
"""


def write_params(tmp_path, text):
    path = tmp_path / "params.toml"
    path.write_text(text)
    return path


def interval_and_end(text):
    import tomllib  # Python >= 3.11; the comparisons are skipped on older versions

    p = tomllib.loads(text)
    return p["output"]["snapshot_interval"], p["time"]["t_end"]


@needs_binary
@pytest.mark.parametrize("text", [SOD, BOX, COLLAPSE], ids=["sod", "box_bins", "collapse_gravity"])
def test_same_bits_as_jeans_run(tmp_path, text):
    pytest.importorskip("tomllib")
    params = write_params(tmp_path, text)
    subprocess.run([JEANS_BIN, "run", str(params), "--threads", "2"], cwd=tmp_path, check=True,
                   capture_output=True)
    out = tmp_path / "out"
    interval, t_end = interval_and_end(text)
    sim = jeans.Simulation(params, threads=1)
    times = [0.0]
    while times[-1] < t_end - 1e-12:
        times.append(min(times[-1] + interval, t_end))
    for k, t in enumerate(times):
        sim.run(until=t)
        assert sim.time == pytest.approx(t, rel=1e-12)
        mine = tmp_path / f"py_{k:04d}.hdf5"
        sim.write_snapshot(mine)
        theirs = out / f"snapshot_{k:04d}.hdf5"
        assert mine.read_bytes() == theirs.read_bytes(), f"snapshot {k} at t = {t} differs"
    # The budget of the last log row, to the last digit log.csv prints (the shortest
    # representation that reads back as the same double).
    with open(out / "log.csv") as f:
        last = list(csv.DictReader(f))[-1]
    b = sim.budget()
    assert int(last["step"]) == sim.steps
    for key in ("kinetic", "thermal", "potential", "radiated", "total"):
        assert float(last[key]) == b[key], key
    # And `jeans run`'s final checkpoint resumes in Python to the same state.
    done = jeans.Simulation.resume(out / "checkpoint.jeans")
    for k, v in sim.gas.items():
        np.testing.assert_array_equal(done.gas[k], v, err_msg=k)


@pytest.mark.parametrize("text", [BOX, COLLAPSE], ids=["box_bins", "collapse_gravity"])
def test_resume_continues_with_the_same_bits(tmp_path, text):
    params = write_params(tmp_path, text)
    whole = jeans.Simulation(params)
    whole.run(until=0.05)
    ck = tmp_path / "half.jeans"
    whole.checkpoint(ck)
    whole.run(until=0.1)
    resumed = jeans.Simulation.resume(ck)
    assert resumed.time == 0.05
    resumed.run(until=0.1)
    assert resumed.steps == whole.steps
    for k, v in whole.gas.items():
        np.testing.assert_array_equal(resumed.gas[k], v, err_msg=k)
    assert resumed.budget()["total"] == whole.budget()["total"]


@pytest.mark.parametrize("text", [BOX, COLLAPSE], ids=["box_bins", "collapse_gravity"])
def test_thread_counts_give_the_same_bits(tmp_path, text):
    params = write_params(tmp_path, text)
    runs = []
    for threads in (1, 2):
        s = jeans.Simulation(params, threads=threads)
        s.run(until=0.05)
        runs.append(s.gas)
    for k in runs[0]:
        np.testing.assert_array_equal(runs[0][k], runs[1][k], err_msg=k)


def test_a_dict_is_the_file():
    text_sim = jeans.Simulation({"initial_conditions": {"kind": "sod", "resolution": 12},
                                 "hydro": {"eos": "adiabatic", "gamma": 1.4},
                                 "time": {"t_end": 0.06}})
    assert 'kind = "sod"' in text_sim.parameters
    text_sim.run(until=0.01)
    assert text_sim.time == pytest.approx(0.01, rel=1e-12)
    assert text_sim.gas["coordinates"].shape[1] == 3


def test_step_and_callback():
    sim = jeans.Simulation({"initial_conditions": {"kind": "sod", "resolution": 12},
                            "hydro": {"eos": "adiabatic", "gamma": 1.4}})
    info = sim.step()
    assert info["step"] == 1 and info["dt"] > 0 and info["time"] == sim.time
    seen = []

    def stop_after_three(i):
        seen.append(i["step"])
        return len(seen) < 3

    taken = sim.run(until=1.0, callback=stop_after_three)
    assert taken == 3 and seen == [2, 3, 4] and sim.steps == 4
    assert sim.run(until=1.0, max_steps=2) == 2
    sim.run(until=sim.time)  # nothing to do
    with pytest.raises(ValueError, match="already at t"):
        sim.step(until=sim.time)


def sound_wave(n, amplitude, times, params):
    """A standing sound wave, v_x = A c sin(2 pi x), in the isothermal periodic unit box on
    an n^3 lattice: the simulation, its density at t = 0, and the projection of v_x on
    sin(2 pi x) over A at each of ``times``."""
    x = (np.arange(n) + 0.5) / n
    pos = np.stack(np.meshgrid(x, x, x, indexing="ij"), -1).reshape(-1, 3)
    vel = np.zeros_like(pos)
    vel[:, 0] = amplitude * np.sin(2 * np.pi * pos[:, 0])
    mass = np.full(len(pos), 1.0 / len(pos))
    sim = jeans.Simulation.from_arrays(pos, vel, mass, box=1.0, params=params)
    rho0 = sim.gas["densities"]
    modes = []
    for t in times:
        sim.run(until=t)
        g = sim.gas
        s = np.sin(2 * np.pi * g["coordinates"][:, 0])
        modes.append(np.sum(g["velocities"][:, 0] * s) / np.sum(s * s) / amplitude)
    return sim, rho0, np.array(modes)


def test_arrays_in_a_sound_wave():
    # Linear theory: v(t) = A cos(omega t) sin(2 pi x) with omega = 2 pi c (c = 1). Inviscid,
    # 16 particles per wavelength on a cubic lattice, Wendland C2 at eta = 1.3: the fitted
    # omega / 2 pi was 1.063 (1.051 at 24^3, 1.047 at 32^3; 1.020 at eta = 1.6 and 1.054 at
    # 2.0), SPH's discretisation error at this neighbour number on a lattice, so the
    # tolerance is 8%: a wrong sound speed, a missing pressure term or a lost time unit are
    # far outside it. The density at rest is 1 to the kernel's error on a lattice (0.2%).
    params = {"hydro": {"eos": "isothermal", "sound_speed": 1.0, "viscosity": False}}
    times = np.linspace(0.05, 0.5, 10)
    sim, rho0, modes = sound_wave(16, 1e-3, times, params)
    assert np.allclose(rho0, 1.0, rtol=1e-2)
    omegas = np.linspace(0.5, 1.5, 20001) * 2 * np.pi
    misfit = [np.sum((np.cos(w * times) - modes) ** 2) for w in omegas]
    best = omegas[int(np.argmin(misfit))]
    assert best / (2 * np.pi) == pytest.approx(1.0, abs=0.08)
    assert min(misfit) < 1e-3  # a clean cosine: undamped and linear
    # Momentum: zero to round-off (pair forces are equal and opposite).
    assert np.abs(sim.budget()["momentum"]).max() < 1e-15
    x = sim.gas["coordinates"]
    assert x.min() >= 0.0 and x.max() < 1.0


def test_from_arrays_keeps_ids_and_order():
    rng = np.random.default_rng(3)
    n = 600
    pos = rng.random((n, 3))
    ids = rng.permutation(10 * n)[:n]
    u = np.full(n, 0.5)
    sim = jeans.Simulation.from_arrays(pos, np.zeros((n, 3)), np.full(n, 1.0 / n), u=u, ids=ids,
                                       box=1.0, params={"hydro": {"eos": "adiabatic"}})
    g = sim.gas
    order = np.argsort(ids)
    np.testing.assert_array_equal(g["particle_ids"], ids[order])
    np.testing.assert_array_equal(g["coordinates"], pos[order])
    assert np.all(g["smoothing_lengths"] > 0)


BAD = [
    (lambda: jeans.Simulation({"hydro": {"eos": "polytropic"}}), ValueError, 'eos = "polytropic"'),
    (lambda: jeans.Simulation({"hydro": {"gama": 1.4}}), ValueError, "gama"),
    (lambda: jeans.Simulation({"hydro": {"gamma": object()}}), TypeError, "params: [hydro] gamma"),
    (lambda: jeans.Simulation(3.5), TypeError, "params: expected a parameter file's path"),
    (lambda: jeans.Simulation("/nonexistent/params.toml"), ValueError, "/nonexistent/params.toml"),
    (lambda: jeans.Simulation.resume("/nonexistent/checkpoint.jeans"), ValueError,
     "/nonexistent/checkpoint.jeans"),
    (lambda: jeans.Simulation.from_arrays(np.zeros((4, 3)), np.zeros((3, 3)), np.ones(4)), ValueError,
     "vel: expected shape (4, 3)"),
    (lambda: jeans.Simulation.from_arrays(np.random.default_rng(0).random((8, 3)), np.zeros((8, 3)),
                                          np.r_[np.ones(5), -2.0, np.ones(2)]), ValueError,
     "particle 5 has mass = -2"),
    (lambda: jeans.Simulation.from_arrays(np.random.default_rng(0).random((8, 3)), np.zeros((8, 3)),
                                          np.ones(8), params={"hydro": {"eos": "adiabatic"}}), ValueError,
     "internal energy"),
    (lambda: jeans.Simulation.from_arrays(np.zeros((3, 3)), np.zeros((3, 3)), np.ones(3), ids=[1, 2, 1]),
     ValueError, "ids: 1 appears more than once"),
    (lambda: jeans.Simulation(threads=-1), ValueError, "threads = -1"),
]


@pytest.mark.parametrize("call, exc, fragment", BAD)
def test_bad_input_is_named(call, exc, fragment):
    with pytest.raises(exc) as e:
        call()
    assert fragment in str(e.value)


def test_checkpoint_inside_a_cycle_is_refused(tmp_path):
    sim = jeans.Simulation(write_params(tmp_path, BOX))
    sim.step()
    assert not sim.synchronised  # the finest bin's first tick
    with pytest.raises(RuntimeError, match="inside a cycle"):
        sim.checkpoint(tmp_path / "ck.jeans")


def test_sinks_from_arrays_on_a_kepler_orbit():
    # Two sinks of 0.5 (G = 1) on a = 1, e = 0.5, no gas: the period is 2 pi. Started at
    # apocentre (separation 1.5, relative speed sqrt(G M (1 - e) / (a (1 + e)))). After one
    # period (133 steps at the encounter step) the leapfrog's phase error had moved the
    # relative vector by 1.2e-3 and the energy by 7.6e-8: tolerances 5e-3 and 1e-6.
    m, a, e = 0.5, 1.0, 0.5
    r_apo = a * (1 + e)
    v_apo = np.sqrt(2 * m * (1 - e) / (a * (1 + e)))
    pos = np.array([[-r_apo / 2, 0, 0], [r_apo / 2, 0, 0]])
    vel = np.array([[0, -v_apo / 2, 0], [0, v_apo / 2, 0]])
    params = {"gravity": {"enabled": True}, "sinks": {"enabled": True, "r_acc": 0.01, "rho_create": 1e10,
                                                       "softening": 0.0, "sink_sink_softening": 0.0}}
    sim = jeans.Simulation.from_arrays(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0),
                                       sinks={"pos": pos, "vel": vel, "mass": np.full(2, m)},
                                       params=params)
    e0 = sim.budget()["total"]
    assert e0 == pytest.approx(-m * m / (2 * a), rel=1e-12)
    sim.run(until=2 * np.pi)
    s = sim.sinks
    rel = s["coordinates"][1] - s["coordinates"][0]
    assert np.allclose(rel, [r_apo, 0, 0], atol=5e-3)
    assert abs(sim.budget()["total"] / e0 - 1) < 1e-6
    assert list(s["particle_ids"]) == [0, 1]
    np.testing.assert_allclose(s["masses"], m)
    np.testing.assert_allclose(s["accretion_radii"], 0.01)


def test_bad_sinks_are_named():
    one = {"pos": np.zeros((1, 3)), "vel": np.zeros((1, 3)), "mass": np.ones(1)}
    on = {"gravity": {"enabled": True}, "sinks": {"enabled": True, "rho_create": 1e10, "r_acc": 0.01}}
    empty = (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
    with pytest.raises(ValueError, match="enabled = false"):
        jeans.Simulation.from_arrays(*empty, sinks=one)
    with pytest.raises(ValueError, match='sinks: unknown key "spin"'):
        jeans.Simulation.from_arrays(*empty, sinks=dict(one, spin=np.zeros((1, 3))), params=on)
    with pytest.raises(ValueError, match="sinks mass: particle 0 has mass = -1"):
        jeans.Simulation.from_arrays(*empty, sinks=dict(one, mass=-np.ones(1)), params=on)
    with pytest.raises(ValueError, match="sinks vel: expected shape"):
        jeans.Simulation.from_arrays(*empty, sinks=dict(one, vel=np.zeros((2, 3))), params=on)
