"""A cloud set up in physical units: yt, swiftsimio and pynbody must each read its total
gas mass in Msun and its radius (the farthest particle from the centre of mass) in pc, and
these must match the parameters (tests/clients/cloud_units.toml) and the datasets.

    cloud.py SNAPSHOT MASS_MSUN RADIUS_PC [MASS_UNIT_MSUN LENGTH_UNIT_PC]

(the code units in Msun and pc; by default MASS_MSUN and RADIUS_PC, a cloud of mass 1 and
radius 1 in code units)

The expected values are the code values h5py reads times the units the parameters name,
from the constants here (not from the file's /Units), so a wrong unit in the file fails.
The clients convert with their own constants (yt's Msun is 1.98841586e33 g, pynbody's
1.98842e33 g, against IAU 1.98841e33 here), hence the tolerance of 1e-5; a wrong unit in the
file is off by far more. The outermost particle of the glass sphere is within 3% of the
set-up radius.
"""

import sys
import traceback
import warnings

import h5py
import numpy as np

warnings.filterwarnings("ignore")

MSUN_G = 1.98841e33
PC_CM = 1.495978707e13 * 648000 / np.pi
RTOL = 1e-5


def radius(pos, mass):
    com = np.sum(pos * mass[:, None], axis=0) / np.sum(mass)
    return float(np.max(np.linalg.norm(pos - com, axis=1)))


def read_yt(path):
    import yt

    yt.set_log_level(50)
    ad = yt.load(path).all_data()
    m = ad["PartType0", "Mass"].to("Msun").value
    x = ad["PartType0", "Coordinates"].to("pc").value
    return float(m.sum()), radius(x, m)


def read_swiftsimio(path):
    import swiftsimio

    d = swiftsimio.load(path)
    m = d.gas.masses.to("Msun").value
    x = d.gas.coordinates.to("pc").value
    return float(m.sum()), radius(x, m)


def read_pynbody(path):
    import pynbody

    gas = pynbody.load(path).gas
    m = np.asarray(gas["mass"].in_units("Msol"))
    x = np.asarray(gas["pos"].in_units("pc"))
    return float(m.sum()), radius(x, m)


def main():
    path, mass_msun, radius_pc = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
    # The code units in Msun and pc; by default those of a cloud of code mass and radius 1.
    mass_unit = float(sys.argv[4]) if len(sys.argv) > 4 else mass_msun
    length_unit = float(sys.argv[5]) if len(sys.argv) > 5 else radius_pc
    with h5py.File(path, "r") as f:
        m = f["PartType0"]["Masses"][:]
        x = f["PartType0"]["Coordinates"][:]
    want_mass = float(np.sum(m)) * mass_unit
    want_radius = radius(x, m) * length_unit
    passed = failed = 0

    def check(what, ok, text):
        nonlocal passed, failed
        print(f"{'ok  ' if ok else 'FAIL'} {what}: {text}")
        passed += ok
        failed += not ok

    # The set-up itself: the parameters' mass and radius.
    check("h5py", abs(want_mass - mass_msun) <= 1e-9 * mass_msun, f"total mass {want_mass} Msun, parameters {mass_msun}")
    check("h5py", abs(want_radius - radius_pc) <= 0.03 * radius_pc, f"radius {want_radius} pc, parameters {radius_pc}")
    for tool, read in {"yt": read_yt, "swiftsimio": read_swiftsimio, "pynbody": read_pynbody}.items():
        try:
            got_mass, got_radius = read(path)
        except Exception:
            traceback.print_exc()
            check(tool, False, f"cannot load {path}")
            continue
        check(tool, abs(got_mass - want_mass) <= RTOL * want_mass, f"total mass {got_mass!r} Msun, expected {want_mass!r}")
        check(tool, abs(got_radius - want_radius) <= RTOL * want_radius, f"radius {got_radius!r} pc, expected {want_radius!r}")
    print(f"{path}: {passed} passed, {failed} failed")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
