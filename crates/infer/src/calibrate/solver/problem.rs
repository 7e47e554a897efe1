//! The least-squares problem seen by the solvers: a residual vector, box bounds, and
//! evaluation failures that say whether they are recoverable.

use super::error::SolverError;
use super::Vector;
use std::error::Error as StdError;

/// A failed residual evaluation that knows whether the solver may carry on.
///
/// Modelled on nuts-rs' `LogpError`: a simulation that diverged at a trial point is
/// *recoverable* (the point is rejected: a rejected step for Levenberg–Marquardt, `+inf`
/// cost for Nelder–Mead), anything else (I/O, a broken setup, a bug) is *fatal* and aborts
/// the fit with [`SolverError::FatalEvaluation`], which carries this error as its source.
pub trait EvalFailure: StdError + Send + Sync + 'static {
    /// `true` if the point should merely be rejected, `false` if the fit must abort.
    fn is_recoverable(&self) -> bool;
}

/// A ready-made evaluation error for problems that need nothing more specific.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EvalError {
    /// The model could not be evaluated at this point (e.g. the simulation diverged);
    /// the point is rejected and the fit continues.
    #[error("evaluation failed at this point (recoverable): {reason}")]
    Failed {
        /// What went wrong, for the record.
        reason: String,
    },
    /// The model cannot be evaluated at all; the fit aborts.
    #[error("fatal evaluation error: {reason}")]
    Fatal {
        /// What went wrong.
        reason: String,
    },
}

impl EvalFailure for EvalError {
    fn is_recoverable(&self) -> bool {
        matches!(self, EvalError::Failed { .. })
    }
}

/// A weighted nonlinear least-squares problem: minimise `‖r(x)‖²` over a box.
///
/// `x` lives in an internal, well-scaled parameter space (each component of order one,
/// e.g. `log E` and a logistic transform of `alpha`), which is what makes the default
/// finite-difference steps and tolerances meaningful. The residuals must already be
/// weighted, `r_i = (sim_i - obs_i) / sigma_i`, so that `‖r‖²` is the chi-square.
///
/// The trait is `Sync` because Jacobian columns and multi-start fits are evaluated in
/// parallel with rayon; an implementation that caches must use thread-safe interior
/// mutability and must return the same residuals for the same `x` (determinism).
pub trait ResidualProblem: Sync {
    /// The error an evaluation can return; see [`EvalFailure`].
    type Error: EvalFailure;

    /// Number of parameters `n` (length of `x`).
    fn n_params(&self) -> usize;

    /// Number of residuals `m` (length of `r(x)`).
    fn n_residuals(&self) -> usize;

    /// The weighted residual vector `r(x)` of length [`n_residuals`](Self::n_residuals).
    ///
    /// A vector containing NaN or ±inf is treated by the solvers as a recoverable failed
    /// evaluation; a vector of the wrong length is a fatal error
    /// ([`SolverError::ResidualLengthMismatch`]).
    fn residuals(&self, x: &Vector) -> Result<Vector, Self::Error>;

    /// Typical magnitude of parameter `index`, used for finite-difference steps
    /// `h_j = step * max(|x_j|, typical_j)` near `x_j = 0`. Must be positive and finite.
    /// Default: `1.0`, right for a well-scaled internal space.
    fn typical_magnitude(&self, _index: usize) -> f64 {
        1.0
    }
}

impl<T: ResidualProblem + ?Sized> ResidualProblem for &T {
    type Error = T::Error;

    fn n_params(&self) -> usize {
        (**self).n_params()
    }

    fn n_residuals(&self) -> usize {
        (**self).n_residuals()
    }

    fn residuals(&self, x: &Vector) -> Result<Vector, Self::Error> {
        (**self).residuals(x)
    }

    fn typical_magnitude(&self, index: usize) -> f64 {
        (**self).typical_magnitude(index)
    }
}

/// Validated box bounds `lower_j <= x_j <= upper_j` in the internal parameter space.
///
/// Either side may be infinite (`f64::NEG_INFINITY` / `f64::INFINITY`), but each box must
/// have a non-empty interior (`lower_j < upper_j`): a parameter that is fixed should be
/// removed from the problem instead.
#[derive(Debug, Clone, PartialEq)]
pub struct Bounds {
    lower: Vec<f64>,
    upper: Vec<f64>,
}

