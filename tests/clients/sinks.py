"""Loads a Jeans snapshot with sinks (PartType3) in yt, swiftsimio and pynbody and checks
what each makes of them against the datasets as h5py reads them.

    sinks.py SNAPSHOT

The file is in Jeans's code units (1 g, 1 cm, 1 s), so the h5py values are cgs; each tool
converts to cgs itself where it knows the unit. What each tool does with PartType3:
- yt: particle type "PartType3" with every dataset as a field; units only for the fields
  its SWIFT frontend knows (Mass, Coordinates, Velocities), the others dimensionless;
- swiftsimio: `data.sinks`, every dataset with the unit its attributes state;
- pynbody: PartType3 joins the `dm` family by default ([gadgethdf-type-mapping], used for
  SWIFT files too); a config.ini mapping PartType3 to `bh` reads them on their own.
Prints one line per check and a closing 'N passed, N failed'; exits 1 on any failure.
"""

import os
import subprocess
import sys
import tempfile
import traceback
import warnings

import h5py
import numpy as np

warnings.filterwarnings("ignore")
RTOL = 1e-12


def from_h5py(path):
    with h5py.File(path, "r") as f:
        assert f["Code"].attrs["Code"] in (b"Jeans", "Jeans"), "not a Jeans snapshot"
        for k in ("Unit mass in cgs (U_M)", "Unit length in cgs (U_L)", "Unit time in cgs (U_t)"):
            assert float(np.ravel(f["Units"].attrs[k])[0]) == 1.0, f"/Units {k} is not 1"
        counts = [int(x) for x in f["Header"].attrs["NumPart_ThisFile"]]
        # Periodic: no Header/Shift to undo before comparing coordinates.
        assert int(np.ravel(f["Header"].attrs["Periodic"])[0]) == 1, "expected a periodic box"
        g = f["PartType3"]
        sinks = {k: np.array(g[k]) for k in g}
        dm_mass = float(np.sum(f["PartType1"]["Masses"])) if "PartType1" in f else 0.0
    return counts, sinks, dm_mass


def yt_sinks(path):
    import yt

    yt.set_log_level(50)
    ds = yt.load(path)
    ad = ds.all_data()
    return {
        "count": int(ad["PartType3", "Mass"].size),
        "mass_g": ad["PartType3", "Mass"].to("g").value,
        "pos_cm": ad["PartType3", "Coordinates"].to("cm").value,
        "ids": ad["PartType3", "ParticleIDs"].value.astype(np.uint64),
        "r_acc": ad["PartType3", "AccretionRadii"].value,
    }


def swiftsimio_sinks(path):
    import swiftsimio

    d = swiftsimio.load(path)
    s = d.sinks
    return {
        "count": int(d.metadata.n_sinks),
        "mass_g": s.masses.to("g").value,
        "pos_cm": s.coordinates.to("cm").value,
        "ids": np.array(s.particle_ids.value, dtype=np.uint64),
        "r_acc_cm": s.accretion_radii.to("cm").value,
        "birth_s": s.birth_times.to("s").value,
        "spin_cgs": s.swallowed_angular_momentum.to("g*cm**2/s").value,
        "accreted_g": s.accreted_masses.to("g").value,
    }


PYNBODY_DEFAULT = """
import sys, warnings; warnings.filterwarnings("ignore")
import numpy as np, pynbody
s = pynbody.load(sys.argv[1])
print(len(s.dm), float(s.dm["mass"].in_units("g").sum()), "bh" in [f.name for f in s.families()])
"""

PYNBODY_BH = """
import sys, warnings; warnings.filterwarnings("ignore")
import numpy as np, pynbody
s = pynbody.load(sys.argv[1])
print(len(s.bh), " ".join(repr(float(m)) for m in s.bh["mass"].in_units("g")), " ".join(str(int(i)) for i in s.bh["iord"]))
"""

# What a user writes to read PartType3 as its own family: pynbody reads config.ini from
# the working folder.
PYNBODY_CONFIG = """[gadgethdf-type-mapping]
gas: PartType0
dm: PartType1, PartType2
star: PartType4
bh: PartType5, PartType3
"""


def pynbody_run(script, path, config=None):
    with tempfile.TemporaryDirectory() as d:
        if config:
            with open(os.path.join(d, "config.ini"), "w") as f:
                f.write(config)
        out = subprocess.run([sys.executable, "-c", script, os.path.abspath(path)], cwd=d,
                             capture_output=True, text=True, timeout=600)
        if out.returncode != 0:
            raise RuntimeError(out.stderr)
        return out.stdout.split()


