//! Work shared among ranks (MPI processes): each rank computes the force stage for one
//! contiguous range of the tree order, its domain, and the ranks then exchange what they
//! computed.
//!
//! This is the replicated-data form of domain decomposition: every rank holds every
//! particle, builds the same tree and advances the same state; the domains divide the
//! density, hydrodynamic force and gravity passes, which are all but a few percent of a
//! step. Memory per rank stays that of one process; distributing the particles themselves
//! (halos, a locally essential tree) is the next step and not done yet.
//!
//! The same bits on any number of ranks: each pass on a subset of targets made of whole
//! groups of the density solve gives those targets the bits the pass on all of them gives
//! (the passes' active-set forms; tested in `tests/domains.rs`), the split is a function
//! of the replicated state only, and the exchange copies values without arithmetic.

use crate::tree::{ActiveSet, Tree};
use std::ops::Range;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// The collective operations the domains need, on `size()` ranks. Every rank must call
/// the same operations in the same order.
pub trait Communicator: Send + Sync {
    fn rank(&self) -> usize;
    fn size(&self) -> usize;
    /// Every rank's `mine`, concatenated in rank order (MPI_Allgatherv).
    fn all_gather(&self, mine: &[f64]) -> Vec<f64>;
    /// `send[q]` to rank `q`, for every `q`; returns what each rank sent this one, in rank
    /// order (MPI_Alltoallv). This default moves everything through [`Self::all_gather`]
    /// (every rank receives every message: right, but only for tests and few ranks).
    fn all_to_all(&self, send: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let size = self.size();
        assert_eq!(send.len(), size, "one message per rank");
        // [length to each rank] then the messages, per rank.
        let mut buf: Vec<f64> = send.iter().map(|m| m.len() as f64).collect();
        for m in send {
            buf.extend_from_slice(m);
        }
        let all = self.all_gather(&buf);
        let me = self.rank();
        let mut out = Vec::with_capacity(size);
        let mut at = 0;
        for _ in 0..size {
            let lens: Vec<usize> = all[at..at + size].iter().map(|&l| l as usize).collect();
            let skip: usize = lens[..me].iter().sum();
            let body = at + size;
            out.push(all[body + skip..body + skip + lens[me]].to_vec());
            at = body + lens.iter().sum::<usize>();
        }
        out
    }
}

/// What the domains cost: bytes sent, time waiting, and the balance of the work.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DomainStats {
    /// Bytes of this rank's results sent to the other ranks (each value counted once per
    /// receiving rank: the volume an all-gather must move, whatever its algorithm).
    pub bytes_sent: u64,
    /// Wall time in the exchanges: waiting for the slowest rank, and moving the data.
    pub exchange: Duration,
    /// Wall time of this rank's share of the passes, without the exchanges.
    pub compute: Duration,
}

/// The ranks' shares of the force stage; see the module documentation.
#[derive(Clone)]
pub struct Domains {
    pub comm: Arc<dyn Communicator>,
    pub stats: DomainStats,
}

impl std::fmt::Debug for Domains {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Domains")
            .field("rank", &self.comm.rank())
            .field("size", &self.comm.size())
            .field("stats", &self.stats)
            .finish()
    }
}

/// A particle's work in the split, on top of its neighbours: the density and force passes
/// cost about one unit per neighbour pair, and the per-particle work (the h solve's set-up,
/// gravity's share) about as much as this many pairs.
pub(crate) const WORK_PER_PARTICLE: u64 = 32;

impl Domains {
    pub fn new(comm: Arc<dyn Communicator>) -> Self {
        Domains {
            comm,
            stats: DomainStats::default(),
        }
    }

    pub fn rank(&self) -> usize {
        self.comm.rank()
    }

    pub fn size(&self) -> usize {
        self.comm.size()
    }

    /// The domains of this pass: contiguous ranges of the tree order with equal shares of
    /// the work of the `active` particles (all if None), each particle's work its neighbour
    /// count of the last density pass plus [`WORK_PER_PARTICLE`], cut only between the
    /// density solve's groups (a group solved in parts would search to another radius,
    /// which changes its particles' lists and so their sums' bits). The same on every
    /// rank, since it reads the replicated state only.
    pub fn split(
        &self,
        tree: &Tree,
        n_neighbours: &[u32],
        active: Option<&ActiveSet>,
    ) -> Vec<Range<usize>> {
        let cuts = tree.group_starts(crate::hydro::density::GROUP_SIZE);
        let mask = active.map(|a| a.mask.as_slice());
        split_by_work(n_neighbours, mask, self.size(), Some(&cuts))
    }

    /// This rank's targets: the `active` particles (all if None) of its domain.
    pub fn mine(&self, domains: &[Range<usize>], active: Option<&ActiveSet>) -> ActiveSet {
        let n = domains.last().map_or(0, |d| d.end);
        let own = &domains[self.rank()];
        ActiveSet::new(
            (0..n)
                .map(|i| own.contains(&i) && active.is_none_or(|a| a.mask[i]))
                .collect(),
        )
    }

