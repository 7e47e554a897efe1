//! The setup file: materials, damping pairs, chain, striker, wall and simulation settings.
//!
//! A setup is read from TOML once ([`Setup::from_path`] / [`Setup::from_toml_str`]),
//! checked, and turned into a chain by `Chain::from_setup` (crate::chain).
//! Every refusal names the file, the key and the bad value (see [`SetupError`]).
//!
//! ```toml
//! name = "steel_chain"
//! [[material]]
//! name = "chrome_steel"
//! density = 7780.0        # kg/m^3
//! youngs_modulus = 210e9  # Pa
//! poisson_ratio = 0.28
//! [[damping]]             # damping per material pair (order-free)
//! pair = ["chrome_steel", "chrome_steel"]
//! alpha = 0.01            # Tsuji's alpha; Kuwabara-Kono's law reads `gamma` (s), the
//!                         # standard linear solid `ratio` and `tau` (s)
//! [contact]
//! law = "tsuji"           # default; "kuwabara_kono" or "standard_linear_solid" (crate::contact)
//! [chain]
//! beads = 47              # bead 1 is the striker
//! radius = 9.525e-3       # m
//! material = "chrome_steel"
//! [striker]
//! velocity = 1.49         # m/s
//! [simulation]
//! duration = 2.0e-3       # s
//! output_interval = 1.0e-6
//! ```
//!
//! **Speed-dependent properties** (the E(V) option of a multi-speed study): a
//! `[speed_dependence]` table makes listed fields power laws of the striker speed,
//!
//! ```text
//! value(V) = value (V / V_ref)^b,     ln E = ln E0 + b_E ln(V / V_ref)
//! ```
//!
//! applied when a chain is built for a strike at `V` ([`Setup::at_strike_speed`]), so
//! every strike of a per-recording study gets its own E and damping:
//!
//! ```toml
//! [speed_dependence]
//! reference_speed = 1.29                      # m/s: V_ref, where fields have their values
//! exponents = { "material.ptfe.youngs_modulus" = 0.0, "damping.ptfe.ptfe.alpha" = 0.0 }
//! ```
//!
//! Fields that may depend on speed: a material's `youngs_modulus` and a pair's (or the
//! wall's) damping parameter. The exponents are fit targets
//! (`speed_exponent.material.ptfe.youngs_modulus`); a setup with the table breaks the
//! speed scaling even where every exponent is 0, so that a fit does not switch methods
//! as one crosses 0.
//!
//! Numeric fields can be read and changed by a dotted path ([`Setup::get`],
//! [`Setup::set`]); calibration targets use these paths:
//! `material.<name>.{density,youngs_modulus,poisson_ratio}`,
//! `damping.<a>.<b>.{alpha,gamma,ratio,tau}` (order-free), `chain.radius`, `chain.precompression`,
//! `chain.bead.<index>.radius`, `striker.velocity`, `wall.youngs_modulus`,
//! `wall.poisson_ratio`, `wall.{alpha,gamma,ratio,tau}`, `observables.displacement_scale` (the pixel
//! size's relative error, a systematic: [`beadfit_core::observe::ObservableSettings`]),
//! `speed_dependence.reference_speed`, `speed_exponent.<field path>`.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use crate::contact::ContactLawKind;
use crate::settings::SimulationSettings;
use beadfit_core::observe::ObservableSettings;

/// Default wall Young's modulus: stainless steel, 193 GPa (docs/model.md: the paper gives no
/// value; this is ours).
pub const DEFAULT_WALL_YOUNGS_MODULUS: f64 = 193e9;
/// Default wall Poisson ratio: stainless steel, 0.30 (docs/model.md).
pub const DEFAULT_WALL_POISSON_RATIO: f64 = 0.30;

/// A refused setup: which file, which key, which value, and why.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// The file could not be read, is not TOML of the setup file's shape, or a key's
    /// value is not allowed.
    #[error(transparent)]
    File(#[from] beadfit_core::file::FileError),
    /// A parameter path that names no numeric field of the setup.
    #[error("{path}: `{target}` is not a numeric field of this setup ({reason})")]
    UnknownTarget {
        /// The file.
        path: PathBuf,
        /// The path asked for.
        target: String,
        /// Why it does not resolve.
        reason: String,
    },
}

/// One material: density, Young's modulus, Poisson ratio (SI units).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Material {
    /// Name other tables refer to.
    pub name: String,
    /// Density, kg/m^3.
    pub density: f64,
    /// Young's modulus, Pa.
    pub youngs_modulus: f64,
    /// Poisson ratio, in (-1, 0.5).
    pub poisson_ratio: f64,
}

/// The damping parameters of a material pair (order-free): the one the setup's
/// `[contact] law` reads must be given ([`ContactLawKind::parameter`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Damping {
    /// The two material names.
    pub pair: [String; 2],
    /// Tsuji alpha (dimensionless, >= 0; docs/model.md, paper eq. 7).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alpha: Option<f64>,
    /// Kuwabara-Kono dissipative constant gamma, s (>= 0; [`crate::contact`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gamma: Option<f64>,
    /// Standard linear solid: instantaneous over relaxed modulus, minus 1 (>= 0;
    /// [`crate::contact`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ratio: Option<f64>,
    /// Standard linear solid: relaxation time, s (> 0; [`crate::contact`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tau: Option<f64>,
}

impl Damping {
    /// A pair with Tsuji's alpha only.
    pub fn tsuji(a: &str, b: &str, alpha: f64) -> Self {
        Damping {
            pair: [a.to_string(), b.to_string()],
            alpha: Some(alpha),
            gamma: None,
            ratio: None,
            tau: None,
        }
    }