def main():
    path = sys.argv[1]
    counts, want, dm_mass = from_h5py(path)
    n = counts[3]
    checks = []

    def check(name, ok, got, expected):
        checks.append(bool(ok))
        print(f"{'ok  ' if ok else 'FAIL'} {name:42} read {got!r} expected {expected!r}")

    def close(a, b):
        return np.shape(a) == np.shape(b) and np.allclose(a, b, rtol=RTOL, atol=0.0)

    check("h5py Header NumPart_ThisFile[3]", n == len(want["Masses"]) and n > 0, n, len(want["Masses"]))
    try:
        y = yt_sinks(path)
        check("yt PartType3 count", y["count"] == n, y["count"], n)
        check("yt PartType3 Mass [g]", close(y["mass_g"], want["Masses"]), y["mass_g"].tolist(), want["Masses"].tolist())
        check("yt PartType3 Coordinates [cm]", close(y["pos_cm"], want["Coordinates"]), "...", "h5py")
        check("yt PartType3 ParticleIDs", np.array_equal(y["ids"], want["ParticleIDs"]), y["ids"].tolist(), want["ParticleIDs"].tolist())
        check("yt PartType3 AccretionRadii (no unit)", close(y["r_acc"], want["AccretionRadii"]), y["r_acc"].tolist(), want["AccretionRadii"].tolist())
    except Exception:
        traceback.print_exc()
        check("yt loads PartType3", False, "exception", "fields")
    try:
        s = swiftsimio_sinks(path)
        check("swiftsimio metadata.n_sinks", s["count"] == n, s["count"], n)
        check("swiftsimio sinks.masses [g]", close(s["mass_g"], want["Masses"]), s["mass_g"].tolist(), want["Masses"].tolist())
        check("swiftsimio sinks.coordinates [cm]", close(s["pos_cm"], want["Coordinates"]), "...", "h5py")
        check("swiftsimio sinks.particle_ids", np.array_equal(s["ids"], want["ParticleIDs"]), s["ids"].tolist(), want["ParticleIDs"].tolist())
        check("swiftsimio sinks.accretion_radii [cm]", close(s["r_acc_cm"], want["AccretionRadii"]), s["r_acc_cm"].tolist(), want["AccretionRadii"].tolist())
        check("swiftsimio sinks.birth_times [s]", close(s["birth_s"], want["BirthTimes"]), s["birth_s"].tolist(), want["BirthTimes"].tolist())
        check("swiftsimio sinks.swallowed_angular_momentum", close(s["spin_cgs"], want["SwallowedAngularMomentum"]), "...", "h5py")
        check("swiftsimio sinks.accreted_masses [g]", close(s["accreted_g"], want["AccretedMasses"]), s["accreted_g"].tolist(), want["AccretedMasses"].tolist())
    except Exception:
        traceback.print_exc()
        check("swiftsimio loads sinks", False, "exception", "data.sinks")
    try:
        count, mass, has_bh = pynbody_run(PYNBODY_DEFAULT, path)
        want_dm = counts[1] + n
        want_mass = dm_mass + float(np.sum(want["Masses"]))
        check("pynbody default: sinks join dm (count)", int(count) == want_dm and has_bh == "False", int(count), want_dm)
        check("pynbody default: dm mass [g] incl. sinks", abs(float(mass) - want_mass) <= RTOL * want_mass, float(mass), want_mass)
        out = pynbody_run(PYNBODY_BH, path, PYNBODY_CONFIG)
        got_n = int(out[0])
        got_m = np.array([float(x) for x in out[1:1 + got_n]])
        got_ids = np.array([int(x) for x in out[1 + got_n:]], dtype=np.uint64)
        check("pynbody PartType3 -> bh: count", got_n == n, got_n, n)
        check("pynbody PartType3 -> bh: masses [g]", close(got_m, want["Masses"]), got_m.tolist(), want["Masses"].tolist())
        check("pynbody PartType3 -> bh: iord", np.array_equal(got_ids, want["ParticleIDs"]), got_ids.tolist(), want["ParticleIDs"].tolist())
    except Exception:
        traceback.print_exc()
        check("pynbody loads the file", False, "exception", "families")
    passed = sum(checks)
    failed = len(checks) - passed
    print(f"{path}: {passed} passed, {failed} failed")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
