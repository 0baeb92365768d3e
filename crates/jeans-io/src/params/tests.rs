use super::*;

const PATH: &str = "params.toml";

/// A complete parameter file with every key set away from its default.
const EXAMPLE: &str = r#"# Sod shock tube, 3D
[simulation]
name = "sod_3d"
threads = 4

[initial_conditions]
kind = "sod"
file = "unused.hdf5"
boundary = "open"
resolution = 64
seed = 12345
lattice = "cubic"
density = 2.5
jitter = 0.1
velocity_dispersion = 0.01
particles = 5000
mass = 50.0
radius = 0.2
virial_parameter = 1.0
spectral_index = 3.0
solenoidal_fraction = 0.5
turbulence_grid = 32
omega = 0.1

[hydro]
kernel = "cubic_spline"
eta = 1.2
eos = "adiabatic"
sound_speed = 0.5
gamma = 1.4
rho_crit = 1e12
viscosity = false
alpha = 0.8
beta = 1.6
balsara = false
viscosity_switch = "cullen_dehnen"
alpha_min = 0.05
alpha_max = 1.5
alpha_decay = 0.2
h_tolerance = 1e-6
max_h_iterations = 100
wendland_bias_correction = false
external_pressure = 0.25

[gravity]
enabled = true
g = 2.0
softening = 0.05
adaptive_softening = true
order = 3
theta = 0.6
tolerance = 0.001
precision = "mixed"

[sinks]
enabled = true
rho_create = 1e6
r_acc = 0.02
r_crit = 0.04
f_acc = 0.5
softening = 0.01
sink_sink_softening = 0.005

[tree]
leaf_size = 16
split = "median"

[time]
t_end = 0.25
courant = 0.2
acceleration = 0.3
energy = 0.2
dt_min = 1e-10
dt_max = 0.01
max_steps = 100000
bins = 8

[output]
directory = "out/sod"
snapshot_interval = 0.025
snapshot_prefix = "sod"
checkpoint_every_steps = 50
checkpoint_every_minutes = 10.0
"#;

fn parse_err(text: &str) -> (usize, usize, String, String) {
    match RunParams::from_toml_str(text, PATH) {
        Err(e @ ParamError::Parse { .. }) => {
            let shown = e.to_string();
            let ParamError::Parse {
                line,
                column,
                message,
                ..
            } = e
            else {
                unreachable!()
            };
            (line, column, message, shown)
        }
        other => panic!("expected a Parse error, got {other:?}"),
    }
}

fn invalid_err(text: &str) -> (usize, String, String, String) {
    match RunParams::from_toml_str(text, PATH) {
        Err(e @ ParamError::Invalid { .. }) => {
            let shown = e.to_string();
            let ParamError::Invalid {
                line, key, value, ..
            } = e
            else {
                unreachable!()
            };
            (line, key, value, shown)
        }
        other => panic!("expected an Invalid error, got {other:?}"),
    }
}

#[test]
fn empty_file_gives_defaults() {
    assert_eq!(
        RunParams::from_toml_str("", PATH).unwrap(),
        RunParams::default()
    );
    assert_eq!(
        RunParams::from_toml_str("# only a comment\n\n", PATH).unwrap(),
        RunParams::default()
    );
    let d = RunParams::default();
    assert_eq!(d.simulation.name, "jeans");
    assert_eq!(d.hydro.gamma, 5.0 / 3.0);
    assert_eq!(d.hydro.eta, None);
    assert_eq!(d.time.dt_max, f64::INFINITY);
    assert!(d.validate("", PATH).is_ok());
}

#[test]
fn defaults_round_trip() {
    let d = RunParams::default();
    let text = d.to_toml_string();
    assert!(text.contains("dt_max = inf"), "{text}");
    assert_eq!(RunParams::from_toml_str(&text, PATH).unwrap(), d);
    // The serde Serialize impl also round-trips.
    let via_serde = toml::to_string(&d).unwrap();
    assert_eq!(RunParams::from_toml_str(&via_serde, PATH).unwrap(), d);
}

