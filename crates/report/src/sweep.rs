//! The impurity-size sweep: transient breathers at an impurity of varying radius and
//! material (the seed paper's Fig. 11; docs/model.md, "Observables").
//!
//! For every impurity material and every radius `r = f R` of the sweep (`R` the host
//! radius, `chain.radius` of the setup; the paper's default is `f = 1/40, 2/40, ..., 1`),
//! [`run_sweep`] replaces bead `i` (default 23) of the setup by that impurity, simulates
//! the impact, and records:
//!
//! - the impurity displacement `u_i(t)` (Fig. 11a-b) and its peak during the breather
//!   and the time of that peak (largest sample refined by a parabola,
//!   [`observe::peak_parabolic`], as for every other peak displacement in beadfit; see
//!   [`SweepRow::peak_displacement_m`] for the window);
//! - the **localized energy** `E_loc(t)` (Fig. 11c-d; Fig. 10a for `r = R`): the kinetic
//!   energy of beads `i-1, i, i+1` plus the elastic (Hertz) potential energy of every
//!   contact touching them, i.e. contacts `i-2, i-1, i, i+1` (1-based; contact `k` joins
//!   beads `k` and `k+1`). The outer two contacts are shared with beads `i-2` and `i+2`;
//!   their whole potential is counted (a contact's energy cannot be split between its two
//!   beads without a further convention, and counting it keeps `E_loc` the energy "of the
//!   impurity, its two neighbours and their contacts", docs/model.md). Damping stores no energy,
//!   so `E_loc` is conservative bookkeeping: `0 <= E_loc <= K + P <= E0`;
//! - its peak and time of peak, and the **breather lifetime** (the paper's "diffusion
//!   time"), see [`breather_lifetime`].
//!
//! The points are independent and run in parallel with rayon; results are collected in
//! sweep order, so they are bit-identical for any number of threads.
//!
//! [`write_sweep_dir`] writes `sweep.csv`, `sweep.json` and SVG figures into a folder,
//! atomically ([`AtomicDir`]).
//!
//! ```no_run
//! use beadfit_model::setup::Setup;
//! use beadfit_report::sweep::{run_sweep, write_sweep_dir, SweepSettings};
//! let setup = Setup::from_path("data/setups/steel_ptfe_impurity.toml")?;
//! let result = run_sweep(&setup, &SweepSettings::default())?;
//! write_sweep_dir("sweep-out".as_ref(), &result)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::figure::{self, Axis, FigureError, LineSeries, LineStyle, SweepSeries, Unit};
use beadfit_core::observe::{self, Series};
use beadfit_core::output::{fmt_f64, write_file_atomic, write_json_atomic, AtomicDir, OutputError};
use beadfit_model::chain::Chain;
use beadfit_model::contact::hertz_potential;
use beadfit_model::integrate::{MechanicalSystem, Problem};
use beadfit_model::setup::{BeadOverride, Damping, Setup, SetupError};
use beadfit_model::simulate::{run_integrator, SimulationError, SimulationSettings};

/// Localized energy of one state (module docs): the kinetic energy of `beads` plus the
/// Hertz energy of `contacts` (0-based indices).
pub fn localized_energy_of(
    chain: &Chain,
    u: &[f64],
    v: &[f64],
    beads: &[usize],
    contacts: &[usize],
) -> f64 {
    let kinetic: f64 = beads
        .iter()
        .map(|&j| 0.5 * chain.mass[j] * v[j] * v[j])
        .sum();
    let potential: f64 = contacts
        .iter()
        .map(|&k| hertz_potential(chain.overlap(u, k), chain.hertz[k]))
        .sum();
    kinetic + potential
}

/// Default impurity bead (1-based): the paper's n = 23.
pub const DEFAULT_IMPURITY_INDEX: usize = 23;
/// Default number of radii: R/40 to R in steps of R/40 (paper, Fig. 11).
pub const DEFAULT_RADIUS_STEPS: usize = 40;
/// Default simulated time, s: 3 ms covers the paper's Fig. 11 time axis.
pub const DEFAULT_DURATION: f64 = 3.0e-3;
/// Default output interval, s.
pub const DEFAULT_OUTPUT_INTERVAL: f64 = 1.0e-6;
/// Default breather-lifetime threshold, as a fraction of the peak localized energy: `1/e`
/// (see [`breather_lifetime`] for the definition and the reasons).
pub const DEFAULT_LIFETIME_FRACTION: f64 = 1.0 / std::f64::consts::E;
/// Default number of radii drawn per material in the time-series figures.
pub const DEFAULT_FIGURE_RADII: usize = 8;

