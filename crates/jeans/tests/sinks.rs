//! Sink particles: creation checks one by one, competing candidates, accretion and its
//! conservation laws, and an eccentric binary under sink-sink gravity with the sinks' step.

use jeans::boundary::Boundary;
use jeans::diagnostics::Budget;
use jeans::gravity::direct::direct_gravity;
use jeans::hydro::{apply_eos, compute_density, DensityParams, EquationOfState};
use jeans::ics::lattice::cubic_lattice;
use jeans::ics::random::SplitMix64;
use jeans::kernel::{KernelKind, WendlandC2};
use jeans::sinks::accretion::{accrete, AccretionCheck};
use jeans::sinks::creation::{
    create_sinks, group_energies, group_within, CreationCheck, GroupEnergies, Outcome,
};
use jeans::sinks::gravity::sink_sink_gravity;
use jeans::sinks::timestep::{sink_timestep, SinkTimestepParams};
use jeans::sinks::{remove_gas, sinks_budget, Sink, SinkParams, Sinks};
use jeans::tree::{SplitRule, Tree};
use jeans::Particles;

const G: f64 = 1.0;
/// Gas softening (Plummer-equivalent) of the creation set-ups.
const EPS: f64 = 0.05;

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

/// A lattice ball of radius `r` and spacing `dx` centred on `c` with a particle at `c`.
fn lattice_ball(c: [f64; 3], r: f64, dx: f64) -> Vec<[f64; 3]> {
    let n = 2 * (r / dx).round() as usize + 1;
    let lo = -(n as f64) / 2.0 * dx;
    cubic_lattice([n; 3], [lo; 3], [dx; 3])
        .into_iter()
        .filter(|x| dot(*x, *x) <= r * r * (1.0 + 1e-9))
        .map(|x| [x[0] + c[0], x[1] + c[1], x[2] + c[2]])
        .collect()
}

/// Gas in tree order with density, div v, EOS fields and the direct-sum potential (G = 1,
/// softening EPS): what a force pass leaves.
struct Gas {
    p: Particles,
    tree: Tree,
    eos: EquationOfState,
}

impl Gas {
    fn new(pos: Vec<[f64; 3]>, mass: Vec<f64>, vel: Vec<[f64; 3]>, dx: f64, c_s: f64) -> Gas {
        let n = pos.len();
        let mut p = Particles::from_state(pos, vel, mass);
        let eta = KernelKind::WendlandC2.default_eta();
        p.h = vec![eta * dx; n];
        let (tree, order) = Tree::build(&p.pos, 12, SplitRule::Midpoint, Boundary::Open);
        p.permute(&order);
        let params = DensityParams {
            eta,
            ..DensityParams::default()
        };
        compute_density::<WendlandC2>(&tree, &mut p, &params);
        let eos = EquationOfState::Isothermal { sound_speed: c_s };
        apply_eos(&mut p, &eos);
        let d = direct_gravity(&p.pos, &p.mass, &vec![EPS; n], G);
        p.pot = d.pot;
        p.acc = d.acc;
        Gas { p, tree, eos }
    }

    /// New velocities (tree order): div v recomputed by the density pass.
    fn with_velocities(&self, vel: impl Fn([f64; 3], usize) -> [f64; 3], c_s: f64) -> Gas {
        let mut p = self.p.clone();
        for i in 0..p.len() {
            p.vel[i] = vel(p.pos[i], i);
        }
        let params = DensityParams {
            eta: KernelKind::WendlandC2.default_eta(),
            ..DensityParams::default()
        };
        compute_density::<WendlandC2>(&self.tree, &mut p, &params);
        let eos = EquationOfState::Isothermal { sound_speed: c_s };
        apply_eos(&mut p, &eos);
        Gas {
            p,
            tree: self.tree.clone(),
            eos,
        }
    }

    fn eps(&self) -> Vec<f64> {
        vec![EPS; self.p.len()]
    }

    fn index_at(&self, x: [f64; 3]) -> usize {
        (0..self.p.len())
            .min_by(|&a, &b| {
                let da = norm([
                    self.p.pos[a][0] - x[0],
                    self.p.pos[a][1] - x[1],
                    self.p.pos[a][2] - x[2],
                ]);
                let db = norm([
                    self.p.pos[b][0] - x[0],
                    self.p.pos[b][1] - x[1],
                    self.p.pos[b][2] - x[2],
                ]);
                da.total_cmp(&db)
            })
            .unwrap()
    }

    /// The potential minima on either side of the plane x = `x_split` (the two clumps'
    /// candidates; the other clump's pull may move them off the geometric centres).
    fn minima(&self, x_split: f64) -> (usize, usize) {
        let argmin = |left: bool| {
            (0..self.p.len())
                .filter(|&i| (self.p.pos[i][0] < x_split) == left)
                .min_by(|&a, &b| self.p.pot[a].total_cmp(&self.p.pot[b]))
                .unwrap()
        };
        (argmin(true), argmin(false))
    }

    fn energies(&self, a: usize, r_acc: f64) -> GroupEnergies {
        let group = group_within(&self.tree, &self.p.pos, self.p.pos[a], r_acc);
        group_energies(
            &group,
            &self.p,
            &self.eps(),
            &self.eos,
            &Boundary::Open,
            self.p.pos[a],
            G,
        )
    }
}

// ---- The creation set-up: a uniform lattice ball of mass 1 and radius 1 (2109 particles,
// spacing 0.125), r_acc = 0.4 about the centre (147 particles, kernel support 2h = 0.325).
const R_ACC: f64 = 0.4;
const DX: f64 = 0.125;
/// Bulk velocity and a slow rotation: the sink's velocity and spin must carry them.
const V_BULK: [f64; 3] = [0.3, -0.1, 0.2];
const CONTRACTION: f64 = 0.1;