    /// This rank's results for the exchange: `pack(i, buf)` appends the values of each of
    /// its targets `i` (the `active` particles of its domain), in tree order.
    pub fn pack(
        &self,
        domains: &[Range<usize>],
        active: Option<&ActiveSet>,
        pack: impl Fn(usize, &mut Vec<f64>),
    ) -> Vec<f64> {
        let mut mine = Vec::new();
        for i in targets(domains, self.rank(), active) {
            pack(i, &mut mine);
        }
        mine
    }

    /// Copies each rank's results ([`Self::pack`], `width` values per target) to all
    /// others: `unpack(i, vals)` stores them for the targets of every other rank.
    pub fn exchange(
        &mut self,
        domains: &[Range<usize>],
        active: Option<&ActiveSet>,
        width: usize,
        mine: Vec<f64>,
        mut unpack: impl FnMut(usize, &[f64]),
    ) {
        let t0 = Instant::now();
        let me = self.rank();
        let all = self.comm.all_gather(&mine);
        let mut at = 0;
        for r in 0..self.size() {
            for i in targets(domains, r, active) {
                if r != me {
                    unpack(i, &all[at..at + width]);
                }
                at += width;
            }
        }
        assert_eq!(at, all.len(), "ranks disagree on the domains");
        self.stats.bytes_sent += (mine.len() * 8 * (self.size() - 1)) as u64;
        self.stats.exchange += t0.elapsed();
    }

    /// Every rank's `mine` (a few numbers each: counts, timings), in rank order.
    pub fn gather_small(&self, mine: &[f64]) -> Vec<Vec<f64>> {
        let all = self.comm.all_gather(mine);
        all.chunks(mine.len().max(1)).map(<[f64]>::to_vec).collect()
    }

    /// Whether any rank says `yes`: decisions that read a clock or a signal (a checkpoint
    /// due, a stop) are taken by all ranks together.
    pub fn any(&self, yes: bool) -> bool {
        self.comm
            .all_gather(&[yes as u8 as f64])
            .iter()
            .any(|&v| v != 0.0)
    }
}

/// The targets of rank `r`: the `active` particles (all if None) of its domain.
fn targets<'a>(
    domains: &[Range<usize>],
    r: usize,
    active: Option<&'a ActiveSet>,
) -> impl Iterator<Item = usize> + 'a {
    domains[r]
        .clone()
        .filter(move |&i| active.is_none_or(|a| a.mask[i]))
}

/// Contiguous ranges of `0..n` (`n = n_neighbours.len()`), one per rank, of equal shares of
/// the work of the particles of `mask` (all if None), cut only at the ascending indices
/// `cuts` (anywhere if None).
pub fn split_by_work(
    n_neighbours: &[u32],
    mask: Option<&[bool]>,
    ranks: usize,
    cuts: Option<&[usize]>,
) -> Vec<Range<usize>> {
    let n = n_neighbours.len();
    let work = |i: usize| -> u64 {
        if mask.is_some_and(|m| !m[i]) {
            0
        } else {
            n_neighbours[i] as u64 + WORK_PER_PARTICLE
        }
    };
    let total: u64 = (0..n).map(work).sum();
    let mut out = Vec::with_capacity(ranks);
    let (mut start, mut sum, mut i, mut c) = (0, 0u64, 0, 0);
    for r in 1..ranks {
        // Rank r starts at the first allowed cut where the work before it reaches r/R of
        // the total.
        let goal = (total as u128 * r as u128 / ranks as u128) as u64;
        while i < n && sum + work(i) <= goal {
            sum += work(i);
            i += 1;
        }
        if let Some(cuts) = cuts {
            while c < cuts.len() && cuts[c] < i {
                c += 1;
            }
            let cut = cuts.get(c).copied().unwrap_or(n).min(n);
            while i < cut {
                sum += work(i);
                i += 1;
            }
        }
        out.push(start..i);
        start = i;
    }
    out.push(start..n);
    out
}

/// Ranks as threads of one process, for tests and for the single-machine benchmarks of
/// the exchange: the same collective calls as MPI, through shared memory.
pub struct ThreadRanks {
    rank: usize,
    shared: Arc<Shared>,
}

struct Shared {
    size: usize,
    round: Mutex<Round>,
    done: Condvar,
}

#[derive(Default)]
struct Round {
    generation: u64,
    parts: Vec<Option<Vec<f64>>>,
    /// The last completed round's result: stable until every rank has read it, since the
    /// next round cannot complete before each rank has joined it.
    last: Arc<Vec<f64>>,
}

impl ThreadRanks {
    /// `size` communicators, one per rank, to be used from `size` threads.
    pub fn new(size: usize) -> Vec<ThreadRanks> {
        let shared = Arc::new(Shared {
            size,
            round: Mutex::new(Round {
                parts: vec![None; size],
                ..Round::default()
            }),
            done: Condvar::new(),
        });
        (0..size)
            .map(|rank| ThreadRanks {
                rank,
                shared: shared.clone(),
            })
            .collect()
    }
}

