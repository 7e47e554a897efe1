//! Simulation-based calibration (Talts et al. 2018, arXiv:1804.06788), in one place:
//! [`engine`] runs replications of any generative model through the ensemble sampler and
//! tests the rank histograms; [`study`] makes a study's posterior such a model.

pub mod engine;
pub mod study;

pub use engine::{
    pearson_chi_square, rank, replication_rng, run_sbc, ModelError, RankHistogram, Replication,
    ReplicationInfo, SbcError, SbcModel, SbcResult, SbcSettings, Start, StartDraw,
};
pub use study::{StudyModel, MAX_PRIOR_ATTEMPTS};
