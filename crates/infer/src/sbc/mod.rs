//! Simulation-based calibration (Talts et al. 2018, arXiv:1804.06788), in one place:
//! [`engine`] runs replications of any generative model through the ensemble sampler and
//! tests the rank histograms; [`study`] makes a study's posterior such a model.

pub mod engine;
pub mod study;

pub use engine::{
    merge_shards, pearson_chi_square, rank, read_shards, replication_rng, run_sbc, run_sbc_shard,
    ModelError, RankHistogram, Replication, ReplicationInfo, SbcError, SbcModel, SbcResult,
    SbcSettings, SbcShard, Shard, ShardReplication, Start, StartDraw,
};
pub use study::{StudyModel, MAX_PRIOR_ATTEMPTS};
