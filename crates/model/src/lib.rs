//! # beadfit-model: the physics
//!
//! The forward discrete-element model of a struck chain (docs/model.md; Kim, Yang et al.,
//! *Exp. Mech.* 54 (2014), eqs. 4-8), in the order data flow through it:
//! - [`settings`]: the `[simulation]` settings (duration, sampling, integrator);
//! - [`setup`]: the setup file (TOML), validated once;
//! - [`contact`]: the Hertz + Tsuji contact law (eqs. 5-7);
//! - [`chain`]: the validated chain built from a setup, and its equations of motion;
//! - [`integrate`]: DOP853, Dopri5, RKN4, RKN4(3) and velocity Verlet behind one trait;
//! - [`simulate`]: the model integrated and sampled on a uniform grid;
//! - [`scaling`]: one solve serves every striker speed (the scaling symmetry of Hertz +
//!   Tsuji without precompression), and the camera trigger of a recording;
//! - [`forward`]: predictions of a dataset's observations, through the shared operator
//!   ([`beadfit_core::observe`]);
//! - [`protocol`]: predictions of recordings of the paper's protocol, each its own
//!   strike with its own speed, trigger and frame phase, from one rescaled solve;
//! - [`restitution`]: e(alpha) and alpha(e) of the contact law;
//! - [`export`]: the output folder of `beadfit simulate`.
//!
//! It builds on `beadfit-core` only.
//!
//! ```
//! use beadfit_model::setup::Setup;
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
//! let chain = beadfit_model::chain::Chain::from_setup(&setup).unwrap();
//! let traj = beadfit_model::simulate::simulate(&chain, &setup.spec().simulation).unwrap();
//! assert!(traj.max_relative_balance_error() < 1e-8);
//! ```

#[macro_use]
mod simd;

pub mod chain;
pub mod contact;
pub mod export;
pub mod forward;
pub mod integrate;
pub mod protocol;
pub mod restitution;
pub mod scaling;
pub mod settings;
pub mod setup;
pub mod simulate;
