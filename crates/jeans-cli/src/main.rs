//! The `jeans` program: `run`, `bench`, `render`, `plot`, `info`.

mod allocator;
mod bench;
mod eta;
mod forces;
mod ic;
mod ranks;
mod render;
mod restart;
mod run;
mod sinklog;
mod treestudy;
mod validate;

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "jeans",
    version,
    about = "SPH simulation of self-gravitating gas"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a simulation from a TOML parameter file, or the built-in default problem.
    /// SIGINT/SIGTERM stop it after the current step with a checkpoint (exit status 130/143).
    /// Under mpirun (built with `--features mpi`) the ranks share each step with the same
    /// results as one process (docs/mpi.md).
    Run {
        /// Parameter file (TOML). Without it, the built-in default runs; with --resume, it
        /// may change only t_end, max_steps, threads and the checkpoint keys.
        params: Option<PathBuf>,
        /// Output folder (overrides [output] directory).
        #[arg(long, short, conflicts_with = "resume")]
        output: Option<PathBuf>,
        /// Continue the run whose output folder is DIR from its checkpoint (docs/restarts.md).
        #[arg(long, value_name = "DIR")]
        resume: Option<PathBuf>,
        /// Worker threads (overrides [simulation] threads; 0 = all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Under mpirun, each rank holds only its domain's particles and the halos it needs
        /// (the distributed form; the same bits). Not yet with sinks or collisionless
        /// particles (docs/mpi.md).
        #[arg(long)]
        distributed: bool,
    },
    /// Print every parameter with its default value, as a TOML file to start from.
    Params,
    /// Write the initial conditions of a built-in problem: isothermal-shock, sod,
    /// uniform-box, collapse (gas) or plummer, uniform-sphere (collisionless, G = M = 1).
    Ic {
        /// Problem (`_` or `-` between words).
        kind: String,
        /// Particles (plummer, uniform-sphere).
        #[arg(long, default_value_t = 100_000)]
        n: usize,
        /// Run parameter file whose [initial_conditions] and [hydro] set up the gas problems
        /// as `jeans run` would [default: the defaults].
        #[arg(long)]
        params: Option<PathBuf>,
        /// [initial_conditions] resolution for the gas problems (overrides --params).
        #[arg(long)]
        resolution: Option<usize>,
        /// Random seed (overrides --params) [default: 1].
        #[arg(long)]
        seed: Option<u64>,
        /// Output HDF5 file.
        #[arg(long, short)]
        output: PathBuf,
    },
    /// Gravity of every particle of a snapshot or initial-conditions file, written back with
    /// Accelerations and Potentials.
    Forces {
        /// Input HDF5 file (snapshot layout).
        snapshot: PathBuf,
        /// Output HDF5 file.
        #[arg(long, short)]
        output: PathBuf,
        /// Expansion order.
        #[arg(long, default_value_t = 5)]
        order: usize,
        /// Opening angle.
        #[arg(long, default_value_t = 0.5)]
        theta: f64,
        /// Relative force tolerance (accuracy-driven acceptance) instead of theta alone.
        #[arg(long)]
        tolerance: Option<f64>,
        /// Plummer-equivalent softening (kernel support 3 eps).
        #[arg(long, default_value_t = 0.0)]
        softening: f64,
        /// Newton's constant in code units.
        #[arg(long, default_value_t = 1.0)]
        g: f64,
        /// The O(N^2) direct sum instead of the FMM.
        #[arg(long)]
        direct: bool,
    },
    /// Picture of the gas of a snapshot (SPH kernel interpolation; docs/render.md); several
    /// snapshots, or an output folder, make an animation (APNG, one frame per snapshot).
    Render {
        /// Snapshot (HDF5); several, or a folder (its *.hdf5 files in name order), for an
        /// animation.
        #[arg(required = true, num_args = 1..)]
        snapshots: Vec<PathBuf>,
        /// Output PNG file (an animated PNG for several snapshots).
        #[arg(long, short)]
        output: PathBuf,
        /// column_density (projected), density_slice (plane through the centre) or
        /// temperature (mass-weighted projected T; u in code units).
        #[arg(long, default_value = "column_density")]
        quantity: String,
        /// Line of sight: x, y or z.
        #[arg(long, default_value = "z")]
        axis: String,
        /// Side of the (square) window in code length [default: the box if periodic,
        /// otherwise 1.25 times the square around the densest gas that holds
        /// --mass-fraction of the mass].
        #[arg(long, allow_hyphen_values = true)]
        width: Option<f64>,
        /// Fraction of the gas mass the automatic window is built around (open boundary);
        /// 1 = all the gas, every kernel whole.
        #[arg(long, default_value_t = jeans_io::render::DEFAULT_MASS_FRACTION)]
        mass_fraction: f64,
        /// Frames per second of an animation.
        #[arg(long, default_value_t = 4.0)]
        fps: f64,
        /// Pixels across.
        #[arg(long, default_value_t = 512)]
        resolution: usize,
        /// Centre X,Y,Z [default: box centre if periodic, otherwise the density-weighted
        /// centre (the centre of mass with --mass-fraction 1)].
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        centre: Option<Vec<f64>>,
        /// Mean molecular weight for the temperature (physical units only).
        #[arg(long, default_value_t = 2.33)]
        mu: f64,
        /// Colour range MIN,MAX in the quantity's units [default: the maximum and 4
        /// decades below].
        #[arg(long, value_delimiter = ',')]
        range: Option<Vec<f64>>,
        /// Worker threads (0 = all cores); the picture does not depend on it.
        #[arg(long, default_value_t = 0)]
        threads: usize,
    },
    /// Energy, momentum and angular-momentum budget of a run, from its log.csv; or its
    /// sinks from sinks.csv (masses, accretion rates, number, mass function).
    Plot {
        /// log.csv or sinks.csv written by `jeans run` (told apart by name or header).
        log: PathBuf,
        /// Output PNG file.
        #[arg(long, short)]
        output: PathBuf,
    },
    /// Header and summary numbers of a snapshot.
    Info {
        /// Snapshot (HDF5).
        snapshot: PathBuf,
    },
    /// Run the standard test problems of self-gravitating gas against their references
    /// (docs/validation.md): figures and a table of checks; exit status 1 if any check is
    /// out of its tolerance.
    Validate {
        /// Problem: free_fall, evrard, polytrope, bonnor_ebert, jeans_stability,
        /// rotating_collapse, sink_binary, shu_collapse, rotating_collapse_sinks, or all.
        #[arg(default_value = "all")]
        problem: String,
        /// Particles (about; each problem has its own default).
        #[arg(long)]
        n: Option<usize>,
        /// Folder for the figures (and the table, unless --table).
        #[arg(long, short, default_value = "output/validation")]
        output: PathBuf,
        /// Where to write the markdown table [default: OUTPUT/validation.md].
        #[arg(long)]
        table: Option<PathBuf>,
        /// Worker threads (0 = all cores).
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// Individual time steps: levels of power-of-two bins for every problem (0 = one
        /// global step) [default: each problem's own: 10 for rotating_collapse(_sinks), else 0].
        #[arg(long)]
        bins: Option<u32>,
        /// Viscosity of every problem: "constant" (alpha = 1 with Balsara) or
        /// "cullen_dehnen" (the time-dependent switch, docs/viscosity.md).
        #[arg(long, default_value = "constant")]
        viscosity_switch: String,
    },
    /// Speed and accuracy benchmarks.
    Bench {
        #[command(subcommand)]
        what: BenchKind,
    },
}

