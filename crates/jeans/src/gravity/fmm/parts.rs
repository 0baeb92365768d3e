//! The FMM on ranks that hold the particles in parts: gravity's locally essential tree
//! (docs/mpi.md; Warren & Salmon 1993, SC'93; Dehnen 2014 ComAC 1:1, §5).
//!
//! Each rank holds whole subtrees of the global tree ([`TreeInParts`]). It computes their
//! expansions; the subtree roots' go to every rank, which then computes the top nodes above
//! them by M2M as one process does. Each rank sends the others its skeleton: the nodes that
//! hold its targets, with their expansion centres and radii. An owner replays on it the
//! dual-tree walk's decisions ([`super::walk`]) for every pair of an asker's node with one
//! of its own: where the walk would open its node it sends the children, where it would
//! need a leaf's particles, those. Where the walk could take a leaf-cell interaction
//! (decided on the asker's particles, which the owner has not) it assumes not, which sends
//! more, never less. Each rank then walks its essential tree with its own particles as the
//! targets: the walk visits, for each target, the interactions of one process's walk in the
//! same order ([`super::fmm_gravity_active`]'s argument), so every target gets one
//! process's bits. A walk that still lacks a node raises the tree's `missing` flag and the
//! solve fails with a message rather than give a wrong field.

use super::accept::{acceptable, set_critical_radii, Side};
use super::upward::{slots, upward_from, Geom, Given, GravityLeaves, Upward};
use super::{check, walk_down, GravityParams, Softening, Sources};
use crate::arch;
use crate::boundary::Boundary;
use crate::domain::Communicator;
use crate::gravity::multipole::Tables;
use crate::tree::distributed::TreeInParts;
use crate::tree::essential::{Essential, Halo, Known, Marks};
use crate::tree::{Node, DEFAULT_LEAF_SIZE};
use std::collections::HashMap;
use std::ops::Range;

/// One rank's share of a distributed gravity solve.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PartsGravity {
    /// Accelerations and potentials of this rank's particles (slot order; zero where not
    /// a target).
    pub acc: Vec<[f64; 3]>,
    pub pot: Vec<f64>,
    /// Interactions done on this rank (as [`super::GravityResult`]).
    pub m2l: u64,
    pub m2p: u64,
    pub p2p_pairs: u64,
    /// Other ranks' particles received.
    pub halo: u64,
    /// Other ranks' nodes received with their expansions.
    pub nodes: u64,
    /// Bytes sent to other ranks: the skeleton, the roots' expansions, the answers.
    pub bytes_sent: u64,
    /// Wall seconds of this rank's walk and downward pass: its own work, without the
    /// exchanges' waiting (what a load balance evens out).
    pub walk_seconds: f64,
}

/// Values per node of the skeleton: global index, centre, r_max, r_crit, softening
/// support, global count, leaf flag, global index of the right child, bounds.
const SKELETON: usize = 16;
/// Values per node's geometry sent with it: centre, r_max, mass, softening support.
const GEOM: usize = 6;
/// Values per halo particle: position, mass, softening.
const PARTICLE: usize = 5;

