//! # beadfit-core: the data every layer shares
//!
//! The bottom layer of beadfit. Both paths of the pipeline meet here: measured frames
//! become traces and observations (`beadfit-measure`), parameters become simulated
//! force and displacement series (`beadfit-model`), and both go through the same
//! observation operator before inference compares them (docs/model.md, "Observables").
//! - [`dataset`]: the data files, traces.csv and observations.csv, validated once;
//! - [`observe`]: the observation operator (arrival times, peak forces, peak
//!   displacements, wave speed), applied alike to simulated and measured series;
//! - [`file`]: the refusal of a user's file (unreadable, not TOML of its shape, a bad
//!   value), shared by the setup, study and design files;
//! - [`output`]: atomic writing of files and folders, and float formatting;
//! - [`paths`]: a path a user's file names, resolved relative to that file.

pub mod dataset;
pub mod file;
pub mod observe;
pub mod output;
pub mod paths;

/// The beadfit version (recorded in every output).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