/// Settings of an impurity-size sweep. Every field has a default (`serde(default)`), so a
/// settings file names only what it changes; unknown keys are refused.
///
/// ```
/// let s: beadfit_report::sweep::SweepSettings = toml::from_str("duration = 1.5e-3").unwrap();
/// assert_eq!(s.radius_fractions.len(), 40);
/// assert_eq!(s.impurity_index, 23);
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SweepSettings {
    /// The impurity bead, 1-based, in `3..=N-1` (it needs two neighbours and the contacts
    /// `i-2..=i+1`). Default 23 (the paper's n = 23).
    pub impurity_index: usize,
    /// Impurity radii as fractions of the host radius R (`chain.radius`), each > 0.
    /// Default `1/40, 2/40, ..., 40/40` (paper, Fig. 11: R/40 to R in steps of R/40).
    pub radius_fractions: Vec<f64>,
    /// Impurity materials (names of `[[material]]` entries of the setup). Default
    /// `["ptfe", "chrome_steel"]` (Fig. 11a,c and 11b,d).
    pub materials: Vec<String>,
    /// Tsuji alpha of host-host contacts. Default `None`: the setup's `[[damping]]` entry
    /// for the host material with itself (steel-steel 0.01 in the paper). When given, it
    /// replaces that entry everywhere it applies, including the wall contact if
    /// `wall.alpha` is unset and bead N is of the host material.
    pub host_alpha: Option<f64>,
    /// Tsuji alpha of the host-impurity interface, per impurity material. A material
    /// without an entry takes the setup's `[[damping]]` entry for (host, material)
    /// (steel-PTFE 0.118 in the paper); none there is an error, never a silent default.
    /// For an impurity of the host material the interface *is* a host-host contact: an
    /// entry here must then equal the host alpha.
    pub interface_alpha: BTreeMap<String, f64>,
    /// Simulated time, s (replaces the setup's `simulation.duration`). Default 3e-3.
    pub duration: f64,
    /// Output interval, s (replaces the setup's `simulation.output_interval`). Default
    /// 1e-6.
    pub output_interval: f64,
    /// Breather-lifetime threshold as a fraction of the peak localized energy, in (0, 1).
    /// Default `1/e` (see [`breather_lifetime`]).
    pub lifetime_fraction: f64,
    /// How many radii per material the time-series figures show (spread evenly over the
    /// sweep, smallest and largest included), >= 1. Default 8.
    pub figure_radii: usize,
}

impl Default for SweepSettings {
    fn default() -> Self {
        SweepSettings {
            impurity_index: DEFAULT_IMPURITY_INDEX,
            radius_fractions: even_fractions(DEFAULT_RADIUS_STEPS),
            materials: vec!["ptfe".to_string(), "chrome_steel".to_string()],
            host_alpha: None,
            interface_alpha: BTreeMap::new(),
            duration: DEFAULT_DURATION,
            output_interval: DEFAULT_OUTPUT_INTERVAL,
            lifetime_fraction: DEFAULT_LIFETIME_FRACTION,
            figure_radii: DEFAULT_FIGURE_RADII,
        }
    }
}

/// `1/n, 2/n, ..., n/n` (empty for `n = 0`).
fn even_fractions(n: usize) -> Vec<f64> {
    (1..=n).map(|k| k as f64 / n as f64).collect()
}

impl SweepSettings {
    /// The same settings with `n` radii `R/n, 2R/n, ..., R` (the CLI's `--points N`).
    /// `n = 0` gives an empty list, which [`run_sweep`] refuses.
    pub fn with_points(mut self, n: usize) -> Self {
        self.radius_fractions = even_fractions(n);
        self
    }

    /// Parses settings TOML; `path` is used in messages.
    pub fn from_toml_str(text: &str, path: impl AsRef<Path>) -> Result<Self, SweepError> {
        toml::from_str(text).map_err(|e| SweepError::SettingsFile {
            path: path.as_ref().to_path_buf(),
            message: e.to_string().trim_end().to_string(),
        })
    }