/// Softened self-gravity by the FMM over the ranks of `comm`, each holding `tip`'s part
/// (`pos`, `mass`, `eps`: its particles in slot order). Every rank's targets (all its
/// particles, or those with `active[i]`) get the accelerations and potentials that
/// [`super::fmm_gravity_active`] on all particles at once gives them, bit for bit.
/// Collective; isolated boundary; the geometric opening criterion only.
pub fn fmm_gravity_in_parts(
    comm: &dyn Communicator,
    tip: &TreeInParts,
    pos: &[[f64; 3]],
    mass: &[f64],
    eps: &[f64],
    params: &GravityParams,
    active: Option<&[bool]>,
) -> Result<PartsGravity, String> {
    let n = pos.len();
    if mass.len() != n || eps.len() != n || active.is_some_and(|a| a.len() != n) {
        return Err(format!(
            "gravity: {n} positions with {} masses, {} softenings",
            mass.len(),
            eps.len()
        ));
    }
    if params.tolerance.is_some() {
        return Err("gravity: the tolerance criterion is not available on several ranks yet; use theta alone".into());
    }
    let halo = Halo::new(comm, tip, Boundary::Open);
    let t = Tables::new(params.order);
    let (nt, nc) = (t.len(), t.compact_len());
    let leaf_size = params.leaf_size;
    let gleaf_of = |node: &Node| node.is_leaf() || node.count as usize <= leaf_size;
    // Top nodes that are gravity leaves (with larger FMM leaves than the density groups a
    // build keeps on one rank) are computed from their particles: every rank gets them.
    let small_tops: Vec<usize> = (halo.top.iter().copied())
        .filter(|&i| {
            let n = halo.node(i);
            let anc = |j: usize| {
                let a = halo.node(j);
                j < i && a.start <= n.start && n.start < a.start + a.count
            };
            gleaf_of(n) && !(halo.top.iter().copied()).any(|j| anc(j) && gleaf_of(halo.node(j)))
        })
        .collect();
    let own_sub: Vec<Range<usize>> = tip.roots.iter().map(|&(r, s)| r..r + s).collect();
    let is_own = |g: usize| own_sub.iter().any(|s| s.contains(&g));
    let under = |top: usize, g: usize| {
        let (a, b) = (halo.node(top), halo.node(g));
        a.start <= b.start && b.start + b.count <= a.start + a.count
    };
    let first: Vec<Vec<f64>> = (0..halo.size)
        .map(|r| {
            let has = r != halo.me
                && halo.roots_of[r]
                    .iter()
                    .any(|&(g, _)| small_tops.iter().any(|&s| under(s, g)));
            if has {
                vec![1.0]
            } else {
                Vec::new()
            }
        })
        .collect();
    let pack = |i: usize, out: &mut Vec<f64>| {
        out.extend(pos[i]);
        out.extend([mass[i], eps[i]]);
    };
    // (A subtree's nodes are consecutive in `halo.known`: node `i` at `p` has its right
    // child at `p + right - i`.)
    let mark_whole = |marks: &mut Marks, g: usize| {
        let mut stack = vec![halo.at(g)];
        while let Some(p) = stack.pop() {
            let (i, node, _) = &halo.known[p];
            if node.is_leaf() {
                marks.raise_at(p, Known::Held);
            } else {
                marks.raise_at(p, Known::Opened);
                stack.extend([p + 1, p + node.right as usize - i]);
            }
        }
    };
    let mark_small_tops = |_: &[f64]| {
        let mut marks = halo.marks();
        for &(g, _) in &tip.roots {
            if small_tops.iter().any(|&s| under(s, g)) {
                mark_whole(&mut marks, g);
            }
        }
        marks
    };
    let bare = halo.exchange(
        DEFAULT_LEAF_SIZE,
        &first,
        mark_small_tops,
        PARTICLE,
        pack,
        0,
        |_, _| {},
    );
    check(&bare.tree, params)?;
    let local = |ess: &Essential, g: usize| ess.global.binary_search(&g).ok();
    let (bpos, bmass, beps) = halo_particles(&bare, pos, mass, eps);
    let leaves_b = GravityLeaves::new(&bare.tree, leaf_size);
    // This rank's visited subtree roots, their expansions from its particles.
    let own_roots: Vec<usize> = (tip.roots.iter())
        .filter_map(|&(g, _)| local(&bare, g))
        .filter(|&b| leaves_b.active[b])
        .collect();
    let first_pass = Given {
        roots: HashMap::new(),
        roots_only: Some(&own_roots),
    };
    let up1 = upward_from(
        &bare.tree,
        &leaves_b,
        &t,
        &bpos,
        &bmass,
        Softening::Each(&beps),
        &first_pass,
        None,
    );
    let mut msg = Vec::new();
    for (&b, full) in own_roots.iter().zip(&up1.roots_full) {
        msg.push(bare.global[b] as f64);
        put_geom(&mut msg, up1.geom_of(b));
        msg.extend_from_slice(full);
    }
    let mut bytes_sent = bare.bytes_sent + 8 * (msg.len() * (halo.size - 1)) as u64;
    let all = comm.all_gather(&msg);
    let mut roots = HashMap::new();
    for c in all.chunks(1 + GEOM + nt) {
        if let Some(b) = local(&bare, c[0] as usize) {
            roots.insert(b, (get_geom(&c[1..]), &c[1 + GEOM..]));
        }
    }
    let second_pass = Given {
        roots,
        roots_only: None,
    };
    let mut up_b = upward_from(
        &bare.tree,
        &leaves_b,
        &t,
        &bpos,
        &bmass,
        Softening::Each(&beps),
        &second_pass,
        Some(up1),
    );
    set_critical_radii(&mut up_b, params);
    // The skeleton: the visited nodes that hold this rank's targets.
    let target = |i: usize| active.is_none_or(|a| a[i]);
    let mine = &tip.slots[halo.me];
    let mut before = vec![0u32; bare.slot.len() + 1];
    let mut own_before = vec![0u32; bare.slot.len() + 1];
    for (l, &s) in bare.slot.iter().enumerate() {
        let own = mine.contains(&s);
        before[l + 1] = before[l] + (own && target(s - mine.start)) as u32;
        own_before[l + 1] = own_before[l] + own as u32;
    }
    let mut skeleton = Vec::new();
    for (b, node) in bare.tree.nodes.iter().enumerate() {
        let r = node.range();
        if !leaves_b.active[b] || before[r.end] == before[r.start] {
            continue;
        }
        let g = up_b.geom_of(b);
        let right = if node.is_leaf() {
            0
        } else {
            bare.global[node.right as usize]
        };
        skeleton.extend([
            bare.global[b] as f64,
            g.z[0],
            g.z[1],
            g.z[2],
            g.rmax,
            g.rcrit,
        ]);
        skeleton.extend([g.hsoft, bare.tree.walk_count(b) as f64]);
        skeleton.extend([leaves_b.leaf[b] as u8 as f64, right as f64]);
        skeleton.extend(node.lo.iter().chain(&node.hi));
    }
    // Each owner gets the part of the skeleton that its subtrees leave open: this rank
    // first replays the walk against the owner's subtree roots (whose expansions it has)
    // and sends the subtrees of its nodes in the pairs it cannot decide, with their
    // ancestors.
    let mine_nodes = ReplayNodes::new(&skeleton, &bare, &up_b, &leaves_b);
    let range_of = |g: usize| halo.node(g).range();
    let requests: Vec<Vec<f64>> = (0..halo.size)
        .map(|r| {
            if r == halo.me {
                return Vec::new();
            }
            let theirs = &tip.slots[r];
            let root_of_r = |g: usize| halo.roots_of[r].iter().any(|&(i, _)| i == g);
            let has_r = |_: u32, g: usize| {
                let x = range_of(g);
                x.start < theirs.end && theirs.start < x.end
            };
            let mut sim = Replay {
                nodes: &mine_nodes,
                halo: &halo,
                own_node: &root_of_r,
                owner_has: &has_r,
                own_roots: &[],
                local: true,
                marks: halo.marks(),
                whole: Vec::new(),
            };
            sim.start();
            let mut ranges: Vec<Range<usize>> = sim.whole.iter().map(|&g| range_of(g)).collect();
            ranges.sort_by_key(|x| x.start);
            // Their union, as disjoint ranges in order.
            let mut open: Vec<Range<usize>> = Vec::new();
            for x in ranges {
                match open.last_mut() {
                    Some(o) if x.start <= o.end => o.end = o.end.max(x.end),
                    _ => open.push(x),
                }
            }
            // Tree ranges nest or are disjoint: a node meets an open one iff it lies in it
            // or above it.
            let meets = |x: &Range<usize>| {
                let k = open.partition_point(|o| o.end <= x.start);
                k < open.len() && open[k].start < x.end
            };
            (skeleton.chunks(SKELETON))
                .filter(|c| meets(&range_of(c[0] as usize)))
                .flatten()
                .copied()
                .collect()
        })
        .collect();
    let owner_has = |b: u32, _: usize| {
        b != u32::MAX && {
            let r = bare.tree.nodes[b as usize].range();
            own_before[r.end] > own_before[r.start]
        }
    };
    let replay = |m: &[f64]| {
        let nodes = ReplayNodes::new(m, &bare, &up_b, &leaves_b);
        let mut sim = Replay {
            nodes: &nodes,
            halo: &halo,
            own_node: &is_own,
            owner_has: &owner_has,
            own_roots: &tip.roots,
            local: false,
            marks: halo.marks(),
            whole: Vec::new(),
        };
        sim.start();
        let Replay {
            mut marks,
            mut whole,
            ..
        } = sim;
        // Nodes whose particles are wanted come whole (each once: many pairs need one).
        whole.sort_unstable();
        whole.dedup();
        for g in whole {
            mark_whole(&mut marks, g);
        }
        marks
    };
    let node_pack = |g: usize, out: &mut Vec<f64>| {
        let b = local(&bare, g).expect("an own node");
        put_geom(out, &up_b.geom_or_default(b));
        match up_b.slot[b] {
            u32::MAX => out.extend(std::iter::repeat_n(f64::NAN, nc)),
            s => out.extend_from_slice(&up_b.reduced[s as usize * nc..(s as usize + 1) * nc]),
        }
    };
    let ess = halo.exchange(
        DEFAULT_LEAF_SIZE,
        &requests,
        replay,
        PARTICLE,
        pack,
        GEOM + nc,
        node_pack,
    );
    bytes_sent += ess.bytes_sent;
    // The essential tree's expansions: what the bare tree has, and what came with the nodes.
    let leaves_e = GravityLeaves::new(&ess.tree, leaf_size);
    let (slot, nsub, n_active) = slots(&ess.tree, &leaves_e);
    let mut geom = vec![Geom::default(); n_active];
    let mut reduced = vec![0.0; n_active * nc];
    let mut nodes = 0;
    for (l, &g) in ess.global.iter().enumerate() {
        if !leaves_e.active[l] {
            continue;
        }
        let at = slot[l] as usize * nc;
        let dst = &mut reduced[at..at + nc];
        match local(&bare, g) {
            Some(b) => {
                geom[slot[l] as usize] = up_b.geom_or_default(b);
                let s = up_b.slot[b] as usize * nc;
                dst.copy_from_slice(&up_b.reduced[s..s + nc]);
            }
            None => {
                let e = &ess.node_extra[l * (GEOM + nc)..(l + 1) * (GEOM + nc)];
                geom[slot[l] as usize] = get_geom(e);
                dst.copy_from_slice(&e[GEOM..]);
                nodes += 1;
            }
        }
    }
    drop((up_b, bare));
    let mut up = Upward {
        geom,
        slot,
        reduced,
        nsub,
        tolerance: None,
        roots_full: Vec::new(),
    };
    set_critical_radii(&mut up, params);
    let (epos, emass, eeps) = halo_particles(&ess, pos, mass, eps);
    let targets: Vec<bool> = (0..ess.slot.len())
        .map(|l| ess.own.contains(&l) && target(l - ess.own.start))
        .collect();
    let sources = Sources {
        pos: &epos,
        mass: &emass,
        eps: Softening::Each(&eeps),
    };
    let batched = arch::isa() == arch::Isa::Avx512;
    let clock = std::time::Instant::now();
    let out = walk_down(
        &ess.tree,
        &leaves_e,
        &t,
        up,
        sources,
        params,
        Some(&targets),
        batched,
    );
    let walk_seconds = clock.elapsed().as_secs_f64();
    let missing = comm.all_gather(&[ess.missing() as u8 as f64]);
    if missing.iter().any(|&v| v != 0.0) {
        return Err("gravity: a rank's walk reached a node its essential tree lacks (a fault of the distributed FMM, please report it)".into());
    }
    let own = ess.own.clone();
    let mut acc = vec![[0.0; 3]; n];
    let mut pot = vec![0.0; n];
    if !own.is_empty() {
        acc.copy_from_slice(&out.acc[own.clone()]);
        pot.copy_from_slice(&out.pot[own.clone()]);
    }
    Ok(PartsGravity {
        acc,
        pot,
        m2l: out.m2l,
        m2p: out.m2p,
        p2p_pairs: out.p2p_pairs,
        halo: (ess.slot.len() - own.len()) as u64,
        nodes,
        bytes_sent,
        walk_seconds,
    })
}