impl ThreadRanks {
    /// `f` on `size` ranks, each a thread of this process with its communicator; their
    /// results in rank order.
    pub fn run<T: Send>(size: usize, f: impl Fn(&ThreadRanks) -> T + Sync) -> Vec<T> {
        std::thread::scope(|s| {
            let f = &f;
            let hs: Vec<_> = ThreadRanks::new(size)
                .into_iter()
                .map(|c| s.spawn(move || f(&c)))
                .collect();
            hs.into_iter()
                .map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
                .collect()
        })
    }
}

/// `0..n` cut into `ranks` contiguous ranges of equal size (to within one).
pub fn even_slots(n: usize, ranks: usize) -> Vec<Range<usize>> {
    (0..ranks)
        .map(|r| r * n / ranks..(r + 1) * n / ranks)
        .collect()
}

impl Communicator for ThreadRanks {
    fn rank(&self) -> usize {
        self.rank
    }

    fn size(&self) -> usize {
        self.shared.size
    }

    fn all_gather(&self, mine: &[f64]) -> Vec<f64> {
        let s = &self.shared;
        let mut round = s.round.lock().unwrap_or_else(|e| e.into_inner());
        let generation = round.generation;
        round.parts[self.rank] = Some(mine.to_vec());
        if round.parts.iter().all(Option::is_some) {
            let all: Vec<f64> = round
                .parts
                .iter_mut()
                .flat_map(|p| p.take().unwrap_or_default())
                .collect();
            round.last = Arc::new(all);
            round.generation += 1;
            s.done.notify_all();
        } else {
            while round.generation == generation {
                round = s.done.wait(round).unwrap_or_else(|e| e.into_inner());
            }
        }
        round.last.to_vec()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_split_covers_every_particle_once_with_equal_work() {
        let nb: Vec<u32> = (0..1000).map(|i| (i % 7 * 10) as u32).collect();
        for ranks in 1..6 {
            let d = split_by_work(&nb, None, ranks, None);
            assert_eq!(d.len(), ranks);
            assert_eq!(d[0].start, 0);
            assert_eq!(d[ranks - 1].end, 1000);
            for w in d.windows(2) {
                assert_eq!(w[0].end, w[1].start);
            }
            let work = |r: &Range<usize>| {
                r.clone()
                    .map(|i| nb[i] as u64 + WORK_PER_PARTICLE)
                    .sum::<u64>()
            };
            let total: u64 = d.iter().map(work).sum();
            // Each share within one particle's largest work (60 + 32) of the mean.
            for r in &d {
                assert!((work(r) as f64 - total as f64 / ranks as f64).abs() <= 92.0);
            }
            // Cut only at multiples of 10: each range starts at one.
            let cuts: Vec<usize> = (0..=100).map(|k| 10 * k).collect();
            let d = split_by_work(&nb, None, ranks, Some(&cuts));
            assert_eq!(d.len(), ranks);
            assert_eq!(d[ranks - 1].end, 1000);
            for w in d.windows(2) {
                assert_eq!(w[0].end, w[1].start);
                assert_eq!(w[1].start % 10, 0);
            }
        }
    }

    #[test]
    fn thread_ranks_gather_in_rank_order() {
        let comms = ThreadRanks::new(3);
        let out: Vec<Vec<f64>> = std::thread::scope(|s| {
            let hs: Vec<_> = comms
                .iter()
                .map(|c| {
                    s.spawn(move || {
                        let mut last = Vec::new();
                        for round in 0..50 {
                            let mine = vec![(c.rank() * 100 + round) as f64; c.rank() + 1];
                            last = c.all_gather(&mine);
                            assert_eq!(last.len(), 6);
                            assert_eq!(last[0], round as f64);
                            assert_eq!(last[5], (200 + round) as f64);
                        }
                        last
                    })
                })
                .collect();
            hs.into_iter().map(|h| h.join().unwrap()).collect()
        });
        assert!(out.iter().all(|o| o == &out[0]));
    }

    #[test]
    fn thread_ranks_send_each_rank_its_own_message() {
        let comms = ThreadRanks::new(4);
        std::thread::scope(|s| {
            for c in &comms {
                s.spawn(move || {
                    for round in 0..20 {
                        let me = c.rank();
                        // To rank q: q + 1 copies of (100 me + q + round); none to itself.
                        let send: Vec<Vec<f64>> = (0..4)
                            .map(|q| match q == me {
                                true => Vec::new(),
                                false => vec![(100 * me + q + round) as f64; q + 1],
                            })
                            .collect();
                        let got = c.all_to_all(&send);
                        for (r, m) in got.iter().enumerate() {
                            let want = match r == me {
                                true => Vec::new(),
                                false => vec![(100 * r + me + round) as f64; me + 1],
                            };
                            assert_eq!(m, &want, "rank {me} from {r}");
                        }
                    }
                });
            }
        });
    }
}