#[test]
fn full_example_parses_and_round_trips() {
    let p = RunParams::from_toml_str(EXAMPLE, PATH).unwrap();
    assert_eq!(p.simulation.name, "sod_3d");
    assert_eq!(p.simulation.threads, 4);
    assert_eq!(p.initial_conditions.kind, "sod");
    assert_eq!(p.initial_conditions.resolution, 64);
    assert_eq!(p.initial_conditions.seed, 12345);
    assert_eq!(p.initial_conditions.lattice, "cubic");
    assert_eq!(p.initial_conditions.boundary, "open");
    assert_eq!(p.hydro.kernel, "cubic_spline");
    assert_eq!(p.hydro.eta, Some(1.2));
    assert_eq!(p.hydro.gamma, 1.4);
    assert_eq!(p.hydro.rho_crit, 1e12);
    assert!(!p.hydro.viscosity && !p.hydro.balsara && !p.hydro.wendland_bias_correction);
    assert_eq!(p.hydro.external_pressure, 0.25);
    assert_eq!(p.hydro.max_h_iterations, 100);
    assert_eq!(p.tree.leaf_size, 16);
    assert_eq!(p.tree.split, "median");
    assert_eq!(p.time.dt_max, 0.01);
    assert_eq!(p.time.max_steps, 100_000);
    assert_eq!(p.time.bins, 8);
    assert_eq!(p.output.directory, "out/sod");
    assert_eq!(p.output.snapshot_prefix, "sod");
    // Every field differs from its default, so the round trip checks all.
    let d = RunParams::default();
    let (pf, df) = (p.flatten(), d.flatten());
    // [units] (which changes what the numbers mean) has its own round trip test.
    for ((k, v), (_, dv)) in pf
        .iter()
        .zip(&df)
        .filter(|((k, _), _)| !k.starts_with("units:"))
    {
        assert_ne!(v, dv, "{k} equals its default in EXAMPLE");
    }
    let again = RunParams::from_toml_str(&p.to_toml_string(), PATH).unwrap();
    assert_eq!(again, p);
}

#[test]
fn integers_are_accepted_for_floats_and_inline_tables_work() {
    let p = RunParams::from_toml_str(
        "hydro = { sound_speed = 2, eta = 1 }\ntime.dt_max = 1\n",
        PATH,
    )
    .unwrap();
    assert_eq!(p.hydro.sound_speed, 2.0);
    assert_eq!(p.hydro.eta, Some(1.0));
    assert_eq!(p.time.dt_max, 1.0);
}

#[test]
fn flatten_lists_every_parameter() {
    let flat = RunParams::default().flatten();
    assert_eq!(flat.len(), 71);
    let get = |k: &str| flat.iter().find(|(a, _)| a == k).map(|(_, v)| v.as_str());
    assert_eq!(get("simulation:name"), Some("jeans"));
    assert_eq!(get("hydro:eta"), Some("default"));
    assert_eq!(get("hydro:sound_speed"), Some("1.0"));
    assert_eq!(get("hydro:h_tolerance"), Some("0.0001"));
    assert_eq!(get("time:dt_min"), Some("1e-12"));
    assert_eq!(get("time:dt_max"), Some("inf"));
    assert_eq!(get("tree:leaf_size"), Some("12"));
    assert_eq!(get("hydro:viscosity"), Some("true"));
    assert_eq!(get("output:checkpoint_every_steps"), Some("0"));
    assert_eq!(get("output:checkpoint_every_minutes"), Some("30.0"));
    let mut keys: Vec<_> = flat.iter().map(|(k, _)| k.clone()).collect();
    keys.sort();
    keys.dedup();
    assert_eq!(keys.len(), flat.len());
}

/// The hand-written key table (entries) matches the structs' fields.
#[test]
fn key_table_matches_struct_fields() {
    let mut p = RunParams::default();
    p.hydro.eta = Some(1.0);
    let table: toml::Table = toml::from_str(&toml::to_string(&p).unwrap()).unwrap();
    let mut from_serde = Vec::new();
    for (section, v) in &table {
        for key in v.as_table().unwrap().keys() {
            from_serde.push(format!("{section}:{key}"));
        }
    }
    let mut from_entries: Vec<_> = p.flatten().into_iter().map(|(k, _)| k).collect();
    from_serde.sort();
    from_entries.sort();
    assert_eq!(from_serde, from_entries);
    let sections: Vec<_> = table.keys().cloned().collect();
    let mut expected: Vec<_> = SECTIONS.iter().map(|s| s.to_string()).collect();
    expected.sort();
    assert_eq!(sections, expected);
}