/// Positions, masses and softenings of an essential tree's particles: this rank's own from
/// the arguments, the halo's from the owners' values.
fn halo_particles(
    ess: &Essential,
    pos: &[[f64; 3]],
    mass: &[f64],
    eps: &[f64],
) -> (Vec<[f64; 3]>, Vec<f64>, Vec<f64>) {
    let m = ess.slot.len();
    let (mut p, mut ms, mut e) = (
        Vec::with_capacity(m),
        Vec::with_capacity(m),
        Vec::with_capacity(m),
    );
    let mut h = ess.halo.chunks(PARTICLE);
    for l in 0..m {
        if ess.own.contains(&l) {
            let i = l - ess.own.start;
            p.push(pos[i]);
            ms.push(mass[i]);
            e.push(eps[i]);
        } else {
            let v = h.next().expect("a halo particle's values");
            p.push([v[0], v[1], v[2]]);
            ms.push(v[3]);
            e.push(v[4]);
        }
    }
    (p, ms, e)
}

fn put_geom(out: &mut Vec<f64>, g: &Geom) {
    out.extend(g.z);
    out.extend([g.rmax, g.mass, g.hsoft]);
}

fn get_geom(c: &[f64]) -> Geom {
    Geom {
        z: [c[0], c[1], c[2]],
        rmax: c[3],
        rcrit: 0.0,
        mass: c[4],
        hsoft: c[5],
    }
}