fn ball() -> (Vec<[f64; 3]>, Vec<f64>) {
    let pos = lattice_ball([0.0; 3], 1.0, DX);
    let n = pos.len();
    (pos, vec![1.0 / n as f64; n])
}

/// Contraction `-beta x`, rotation `omega` about z, bulk motion.
fn flow(beta: f64, omega: f64) -> impl Fn([f64; 3], usize) -> [f64; 3] {
    move |x, _| {
        [
            V_BULK[0] - beta * x[0] - omega * x[1],
            V_BULK[1] - beta * x[1] + omega * x[0],
            V_BULK[2] - beta * x[2],
        ]
    }
}

/// The sound speed giving `alpha_th` for the group of `a` (E_th = 3/2 c_s^2 M_group).
fn sound_speed_for(gas: &Gas, a: usize, alpha_th: f64) -> f64 {
    let e = gas.energies(a, R_ACC);
    (alpha_th * e.e_grav.abs() / (1.5 * e.mass)).sqrt()
}

struct Setup {
    cold: Gas,
    centre: usize,
    params: SinkParams,
    c_base: f64,
    omega_base: f64,
}

/// alpha_th = 0.15, alpha_rot = 0.05, slow contraction: passes every check.
fn setup() -> Setup {
    let (pos, mass) = ball();
    let n = pos.len();
    let cold = Gas::new(pos, mass, vec![[0.0; 3]; n], DX, 0.0);
    let centre = cold.index_at([0.0; 3]);
    let c_base = sound_speed_for(&cold, centre, 0.15);
    // E_rot is quadratic in omega: one evaluation at omega = 1 calibrates it.
    let unit = cold.with_velocities(flow(0.0, 1.0), 0.0);
    let e1 = unit.energies(centre, R_ACC);
    let omega_base = (0.05 / e1.alpha_rot()).sqrt();
    // rho_create below the central density, above the ball's surface layer.
    let rho_c = cold.p.rho[centre];
    let params = SinkParams::new(0.9 * rho_c, R_ACC);
    Setup {
        cold,
        centre,
        params,
        c_base,
        omega_base,
    }
}

fn run(gas: &Gas, sinks: &Sinks, params: &SinkParams) -> jeans::sinks::creation::Creation {
    create_sinks(
        &gas.p,
        &gas.tree,
        &gas.eps(),
        &gas.eos,
        sinks,
        params,
        G,
        1.5,
    )
}

fn failed_of(c: &jeans::sinks::creation::Creation, a: usize) -> Vec<CreationCheck> {
    c.report_of(a).expect("a candidate").failed.clone()
}

/// The passing set-up makes exactly one sink, from the centre particle, with the group's
/// mass, momentum, centre of mass and spin. Reference: plain sums here over the gas within
/// r_acc found by brute force; the library's are compensated. Measured: mass 2.4e-15
/// relative (the plain sum of 147 equal terms drifts by ~n/2 ulps), momentum 5e-16, centre
/// of mass and spin (which nearly vanish for the symmetric ball, so compared against
/// the scales sum m |x| and sum m |q x w|) 4e-17 and 1e-17; bound 1e-14 on each.
#[test]
fn creation_all_checks_pass() {
    let s = setup();
    let gas = s
        .cold
        .with_velocities(flow(CONTRACTION, s.omega_base), s.c_base);
    let c = run(&gas, &Sinks::default(), &s.params);
    let rep = c.report_of(s.centre).unwrap();
    let e = rep.energies.unwrap();
    eprintln!(
        "passing set-up: {} members, M = {:.4}, alpha_th = {:.4}, alpha_rot = {:.4}, E = {:.3e} (E_grav = {:.3e}), {} candidates",
        e.members,
        e.mass,
        e.alpha_th(),
        e.alpha_rot(),
        e.total(),
        e.e_grav,
        c.candidates.len()
    );
    assert_eq!(rep.failed, vec![]);
    assert_eq!(rep.outcome, Outcome::Created { sink_id: rep.id });
    assert_eq!(c.sinks.len(), 1, "exactly one sink");
    // Every other candidate is refused, none dropped: they are not group minima.
    for r in &c.candidates {
        if r.index != s.centre {
            assert_eq!(r.outcome, Outcome::Refused);
            assert!(r.failed.contains(&CreationCheck::PotentialMinimum));
        }
    }
    let sink = c.sinks[0];
    let p = &gas.p;
    let group: Vec<usize> = (0..p.len())
        .filter(|&i| {
            norm([
                p.pos[i][0] - p.pos[s.centre][0],
                p.pos[i][1] - p.pos[s.centre][1],
                p.pos[i][2] - p.pos[s.centre][2],
            ]) < R_ACC
        })
        .collect();
    assert_eq!(c.remove, group);
    let m: f64 = group.iter().map(|&i| p.mass[i]).sum();
    let mut mom = [0.0; 3];
    let mut mx = [0.0; 3];
    let mut x_scale = 0.0;
    for &i in &group {
        for k in 0..3 {
            mom[k] += p.mass[i] * p.vel[i][k];
            mx[k] += p.mass[i] * p.pos[i][k];
        }
        x_scale += p.mass[i] * norm(p.pos[i]);
    }
    let com = mx.map(|v| v / m);
    let vcm = mom.map(|v| v / m);
    let mut spin = [0.0; 3];
    let mut spin_scale = 0.0;
    for &i in &group {
        let q = [
            p.pos[i][0] - com[0],
            p.pos[i][1] - com[1],
            p.pos[i][2] - com[2],
        ];
        let w = [
            p.vel[i][0] - vcm[0],
            p.vel[i][1] - vcm[1],
            p.vel[i][2] - vcm[2],
        ];
        let l = cross(q, w);
        for k in 0..3 {
            spin[k] += p.mass[i] * l[k];
        }
        spin_scale += p.mass[i] * norm(l);
    }
    let rel_m = (sink.mass / m - 1.0).abs();
    let rel_p = norm([
        sink.mass * sink.vel[0] - mom[0],
        sink.mass * sink.vel[1] - mom[1],
        sink.mass * sink.vel[2] - mom[2],
    ]) / norm(mom);
    let rel_x = norm([
        sink.pos[0] - com[0],
        sink.pos[1] - com[1],
        sink.pos[2] - com[2],
    ]) * m
        / x_scale;
    let rel_s = norm([
        sink.spin[0] - spin[0],
        sink.spin[1] - spin[1],
        sink.spin[2] - spin[2],
    ]) / spin_scale;
    eprintln!("sink vs group: mass {rel_m:e}, momentum {rel_p:e}, centre {rel_x:e}, spin {rel_s:e}; spin = {:?}", sink.spin);
    for v in [rel_m, rel_p, rel_x, rel_s] {
        assert!(v < 1e-14);
    }
    // The rotation about z shows in the spin: |S_z| = I omega with I ~ 2/5 M r_acc^2.
    assert!(
        sink.spin[2] > 0.0 && sink.spin[2] > 100.0 * sink.spin[0].abs().max(sink.spin[1].abs())
    );
    // The sink takes its candidate's gas ID.
    assert_eq!(
        (sink.r_acc, sink.accreted_mass, sink.formation_time, sink.id),
        (R_ACC, sink.mass, 1.5, rep.id)
    );
    // Removing the group leaves the rest in order.
    let mut q = gas.p.clone();
    let kept = remove_gas(&mut q, &c.remove);
    assert_eq!(q.len(), p.len() - group.len());
    assert!(kept.windows(2).all(|w| w[0] < w[1]));
}