#[test]
fn unknown_key_in_each_section() {
    for section in SECTIONS {
        let text = format!("# header\n[{section}]\nbogus_key = 1\n");
        let (line, column, message, shown) = parse_err(&text);
        assert_eq!((line, column), (3, 1), "{shown}");
        assert!(message.contains("'bogus_key'"), "{shown}");
        assert!(message.contains(&format!("[{section}]")), "{shown}");
        assert!(message.contains("expected one of: "), "{shown}");
        assert!(
            shown.starts_with(&format!(
                "{PATH}:3:1: unknown key 'bogus_key' in [{section}]"
            )),
            "{shown}"
        );
    }
}

#[test]
fn unknown_key_suggests_a_fix() {
    let text = "[hydro]\nkernel = \"wendland_c2\"\nsound_sped = 1.0\n";
    let (line, _, message, shown) = parse_err(text);
    assert_eq!(line, 3);
    assert!(message.contains("did you mean 'sound_speed'?"), "{shown}");
    // A key put in the wrong section.
    let (_, _, message, shown) = parse_err("[hydro]\nt_end = 1.0\n");
    assert!(message.contains("'t_end' belongs in [time]"), "{shown}");
    // Unknown section, and a stray top-level key.
    let (line, _, message, shown) = parse_err("[time]\nt_end = 1.0\n[hydr]\nalpha = 1\n");
    assert_eq!(line, 3, "{shown}");
    assert!(message.contains("unknown section [hydr]"), "{shown}");
    assert!(message.contains("did you mean [hydro]?"), "{shown}");
    let (line, _, message, shown) = parse_err("t_end = 1.0\n");
    assert_eq!(line, 1);
    assert!(message.contains("unknown top-level key 't_end'"), "{shown}");
    assert!(message.contains("[time] t_end"), "{shown}");
    // Dotted keys and inline tables are located too.
    let (line, _, message, shown) = parse_err("\nhydro.alpah = 1\n");
    assert_eq!(line, 2, "{shown}");
    assert!(message.contains("'alpah' in [hydro]"), "{shown}");
    let (line, _, message, shown) = parse_err("\n\ntree = { leaf_size = 3, splitt = \"x\" }\n");
    assert_eq!(line, 3, "{shown}");
    assert!(message.contains("'splitt' in [tree]"), "{shown}");
}

#[test]
fn wrong_types_name_key_value_and_line() {
    let text = "[time]\nt_end = 0.3\n\ncourant = \"abc\"\n";
    let (line, column, message, shown) = parse_err(text);
    assert_eq!((line, column), (4, 11), "{shown}");
    assert_eq!(
        message, "[time] courant: invalid type: string \"abc\", expected a float",
        "{shown}"
    );
    let cases: &[(&str, &str, &[&str])] = &[
        (
            "[tree]\nleaf_size = -3\n",
            "[tree] leaf_size",
            &["-3", "non-negative integer"],
        ),
        (
            "[tree]\nleaf_size = 2.5\n",
            "[tree] leaf_size",
            &["2.5", "non-negative integer"],
        ),
        (
            "[initial_conditions]\nseed = -1\n",
            "[initial_conditions] seed",
            &["-1"],
        ),
        (
            "[simulation]\nthreads = \"all\"\n",
            "[simulation] threads",
            &["\"all\""],
        ),
        (
            "[hydro]\nviscosity = 1\n",
            "[hydro] viscosity",
            &["1", "a boolean"],
        ),
        (
            "[hydro]\nkernel = 2\n",
            "[hydro] kernel",
            &["2", "a string"],
        ),
        (
            "[hydro]\neta = \"auto\"\n",
            "[hydro] eta",
            &["\"auto\"", "a float"],
        ),
        (
            "[hydro]\nkernel = [\"a\"]\n",
            "[hydro] kernel",
            &["sequence"],
        ),
        (
            "[output]\nsnapshot_interval = true\n",
            "[output] snapshot_interval",
            &["true"],
        ),
        ("\nhydro = 3\n", "[hydro]", &["3", "a table"]),
    ];
    for (text, key, needles) in cases {
        let (line, _, message, shown) = parse_err(text);
        assert_eq!(line, 2, "{shown}");
        assert!(message.starts_with(&format!("{key}:")), "{shown}");
        for n in *needles {
            assert!(message.contains(n), "{shown} lacks {n}");
        }
    }
}

