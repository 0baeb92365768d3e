//! Struct-of-arrays particle set. Every per-particle quantity is one `Vec`, so
//! the hot loops stream through exactly the fields they need.

use rayon::prelude::*;

/// Particles per rayon task in the per-particle loops (the permutation, the leapfrog):
/// a few microseconds of work each, far more than a task costs.
pub(crate) const PAR_MIN_LEN: usize = 4096;

/// Gas particles. Positions and velocities are f64; `h` follows the kernel convention of
/// [`crate::kernel`] (support radius `H = 2h`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Particles {
    pub id: Vec<u64>,
    pub pos: Vec<[f64; 3]>,
    pub vel: Vec<[f64; 3]>,
    pub mass: Vec<f64>,
    /// Smoothing length h (support 2h).
    pub h: Vec<f64>,
    /// Specific internal energy u (adiabatic gas); for isothermal gas it is c_s^2/(gamma-1)
    /// with gamma = 5/3 and only reported.
    pub u: Vec<f64>,
    /// Hydrodynamic (plus, later, gravitational) acceleration.
    pub acc: Vec<[f64; 3]>,
    /// du/dt from the energy equation.
    pub du_dt: Vec<f64>,
    pub rho: Vec<f64>,
    pub pressure: Vec<f64>,
    pub sound_speed: Vec<f64>,
    /// grad-h term Omega_a = 1 + h_a/(3 rho_a) d rho_a/d h_a (Price 2012, eq. 29).
    pub omega: Vec<f64>,
    /// Velocity divergence (SPH estimate, Monaghan 1992 eq. 2.10 form).
    pub div_v: Vec<f64>,
    /// Magnitude of the velocity curl.
    pub curl_v: Vec<f64>,
    /// Maximum signal velocity over neighbours (for the Courant condition).
    pub v_sig: Vec<f64>,
    /// Number of neighbours inside the support at the converged h.
    pub n_neighbours: Vec<u32>,
    /// Gravitational potential (zero without self-gravity).
    pub pot: Vec<f64>,
    /// Each particle's viscosity alpha under the time-dependent switch
    /// ([`crate::hydro::viscosity::CullenDehnen`]); state, carried by checkpoints. Zero and
    /// unused with the constant alpha.
    pub alpha: Vec<f64>,
}

macro_rules! for_each_field {
    ($self:ident, $f:ident) => {
        $f!($self.id);
        $f!($self.pos);
        $f!($self.vel);
        $f!($self.mass);
        $f!($self.h);
        $f!($self.u);
        $f!($self.acc);
        $f!($self.du_dt);
        $f!($self.rho);
        $f!($self.pressure);
        $f!($self.sound_speed);
        $f!($self.omega);
        $f!($self.div_v);
        $f!($self.curl_v);
        $f!($self.v_sig);
        $f!($self.n_neighbours);
        $f!($self.pot);
        $f!($self.alpha);
    };
}

impl Particles {
    /// A set of `n` particles with every field zeroed and ids 0..n.
    pub fn with_len(n: usize) -> Self {
        Particles {
            id: (0..n as u64).collect(),
            pos: vec![[0.0; 3]; n],
            vel: vec![[0.0; 3]; n],
            mass: vec![0.0; n],
            h: vec![0.0; n],
            u: vec![0.0; n],
            acc: vec![[0.0; 3]; n],
            du_dt: vec![0.0; n],
            rho: vec![0.0; n],
            pressure: vec![0.0; n],
            sound_speed: vec![0.0; n],
            omega: vec![1.0; n],
            div_v: vec![0.0; n],
            curl_v: vec![0.0; n],
            v_sig: vec![0.0; n],
            n_neighbours: vec![0; n],
            pot: vec![0.0; n],
            alpha: vec![0.0; n],
        }
    }

    /// Builds a set from positions, velocities and masses; derived fields are zero.
    pub fn from_state(pos: Vec<[f64; 3]>, vel: Vec<[f64; 3]>, mass: Vec<f64>) -> Self {
        let n = pos.len();
        assert_eq!(vel.len(), n);
        assert_eq!(mass.len(), n);
        let mut p = Particles::with_len(n);
        p.pos = pos;
        p.vel = vel;
        p.mass = mass;
        p
    }

    pub fn len(&self) -> usize {
        self.pos.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }

    /// Reorders every field so that new index `i` holds old particle `order[i]`. A gather
    /// in parallel (rayon): each output element is written once from its own source, so
    /// the result does not depend on the thread count.
    pub fn permute(&mut self, order: &[usize]) {
        assert_eq!(order.len(), self.len());
        macro_rules! apply {
            ($v:expr) => {
                $v = gather(&$v, order);
            };
        }
        for_each_field!(self, apply);
    }

    /// Appends particle `i`'s every field to `out` as [`Self::PACKED`] values (integers as
    /// their bits or exactly), for the particles that move between ranks.
    pub fn pack(&self, i: usize, out: &mut Vec<f64>) {
        macro_rules! put {
            ($v:expr) => {
                $v[i].put(out);
            };
        }
        for_each_field!(self, put);
    }

    /// The particles of `values` ([`Self::pack`]'s, one after another), the same bits.
    pub fn from_packed(values: &[f64]) -> Self {
        Self::from_packed_strided(values, Self::PACKED)
    }

    /// [`Self::from_packed`] of records `stride` values apart, each starting with
    /// [`Self::pack`]'s (other values carried beside a particle follow them).
    pub fn from_packed_strided(values: &[f64], stride: usize) -> Self {
        assert!(
            stride >= Self::PACKED && values.len().is_multiple_of(stride),
            "whole particles"
        );
        let n = values.len() / stride;
        let mut p = Particles::with_len(n);
        for (i, v) in values.chunks(stride).enumerate() {
            let mut at = 0;
            macro_rules! take {
                ($f:expr) => {
                    $f[i] = Packed::take(&v[at..]);
                    at += Packed::width(&$f[i]);
                };
            }
            for_each_field!(p, take);
            debug_assert_eq!(at, Self::PACKED);
        }
        p
    }

    /// Values per particle in [`Self::pack`].
    pub const PACKED: usize = 24;
}

/// A particle field's values as f64s, bit for bit.
trait Packed: Sized {
    fn put(&self, out: &mut Vec<f64>);
    fn take(v: &[f64]) -> Self;
    fn width(&self) -> usize;
}

impl Packed for f64 {
    fn put(&self, out: &mut Vec<f64>) {
        out.push(*self);
    }
    fn take(v: &[f64]) -> Self {
        v[0]
    }
    fn width(&self) -> usize {
        1
    }
}

impl Packed for [f64; 3] {
    fn put(&self, out: &mut Vec<f64>) {
        out.extend_from_slice(self);
    }
    fn take(v: &[f64]) -> Self {
        [v[0], v[1], v[2]]
    }
    fn width(&self) -> usize {
        3
    }
}

impl Packed for u64 {
    // The bits, not the value: ids may pass 2^53.
    fn put(&self, out: &mut Vec<f64>) {
        out.push(f64::from_bits(*self));
    }
    fn take(v: &[f64]) -> Self {
        v[0].to_bits()
    }
    fn width(&self) -> usize {
        1
    }
}

impl Packed for u32 {
    fn put(&self, out: &mut Vec<f64>) {
        out.push(f64::from(*self));
    }
    fn take(v: &[f64]) -> Self {
        v[0] as u32
    }
    fn width(&self) -> usize {
        1
    }
}

/// `v` reordered by `order`. A field of zeros only (`alpha` without the time-dependent
/// switch, `pot` without gravity) is made as zeros, which calloc leaves in untouched pages
/// that are not resident until written (issue 27: peak memory).
fn gather<T: Zero>(v: &[T], order: &[usize]) -> Vec<T> {
    if v.iter().all(T::is_zero) {
        return vec![T::default(); v.len()];
    }
    order
        .par_iter()
        .with_min_len(PAR_MIN_LEN)
        .map(|&i| v[i])
        .collect()
}

/// A field's element whose zero is all bits zero (`+0.0`, not `-0.0`).
trait Zero: Copy + Default + Send + Sync {
    fn is_zero(&self) -> bool;
}

impl Zero for f64 {
    fn is_zero(&self) -> bool {
        self.to_bits() == 0
    }
}

impl Zero for [f64; 3] {
    fn is_zero(&self) -> bool {
        self.iter().all(Zero::is_zero)
    }
}

impl Zero for u64 {
    fn is_zero(&self) -> bool {
        *self == 0
    }
}

impl Zero for u32 {
    fn is_zero(&self) -> bool {
        *self == 0
    }
}