    /// The parameter `law` reads ([`ContactLawKind::parameter`]), if given.
    pub fn parameter(&self, law: ContactLawKind) -> Option<f64> {
        match law {
            ContactLawKind::Tsuji => self.alpha,
            ContactLawKind::KuwabaraKono => self.gamma,
            ContactLawKind::StandardLinearSolid => self.tau,
        }
    }
}

/// The contact law (`[contact]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactSpec {
    /// The damping force: `"tsuji"` (default), `"kuwabara_kono"` or
    /// `"standard_linear_solid"` ([`crate::contact`]).
    #[serde(default)]
    pub law: ContactLawKind,
}

/// Properties as power laws of the striker speed (`[speed_dependence]`; module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeedDependence {
    /// `V_ref`, m/s (> 0): the speed at which the fields have their setup values.
    pub reference_speed: f64,
    /// The exponent `b` of each field path: `value(V) = value (V / V_ref)^b`.
    #[serde(default)]
    pub exponents: BTreeMap<String, f64>,
}

/// Largest |exponent| of a speed dependence: a factor of 10^6 over a speed ratio of 4,
/// far past any material's rate dependence; beyond it a fit has wandered off.
pub const MAX_SPEED_EXPONENT: f64 = 10.0;

fn is_default_contact(c: &ContactSpec) -> bool {
    *c == ContactSpec::default()
}

/// A per-bead override of material and/or radius (1-based index).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BeadOverride {
    /// 1-based bead index (bead 1 is the striker).
    pub index: usize,
    /// Material name; the chain's default if absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub material: Option<String>,
    /// Radius in m; the chain's default if absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius: Option<f64>,
}

/// The chain of beads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChainSpec {
    /// Number of beads N (>= 2); bead 1 is the striker.
    pub beads: usize,
    /// Default radius, m.
    pub radius: f64,
    /// Default material name.
    pub material: String,
    /// Static precompression force F_0 in N (default 0): applied to bead 1 from the
    /// striker side, the chain starts in static equilibrium under it (docs/model.md).
    #[serde(default)]
    pub precompression: f64,
    /// Per-bead overrides.
    #[serde(default, rename = "bead", skip_serializing_if = "Vec::is_empty")]
    pub beads_override: Vec<BeadOverride>,
}

/// The striker (bead 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StrikerSpec {
    /// Impact speed toward the wall, m/s (> 0).
    pub velocity: f64,
}

/// The fixed wall after bead N.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallSpec {
    /// Whether there is a wall at all. Default true; `false` leaves bead N free (contact N
    /// never acts), e.g. for momentum checks.
    #[serde(default = "yes", skip_serializing_if = "is_true")]
    pub present: bool,
    /// A material of the `[[material]]` list; its E and nu are used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub material: Option<String>,
    /// Wall Young's modulus, Pa (instead of `material`). Default 193 GPa.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub youngs_modulus: Option<f64>,
    /// Wall Poisson ratio (instead of `material`). Default 0.30.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub poisson_ratio: Option<f64>,
    /// Bead-wall Tsuji alpha; default: the alpha of bead N's material with itself.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alpha: Option<f64>,
    /// Bead-wall Kuwabara-Kono gamma, s; default: bead N's material with itself.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gamma: Option<f64>,
    /// Bead-wall standard-linear-solid ratio; default: bead N's material with itself.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ratio: Option<f64>,
    /// Bead-wall standard-linear-solid tau, s; default: bead N's material with itself.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tau: Option<f64>,
}

impl WallSpec {
    /// The wall's own value of the parameter `law` reads, if given.
    pub fn parameter(&self, law: ContactLawKind) -> Option<f64> {
        match law {
            ContactLawKind::Tsuji => self.alpha,
            ContactLawKind::KuwabaraKono => self.gamma,
            ContactLawKind::StandardLinearSolid => self.tau,
        }
    }
}

impl Default for WallSpec {
    fn default() -> Self {
        WallSpec {
            present: true,
            material: None,
            youngs_modulus: None,
            poisson_ratio: None,
            alpha: None,
            gamma: None,
            ratio: None,
            tau: None,
        }
    }
}

fn yes() -> bool {
    true
}

fn is_true(b: &bool) -> bool {
    *b
}

/// The sensor whose reading triggers the camera (`[sensor]` of a setup file; docs/model.md,
/// "The experiment's protocol").
///
/// A piezoelectric disc glued between the two halves of a bead reads the force through
/// the bead's cut plane: a sensor particle "able to measure the dynamic force at its
/// center" (Ni, Cai & Rizzo, *Sensors* 13:1231, 2013, introduction). For a bead of mass
/// `m` that moves as a rigid body, with the compressive forces `F_s` on its striker
/// side and `F_w` on its wall side, the part of mass `mu m` on the striker side of the
/// disc accelerates at `a = (F_s - F_w) / m`, so the force through the disc is
/// `N = F_s - mu m a = (1 - mu) F_s + mu F_w`: the mean of the two contact forces for
/// a disc at the centre (`mu = 1/2`). Each contact force is the total (Hertz plus
/// Tsuji) force the contact law gives; the striker has no contact on its striker side.
/// The reading neglects the bead's own elasticity, the disc's mass and its compliance,
/// which is good while a pulse lasts much longer than a sound wave takes to cross the
/// bead (tens of microseconds against about 4 us in a steel bead of 19 mm).
///
/// A lab states its trigger threshold (`[recordings] trigger_force`) in this reading, N:
/// the level of the sensor's calibrated signal at which the camera fires.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Sensor {
    /// The bead that carries the disc (1-based; bead 1 is the striker). Default 2, the
    /// struck bead.
    pub bead: usize,
    /// The fraction `mu` of the bead's mass on the striker side of the disc. Default 0.5,
    /// a disc at the bead's centre (the mean of the two contact forces).
    pub disc_fraction: f64,
}