/// Each variant fails one check and is refused for it (the centre particle's report);
/// "too much rotation" also fails Bound, necessarily: E_rot <= E_kin, so
/// alpha_th + alpha_rot > 1 implies E_th + E_kin > |E_grav| (creation module doc).
#[test]
fn creation_each_check_refuses() {
    let s = setup();
    let none = Sinks::default();
    let describe = |name: &str, g: &Gas, a: usize| {
        let e = g.energies(a, R_ACC);
        eprintln!(
            "{name}: div v = {:.3}, alpha_th = {:.3}, alpha_rot = {:.3}, E/|E_grav| = {:.3}",
            g.p.div_v[a],
            e.alpha_th(),
            e.alpha_rot(),
            e.total() / e.e_grav.abs()
        );
    };
    let expect_only = |name: &str,
                       g: &Gas,
                       a: usize,
                       params: &SinkParams,
                       sinks: &Sinks,
                       want: &[CreationCheck]| {
        describe(name, g, a);
        let c = run(g, sinks, params);
        assert_eq!(failed_of(&c, a), want, "{name}");
        assert_eq!(c.report_of(a).unwrap().outcome, Outcome::Refused);
        assert!(c.sinks.is_empty(), "{name}: no sink");
    };

    // (i) Diverging flow.
    let g = s
        .cold
        .with_velocities(flow(-CONTRACTION, s.omega_base), s.c_base);
    expect_only(
        "diverging",
        &g,
        s.centre,
        &s.params,
        &none,
        &[CreationCheck::Converging],
    );

    // (ii) Not the potential minimum: the centre's neighbour in the passing set-up (its own
    // group is the same cloud, and it passes everything else).
    let g = s
        .cold
        .with_velocities(flow(CONTRACTION, s.omega_base), s.c_base);
    let next = g.index_at([DX, 0.0, 0.0]);
    describe("off-centre", &g, next);
    let c = run(&g, &none, &s.params);
    assert_eq!(failed_of(&c, next), vec![CreationCheck::PotentialMinimum]);
    assert!(g.p.pot[next] > g.p.pot[s.centre]);

    // (iii) Too hot: alpha_th = 0.6, still bound.
    let c_hot = sound_speed_for(&s.cold, s.centre, 0.6);
    let g = s
        .cold
        .with_velocities(flow(CONTRACTION, s.omega_base), c_hot);
    expect_only(
        "hot",
        &g,
        s.centre,
        &s.params,
        &none,
        &[CreationCheck::Thermal],
    );

    // (iv) Too much rotation: alpha_rot = 0.9 with alpha_th = 0.15.
    let omega_fast = s.omega_base * (0.9f64 / 0.05).sqrt();
    let g = s
        .cold
        .with_velocities(flow(CONTRACTION, omega_fast), s.c_base);
    expect_only(
        "rotating",
        &g,
        s.centre,
        &s.params,
        &none,
        &[CreationCheck::ThermalRotational, CreationCheck::Bound],
    );

    // (v) Unbound: contraction plus random motion, E_kin = 1.2 |E_grav| with alpha_th = 0.15
    // and the random part incoherent (alpha_rot small), div v still < 0.
    let mut rng = SplitMix64::new(17);
    let kicks: Vec<[f64; 3]> = (0..s.cold.p.len()).map(|_| rng.gaussian3()).collect();
    let kicks = &kicks;
    let shape = |sc: f64| {
        move |x: [f64; 3], i: usize| {
            [
                V_BULK[0] + sc * (-x[0] + 0.3 * kicks[i][0]),
                V_BULK[1] + sc * (-x[1] + 0.3 * kicks[i][1]),
                V_BULK[2] + sc * (-x[2] + 0.3 * kicks[i][2]),
            ]
        }
    };
    let e1 = s
        .cold
        .with_velocities(shape(1.0), 0.0)
        .energies(s.centre, R_ACC);
    let sc = (1.2 * e1.e_grav.abs() / e1.e_kin).sqrt();
    let g = s.cold.with_velocities(shape(sc), s.c_base);
    assert!(g.p.div_v[s.centre] < 0.0, "set-up: converging");
    expect_only(
        "unbound",
        &g,
        s.centre,
        &s.params,
        &none,
        &[CreationCheck::Bound],
    );

    // (vi) An existing sink 0.2 from the centre (inside r_crit = r_acc = 0.4); its mass is
    // negligible (1e-9) so the gas potential is unchanged.
    let g = s
        .cold
        .with_velocities(flow(CONTRACTION, s.omega_base), s.c_base);
    let mut sinks = Sinks::with_len(1);
    sinks.pos[0] = [0.2, 0.0, 0.0];
    sinks.mass[0] = 1e-9;
    sinks.r_acc[0] = 0.1;
    expect_only(
        "near sink",
        &g,
        s.centre,
        &s.params,
        &sinks,
        &[CreationCheck::NearSink],
    );
    // The sink's own r_acc counts too: r_crit = 0.05, r_acc_s = 0.3 > 0.2.
    sinks.r_acc[0] = 0.3;
    let p = SinkParams {
        r_crit: Some(0.05),
        ..s.params
    };
    expect_only(
        "inside r_acc of a sink",
        &g,
        s.centre,
        &p,
        &sinks,
        &[CreationCheck::NearSink],
    );
    // And beyond both, the sink forms.
    sinks.pos[0] = [0.0, 0.9, 0.0];
    let c = run(&g, &sinks, &p);
    assert_eq!(c.sinks.len(), 1);
    assert_eq!(
        c.sinks[0].id, g.p.id[s.centre],
        "the sink takes its candidate's gas ID"
    );

    // (extra) Not resolved: r_acc below the centre's kernel support 2h, i.e. the group is
    // smaller than a kernel: alpha_th rises as 1/r_acc^2 (0.15 -> ~0.29), still passing.
    let r_small = 0.9 * 2.0 * g.p.h[s.centre];
    let p = SinkParams {
        r_acc: r_small,
        ..s.params
    };
    let c = run(&g, &none, &p);
    let e = c.report_of(s.centre).unwrap().energies.unwrap();
    eprintln!(
        "unresolved: r_acc = {r_small:.3}, 2h = {:.3}, alpha_th = {:.3}",
        2.0 * g.p.h[s.centre],
        e.alpha_th()
    );
    assert_eq!(failed_of(&c, s.centre), vec![CreationCheck::Resolved]);
    assert!(c.sinks.is_empty());
}