    /// Reads a settings file (TOML).
    pub fn from_path(path: impl AsRef<Path>) -> Result<Self, SweepError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| SweepError::SettingsFile {
            path: path.to_path_buf(),
            message: format!("cannot read settings file: {e}"),
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Checks the settings against a setup: ranges, known materials, the simulation
    /// grid. Called by [`run_sweep`].
    pub fn validate(&self, setup: &Setup) -> Result<(), SweepError> {
        let bad = |key: &str, value: String, reason: String| SweepError::Settings {
            key: key.to_string(),
            value,
            reason,
        };
        let n = setup.n_beads();
        if n < 4 || self.impurity_index < 3 || self.impurity_index > n - 1 {
            return Err(bad(
                "impurity_index",
                self.impurity_index.to_string(),
                format!(
                    "must lie in 3..={} (two neighbours and contacts i-2..=i+1 in a chain of {n} beads)",
                    n.saturating_sub(1)
                ),
            ));
        }
        if self.radius_fractions.is_empty() {
            return Err(bad(
                "radius_fractions",
                "[]".into(),
                "at least one radius is required".into(),
            ));
        }
        for (k, &f) in self.radius_fractions.iter().enumerate() {
            if !(f.is_finite() && f > 0.0) {
                return Err(bad(
                    &format!("radius_fractions[{}]", k + 1),
                    fmt_f64(f),
                    "must be a finite fraction > 0 of the host radius".into(),
                ));
            }
        }
        if self.materials.is_empty() {
            return Err(bad(
                "materials",
                "[]".into(),
                "at least one impurity material is required".into(),
            ));
        }
        let known = &setup.spec().materials;
        for (k, m) in self.materials.iter().enumerate() {
            let key = format!("materials[{}]", k + 1);
            if !known.iter().any(|x| &x.name == m) {
                return Err(bad(
                    &key,
                    format!("\"{m}\""),
                    format!(
                        "no [[material]] of that name in setup {} (it has {})",
                        setup.path().display(),
                        known
                            .iter()
                            .map(|x| format!("\"{}\"", x.name))
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                ));
            }
            if self.materials[..k].contains(m) {
                return Err(bad(&key, format!("\"{m}\""), "listed twice".into()));
            }
        }
        for (m, &a) in &self.interface_alpha {
            if !self.materials.contains(m) {
                return Err(bad(
                    &format!("interface_alpha.{m}"),
                    fmt_f64(a),
                    "this material is not swept (not in `materials`)".into(),
                ));
            }
            if !(a.is_finite() && a >= 0.0) {
                return Err(bad(
                    &format!("interface_alpha.{m}"),
                    fmt_f64(a),
                    "must be a finite number >= 0".into(),
                ));
            }
        }
        if let Some(a) = self.host_alpha {
            if !(a.is_finite() && a >= 0.0) {
                return Err(bad(
                    "host_alpha",
                    fmt_f64(a),
                    "must be a finite number >= 0".into(),
                ));
            }
        }
        if !(self.lifetime_fraction > 0.0 && self.lifetime_fraction < 1.0) {
            return Err(bad(
                "lifetime_fraction",
                fmt_f64(self.lifetime_fraction),
                "must lie in (0, 1)".into(),
            ));
        }
        if self.figure_radii == 0 {
            return Err(bad("figure_radii", "0".into(), "must be >= 1".into()));
        }
        self.simulation(setup)
            .validate()
            .map_err(|(key, value, reason)| bad(&key, value, reason))
    }

    /// The setup's simulation settings with this sweep's duration and output interval.
    pub fn simulation(&self, setup: &Setup) -> SimulationSettings {
        SimulationSettings {
            duration: self.duration,
            output_interval: self.output_interval,
            ..setup.spec().simulation
        }
    }
}

/// A refused or failed sweep. Numerical outcomes of a point (a breather that outlives
/// the simulation, no energy reaching the impurity) are not errors: see
/// [`LifetimeStatus`].
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// A sweep setting is not allowed.
    #[error("sweep setting `{key}` = {value}: {reason}")]
    Settings {
        /// The setting, e.g. `materials[2]`.
        key: String,
        /// The bad value as written.
        value: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The settings file cannot be read or parsed (syntax, unknown key, wrong type).
    #[error("{path}: {message}", path = .path.display())]
    SettingsFile {
        /// The file.
        path: PathBuf,
        /// What went wrong (the parser's message names the key and the line).
        message: String,
    },
    /// A material pair the sweep needs has no alpha in the setup or the settings.
    #[error(
        "{setup}: no alpha for the pair [\"{a}\", \"{b}\"]; add a [[damping]] entry or set it in the sweep settings",
        setup = .setup.display()
    )]
    MissingAlpha {
        /// The setup file.
        setup: PathBuf,
        /// First material of the pair.
        a: String,
        /// Second material of the pair.
        b: String,
    },
    /// The setup of one sweep point is refused.
    #[error("sweep point: impurity `{material}` of radius {radius_m:e} m at bead {index}")]
    Setup {
        /// Impurity material.
        material: String,
        /// Impurity radius, m.
        radius_m: f64,
        /// Impurity bead (1-based).
        index: usize,
        /// Why.
        #[source]
        source: Box<SetupError>,
    },
    /// The simulation of one sweep point failed.
    #[error("sweep point: simulating impurity `{material}` of radius {radius_m:e} m")]
    Simulation {
        /// Impurity material.
        material: String,
        /// Impurity radius, m.
        radius_m: f64,
        /// Why.
        #[source]
        source: SimulationError,
    },
    /// An output file could not be written.
    #[error(transparent)]
    Output(#[from] OutputError),
    /// A figure could not be written.
    #[error(transparent)]
    Figure(#[from] FigureError),
}

/// How a breather lifetime was measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LifetimeStatus {
    /// `E_loc` rose above and finally fell below the threshold within the simulation.
    Complete,
    /// `E_loc` was still above the threshold at the end of the simulation: the lifetime
    /// is a lower bound (simulate longer).
    Censored,
    /// `E_loc` stayed at zero (the wave never reached the impurity): lifetime 0.
    NoEnergy,
}

impl LifetimeStatus {
    /// The status as written in `sweep.csv`.
    pub fn as_str(&self) -> &'static str {
        match self {
            LifetimeStatus::Complete => "complete",
            LifetimeStatus::Censored => "censored",
            LifetimeStatus::NoEnergy => "no_energy",
        }
    }
}

/// A breather lifetime: the span around the peak during which the localized energy stays
/// above a fraction of its peak (see [`breather_lifetime`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Lifetime {
    /// `end_s - start_s`, s.
    pub duration_s: f64,
    /// Upward crossing of the threshold that opens the window, s.
    pub start_s: f64,
    /// Downward crossing of the threshold that closes the window, s (the last sample time
    /// if censored).
    pub end_s: f64,
    /// How it was measured.
    pub status: LifetimeStatus,
}

/// The breather lifetime of a localized-energy series (the paper's "diffusion time",
/// Fig. 11c-d: 1.53 ms for the smallest PTFE impurity, 0.24 ms for the smallest
/// chrome-steel one).
///
/// The paper does not define it. Ours: with `h = fraction * E_max` (`E_max` the largest
/// sample), the lifetime is the length of the unbroken stretch of samples `>= h` that
/// contains the largest sample, from the upward crossing of `h` that opens it to the
/// downward crossing that closes it, both interpolated linearly between samples. The
/// default `fraction` is `1/e` ([`DEFAULT_LIFETIME_FRACTION`]).
///
/// Why the stretch around the peak, not "first rise to last fall": with a wall at the end
/// of the chain, the wall-reflected wave passes the impurity again (about 1.3 ms after the
/// first passage in the 47-bead steel chain) and lifts `E_loc` above half its peak a second
/// time; "last fall" would then measure the round trip to the wall, not the breather.
/// Why `1/e` rather than `1/2`: the PTFE breather's `E_loc` decays slowly and then drops
/// abruptly when the energy leaks out; for impurities near the full radius the slow decay
/// already crosses `1/2` before the drop, so the half-maximum lifetime jumps by 13 %
/// between r = 0.925 R and 0.95 R, while the `1/e` one follows the drop for every radius.
///
/// ```
/// use beadfit_core::observe::Series;
/// use beadfit_report::sweep::{breather_lifetime, LifetimeStatus};
/// // A triangle 0 -> 4 -> 0 on a unit grid, then a later, smaller return (a reflection):
/// // above 2 from t = 2 to t = 6; the return does not extend the lifetime.
/// let e = [0.0, 1.0, 2.0, 3.0, 4.0, 3.0, 2.0, 1.0, 0.0, 3.0, 0.0];
/// let life = breather_lifetime(Series { t0: 0.0, dt: 1.0, values: &e }, 0.5);
/// assert_eq!(life.status, LifetimeStatus::Complete);
/// assert!((life.duration_s - 4.0).abs() < 1e-12);
/// ```
pub fn breather_lifetime(s: Series, fraction: f64) -> Lifetime {
    lifetime_window(s, fraction).0
}

