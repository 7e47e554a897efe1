//! # beadfit
//!
//! Calibrates bead materials for granular crystals: a 1D chain of spheres struck by a
//! striker, filmed with a high-speed camera. beadfit fits the material's dynamic Young's
//! modulus E and Tsuji damping coefficient alpha (with uncertainty) to measured arrival
//! times, force decay and impurity displacement peaks, through a forward discrete-element
//! model of the chain.
//!
//! The physics and conventions are those of the project's MODEL.md (after Kim, Yang et
//! al., *Exp. Mech.* 54 (2014) 1043-1057, eqs. 4-8). SI units everywhere.
//!
//! ## Guide
//! - [`setup`]: the setup file (TOML), validated once into a [`chain::Chain`];
//! - [`contact`]: Hertz + Tsuji contact law (eqs. 5-7);
//! - [`integrate`]: DOP853, Dopri5 and velocity Verlet behind one trait;
//! - [`simulate`]: the forward model sampled on a uniform grid;
//! - [`observe`]: arrival times, peak forces, wave speed, peaks (shared by simulated and
//!   measured data);
//! - [`scaling`]: one solve serves every striker speed (the scaling symmetry), and the
//!   camera trigger;
//! - [`restitution`]: e(alpha) and alpha(e);
//! - [`sweep`]: the impurity-size sweep of transient breathers (the paper's Fig. 11);
//! - [`output`]: CSV/JSON outputs, written atomically.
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
//! let chain = setup.build_chain().unwrap();
//! let traj = beadfit::simulate::simulate(&chain, &setup.spec().simulation).unwrap();
//! assert!(traj.max_relative_balance_error() < 1e-8);
//! ```

pub mod bench;
pub mod calibrate;
pub mod chain;
pub mod contact;
pub mod dataset;
pub mod figure;
pub mod forward;
pub mod integrate;
pub mod measure;
pub mod observe;
pub mod output;
pub mod posterior;
pub mod prior;
pub mod reduce;
pub mod report;
pub mod restitution;
pub mod sample;
pub mod sbc;
pub mod scaling;
pub mod setup;
pub mod simulate;
pub mod smooth;
pub mod sweep;
pub mod synth;
pub mod transform;

/// The beadfit version (recorded in every output).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