/// With individual time steps the passing set-up fails only `Synchronised` when one member
/// of the group (not the candidate) is mid-step, and a candidate that is itself mid-step is
/// not examined; with every member at the end of its step it forms the same sink.
#[test]
fn creation_waits_for_a_synchronised_group() {
    let s = setup();
    let gas = s
        .cold
        .with_velocities(flow(CONTRACTION, s.omega_base), s.c_base);
    let run_among = |mask: &[bool]| {
        jeans::sinks::creation::create_sinks_among(
            &gas.p,
            &gas.tree,
            &gas.eps(),
            &gas.eos,
            &Sinks::default(),
            &s.params,
            G,
            1.5,
            Some(mask),
        )
    };
    let n = gas.p.len();
    let all = vec![true; n];
    let c = run_among(&all);
    assert_eq!(c, run(&gas, &Sinks::default(), &s.params));
    assert_eq!(c.sinks.len(), 1);
    // A group member mid-step: the nearest other particle.
    let x = gas.p.pos[s.centre];
    let member = (0..n)
        .filter(|&j| j != s.centre)
        .min_by(|&a, &b| {
            let d = |j: usize| {
                norm([
                    gas.p.pos[j][0] - x[0],
                    gas.p.pos[j][1] - x[1],
                    gas.p.pos[j][2] - x[2],
                ])
            };
            d(a).total_cmp(&d(b))
        })
        .unwrap();
    let mut mask = all.clone();
    mask[member] = false;
    let c = run_among(&mask);
    assert_eq!(failed_of(&c, s.centre), vec![CreationCheck::Synchronised]);
    assert!(c.sinks.is_empty());
    let mut mask = all;
    mask[s.centre] = false;
    let c = run_among(&mask);
    assert!(
        c.report_of(s.centre).is_none(),
        "a mid-step candidate was examined"
    );
    assert!(c.sinks.is_empty());
}

fn two_clumps(d: f64, mass_a: f64) -> Gas {
    let dx = 0.05;
    let a = lattice_ball([0.0; 3], 0.2, dx);
    let b = lattice_ball([d, 0.0, 0.0], 0.2, dx);
    let (na, nb) = (a.len(), b.len());
    let mass: Vec<f64> = std::iter::repeat_n(mass_a / na as f64, na)
        .chain(std::iter::repeat_n(0.1 / nb as f64, nb))
        .collect();
    let pos: Vec<[f64; 3]> = a.into_iter().chain(b).collect();
    // Contraction towards each clump's own centre.
    let vel = pos
        .iter()
        .map(|x| {
            let cx = if x[0] < 0.5 * d { 0.0 } else { d };
            [-0.2 * (x[0] - cx), -0.2 * x[1], -0.2 * x[2]]
        })
        .collect();
    Gas::new(pos, mass, vel, dx, 0.05)
}

fn bits(c: &jeans::sinks::creation::Creation) -> String {
    format!("{c:?}")
}

fn on_threads<T: Send>(k: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(k)
        .build()
        .unwrap()
        .install(f)
}

