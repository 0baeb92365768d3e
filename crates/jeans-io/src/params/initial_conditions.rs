//! `[initial_conditions]`: which problem to set up and how, and the [`SetupParams`] a
//! built-in set-up reads.

use jeans::problems::{Kind, SetupParams};
use jeans::sim::SphConfig;

use super::table::{named, or_list, section};
use super::RunParams;
use crate::initial_conditions::BoundaryChoice;

named! {
    /// `[initial_conditions] lattice`: how the built-in set-ups place particles.
    pub enum Lattice {
        /// A relaxed glass.
        Glass = "glass",
        /// A cubic lattice.
        Cubic = "cubic",
    }
}

section! {
    /// `[initial_conditions]`: which problem to set up and how.
    [initial_conditions] InitialConditionsSection {
        kind: String = Kind::IsothermalShock.name().to_owned(), rule OneOf(&Kind::NAMES),
            "{names}";
        file: String = String::new(), rule Custom(check_file),
            "kind = \"file\": HDF5 initial conditions (Jeans, SWIFT or GADGET), relative to this file's folder";
        boundary: String = "auto".to_owned(), rule OneOf(BoundaryChoice::NAMES),
            "kind = \"file\": {names}; auto = as the file states, else periodic when its BoxSize holds every particle";
        resolution: usize = 32, rule Int("in [4, 4096]"),
            "layers per unit length on the dense side (uniform_box: per side), {range}";
        seed: u64 = 1, rule Any,
            "random seed";
        lattice: String = Lattice::Glass.name().to_owned(), rule OneOf(Lattice::NAMES),
            "{names}";
        density: f64 = 1.0, dim Density, rule Real("> 0"),
            "uniform_box: density, {range}";
        jitter: f64 = 0.0, rule Real("in [0, 0.5]"),
            "uniform_box: random displacement in lattice spacings, {range}";
        velocity_dispersion: f64 = 0.0, dim Velocity, rule Real(">= 0"),
            "uniform_box: velocity dispersion per component, {range}";
        particles: usize = 30_000, rule Int("in [100, 1e9]"),
            "turbulent_cloud: about this many particles (on a glass), {range}";
        mass: f64 = 1.0, dim Mass, rule Real("> 0"),
            "turbulent_cloud: mass, {range}";
        radius: f64 = 1.0, dim Length, rule Real("> 0"),
            "turbulent_cloud: radius, {range}";
        virial_parameter: f64 = 2.0, rule Real(">= 0"),
            "turbulent_cloud: alpha_vir = 2 E_kin / |E_grav| of the turbulence, {range} (2: E_kin = |E_grav|, Bate et al. 2003)";
        spectral_index: f64 = 4.0, rule Finite,
            "turbulent_cloud: n of the velocity power spectrum P(k) ~ k^-n";
        solenoidal_fraction: f64 = 1.0, rule Real("in [0, 1]"),
            "turbulent_cloud: zeta of Federrath et al. 2008, 1 = divergence-free .. 0 = curl-free, {range}";
        turbulence_grid: usize = 64, rule Int("in [8, 1024]"),
            "turbulent_cloud: velocity grid cells per side over the cloud's cube, {range}; cell <= 2 particle spacings";
        omega: f64 = 0.0, dim AngularVelocity, rule Finite,
            "turbulent_cloud: solid-body angular speed about z";
    }
}

fn check_file(p: &RunParams) -> Option<String> {
    let ic = &p.initial_conditions;
    (ic.kind == Kind::File.name() && ic.file.is_empty())
        .then(|| "must name an HDF5 file when kind = \"file\"".to_owned())
}

impl InitialConditionsSection {
    /// The problem of `kind`.
    pub fn problem_kind(&self) -> Result<Kind, String> {
        let name = &self.kind;
        Kind::from_name(name).ok_or_else(|| {
            format!(
                "[initial_conditions] kind = {name:?}: unknown problem (one of {})",
                Kind::NAMES.join(", ")
            )
        })
    }

    /// The boundary of `kind = "file"`.
    pub fn boundary_choice(&self) -> Result<BoundaryChoice, String> {
        BoundaryChoice::from_name(&self.boundary).ok_or_else(|| {
            format!(
                "[initial_conditions] boundary = {:?}: expected {}",
                self.boundary,
                or_list(BoundaryChoice::NAMES)
            )
        })
    }

    /// The lattice of the built-in set-ups.
    pub fn lattice_kind(&self) -> Result<Lattice, String> {
        Lattice::from_name(&self.lattice).ok_or_else(|| {
            format!(
                "[initial_conditions] lattice = {:?}: expected {}",
                self.lattice,
                or_list(Lattice::NAMES)
            )
        })
    }
}

impl RunParams {
    /// The `[initial_conditions]` a built-in set-up reads, with the method's choices
    /// (`config` from [`RunParams::sph_config`]).
    pub fn setup_params(&self, config: &SphConfig) -> Result<SetupParams, String> {
        let ic = &self.initial_conditions;
        let glass = ic.lattice_kind()? == Lattice::Glass;
        Ok(SetupParams {
            resolution: ic.resolution,
            seed: ic.seed,
            glass,
            density: ic.density,
            jitter: ic.jitter,
            velocity_dispersion: ic.velocity_dispersion,
            eta: config.density.eta,
            eos: config.eos,
            sound_speed: self.hydro.sound_speed,
            g: self.gravity.g,
            cloud: jeans::problems::turbulent_cloud::TurbulentCloud {
                particles: ic.particles,
                mass: ic.mass,
                radius: ic.radius,
                virial_parameter: ic.virial_parameter,
                spectral_index: ic.spectral_index,
                solenoidal_fraction: ic.solenoidal_fraction,
                grid: ic.turbulence_grid,
                omega: ic.omega,
                seed: ic.seed,
            },
        })
    }
}
