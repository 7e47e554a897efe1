//! Errors of the solver module.
//!
//! Numerical outcomes (converged, hit the iteration limit, the QP subproblem kept failing)
//! are statuses ([`FitStatus`](super::FitStatus)), not errors. Errors are for inputs that
//! cannot be fitted at all and for fatal evaluation failures.

use std::error::Error as StdError;

/// Everything that stops a fit from producing a [`FitOutcome`](super::FitOutcome).
#[derive(Debug, thiserror::Error)]
pub enum SolverError {
    /// Lower and upper bound vectors of different lengths.
    #[error("bounds have different lengths: {lower} lower, {upper} upper")]
    BoundsLengthMismatch {
        /// Length of the lower-bound vector.
        lower: usize,
        /// Length of the upper-bound vector.
        upper: usize,
    },

    /// A bound pair that does not describe a box with a non-empty interior.
    #[error(
        "invalid bounds for parameter {index}: [{lower}, {upper}] (need lower < upper, no NaN)"
    )]
    InvalidBound {
        /// Parameter index.
        index: usize,
        /// The lower bound given.
        lower: f64,
        /// The upper bound given.
        upper: f64,
    },

    /// Two sizes that must agree do not.
    #[error("dimension mismatch for {what}: expected {expected}, got {got}")]
    DimensionMismatch {
        /// Which quantity.
        what: &'static str,
        /// The size it should have.
        expected: usize,
        /// The size it has.
        got: usize,
    },

    /// A start point outside the box (or not finite).
    #[error("start value {value} of parameter {index} is not inside [{lower}, {upper}]")]
    StartOutsideBounds {
        /// Parameter index.
        index: usize,
        /// The offending start value.
        value: f64,
        /// Its lower bound.
        lower: f64,
        /// Its upper bound.
        upper: f64,
    },

    /// No start point was configured on the argmin state (`state.param(x0)`).
    #[error("no start point: configure the executor's state with `param(x0)`")]
    MissingStart,

    /// The residuals could not be evaluated at the start point (recoverable failure there,
    /// but there is no accepted point to fall back to).
    #[error("the residuals could not be evaluated at the start point {x:?}: {reason}")]
    StartEvaluationFailed {
        /// The start point.
        x: Vec<f64>,
        /// Why the evaluation was rejected.
        reason: String,
    },

    /// A Jacobian column could not be evaluated at the start point on either side.
    #[error("Jacobian column {column} could not be evaluated at the start point {x:?}: {reason}")]
    StartJacobianFailed {
        /// The start point.
        x: Vec<f64>,
        /// The column (parameter) that failed.
        column: usize,
        /// Why the last evaluation was rejected.
        reason: String,
    },

    /// The problem reported a fatal error: the fit is aborted. `source` is the problem's
    /// own error (downcast it to recover the typed value).
    #[error("fatal evaluation error at x = {x:?}: {source}")]
    FatalEvaluation {
        /// Where the evaluation was attempted.
        x: Vec<f64>,
        /// The problem's error.
        #[source]
        source: Box<dyn StdError + Send + Sync + 'static>,
    },

    /// The problem returned a residual vector of the wrong length.
    #[error("residual vector has length {got}, but the problem declares {expected}")]
    ResidualLengthMismatch {
        /// `n_residuals()`.
        expected: usize,
        /// The length returned.
        got: usize,
    },

    /// `typical_magnitude(index)` was not positive and finite.
    #[error("typical magnitude of parameter {index} must be positive and finite, got {value}")]
    InvalidTypicalMagnitude {
        /// Parameter index.
        index: usize,
        /// The value returned.
        value: f64,
    },

    /// A finite-difference step given was not positive and finite.
    #[error(
        "finite-difference step of parameter {index} must be positive and finite, got {value}"
    )]
    InvalidStep {
        /// Parameter index.
        index: usize,
        /// The step given.
        value: f64,
    },

    /// A setting outside its valid range.
    #[error("invalid setting `{name}` = {value}: {requirement}")]
    InvalidSetting {
        /// Field name (dotted for nested settings).
        name: &'static str,
        /// The value, formatted.
        value: String,
        /// What it must satisfy.
        requirement: &'static str,
    },

    /// Clarabel rejected the QP data or settings (a bug, not a numerical outcome).
    #[error("the QP subproblem could not be set up: {message}")]
    QpSetup {
        /// Clarabel's message.
        message: String,
    },

    /// Drawing uniform starts needs finite bounds.
    #[error("parameter {index} has an infinite bound; uniform starts need finite bounds")]
    InfiniteBound {
        /// Parameter index.
        index: usize,
    },

    /// `multi_start` was given no start points.
    #[error("multi-start needs at least one start point")]
    NoStarts,

    /// Every start of a multi-start failed; the first failure (by start index) is kept.
    #[error("all {count} starts failed; start 0 failed with: {first}")]
    AllStartsFailed {
        /// Number of starts.
        count: usize,
        /// The error of start 0.
        first: Box<SolverError>,
    },

    /// An error from argmin's executor that did not come from this module.
    #[error("optimisation framework error: {message}")]
    Framework {
        /// argmin's message.
        message: String,
    },
}

impl SolverError {
    /// `true` for errors that should abort a whole calibration (a fatal evaluation error or
    /// a malformed problem), as opposed to a bad start that another start may not share.
    pub fn is_fatal(&self) -> bool {
        matches!(
            self,
            SolverError::FatalEvaluation { .. }
                | SolverError::ResidualLengthMismatch { .. }
                | SolverError::QpSetup { .. }
                | SolverError::Framework { .. }
        )
    }

    /// Recovers a `SolverError` from argmin's error type (an `anyhow::Error`).
    pub(crate) fn from_framework(error: argmin::core::Error) -> Self {
        match error.downcast::<SolverError>() {
            Ok(e) => e,
            Err(other) => SolverError::Framework {
                message: format!("{other:#}"),
            },
        }
    }
}
