//! # beadfit-infer: from observations and a model to parameters with uncertainty
//!
//! In the order data flow through it:
//! - [`prior`]: prior distributions of the parameters;
//! - [`transform`]: maps between bounded parameters and the unconstrained spaces of the
//!   fit and the sampler;
//! - [`calibrate`]: the study file, the least-squares objective, the bounded solver and
//!   the fit with its covariance;
//! - [`sample`]: the ensemble MCMC sampler, its diagnostics, storage and checkpoints
//!   (generic: it knows nothing of chains);
//! - [`data_model`]: how the data relate to the model, the protocol's likelihood (one
//!   strike, or each recording its own), built once per study;
//! - [`recordings`]: recordings of the paper's protocol (each its own strike): their
//!   nuisances marginalized per recording;
//! - [`posterior`]: a study's log posterior for the sampler, and its report;
//! - [`sbc`]: simulation-based calibration of the whole;
//! - [`design`]: planning an experiment: the information a recording carries, simulated
//!   experiments of a plan, the plan's search.
//!
//! It builds on `beadfit-core` and `beadfit-model` (the forward model).

pub mod calibrate;
pub mod data_model;
pub mod design;
pub mod loo;
pub mod posterior;
pub mod ppc;
pub mod prior;
pub mod recordings;
pub mod sample;
pub mod sbc;
pub mod transform;
