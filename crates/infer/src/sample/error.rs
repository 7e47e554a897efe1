//! Errors of the `sample` module (typed, with data; the CLI adds context with `anyhow`).

use super::checkpoint::CheckpointError;
use super::config::ConfigError;
use super::density::LogDensityError;
use super::storage::StorageError;

/// Why a sampler could not be built, stepped or run.
///
/// Rejected proposals (log density `-inf`, recoverable failures) are *not* errors: they are
/// counted in [`crate::sample::ChainStats`].
#[derive(Debug, thiserror::Error)]
pub enum SampleError {
    /// The run configuration is invalid.
    #[error("invalid run configuration: {0}")]
    Config(#[from] ConfigError),
    /// A point of the initialization has the wrong length.
    #[error("initialization {what} has length {found}, expected {expected}")]
    InitDimension {
        /// Which vector (`center`, `scale`, `position`, `draw`).
        what: &'static str,
        /// Required length (the density's dimension).
        expected: usize,
        /// Length given.
        found: usize,
    },
    /// The number of user-provided initial positions is not `chains * walkers`.
    #[error("{found} initial positions given, expected chains * walkers = {expected}")]
    InitPositionsCount {
        /// `chains * walkers`.
        expected: usize,
        /// Number given.
        found: usize,
    },
    /// A ball scale is not finite and positive.
    #[error("initialization ball scale[{index}] = {scale} must be finite and > 0")]
    InvalidInitScale {
        /// Parameter index.
        index: usize,
        /// The scale.
        scale: f64,
    },
    /// A user-provided initial position has log density `-inf` or failed to evaluate.
    #[error("initial position of chain {chain}, walker {walker} is rejected: {reason}")]
    InitialPositionRejected {
        /// Ensemble index.
        chain: usize,
        /// Walker index.
        walker: usize,
        /// Why (`log density is -inf` or the failure's reason).
        reason: String,
    },
    /// No valid initial position was found for a walker within `max_init_attempts` draws.
    #[error(
        "no initial position with finite log density for chain {chain}, walker {walker} \
         after {attempts} draws (last: {last_reason}); start closer to the mode or widen \
         the support"
    )]
    InitializationFailed {
        /// Ensemble index.
        chain: usize,
        /// Walker index.
        walker: usize,
        /// Draws tried.
        attempts: u32,
        /// Why the last draw was refused.
        last_reason: String,
    },
    /// All walkers of an ensemble share the same value of a parameter, so the affine moves
    /// can never change it.
    #[error(
        "initial ensemble of chain {chain} is degenerate: every walker has parameter \
         {parameter} = {value}"
    )]
    DegenerateEnsemble {
        /// Ensemble index.
        chain: usize,
        /// Parameter index.
        parameter: usize,
        /// The common value.
        value: f64,
    },
    /// The independence move's proposal could not be fitted to the warmup (at the end of
    /// warmup, before any sampling).
    #[error("chain {chain}: the independence move's proposal: {source}")]
    IndependenceProposal {
        /// Ensemble index.
        chain: usize,
        /// Why.
        #[source]
        source: super::independence::FitError,
    },
    /// The log density reported a fatal failure.
    #[error(
        "fatal log-density failure in chain {chain}, walker {walker} ({}) at {point:?}",
        match iteration {
            Some(i) => format!("iteration {i}"),
            None => "initialization".to_string(),
        }
    )]
    FatalLogDensity {
        /// Ensemble index.
        chain: usize,
        /// Iteration (`None` during initialization).
        iteration: Option<u64>,
        /// Walker index.
        walker: usize,
        /// The unconstrained point.
        point: Vec<f64>,
        /// The failure.
        #[source]
        source: LogDensityError,
    },
    /// The log density returned `NaN` or `+inf` (a bug in the model, not a rejection).
    #[error(
        "log density is {value} (NaN or +inf) in chain {chain}, walker {walker} at {point:?}; \
         return -inf or a recoverable error for points outside the support"
    )]
    NonFiniteLogDensity {
        /// Ensemble index.
        chain: usize,
        /// Iteration (`None` during initialization).
        iteration: Option<u64>,
        /// Walker index.
        walker: usize,
        /// The value returned.
        value: f64,
        /// The unconstrained point.
        point: Vec<f64>,
    },
    /// A blob has another length than [`crate::sample::LogDensity::blob_len`].
    #[error(
        "blob of length {found} returned in chain {chain}, walker {walker}; expected {expected}"
    )]
    BlobLength {
        /// Ensemble index.
        chain: usize,
        /// Walker index.
        walker: usize,
        /// `blob_len()`.
        expected: usize,
        /// Length returned.
        found: usize,
    },
    /// The checkpoint does not fit the density or is inconsistent.
    #[error("checkpoint does not fit: {what} is {found} in the checkpoint, expected {expected}")]
    CheckpointMismatch {
        /// What differs.
        what: &'static str,
        /// Value required by the density/configuration.
        expected: String,
        /// Value in the checkpoint.
        found: String,
    },
    /// Writing the draws failed.
    #[error("storage: {0}")]
    Storage(#[from] StorageError),
    /// Reading or writing a checkpoint failed.
    #[error("checkpoint: {0}")]
    Checkpoint(#[from] CheckpointError),
}