/// [`breather_lifetime`] and the index of the last sample of its window (the last sample
/// at or above the threshold).
fn lifetime_window(s: Series, fraction: f64) -> (Lifetime, usize) {
    let e = s.values;
    let time = |j: f64| s.t0 + j * s.dt;
    let mut peak: Option<(usize, f64)> = None;
    for (j, &x) in e.iter().enumerate() {
        if x.is_finite() && peak.is_none_or(|(_, m)| x > m) {
            peak = Some((j, x));
        }
    }
    let (p, e_max) = match peak {
        Some((p, m)) if m > 0.0 => (p, m),
        _ => {
            let none = Lifetime {
                duration_s: 0.0,
                start_s: s.t0,
                end_s: s.t0,
                status: LifetimeStatus::NoEnergy,
            };
            return (none, e.len().saturating_sub(1));
        }
    };
    let h = fraction * e_max;
    let mut a = p;
    while a > 0 && e[a - 1] >= h {
        a -= 1;
    }
    let mut b = p;
    while b + 1 < e.len() && e[b + 1] >= h {
        b += 1;
    }
    let start_s = if a == 0 {
        time(0.0)
    } else {
        let (lo, hi) = (e[a - 1], e[a]);
        time(a as f64 - 1.0 + (h - lo) / (hi - lo))
    };
    let (end_s, status) = if b + 1 >= e.len() {
        (time(b as f64), LifetimeStatus::Censored)
    } else {
        let (hi, lo) = (e[b], e[b + 1]);
        (
            time(b as f64 + (hi - h) / (hi - lo)),
            LifetimeStatus::Complete,
        )
    };
    let life = Lifetime {
        duration_s: end_s - start_s,
        start_s,
        end_s,
        status,
    };
    (life, b)
}

/// The summary of one sweep point: one row of `sweep.csv` and `sweep.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepRow {
    /// Impurity material.
    pub material: String,
    /// Impurity radius, m.
    pub radius_m: f64,
    /// Impurity radius / host radius R.
    pub radius_fraction: f64,
    /// Peak impurity displacement during the breather, m (Fig. 11a-b): the largest
    /// u_i(t) from t = 0 to the last sample of the lifetime window (refined by a parabola,
    /// [`observe::peak_parabolic`]). Later maxima are left out on purpose: after the pulse
    /// has passed, the beads creep on toward the wall until the wall reflection returns
    /// (about 1.8 ms in the 47-bead steel chain), and that creep, not the breather, would
    /// set the maximum for hard impurities. For a pulse that has passed without a
    /// displacement overshoot (the full-size steel "impurity") this is the displacement
    /// left behind by the pulse, about 42 um (the paper's "43 um").
    pub peak_displacement_m: f64,
    /// Time of [`SweepRow::peak_displacement_m`], s.
    pub time_of_peak_s: f64,
    /// Peak localized energy max E_loc(t), J (Fig. 11c-d; docs/model.md: about 0.025 J for
    /// the PTFE impurity of radius R).
    pub peak_localized_energy_j: f64,
    /// Breather lifetime, s ([`breather_lifetime`]).
    pub lifetime_s: f64,
    /// Time of the peak localized energy, s.
    pub time_of_peak_energy_s: f64,
    /// Start of the lifetime window, s.
    pub lifetime_start_s: f64,
    /// End of the lifetime window, s.
    pub lifetime_end_s: f64,
    /// Whether the lifetime is complete, censored by the simulation's end, or undefined.
    pub lifetime_status: LifetimeStatus,
    /// Tsuji alpha of the host-impurity contacts used.
    pub interface_alpha: f64,
    /// Initial energy E0 of the chain (1/2 m_1 V_s^2 without precompression), J.
    pub initial_energy_j: f64,
    /// Largest |K + P + D - W - E0| / E0 of the whole chain over the run (integrator check).
    pub max_relative_balance_error: f64,
}

/// One simulated sweep point: its summary and its time series.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepPoint {
    /// The summary.
    pub row: SweepRow,
    /// Output times, s.
    pub time: Vec<f64>,
    /// Impurity displacement u_i(t), m.
    pub displacement: Vec<f64>,
    /// Localized energy E_loc(t), J (see the module docs).
    pub localized_energy: Vec<f64>,
}

/// The Tsuji alpha of the host-impurity interface for one impurity material.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InterfaceAlpha {
    /// Impurity material.
    pub material: String,
    /// Alpha of the (host, material) pair.
    pub alpha: f64,
    /// `"settings"` or `"setup"`: where the value came from.
    pub source: &'static str,
}

/// A finished sweep: what was run and every point, in sweep order (material-major, then
/// radius in the order of [`SweepSettings::radius_fractions`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SweepResult {
    /// The settings as given.
    pub settings: SweepSettings,
    /// The simulation settings used (the setup's, with the sweep's duration and interval).
    pub simulation: SimulationSettings,
    /// Setup name.
    pub setup_name: String,
    /// Setup file.
    pub setup_path: PathBuf,
    /// Host material (`chain.material`).
    pub host_material: String,
    /// Host radius R (`chain.radius`), m.
    pub host_radius_m: f64,
    /// Host-host alpha used.
    pub host_alpha: f64,
    /// Interface alpha used per impurity material.
    pub interface_alpha: Vec<InterfaceAlpha>,
    /// Beads whose kinetic energy counts in E_loc (1-based).
    pub localized_beads: Vec<usize>,
    /// Contacts whose potential energy counts in E_loc (1-based).
    pub localized_contacts: Vec<usize>,
    /// The points.
    pub points: Vec<SweepPoint>,
    /// Wall-clock time of the sweep, s.
    pub wall_time_s: f64,
}

