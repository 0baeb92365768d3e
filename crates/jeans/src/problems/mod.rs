//! The built-in problems, named once: what `[initial_conditions] kind` can start from, what
//! `jeans ic` writes and what `jeans validate` checks, each with its set-up in the library so
//! that the program, the tests and other front ends share one copy.

pub mod rotating_collapse;
pub mod shock_tube;
pub mod turbulent_cloud;
pub mod uniform_box;
pub mod validation;

use crate::boundary::Boundary;
use crate::hydro::EquationOfState;
use crate::Particles;

/// `[initial_conditions] kind`: where a run's gas comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kind {
    /// The isothermal shock tube of [`crate::ics::shock_tube::ShockTube::isothermal`].
    IsothermalShock,
    /// Sod's (1978) shock tube.
    Sod,
    /// A uniform periodic box, optionally with random velocities.
    UniformBox,
    /// The rotating cloud of Boss & Bodenheimer (1979) ([`rotating_collapse`]).
    Collapse,
    /// A uniform sphere with a turbulent velocity field ([`turbulent_cloud`]).
    TurbulentCloud,
    /// An HDF5 file (Jeans, GADGET or SWIFT layout).
    File,
}

impl Kind {
    /// Every kind, in the order the documentation lists them.
    pub const ALL: [Kind; 6] = [
        Kind::IsothermalShock,
        Kind::Sod,
        Kind::UniformBox,
        Kind::Collapse,
        Kind::TurbulentCloud,
        Kind::File,
    ];

    /// The names of [`Self::ALL`] as the parameter file spells them.
    pub const NAMES: [&'static str; 6] = [
        Kind::IsothermalShock.name(),
        Kind::Sod.name(),
        Kind::UniformBox.name(),
        Kind::Collapse.name(),
        Kind::TurbulentCloud.name(),
        Kind::File.name(),
    ];

    pub const fn name(self) -> &'static str {
        match self {
            Kind::IsothermalShock => "isothermal_shock",
            Kind::Sod => "sod",
            Kind::UniformBox => "uniform_box",
            Kind::Collapse => "collapse",
            Kind::TurbulentCloud => "turbulent_cloud",
            Kind::File => "file",
        }
    }

    /// The kind of a name; `-` is accepted for `_` (`jeans ic uniform-box`).
    pub fn from_name(name: &str) -> Option<Kind> {
        let name = name.replace('-', "_");
        Kind::ALL.into_iter().find(|k| k.name() == name)
    }

    /// Whether Jeans generates this kind itself (all but [`Kind::File`]).
    pub fn is_built_in(self) -> bool {
        self != Kind::File
    }
}

/// The `[initial_conditions]` settings a built-in set-up reads, and the method's choices it
/// depends on (the tubes' h guess and gamma, the box's internal energy).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SetupParams {
    /// Layers per unit length on the dense side (particles per side for the box).
    pub resolution: usize,
    pub seed: u64,
    /// Glass (true) or cubic lattice tiles for the tubes.
    pub glass: bool,
    /// The box's density, random displacement (lattice spacings) and velocity dispersion.
    pub density: f64,
    pub jitter: f64,
    pub velocity_dispersion: f64,
    /// The kernel's eta (`h = eta (m / rho)^(1/3)`).
    pub eta: f64,
    pub eos: EquationOfState,
    /// `[hydro] sound_speed`: the adiabatic box starts at this sound speed.
    pub sound_speed: f64,
    /// Newton's constant (the turbulent cloud's energy scale).
    pub g: f64,
    /// The turbulent cloud's own settings.
    pub cloud: turbulent_cloud::TurbulentCloud,
}

impl SetupParams {
    /// The specific internal energy a gas of sound speed `sound_speed` starts with: that
    /// of the adiabatic EOS, `c^2 / (gamma (gamma - 1))`, else `3/2 c_s^2` (only reported).
    pub fn sound_speed_energy(&self) -> f64 {
        let c2 = self.sound_speed * self.sound_speed;
        match self.eos {
            EquationOfState::Adiabatic { gamma } => c2 / (gamma * (gamma - 1.0)),
            _ => 1.5 * c2,
        }
    }
}

/// The state a built-in set-up gives at t = 0, and the exact solution to compare with.
#[derive(Clone, Debug)]
pub struct Setup {
    pub gas: Particles,
    pub boundary: Boundary,
    pub reference: Reference,
}

/// The exact solution a problem is compared with at the end, if it has one.
#[derive(Clone, Copy, Debug)]
pub enum Reference {
    None,
    Ideal(crate::exact::riemann::IdealRiemann),
    Isothermal(crate::exact::isothermal::IsothermalRiemann),
}

/// The initial conditions of a built-in `kind`; `None` for [`Kind::File`], which the
/// caller reads. An error names the `[initial_conditions]` key at fault.
pub fn set_up(kind: Kind, s: &SetupParams) -> Result<Option<Setup>, String> {
    let (gas, boundary, reference) = match kind {
        Kind::Sod | Kind::IsothermalShock => shock_tube::set_up(kind == Kind::Sod, s),
        Kind::UniformBox => {
            let (p, b) = uniform_box::set_up(s);
            (p, b, Reference::None)
        }
        Kind::Collapse => (
            rotating_collapse::cloud_on_tiles(s.resolution, s.seed),
            Boundary::Open,
            Reference::None,
        ),
        Kind::TurbulentCloud => (
            turbulent_cloud::set_up(&s.cloud, s.g, s.sound_speed_energy())?,
            Boundary::Open,
            Reference::None,
        ),
        Kind::File => return Ok(None),
    };
    Ok(Some(Setup {
        gas,
        boundary,
        reference,
    }))
}

