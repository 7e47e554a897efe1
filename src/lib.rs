//! # beadfit
//!
//! Calibrates bead materials for granular crystals: a 1D chain of spheres struck by a
//! striker, filmed with a high-speed camera. beadfit fits the material's dynamic Young's
//! modulus E and Tsuji damping coefficient alpha (with uncertainty) to measured arrival
//! times, force decay and impurity displacement peaks, through a forward discrete-element
//! model of the chain.
//!
//! The physics and conventions are those of docs/model.md (after Kim, Yang et
//! al., *Exp. Mech.* 54 (2014) 1043-1057, eqs. 4-8). SI units everywhere.
//!
//! ## Guide
//! beadfit is a workspace of layer crates; this root crate re-exports them (so every module
//! keeps its `beadfit::...` path), and holds the benchmark and the binary. A crate's
//! Cargo.toml names only the crates below it, so an upward import does not compile.
//!
//! Data flow from the bottom up:
//! - `beadfit-core`, the data every layer shares:
//!   - [`dataset`]: traces.csv and observations.csv, validated once;
//!   - [`observe`]: the one observation operator (arrival times, peak forces, peaks, wave
//!     speed), applied alike to simulated and measured series;
//!   - [`output`]: atomic files and folders;
//! - `beadfit-model`, the physics:
//!   - [`settings`]: the `[simulation]` settings and the size bounds of a run;
//!   - [`setup`]: the setup file (TOML), validated once into a [`chain::Chain`];
//!   - [`contact`]: Hertz + Tsuji contact law (eqs. 5-7);
//!   - [`chain`]: the chain's equations of motion;
//!   - [`integrate`]: DOP853, Dopri5, RKN4, RKN4(3) and velocity Verlet behind one trait;
//!   - [`simulate`]: the forward model sampled on a uniform grid;
//!   - [`scaling`]: one solve serves every striker speed (the scaling symmetry), and the
//!     camera trigger;
//!   - [`forward`]: predictions of a dataset's observations;
//!   - [`restitution`]: e(alpha) and alpha(e);
//!   - [`export`]: the output folder of `beadfit simulate`;
//! - `beadfit-measure`, frames to observations ([`measure`] is the crate):
//!   - [`measure::frames`], [`measure::edge`]: frames on disk to displacement traces;
//!   - [`measure::cine`], [`measure::recording`]: Phantom .cine files, and frame times
//!     from a recording's own frame numbers and stamps;
//!   - [`measure::camera`]: the virtual camera;
//!   - [`smooth`]: Savitzky-Golay derivatives;
//!   - [`reduce`]: traces to observations with sigmas;
//!   - [`measure::fit_point`]: a fit's estimates read back, to calibrate the noise on the
//!     fitted model (`observe --at`);
//!   - [`synth`]: virtual experiments;
//! - `beadfit-infer`, parameters with uncertainty:
//!   - [`prior`], [`transform`]: priors and parameter spaces;
//!   - [`calibrate`]: study files and the bounded least-squares fit;
//!   - [`sample`]: the ensemble MCMC sampler and its diagnostics;
//!   - [`posterior`]: a study's posterior;
//!   - [`recordings`]: recordings of the paper's protocol, each strike's speed and phase
//!     marginalized by Laplace's method;
//!   - [`sbc`]: simulation-based calibration;
//!   - [`design`]: the information a recording carries, simulated experiments of a plan
//!     and the plan's search;
//! - `beadfit-report`, what a user reads:
//!   - [`figure`]: SVG figures;
//!   - [`report`]: study runs, reports and `reproduce`;
//!   - [`sweep`]: the impurity-size sweep (the paper's Fig. 11);
//!   - [`planning`]: `beadfit design`, planning which recordings to make;
//! - this crate: [`commands`], one function per command of the binary (which the Python
//!   bindings call too), [`campaign`], the campaign file of `beadfit calibrate`, and
//!   [`bench`](mod@bench), the forward-model and posterior benchmarks.
//!
//! ```
//! use beadfit::setup::Setup;
//! let toml = r#"
//! name = "two_beads"
//! [[material]]
//! name = "steel"
//! density = 7780.0
//! youngs_modulus = 210e9
//! poisson_ratio = 0.28
//! [[damping]]
//! pair = ["steel", "steel"]
//! alpha = 0.0
//! [chain]
//! beads = 5
//! radius = 9.525e-3
//! material = "steel"
//! [striker]
//! velocity = 1.0
//! [simulation]
//! duration = 1.0e-4
//! output_interval = 1.0e-6
//! "#;
//! let setup = Setup::from_toml_str(toml, "inline.toml").unwrap();
//! let chain = beadfit::chain::Chain::from_setup(&setup).unwrap();
//! let traj = beadfit::simulate::simulate(&chain, &setup.spec().simulation).unwrap();
//! assert!(traj.max_relative_balance_error() < 1e-8);
//! ```

pub use beadfit_core::{dataset, file, observe, output, VERSION};
pub use beadfit_infer::{
    calibrate, design, loo, posterior, ppc, prior, recordings, sample, sbc, transform,
};
pub use beadfit_measure as measure;
pub use beadfit_measure::{reduce, smooth, synth};
pub use beadfit_model::{
    chain, contact, export, forward, integrate, protocol, restitution, scaling, settings, setup,
    simulate,
};
pub use beadfit_report::{figure, planning, report, sweep};

pub mod bench;
pub mod campaign;
pub mod commands;
pub mod progress;

/// An error and its causes on one line, as the binary prints them and the Python
/// bindings raise them: `context: cause: cause`, leaving out a cause whose text the line
/// already holds (many library errors show their source in their own message and also
/// return it as `source()`, which a plain `{:#}` would print twice).
///
/// ```
/// let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
/// let e = anyhow::Error::new(io).context("reading s.toml: no such file");
/// assert_eq!(beadfit::error_message(&e), "reading s.toml: no such file");
/// let e = anyhow::anyhow!("bad value").context("setup s.toml");
/// assert_eq!(beadfit::error_message(&e), "setup s.toml: bad value");
/// ```
pub fn error_message(err: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in err.chain() {
        let text = cause.to_string();
        if line.is_empty() {
            line = text;
        } else if !line.contains(&text) {
            line.push_str(": ");
            line.push_str(&text);
        }
    }
    line
}