#[test]
fn sections_must_be_tables() {
    for (text, needle) in [
        (
            "[[hydro]]\nalpha = 1\n",
            "array of tables [[hydro]]; write [hydro]",
        ),
        (
            "\nhydro = [\"cubic_spline\"]\n",
            "found array [\"cubic_spline\"]",
        ),
        ("\nhydro = \"x\"\n", "found string \"x\""),
    ] {
        let (_, _, message, shown) = parse_err(text);
        assert!(message.starts_with("[hydro]: must be a table"), "{shown}");
        assert!(message.contains(needle), "{shown}");
    }
}

#[test]
fn syntax_errors_have_line_and_context() {
    let text = "[hydro]\nalpha = 1.0\nsound_speed = 1.2.3\n";
    let (line, column, message, shown) = parse_err(text);
    assert_eq!(line, 3, "{shown}");
    assert!(column > 0, "{shown}");
    assert!(
        message.starts_with("[hydro] sound_speed: TOML syntax error"),
        "{shown}"
    );
    assert!(message.contains("`sound_speed = 1.2.3`"), "{shown}");
    let (line, _, _, shown) = parse_err("[hydro]\nalpha = 1\nalpha = 2\n");
    assert_eq!(line, 3, "{shown}");
    let (line, _, _, shown) = parse_err("[time\n");
    assert_eq!(line, 1, "{shown}");
    let (line, _, _, shown) = parse_err("[time]\nt_end = \"unterminated\n");
    assert_eq!(line, 2, "{shown}");
    assert!(!shown.contains('\n'), "{shown}");
}

#[test]
fn negative_sound_speed_is_invalid() {
    let text =
        "[simulation]\nname = \"x\"\n\n[hydro]\nkernel = \"wendland_c2\"\n\nsound_speed = -1\n";
    let (line, key, value, shown) = invalid_err(text);
    assert_eq!(line, 7);
    assert_eq!(key, "hydro.sound_speed");
    assert_eq!(value, "-1");
    assert_eq!(
        shown,
        "params.toml:7: [hydro] sound_speed = -1: must be finite and > 0"
    );
}

#[test]
fn nan_is_rejected() {
    let text = "[time]\ncourant = 0.3\nt_end = nan\n";
    let (line, key, value, shown) = invalid_err(text);
    assert_eq!(
        (line, key.as_str(), value.as_str()),
        (3, "time.t_end", "nan")
    );
    assert!(
        shown.starts_with("params.toml:3: [time] t_end = nan: "),
        "{shown}"
    );
    assert!(shown.contains("NaN"), "{shown}");
    // NaN everywhere a real is read, dt_max included; inf only for dt_max.
    for (section, key) in [
        ("initial_conditions", "density"),
        ("initial_conditions", "jitter"),
        ("initial_conditions", "velocity_dispersion"),
        ("hydro", "eta"),
        ("hydro", "sound_speed"),
        ("hydro", "gamma"),
        ("hydro", "rho_crit"),
        ("hydro", "external_pressure"),
        ("hydro", "alpha"),
        ("hydro", "beta"),
        ("hydro", "alpha_min"),
        ("hydro", "alpha_max"),
        ("hydro", "alpha_decay"),
        ("hydro", "h_tolerance"),
        ("time", "t_end"),
        ("time", "courant"),
        ("time", "acceleration"),
        ("time", "energy"),
        ("time", "dt_min"),
        ("time", "dt_max"),
        ("output", "snapshot_interval"),
        ("output", "checkpoint_every_minutes"),
    ] {
        for bad in ["nan", "-nan", "+nan", "inf", "-inf"] {
            if key == "dt_max" && bad == "inf" {
                continue;
            }
            let text = format!("[{section}]\n{key} = {bad}\n");
            let (line, k, v, shown) = invalid_err(&text);
            assert_eq!((line, v.as_str()), (2, bad), "{shown}");
            assert_eq!(k, format!("{section}.{key}"));
        }
    }
    let p = RunParams::from_toml_str("[time]\ndt_max = inf\n", PATH).unwrap();
    assert_eq!(p.time.dt_max, f64::INFINITY);
}

