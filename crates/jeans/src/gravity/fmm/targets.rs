//! The targets: the particles whose field is wanted (all of them, or the active ones of
//! individual time steps), per node, so that the walk and the downward pass skip what no
//! target receives.

use super::upward::GravityLeaves;
use crate::tree::Tree;

/// A node holds no targets, some, or only targets ([`Targets::node`]).
pub(super) const NO_SINKS: u8 = 0;
pub(super) const SOME_SINKS: u8 = 1;
pub(super) const ALL_SINKS: u8 = 2;

/// The particles whose field is wanted (the targets), per node: the walk skips what no target
/// receives.
pub(super) struct Targets {
    /// Per tree node (visited ones only): [`NO_SINKS`], [`SOME_SINKS`] or [`ALL_SINKS`].
    pub(super) node: Vec<u8>,
    /// The same by slot, for the M2L queue (which holds slots).
    pub(super) slot: Vec<u8>,
    /// Targets before each tree-order particle (`n + 1` entries): those of node i are
    /// `list[before[start]..before[end]]`. `None` where every particle is a target.
    pub(super) before: Option<Vec<u32>>,
    /// The targets' tree-order indices, increasing; empty where every particle is a target
    /// (a node's are then its range, [`Ids::Range`]: the identity list and the offsets were
    /// 8 bytes a particle at the solve's peak, issue 27).
    pub(super) list: Vec<u32>,
}

/// Some targets' tree-order indices, increasing: a node's particles (every particle a
/// target) or part of [`Targets::list`].
#[derive(Clone, Copy)]
pub(super) enum Ids<'a> {
    /// `start..end`.
    Range(usize, usize),
    List(&'a [u32]),
}

impl<'a> Ids<'a> {
    #[inline(always)]
    pub(super) fn len(&self) -> usize {
        match *self {
            Ids::Range(a, b) => b - a,
            Ids::List(l) => l.len(),
        }
    }

    #[inline(always)]
    pub(super) fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The j-th index.
    #[inline(always)]
    pub(super) fn get(&self, j: usize) -> usize {
        match *self {
            Ids::Range(a, _) => a + j,
            Ids::List(l) => l[j] as usize,
        }
    }

    #[inline(always)]
    pub(super) fn iter(self) -> impl Iterator<Item = usize> + 'a {
        (0..self.len()).map(move |j| self.get(j))
    }

    /// Consecutive runs of `n` indices (the last one shorter), as `slice::chunks`.
    pub(super) fn chunks(self, n: usize) -> impl Iterator<Item = Ids<'a>> {
        let len = self.len();
        (0..len).step_by(n).map(move |s| {
            let e = len.min(s + n);
            match self {
                Ids::Range(a, _) => Ids::Range(a + s, a + e),
                Ids::List(l) => Ids::List(&l[s..e]),
            }
        })
    }
}

impl Targets {
    pub(super) fn new(
        tree: &Tree,
        leaves: &GravityLeaves,
        slot: &[u32],
        n_slots: usize,
        n: usize,
        active: Option<&[bool]>,
    ) -> Targets {
        let (before, list) = match active {
            None => (None, Vec::new()),
            Some(a) => {
                let mut before = Vec::with_capacity(n + 1);
                let mut list = Vec::new();
                before.push(0);
                for (i, &on) in a.iter().enumerate() {
                    if on {
                        list.push(i as u32);
                    }
                    before.push(list.len() as u32);
                }
                (Some(before), list)
            }
        };
        let count = |r: std::ops::Range<usize>| match &before {
            None => r.len(),
            Some(b) => (b[r.end] - b[r.start]) as usize,
        };
        let mut node = vec![NO_SINKS; tree.nodes.len()];
        let mut by_slot = vec![NO_SINKS; n_slots];
        for (i, nd) in tree.nodes.iter().enumerate() {
            if !leaves.active[i] {
                continue;
            }
            let r = nd.range();
            let k = count(r.clone());
            node[i] = match k {
                0 => NO_SINKS,
                k if k == r.len() => ALL_SINKS,
                _ => SOME_SINKS,
            };
            by_slot[slot[i] as usize] = node[i];
        }
        Targets {
            node,
            slot: by_slot,
            before,
            list,
        }
    }

    /// The targets of node i.
    pub(super) fn of(&self, tree: &Tree, i: usize) -> Ids<'_> {
        let r = tree.nodes[i].range();
        match &self.before {
            None => Ids::Range(r.start, r.end),
            Some(b) => Ids::List(&self.list[b[r.start] as usize..b[r.end] as usize]),
        }
    }

    /// Whether any of the tree-order particles `r` is a target.
    #[inline(always)]
    pub(super) fn any_in(&self, r: std::ops::Range<usize>) -> bool {
        match &self.before {
            None => !r.is_empty(),
            Some(b) => b[r.end] > b[r.start],
        }
    }
}