/// Default [`Sensor::bead`]: the struck bead, next to the striker.
pub const DEFAULT_SENSOR_BEAD: usize = 2;

impl Default for Sensor {
    fn default() -> Self {
        Sensor {
            bead: DEFAULT_SENSOR_BEAD,
            disc_fraction: 0.5,
        }
    }
}

impl Sensor {
    fn is_default(&self) -> bool {
        *self == Sensor::default()
    }
}

/// A whole setup file, as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SetupSpec {
    /// Name of the setup (used in reports).
    pub name: String,
    /// Materials.
    #[serde(rename = "material")]
    pub materials: Vec<Material>,
    /// Damping coefficients per material pair.
    #[serde(default, rename = "damping")]
    pub dampings: Vec<Damping>,
    /// The contact law (default: Tsuji's).
    #[serde(default, skip_serializing_if = "is_default_contact")]
    pub contact: ContactSpec,
    /// Speed-dependent properties (module docs); default none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_dependence: Option<SpeedDependence>,
    /// The chain.
    pub chain: ChainSpec,
    /// The striker.
    pub striker: StrikerSpec,
    /// The wall (default: stainless steel, docs/model.md).
    #[serde(default)]
    pub wall: WallSpec,
    /// Simulation settings.
    #[serde(default)]
    pub simulation: SimulationSettings,
    /// How observables are extracted.
    #[serde(default)]
    pub observables: ObservableSettings,
    /// The sensor whose reading triggers the camera (default: the struck bead's, its
    /// disc at the centre).
    #[serde(default, skip_serializing_if = "Sensor::is_default")]
    pub sensor: Sensor,
}

/// A checked setup: [`SetupSpec`] plus the file it came from. Every `Setup` that exists has
/// passed [`Setup::validate`].
#[derive(Debug, Clone, PartialEq)]
pub struct Setup {
    spec: SetupSpec,
    path: PathBuf,
}

/// One bead's resolved properties.
#[derive(Debug, Clone, PartialEq)]
pub struct BeadProps {
    /// Index into `SetupSpec::materials`.
    pub material: usize,
    /// Radius, m.
    pub radius: f64,
}

fn fmt_f64(x: f64) -> String {
    format!("{x:e}")
}

impl Setup {
    /// Reads and checks a setup file.
    pub fn from_path(path: impl AsRef<Path>) -> Result<Self, SetupError> {
        let path = path.as_ref();
        let text = beadfit_core::file::read_text(path, "setup")?;
        Self::from_toml_str(&text, path)
    }

    /// Parses and checks setup TOML; `path` is used in messages.
    pub fn from_toml_str(text: &str, path: impl AsRef<Path>) -> Result<Self, SetupError> {
        let path = path.as_ref().to_path_buf();
        let spec: SetupSpec = beadfit_core::file::parse_toml(text, &path)?;
        Self::from_spec(spec, path)
    }

    /// Checks an in-memory spec; `path` is used in messages.
    pub fn from_spec(spec: SetupSpec, path: impl AsRef<Path>) -> Result<Self, SetupError> {
        let mut setup = Setup {
            spec,
            path: path.as_ref().to_path_buf(),
        };
        if setup.spec.simulation.forward_auto_choice.is_none() {
            setup.spec.simulation.forward_auto_choice = Some(setup.auto_choice());
        }
        setup.validate()?;
        Ok(setup)
    }

    /// What the `auto` integrator is for this setup (see
    /// [`crate::simulate::resolve_integrator`]): `rkn64` under Tsuji's unclipped law when
    /// every alpha the file gives (its `[[damping]]` pairs and the wall's) is at most
    /// [`crate::settings::AUTO_RKN64_MAX_ALPHA`], `dop853` otherwise.
    pub fn auto_choice(&self) -> crate::integrate::IntegratorKind {
        use crate::integrate::IntegratorKind as K;
        let law = self.contact_law();
        if law.clip_tensile || law.kind != crate::contact::ContactLawKind::Tsuji {
            return K::Dop853;
        }
        let alphas: Vec<f64> = self
            .spec
            .dampings
            .iter()
            .filter_map(|d| d.alpha)
            .chain(self.spec.wall.parameter(law.kind))
            .collect();
        let light = alphas
            .iter()
            .all(|a| a.is_finite() && *a <= crate::settings::AUTO_RKN64_MAX_ALPHA);
        if light {
            K::Rkn64
        } else {
            K::Dop853
        }
    }

    /// The setup as written (after any [`Setup::set`]).
    pub fn spec(&self) -> &SetupSpec {
        &self.spec
    }

    /// The file this setup came from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The setup's name.
    pub fn name(&self) -> &str {
        &self.spec.name
    }

    /// Number of beads N.
    pub fn n_beads(&self) -> usize {
        self.spec.chain.beads
    }

    /// Serializes the setup back to TOML (for reports and datasets).
    pub fn to_toml_string(&self) -> String {
        // Serializing plain data structs cannot fail; fall back to a comment if it does.
        toml::to_string_pretty(&self.spec)
            .unwrap_or_else(|e| format!("# serialization failed: {e}\n"))
    }

    fn invalid(
        &self,
        key: impl Into<String>,
        value: impl fmt::Display,
        reason: &str,
    ) -> SetupError {
        beadfit_core::file::FileError::invalid(&self.path, key, value.to_string(), reason).into()
    }

