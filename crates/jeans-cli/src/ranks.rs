//! `mpirun -np R jeans ...`: the ranks of one run. Built with `--features mpi`, a process
//! started by mpirun joins MPI_COMM_WORLD and shares the force stage with the others
//! ([`jeans::domain`]); rank 0 alone writes files and prints. Without the feature, a
//! process that finds itself one of several ranks stops with a clear line, rather than
//! run the same simulation R times into the same folder.

use jeans::domain::{Communicator, Domains, ThreadRanks};
use jeans::sim::Simulation;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

static QUIET: AtomicBool = AtomicBool::new(false);

/// Whether this process prints and writes files (rank 0, or the only process).
pub fn is_root() -> bool {
    !QUIET.load(Ordering::Relaxed)
}

/// `eprintln!` on rank 0 only.
macro_rules! note {
    ($($arg:tt)*) => {
        if $crate::ranks::is_root() {
            eprintln!($($arg)*);
        }
    };
}
pub(crate) use note;

/// The number of ranks mpirun says this process is one of (OpenMPI; MPICH's Hydra and
/// Slurm's PMI; MVAPICH).
fn launched_ranks() -> Option<usize> {
    ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "MV2_COMM_WORLD_SIZE"]
        .iter()
        .find_map(|v| std::env::var(v).ok()?.trim().parse().ok())
}

/// The world of this process: None when it runs alone.
pub struct World {
    pub comm: Option<Arc<dyn Communicator>>,
    #[cfg(feature = "mpi")]
    _universe: Option<mpi::environment::Universe>,
}

impl World {
    pub fn size(&self) -> usize {
        self.comm.as_ref().map_or(1, |c| c.size())
    }

    /// The domains of a simulation on these ranks (None alone).
    pub fn domains(&self) -> Option<Domains> {
        self.comm.clone().map(Domains::new)
    }

    /// The ranks of the distributed form: these, or one rank of its own when this process
    /// runs alone.
    pub fn parts(&self) -> Arc<dyn Communicator> {
        let comm = match self.comm.clone() {
            Some(c) => c,
            None => Arc::new(ThreadRanks::new(1).remove(0)),
        };
        note!(
            "jeans: the distributed form: each of {} ranks holds its domain's particles only",
            comm.size()
        );
        comm
    }

    /// `sim` shared among these ranks: the replicated form's domains, or with
    /// `distributed` the distributed form (`Simulation::in_parts`).
    pub fn share(&self, mut sim: Simulation, distributed: bool) -> Result<Simulation, String> {
        match distributed {
            true => sim.in_parts(self.parts()).map_err(|e| e.to_string()),
            false => {
                sim.domains = self.domains();
                Ok(sim)
            }
        }
    }

    /// The ranks' common decision on a signal and a checkpoint due (each reads its own
    /// signals and clock): the first signal any rank received, and whether any is due.
    /// `f`, and if it panics on a rank of several, every rank stopped (MPI_Abort): the
    /// others would wait in their next exchange, and this one in MPI_Finalize, for ever.
    /// The panic's message is printed first, as always.
    pub fn stopping_all_on_panic<T>(&self, f: impl FnOnce() -> T) -> T {
        match std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)) {
            Ok(v) => v,
            Err(payload) => {
                #[cfg(feature = "mpi")]
                if self.size() > 1 {
                    use mpi::traits::Communicator as _;
                    mpi::topology::SimpleCommunicator::world().abort(101);
                }
                std::panic::resume_unwind(payload)
            }
        }
    }

    pub fn agree(&self, signal: Option<i32>, due: bool) -> (Option<i32>, bool) {
        let Some(c) = self.comm.as_ref() else {
            return (signal, due);
        };
        let all = c.all_gather(&[signal.unwrap_or(0) as f64, due as u8 as f64]);
        let signal = all.chunks(2).map(|v| v[0] as i32).find(|&s| s != 0);
        (signal, all.chunks(2).any(|v| v[1] != 0.0))
    }

    /// `write` on rank 0 alone (files, the terminal), with its failure made every rank's:
    /// the others learn of it in the same call and return an error too, so that no rank is
    /// left waiting in an exchange that rank 0 will not join.
    pub fn on_root(&self, write: impl FnOnce() -> Result<(), String>) -> Result<(), String> {
        let done = match is_root() {
            true => write(),
            false => Ok(()),
        };
        let Some(c) = self.comm.as_ref() else {
            return done;
        };
        let failed = c.all_gather(&[done.is_err() as u8 as f64])[0] != 0.0;
        match (done, failed) {
            (Err(e), _) => Err(e),
            (Ok(()), true) => Err("rank 0 could not write the run's output".into()),
            (Ok(()), false) => Ok(()),
        }
    }
}