impl SweepResult {
    /// The points' summaries, in sweep order.
    pub fn rows(&self) -> impl Iterator<Item = &SweepRow> {
        self.points.iter().map(|p| &p.row)
    }

    /// The points of one impurity material, in sweep order.
    pub fn points_of<'a>(&'a self, material: &'a str) -> impl Iterator<Item = &'a SweepPoint> {
        self.points
            .iter()
            .filter(move |p| p.row.material == material)
    }
}

/// Everything resolved once before the points run.
struct Plan {
    host_material: String,
    host_radius: f64,
    host_alpha: f64,
    interface: Vec<InterfaceAlpha>,
    beads: Vec<usize>,
    contacts: Vec<usize>,
}

fn plan(setup: &Setup, settings: &SweepSettings) -> Result<Plan, SweepError> {
    settings.validate(setup)?;
    let spec = setup.spec();
    let host = spec.chain.material.clone();
    let missing = |a: &str, b: &str| SweepError::MissingAlpha {
        setup: setup.path().to_path_buf(),
        a: a.to_string(),
        b: b.to_string(),
    };
    let index_of = |name: &str| spec.materials.iter().position(|m| m.name == name);
    // validate() checked every material name; the host's is checked by Setup.
    let h = index_of(&host).ok_or_else(|| missing(&host, &host))?;
    let host_alpha = match settings.host_alpha {
        Some(a) => a,
        None => setup
            .pair_alpha(h, h)
            .ok_or_else(|| missing(&host, &host))?,
    };
    let mut interface = Vec::with_capacity(settings.materials.len());
    for m in &settings.materials {
        let given = settings.interface_alpha.get(m).copied();
        let (alpha, source) = if *m == host {
            if let Some(a) = given {
                if a.to_bits() != host_alpha.to_bits() {
                    return Err(SweepError::Settings {
                        key: format!("interface_alpha.{m}"),
                        value: fmt_f64(a),
                        reason: format!(
                            "`{m}` is the host material, so its interface is a host-host contact with alpha {}; give `host_alpha` instead",
                            fmt_f64(host_alpha)
                        ),
                    });
                }
            }
            let source = if settings.host_alpha.is_some() {
                "settings"
            } else {
                "setup"
            };
            (host_alpha, source)
        } else if let Some(a) = given {
            (a, "settings")
        } else {
            let i = index_of(m).ok_or_else(|| missing(&host, m))?;
            (
                setup.pair_alpha(h, i).ok_or_else(|| missing(&host, m))?,
                "setup",
            )
        };
        interface.push(InterfaceAlpha {
            material: m.clone(),
            alpha,
            source,
        });
    }
    let i = settings.impurity_index;
    Ok(Plan {
        host_material: host,
        host_radius: spec.chain.radius,
        host_alpha,
        interface,
        beads: vec![i - 1, i, i + 1],
        contacts: vec![i - 2, i - 1, i, i + 1],
    })
}

/// Sets (or adds) the alpha of a material pair in a spec's damping table.
fn set_pair_alpha(dampings: &mut Vec<Damping>, a: &str, b: &str, alpha: f64) {
    let same =
        |d: &Damping| (d.pair[0] == a && d.pair[1] == b) || (d.pair[0] == b && d.pair[1] == a);
    match dampings.iter_mut().find(|d| same(d)) {
        Some(d) => d.alpha = Some(alpha),
        None => dampings.push(Damping::tsuji(a, b, alpha)),
    }
}

fn point_setup(
    setup: &Setup,
    settings: &SweepSettings,
    plan: &Plan,
    material: &str,
    radius_fraction: f64,
) -> Result<Setup, SweepError> {
    let index = settings.impurity_index;
    let radius = radius_fraction * plan.host_radius;
    let mut spec = setup.spec().clone();
    // `Setup::set` changes numeric fields only, so the impurity's material is set here.
    let bead = BeadOverride {
        index,
        material: Some(material.to_string()),
        radius: Some(radius),
    };
    match spec
        .chain
        .beads_override
        .iter_mut()
        .find(|b| b.index == index)
    {
        Some(b) => *b = bead,
        None => spec.chain.beads_override.push(bead),
    }
    let host = &plan.host_material;
    set_pair_alpha(&mut spec.dampings, host, host, plan.host_alpha);
    if let Some(ia) = plan.interface.iter().find(|x| x.material == material) {
        if material != host {
            set_pair_alpha(&mut spec.dampings, host, material, ia.alpha);
        }
    }
    Setup::from_spec(spec, setup.path()).map_err(|e| SweepError::Setup {
        material: material.to_string(),
        radius_m: radius,
        index,
        source: Box::new(e),
    })
}

/// The setup of one sweep point: `setup` with bead [`SweepSettings::impurity_index`]
/// made of `material` with radius `radius_fraction * R`, and the host and interface
/// alphas of the settings applied.
pub fn impurity_setup(
    setup: &Setup,
    settings: &SweepSettings,
    material: &str,
    radius_fraction: f64,
) -> Result<Setup, SweepError> {
    let plan = plan(setup, settings)?;
    point_setup(setup, settings, &plan, material, radius_fraction)
}

