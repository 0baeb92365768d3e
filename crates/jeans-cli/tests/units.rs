//! Physical units through the whole program: a run given in `[units]` and quantities is the
//! same run as the one given in code units, its snapshots state the units, and unit
//! mistakes are refused with one line before anything is written.

#[allow(dead_code)]
mod common;
use common::{collapse_three_steps, run, run_ok, scratch, stderr, write_file};
use jeans::units::Units;
use jeans_io::hdf5_snapshot::read_snapshot;

/// Units whose conversions are exact (powers of two): 2^32 g, 4 cm and 8 cm/s (so 0.5 s),
/// with G = 1.12 in code units, so the collapse still feels its gravity.
const UNITS: &str = "[units]\nmass = \"4294967296 g\"\nlength = \"4 cm\"\nvelocity = \"8 cm/s\"\n";

#[test]
fn a_run_in_physical_units_is_the_run_in_code_units() {
    let dir = scratch("same-run");
    let g = Units::from_mass_length_time(4294967296.0, 4.0, 0.5).g_code;
    assert!((g - 1.12).abs() < 0.01, "{g}");
    // The code-unit run: the collapse example with that G.
    let code = collapse_three_steps().replace("[gravity]\n", &format!("[gravity]\ng = {g:?}\n"));
    // The same values as quantities: each code value times its unit, a power of two.
    let physical = format!("{UNITS}{}", collapse_three_steps())
        .replace("sound_speed = 0.3225", "sound_speed = \"2.58 cm/s\"")
        .replace("softening = 0.01", "softening = \"0.04 cm\"")
        .replace("t_end = 0.9", "t_end = \"0.45 s\"")
        .replace("snapshot_interval = 0.1", "snapshot_interval = \"0.05 s\"");
    assert_ne!(physical, format!("{UNITS}{}", collapse_three_steps()));
    let (a, b) = (dir.join("code"), dir.join("physical"));
    run_ok(&write_file(&dir, "code.toml", &code), &a);
    let log = stderr(&run_ok(&write_file(&dir, "physical.toml", &physical), &b));
    // The log states the units and the time in seconds (no named time unit was given).
    assert!(log.contains("jeans: units: mass 4294967296 g"), "{log}");
    assert!(log.contains("t_end = 0.4500 s"), "{log}");
    assert!(log.contains("c_s = 2.580e-5 km/s"), "{log}");
    for name in ["snapshot_0000.hdf5", "snapshot_0001.hdf5"] {
        let (sa, sb) = (
            read_snapshot(&a.join(name)).unwrap(),
            read_snapshot(&b.join(name)).unwrap(),
        );
        // Same bits in every dataset and the header; only the stated units differ.
        assert_eq!(sa.groups, sb.groups, "{name}");
        assert_eq!(sa.header, sb.header, "{name}");
        assert_eq!(
            (sa.units.mass_cgs, sa.units.length_cgs, sa.units.time_cgs),
            (1.0, 1.0, 1.0)
        );
        assert_eq!(
            (sb.units.mass_cgs, sb.units.length_cgs, sb.units.time_cgs),
            (4294967296.0, 4.0, 0.5)
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// An unknown unit, a wrong dimension, a unit without `[units]`, a bad `[units]`: one line
/// naming the file, the key and the value, and no output folder.
#[test]
fn unit_mistakes_are_one_line_and_write_nothing() {
    let dir = scratch("mistakes");
    let out = dir.join("never");
    let cases: &[(&str, &[&str])] = &[
        (
            "[units]\nmass = \"Msun\"\nlength = \"pc\"\n[hydro]\nsound_speed = \"0.19 kg\"\n",
            &[
                ":5:15: [hydro] sound_speed = \"0.19 kg\"",
                "expected a velocity (L T^-1), got M",
            ],
        ),
        (
            "[units]\nmass = \"Msun\"\nlength = \"pc\"\n[sinks]\nr_acc = \"5 furlongs\"\n",
            &["[sinks] r_acc = \"5 furlongs\"", "unknown unit 'furlongs'"],
        ),
        (
            "[time]\nt_end = \"0.3 Myr\"\n",
            &["[time] t_end = \"0.3 Myr\"", "needs a [units] section"],
        ),
        (
            "[units]\nmass = \"Msun\"\nlength = \"parsec\"\n",
            &["[units] length = \"parsec\"", "unknown unit 'parsec'"],
        ),
        (
            "[units]\nmass = \"Msun\"\nlength = \"pc\"\ntime = \"Myr\"\n[gravity]\ng = 1\n",
            &["[gravity] g = 1", "conflicts with [units]"],
        ),
    ];
    for (i, (text, needles)) in cases.iter().enumerate() {
        let o = run(&write_file(&dir, &format!("case{i}.toml"), text), &out);
        let err = stderr(&o);
        assert!(!o.status.success(), "{text:?} accepted");
        assert_eq!(err.trim().lines().count(), 1, "{text:?}: {err}");
        assert!(err.contains(&format!("case{i}.toml")), "{err}");
        for n in *needles {
            assert!(err.contains(n), "{text:?}: {n:?} missing from {err}");
        }
    }
    assert!(!out.exists(), "a refused run made its folder");
    std::fs::remove_dir_all(&dir).ok();
}