#[derive(Subcommand)]
enum BenchKind {
    /// FMM gravity on a Plummer sphere: tree build and force time per particle, interactions
    /// per particle, and the force error against the direct sum on a sample.
    Gravity {
        /// Number of particles.
        #[arg(long, default_value_t = 1_000_000)]
        n: usize,
        /// Expansion order.
        #[arg(long, default_value_t = 5)]
        order: usize,
        /// Opening angle.
        #[arg(long, default_value_t = 0.5)]
        theta: f64,
        /// Mass-dependent opening angle theta(M) (Dehnen 2002).
        #[arg(long)]
        mass_dependent_theta: bool,
        /// Accuracy-driven acceptance with this relative force tolerance.
        #[arg(long)]
        tolerance: Option<f64>,
        /// Particles whose error is checked against the direct sum.
        #[arg(long, default_value_t = 2000)]
        sample: usize,
        /// Maximum particles per tree leaf.
        #[arg(long, default_value_t = jeans::tree::DEFAULT_LEAF_SIZE)]
        leaf_size: usize,
        /// The FMM treats nodes of at most this many particles as leaves (0: the tree's).
        #[arg(long, default_value_t = jeans::gravity::fmm::DEFAULT_FMM_LEAF)]
        fmm_leaf: usize,
        /// Tree builder: midpoint, median, cluster-centroid, cluster-ward, cluster-radius.
        #[arg(long, default_value = "midpoint")]
        tree: String,
        /// Arithmetic of the leaf pairs: double, or mixed (the Newtonian pairs in f32).
        #[arg(long, default_value = "double", value_parser = jeans::gravity::fmm::Precision::parse)]
        precision: jeans::gravity::fmm::Precision,
        /// Print the error-versus-theta table for orders 1..6 (docs/gravity-accuracy.md)
        /// instead of timing one setting.
        #[arg(long)]
        table: bool,
        /// Thread counts to compare, e.g. --threads 1,2.
        #[arg(long, value_delimiter = ',', default_value = "1,2")]
        threads: Vec<usize>,
        /// Time the tree builds and the force this many times per thread count and report
        /// the minimum (and the median): on a shared machine the minimum is least inflated.
        #[arg(long, default_value_t = 1)]
        repeat: usize,
        /// The distributed form (docs/mpi.md): each rank holds its particles and the halo
        /// its walk reads (gravity's locally essential tree), checked bit for bit against
        /// one process. Under mpirun on its ranks, otherwise on --ranks threads-as-ranks
        /// with the first of --threads each.
        #[arg(long)]
        distributed: bool,
        /// Ranks as threads of this process for --distributed, when not started by mpirun.
        #[arg(long, default_value_t = 2)]
        ranks: usize,
    },
    /// Sink-gas gravity (both ways) by the direct sum and by the FMM on a Plummer sphere of
    /// gas with sinks at gas positions: the minimum time of each over alternating repeats,
    /// their ratio, and the FMM's error against the direct sum (docs/sinks.md).
    Sinks {
        /// Number of gas particles.
        #[arg(long, default_value_t = 100_000)]
        n: usize,
        /// Sink counts, e.g. --sinks 1,10,100,1000.
        #[arg(long, value_delimiter = ',', default_value = "1,10,100,1000")]
        sinks: Vec<usize>,
        /// Expansion order.
        #[arg(long, default_value_t = 5)]
        order: usize,
        /// Opening angle of the gas-gas FMM (the default of [gravity]).
        #[arg(long, default_value_t = 0.55)]
        theta: f64,
        /// Plummer-equivalent softening of gas and sinks.
        #[arg(long, default_value_t = 1e-3)]
        eps: f64,
        /// Thread count.
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Times each method is run, alternating; the minimum is reported.
        #[arg(long, default_value_t = 5)]
        repeat: usize,
    },
    /// The tree builders compared (docs/tree-study.md): build time, interactions per particle
    /// and 99th percentile force error at each theta, per model and N; appends to a CSV and
    /// draws the error-versus-time figures from all of it.
    TreeStudy {
        /// Particle numbers, e.g. --n 10000,100000.
        #[arg(long, value_delimiter = ',', default_value = "10000")]
        n: Vec<usize>,
        /// Opening angles (p = 5).
        #[arg(long, value_delimiter = ',', default_value = "0.3,0.4,0.5,0.6,0.7")]
        theta: Vec<f64>,
        /// Tree builders.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "midpoint,median,cluster-centroid,cluster-ward,cluster-radius"
        )]
        trees: Vec<String>,
        /// Models: plummer, clumps, collapse (needs --collapse).
        #[arg(long, value_delimiter = ',', default_value = "plummer,clumps")]
        models: Vec<String>,
        /// Snapshot of an evolved collapse for the model "collapse".
        #[arg(long)]
        collapse: Option<PathBuf>,
        /// Particles whose error is checked against the direct sum.
        #[arg(long, default_value_t = 2000)]
        sample: usize,
        /// Maximum particles per tree leaf.
        #[arg(long, default_value_t = jeans::tree::DEFAULT_LEAF_SIZE)]
        leaf_size: usize,
        /// CSV the rows are appended to.
        #[arg(long, default_value = "tree-study.csv")]
        csv: PathBuf,
        /// Folder for the figures.
        #[arg(long, default_value = ".")]
        figures: PathBuf,
    },
    /// One full SPH step (tree, h-rho, forces, leapfrog) on a periodic, slightly disordered
    /// lattice; reports CPU time per particle per step at each thread count.
    Sph {
        /// Number of particles (rounded to a cube).
        #[arg(long, default_value_t = 1_000_000)]
        n: usize,
        /// Steps to time (after one warm-up step).
        #[arg(long, default_value_t = 3)]
        steps: usize,
        /// Kernel (cubic_spline, wendland_c2, wendland_c4, wendland_c6).
        #[arg(long, default_value = "cubic_spline")]
        kernel: String,
        /// h = eta (m/rho)^(1/3); 1.2 gives ~58 neighbours.
        #[arg(long, default_value_t = 1.2)]
        eta: f64,
        /// Thread counts to compare, e.g. --threads 1,2.
        #[arg(long, value_delimiter = ',', default_value = "1,2")]
        threads: Vec<usize>,
    },
    /// The distributed form's SPH passes (docs/mpi.md): each rank holds only its particles
    /// and a halo. Density and forces on the bench sph box, timed, with each rank's halo
    /// and bytes sent, checked bit for bit against one process. Under mpirun on its ranks;
    /// otherwise on --ranks threads-as-ranks of this process.
    Halo {
        /// Number of particles (rounded to a cube).
        #[arg(long, default_value_t = 300_000)]
        n: usize,
        /// Ranks as threads of this process, when not started by mpirun.
        #[arg(long, default_value_t = 2)]
        ranks: usize,
        /// Threads per rank.
        #[arg(long, default_value_t = 1)]
        threads: usize,
    },
}