    fn check_positive(&self, key: impl Into<String>, x: f64) -> Result<(), SetupError> {
        if x.is_finite() && x > 0.0 {
            Ok(())
        } else {
            Err(self.invalid(key, fmt_f64(x), "must be a finite number > 0"))
        }
    }

    fn check_poisson(&self, key: impl Into<String>, nu: f64) -> Result<(), SetupError> {
        if nu.is_finite() && nu > -1.0 && nu < 0.5 {
            Ok(())
        } else {
            Err(self.invalid(key, fmt_f64(nu), "Poisson ratio must lie in (-1, 0.5)"))
        }
    }

    fn material_index(&self, key: impl Into<String>, name: &str) -> Result<usize, SetupError> {
        self.spec
            .materials
            .iter()
            .position(|m| m.name == name)
            .ok_or_else(|| {
                self.invalid(
                    key,
                    format!("\"{name}\""),
                    "no [[material]] of that name is defined",
                )
            })
    }

    /// Checks every rule of the format; called by every constructor and by [`Setup::set`].
    pub fn validate(&self) -> Result<(), SetupError> {
        self.validate_materials()?;
        self.validate_chain()?;
        self.validate_striker_and_wall()?;
        self.validate_contacts()?;
        self.validate_speed_dependence()?;
        self.validate_simulation()?;
        Ok(())
    }

    /// The materials, the sensor disc and the damping entries.
    fn validate_materials(&self) -> Result<(), SetupError> {
        let s = &self.spec;
        if s.materials.is_empty() {
            return Err(self.invalid("material", "[]", "at least one [[material]] is required"));
        }
        let mu = s.sensor.disc_fraction;
        if !(mu.is_finite() && (0.0..=1.0).contains(&mu)) {
            return Err(self.invalid(
                "sensor.disc_fraction",
                format!("{mu}"),
                "must lie in [0, 1] (the bead's mass fraction on the striker side of the disc)",
            ));
        }
        for (i, m) in s.materials.iter().enumerate() {
            let k = |f: &str| format!("material[{}].{f}", i + 1);
            if m.name.trim().is_empty() {
                return Err(self.invalid(k("name"), "\"\"", "must not be empty"));
            }
            if s.materials[..i].iter().any(|o| o.name == m.name) {
                return Err(self.invalid(k("name"), format!("\"{}\"", m.name), "defined twice"));
            }
            self.check_positive(k("density"), m.density)?;
            self.check_positive(k("youngs_modulus"), m.youngs_modulus)?;
            self.check_poisson(k("poisson_ratio"), m.poisson_ratio)?;
        }
        for (i, d) in s.dampings.iter().enumerate() {
            let k = |f: &str| format!("damping[{}].{f}", i + 1);
            self.material_index(k("pair"), &d.pair[0])?;
            self.material_index(k("pair"), &d.pair[1])?;
            for (name, value) in [("alpha", d.alpha), ("gamma", d.gamma), ("ratio", d.ratio)] {
                if let Some(v) = value {
                    if !(v.is_finite() && v >= 0.0) {
                        return Err(self.invalid(
                            k(name),
                            fmt_f64(v),
                            "must be a finite number >= 0",
                        ));
                    }
                }
            }
            if let Some(v) = d.tau {
                self.check_positive(k("tau"), v)?;
            }
            if d.alpha.is_none() && d.gamma.is_none() && d.tau.is_none() {
                return Err(self.invalid(
                    k("alpha"),
                    "(absent)",
                    "give the pair's alpha (Tsuji), gamma (Kuwabara-Kono) or ratio and tau (standard linear solid)",
                ));
            }
            if s.dampings[..i].iter().any(|o| same_pair(&o.pair, &d.pair)) {
                return Err(self.invalid(
                    k("pair"),
                    format!("[\"{}\", \"{}\"]", d.pair[0], d.pair[1]),
                    "this material pair is given twice",
                ));
            }
        }
        Ok(())
    }

    /// The chain: its size, precompression and bead overrides.
    fn validate_chain(&self) -> Result<(), SetupError> {
        let s = &self.spec;
        let c = &s.chain;
        if c.beads < 2 {
            return Err(self.invalid("chain.beads", c.beads, "a chain needs at least 2 beads"));
        }
        // Sizes before anything of that size is allocated (the bead list below, the
        // chain, the integrator's buffers and the stored output).
        {
            use crate::settings::{estimated_bytes, BYTES_PER_BEAD, MAX_BEADS, MAX_STORED_VALUES};
            use beadfit_core::output::format_bytes;
            if c.beads > MAX_BEADS {
                let bytes = estimated_bytes(c.beads, 0);
                return Err(self.invalid(
                    "chain.beads",
                    c.beads,
                    &format!(
                        "a chain of {} beads needs about {} for its per-bead arrays and the \
                         integrator's buffers ({BYTES_PER_BEAD} bytes per bead); at most \
                         {MAX_BEADS} beads ({})",
                        c.beads,
                        format_bytes(bytes),
                        format_bytes(estimated_bytes(MAX_BEADS, 0))
                    ),
                ));
            }
            if let Some(samples) = s.simulation.n_samples() {
                let values = samples as f64 * c.beads as f64;
                if values > MAX_STORED_VALUES as f64 {
                    return Err(self.invalid(
                        "simulation.output_interval",
                        fmt_f64(s.simulation.output_interval),
                        &format!(
                            "{samples} output samples (simulation.duration = {:e} s) of {} \
                             beads are {values:e} stored values, about {} for `simulate`'s \
                             output; at most {MAX_STORED_VALUES:e} values: use a larger \
                             interval, a shorter duration or fewer beads",
                            s.simulation.duration,
                            c.beads,
                            format_bytes(estimated_bytes(c.beads, samples))
                        ),
                    ));
                }
            }
        }
        self.check_positive("chain.radius", c.radius)?;
        self.material_index("chain.material", &c.material)?;
        if !(c.precompression.is_finite() && c.precompression >= 0.0) {
            return Err(self.invalid(
                "chain.precompression",
                fmt_f64(c.precompression),
                "must be a finite force >= 0 (N)",
            ));
        }
        if c.precompression > 0.0 && !s.wall.present {
            return Err(self.invalid(
                "chain.precompression",
                fmt_f64(c.precompression),
                "a precompressed chain needs a wall (wall.present = true)",
            ));
        }
        for (i, b) in c.beads_override.iter().enumerate() {
            let k = |f: &str| format!("chain.bead[{}].{f}", i + 1);
            if b.index < 1 || b.index > c.beads {
                return Err(self.invalid(
                    k("index"),
                    b.index,
                    &format!("bead index must be in 1..={}", c.beads),
                ));
            }
            if c.beads_override[..i].iter().any(|o| o.index == b.index) {
                return Err(self.invalid(k("index"), b.index, "bead overridden twice"));
            }
            if let Some(m) = &b.material {
                self.material_index(k("material"), m)?;
            }
            if let Some(r) = b.radius {
                self.check_positive(k("radius"), r)?;
            }
        }
        Ok(())
    }

