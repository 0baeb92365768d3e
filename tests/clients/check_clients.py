"""Loads a Jeans snapshot in yt, swiftsimio and pynbody and checks what each reads against
the values expected.py took from the datasets.

    check_clients.py SNAPSHOT EXPECTED.json

Each tool's values are converted to cgs by the tool itself (mass in g, density in g cm^-3,
time in s), so a wrong unit in the file fails the check. The relative tolerance is the one
in EXPECTED.json (the file stores float64). Prints one line per check and a closing
'N passed, N failed'; exits 1 on any failure.
"""

import json
import sys
import traceback
import warnings

warnings.filterwarnings("ignore")


def read_yt(path):
    import yt

    yt.set_log_level(50)
    ds = yt.load(path)
    ad = ds.all_data()
    mass = ad["PartType0", "Mass"]
    return {
        "count": int(mass.size),
        "total_mass_g": float(mass.sum().to("g")),
        "max_density_g_cm3": float(ad["PartType0", "density"].max().to("g/cm**3")),
        "time_s": float(ds.current_time.to("s")),
    }


def read_swiftsimio(path):
    import swiftsimio

    d = swiftsimio.load(path)
    mass = d.gas.masses
    return {
        "count": int(d.metadata.n_gas),
        "total_mass_g": float(mass.sum().to("g")),
        "max_density_g_cm3": float(d.gas.densities.max().to("g/cm**3")),
        "time_s": float(d.metadata.time.to("s")),
    }


def read_pynbody(path):
    import pynbody

    s = pynbody.load(path)
    gas = s.gas
    return {
        "count": len(gas),
        "total_mass_g": float(gas["mass"].in_units("g").sum()),
        "max_density_g_cm3": float(gas["rho"].in_units("g cm**-3").max()),
        "time_s": float(s.properties["time"].in_units("s")),
    }


TOOLS = {"yt": read_yt, "swiftsimio": read_swiftsimio, "pynbody": read_pynbody}
QUANTITIES = ("count", "total_mass_g", "max_density_g_cm3", "time_s")


def close(got, want, rtol):
    return abs(got - want) <= rtol * max(abs(want), 1e-300)


def main():
    path, expected_path = sys.argv[1], sys.argv[2]
    with open(expected_path) as f:
        expected = json.load(f)
    rtol = expected["rtol"]
    passed = failed = 0
    for tool, read in TOOLS.items():
        try:
            got = read(path)
        except Exception:
            traceback.print_exc()
            print(f"FAIL {tool}: cannot load {path}")
            failed += len(QUANTITIES)
            continue
        for q in QUANTITIES:
            want = expected[q]
            ok = got[q] == want if q == "count" else close(got[q], want, rtol)
            print(f"{'ok  ' if ok else 'FAIL'} {tool:10} {q:18} read {got[q]!r:24} expected {want!r}")
            passed += ok
            failed += not ok
    print(f"{path}: {passed} passed, {failed} failed")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
