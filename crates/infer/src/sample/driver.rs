//! The driver loop (argmin's `Executor`): warmup, thinning, storage, checkpoints and
//! progress, around [`EnsembleState::step`]. The library never prints; progress goes to a
//! caller's callback.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::checkpoint::{ChainCheckpoint, Checkpoint, CHECKPOINT_FORMAT};
use super::config::{RunConfig, StopCheck};
use super::counts::{ChainStats, Phase};
use super::density::LogDensity;
use super::ensemble::{chain_rng, EnsembleState, Initialization};
use super::error::SampleError;
use super::storage::{RunInfo, Storage, StoredStep, WalkerDraw};

/// Version written to storage headers and checkpoints (the crate version).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// Progress after one iteration, handed to the callback of [`Sampler::run`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Progress {
    /// Phase of the iteration just made.
    pub phase: Phase,
    /// Iterations completed (warmup included).
    pub iteration: u64,
    /// `warmup + steps`.
    pub total_iterations: u64,
    /// Warmup iterations of the run.
    pub warmup: u64,
    /// Stored steps so far (per ensemble).
    pub stored_steps: u64,
    /// Acceptance fraction so far in the current phase, over all walkers of all ensembles.
    pub acceptance: f64,
    /// Recoverable failures so far, all ensembles.
    pub failures: u64,
    /// `-inf` rejections so far, all ensembles.
    pub outside_support: u64,
}

/// One iteration made by [`Sampler::step`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IterationInfo {
    /// Its index (0-based, warmup included).
    pub iteration: u64,
    /// Its phase.
    pub phase: Phase,
    /// Whether it is a stored (thinned) sampling iteration.
    pub stored: bool,
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunStatus {
    /// All iterations made; storage finalized.
    Completed,
    /// The progress callback asked to stop; storage flushed (not finalized) and, with a
    /// checkpoint file, a checkpoint written, so the run can be resumed.
    Interrupted,
}

/// What [`Sampler::run`] returns.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunReport {
    /// How the run ended.
    pub status: RunStatus,
    /// Iterations completed (warmup included), over all calls.
    pub iterations: u64,
    /// Stored steps per ensemble.
    pub stored_steps: u64,
    /// The effective configuration.
    pub config: RunConfig,
    /// Crate version.
    pub version: String,
    /// Statistics per ensemble.
    pub chains: Vec<ChainStats>,
    /// Checkpoints written during this call.
    pub checkpoints_written: u64,
    /// Wall-clock seconds of this call.
    pub elapsed_seconds: f64,
    /// The last check of the stop rule ([`RunConfig::stop`]), if one was made; when it was
    /// met the run stopped there, before `steps`.
    pub stop_check: Option<StopCheck>,
}

/// Several independent ensembles over one density, with the run loop.
///
/// ```
/// use std::ops::ControlFlow;
/// use beadfit_infer::sample::{
///     ColumnNames, Evaluation, Initialization, LogDensity, LogDensityError, MemoryStorage,
///     RunConfig, RunStatus, Sampler,
/// };
///
/// struct Normal2;
/// impl LogDensity for Normal2 {
///     fn dim(&self) -> usize { 2 }
///     fn log_density(&self, x: &[f64]) -> Result<Evaluation, LogDensityError> {
///         Ok((-0.5 * (x[0] * x[0] + x[1] * x[1])).into())
///     }
/// }
///
/// let config = RunConfig { chains: 2, warmup: 50, steps: 100, ..Default::default() };
/// let init = Initialization::Ball { center: vec![0.0, 0.0], scale: vec![0.1, 0.1] };
/// let mut sampler = Sampler::new(&Normal2, config, &init).unwrap();
/// let mut storage = MemoryStorage::new(ColumnNames::new(["x", "y"], Vec::<String>::new()));
/// let report = sampler.run(&mut storage, |_| ControlFlow::Continue(())).unwrap();
/// assert_eq!(report.status, RunStatus::Completed);
/// assert_eq!(storage.steps(), 100);
/// ```
pub struct Sampler<'d, D: LogDensity + ?Sized> {
    density: &'d D,
    config: RunConfig,
    walkers: usize,
    chains: Vec<EnsembleState>,
    stored_steps: u64,
    checkpoint_path: Option<PathBuf>,
    last_checkpoint: Option<u64>,
    continuing: bool,
    /// Per ensemble, the stored positions `[step][walker][dim]` (kept only with a stop rule).
    trail: Vec<Vec<f64>>,
    /// The last stop-rule check.
    stop_check: Option<StopCheck>,
}

