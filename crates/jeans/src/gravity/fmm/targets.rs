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
    /// `list[before[start]..before[end]]`.
    pub(super) before: Vec<u32>,
    /// The targets' tree-order indices, increasing.
    pub(super) list: Vec<u32>,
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
        let mut before = Vec::with_capacity(n + 1);
        let mut list = Vec::with_capacity(active.map_or(n, |_| 0));
        before.push(0);
        for i in 0..n {
            if active.is_none_or(|a| a[i]) {
                list.push(i as u32);
            }
            before.push(list.len() as u32);
        }
        let mut node = vec![NO_SINKS; tree.nodes.len()];
        let mut by_slot = vec![NO_SINKS; n_slots];
        for (i, nd) in tree.nodes.iter().enumerate() {
            if !leaves.active[i] {
                continue;
            }
            let r = nd.range();
            let k = (before[r.end] - before[r.start]) as usize;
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

    /// The targets of node i (tree-order indices).
    pub(super) fn of(&self, tree: &Tree, i: usize) -> &[u32] {
        let r = tree.nodes[i].range();
        &self.list[self.before[r.start] as usize..self.before[r.end] as usize]
    }
}
