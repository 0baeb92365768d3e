//! Sinks in snapshots (SWIFT's PartType3): written and read back bit for bit, sink-free
//! snapshots byte for byte as before, bad sink data refused in one line.
//!
//! `JEANS_SINK_SNAPSHOT=PATH cargo test -p jeans-io --test sink_snapshot -- --ignored`
//! writes the small snapshot with sinks that tests/clients/run.sh opens in yt, swiftsimio
//! and pynbody.

use jeans::boundary::Boundary;
use jeans::kernel::KernelKind;
use jeans::sinks::{Sink, Sinks};
use jeans::Particles;
use jeans_io::hdf5_snapshot::{
    read_raw, read_snapshot, write_snapshot, AttrValue, DatasetValues, Snapshot,
};
use jeans_io::initial_conditions::{read_initial_conditions, BoundaryChoice, IcOptions};
use jeans_io::snapshot::{
    particles_from_file, snapshot, snapshot_with_sinks, SnapshotMeta, CODE_UNITS,
};
use std::path::{Path, PathBuf};

/// Every field distinct and irregular, so a swapped or dropped value shows.
fn particles(n: usize, seed: f64, first_id: u64) -> Particles {
    let mut p = Particles::with_len(n);
    let mut x = seed;
    let mut next = || {
        x = (x * 1.618_033_988_749_895 + 0.1).fract();
        x
    };
    for i in 0..n {
        // IDs out of order: the writer sorts them.
        p.id[i] = first_id + ((7 * i) % n) as u64;
        p.pos[i] = [next(), next(), next()];
        p.vel[i] = [next() - 0.5, next() - 0.5, next() - 0.5];
        p.acc[i] = [next(), next(), next()];
        p.mass[i] = 0.5 + next();
        p.h[i] = 0.1 + 0.1 * next();
        p.u[i] = next();
        p.rho[i] = 1.0 + next();
        p.pressure[i] = next();
        p.pot[i] = -next();
    }
    p
}

fn meta(boundary: Boundary) -> SnapshotMeta<'static> {
    SnapshotMeta {
        time: 0.375,
        boundary,
        kernel: KernelKind::WendlandC2,
        gamma: 5.0 / 3.0,
        run_name: "sink-io test",
        units: CODE_UNITS,
        parameters: vec![("time:t_end".into(), "1.0".into())],
    }
}

/// FNV-1a, 64 bit: a fixed hash with no dependency.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("jeans-sink-snapshot-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn bytes_of(snap: &Snapshot, name: &str) -> Vec<u8> {
    let path = temp(name);
    write_snapshot(&path, snap).unwrap();
    let b = std::fs::read(&path).unwrap();
    std::fs::remove_file(&path).unwrap();
    b
}

/// `n` sinks, IDs out of order, every field distinct; inside the unit box.
fn sinks(n: usize, seed: f64) -> Sinks {
    let mut s = Sinks::default();
    let mut x = seed;
    let mut next = || {
        x = (x * 1.618_033_988_749_895 + 0.1).fract();
        x
    };
    for i in 0..n {
        s.push(Sink {
            id: 9000 - 10 * i as u64,
            pos: [next(), next(), next()],
            vel: [next() - 0.5, next() - 0.5, next() - 0.5],
            mass: 1.0 + next(),
            r_acc: 0.01 + 0.05 * next(),
            spin: [next() - 0.5, next() - 0.5, next() - 0.5],
            accreted_mass: next(),
            formation_time: 0.3 * next(),
            acc: [next(), next(), next()],
            pot: -next(),
        });
    }
    s
}

/// The sinks in ID order, as a snapshot stores them.
fn by_id(s: &Sinks) -> Sinks {
    let mut out = Sinks::default();
    for i in s.id_order() {
        out.push(s.get(i));
    }
    out
}