impl<D: LogDensity + ?Sized> std::fmt::Debug for Sampler<'_, D> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Sampler")
            .field("config", &self.config)
            .field("iteration", &self.iteration())
            .field("stored_steps", &self.stored_steps)
            .finish_non_exhaustive()
    }
}

impl<'d, D: LogDensity + ?Sized> Sampler<'d, D> {
    /// Validates the configuration and initializes every ensemble (ensemble `c` uses
    /// `ChaCha8Rng::seed_from_u64(config.seed)` on stream `c`).
    pub fn new(
        density: &'d D,
        config: RunConfig,
        init: &Initialization<'_>,
    ) -> Result<Self, SampleError> {
        let dim = density.dim();
        config.validate(dim)?;
        let walkers = config.effective_walkers(dim);
        init.check(dim, config.chains, walkers, true)?;
        let config = RunConfig {
            walkers: Some(walkers),
            ..config
        };
        let chains = (0..config.chains)
            .map(|c| {
                EnsembleState::initialize(
                    density,
                    c,
                    config.seed,
                    walkers,
                    init,
                    config.max_init_attempts,
                    config.max_failure_records,
                )
            })
            .collect::<Result<Vec<_>, _>>()?;
        let chains_n = config.chains;
        Ok(Self {
            density,
            config,
            walkers,
            chains,
            stored_steps: 0,
            checkpoint_path: None,
            last_checkpoint: None,
            continuing: false,
            trail: vec![Vec::new(); chains_n],
            stop_check: None,
        })
    }