fn run_point(
    setup: &Setup,
    settings: &SweepSettings,
    plan: &Plan,
    material: &str,
    radius_fraction: f64,
) -> Result<SweepPoint, SweepError> {
    let radius = radius_fraction * plan.host_radius;
    let point = point_setup(setup, settings, plan, material, radius_fraction)?;
    let chain = Chain::from_setup(&point).map_err(|e| SweepError::Setup {
        material: material.to_string(),
        radius_m: radius,
        index: settings.impurity_index,
        source: Box::new(e),
    })?;
    let sim = settings.simulation(&point);
    let u0 = chain.initial_displacement();
    let v0 = chain.initial_velocity();
    let z0 = chain.initial_internal();
    let problem = Problem {
        u0: &u0,
        v0: &v0,
        z0: &z0,
        t_end: sim.duration,
        interval: sim.output_interval,
    };
    let samples = problem.n_samples();
    let e0 = chain.initial_energy();
    let imp = settings.impurity_index - 1;
    let beads: Vec<usize> = plan.beads.iter().map(|b| b - 1).collect();
    let contacts: Vec<usize> = plan.contacts.iter().map(|k| k - 1).collect();
    let mut time = Vec::with_capacity(samples);
    let mut displacement = Vec::with_capacity(samples);
    let mut localized_energy = Vec::with_capacity(samples);
    let mut max_balance = 0.0f64;
    let mut observer = |t: f64, u: &[f64], v: &[f64], dissipated: f64| {
        time.push(t);
        displacement.push(u[imp] - u0[imp]);
        localized_energy.push(localized_energy_of(&chain, u, v, &beads, &contacts));
        let balance = chain.kinetic_energy(v) + chain.potential_energy(u) + dissipated
            - chain.external_work(u, &u0)
            - e0;
        max_balance = max_balance.max(balance.abs());
        ControlFlow::Continue(())
    };
    run_integrator(&chain, &sim, &problem, &mut observer).map_err(|e| SweepError::Simulation {
        material: material.to_string(),
        radius_m: radius,
        source: SimulationError::from(e),
    })?;
    let series = |values| Series {
        t0: 0.0,
        dt: sim.output_interval,
        values,
    };
    let (life, last) = lifetime_window(series(&localized_energy), settings.lifetime_fraction);
    // The breather's displacement peak: within the breather window only (see SweepRow).
    let window = &displacement[..(last + 1).min(displacement.len())];
    let (peak_u, t_u) = observe::peak_parabolic(series(window)).unwrap_or((0.0, 0.0));
    let (peak_e, t_e) = observe::peak_parabolic(series(&localized_energy)).unwrap_or((0.0, 0.0));
    let interface_alpha = if material == plan.host_material {
        plan.host_alpha
    } else {
        plan.interface
            .iter()
            .find(|x| x.material == material)
            .map_or(f64::NAN, |x| x.alpha)
    };
    Ok(SweepPoint {
        row: SweepRow {
            material: material.to_string(),
            radius_m: radius,
            radius_fraction,
            peak_displacement_m: peak_u,
            time_of_peak_s: t_u,
            peak_localized_energy_j: peak_e,
            lifetime_s: life.duration_s,
            time_of_peak_energy_s: t_e,
            lifetime_start_s: life.start_s,
            lifetime_end_s: life.end_s,
            lifetime_status: life.status,
            interface_alpha,
            initial_energy_j: e0,
            max_relative_balance_error: max_balance / e0,
        },
        time,
        displacement,
        localized_energy,
    })
}

/// Runs the impurity-size sweep (paper Fig. 11) on `setup`: every material of
/// `settings.materials` at every radius of `settings.radius_fractions`, in parallel
/// (rayon's current pool), results in sweep order and bit-identical for any thread
/// count.
///
/// # Errors
/// [`SweepError::Settings`] for settings the setup cannot take, [`SweepError::MissingAlpha`]
/// for a material pair without alpha, [`SweepError::Setup`] / [`SweepError::Simulation`]
/// naming the first point (in sweep order) that fails.
pub fn run_sweep(setup: &Setup, settings: &SweepSettings) -> Result<SweepResult, SweepError> {
    let start = Instant::now();
    let plan = plan(setup, settings)?;
    let tasks: Vec<(&str, f64)> = settings
        .materials
        .iter()
        .flat_map(|m| {
            settings
                .radius_fractions
                .iter()
                .map(move |&f| (m.as_str(), f))
        })
        .collect();
    // Collect every outcome in order, then take the first error, so that which error is
    // reported does not depend on scheduling.
    let outcomes: Vec<Result<SweepPoint, SweepError>> = tasks
        .par_iter()
        .map(|&(m, f)| run_point(setup, settings, &plan, m, f))
        .collect();
    let points = outcomes.into_iter().collect::<Result<Vec<_>, _>>()?;
    Ok(SweepResult {
        settings: settings.clone(),
        simulation: settings.simulation(setup),
        setup_name: setup.name().to_string(),
        setup_path: setup.path().to_path_buf(),
        host_material: plan.host_material,
        host_radius_m: plan.host_radius,
        host_alpha: plan.host_alpha,
        interface_alpha: plan.interface,
        localized_beads: plan.beads,
        localized_contacts: plan.contacts,
        points,
        wall_time_s: start.elapsed().as_secs_f64(),
    })
}

/// The header of `sweep.csv`.
pub const CSV_HEADER: [&str; 14] = [
    "material",
    "radius_m",
    "radius_fraction",
    "peak_displacement_m",
    "time_of_peak_s",
    "peak_localized_energy_j",
    "lifetime_s",
    "time_of_peak_energy_s",
    "lifetime_start_s",
    "lifetime_end_s",
    "lifetime_status",
    "interface_alpha",
    "initial_energy_j",
    "max_relative_balance_error",
];