    /// The striker and the wall.
    fn validate_striker_and_wall(&self) -> Result<(), SetupError> {
        let s = &self.spec;
        let v = s.striker.velocity;
        if !(v.is_finite() && v > 0.0) {
            return Err(self.invalid(
                "striker.velocity",
                fmt_f64(v),
                "must be a finite speed > 0 (m/s)",
            ));
        }
        let w = &s.wall;
        if let Some(m) = &w.material {
            self.material_index("wall.material", m)?;
            if w.youngs_modulus.is_some() || w.poisson_ratio.is_some() {
                return Err(self.invalid(
                    "wall.material",
                    format!("\"{m}\""),
                    "give either `material` or `youngs_modulus`/`poisson_ratio`, not both",
                ));
            }
        }
        if let Some(e) = w.youngs_modulus {
            self.check_positive("wall.youngs_modulus", e)?;
        }
        if let Some(nu) = w.poisson_ratio {
            self.check_poisson("wall.poisson_ratio", nu)?;
        }
        for (name, value) in [
            ("wall.alpha", w.alpha),
            ("wall.gamma", w.gamma),
            ("wall.ratio", w.ratio),
        ] {
            if let Some(a) = value {
                if !(a.is_finite() && a >= 0.0) {
                    return Err(self.invalid(name, fmt_f64(a), "must be a finite number >= 0"));
                }
            }
        }
        if let Some(t) = w.tau {
            self.check_positive("wall.tau", t)?;
        }
        Ok(())
    }

    /// Every contact's law parameters, resolved now.
    fn validate_contacts(&self) -> Result<(), SetupError> {
        let s = &self.spec;
        let w = &s.wall;
        // Every contact's pair must have the law's parameter: resolve them now.
        let law = s.contact.law;
        let param = law.parameter();
        let beads = self.beads()?;
        for k in 0..beads.len() - 1 {
            let (a, b) = (beads[k].material, beads[k + 1].material);
            let second = law.second_parameter().is_some() && self.pair_ratio(a, b).is_none();
            if self.pair_damping(a, b).is_none() || second {
                let param = if self.pair_damping(a, b).is_some() {
                    law.second_parameter().unwrap_or(param)
                } else {
                    param
                };
                return Err(self.invalid(
                    "damping",
                    format!(
                        "[\"{}\", \"{}\"]",
                        s.materials[a].name, s.materials[b].name
                    ),
                    &format!(
                        "no {param} is given for this material pair (beads {} and {} touch; contact law `{law}`); add it to a [[damping]] entry",
                        k + 1,
                        k + 2
                    ),
                ));
            }
        }
        let last = beads[beads.len() - 1].material;
        let second = law.second_parameter().is_some() && self.wall_ratio(last).is_none();
        if w.present && (self.wall_damping(last).is_none() || second) {
            let param = if self.wall_damping(last).is_some() {
                law.second_parameter().unwrap_or(param)
            } else {
                param
            };
            return Err(self.invalid(
                format!("wall.{param}"),
                "(absent)",
                &format!(
                    "bead {} is `{}` and no {param} is given for that material with itself; set wall.{param}",
                    beads.len(),
                    s.materials[last].name
                ),
            ));
        }
        Ok(())
    }

    /// The `[speed_dependence]` table.
    fn validate_speed_dependence(&self) -> Result<(), SetupError> {
        let s = &self.spec;
        if let Some(sd) = &s.speed_dependence {
            self.check_positive("speed_dependence.reference_speed", sd.reference_speed)?;
            for (field, &b) in &sd.exponents {
                let key = format!("speed_dependence.exponents.\"{field}\"");
                if !(b.is_finite() && b.abs() <= MAX_SPEED_EXPONENT) {
                    return Err(self.invalid(
                        key,
                        fmt_f64(b),
                        &format!("must be a finite number within +-{MAX_SPEED_EXPONENT}"),
                    ));
                }
                let parts: Vec<&str> = field.split('.').collect();
                let allowed = matches!(
                    parts.as_slice(),
                    ["material", _, "youngs_modulus"]
                        | ["damping", _, _, "alpha" | "gamma" | "ratio" | "tau"]
                        | ["wall", "alpha" | "gamma" | "ratio" | "tau"]
                );
                if !allowed {
                    return Err(self.invalid(
                        key,
                        format!("\"{field}\""),
                        "only a material's youngs_modulus and a damping parameter may depend on the speed",
                    ));
                }
                let mut copy = s.clone();
                match resolve(s, field).map(|path| slot(&mut copy, &path)) {
                    Ok(Some(Slot::Required(_))) | Ok(Some(Slot::Optional(Some(_)))) => {}
                    Ok(Some(Slot::Optional(None)) | None) => {
                        return Err(self.invalid(
                            key,
                            format!("\"{field}\""),
                            "the field is not set in this setup",
                        ))
                    }
                    Err(reason) => return Err(self.invalid(key, format!("\"{field}\""), &reason)),
                }
            }
        }
        Ok(())
    }