    /// Restores a sampler from a checkpoint; [`Sampler::run`] then continues the run and its
    /// storage from the checkpointed iteration.
    pub fn from_checkpoint(density: &'d D, checkpoint: Checkpoint) -> Result<Self, SampleError> {
        let mismatch = |what, expected: String, found: String| SampleError::CheckpointMismatch {
            what,
            expected,
            found,
        };
        let cp = checkpoint;
        let dim = density.dim();
        if cp.dim != dim {
            return Err(mismatch("dim", dim.to_string(), cp.dim.to_string()));
        }
        if cp.blob_len != density.blob_len() {
            return Err(mismatch(
                "blob_len",
                density.blob_len().to_string(),
                cp.blob_len.to_string(),
            ));
        }
        cp.config.validate(dim)?;
        let walkers = cp.config.effective_walkers(dim);
        if cp.chains.len() != cp.config.chains {
            return Err(mismatch(
                "number of chains",
                cp.config.chains.to_string(),
                cp.chains.len().to_string(),
            ));
        }
        // Walker positions the independence move's fit has taken by the checkpoint.
        let fit_positions = if cp.config.has_independence_move() {
            let fitted = cp.config.independence_fit_iterations();
            cp.iteration.min(fitted.end).saturating_sub(fitted.start) * walkers as u64
        } else {
            0
        };
        let mut chains = Vec::with_capacity(cp.chains.len());
        for (c, cc) in cp.chains.into_iter().enumerate() {
            let shape_ok = cc.chain == c
                && cc.seed == cp.config.seed
                && cc.positions.len() == walkers * dim
                && cc.log_densities.len() == walkers
                && cc.blobs.len() == walkers
                && cc.blobs.iter().all(|b| b.len() == cp.blob_len)
                && cc.accepted.len() == walkers
                && cc.iteration == cp.iteration
                && cc.failure_points.len() == cc.stats.failures.len()
                && match &cc.independence_moments {
                    None => fit_positions == 0,
                    Some(m) => m.count == fit_positions && m.is_consistent(dim),
                };
            if !shape_ok {
                return Err(mismatch(
                    "chain state",
                    format!("chain {c}: {walkers} walkers of dimension {dim}"),
                    format!("chain {}: inconsistent lengths or counters", cc.chain),
                ));
            }
            let word_pos: u128 = cc.word_pos.parse().map_err(|_| {
                mismatch(
                    "RNG word position",
                    "a decimal integer".into(),
                    cc.word_pos.clone(),
                )
            })?;
            let mut rng = chain_rng(cc.seed, c);
            rng.set_stream(cc.stream);
            rng.set_word_pos(word_pos);
            let mut stats = cc.stats;
            for (f, p) in stats.failures.iter_mut().zip(cc.failure_points) {
                f.point = p;
            }
            chains.push(EnsembleState {
                chain: c,
                seed: cc.seed,
                dim,
                walkers,
                positions: cc.positions,
                log_densities: cc.log_densities,
                blobs: cc.blobs,
                accepted: cc.accepted,
                rng,
                iteration: cc.iteration,
                stats,
                max_failure_records: cp.config.max_failure_records,
                moments: cc.independence_moments,
                fitted: None,
            });
        }
        if cp.config.has_independence_move() && cp.iteration >= cp.config.warmup {
            fit_independence(&mut chains)?;
        }
        let trail = if cp.config.stop.is_some() {
            let expected = cp.stored_steps as usize * walkers * dim;
            if cp.trail.len() != cp.config.chains || cp.trail.iter().any(|t| t.len() != expected) {
                return Err(mismatch(
                    "stop-rule trail",
                    format!("{} ensembles of {expected} values", cp.config.chains),
                    format!("{} ensembles", cp.trail.len()),
                ));
            }
            cp.trail
        } else {
            vec![Vec::new(); cp.config.chains]
        };
        Ok(Self {
            density,
            config: cp.config,
            walkers,
            chains,
            stored_steps: cp.stored_steps,
            checkpoint_path: None,
            last_checkpoint: Some(cp.iteration),
            continuing: true,
            trail,
            stop_check: cp.stop_check,
        })
    }

    /// Writes checkpoints to `path` every `config.checkpoint_every` iterations and when the
    /// run stops.
    pub fn with_checkpoint_file(mut self, path: impl Into<PathBuf>) -> Self {
        self.checkpoint_path = Some(path.into());
        self
    }

    /// The checkpoint file, if any.
    pub fn checkpoint_file(&self) -> Option<&Path> {
        self.checkpoint_path.as_deref()
    }

    /// The effective configuration (walkers resolved).
    pub fn config(&self) -> &RunConfig {
        &self.config
    }

    /// Walkers per ensemble.
    pub fn walkers(&self) -> usize {
        self.walkers
    }

    /// The ensembles.
    pub fn chains(&self) -> &[EnsembleState] {
        &self.chains
    }

    /// Iterations completed (warmup included).
    pub fn iteration(&self) -> u64 {
        self.chains.first().map_or(0, EnsembleState::iteration)
    }

    /// Stored steps recorded per ensemble.
    pub fn stored_steps(&self) -> u64 {
        self.stored_steps
    }

    /// Statistics of every ensemble.
    pub fn stats(&self) -> Vec<ChainStats> {
        self.chains.iter().map(|c| c.stats().clone()).collect()
    }

    /// Whether the stop rule was met at its last check (no further iterations are made).
    pub fn stopped(&self) -> bool {
        self.stop_check.as_ref().is_some_and(|c| c.met)
    }

    /// The last check of the stop rule, if any.
    pub fn stop_check(&self) -> Option<&StopCheck> {
        self.stop_check.as_ref()
    }

    /// Phase and storage flag of iteration `it`.
    fn classify(&self, it: u64) -> (Phase, bool) {
        if it < self.config.warmup {
            (Phase::Warmup, false)
        } else {
            (
                Phase::Sampling,
                (it - self.config.warmup + 1) % self.config.thin == 0,
            )
        }
    }