/// An owner's replay of the walk's decisions for the pairs of an asker's nodes with its
/// own, marking what the asker will need of its subtrees.
struct Replay<'a> {
    /// The nodes the decisions read.
    nodes: &'a ReplayNodes,
    halo: &'a Halo<'a>,
    /// Whether a node (global index) is one of the owner's (of its subtrees).
    own_node: &'a dyn Fn(usize) -> bool,
    /// Whether a node (its position in the bare tree, `u32::MAX` if none there, and its
    /// global index) holds particles of the owner.
    owner_has: &'a dyn Fn(u32, usize) -> bool,
    own_roots: &'a [(usize, usize)],
    /// The asker's own replay against another rank's subtree roots: a pair it cannot
    /// decide there puts its asker's side in `whole` (what that rank must see).
    local: bool,
    marks: Marks,
    /// Nodes whose particles the asker needs (in `local`, the asker's nodes to send).
    whole: Vec<usize>,
}

/// What a replay reads of the nodes, by increasing global index: an asker's skeleton
/// records and, for the nodes without one, the owner's bare tree. Looked up once, so that
/// the replay's pairs go by position (children included: `NONE` where not known).
struct ReplayNodes {
    global: Vec<usize>,
    info: Vec<Info>,
    /// Whether the asker has a record of the node (it holds the asker's targets).
    asker: Vec<bool>,
    /// The node's position in the bare tree (`u32::MAX`: not there).
    bare: Vec<u32>,
}