/// Two clumps, each passing every check alone. (a) Within r_crit of each other: the denser
/// (clump A, 1.2 times the mass) wins, B is dropped by A. (b) Groups sharing members, farther
/// apart than r_crit, densities made equal by hand: the lower id wins. Same result, bit for
/// bit, on 1 and 2 threads.
#[test]
fn competing_candidates_fixed_rule() {
    // (a) Clumps 0.6 apart, r_acc = 0.25 (groups disjoint), r_crit = 0.8.
    let g = two_clumps(0.6, 0.12);
    let (ca, cb) = g.minima(0.3);
    let params = SinkParams {
        r_crit: Some(0.8),
        ..SinkParams::new(0.5 * g.p.rho[cb], 0.25)
    };
    for (name, a) in [("A", ca), ("B", cb)] {
        let e = g.energies(a, 0.25);
        eprintln!(
            "clump {name}: rho {:.4}, alpha_th {:.3}, E/|E_grav| {:.3}",
            g.p.rho[a],
            e.alpha_th(),
            e.total() / e.e_grav.abs()
        );
    }
    assert!(g.p.rho[ca] > g.p.rho[cb]);
    let c1 = on_threads(1, || run(&g, &Sinks::default(), &params));
    let c2 = on_threads(2, || run(&g, &Sinks::default(), &params));
    assert_eq!(bits(&c1), bits(&c2), "thread count changed the result");
    assert_eq!(
        c1.report_of(ca).unwrap().outcome,
        Outcome::Created {
            sink_id: g.p.id[ca]
        }
    );
    assert_eq!(c1.report_of(cb).unwrap().failed, vec![]);
    assert_eq!(
        c1.report_of(cb).unwrap().outcome,
        Outcome::Dropped { by: g.p.id[ca] }
    );
    assert_eq!(c1.sinks.len(), 1);
    // Without the competitor nearby (r_crit = r_acc) both form, denser first.
    let apart = SinkParams {
        r_crit: None,
        ..params
    };
    let c = run(&g, &Sinks::default(), &apart);
    assert_eq!(c.sinks.len(), 2);
    assert_eq!(
        c.report_of(cb).unwrap().outcome,
        Outcome::Created {
            sink_id: g.p.id[cb]
        }
    );

    // (b) Equal clumps 0.42 apart: each group (r_acc = 0.25) reaches 0.03 into the other
    // clump; r_crit = r_acc < 0.42.
    let mut g = two_clumps(0.42, 0.1);
    let (ca, cb) = g.minima(0.21);
    let rho = g.p.rho[ca].max(g.p.rho[cb]);
    g.p.rho[ca] = rho;
    g.p.rho[cb] = rho;
    let params = SinkParams::new(0.5 * rho, 0.25);
    let c1 = on_threads(1, || run(&g, &Sinks::default(), &params));
    let c2 = on_threads(2, || run(&g, &Sinks::default(), &params));
    assert_eq!(bits(&c1), bits(&c2), "thread count changed the result");
    let (lo, hi) = if g.p.id[ca] < g.p.id[cb] {
        (ca, cb)
    } else {
        (cb, ca)
    };
    assert_eq!(c1.report_of(lo).unwrap().failed, vec![]);
    assert_eq!(c1.report_of(hi).unwrap().failed, vec![]);
    assert_eq!(
        c1.report_of(lo).unwrap().outcome,
        Outcome::Created {
            sink_id: g.p.id[lo]
        }
    );
    assert_eq!(
        c1.report_of(hi).unwrap().outcome,
        Outcome::Dropped { by: g.p.id[lo] }
    );
    let shared = group_within(&g.tree, &g.p.pos, g.p.pos[hi], 0.25)
        .into_iter()
        .filter(|j| c1.remove.contains(j))
        .count();
    eprintln!("shared members: {shared}");
    assert!(shared > 0);
}

// ---- Accretion.

fn gas_in_tree_order(pos: Vec<[f64; 3]>, vel: Vec<[f64; 3]>, mass: Vec<f64>) -> (Particles, Tree) {
    let mut p = Particles::from_state(pos, vel, mass);
    let (tree, order) = Tree::build(&p.pos, 12, SplitRule::Midpoint, Boundary::Open);
    p.permute(&order);
    (p, tree)
}

fn sink(id: u64, pos: [f64; 3], vel: [f64; 3], mass: f64, r_acc: f64) -> Sink {
    let mut s = Sinks::with_len(1).get(0);
    s.id = id;
    s.pos = pos;
    s.vel = vel;
    s.mass = mass;
    s.r_acc = r_acc;
    s
}

/// Position, velocity and the expected (sink id, outcome) of a gas particle.
type Case = ([f64; 3], [f64; 3], Option<(u64, AccretionCheck)>);