/// Every field's bits, so that -0.0 against 0.0 or a last-bit change shows.
fn sink_bits(s: &Sinks) -> Vec<u64> {
    let mut b = s.id.clone();
    for v in [&s.pos, &s.vel, &s.spin, &s.acc] {
        b.extend(v.iter().flatten().map(|x| x.to_bits()));
    }
    for f in [
        &s.mass,
        &s.r_acc,
        &s.accreted_mass,
        &s.formation_time,
        &s.pot,
    ] {
        b.extend(f.iter().map(|x| x.to_bits()));
    }
    b
}

/// The sink-free snapshots hash as the writer at 4fb4ef6 made them (computed there by this
/// test's inputs, with `code_version` fixed so that a version bump does not count), and
/// `snapshot_with_sinks` with no sinks gives the same bytes.
#[test]
fn sink_free_snapshot_bytes_are_unchanged() {
    let gas = particles(40, 0.3, 100);
    let coll = particles(7, 0.7, 500);
    let expected = [
        ("open", "gas", 41918, 0x7e5f_6807_864b_057f_u64),
        ("open", "gas+coll", 58211, 0x7bf6_0d82_d158_fe39),
        ("periodic", "gas", 41918, 0xd8f1_8b59_6826_c01c),
        ("periodic", "gas+coll", 58211, 0x238b_9aad_4de3_6592),
    ];
    for (bname, cname, len, hash) in expected {
        let b = match bname {
            "open" => Boundary::Open,
            _ => Boundary::Periodic([1.0; 3]),
        };
        let c = match cname {
            "gas" => Particles::default(),
            _ => coll.clone(),
        };
        let mut old = snapshot(&gas, &c, &meta(b));
        let mut new = snapshot_with_sinks(&gas, &c, &Sinks::default(), &meta(b));
        for s in [&mut old, &mut new] {
            s.header.code_version = "fixed".into();
        }
        assert_eq!(old, new);
        let bytes = bytes_of(&old, &format!("{bname}-{cname}.hdf5"));
        assert_eq!(
            (bytes.len(), fnv1a(&bytes)),
            (len, hash),
            "{bname} {cname}: {:#018x}",
            fnv1a(&bytes)
        );
        assert_eq!(bytes_of(&new, "new.hdf5"), bytes);
    }
}

fn write_and_read(
    name: &str,
    gas: &Particles,
    coll: &Particles,
    s: &Sinks,
    b: Boundary,
) -> (PathBuf, jeans_io::snapshot::SnapshotParticles) {
    let path = temp(name);
    let snap = snapshot_with_sinks(gas, coll, s, &meta(b));
    write_snapshot(&path, &snap).unwrap();
    // The HDF5 layer is lossless for the sink group too.
    assert_eq!(read_snapshot(&path).unwrap(), snap);
    let read = particles_from_file(&path, KernelKind::WendlandC2).unwrap();
    (path, read)
}