const NONE: usize = usize::MAX;

impl ReplayNodes {
    /// From an asker's skeleton (records of [`SKELETON`] values, by increasing global
    /// index) and the owner's bare tree.
    fn new(asker: &[f64], bare: &Essential, up: &Upward, leaves: &GravityLeaves) -> Self {
        let records = asker.chunks(SKELETON);
        let mut global: Vec<usize> = records.clone().map(|c| c[0] as usize).collect();
        global.extend_from_slice(&bare.global);
        global.sort_unstable();
        global.dedup();
        let at = |g: usize| global.binary_search(&g).unwrap_or(NONE);
        let mut info: Vec<Option<Info>> = vec![None; global.len()];
        let mut has = vec![false; global.len()];
        let mut in_bare = vec![u32::MAX; global.len()];
        for (b, &g) in bare.global.iter().enumerate() {
            let p = at(g);
            in_bare[p] = b as u32;
            let node = &bare.tree.nodes[b];
            let geom = up.geom_or_default(b);
            let leaf = leaves.leaf[b];
            info[p] = Some(Info {
                z: geom.z,
                rmax: geom.rmax,
                rcrit: geom.rcrit,
                hsoft: geom.hsoft,
                count: bare.tree.walk_count(b),
                leaf,
                children: (!leaf && !node.is_leaf())
                    .then(|| (at(g + 1), at(bare.global[node.right as usize]))),
                lo: node.lo,
                hi: node.hi,
            });
        }
        // An asker's record overrides the bare tree's (it knows the node's targets).
        for c in records {
            let g = c[0] as usize;
            let p = at(g);
            let leaf = c[8] != 0.0;
            let right = c[9] as usize;
            has[p] = true;
            info[p] = Some(Info {
                z: [c[1], c[2], c[3]],
                rmax: c[4],
                rcrit: c[5],
                hsoft: c[6],
                count: c[7] as u32,
                leaf,
                children: (!leaf && right != 0).then(|| (at(g + 1), at(right))),
                lo: [c[10], c[11], c[12]],
                hi: [c[13], c[14], c[15]],
            });
        }
        ReplayNodes {
            global,
            info: info
                .into_iter()
                .map(|i| i.expect("every node read"))
                .collect(),
            asker: has,
            bare: in_bare,
        }
    }
}