#[test]
fn bad_names_are_invalid() {
    let text = "[hydro]\nkernel = \"wendland_c3\"\n";
    let (line, key, value, shown) = invalid_err(text);
    assert_eq!(
        (line, key.as_str(), value.as_str()),
        (2, "hydro.kernel", "\"wendland_c3\"")
    );
    let expected = "params.toml:2: [hydro] kernel = \"wendland_c3\": must be one of \
                        \"wendland_c2\", \"cubic_spline\", \"wendland_c4\", \"wendland_c6\"";
    assert!(shown.starts_with(expected), "{shown}");
    for (section, key) in [
        ("initial_conditions", "kind"),
        ("initial_conditions", "lattice"),
        ("initial_conditions", "boundary"),
        ("hydro", "eos"),
        ("hydro", "viscosity_switch"),
        ("tree", "split"),
    ] {
        let (line, k, v, shown) = invalid_err(&format!("[{section}]\n{key} = \"nope\"\n"));
        assert_eq!((line, v.as_str()), (2, "\"nope\""), "{shown}");
        assert_eq!(k, format!("{section}.{key}"));
        assert!(shown.contains("must be one of"), "{shown}");
    }
}

#[test]
fn every_range_rule() {
    let bad: &[(&str, &str, &str)] = &[
        ("initial_conditions", "resolution", "3"),
        ("initial_conditions", "resolution", "4097"),
        ("initial_conditions", "density", "0"),
        ("initial_conditions", "jitter", "-0.1"),
        ("initial_conditions", "jitter", "0.6"),
        ("initial_conditions", "velocity_dispersion", "-1"),
        ("hydro", "eta", "0.7"),
        ("hydro", "eta", "3.1"),
        ("hydro", "sound_speed", "0"),
        ("hydro", "gamma", "1"),
        ("hydro", "rho_crit", "0"),
        ("hydro", "external_pressure", "-1"),
        ("hydro", "alpha", "-0.1"),
        ("hydro", "beta", "-1"),
        ("hydro", "alpha_min", "-0.1"),
        ("hydro", "alpha_min", "1.5"),
        ("hydro", "alpha_max", "0"),
        ("hydro", "alpha_decay", "0"),
        ("hydro", "h_tolerance", "0"),
        ("hydro", "h_tolerance", "0.1"),
        ("hydro", "max_h_iterations", "0"),
        ("tree", "leaf_size", "0"),
        ("tree", "leaf_size", "1025"),
        ("time", "t_end", "-1"),
        ("time", "courant", "0"),
        ("time", "courant", "1.5"),
        ("time", "acceleration", "0"),
        ("time", "energy", "-0.3"),
        ("time", "dt_min", "0"),
        ("time", "dt_max", "0"),
        ("time", "dt_max", "1e-13"),
        ("time", "bins", "41"),
        ("output", "snapshot_interval", "0"),
        ("output", "checkpoint_every_minutes", "-1"),
    ];
    for (section, key, value) in bad {
        let text = format!("[{section}]\n{key} = {value}\n");
        let (line, k, v, shown) = invalid_err(&text);
        assert_eq!((line, v.as_str()), (2, *value), "{shown}");
        assert_eq!(k, format!("{section}.{key}"), "{shown}");
    }
    let good: &[(&str, &str, &str)] = &[
        ("initial_conditions", "resolution", "4"),
        ("initial_conditions", "resolution", "4096"),
        ("initial_conditions", "jitter", "0.5"),
        ("hydro", "eta", "0.8"),
        ("hydro", "eta", "3.0"),
        ("hydro", "alpha", "0"),
        ("hydro", "beta", "0"),
        ("hydro", "alpha_min", "1"),
        ("tree", "leaf_size", "1"),
        ("tree", "leaf_size", "1024"),
        ("time", "t_end", "0"),
        ("time", "courant", "1"),
        ("time", "dt_max", "1e-12"),
        ("time", "bins", "0"),
        ("time", "bins", "40"),
    ];
    for (section, key, value) in good {
        let text = format!("[{section}]\n{key} = {value}\n");
        assert!(RunParams::from_toml_str(&text, PATH).is_ok(), "{text}");
    }
}