    /// Makes one iteration of every ensemble (ensembles in parallel; within one, the
    /// half-ensembles' densities in parallel) without storing anything. `None` once all
    /// `warmup + steps` iterations are done. Iterations made here and not stored by
    /// [`Sampler::run`] are missing from its storage.
    pub fn step(&mut self) -> Result<Option<IterationInfo>, SampleError> {
        let iteration = self.iteration();
        if iteration >= self.config.total_iterations() || self.stopped() {
            return Ok(None);
        }
        let (phase, stored) = self.classify(iteration);
        let density = self.density;
        let moves = &self.config.moves;
        let independence = self.config.has_independence_move();
        let fit = independence
            && self
                .config
                .independence_fit_iterations()
                .contains(&iteration);
        let results: Vec<Result<(), SampleError>> = self
            .chains
            .par_iter_mut()
            .map(|c| c.step(density, moves, phase, fit))
            .collect();
        results.into_iter().collect::<Result<(), _>>()?;
        if independence && iteration + 1 == self.config.warmup {
            fit_independence(&mut self.chains)?;
        }
        Ok(Some(IterationInfo {
            iteration,
            phase,
            stored,
        }))
    }

    /// Progress after the last iteration.
    pub fn progress(&self) -> Progress {
        let iteration = self.iteration();
        let phase = if iteration <= self.config.warmup && self.config.warmup > 0 {
            Phase::Warmup
        } else {
            Phase::Sampling
        };
        let (mut accepted, mut proposals) = (0u64, 0u64);
        for c in &self.chains {
            let p = c.stats().phase(phase);
            accepted += p.accepted.iter().sum::<u64>();
            proposals += p.proposals();
        }
        Progress {
            phase,
            iteration,
            total_iterations: self.config.total_iterations(),
            warmup: self.config.warmup,
            stored_steps: self.stored_steps,
            acceptance: accepted as f64 / proposals as f64,
            failures: self.chains.iter().map(|c| c.stats().total_failures()).sum(),
            outside_support: self
                .chains
                .iter()
                .map(|c| c.stats().total_outside_support())
                .sum(),
        }
    }

    /// The full state as a checkpoint.
    pub fn checkpoint(&self) -> Checkpoint {
        Checkpoint {
            format: CHECKPOINT_FORMAT,
            version: VERSION.to_string(),
            config: self.config.clone(),
            dim: self.density.dim(),
            blob_len: self.density.blob_len(),
            iteration: self.iteration(),
            stored_steps: self.stored_steps,
            chains: self
                .chains
                .iter()
                .map(|c| ChainCheckpoint {
                    chain: c.chain,
                    seed: c.seed,
                    stream: c.rng.get_stream(),
                    word_pos: c.rng.get_word_pos().to_string(),
                    iteration: c.iteration,
                    positions: c.positions.clone(),
                    log_densities: c.log_densities.clone(),
                    blobs: c.blobs.clone(),
                    accepted: c.accepted.clone(),
                    stats: c.stats.clone(),
                    failure_points: c.stats.failures.iter().map(|f| f.point.clone()).collect(),
                    independence_moments: c.moments.clone(),
                })
                .collect(),
            trail: if self.config.stop.is_some() {
                self.trail.clone()
            } else {
                Vec::new()
            },
            stop_check: self.stop_check.clone(),
        }
    }

