"""Initial conditions laid out as GADGET and SWIFT write them, made with h5py, and the
check that `jeans run` read them.

    foreign_ics.py write gadget|swift OUT.hdf5
    foreign_ics.py compare gadget|swift IC.hdf5 SNAPSHOT_0000.hdf5

`write` makes a uniform periodic box of gas (jittered lattice, seed fixed): GADGET-2 style
(float32 data, uint32 IDs, no Masses dataset but MassTable[0], SmoothingLength = support
radius H, scalar BoxSize) or SWIFT style (float64, Masses, SmoothingLength = h_swift =
H / gamma_K, 3-vector BoxSize, Dimension, a /Units group in cgs of 1). `compare` checks the
run's first snapshot (t = 0) against the file: IDs, positions, velocities and masses to
float32 or float64 round-off. (Jeans solves h at t = 0 whatever the file's first guess, so
the smoothing-length conventions are checked value by value in the Rust tests of
crates/jeans-io/src/initial_conditions.rs, not here.)
"""

import sys

import h5py
import numpy as np

N_SIDE = 10
BOX = 1.0
RHO = 1.0
# Wendland C2 (the run's kernel): SWIFT's gamma_K and the eta Jeans uses by default.
GAMMA_K = 1.936492
ETA = 1.3


def lattice():
    rng = np.random.default_rng(7)
    s = BOX / N_SIDE
    g = (np.arange(N_SIDE) + 0.5) * s
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    pos += rng.uniform(-0.1 * s, 0.1 * s, pos.shape)
    vel = rng.normal(0.0, 0.05, pos.shape)
    n = len(pos)
    mass = RHO * BOX**3 / n
    support = 2.0 * ETA * (mass / RHO) ** (1.0 / 3.0)  # H = 2h, h = eta (m/rho)^(1/3)
    return pos, vel, mass, support


def write(kind, out):
    pos, vel, mass, support = lattice()
    n = len(pos)
    with h5py.File(out, "w") as f:
        h = f.create_group("Header")
        g = f.create_group("PartType0")
        if kind == "gadget":
            counts = np.array([n, 0, 0, 0, 0, 0], dtype=np.uint32)
            h.attrs["NumPart_ThisFile"] = counts
            h.attrs["NumPart_Total"] = counts
            h.attrs["NumPart_Total_HighWord"] = np.zeros(6, dtype=np.uint32)
            h.attrs["MassTable"] = np.array([mass, 0, 0, 0, 0, 0], dtype=np.float64)
            h.attrs["Time"] = 0.0
            h.attrs["Redshift"] = 0.0
            h.attrs["BoxSize"] = BOX
            h.attrs["NumFilesPerSnapshot"] = np.int32(1)
            h.attrs["Flag_Entropy_ICs"] = np.int32(0)
            g["Coordinates"] = pos.astype(np.float32)
            g["Velocities"] = vel.astype(np.float32)
            g["ParticleIDs"] = np.arange(1, n + 1, dtype=np.uint32)
            g["InternalEnergy"] = np.full(n, 1.5, dtype=np.float32)
            g["SmoothingLength"] = np.full(n, support, dtype=np.float32)
        else:
            h.attrs["BoxSize"] = np.full(3, BOX)
            h.attrs["NumPart_Total"] = np.array([n, 0, 0, 0, 0, 0, 0], dtype=np.uint32)
            h.attrs["NumPart_Total_HighWord"] = np.zeros(7, dtype=np.uint32)
            h.attrs["NumPart_ThisFile"] = np.array([n, 0, 0, 0, 0, 0, 0], dtype=np.int64)
            h.attrs["MassTable"] = np.zeros(7)
            h.attrs["Flag_Entropy_ICs"] = np.zeros(7, dtype=np.int32)
            h.attrs["NumFilesPerSnapshot"] = np.array([1], dtype=np.int32)
            h.attrs["Dimension"] = np.array([3], dtype=np.int32)
            u = f.create_group("Units")
            for name in ("mass", "length", "time", "current", "temperature"):
                sym = {"mass": "U_M", "length": "U_L", "time": "U_t", "current": "U_I", "temperature": "U_T"}[name]
                u.attrs[f"Unit {name} in cgs ({sym})"] = np.array([1.0])
            g["Coordinates"] = pos
            g["Velocities"] = vel
            g["Masses"] = np.full(n, mass)
            g["ParticleIDs"] = np.arange(1, n + 1, dtype=np.uint64)
            g["InternalEnergy"] = np.full(n, 1.5)
            g["SmoothingLength"] = np.full(n, support / GAMMA_K)
    print(f"{out}: {kind} layout, {n} gas particles, mass {mass}, support radius {support}")


def compare(kind, ic_path, snap_path):
    problems = []
    with h5py.File(ic_path, "r") as ic, h5py.File(snap_path, "r") as s:
        g, o = ic["PartType0"], s["PartType0"]
        order = np.argsort(g["ParticleIDs"][:])
        rtol = 1e-7 if kind == "gadget" else 1e-15  # float32 or float64 in the file
        if not np.array_equal(g["ParticleIDs"][:][order], o["ParticleIDs"][:]):
            problems.append("ParticleIDs differ")
        for name in ("Coordinates", "Velocities"):
            want = g[name][:][order].astype(np.float64)
            got = o[name][:]
            if got.shape != want.shape or not np.allclose(got, want, rtol=0, atol=rtol * BOX):
                problems.append(f"{name} differ by up to {np.max(np.abs(got - want))}")
        want_mass = ic["Header"].attrs["MassTable"][0] if kind == "gadget" else g["Masses"][:][order]
        if not np.allclose(o["Masses"][:], want_mass, rtol=1e-15, atol=0):
            problems.append("Masses differ")
        if float(s["Header"].attrs["Time"][0]) != 0.0:
            problems.append("the snapshot is not the t = 0 one")
        print(f"{ic_path} -> {snap_path}: {len(order)} particles compared")
    for p in problems:
        print(f"FAIL {kind}: {p}")
    print(f"{kind} initial conditions: {0 if problems else 1} passed, {1 if problems else 0} failed")
    sys.exit(1 if problems else 0)


if __name__ == "__main__":
    if sys.argv[1] == "write":
        write(sys.argv[2], sys.argv[3])
    elif sys.argv[1] == "compare":
        compare(sys.argv[2], sys.argv[3], sys.argv[4])
    else:
        sys.exit(__doc__)
