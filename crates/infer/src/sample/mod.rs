//! Ensemble MCMC for beadfit's posterior: the affine-invariant ensemble sampler, its storage,
//! checkpoints and diagnostics.
//!
//! # Guide
//! * **Model** — implement [`LogDensity`] on the unconstrained space: `log_density(x)`
//!   returns an [`Evaluation`] (log density plus a *blob* of derived quantities from the same
//!   forward simulation) or a [`LogDensityError`] that is either recoverable (the proposal is
//!   rejected, counted and its location recorded) or fatal (the run aborts). `-inf` means
//!   "outside the support". `user_values(x)` maps a point to the stored user-space values.
//! * **Algorithm** — [`EnsembleState::step`] advances one ensemble by one iteration: the
//!   stretch move of Goodman & Weare 2010 (Eqs. 7, 9) and/or the differential-evolution move
//!   (ter Braak 2006; Nelson et al. 2014, emcee `DEMove`), mixed with weights, in the
//!   two-half-ensemble scheme of Foreman-Mackey et al. 2013 (Algorithm 3) with each half's
//!   densities evaluated in parallel by rayon. Random numbers are drawn sequentially before
//!   the parallel evaluation, so draws are bit-identical at any thread count.
//! * **Loop** — [`Sampler`] holds several independent ensembles ([`RunConfig::chains`], each
//!   on its own `ChaCha8Rng` stream) and [`Sampler::run`] handles warmup, thinning,
//!   [`Storage`], [`Checkpoint`]s and a progress callback (`FnMut(&Progress) ->
//!   ControlFlow<()>`, so the binary can draw a progress bar and stop cleanly on Ctrl-C).
//! * **Storage** — [`MemoryStorage`] and [`CmdStanCsv`] (CmdStan-layout CSV, `*.partial`
//!   until finalized, resumable); draws are step-major, then walker.
//! * **Checkpoints** — [`Sampler::from_checkpoint`] continues a run bit for bit.
//! * **Calibration check** — [`crate::sbc`]: simulation-based calibration (Talts et al. 2018).
//! * **Diagnostics** — [`diagnostics`]: emcee's integrated autocorrelation time,
//!   rank-normalized split R-hat and bulk/tail ESS (Vehtari et al. 2021) with the independent
//!   ensembles as chains, quantiles, HDI, warnings as data and `summary.csv`.
//!
//! The module never prints. Parallelism uses the current rayon pool: run inside
//! `ThreadPool::install` to choose the number of threads.
//!
//! # References
//! * Goodman, J. & Weare, J. (2010). Ensemble samplers with affine invariance. *Comm. App.
//!   Math. Comp. Sci.* 5(1), 65–80.
//! * Foreman-Mackey, D., Hogg, D. W., Lang, D. & Goodman, J. (2013). emcee: The MCMC hammer.
//!   *PASP* 125, 306–312.
//! * ter Braak, C. J. F. (2006). A Markov chain Monte Carlo version of the genetic algorithm
//!   Differential Evolution. *Stat. Comput.* 16, 239–249.
//! * Nelson, B., Ford, E. B. & Payne, M. J. (2014). RUN DMC: an efficient, parallel code for
//!   analyzing radial velocity observations using N-body integrations and differential
//!   evolution Markov chain Monte Carlo. *ApJS* 210, 11.
//! * Vehtari, A., Gelman, A., Simpson, D., Carpenter, B. & Bürkner, P.-C. (2021).
//!   Rank-normalization, folding, and localization: An improved R-hat for assessing
//!   convergence of MCMC. *Bayesian Analysis* 16(2), 667–718.
//! * Sokal, A. (1997). Monte Carlo methods in statistical mechanics: foundations and new
//!   algorithms. In *Functional Integration*, Springer.

pub mod checkpoint;
pub mod cmdstan;
pub mod config;
pub mod counts;
pub mod density;
pub mod diagnostics;
pub mod driver;
pub mod ensemble;
pub mod error;
pub mod exact_f64;
pub mod independence;
mod moves;
pub mod storage;

#[cfg(test)]
mod tests;

/// The random number generator of every ensemble.
pub type SampleRng = rand_chacha::ChaCha8Rng;

pub use checkpoint::{Checkpoint, CheckpointError, CHECKPOINT_FORMAT};
pub use cmdstan::{read_cmdstan_csv, CmdStanCsv, CmdStanRun};
pub use config::{default_walkers, ConfigError, Move, RunConfig, StopCheck, StopRule};
pub use counts::{ChainStats, FailureRecord, Phase, PhaseStats};
pub use density::{Evaluation, LogDensity, LogDensityError};
pub use diagnostics::{
    DiagnosticThresholds, DiagnosticWarning, Draws, Series, Summary, SummaryRow,
};
pub use driver::{IterationInfo, Progress, RunReport, RunStatus, Sampler, VERSION};
pub use ensemble::{chain_rng, EnsembleState, Initialization};
pub use error::SampleError;
pub use storage::{
    ChainTrace, ColumnNames, MemoryStorage, RunInfo, Storage, StorageError, StoredStep, WalkerDraw,
};