/// What the walk's decisions read of a node.
#[derive(Clone, Copy)]
struct Info {
    z: [f64; 3],
    rmax: f64,
    rcrit: f64,
    hsoft: f64,
    count: u32,
    leaf: bool,
    children: Option<(usize, usize)>,
    /// The node's bounds.
    lo: [f64; 3],
    hi: [f64; 3],
}

impl Info {
    fn side(&self) -> Side {
        Side {
            radius: self.rmax,
            rcrit: self.rcrit,
            mass: 0.0,
            node: 0,
            soft: self.hsoft,
        }
    }

    /// Whether [`super::m2p`]'s leaf-cell test of this leaf against `cell` surely passes:
    /// it does for every particle if it does at the distance of the leaf's box from the
    /// cell's centre (shortened by far more than the round-off of the particles' distances)
    /// with the leaf's largest softening.
    fn surely_leaf_cell(&self, cell: &Info) -> bool {
        if self.rmax < cell.rmax {
            return false;
        }
        let d2: f64 = (0..3)
            .map(|k| {
                (self.lo[k] - cell.z[k])
                    .max(cell.z[k] - self.hi[k])
                    .max(0.0)
                    .powi(2)
            })
            .sum();
        let point = Side {
            radius: 0.0,
            rcrit: 0.0,
            ..self.side()
        };
        acceptable(&None, d2.sqrt() * (1.0 - 1e-12), point, cell.side())
    }
}

