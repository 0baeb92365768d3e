//! `jeans ic KIND -o FILE`: the initial conditions of a built-in problem as an HDF5 file in
//! the snapshot layout, to inspect or edit before `jeans run` reads them back
//! (`[initial_conditions] kind = "file"`). With `--params`, the gas problems are set up from
//! that run's `[initial_conditions]` and `[hydro]` (kernel, eta, equation of state, gamma), so
//! the file read back gives the same t = 0 state as the run generating them itself.

use jeans::boundary::Boundary;
use jeans::problems::IcKind;
use jeans_io::hdf5_snapshot::write_snapshot;
use jeans_io::params::RunParams;
use jeans_io::snapshot::{gas_snapshot, SnapshotMeta};
use std::path::Path;

pub fn ic(
    name: &str,
    n: usize,
    params_file: Option<&Path>,
    resolution: Option<usize>,
    seed: Option<u64>,
    output: &Path,
) -> Result<(), String> {
    // `jeans run` spells the problems with underscores; `-` is accepted too.
    let kind = IcKind::from_name(name).ok_or_else(|| {
        format!(
            "jeans ic {name}: unknown problem; expected one of {}",
            IcKind::names()
        )
    })?;
    let mut params = match params_file {
        Some(p) => RunParams::from_file(p).map_err(|e| e.to_string())?,
        None => RunParams::default(),
    };
    if let Some(s) = seed {
        params.initial_conditions.seed = s;
    }
    let seed = params.initial_conditions.seed;
    if let Some(r) = resolution {
        params.initial_conditions.resolution = r;
    }
    // The kernel names the file's SmoothingLengths convention; gamma is the run's.
    let (mut kernel, mut gamma) = (jeans::kernel::KernelKind::WendlandC2, 5.0 / 3.0);
    let (particles, boundary, part_type) = if let IcKind::Gas(gas) = kind {
        params.initial_conditions.kind = gas.name().into();
        params.validate("", "jeans ic").map_err(|e| e.to_string())?;
        let config = jeans_io::setup::sph_config(&params)?;
        let state = jeans_io::setup::initial_conditions(&params, &config, Path::new("."))?;
        let (p, b) = (state.gas, state.boundary);
        kernel = config.kernel;
        gamma = config.eos.gamma();
        (p, b, 0)
    } else {
        if n == 0 {
            return Err("--n must be at least 1".into());
        }
        let (pos, vel, mass) = if kind == IcKind::Plummer {
            // Truncated at 100 scale radii (0.99985 of the mass inside).
            jeans::ics::sphere::plummer(n, 1.0, 1.0, 100.0, seed)
        } else {
            let (pos, mass) = jeans::ics::sphere::uniform_sphere(n, 1.0, 1.0, seed);
            let vel = vec![[0.0; 3]; n];
            (pos, vel, mass)
        };
        (
            jeans::Particles::from_state(pos, vel, mass),
            Boundary::Open,
            1,
        )
    };
    let meta = SnapshotMeta {
        time: 0.0,
        boundary,
        kernel,
        gamma,
        // The name as `jeans ic` has always written it (with dashes): the same bytes.
        run_name: &kind.name().replace('_', "-"),
        // The run's [units] with --params (CODE_UNITS without).
        units: jeans_io::setup::unit_system(&params),
        parameters: params.flatten(),
    };
    let mut snap = gas_snapshot(&particles, &meta);
    if part_type == 1 {
        let g = &mut snap.groups[0];
        g.part_type = 1;
        g.datasets.retain(|d| {
            matches!(
                d.name.as_str(),
                "Coordinates" | "Velocities" | "Masses" | "ParticleIDs"
            )
        });
    }
    write_snapshot(output, &snap).map_err(|e| format!("cannot write initial conditions: {e}"))?;
    eprintln!(
        "jeans ic: {}, {} particles, written to {}",
        kind.name().replace('_', "-"),
        particles.len(),
        output.display()
    );
    Ok(())
}