#[test]
fn earliest_problem_in_the_file_is_reported() {
    let text = "[time]\nt_end = -1\n[hydro]\nsound_speed = -1\n";
    let (line, key, _, _) = invalid_err(text);
    assert_eq!((line, key.as_str()), (2, "time.t_end"));
}

#[test]
fn validate_without_source_text_reports_line_zero() {
    let mut p = RunParams::default();
    p.hydro.kernel = "gauss".to_owned();
    let err = p.validate("", "generated").unwrap_err();
    let shown = err.to_string();
    assert!(matches!(err, ParamError::Invalid { line: 0, .. }));
    assert!(
        shown.starts_with("generated: [hydro] kernel = \"gauss\": must be one of"),
        "{shown}"
    );
}

#[test]
fn from_file_reads_and_reports_io_errors() {
    let dir = std::env::temp_dir().join(format!("jeans-params-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("params.toml");
    std::fs::write(&file, EXAMPLE).unwrap();
    let p = RunParams::from_file(&file).unwrap();
    assert_eq!(p.simulation.name, "sod_3d");
    std::fs::write(&file, "[hydro]\nsound_speed = -1\n").unwrap();
    let shown = RunParams::from_file(&file).unwrap_err().to_string();
    assert!(
        shown.starts_with(&format!("{}:2: [hydro] sound_speed = -1", file.display())),
        "{shown}"
    );
    std::fs::write(&file, b"[hydro]\nkernel = \"\xff\"\n").unwrap();
    let err = RunParams::from_file(&file).unwrap_err();
    assert!(
        matches!(
            err,
            ParamError::Parse {
                line: 2,
                column: 11,
                ..
            }
        ),
        "{err}"
    );
    let missing = dir.join("missing.toml");
    let err = RunParams::from_file(&missing).unwrap_err();
    assert!(matches!(err, ParamError::Io { .. }));
    assert!(err.to_string().contains("missing.toml"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn strings_with_odd_characters_round_trip() {
    let mut p = RunParams::default();
    p.simulation.name = "a \"quoted\" \\ name\twith\nnewline \u{1} é 🚀".to_owned();
    p.output.directory = "C:\\runs\\x".to_owned();
    p.hydro.eta = Some(1.2345678901234567);
    p.hydro.rho_crit = 1.2345e300;
    p.time.dt_min = 5e-324;
    let back = RunParams::from_toml_str(&p.to_toml_string(), PATH).unwrap();
    assert_eq!(back, p);
}

const PHYSICAL: &str = r#"[units]
mass = "Msun"
length = "pc"
time = "Myr"

[initial_conditions]
density = "1e-20 g/cm^3"
velocity_dispersion = 0.5

[hydro]
sound_speed = "0.19 km/s"
rho_crit = "1e-14 g/cm^3"
external_pressure = "1e-12 dyn/cm^2"

[gravity]
enabled = true
softening = "100 au"

[sinks]
enabled = true
rho_create = "1e-12 g/cm^3"
r_acc = "5 au"

[time]
t_end = "0.3 Myr"
dt_max = "1 kyr"

[output]
snapshot_interval = "30 kyr"
"#;

#[test]
fn quantities_are_converted_to_code_units() {
    use jeans::units::cgs;
    let p = RunParams::from_toml_str(PHYSICAL, PATH).unwrap();
    let rel = |a: f64, b: f64| (a - b).abs() <= 1e-14 * b.abs();
    let density = cgs::MSUN / cgs::PC.powi(3);
    let velocity = cgs::PC / cgs::MYR;
    assert!(rel(p.initial_conditions.density, 1e-20 / density));
    // A bare number stays in code units.
    assert_eq!(p.initial_conditions.velocity_dispersion, 0.5);
    assert!(rel(p.hydro.sound_speed, 0.19e5 / velocity));
    assert!(
        (p.hydro.sound_speed - 0.1943).abs() < 1e-4,
        "{}",
        p.hydro.sound_speed
    );
    assert!(rel(p.hydro.rho_crit, 1e-14 / density));
    let pressure = cgs::MSUN / cgs::PC / cgs::MYR.powi(2);
    assert!(rel(p.hydro.external_pressure, 1e-12 / pressure));
    assert!(rel(p.gravity.softening, 100.0 * cgs::AU / cgs::PC));
    assert!(rel(p.sinks.r_acc, 5.0 * cgs::AU / cgs::PC));
    assert!(rel(p.sinks.rho_create, 1e-12 / density));
    assert_eq!(p.time.t_end, 0.3);
    assert_eq!(p.time.dt_max, 1e-3);
    assert!(rel(p.output.snapshot_interval, 0.03));
    // G follows from the units: 4.50e-3 pc^3 Msun^-1 Myr^-2.
    assert!((p.gravity.g - 4.4985e-3).abs() < 1e-6, "{}", p.gravity.g);
    let u = p.physical_units().unwrap();
    assert_eq!(
        (u.mass_name.as_str(), u.length_name.as_str()),
        ("Msun", "pc")
    );
    assert_eq!(u.time_name.as_deref(), Some("Myr"));
    // The written parameters (numbers in code units, with [units]) read back equal.
    let text = p.to_toml_string();
    assert!(text.contains("[units]\n"), "{text}");
    assert_eq!(RunParams::from_toml_str(&text, PATH).unwrap(), p);
    let via_serde = toml::to_string(&p).unwrap();
    assert_eq!(RunParams::from_toml_str(&via_serde, PATH).unwrap(), p);
}

#[test]
fn time_unit_from_velocity_or_from_g_equal_one() {
    use jeans::units::cgs;
    let p = RunParams::from_toml_str(
            "[units]\nmass = \"Msun\"\nlength = \"pc\"\nvelocity = \"km/s\"\n[hydro]\nsound_speed = \"0.2 km/s\"\n",
            PATH,
        )
        .unwrap();
    let u = p.physical_units().unwrap();
    assert_eq!(u.time_cgs, cgs::PC / 1e5);
    assert!((p.hydro.sound_speed - 0.2).abs() < 1e-15);
    assert!((p.gravity.g - 4.3009e-3).abs() < 1e-7, "{}", p.gravity.g);
    // Mass and length only: G = 1 exactly, time unit sqrt(L^3 / (G M)) = 14.9 Myr.
    let p = RunParams::from_toml_str("[units]\nmass = \"Msun\"\nlength = \"pc\"\n", PATH).unwrap();
    assert_eq!(p.gravity.g, 1.0);
    let u = p.physical_units().unwrap();
    assert!((u.time_cgs / cgs::MYR - 14.91).abs() < 0.01);
    // A bare number is in cgs; a consistent [gravity] g is accepted.
    let p = RunParams::from_toml_str(
            "[units]\nmass = 2\nlength = 4.0\ntime = \"0.5 s\"\n[gravity]\ng = \"6.6743e-8 cm^3/(g s^2)\"\n",
            PATH,
        )
        .unwrap();
    let u = p.physical_units().unwrap();
    assert_eq!((u.mass_cgs, u.length_cgs, u.time_cgs), (2.0, 4.0, 0.5));
    assert_eq!(u.mass_name, "2 g");
    assert_eq!(p.gravity.g, u.g_code);
    assert_eq!(p.gravity.g, cgs::G * 2.0 * 0.25 / 64.0);
}

#[test]
fn unit_errors_are_one_line_naming_key_and_value() {
    let cases: &[(&str, &str)] = &[
            (
                "[units]\nmass = \"Msun\"\nlength = \"pc\"\n[hydro]\nsound_speed = \"0.19 kg\"\n",
                "params.toml:5:15: [hydro] sound_speed = \"0.19 kg\": expected a velocity (L T^-1), got M",
            ),
            (
                "[units]\nmass = \"Msun\"\nlength = \"pc\"\n[sinks]\nr_acc = \"5 astro\"\n",
                "params.toml:5:9: [sinks] r_acc = \"5 astro\": unknown unit 'astro'; known units: g, kg, Msun,",
            ),
            (
                "[time]\nt_end = \"0.3 Myr\"\n",
                "params.toml:2:9: [time] t_end = \"0.3 Myr\": a value with a unit needs a [units] section",
            ),
            (
                "[units]\nmass = \"Msol\"\nlength = \"pc\"\n",
                "params.toml:2: [units] mass = \"Msol\": unknown unit 'Msol'",
            ),
            (
                "[units]\nmass = \"Msun\"\nlength = \"km/s\"\n",
                "params.toml:3: [units] length = \"km/s\": expected a length (L), got L T^-1",
            ),
            (
                "[units]\nmass = \"Msun\"\nlength = \"pc\"\ntime = \"Myr\"\nvelocity = \"km/s\"\n",
                "params.toml:5: [units] velocity = \"km/s\": give the time unit or the velocity unit, not both",
            ),
            (
                "[units]\nlength = \"pc\"\n",
                "params.toml: [units] mass = \"\": a mass and a length unit are both needed",
            ),
            (
                "[units]\nmass = \"Msun\"\nlength = \"pc\"\ntime = \"Myr\"\n[gravity]\ng = 1.0\n",
                "params.toml:6: [gravity] g = 1.0: conflicts with [units], by which G = 0.0044985",
            ),
            (
                "[units]\nmass = -1\nlength = \"pc\"\n",
                "params.toml:2: [units] mass = -1: must be finite and > 0",
            ),
            (
                "[units]\nmass = \"Msun\"\nlength = \"pc\"\n[hydro]\nsound_speed = \"-0.19 km/s\"\n",
                "params.toml:5: [hydro] sound_speed = \"-0.19 km/s\": must be finite and > 0",
            ),
        ];
    for (text, want) in cases {
        let shown = RunParams::from_toml_str(text, PATH)
            .unwrap_err()
            .to_string();
        assert!(shown.starts_with(want), "{shown}\nwanted: {want}");
        assert!(!shown.contains('\n'), "{shown}");
    }
}

/// xorshift64*: a tiny deterministic RNG for the fuzz test.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % (n.max(1) as u64)) as usize
    }
}

#[test]
fn random_mutations_never_panic() {
    const BYTES: &[u8] = b"\"'[]{}=.,-+_#\n\r\t 0123456789eEinfa.xz\\\x00\x7f\xc3\xa9\xff";
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let (mut ok, mut failed) = (0, 0);
    for _ in 0..2000 {
        let mut bytes = EXAMPLE.as_bytes().to_vec();
        for _ in 0..1 + rng.below(4) {
            let at = rng.below(bytes.len());
            match rng.below(5) {
                0 | 1 => bytes[at] = BYTES[rng.below(BYTES.len())],
                2 => bytes.insert(at, BYTES[rng.below(BYTES.len())]),
                3 => {
                    bytes.remove(at);
                }
                _ => bytes.truncate(at),
            }
            if bytes.is_empty() {
                break;
            }
        }
        let text = String::from_utf8_lossy(&bytes);
        match RunParams::from_toml_str(&text, PATH) {
            Ok(p) => {
                ok += 1;
                let _ = p.flatten();
                let back = RunParams::from_toml_str(&p.to_toml_string(), PATH);
                assert_eq!(back.ok().as_ref(), Some(&p), "round trip of:\n{text}");
            }
            Err(e) => {
                failed += 1;
                let shown = e.to_string();
                assert!(!shown.contains('\n') && !shown.contains('\r'), "{shown:?}");
                assert!(shown.starts_with("params.toml"), "{shown}");
            }
        }
    }
    assert!(ok > 50 && failed > 50, "ok {ok}, failed {failed}");
}