impl Replay<'_> {
    /// The replay of the walk from the root.
    fn start(&mut self) {
        if let Ok(p) = self.nodes.global.binary_search(&0) {
            self.self_interaction(p);
        }
    }

    /// Whether the node at `p` holds the asker's targets.
    fn asker_has(&self, p: usize) -> bool {
        p != NONE && self.nodes.asker[p]
    }

    fn owner_has(&self, p: usize) -> bool {
        p != NONE && (self.owner_has)(self.nodes.bare[p], self.nodes.global[p])
    }

    fn self_interaction(&mut self, p: usize) {
        if !(self.asker_has(p) && self.owner_has(p)) {
            return;
        }
        let i = self.nodes.info[p];
        let g = self.nodes.global[p];
        if i.leaf {
            if self.local {
                self.whole.push(g);
            } else {
                self.need(p);
            }
            return;
        }
        let Some((l, r)) = i.children else { return };
        self.self_interaction(l);
        self.self_interaction(r);
        self.mutual(l, r);
    }

    /// As [`super::walk::Walk::mutual`], a leaf-cell interaction assumed not taken.
    fn mutual(&mut self, a: usize, b: usize) {
        let relevant =
            (self.asker_has(a) && self.owner_has(b)) || (self.owner_has(a) && self.asker_has(b));
        if !relevant {
            return;
        }
        // (Both are known: an unknown node has neither side's particles.)
        let (ia, ib) = (self.nodes.info[a], self.nodes.info[b]);
        let r = [ia.z[0] - ib.z[0], ia.z[1] - ib.z[1], ia.z[2] - ib.z[2]];
        let dist = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
        if acceptable(&None, dist, ia.side(), ib.side()) {
            return;
        }
        if self.local {
            // The owner's roots' insides, and the particles of a leaf holding some of its,
            // are the owner's to decide.
            let touches = |x: usize, i: &Info| {
                (self.own_node)(self.nodes.global[x]) || (i.leaf && self.owner_has(x))
            };
            if touches(a, &ia) || touches(b, &ib) {
                for x in [a, b] {
                    if self.asker_has(x) {
                        self.whole.push(self.nodes.global[x]);
                    }
                }
                return;
            }
        }
        match (ia.leaf, ib.leaf) {
            (true, true) => {
                self.need(a);
                self.need(b);
            }
            // The leaf-cell test reads the leaf's particles only for a leaf at least as
            // wide as the cell ([`super::m2p`]).
            (false, true) => {
                if ib.rmax >= ia.rmax {
                    self.need(b);
                }
                if !ib.surely_leaf_cell(&ia) {
                    self.split_first(a, &ia, b);
                }
            }
            (true, false) => {
                if ia.rmax >= ib.rmax {
                    self.need(a);
                }
                if !ia.surely_leaf_cell(&ib) {
                    self.split_second(a, b, &ib);
                }
            }
            (false, false) => {
                let both = (ia.count + ib.count) as usize > super::TASK_CUTOFF
                    && ia.rmax < 2.0 * ib.rmax
                    && ib.rmax < 2.0 * ia.rmax;
                if both {
                    self.open(a);
                    self.open(b);
                    if let (Some((a1, a2)), Some((b1, b2))) = (ia.children, ib.children) {
                        for (x, y) in [(a1, b1), (a2, b2), (a1, b2), (a2, b1)] {
                            self.mutual(x, y);
                        }
                    }
                } else if ia.rmax >= ib.rmax {
                    self.split_first(a, &ia, b);
                } else {
                    self.split_second(a, b, &ib);
                }
            }
        }
    }

    /// Node `a` split against `b`, in the walk's order.
    fn split_first(&mut self, a: usize, ia: &Info, b: usize) {
        self.open(a);
        if let Some((a1, a2)) = ia.children {
            self.mutual(a1, b);
            self.mutual(a2, b);
        }
    }

    /// Node `b` split against `a`, in the walk's order.
    fn split_second(&mut self, a: usize, b: usize, ib: &Info) {
        self.open(b);
        if let Some((b1, b2)) = ib.children {
            self.mutual(a, b1);
            self.mutual(a, b2);
        }
    }

    fn open(&mut self, p: usize) {
        let g = self.nodes.global[p];
        if (self.own_node)(g) {
            self.halo.raise(&mut self.marks, g, Known::Opened);
        }
    }

    /// The asker needs the particles of the node at `p`: this rank's under it.
    fn need(&mut self, p: usize) {
        let g = self.nodes.global[p];
        if (self.own_node)(g) {
            self.whole.push(g);
            return;
        }
        if !self.owner_has(p) {
            return;
        }
        let top = *self.halo.node(g);
        for &(root, _) in self.own_roots {
            let n = self.halo.node(root);
            if top.start <= n.start && n.start + n.count <= top.start + top.count {
                self.whole.push(root);
            }
        }
    }
}