/// Joins the ranks mpirun started, if it started several.
pub fn join() -> Result<World, String> {
    let ranks = launched_ranks().unwrap_or(1);
    #[cfg(feature = "mpi")]
    {
        if ranks <= 1 {
            return Ok(World {
                comm: None,
                _universe: None,
            });
        }
        // Serialized: the run calls MPI from one thread at a time (the one driving the
        // steps), while rayon's threads compute.
        let (universe, _) =
            mpi::initialize_with_threading(mpi::Threading::Serialized).ok_or_else(|| {
                "MPI could not be initialised (mpirun started this process, but MPI_Init_thread failed)"
                    .to_string()
            })?;
        let comm: Arc<dyn Communicator> = Arc::new(mpi_world::MpiWorld);
        QUIET.store(comm.rank() != 0, Ordering::Relaxed);
        Ok(World {
            comm: Some(comm),
            _universe: Some(universe),
        })
    }
    #[cfg(not(feature = "mpi"))]
    {
        if ranks > 1 {
            return Err(format!(
                "this jeans was built without MPI, but mpirun started it as one of {ranks} ranks: build it with `cargo build --release --features mpi` (docs/mpi.md), or run one process"
            ));
        }
        Ok(World { comm: None })
    }
}

#[cfg(feature = "mpi")]
mod mpi_world {
    use mpi::datatype::PartitionMut;
    use mpi::topology::SimpleCommunicator;
    use mpi::traits::*;

    /// MPI_COMM_WORLD, looked up at each call (a handle that is not `Send` is never held).
    pub struct MpiWorld;

    impl jeans::domain::Communicator for MpiWorld {
        fn rank(&self) -> usize {
            SimpleCommunicator::world().rank() as usize
        }

        fn size(&self) -> usize {
            SimpleCommunicator::world().size() as usize
        }

        fn all_gather(&self, mine: &[f64]) -> Vec<f64> {
            let world = SimpleCommunicator::world();
            let n = i32::try_from(mine.len()).expect("an exchange of over 2^31 values");
            let mut counts = vec![0i32; world.size() as usize];
            world.all_gather_into(&n, &mut counts[..]);
            let displs: Vec<i32> = counts
                .iter()
                .scan(0i32, |at, &c| {
                    let d = *at;
                    *at += c;
                    Some(d)
                })
                .collect();
            let total: usize = counts.iter().map(|&c| c as usize).sum();
            let mut all = vec![0.0f64; total];
            {
                let mut part = PartitionMut::new(&mut all[..], &counts[..], &displs[..]);
                world.all_gather_varcount_into(mine, &mut part);
            }
            all
        }

        fn all_to_all(&self, send: &[Vec<f64>]) -> Vec<Vec<f64>> {
            let world = SimpleCommunicator::world();
            let size = world.size() as usize;
            assert_eq!(send.len(), size, "one message per rank");
            let counts: Vec<i32> = send
                .iter()
                .map(|m| i32::try_from(m.len()).expect("an exchange of over 2^31 values"))
                .collect();
            let mut recv_counts = vec![0i32; size];
            world.all_to_all_into(&counts[..], &mut recv_counts[..]);
            let displs = |c: &[i32]| -> Vec<i32> {
                c.iter()
                    .scan(0i32, |at, &n| {
                        let d = *at;
                        *at += n;
                        Some(d)
                    })
                    .collect()
            };
            let flat: Vec<f64> = send.concat();
            let (sd, rd) = (displs(&counts), displs(&recv_counts));
            let total: usize = recv_counts.iter().map(|&c| c as usize).sum();
            let mut all = vec![0.0f64; total];
            {
                let sp = mpi::datatype::Partition::new(&flat[..], &counts[..], &sd[..]);
                let mut rp = PartitionMut::new(&mut all[..], &recv_counts[..], &rd[..]);
                world.all_to_all_varcount_into(&sp, &mut rp);
            }
            rd.iter()
                .zip(&recv_counts)
                .map(|(&d, &c)| all[d as usize..(d + c) as usize].to_vec())
                .collect()
        }
    }
}