    /// The simulation settings, the observables and the sensor bead.
    fn validate_simulation(&self) -> Result<(), SetupError> {
        let s = &self.spec;
        let c = &s.chain;
        let law = s.contact.law;
        s.simulation.validate().map_err(|(key, value, reason)| {
            self.invalid(format!("simulation.{key}"), value, &reason)
        })?;
        use crate::integrate::IntegratorKind as K;
        for (key, kind) in [
            ("simulation.integrator", s.simulation.integrator),
            (
                "simulation.forward_integrator",
                s.simulation.forward_integrator,
            ),
        ] {
            // `auto` resolves to dop853 wherever rkn64 does not apply.
            if law.has_internal_state() && !matches!(kind, K::Dop853 | K::Dopri5 | K::Auto) {
                return Err(self.invalid(
                    key,
                    format!("\"{}\"", kind.name()),
                    &format!(
                        "the `{law}` contact law carries an internal variable per contact, which only dop853 and dopri5 integrate"
                    ),
                ));
            }
            if kind == K::Rkn64 && (law.has_internal_state() || s.simulation.clip_tensile) {
                return Err(self.invalid(
                    key,
                    "\"rkn64\"".to_string(),
                    &format!(
                        "rkn64 integrates the momentum form of an unclipped Tsuji or Kuwabara-Kono law; the `{law}` law{} has none (use dop853)",
                        if s.simulation.clip_tensile { " with clip_tensile" } else { "" }
                    ),
                ));
            }
        }
        s.observables
            .validate(c.beads)
            .map_err(|(key, value, reason)| {
                self.invalid(format!("observables.{key}"), value, &reason)
            })?;
        if !(1..=c.beads).contains(&s.sensor.bead) {
            return Err(self.invalid(
                "sensor.bead",
                s.sensor.bead.to_string(),
                &format!("must name a bead of the chain, 1 to {}", c.beads),
            ));
        }
        Ok(())
    }

    /// Resolved material and radius of every bead.
    pub fn beads(&self) -> Result<Vec<BeadProps>, SetupError> {
        let c = &self.spec.chain;
        let default = self.material_index("chain.material", &c.material)?;
        let mut beads = vec![
            BeadProps {
                material: default,
                radius: c.radius
            };
            c.beads
        ];
        for (i, b) in c.beads_override.iter().enumerate() {
            let bead = beads.get_mut(b.index.wrapping_sub(1)).ok_or_else(|| {
                self.invalid(
                    format!("chain.bead[{}].index", i + 1),
                    b.index,
                    "out of range",
                )
            })?;
            if let Some(m) = &b.material {
                bead.material =
                    self.material_index(format!("chain.bead[{}].material", i + 1), m)?;
            }
            if let Some(r) = b.radius {
                bead.radius = r;
            }
        }
        Ok(beads)
    }

    /// The `[[damping]]` entry of a material pair (by material index), if given.
    fn pair_entry(&self, a: usize, b: usize) -> Option<&Damping> {
        let (na, nb) = (&self.spec.materials[a].name, &self.spec.materials[b].name);
        self.spec
            .dampings
            .iter()
            .find(|d| same_pair(&d.pair, &[na.clone(), nb.clone()]))
    }

    /// The Tsuji alpha of a material pair (by material index), if given.
    pub fn pair_alpha(&self, a: usize, b: usize) -> Option<f64> {
        self.pair_entry(a, b).and_then(|d| d.alpha)
    }

    /// The contact law's damping parameter ([`ContactLawKind::parameter`]) of a material
    /// pair (by material index), if given.
    pub fn pair_damping(&self, a: usize, b: usize) -> Option<f64> {
        self.pair_entry(a, b)
            .and_then(|d| d.parameter(self.spec.contact.law))
    }

    /// The standard linear solid's `ratio` of a material pair (by material index), if
    /// given.
    pub fn pair_ratio(&self, a: usize, b: usize) -> Option<f64> {
        self.pair_entry(a, b).and_then(|d| d.ratio)
    }

    /// The standard linear solid's `ratio` of the bead-wall contact: the wall's own, else
    /// bead N's material with itself.
    pub fn wall_ratio(&self, last: usize) -> Option<f64> {
        self.spec.wall.ratio.or_else(|| self.pair_ratio(last, last))
    }

    /// The contact law's damping parameter of the bead-wall contact when bead N is of
    /// material `last`: the wall's own, else that material's with itself (docs/model.md).
    pub fn wall_damping(&self, last: usize) -> Option<f64> {
        self.spec
            .wall
            .parameter(self.spec.contact.law)
            .or_else(|| self.pair_damping(last, last))
    }