#[test]
fn gas_collisionless_and_sinks_round_trip_bit_for_bit() {
    let gas = particles(40, 0.3, 100);
    let coll = particles(7, 0.7, 500);
    let s = sinks(3, 0.55);
    let want = by_id(&s);
    // Periodic: no coordinate shift, so every value comes back bit for bit.
    let (path, read) = write_and_read(
        "periodic.hdf5",
        &gas,
        &coll,
        &s,
        Boundary::Periodic([1.0; 3]),
    );
    assert_eq!(sink_bits(&read.sinks), sink_bits(&want));
    assert_eq!(read.sinks, want);
    let mut gas_sorted = read.gas.id.clone();
    gas_sorted.sort();
    assert_eq!(read.gas.id, gas_sorted);
    assert_eq!(read.gas.len(), 40);
    assert_eq!(read.collisionless.len(), 7);
    let gi = |id: u64| gas.id.iter().position(|&x| x == id).unwrap();
    for (k, &id) in read.gas.id.iter().enumerate() {
        let i = gi(id);
        assert_eq!(read.gas.pos[k], gas.pos[i]);
        assert_eq!(read.gas.mass[k].to_bits(), gas.mass[i].to_bits());
        assert_eq!(read.gas.u[k].to_bits(), gas.u[i].to_bits());
    }
    // Header counts: entry 3 is the number of sinks; SWIFT's "sinks" policy is on.
    let raw = read_raw(&path, &[]).unwrap();
    let header = raw.iter().find(|g| g.name == "Header").unwrap();
    assert_eq!(
        header.attr("NumPart_ThisFile"),
        Some(&AttrValue::I64Array(vec![40, 7, 0, 3, 0, 0, 0]))
    );
    assert_eq!(
        header.attr("NumPart_Total"),
        Some(&AttrValue::U32Array(vec![40, 7, 0, 3, 0, 0, 0]))
    );
    let policy = raw.iter().find(|g| g.name == "Policy").unwrap();
    assert_eq!(
        policy.attr("sinks").and_then(|v| v.to_i64s()),
        Some(vec![1])
    );
    // SWIFT's names (src/sink/*/sink_io.h) and Jeans's own, with unit exponents.
    let snap = read_snapshot(&path).unwrap();
    let g = snap.groups.iter().find(|g| g.part_type == 3).unwrap();
    let names: Vec<&str> = g.datasets.iter().map(|d| d.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "Coordinates",
            "Velocities",
            "Masses",
            "ParticleIDs",
            "SmoothingLengths",
            "AccretionRadii",
            "SwallowedAngularMomentum",
            "BirthTimes",
            "AccretedMasses",
            "Accelerations",
            "Potentials"
        ]
    );
    let spin = g
        .datasets
        .iter()
        .find(|d| d.name == "SwallowedAngularMomentum")
        .unwrap();
    assert_eq!(
        (spin.units.mass, spin.units.length, spin.units.time),
        (1.0, 2.0, -1.0)
    );
    let birth = g.datasets.iter().find(|d| d.name == "BirthTimes").unwrap();
    assert_eq!(
        (birth.units.mass, birth.units.length, birth.units.time),
        (0.0, 0.0, 1.0)
    );

    // Open: the shift is undone to round-off in the positions; everything else is exact.
    let (_, read) = write_and_read("open.hdf5", &gas, &coll, &s, Boundary::Open);
    let mut exact = read.sinks.clone();
    exact.pos = want.pos.clone();
    assert_eq!(sink_bits(&exact), sink_bits(&want));
    for (a, b) in read.sinks.pos.iter().zip(&want.pos) {
        for k in 0..3 {
            assert!((a[k] - b[k]).abs() <= 4.0 * f64::EPSILON, "{a:?} {b:?}");
        }
    }
}

/// An isolated run's box holds the sinks too, so a sink far from the gas is inside it.
#[test]
fn open_box_holds_the_sinks() {
    let gas = particles(10, 0.3, 0);
    let mut s = sinks(1, 0.2);
    s.pos[0] = [5.0, -3.0, 0.5];
    let snap = snapshot_with_sinks(&gas, &Particles::default(), &s, &meta(Boundary::Open));
    let g = snap.groups.iter().find(|g| g.part_type == 3).unwrap();
    let DatasetValues::F64x3(x) = &g.datasets[0].values else {
        panic!("coordinates")
    };
    for k in 0..3 {
        assert!((0.0..=snap.header.box_size[k]).contains(&x[0][k]), "{x:?}");
    }
}

fn ic_opts() -> IcOptions {
    IcOptions {
        kernel: KernelKind::WendlandC2,
        boundary: BoundaryChoice::Auto,
        gamma: Some(5.0 / 3.0),
        units: jeans_io::snapshot::CODE_UNITS,
    }
}

/// `kind = "file"` initial conditions start with the file's sinks.
#[test]
fn initial_conditions_carry_the_sinks() {
    let gas = particles(20, 0.3, 0);
    let s = sinks(2, 0.8);
    let (path, _) = write_and_read(
        "ic.hdf5",
        &gas,
        &Particles::default(),
        &s,
        Boundary::Periodic([1.0; 3]),
    );
    let ic = read_initial_conditions(&path, &ic_opts()).unwrap();
    assert_eq!(sink_bits(&ic.sinks), sink_bits(&by_id(&s)));
    assert_eq!(ic.gas.len(), 20);
    assert!(ic.collisionless.is_empty());
}