/// The commands that share their work among the ranks of mpirun.
fn shares_ranks(c: &Command) -> bool {
    matches!(
        c,
        Command::Run { .. }
            | Command::Bench {
                what: BenchKind::Sph { .. }
                    | BenchKind::Gravity { table: false, .. }
                    | BenchKind::Halo { .. }
            }
    )
}

fn main() -> ExitCode {
    allocator::return_freed_memory();
    let cli = Cli::parse();
    let world = match ranks::join() {
        Ok(w) => w,
        Err(e) => {
            eprintln!("jeans: error: {e}");
            return ExitCode::FAILURE;
        }
    };
    if world.size() > 1 && !shares_ranks(&cli.command) {
        ranks::note!("jeans: error: this command runs as one process: start it without mpirun (under mpirun: `jeans run`, `jeans bench sph`, `jeans bench gravity`)");
        return ExitCode::FAILURE;
    }
    world.stopping_all_on_panic(|| command(cli.command, &world))
}

/// Runs one command of the CLI.
fn command(command: Command, world: &ranks::World) -> ExitCode {
    let result = match command {
        Command::Run {
            params,
            output,
            resume,
            threads,
            distributed,
        } => match run::run(
            params.as_deref(),
            output,
            threads,
            resume.as_deref(),
            world,
            distributed,
        ) {
            // 128 + signal, the shell's convention for a run ended by a signal.
            Ok(run::RunEnd::Interrupted(sig)) => {
                return ExitCode::from(u8::try_from(128 + sig).unwrap_or(1))
            }
            Ok(run::RunEnd::Finished) => Ok(()),
            Err(e) => Err(e),
        },
        Command::Forces {
            snapshot,
            output,
            order,
            theta,
            tolerance,
            softening,
            g,
            direct,
        } => {
            let params = jeans::gravity::fmm::GravityParams {
                order,
                theta,
                tolerance,
                g,
                mass_dependent_theta: false,
                ..Default::default()
            };
            forces::forces(&snapshot, &output, params, softening, direct)
        }
        Command::Ic {
            kind,
            n,
            params,
            resolution,
            seed,
            output,
        } => ic::ic(&kind, n, params.as_deref(), resolution, seed, &output),
        Command::Render {
            snapshots,
            output,
            quantity,
            axis,
            width,
            mass_fraction,
            fps,
            resolution,
            centre,
            mu,
            range,
            threads,
        } => render::render(
            &snapshots,
            &output,
            render::Window {
                quantity: &quantity,
                axis: &axis,
                width,
                mass_fraction,
                resolution,
                centre: centre.as_deref(),
            },
            mu,
            range.as_deref(),
            fps,
            threads,
        ),
        Command::Plot { log, output } => render::plot(&log, &output),
        Command::Info { snapshot } => render::info(&snapshot),
        Command::Params => {
            print!(
                "{}",
                jeans_io::params::RunParams::default().to_toml_string()
            );
            Ok(())
        }
        Command::Validate {
            problem,
            n,
            output,
            table,
            threads,
            bins,
            viscosity_switch,
        } => match validate::validate(
            &problem,
            n,
            &output,
            table.as_deref(),
            threads,
            (bins, &viscosity_switch),
        ) {
            Ok(true) => Ok(()),
            Ok(false) => {
                eprintln!("jeans: validate: a check is out of its tolerance (see above)");
                return ExitCode::FAILURE;
            }
            Err(e) => Err(e),
        },
        Command::Bench {
            what: BenchKind::Gravity { n, table: true, .. },
        } => bench::gravity_table(n),
        Command::Bench {
            what:
                BenchKind::Gravity {
                    n,
                    order,
                    theta,
                    mass_dependent_theta,
                    tolerance,
                    sample,
                    threads,
                    leaf_size,
                    fmm_leaf,
                    tree,
                    repeat,
                    precision,
                    distributed,
                    ranks,
                    ..
                },
        } => {
            let params = jeans::gravity::fmm::GravityParams {
                order,
                theta,
                mass_dependent_theta,
                tolerance,
                g: 1.0,
                leaf_size: fmm_leaf,
                precision,
            };
            if distributed {
                let t = threads.first().copied().unwrap_or(1);
                bench::gravity_parts(n, params, ranks, t, repeat, world)
            } else {
                bench::gravity(n, leaf_size, &tree, params, sample, &threads, repeat, world)
            }
        }
        Command::Bench {
            what:
                BenchKind::Sinks {
                    n,
                    sinks,
                    order,
                    theta,
                    eps,
                    threads,
                    repeat,
                },
        } => bench::sinks(
            n,
            &sinks,
            jeans::gravity::fmm::GravityParams {
                order,
                theta,
                ..jeans::gravity::fmm::GravityParams::default()
            },
            eps,
            threads,
            repeat,
        ),
        Command::Bench {
            what:
                BenchKind::TreeStudy {
                    n,
                    theta,
                    trees,
                    models,
                    collapse,
                    sample,
                    leaf_size,
                    csv,
                    figures,
                },
        } => treestudy::run(&treestudy::Study {
            ns: n,
            thetas: theta,
            trees,
            models,
            collapse,
            sample,
            leaf_size,
            csv,
            figures,
        }),
        Command::Bench {
            what:
                BenchKind::Sph {
                    n,
                    steps,
                    kernel,
                    eta,
                    threads,
                },
        } => bench::sph(n, steps, &kernel, eta, &threads, world),
        Command::Bench {
            what: BenchKind::Halo { n, ranks, threads },
        } => bench::halo(n, ranks, threads, world),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(msg) => {
            // Every rank fails together (rank 0's writes are agreed on), so each just returns.
            ranks::note!("jeans: error: {msg}");
            ExitCode::FAILURE
        }
    }
}