    /// The setup as struck at its own striker speed `V`: each field of
    /// `[speed_dependence]` multiplied by `(V / V_ref)^b` and the table removed (module
    /// docs). Without the table, the setup itself.
    pub fn at_strike_speed(&self) -> std::borrow::Cow<'_, Setup> {
        let Some(sd) = &self.spec.speed_dependence else {
            return std::borrow::Cow::Borrowed(self);
        };
        let ratio = self.spec.striker.velocity / sd.reference_speed;
        let mut spec = self.spec.clone();
        spec.speed_dependence = None;
        for (field, &b) in &sd.exponents {
            let factor = ratio.powf(b);
            // validate() checked that every field resolves and is set.
            let Ok(path) = resolve(&spec, field) else {
                continue;
            };
            match slot(&mut spec, &path) {
                Some(Slot::Required(x)) => *x *= factor,
                Some(Slot::Optional(Some(x))) => *x *= factor,
                _ => {}
            }
        }
        std::borrow::Cow::Owned(Setup {
            spec,
            path: self.path.clone(),
        })
    }

    /// Whether the setup has a `[speed_dependence]` table.
    pub fn is_speed_dependent(&self) -> bool {
        self.spec.speed_dependence.is_some()
    }

    /// The contact law.
    pub fn contact_law(&self) -> crate::contact::ContactLaw {
        crate::contact::ContactLaw {
            clip_tensile: self.spec.simulation.clip_tensile,
            kind: self.spec.contact.law,
        }
    }

    /// The wall's Young's modulus and Poisson ratio.
    pub fn wall_elastic(&self) -> (f64, f64) {
        let w = &self.spec.wall;
        if let Some(name) = &w.material {
            if let Some(m) = self.spec.materials.iter().find(|m| &m.name == name) {
                return (m.youngs_modulus, m.poisson_ratio);
            }
        }
        (
            w.youngs_modulus.unwrap_or(DEFAULT_WALL_YOUNGS_MODULUS),
            w.poisson_ratio.unwrap_or(DEFAULT_WALL_POISSON_RATIO),
        )
    }

    fn unknown(&self, target: &str, reason: &str) -> SetupError {
        SetupError::UnknownTarget {
            path: self.path.clone(),
            target: target.to_string(),
            reason: reason.to_string(),
        }
    }

    /// Reads a numeric field by dotted path (see the module docs for the paths).
    pub fn get(&self, target: &str) -> Result<f64, SetupError> {
        let path = resolve(&self.spec, target).map_err(|r| self.unknown(target, &r))?;
        let mut copy = self.spec.clone();
        let value = match slot(&mut copy, &path) {
            Some(Slot::Required(x)) => Some(*x),
            Some(Slot::Optional(x)) => *x,
            None => None,
        };
        value.ok_or_else(|| self.unknown(target, "the field is not set in this setup"))
    }

    /// Resolves a dotted path (module docs) to its field once, for
    /// [`Setup::with_fields`]; the field must be set in this setup, as for [`Setup::get`].
    pub fn field(&self, target: &str) -> Result<Field, SetupError> {
        self.get(target)?;
        self.field_to_set(target)
    }

    /// Resolves a dotted path to its field, set or not (what [`Setup::set`] may write: an
    /// optional field such as a damping `tau` need not be set yet).
    pub fn field_to_set(&self, target: &str) -> Result<Field, SetupError> {
        let path = resolve(&self.spec, target).map_err(|r| self.unknown(target, &r))?;
        Ok(Field(path))
    }

    /// Sets a numeric field by dotted path and re-validates; on error the setup is unchanged.
    pub fn set(&mut self, target: &str, value: f64) -> Result<(), SetupError> {
        *self = self.with_fields(&[self.field_to_set(target)?], &[value])?;
        Ok(())
    }

    /// This setup with each of `fields` (resolved from it by [`Setup::field`]) set to its
    /// value in `values`, in order, and validated once; nothing is parsed or searched.
    ///
    /// # Errors
    /// The setup's refusal of a value (the same as [`Setup::set`]'s).
    pub fn with_fields(&self, fields: &[Field], values: &[f64]) -> Result<Setup, SetupError> {
        let mut spec = self.spec.clone();
        for (field, &value) in fields.iter().zip(values) {
            match slot(&mut spec, &field.0) {
                Some(Slot::Required(x)) => *x = value,
                Some(Slot::Optional(x)) => *x = Some(value),
                None => {
                    return Err(self.unknown(
                        &format!("{:?}", field.0),
                        "the field was resolved from another setup",
                    ))
                }
            }
        }
        let candidate = Setup {
            spec,
            path: self.path.clone(),
        };
        candidate.validate()?;
        Ok(candidate)
    }

    /// Checks that a target path resolves to a numeric field of this setup.
    pub fn check_target(&self, target: &str) -> Result<(), SetupError> {
        self.get(target).map(|_| ())
    }
}

fn same_pair(p: &[String; 2], q: &[String; 2]) -> bool {
    (p[0] == q[0] && p[1] == q[1]) || (p[0] == q[1] && p[1] == q[0])
}