/// `sweep.json`: what was run and the rows.
#[derive(Serialize)]
struct SweepReport<'a> {
    beadfit_version: &'static str,
    setup: &'a str,
    setup_path: &'a Path,
    settings: &'a SweepSettings,
    simulation: &'a SimulationSettings,
    host_material: &'a str,
    host_radius_m: f64,
    host_alpha: f64,
    interface_alpha: &'a [InterfaceAlpha],
    localized_energy: String,
    lifetime: String,
    wall_time_s: f64,
    rows: Vec<&'a SweepRow>,
}

fn csv_text(path: &Path, result: &SweepResult) -> Result<Vec<u8>, OutputError> {
    let csv_err = |source| OutputError::Csv {
        path: path.to_path_buf(),
        source,
    };
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(CSV_HEADER).map_err(csv_err)?;
    for r in result.rows() {
        w.write_record([
            r.material.clone(),
            fmt_f64(r.radius_m),
            fmt_f64(r.radius_fraction),
            fmt_f64(r.peak_displacement_m),
            fmt_f64(r.time_of_peak_s),
            fmt_f64(r.peak_localized_energy_j),
            fmt_f64(r.lifetime_s),
            fmt_f64(r.time_of_peak_energy_s),
            fmt_f64(r.lifetime_start_s),
            fmt_f64(r.lifetime_end_s),
            r.lifetime_status.as_str().to_string(),
            fmt_f64(r.interface_alpha),
            fmt_f64(r.initial_energy_j),
            fmt_f64(r.max_relative_balance_error),
        ])
        .map_err(csv_err)?;
    }
    w.into_inner().map_err(|e| OutputError::Io {
        path: path.to_path_buf(),
        source: e.into_error(),
    })
}

/// The time series of one material's points as CSV: `time_s`, then `u_m_r<j>` (impurity
/// displacement, m) and `e_loc_j_r<j>` (localized energy, J) for the j-th point of that
/// material in sweep order (j = 1, 2, ...; its radius is that row of `sweep.csv`).
fn series_csv_text(path: &Path, points: &[&SweepPoint]) -> Result<Vec<u8>, OutputError> {
    let csv_err = |source| OutputError::Csv {
        path: path.to_path_buf(),
        source,
    };
    let mut w = csv::Writer::from_writer(Vec::new());
    let mut header = vec!["time_s".to_string()];
    header.extend((1..=points.len()).map(|j| format!("u_m_r{j}")));
    header.extend((1..=points.len()).map(|j| format!("e_loc_j_r{j}")));
    w.write_record(&header).map_err(csv_err)?;
    let samples = points.first().map_or(0, |p| p.time.len());
    let mut row = Vec::with_capacity(header.len());
    for s in 0..samples {
        row.clear();
        row.push(fmt_f64(points[0].time[s]));
        row.extend(points.iter().map(|p| fmt_f64(p.displacement[s])));
        row.extend(points.iter().map(|p| fmt_f64(p.localized_energy[s])));
        w.write_record(&row).map_err(csv_err)?;
    }
    w.into_inner().map_err(|e| OutputError::Io {
        path: path.to_path_buf(),
        source: e.into_error(),
    })
}

