//! The small-N validation problems (the CI's validation runs: issue 5) through the library,
//! as `jeans validate` runs them: every check within its tolerance, the figures asked for and
//! what the summary says of the checks left out at that N. The program's own part (the
//! table, the PNGs, the messages) is crates/jeans-cli/tests/validate.rs.

use jeans::problems::validation::{run, Method, Outcome};
use jeans::problems::Validation;

/// Runs `problem` at `n` (its default if None) with its own method; asserts `checks` checks,
/// all passed, and the figures `figures` among its own; the outcome.
fn passes(problem: Validation, n: Option<usize>, checks: usize, figures: &[&str]) -> Outcome {
    let n = n.unwrap_or(problem.default_n());
    let o = run(problem, n, Method::default_for(problem), &()).unwrap();
    let report: Vec<String> = o
        .checks
        .iter()
        .map(|c| {
            format!(
                "{}: {:.3e} (tolerance {:.1e})",
                c.name, c.value, c.tolerance
            )
        })
        .collect();
    assert_eq!(o.checks.len(), checks, "{report:#?}");
    assert!(o.checks.iter().all(|c| c.passed()), "{report:#?}");
    let files: Vec<&str> = o.figures.iter().map(|f| f.file()).collect();
    for f in figures {
        assert!(files.contains(f), "{f} not among {files:?}");
    }
    o
}

/// The Evrard collapse at N = 2000 (the CI's small-N run, ~60 s on 2 cores): the 1D
/// reference's shock where the literature puts it, the binned profiles within the (N-scaled)
/// SWIFT figures, the energy to 1% up to t = 3; both figures and both maps.
#[test]
fn evrard_small_n_passes_its_checks() {
    passes(
        Validation::Evrard,
        Some(2000),
        6,
        &[
            "evrard_profiles.png",
            "evrard_energy.png",
            "evrard_t0.8.png",
            "evrard_t3.png",
        ],
    );
}

/// The Bonnor-Ebert sphere at N = 4000 (~2 min on one core): relaxed, then in
/// equilibrium for 10 sound-crossing times, its density within the N-scaled tolerance of
/// the isothermal Lane-Emden profile, energy with `P_ext V` conserved.
#[test]
fn bonnor_ebert_sphere_stays_in_equilibrium() {
    passes(
        Validation::BonnorEbert,
        Some(4000),
        4,
        &["bonnor_ebert.png"],
    );
}

/// The n = 1 polytrope at its default N = 4000 (~90 s on 2 cores; at N = 2000 the kinetic
/// energy peaks at 8.2e-4 of |W|, too near the 1e-3 for a CI check): in equilibrium
/// for 10 sound-crossing times, the density within 5% of Lane-Emden.
#[test]
fn polytrope_stays_in_equilibrium() {
    passes(Validation::Polytrope, None, 2, &["polytrope.png"]);
}

/// Jeans stability at N = 8000 per sphere (and its N/8 companions; 81 s on one core):
/// half a Jeans mass rebounds, two Jeans masses collapse on the 1D reference's time, both
/// converging with N; the figure and the two maps.
#[test]
fn jeans_stability_small_n_passes_its_checks() {
    passes(
        Validation::JeansStability,
        Some(8000),
        6,
        &[
            "jeans_stability.png",
            "jeans_stability_below.png",
            "jeans_stability_above.png",
        ],
    );
}

/// The rotating collapse at N = 20,000 with its individual time steps (~90 s on 2 cores,
/// against 190-245 s with one global step; at 4000 it fragments only late, at 1.47 t_ff,
/// and its smallest fragment is 5 Jeans masses): the bar forms fragments, angular momentum
/// and energy hold to 1%; the convergence in N is not checked below 1e5 (and the summary
/// says so).
#[test]
fn rotating_collapse_small_n_passes_its_checks() {
    let o = passes(
        Validation::RotatingCollapse,
        Some(20_000),
        3,
        &["rotating_collapse.png", "rotating_collapse_end.png"],
    );
    assert!(
        o.summary.contains("not checked at N < 100000"),
        "{}",
        o.summary
    );
    assert!(
        o.summary
            .contains("individual time steps in 10 levels of bins"),
        "{}",
        o.summary
    );
}

/// The Shu collapse at N = 2000 and its N/4 companion (30 s of CPU): the sink's accretion
/// rate within the N-scaled band about 0.975 c_s^3/G (27% low here, the band 32%: a sink
/// at 2/3 of Shu's rate or above it by a third is out of it), converging with N and
/// constant over the window, mass conserved to rounding, the envelope ahead of the wave at
/// rest; the extrapolation to infinite N is not checked at this N (the summary says so).
#[test]
fn shu_collapse_small_n_passes_its_checks() {
    let o = passes(
        Validation::ShuCollapse,
        Some(2000),
        5,
        &["shu_collapse.png", "shu_collapse_profiles.png"],
    );
    assert!(
        o.summary.contains("is not checked at N < 20000"),
        "{}",
        o.summary
    );
}

/// The rotating collapse with sinks at N = 20,000 to 1.5 t_ff: a binary (or more) of sinks,
/// mass and angular momentum conserved; the sinks' masses against N are not compared below
/// 1e5 (and the summary says so).
#[test]
fn rotating_collapse_with_sinks_small_n_passes_its_checks() {
    let o = passes(
        Validation::RotatingCollapseSinks,
        Some(20_000),
        4,
        &[
            "rotating_collapse_sinks.png",
            "rotating_collapse_sinks_binary.png",
            "rotating_collapse_sinks_end.png",
        ],
    );
    assert!(
        o.summary.contains("not compared at N < 100000"),
        "{}",
        o.summary
    );
}

/// The binary of two sinks at its default (2 s): every check within its tolerance.
#[test]
fn sink_binary_passes_its_checks() {
    passes(Validation::SinkBinary, None, 7, &["sink_binary.png"]);
}

/// A run that cannot start is an error naming the problem, not a panic.
#[test]
fn zero_particles_is_an_error() {
    let p = Validation::FreeFall;
    let e = run(p, 0, Method::default_for(p), &()).err().unwrap();
    assert!(e.contains("free_fall"), "{e}");
}