/// A mutable view of one numeric field of a spec.
enum Slot<'a> {
    Required(&'a mut f64),
    Optional(&'a mut Option<f64>),
}

/// A parameter target resolved once to the field it names ([`Setup::field`]): which
/// material, damping entry, bead override or exponent, found by name when a study is
/// loaded, so that an evaluation writes its value without parsing the path or searching.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Field(FieldPath);

/// Where a [`Field`] lies in the spec (indices into its lists).
#[derive(Debug, Clone, PartialEq, Eq)]
enum FieldPath {
    MaterialDensity(usize),
    MaterialYoungs(usize),
    MaterialPoisson(usize),
    DampingAlpha(usize),
    DampingGamma(usize),
    DampingRatio(usize),
    DampingTau(usize),
    ChainRadius,
    Precompression,
    BeadRadius(usize),
    DisplacementScale,
    StrikerVelocity,
    WallYoungs,
    WallPoisson,
    WallAlpha,
    WallGamma,
    WallRatio,
    WallTau,
    ReferenceSpeed,
    SpeedExponent(String),
}

/// Resolves a dotted path to the field it names (module docs for the paths).
fn resolve(spec: &SetupSpec, target: &str) -> Result<FieldPath, String> {
    use FieldPath as F;
    let parts: Vec<&str> = target.split('.').collect();
    let path = match parts.as_slice() {
        ["material", name, field] => {
            let m = spec
                .materials
                .iter()
                .position(|m| m.name == *name)
                .ok_or_else(|| format!("no material named `{name}`"))?;
            match *field {
                "density" => F::MaterialDensity(m),
                "youngs_modulus" => F::MaterialYoungs(m),
                "poisson_ratio" => F::MaterialPoisson(m),
                other => return Err(format!("materials have no numeric field `{other}`")),
            }
        }
        ["damping", a, b, field @ ("alpha" | "gamma" | "ratio" | "tau")] => {
            let pair = [a.to_string(), b.to_string()];
            let d = spec
                .dampings
                .iter()
                .position(|d| same_pair(&d.pair, &pair))
                .ok_or_else(|| format!("no [[damping]] entry for the pair ({a}, {b})"))?;
            match *field {
                "alpha" => F::DampingAlpha(d),
                "gamma" => F::DampingGamma(d),
                "ratio" => F::DampingRatio(d),
                _ => F::DampingTau(d),
            }
        }
        ["chain", "radius"] => F::ChainRadius,
        ["chain", "precompression"] => F::Precompression,
        ["chain", "bead", idx, "radius"] => {
            let i: usize = idx
                .parse()
                .map_err(|_| format!("`{idx}` is not a bead index"))?;
            let b = spec
                .chain
                .beads_override
                .iter()
                .position(|b| b.index == i)
                .ok_or_else(|| format!("bead {i} has no [[chain.bead]] override"))?;
            F::BeadRadius(b)
        }
        ["observables", "displacement_scale"] => F::DisplacementScale,
        ["striker", "velocity"] => F::StrikerVelocity,
        ["wall", "youngs_modulus"] => F::WallYoungs,
        ["wall", "poisson_ratio"] => F::WallPoisson,
        ["wall", "alpha"] => F::WallAlpha,
        ["wall", "gamma"] => F::WallGamma,
        ["wall", "ratio"] => F::WallRatio,
        ["wall", "tau"] => F::WallTau,
        ["speed_dependence", "reference_speed"] => {
            spec.speed_dependence
                .as_ref()
                .ok_or("the setup has no [speed_dependence] table")?;
            F::ReferenceSpeed
        }
        ["speed_exponent", rest @ ..] if !rest.is_empty() => {
            let field = rest.join(".");
            let sd = spec
                .speed_dependence
                .as_ref()
                .ok_or("the setup has no [speed_dependence] table")?;
            if !sd.exponents.contains_key(&field) {
                return Err(format!(
                    "`{field}` is not listed in [speed_dependence] exponents"
                ));
            }
            F::SpeedExponent(field)
        }
        _ => return Err("unknown path".to_string()),
    };
    Ok(path)
}

/// The field at `path` of `spec` (resolved from the same spec's lists, whose lengths and
/// names an evaluation does not change; `None` if they did).
fn slot<'a>(spec: &'a mut SetupSpec, path: &FieldPath) -> Option<Slot<'a>> {
    use FieldPath as F;
    Some(match path {
        F::MaterialDensity(m) => Slot::Required(&mut spec.materials.get_mut(*m)?.density),
        F::MaterialYoungs(m) => Slot::Required(&mut spec.materials.get_mut(*m)?.youngs_modulus),
        F::MaterialPoisson(m) => Slot::Required(&mut spec.materials.get_mut(*m)?.poisson_ratio),
        F::DampingAlpha(d) => Slot::Optional(&mut spec.dampings.get_mut(*d)?.alpha),
        F::DampingGamma(d) => Slot::Optional(&mut spec.dampings.get_mut(*d)?.gamma),
        F::DampingRatio(d) => Slot::Optional(&mut spec.dampings.get_mut(*d)?.ratio),
        F::DampingTau(d) => Slot::Optional(&mut spec.dampings.get_mut(*d)?.tau),
        F::ChainRadius => Slot::Required(&mut spec.chain.radius),
        F::Precompression => Slot::Required(&mut spec.chain.precompression),
        F::BeadRadius(b) => Slot::Optional(&mut spec.chain.beads_override.get_mut(*b)?.radius),
        F::DisplacementScale => Slot::Required(&mut spec.observables.displacement_scale),
        F::StrikerVelocity => Slot::Required(&mut spec.striker.velocity),
        F::WallYoungs => Slot::Optional(&mut spec.wall.youngs_modulus),
        F::WallPoisson => Slot::Optional(&mut spec.wall.poisson_ratio),
        F::WallAlpha => Slot::Optional(&mut spec.wall.alpha),
        F::WallGamma => Slot::Optional(&mut spec.wall.gamma),
        F::WallRatio => Slot::Optional(&mut spec.wall.ratio),
        F::WallTau => Slot::Optional(&mut spec.wall.tau),
        F::ReferenceSpeed => Slot::Required(&mut spec.speed_dependence.as_mut()?.reference_speed),
        F::SpeedExponent(key) => {
            Slot::Required(spec.speed_dependence.as_mut()?.exponents.get_mut(key)?)
        }
    })
}