/// A file-name-safe form of a material name.
fn file_stem(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Up to `m` indices spread evenly over `0..n` (first and last included when `m >= 2`).
fn spread(n: usize, m: usize) -> Vec<usize> {
    if n <= m {
        return (0..n).collect();
    }
    let mut idx: Vec<usize> = (0..m)
        .map(|k| ((k * (n - 1)) as f64 / (m - 1).max(1) as f64).round() as usize)
        .collect();
    idx.dedup();
    idx
}

/// Writes `sweep.csv`, `sweep.json` and the figures into the folder `dir`, atomically
/// (built under a temporary name, renamed into place when complete):
///
/// - `sweep.csv`: one row per point, columns [`CSV_HEADER`];
/// - `sweep.json`: settings, resolved alphas, the E_loc and lifetime definitions, rows;
/// - `displacement_<material>.svg`: u_i(t) for [`SweepSettings::figure_radii`] radii,
///   coloured by radius (Fig. 11a-b);
/// - `localized_energy_<material>.svg`: E_loc(t) likewise (Fig. 11c-d);
/// - `lifetime.svg`: breather lifetime against impurity radius, one line per material.
pub fn write_sweep_dir(dir: &Path, result: &SweepResult) -> Result<(), SweepError> {
    let out = AtomicDir::new(dir)?;
    let csv_path = out.path("sweep.csv");
    write_file_atomic(&csv_path, &csv_text(&csv_path, result)?)?;
    let s = &result.settings;
    let beads = &result.localized_beads;
    let contacts = &result.localized_contacts;
    let report = SweepReport {
        beadfit_version: beadfit_core::VERSION,
        setup: &result.setup_name,
        setup_path: &result.setup_path,
        settings: s,
        simulation: &result.simulation,
        host_material: &result.host_material,
        host_radius_m: result.host_radius_m,
        host_alpha: result.host_alpha,
        interface_alpha: &result.interface_alpha,
        localized_energy: format!(
            "kinetic energy of beads {beads:?} plus Hertz potential energy of contacts {contacts:?} (1-based; contact k joins beads k and k+1)"
        ),
        lifetime: format!(
            "length of the unbroken stretch around the peak where E_loc >= {:.6} of its largest sample (crossings interpolated linearly); peak displacement is taken from t = 0 to the end of that stretch",
            s.lifetime_fraction
        ),
        wall_time_s: result.wall_time_s,
        rows: result.rows().collect(),
    };
    write_json_atomic(&out.path("sweep.json"), &report)?;

    let i = s.impurity_index;
    let time_axis = Axis::new("Time", Unit::Millisecond);
    let radius_axis = Axis::new("Impurity radius", Unit::Millimetre);
    let mut stems: Vec<String> = Vec::new();
    let mut lifetimes = Vec::new();
    for (k, material) in s.materials.iter().enumerate() {
        let mut stem = file_stem(material);
        if stems.contains(&stem) {
            stem = format!("{stem}_{}", k + 1);
        }
        stems.push(stem.clone());
        let mut pts: Vec<&SweepPoint> = result.points_of(material).collect();
        let series_path = out.path(&format!("series_{stem}.csv"));
        write_file_atomic(&series_path, &series_csv_text(&series_path, &pts)?)?;
        pts.sort_by(|a, b| a.row.radius_m.total_cmp(&b.row.radius_m));
        let shown: Vec<&SweepPoint> = spread(pts.len(), s.figure_radii)
            .into_iter()
            .map(|j| pts[j])
            .collect();
        let members = |y: fn(&SweepPoint) -> &Vec<f64>| -> Vec<SweepSeries> {
            shown
                .iter()
                .map(|p| SweepSeries {
                    parameter: p.row.radius_m,
                    x: p.time.clone(),
                    y: y(p).clone(),
                })
                .collect()
        };
        figure::sweep(
            &out.path(&format!("displacement_{stem}.svg")),
            &format!("Displacement of a {material} impurity at bead {i} (cf. paper Fig. 11a-b)"),
            &time_axis,
            &Axis::new(format!("Impurity displacement u{i}"), Unit::Micrometre),
            &radius_axis,
            &members(|p| &p.displacement),
        )?;
        figure::sweep(
            &out.path(&format!("localized_energy_{stem}.svg")),
            &format!(
                "Localized energy at a {material} impurity, beads {}-{} (cf. paper Fig. 11c-d)",
                i - 1,
                i + 1
            ),
            &time_axis,
            &Axis::new("Localized energy", Unit::Millijoule),
            &radius_axis,
            &members(|p| &p.localized_energy),
        )?;
        lifetimes.push(
            LineSeries::new(
                material.clone(),
                pts.iter().map(|p| p.row.radius_m).collect(),
                pts.iter().map(|p| p.row.lifetime_s).collect(),
            )
            .with_style(LineStyle::solid(figure::palette(k)).with_markers()),
        );
    }
    figure::lines(
        &out.path("lifetime.svg"),
        &format!(
            "Breather lifetime (E_loc above {:.3} of its peak) against impurity radius",
            s.lifetime_fraction
        ),
        &radius_axis,
        &Axis::new("Breather lifetime", Unit::Millisecond),
        &lifetimes,
    )?;
    out.commit()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn lifetime_of_a_gaussian_is_its_full_width_at_the_threshold() {
        // exp(-t^2 / (2 s^2)) is above f from -s sqrt(2 ln(1/f)) to +s sqrt(2 ln(1/f)).
        let (sigma, dt) = (1.0e-4, 1.0e-7);
        let e: Vec<f64> = (0..10_001)
            .map(|j| {
                let t = j as f64 * dt - 5.0e-4;
                1e-2 * (-t * t / (2.0 * sigma * sigma)).exp()
            })
            .collect();
        for f in [0.5, (-1.0f64).exp()] {
            let life = breather_lifetime(
                Series {
                    t0: 0.0,
                    dt,
                    values: &e,
                },
                f,
            );
            assert_eq!(life.status, LifetimeStatus::Complete);
            let width = 2.0 * sigma * (2.0 * (1.0 / f).ln()).sqrt();
            assert_relative_eq!(life.duration_s, width, max_relative = 1e-4);
            assert_relative_eq!(life.start_s + life.end_s, 1.0e-3, max_relative = 1e-6);
        }
    }

    #[test]
    fn lifetime_ends_at_the_first_fall_after_the_peak() {
        // Rises, falls below half (end of the breather), then a reflection returns.
        let e = [0.0, 2.0, 4.0, 2.0, 1.0, 3.0, 3.0, 0.0];
        let (life, last) = lifetime_window(
            Series {
                t0: 1.0,
                dt: 1.0,
                values: &e,
            },
            0.5,
        );
        assert_eq!(life.status, LifetimeStatus::Complete);
        assert_relative_eq!(life.start_s, 2.0, max_relative = 1e-12);
        assert_relative_eq!(life.end_s, 4.0, max_relative = 1e-12);
        assert_eq!(last, 3);
    }

    #[test]
    fn lifetime_is_censored_when_the_breather_outlives_the_run() {
        let e = [0.0, 1.0, 4.0, 3.0, 3.0];
        let life = breather_lifetime(
            Series {
                t0: 0.0,
                dt: 1.0,
                values: &e,
            },
            0.5,
        );
        assert_eq!(life.status, LifetimeStatus::Censored);
        assert_relative_eq!(life.start_s, 4.0 / 3.0, max_relative = 1e-12);
        assert_relative_eq!(life.end_s, 4.0, max_relative = 1e-12);
    }

    #[test]
    fn no_energy_gives_a_zero_lifetime() {
        let e = [0.0; 5];
        let life = breather_lifetime(
            Series {
                t0: 0.0,
                dt: 1.0,
                values: &e,
            },
            0.5,
        );
        assert_eq!(life.status, LifetimeStatus::NoEnergy);
        assert_eq!(life.duration_s, 0.0);
    }

    #[test]
    fn spread_keeps_both_ends() {
        assert_eq!(spread(40, 8), vec![0, 6, 11, 17, 22, 28, 33, 39]);
        assert_eq!(spread(3, 8), vec![0, 1, 2]);
        assert_eq!(spread(5, 1), vec![0]);
    }

    #[test]
    fn default_radii_run_from_r_over_40_to_r() {
        let s = SweepSettings::default();
        assert_eq!(s.radius_fractions.len(), 40);
        assert_relative_eq!(s.radius_fractions[0], 1.0 / 40.0);
        assert_relative_eq!(s.radius_fractions[39], 1.0);
    }
}