impl Bounds {
    /// Checks and builds the bounds.
    ///
    /// # Errors
    /// [`SolverError::BoundsLengthMismatch`] if the vectors differ in length;
    /// [`SolverError::InvalidBound`] if a bound is NaN, `lower_j >= upper_j`,
    /// `lower_j = +inf` or `upper_j = -inf`.
    pub fn new(lower: Vec<f64>, upper: Vec<f64>) -> Result<Self, SolverError> {
        if lower.len() != upper.len() {
            return Err(SolverError::BoundsLengthMismatch {
                lower: lower.len(),
                upper: upper.len(),
            });
        }
        for (index, (&l, &u)) in lower.iter().zip(upper.iter()).enumerate() {
            // NaN fails `l < u`; so do equal bounds.
            let ok = l < u && l != f64::INFINITY && u != f64::NEG_INFINITY;
            if !ok {
                return Err(SolverError::InvalidBound {
                    index,
                    lower: l,
                    upper: u,
                });
            }
        }
        Ok(Self { lower, upper })
    }

    /// No bounds on any of the `n` parameters.
    pub fn unbounded(n: usize) -> Self {
        Self {
            lower: vec![f64::NEG_INFINITY; n],
            upper: vec![f64::INFINITY; n],
        }
    }

    /// Number of parameters.
    pub fn len(&self) -> usize {
        self.lower.len()
    }

    /// `true` for zero parameters.
    pub fn is_empty(&self) -> bool {
        self.lower.is_empty()
    }

    /// Lower bounds.
    pub fn lower(&self) -> &[f64] {
        &self.lower
    }

    /// Upper bounds.
    pub fn upper(&self) -> &[f64] {
        &self.upper
    }

    /// `true` if every bound is finite (needed to draw uniform starts).
    pub fn is_finite(&self) -> bool {
        self.lower
            .iter()
            .chain(self.upper.iter())
            .all(|b| b.is_finite())
    }

    /// `true` if `x` has the right length, is finite and lies inside the box.
    pub fn contains(&self, x: &[f64]) -> bool {
        x.len() == self.len()
            && x.iter()
                .zip(self.lower.iter().zip(self.upper.iter()))
                .all(|(&v, (&l, &u))| v.is_finite() && l <= v && v <= u)
    }

    /// Componentwise projection of `x` onto the box.
    pub fn clamp(&self, x: &Vector) -> Vector {
        Vector::from_iterator(
            x.len(),
            x.iter()
                .zip(self.lower.iter().zip(self.upper.iter()))
                .map(|(&v, (&l, &u))| v.clamp(l, u)),
        )
    }

    /// Checks that `x` is a valid start: right length, finite, inside the box.
    pub(crate) fn check_start(&self, x: &[f64]) -> Result<(), SolverError> {
        if x.len() != self.len() {
            return Err(SolverError::DimensionMismatch {
                what: "start point",
                expected: self.len(),
                got: x.len(),
            });
        }
        for (index, &value) in x.iter().enumerate() {
            let (lower, upper) = (self.lower[index], self.upper[index]);
            if !(value.is_finite() && lower <= value && value <= upper) {
                return Err(SolverError::StartOutsideBounds {
                    index,
                    value,
                    lower,
                    upper,
                });
            }
        }
        Ok(())
    }
}

/// Why one evaluation of `r(x)` did not give a usable residual vector.
#[derive(Debug)]
pub(crate) enum EvalIssue {
    /// Recoverable: reject the point.
    Rejected { reason: String },
    /// The problem's own fatal error.
    Fatal {
        source: Box<dyn StdError + Send + Sync + 'static>,
    },
    /// The residual vector has the wrong length (fatal: a bug in the problem).
    WrongLength { expected: usize, got: usize },
}

impl EvalIssue {
    /// `Ok(reason)` if the point may simply be rejected, otherwise the error (at `x`)
    /// the fit aborts with.
    pub(crate) fn recoverable_or_abort(self, x: &Vector) -> Result<String, SolverError> {
        match self {
            EvalIssue::Rejected { reason } => Ok(reason),
            EvalIssue::Fatal { source } => Err(SolverError::FatalEvaluation {
                x: x.iter().copied().collect(),
                source,
            }),
            EvalIssue::WrongLength { expected, got } => {
                Err(SolverError::ResidualLengthMismatch { expected, got })
            }
        }
    }
}

/// Evaluates `r(x)` and sorts the outcome into usable / rejected / fatal.
pub(crate) fn evaluate<P: ResidualProblem + ?Sized>(
    problem: &P,
    x: &Vector,
) -> Result<Vector, EvalIssue> {
    match problem.residuals(x) {
        Ok(r) => {
            let expected = problem.n_residuals();
            if r.len() != expected {
                return Err(EvalIssue::WrongLength {
                    expected,
                    got: r.len(),
                });
            }
            if let Some(index) = r.iter().position(|v| !v.is_finite()) {
                return Err(EvalIssue::Rejected {
                    reason: format!("residual {index} is not finite ({})", r[index]),
                });
            }
            Ok(r)
        }
        Err(e) if e.is_recoverable() => Err(EvalIssue::Rejected {
            reason: e.to_string(),
        }),
        Err(e) => Err(EvalIssue::Fatal {
            source: Box::new(e),
        }),
    }
}