/// The reference of `kind` without building its particles (a resumed run).
pub fn reference(kind: Kind, s: &SetupParams) -> Reference {
    match kind {
        Kind::Sod | Kind::IsothermalShock => {
            shock_tube::reference(&shock_tube::tube(kind == Kind::Sod, s), &s.eos)
        }
        _ => Reference::None,
    }
}

/// What `jeans ic` writes: a gas problem of [`Kind`], or a collisionless sphere.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IcKind {
    Gas(Kind),
    /// Plummer's (1911) sphere, M = a = 1, truncated at 100 a.
    Plummer,
    /// A uniform sphere of mass 1 and radius 1 at rest.
    UniformSphere,
}

impl IcKind {
    /// Every kind `jeans ic` writes.
    pub fn all() -> Vec<IcKind> {
        let gas = Kind::ALL.into_iter().filter(|k| k.is_built_in());
        gas.map(IcKind::Gas)
            .chain([IcKind::Plummer, IcKind::UniformSphere])
            .collect()
    }

    pub fn name(self) -> &'static str {
        match self {
            IcKind::Gas(k) => k.name(),
            IcKind::Plummer => "plummer",
            IcKind::UniformSphere => "uniform_sphere",
        }
    }

    /// The kind of a name (`-` accepted for `_`); `file` is not one.
    pub fn from_name(name: &str) -> Option<IcKind> {
        let name = name.replace('-', "_");
        IcKind::all().into_iter().find(|k| k.name() == name)
    }

    /// The names of [`Self::all`], comma-separated, for messages.
    pub fn names() -> String {
        let names: Vec<&str> = IcKind::all().into_iter().map(IcKind::name).collect();
        names.join(", ")
    }
}

/// The problems of `jeans validate`, each against a reference that cannot agree by accident.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Validation {
    FreeFall,
    Evrard,
    Polytrope,
    BonnorEbert,
    JeansStability,
    RotatingCollapse,
    SinkBinary,
    ShuCollapse,
    RotatingCollapseSinks,
}

impl Validation {
    /// In the order `jeans validate all` runs them.
    pub const ALL: [Validation; 9] = [
        Validation::FreeFall,
        Validation::Evrard,
        Validation::Polytrope,
        Validation::BonnorEbert,
        Validation::JeansStability,
        Validation::RotatingCollapse,
        Validation::SinkBinary,
        Validation::ShuCollapse,
        Validation::RotatingCollapseSinks,
    ];

    pub const fn name(self) -> &'static str {
        match self {
            Validation::FreeFall => "free_fall",
            Validation::Evrard => "evrard",
            Validation::Polytrope => "polytrope",
            Validation::BonnorEbert => "bonnor_ebert",
            Validation::JeansStability => "jeans_stability",
            Validation::RotatingCollapse => "rotating_collapse",
            Validation::SinkBinary => "sink_binary",
            Validation::ShuCollapse => "shu_collapse",
            Validation::RotatingCollapseSinks => "rotating_collapse_sinks",
        }
    }

    /// The problem of a name (`-` accepted for `_`).
    pub fn from_name(name: &str) -> Option<Validation> {
        let name = name.replace('-', "_");
        Validation::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The particle number of the published figures (docs/validation.md): each problem's
    /// `DEFAULT_N`.
    pub const fn default_n(self) -> usize {
        use validation as v;
        match self {
            Validation::FreeFall => v::free_fall::DEFAULT_N,
            Validation::Evrard => v::evrard::DEFAULT_N,
            Validation::Polytrope => v::polytrope::DEFAULT_N,
            Validation::BonnorEbert => v::bonnor_ebert::DEFAULT_N,
            Validation::JeansStability => v::jeans_stability::DEFAULT_N,
            Validation::RotatingCollapse => rotating_collapse::DEFAULT_N,
            Validation::SinkBinary => v::sink_binary::DEFAULT_N,
            Validation::ShuCollapse => v::shu_collapse::DEFAULT_N,
            Validation::RotatingCollapseSinks => rotating_collapse::SINKS_DEFAULT_N,
        }
    }

    /// Levels of individual time steps the problem runs with unless told otherwise.
    pub const fn default_bins(self) -> u32 {
        match self {
            Validation::RotatingCollapse | Validation::RotatingCollapseSinks => {
                rotating_collapse::BINS
            }
            _ => 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for k in Kind::ALL {
            assert_eq!(Kind::from_name(k.name()), Some(k));
        }
        for k in IcKind::all() {
            assert_eq!(IcKind::from_name(k.name()), Some(k));
        }
        for k in Validation::ALL {
            assert_eq!(Validation::from_name(k.name()), Some(k));
        }
        assert_eq!(Kind::from_name("uniform-box"), Some(Kind::UniformBox));
        assert_eq!(IcKind::from_name("file"), None);
        assert_eq!(Kind::from_name("sedov"), None);
        assert!(IcKind::names().contains("collapse"));
    }
}