/// One line naming the file, the dataset, the sink and the value.
fn assert_one_line(e: &str, path: &Path, needles: &[&str]) {
    assert!(!e.contains('\n'), "{e}");
    assert!(e.contains(&path.display().to_string()), "{e}");
    for n in needles {
        assert!(e.contains(n), "{n:?} missing: {e}");
    }
}

/// Changes a dataset's values.
type Spoiler = dyn Fn(&mut DatasetValues);

#[test]
fn bad_sink_data_is_one_clear_line() {
    let gas = particles(20, 0.3, 0);
    let good = snapshot_with_sinks(
        &gas,
        &Particles::default(),
        &sinks(3, 0.8),
        &meta(Boundary::Periodic([1.0; 3])),
    );
    let spoil = |name: &str, f: &Spoiler| -> (PathBuf, String, String) {
        let mut s = good.clone();
        let g = s.groups.iter_mut().find(|g| g.part_type == 3).unwrap();
        match g.datasets.iter_mut().find(|d| d.name == name) {
            Some(d) => f(&mut d.values),
            None => panic!("{name}"),
        }
        let path = temp(&format!("bad-{name}.hdf5"));
        write_snapshot(&path, &s).unwrap();
        let a = read_initial_conditions(&path, &ic_opts()).unwrap_err();
        let b = particles_from_file(&path, KernelKind::WendlandC2).unwrap_err();
        (path, a, b)
    };
    // Sinks are stored in ID order: 8980, 8990, 9000.
    let cases: [(&str, &Spoiler, &[&str]); 4] = [
        (
            "Masses",
            &|v| {
                if let DatasetValues::F64(m) = v {
                    m[1] = -2.5;
                }
            },
            &["/PartType3/Masses of sink 8990", "-2.5", "> 0"],
        ),
        (
            "Velocities",
            &|v| {
                if let DatasetValues::F64x3(x) = v {
                    x[2][1] = f64::NAN;
                }
            },
            &["/PartType3/Velocities of sink 9000", "NaN", "finite"],
        ),
        (
            "AccretionRadii",
            &|v| {
                if let DatasetValues::F64(m) = v {
                    m[0] = -0.1;
                }
            },
            &["/PartType3/AccretionRadii of sink 8980", "-0.1"],
        ),
        (
            "SwallowedAngularMomentum",
            &|v| {
                if let DatasetValues::F64x3(x) = v {
                    x[0][0] = f64::INFINITY;
                }
            },
            &["/PartType3/SwallowedAngularMomentum of sink 8980", "inf"],
        ),
    ];
    for (name, f, needles) in cases {
        let (path, a, b) = spoil(name, f);
        assert_one_line(&a, &path, needles);
        assert_eq!(a, b);
    }
    // A required dataset missing.
    let mut s = good.clone();
    let g = s.groups.iter_mut().find(|g| g.part_type == 3).unwrap();
    g.datasets.retain(|d| d.name != "Masses");
    let path = temp("bad-missing.hdf5");
    write_snapshot(&path, &s).unwrap();
    let e = read_initial_conditions(&path, &ic_opts()).unwrap_err();
    assert_one_line(&e, &path, &["missing dataset /PartType3/Masses"]);
}

/// The snapshot of the client test (tests/clients/run.sh): 27 gas particles on a lattice,
/// 4 collisionless particles and 3 sinks in a periodic unit box.
#[test]
#[ignore = "writes the client test's file: set JEANS_SINK_SNAPSHOT"]
fn write_client_snapshot() {
    let Some(path) = std::env::var_os("JEANS_SINK_SNAPSHOT") else {
        panic!("set JEANS_SINK_SNAPSHOT to the file to write");
    };
    let (mut gas, b) = jeans::ics::lattice::uniform_box(3, 1.0, 1.0, 0.0, 1, 1.2);
    gas.rho = vec![1.0; gas.len()];
    gas.u = vec![1.5; gas.len()];
    let coll = particles(4, 0.9, 1000);
    let s = sinks(3, 0.55);
    let snap = snapshot_with_sinks(&gas, &coll, &s, &meta(b));
    write_snapshot(Path::new(&path), &snap).unwrap();
}