/// The single-particle rules inside a run, and the choice between two sinks.
#[test]
fn accretion_rules() {
    // Sink 0: M = 1 at the origin; sink 1: M = 2 at (1, 0, 0), moving. r_acc = 0.1, f_acc 0.8.
    let mut sinks = Sinks::default();
    sinks.push(sink(0, [0.0; 3], [0.0; 3], 1.0, 0.1));
    sinks.push(sink(1, [1.0, 0.0, 0.0], [0.0, 0.5, 0.0], 2.0, 0.1));
    let v1 = [0.0, 0.5, 0.0];
    let plus = |a: [f64; 3], b: [f64; 3]| [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
    // (position, velocity, expected): relative to sink 0 unless noted.
    let cases: Vec<Case> = vec![
        ([0.15, 0.0, 0.0], [0.0; 3], None), // outside
        (
            [0.05, 0.0, 0.0],
            [0.0, 600.0, 0.0],
            Some((0, AccretionCheck::Unconditional)),
        ), // inside f_acc r_acc
        (
            [0.0, 0.09, 0.0],
            [0.0, -1.0, 0.0],
            Some((0, AccretionCheck::Accepted)),
        ), // bound, radial
        (
            [0.0, 0.0, 0.09],
            [0.0, 0.0, 4.8],
            Some((0, AccretionCheck::Unbound)),
        ), // > escape 4.71
        (
            [-0.09, 0.0, 0.0],
            [0.0, 4.0, 0.0],
            Some((0, AccretionCheck::AngularMomentum)),
        ), // j > sqrt(0.1)
        (
            plus([1.0, 0.0, 0.0], [0.0, 0.09, 0.0]),
            v1,
            Some((1, AccretionCheck::Accepted)),
        ), // at rest on sink 1
    ];
    let n = cases.len();
    let (gas, tree) = gas_in_tree_order(
        cases.iter().map(|c| c.0).collect(),
        cases.iter().map(|c| c.1).collect(),
        vec![1e-3; n],
    );
    let mut s = sinks.clone();
    let acc = accrete(&gas, &tree, &mut s, 0.8, G);
    for (k, case) in cases.iter().enumerate() {
        let i = (0..n).find(|&i| gas.id[i] == k as u64).unwrap();
        let d = acc.decisions.iter().find(|d| d.gas == i);
        match case.2 {
            None => assert!(d.is_none(), "case {k}: outside every r_acc"),
            Some((sid, check)) => {
                let d = d.unwrap();
                assert_eq!((sinks.id[d.sink], d.check), (sid, check), "case {k}");
                assert_eq!(acc.remove.contains(&i), check.accreted(), "case {k}");
            }
        }
    }
    assert_eq!(acc.report.particles, 3);
    // With individual time steps only gas at the end of its step is tested: the
    // unconditional case mid-step is left alone, the others decided as before.
    let uncond = (0..n).find(|&i| gas.id[i] == 1).unwrap();
    let mut eligible = vec![true; n];
    eligible[uncond] = false;
    let acc_among = jeans::sinks::accretion::accrete_among(
        &gas,
        &tree,
        &mut sinks.clone(),
        0.8,
        G,
        Some(&eligible),
    );
    assert!(acc_among.decisions.iter().all(|d| d.gas != uncond));
    assert_eq!(acc_among.report.particles, 2);
    assert_eq!(acc_among.decisions.len(), acc.decisions.len() - 1);

    // Two overlapping sinks: A (id 5, M = 1) at the origin, B (id 2, M = 1) at (0.12, 0, 0)
    // moving at 5 along x, r_acc = 0.1 each. A particle at x = 0.07 at rest is inside
    // f_acc r_acc = 0.08 of both: e_A = -1/0.07 = -14.3, e_B = 12.5 - 1/0.05 = -7.5, so it
    // joins A although nearer B. With B at rest and the particle at x = 0.06, midway, the
    // two energies are equal (0.12 = 2 x 0.06 exactly): the lower id, B, wins.
    let mut two = Sinks::default();
    two.push(sink(5, [0.0; 3], [0.0; 3], 1.0, 0.1));
    two.push(sink(2, [0.12, 0.0, 0.0], [5.0, 0.0, 0.0], 1.0, 0.1));
    let (gas, tree) = gas_in_tree_order(vec![[0.07, 0.0, 0.0]], vec![[0.0; 3]], vec![1e-3]);
    let acc = accrete(&gas, &tree, &mut two.clone(), 0.8, G);
    assert_eq!(acc.decisions.len(), 1);
    assert_eq!(two.id[acc.decisions[0].sink], 5, "most bound sink wins");
    assert_eq!(acc.decisions[0].check, AccretionCheck::Unconditional);
    two.vel[1] = [0.0; 3];
    let (gas, tree) = gas_in_tree_order(vec![[0.06, 0.0, 0.0]], vec![[0.0; 3]], vec![1e-3]);
    let acc = accrete(&gas, &tree, &mut two.clone(), 0.8, G);
    assert_eq!(two.id[acc.decisions[0].sink], 2, "tie goes to the lower id");
    // Most bound to a sink that refuses it (angular momentum): it stays gas although the
    // other sink would take it (PHANTOM's rule). C (id 0, M = 4) at the origin, D (id 1,
    // M = 0.01) at (0.18, 0, 0) moving with the particle, which is at (0.09, 0, 0) with
    // v = (0, 7.2, 0): e_C = 25.9 - 44.4 = -18.5, j_C^2 = 0.42 > G M_C r_acc = 0.4;
    // e_D = -0.01 / 0.09 = -0.11 (outside D's f_acc r_acc, bound, j_D = 0).
    let mut cd = Sinks::default();
    cd.push(sink(0, [0.0; 3], [0.0; 3], 4.0, 0.1));
    cd.push(sink(1, [0.18, 0.0, 0.0], [0.0, 7.2, 0.0], 0.01, 0.1));
    let (gas, tree) = gas_in_tree_order(vec![[0.09, 0.0, 0.0]], vec![[0.0, 7.2, 0.0]], vec![1e-3]);
    let acc = accrete(&gas, &tree, &mut cd.clone(), 0.8, G);
    assert_eq!(acc.decisions.len(), 1);
    assert_eq!(cd.id[acc.decisions[0].sink], 0);
    assert_eq!(acc.decisions[0].check, AccretionCheck::AngularMomentum);
    assert!(acc.remove.is_empty());
}

/// Totals of gas and sinks together.
fn totals(gas: &Particles, sinks: &Sinks) -> Budget {
    Budget::of(gas).plus(&sinks_budget(sinks))
}

/// 3000 gas particles with random motions in [-1, 1]^3 around three sinks (r_acc 0.3, 0.25,
/// 0.2, overlapping): mass, momentum and total angular momentum (orbital plus spin) of gas
/// plus sinks before and after, and the reported kinetic and thermal energy equal to what
/// left the budget. Tolerances: compensated sums on both sides, so each figure is a few
/// roundings of the merge (position and velocity of the new sinks, ~1e-16 of the scales);
/// measured 1.2e-16 (mass), 2.7e-17 and 1.7e-17 (momentum and angular momentum, against
/// sum m |v| and sum m |x x v|), 1.1e-16 and 2.2e-17 (kinetic and thermal books against the
/// totals); bounds 1e-14. Every outcome occurs (45 unconditional, 13 accepted, 21 unbound,
/// 3 angular momentum of 82). Same bits on 1 and 2 threads.
#[test]
fn accretion_conserves() {
    let mut rng = SplitMix64::new(3);
    let n = 3000;
    let pos: Vec<[f64; 3]> = (0..n)
        .map(|_| {
            [
                2.0 * rng.next_f64() - 1.0,
                2.0 * rng.next_f64() - 1.0,
                2.0 * rng.next_f64() - 1.0,
            ]
        })
        .collect();
    let vel: Vec<[f64; 3]> = (0..n).map(|_| rng.gaussian3().map(|v| 2.0 * v)).collect();
    let mass: Vec<f64> = (0..n).map(|_| 1e-4 * (0.5 + rng.next_f64())).collect();
    let (mut gas, tree) = gas_in_tree_order(pos, vel, mass);
    for i in 0..n {
        gas.u[i] = 0.1 + rng.next_f64();
    }
    let mut sinks = Sinks::default();
    sinks.push(sink(4, [0.1, 0.2, -0.1], [0.2, 0.0, -0.1], 1.0, 0.3));
    sinks.push(sink(1, [-0.3, 0.35, 0.0], [0.0, -0.3, 0.1], 2.0, 0.25));
    sinks.push(sink(9, [0.5, -0.4, 0.3], [-0.1, 0.1, 0.4], 0.5, 0.2));
    sinks.spin[1] = [0.01, -0.02, 0.03];
    let before = totals(&gas, &sinks);
    let mut s1 = sinks.clone();
    let mut s2 = sinks.clone();
    let a1 = on_threads(1, || accrete(&gas, &tree, &mut s1, 0.8, G));
    let a2 = on_threads(2, || accrete(&gas, &tree, &mut s2, 0.8, G));
    assert_eq!(
        format!("{a1:?}{s1:?}"),
        format!("{a2:?}{s2:?}"),
        "thread count changed the result"
    );
    let outcomes = |c: AccretionCheck| a1.decisions.iter().filter(|d| d.check == c).count();
    eprintln!(
        "accreted {} of {} examined: {} unconditional, {} accepted, {} unbound, {} angular momentum",
        a1.report.particles,
        a1.decisions.len(),
        outcomes(AccretionCheck::Unconditional),
        outcomes(AccretionCheck::Accepted),
        outcomes(AccretionCheck::Unbound),
        outcomes(AccretionCheck::AngularMomentum)
    );
    for c in [
        AccretionCheck::Unconditional,
        AccretionCheck::Accepted,
        AccretionCheck::Unbound,
        AccretionCheck::AngularMomentum,
    ] {
        assert!(outcomes(c) > 0, "{c:?} exercised");
    }
    let mut after_gas = gas.clone();
    remove_gas(&mut after_gas, &a1.remove);
    let after = totals(&after_gas, &s1);
    let dm = (after.mass - before.mass).abs() / before.mass;
    let dp =
        norm([0, 1, 2].map(|k| after.momentum[k] - before.momentum[k])) / before.momentum_scale;
    let dl = norm([0, 1, 2].map(|k| after.angular_momentum[k] - before.angular_momentum[k]))
        / before.angular_momentum_scale;
    let dk = ((before.kinetic - after.kinetic) - a1.report.kinetic_lost).abs() / before.kinetic;
    let du = ((before.thermal - after.thermal) - a1.report.thermal_removed).abs() / before.thermal;
    eprintln!("relative changes: mass {dm:e}, momentum {dp:e}, angular momentum {dl:e}; energy books: kinetic {dk:e}, thermal {du:e}; kinetic lost {:.4e} of {:.4e}", a1.report.kinetic_lost, before.kinetic);
    for v in [dm, dp, dl, dk, du] {
        assert!(v < 1e-14);
    }
    assert!(a1.report.kinetic_lost > 0.0);
    let accreted: f64 = s1.accreted_mass.iter().sum();
    assert!((accreted - a1.report.mass).abs() < 1e-15 * accreted.max(1.0));
    // Sinks that took gas took its angular momentum about them too.
    for s in 0..3 {
        if s1.mass[s] > sinks.mass[s] {
            assert!(norm(s1.spin[s]) > 0.0);
        }
    }
}

// ---- The binary.

/// What a binary run measured.
struct Orbit {
    steps: usize,
    periastra: usize,
    /// Mean interval between periastron passages / 2 pi sqrt(a^3 / G M) - 1.
    period_error: f64,
    /// max |E/E_0 - 1| over the first and the last 10 periods.
    de_first: f64,
    de_last: f64,
    /// max |L/L_0 - 1|, L = orbital plus spin about the origin.
    dl_max: f64,
}

/// Kepler: two sinks M = 0.6 + 0.4 (G M = 1), a = 1, e = 0.5, started at apoastron, no
/// softening, KDK leapfrog for `periods` periods with steps from sink_timestep (encounter
/// criterion). `symmetric`: the step is the mean of the criterion at its start and at the
/// end of a trial step, iterated twice (the time-symmetric choice of Hut, Makino & McMillan
/// 1995, ApJ 443, L93); otherwise the criterion at the start. The period is the mean
/// interval between periastron passages (sign change of the radial velocity, interpolated
/// linearly in time).
fn binary_run(c_enc: f64, periods: f64, symmetric: bool) -> Orbit {
    let (m1, m2, a, e) = (0.6, 0.4, 1.0, 0.5);
    let mt = m1 + m2;
    let r_apo = a * (1.0 + e);
    let v_apo = (G * mt * (1.0 - e) / (a * (1.0 + e))).sqrt();
    let mut s = Sinks::with_len(2);
    s.mass = vec![m1, m2];
    s.pos = vec![[-m2 / mt * r_apo, 0.0, 0.0], [m1 / mt * r_apo, 0.0, 0.0]];
    s.vel = vec![[0.0, -m2 / mt * v_apo, 0.0], [0.0, m1 / mt * v_apo, 0.0]];
    let params = SinkTimestepParams {
        encounter: c_enc,
        ..SinkTimestepParams::default()
    };
    let kdk = |s: &mut Sinks, dt: f64| {
        s.kick(0.5 * dt);
        s.drift(dt);
        s.clear_forces();
        sink_sink_gravity(s, 0.0, G);
        s.kick(0.5 * dt);
    };
    let energy = |s: &Sinks| {
        let b = sinks_budget(s);
        b.kinetic + b.potential
    };
    s.clear_forces();
    sink_sink_gravity(&mut s, 0.0, G);
    let (e0, l0) = (energy(&s), sinks_budget(&s).angular_momentum[2]);
    let p_kepler = 2.0 * std::f64::consts::PI * (a * a * a / (G * mt)).sqrt();
    let radial = |s: &Sinks| {
        let d = [0, 1, 2].map(|k| s.pos[1][k] - s.pos[0][k]);
        let w = [0, 1, 2].map(|k| s.vel[1][k] - s.vel[0][k]);
        dot(d, w)
    };
    let (mut t, mut steps) = (0.0, 0);
    let mut peri: Vec<f64> = Vec::new();
    let (mut de_first, mut de_last, mut dl_max): (f64, f64, f64) = (0.0, 0.0, 0.0);
    while t < periods * p_kepler {
        let dt0 = sink_timestep(&s, &params, 0.0, G);
        let mut dt = dt0;
        if symmetric {
            for _ in 0..2 {
                let mut trial = s.clone();
                kdk(&mut trial, dt);
                dt = 0.5 * (dt0 + sink_timestep(&trial, &params, 0.0, G));
            }
        }
        let vr0 = radial(&s);
        kdk(&mut s, dt);
        t += dt;
        steps += 1;
        let vr1 = radial(&s);
        if vr0 < 0.0 && vr1 >= 0.0 {
            peri.push(t - dt * vr1 / (vr1 - vr0));
        }
        let de = (energy(&s) / e0 - 1.0).abs();
        if t < 10.0 * p_kepler {
            de_first = de_first.max(de);
        }
        if t > (periods - 10.0) * p_kepler {
            de_last = de_last.max(de);
        }
        dl_max = dl_max.max((sinks_budget(&s).angular_momentum[2] / l0 - 1.0).abs());
    }
    let period = (peri[peri.len() - 1] - peri[0]) / (peri.len() - 1) as f64;
    let o = Orbit {
        steps,
        periastra: peri.len(),
        period_error: period / p_kepler - 1.0,
        de_first,
        de_last,
        dl_max,
    };
    eprintln!(
        "binary C_enc = {c_enc}, symmetric {symmetric}: {} steps for {periods} periods ({:.0} per orbit), {} periastra; period / 2 pi - 1 = {:.3e}; max |dE/E| first 10 periods {:.3e}, last 10 {:.3e}; max |dL/L| {:.2e}",
        o.steps,
        o.steps as f64 / periods,
        o.periastra,
        o.period_error,
        o.de_first,
        o.de_last,
        o.dl_max
    );
    o
}

/// 100 periods at the default C_enc = 0.05 (PHANTOM's leapfrog factor; ~130 steps per
/// orbit) with the time-symmetric step: leapfrog's energy error oscillates over each orbit
/// (largest at periastron) without growing: max over the last 10 periods within 10% of the
/// first 10 (measured equal, 1.08e-3), below 2e-3; period error measured 3.7e-4 (leapfrog's
/// O(dt^2) phase error: its periastron precesses), bound 1e-3; the angular momentum of a
/// central pair force is conserved by every kick and drift in exact arithmetic: round-off
/// over ~1.3e4 steps, measured ~1e-14, bound 1e-12. At C_enc / 4 for 20 periods the energy
/// error falls as dt^2 (measured 16.0 times, bound > 10), which a wrong force or step would
/// not show. The step chosen at the start alone is not time-symmetric: its energy error
/// grows linearly (measured 1.6e-3 over the first 10 periods, 6.1e-3 over the last; period
/// error 3.4e-3): recorded, bounded at 1e-2, and the reason to symmetrise in the driver.
#[test]
fn binary_orbit_with_sink_timestep() {
    let o = binary_run(0.05, 100.0, true);
    assert!(o.periastra >= 99, "periastra counted: {}", o.periastra);
    assert!(
        o.period_error.abs() < 1e-3,
        "period off by {:e}",
        o.period_error
    );
    assert!(o.de_last < 1.1 * o.de_first && o.de_first < 2e-3);
    assert!(o.dl_max < 1e-12, "angular momentum {:e}", o.dl_max);
    let fine = binary_run(0.0125, 20.0, true);
    eprintln!(
        "energy error ratio C_enc 0.05 / 0.0125: {:.1}",
        o.de_first / fine.de_first
    );
    assert!(o.de_first / fine.de_first > 10.0);
    assert!(fine.dl_max < 1e-12);
    let plain = binary_run(0.05, 100.0, false);
    assert!(plain.de_last < 1e-2 && plain.dl_max < 1e-12);
}
