//! Checkpoints: the full sampler state as JSON, written atomically (temporary file, sync,
//! rename), from which [`crate::sample::Sampler::from_checkpoint`] continues with exactly the
//! draws an uninterrupted run would have made.
//!
//! Everything that influences later draws is stored exactly: walker positions, their log
//! densities and blobs as IEEE-754 bit patterns (hex strings; JSON numbers would not
//! round-trip every double, nor `-inf`/`NaN`), and each ensemble's RNG as seed, stream and
//! word position (`ChaCha8Rng::get_word_pos`, restored with `set_word_pos`). The configuration
//! is stored as plain JSON; [`crate::sample::RunConfig::validate`] refuses configurations
//! that would not read back bit for bit.

use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::config::RunConfig;
use super::counts::ChainStats;

use super::exact_f64;

/// Version of the checkpoint layout written by this code.
pub const CHECKPOINT_FORMAT: u32 = 1;

/// The saved state of one ensemble.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChainCheckpoint {
    /// Ensemble index.
    pub chain: usize,
    /// Seed passed to `ChaCha8Rng::seed_from_u64`.
    pub seed: u64,
    /// RNG stream.
    pub stream: u64,
    /// RNG position in 32-bit words (`get_word_pos`), as a decimal string (JSON has no
    /// 128-bit integers).
    pub word_pos: String,
    /// Iterations made.
    pub iteration: u64,
    /// Walker positions, walker-major.
    #[serde(with = "exact_f64")]
    pub positions: Vec<f64>,
    /// Cached log densities.
    #[serde(with = "exact_f64")]
    pub log_densities: Vec<f64>,
    /// Blobs of the current positions.
    #[serde(with = "exact_f64::nested")]
    pub blobs: Vec<Vec<f64>>,
    /// Acceptance at the last iteration.
    pub accepted: Vec<bool>,
    /// Run statistics (failure locations are also stored exactly in `failure_points`).
    pub stats: ChainStats,
    /// Bit-exact copies of `stats.failures[i].point`.
    #[serde(with = "exact_f64::nested")]
    pub failure_points: Vec<Vec<f64>>,
    /// Moments of the warmup positions the independence move fits its proposal to
    /// ([`crate::sample::independence`]); absent without an independence move.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub independence_moments: Option<super::independence::WarmupMoments>,
}

/// The full state of a [`crate::sample::Sampler`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// Layout version ([`CHECKPOINT_FORMAT`]).
    pub format: u32,
    /// Version of the program that wrote it.
    pub version: String,
    /// The effective configuration (walkers resolved).
    pub config: RunConfig,
    /// Unconstrained dimension of the density.
    pub dim: usize,
    /// Blob length of the density.
    pub blob_len: usize,
    /// Iterations completed (warmup included).
    pub iteration: u64,
    /// Stored steps recorded per ensemble.
    pub stored_steps: u64,
    /// Ensembles.
    pub chains: Vec<ChainCheckpoint>,
    /// With a stop rule: per ensemble, every stored position `[step][walker][dim]`, so that
    /// a resumed run checks the rule on the same draws as an uninterrupted one.
    #[serde(default)]
    pub trail: Vec<Vec<f64>>,
    /// The last stop-rule check.
    #[serde(default)]
    pub stop_check: Option<super::config::StopCheck>,
}

/// Checkpoint I/O errors.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// Reading or writing the file failed.
    #[error("{action} {path}: {source}")]
    Io {
        /// What was attempted.
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a valid checkpoint.
    #[error("{path} is not a valid checkpoint: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// Cause.
        #[source]
        source: serde_json::Error,
    },
    /// The file was written in another layout.
    #[error("{path} has checkpoint format {found}; this program reads format {supported}")]
    UnsupportedFormat {
        /// The file.
        path: PathBuf,
        /// Format in the file.
        found: u32,
        /// Format supported.
        supported: u32,
    },
}

impl Checkpoint {
    /// Writes the checkpoint atomically: to `{path}.tmp`, synced, then renamed over `path`, so
    /// a crash leaves either the old or the new checkpoint, never a torn one.
    pub fn save(&self, path: &Path) -> Result<(), CheckpointError> {
        let io = |action| {
            move |source| CheckpointError::Io {
                action,
                path: path.to_path_buf(),
                source,
            }
        };
        let json = serde_json::to_vec(self).map_err(|source| CheckpointError::Json {
            path: path.to_path_buf(),
            source,
        })?;
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        let tmp = PathBuf::from(tmp);
        {
            let mut f = File::create(&tmp).map_err(io("creating"))?;
            f.write_all(&json).map_err(io("writing"))?;
            f.sync_all().map_err(io("syncing"))?;
        }
        fs::rename(&tmp, path).map_err(io("renaming"))?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            // Make the rename durable; not all platforms can open directories.
            if let Ok(d) = File::open(dir) {
                let _ = d.sync_all();
            }
        }
        Ok(())
    }

    /// Reads a checkpoint written by [`Checkpoint::save`].
    pub fn load(path: &Path) -> Result<Self, CheckpointError> {
        let bytes = fs::read(path).map_err(|source| CheckpointError::Io {
            action: "reading",
            path: path.to_path_buf(),
            source,
        })?;
        let cp: Checkpoint =
            serde_json::from_slice(&bytes).map_err(|source| CheckpointError::Json {
                path: path.to_path_buf(),
                source,
            })?;
        let mut cp = cp;
        for c in &mut cp.chains {
            // `stats` is stored as readable JSON, whose floats need not read back exactly;
            // the exact copies of the failure locations take precedence.
            if c.failure_points.len() == c.stats.failures.len() {
                for (f, p) in c.stats.failures.iter_mut().zip(&c.failure_points) {
                    f.point.clone_from(p);
                }
            }
        }
        if cp.format != CHECKPOINT_FORMAT {
            return Err(CheckpointError::UnsupportedFormat {
                path: path.to_path_buf(),
                found: cp.format,
                supported: CHECKPOINT_FORMAT,
            });
        }
        Ok(cp)
    }
}
