"""The values a Jeans snapshot holds, read with h5py straight from its datasets, in cgs.

    expected.py SNAPSHOT OUT.json [--count N] [--time T]

Writes the gas particle count, total gas mass [g], maximum gas density [g cm^-3] and time
[s] that the three clients must reproduce. --count and --time are the run's own values
(from its log lines); they are checked against the file here, so the expected values do
not rest on h5py alone.
"""

import argparse
import json
import sys

import h5py
import numpy as np

# Jeans's code units, CODE_UNITS in crates/jeans-io/src/snapshot.rs: 1 g, 1 cm, 1 s. The
# expected cgs values use these, not the file's /Units, so a wrong unit in the file fails.
CODE_UNITS = {"Unit mass in cgs (U_M)": 1.0, "Unit length in cgs (U_L)": 1.0, "Unit time in cgs (U_t)": 1.0}
# The file stores float64 (checked below); these tolerances leave room for sums taken in
# another order (about 1e-13 for 1e4 particles) and for unit conversions, nothing more.
RTOL = 1e-10


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("snapshot")
    ap.add_argument("out")
    ap.add_argument("--count", type=int)
    ap.add_argument("--time", type=float)
    a = ap.parse_args()
    with h5py.File(a.snapshot, "r") as f:
        for name, value in CODE_UNITS.items():
            stored = float(f["Units"].attrs[name][0])
            if stored != value:
                sys.exit(f"{a.snapshot}: /Units {name} = {stored}, Jeans's code units say {value}")
        u_m, u_l, u_t = CODE_UNITS.values()
        gas = f["PartType0"]
        for name in ("Masses", "Densities"):
            if gas[name].dtype != np.float64:
                sys.exit(f"{a.snapshot}: /PartType0/{name} is {gas[name].dtype}, expected float64")
        count = int(f["Header"].attrs["NumPart_ThisFile"][0])
        if gas["Masses"].shape[0] != count:
            sys.exit(f"{a.snapshot}: {gas['Masses'].shape[0]} masses for NumPart_ThisFile[0] = {count}")
        time_code = float(f["Header"].attrs["Time"][0])
        expected = {
            "snapshot": a.snapshot,
            "dtype": "float64",
            "rtol": RTOL,
            "count": count,
            "total_mass_g": float(np.sum(gas["Masses"][:], dtype=np.float64)) * u_m,
            "max_density_g_cm3": float(np.max(gas["Densities"][:])) * u_m / u_l**3,
            "time_s": time_code * u_t,
        }
    problems = []
    if a.count is not None and a.count != count:
        problems.append(f"the run logged {a.count} particles, the file holds {count}")
    if a.time is not None and abs(a.time - time_code) > RTOL * max(abs(a.time), 1e-300):
        problems.append(f"the run logged t = {a.time}, the file says Time = {time_code}")
    if problems:
        sys.exit(f"{a.snapshot}: " + "; ".join(problems))
    with open(a.out, "w") as out:
        json.dump(expected, out, indent=1)
    print(f"expected ({a.snapshot}): {json.dumps(expected)}")


if __name__ == "__main__":
    main()