    fn run_info(&self) -> RunInfo<'_> {
        RunInfo {
            config: &self.config,
            dim: self.density.dim(),
            walkers: self.walkers,
            blob_len: self.density.blob_len(),
            version: VERSION,
        }
    }

    fn record<S: Storage + ?Sized>(
        &mut self,
        storage: &mut S,
        iteration: u64,
    ) -> Result<(), SampleError> {
        for c in &self.chains {
            let walkers: Vec<WalkerDraw<'_>> = (0..c.walkers)
                .map(|k| WalkerDraw {
                    log_density: c.log_densities[k],
                    accepted: c.accepted[k],
                    values: self.density.user_values(c.position(k)),
                    blob: &c.blobs[k],
                })
                .collect();
            storage.record(&StoredStep {
                chain: c.chain,
                iteration,
                index: self.stored_steps,
                walkers: &walkers,
            })?;
        }
        self.stored_steps += 1;
        if let Some(rule) = &self.config.stop {
            for (c, t) in self.chains.iter().zip(self.trail.iter_mut()) {
                t.extend_from_slice(&c.positions);
            }
            if self.stored_steps % rule.check_every == 0 {
                self.stop_check = Some(StopCheck::evaluate(
                    rule,
                    &self.trail,
                    self.walkers,
                    self.density.dim(),
                ));
            }
        }
        Ok(())
    }

    /// Flushes the storage and writes a checkpoint, if a checkpoint file is set and none was
    /// written at this iteration yet. Returns whether one was written.
    fn write_checkpoint<S: Storage + ?Sized>(
        &mut self,
        storage: &mut S,
    ) -> Result<bool, SampleError> {
        let Some(path) = self.checkpoint_path.clone() else {
            return Ok(false);
        };
        let iteration = self.iteration();
        if self.last_checkpoint == Some(iteration) {
            return Ok(false);
        }
        storage.flush()?;
        self.checkpoint().save(&path)?;
        self.last_checkpoint = Some(iteration);
        Ok(true)
    }

    /// Runs (or, after [`Sampler::from_checkpoint`] or an interruption, continues) until all
    /// `warmup + steps` iterations are made, the stop rule ([`RunConfig::stop`]) is met at
    /// one of its checks, or `progress` returns `ControlFlow::Break`.
    ///
    /// Each iteration: every ensemble steps; stored iterations are recorded (every ensemble,
    /// in order); every `checkpoint_every` iterations the storage is flushed and a checkpoint
    /// written (with a checkpoint file); then `progress` is called. At the end the storage is
    /// flushed, a final checkpoint written and the storage finalized. On `Break` the storage
    /// is flushed and a checkpoint written but the storage is *not* finalized.
    pub fn run<S, F>(&mut self, storage: &mut S, mut progress: F) -> Result<RunReport, SampleError>
    where
        S: Storage + ?Sized,
        F: FnMut(&Progress) -> ControlFlow<()>,
    {
        let start = Instant::now();
        let resume_at = self.continuing.then_some(self.stored_steps);
        storage.begin(&self.run_info(), resume_at)?;
        self.continuing = true;
        let mut written = 0u64;
        let every = self.config.checkpoint_every;
        while let Some(info) = self.step()? {
            if info.stored {
                self.record(storage, info.iteration)?;
            }
            let done = self.iteration();
            if every > 0 && done % every == 0 && self.write_checkpoint(storage)? {
                written += 1;
            }
            if progress(&self.progress()).is_break() {
                storage.flush()?;
                written += u64::from(self.write_checkpoint(storage)?);
                return Ok(self.report(RunStatus::Interrupted, written, start));
            }
        }
        storage.flush()?;
        written += u64::from(self.write_checkpoint(storage)?);
        storage.finalize()?;
        Ok(self.report(RunStatus::Completed, written, start))
    }

    fn report(&self, status: RunStatus, written: u64, start: Instant) -> RunReport {
        RunReport {
            status,
            iterations: self.iteration(),
            stored_steps: self.stored_steps,
            config: self.config.clone(),
            version: VERSION.to_string(),
            chains: self.stats(),
            checkpoints_written: written,
            stop_check: self.stop_check.clone(),
            elapsed_seconds: start.elapsed().as_secs_f64(),
        }
    }
}

/// Fits every ensemble's independence proposal to its warmup (at the end of warmup, or on
/// resuming a checkpoint taken after it).
fn fit_independence(chains: &mut [EnsembleState]) -> Result<(), SampleError> {
    chains
        .iter_mut()
        .try_for_each(EnsembleState::fit_independence)
}
