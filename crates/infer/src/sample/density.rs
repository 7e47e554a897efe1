//! The log-density interface the sampler calls (modelled on nuts-rs `CpuLogpFunc`).
//!
//! The sampler works in the *unconstrained* space: the density receives an unconstrained point
//! `x` (length [`LogDensity::dim`]) and returns the log posterior density there (including any
//! log-Jacobian of the caller's transform) together with an optional *blob* of derived
//! quantities (restitution coefficients, posterior-predictive observations, ...) computed by
//! the same, expensive, forward simulation. Blobs of accepted points are stored next to the
//! draws, so they are never recomputed.

use std::error::Error as StdError;

/// The value of the log density at one point, with its derived quantities ("blob").
///
/// A log density of `f64::NEG_INFINITY` means "outside the support": the proposal is
/// rejected and counted. `NaN` and `+inf` are programming errors and abort the run with
/// [`crate::sample::SampleError::NonFiniteLogDensity`].
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// Log posterior density at the point (unconstrained space), up to an additive constant.
    pub log_density: f64,
    /// Derived quantities at the point; its length must equal [`LogDensity::blob_len`].
    pub blob: Vec<f64>,
}

impl Evaluation {
    /// An evaluation without derived quantities.
    pub fn new(log_density: f64) -> Self {
        Self {
            log_density,
            blob: Vec::new(),
        }
    }

    /// An evaluation with derived quantities.
    pub fn with_blob(log_density: f64, blob: Vec<f64>) -> Self {
        Self { log_density, blob }
    }

    /// A point outside the support (log density `-inf`, empty blob).
    pub fn outside_support() -> Self {
        Self::new(f64::NEG_INFINITY)
    }
}

impl From<f64> for Evaluation {
    fn from(log_density: f64) -> Self {
        Self::new(log_density)
    }
}

/// A failed evaluation of the log density.
///
/// As in nuts-rs (`LogpError::is_recoverable`), a failure says whether the sampler may go on:
/// a [`Recoverable`](LogDensityError::Recoverable) failure (for example the granular-crystal
/// simulation diverged at this parameter value) rejects the proposal, is counted in the run
/// statistics and its location is recorded; a [`Fatal`](LogDensityError::Fatal) failure
/// aborts the run with this error as the source.
#[derive(Debug, thiserror::Error)]
pub enum LogDensityError {
    /// The point cannot be evaluated, but the sampler may reject it and continue.
    #[error("recoverable log-density failure: {reason}")]
    Recoverable {
        /// Why the evaluation failed (stored with the failure record).
        reason: String,
    },
    /// The evaluation failed in a way that makes further sampling meaningless.
    #[error("fatal log-density failure: {reason}")]
    Fatal {
        /// What went wrong.
        reason: String,
        /// The underlying error, if any.
        #[source]
        source: Option<Box<dyn StdError + Send + Sync + 'static>>,
    },
}

impl LogDensityError {
    /// A recoverable failure with a reason.
    pub fn recoverable(reason: impl Into<String>) -> Self {
        Self::Recoverable {
            reason: reason.into(),
        }
    }

    /// A fatal failure with a reason and no underlying error.
    pub fn fatal(reason: impl Into<String>) -> Self {
        Self::Fatal {
            reason: reason.into(),
            source: None,
        }
    }

    /// A fatal failure caused by another error.
    pub fn fatal_from(
        reason: impl Into<String>,
        source: impl Into<Box<dyn StdError + Send + Sync + 'static>>,
    ) -> Self {
        Self::Fatal {
            reason: reason.into(),
            source: Some(source.into()),
        }
    }

    /// Whether the sampler may reject the point and continue.
    pub fn is_recoverable(&self) -> bool {
        matches!(self, Self::Recoverable { .. })
    }
}

/// A log posterior density on the unconstrained space, evaluated in parallel (hence `Sync`).
///
/// Only [`dim`](LogDensity::dim) and [`log_density`](LogDensity::log_density) are required.
///
/// ```
/// use beadfit_infer::sample::{Evaluation, LogDensity, LogDensityError};
///
/// /// Standard normal in 2-D whose blob is the squared radius.
/// struct Radius;
/// impl LogDensity for Radius {
///     fn dim(&self) -> usize { 2 }
///     fn blob_len(&self) -> usize { 1 }
///     fn log_density(&self, x: &[f64]) -> Result<Evaluation, LogDensityError> {
///         let r2 = x[0] * x[0] + x[1] * x[1];
///         Ok(Evaluation::with_blob(-0.5 * r2, vec![r2]))
///     }
/// }
/// assert_eq!(Radius.log_density(&[1.0, 1.0]).unwrap().blob, vec![2.0]);
/// ```
pub trait LogDensity: Sync {
    /// Number of unconstrained parameters.
    fn dim(&self) -> usize;

    /// Number of derived quantities returned in every [`Evaluation::blob`] (default 0).
    fn blob_len(&self) -> usize {
        0
    }

    /// Log density (and blob) at the unconstrained point `x` (`x.len() == self.dim()`).
    fn log_density(&self, x: &[f64]) -> Result<Evaluation, LogDensityError>;

    /// The caller-provided map from the unconstrained point to the values that are stored
    /// (user/constrained space, e.g. `E = exp(x[0])` in Pa), like nuts-rs `expand_vector`.
    /// Only called for stored draws. Default: the identity.
    fn user_values(&self, x: &[f64]) -> Vec<f64> {
        x.to_vec()
    }
}

impl<T: LogDensity + ?Sized> LogDensity for &T {
    fn dim(&self) -> usize {
        (**self).dim()
    }
    fn blob_len(&self) -> usize {
        (**self).blob_len()
    }
    fn log_density(&self, x: &[f64]) -> Result<Evaluation, LogDensityError> {
        (**self).log_density(x)
    }
    fn user_values(&self, x: &[f64]) -> Vec<f64> {
        (**self).user_values(x)
    }
}
