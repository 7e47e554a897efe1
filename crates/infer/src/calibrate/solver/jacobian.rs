//! Finite-difference Jacobian of the residual vector, columns evaluated in parallel.
//!
//! Step for column `j`: `h_j = step * max(|x_j|, typical_j)` with `step = eps^(1/2)` for
//! forward and `eps^(1/3)` for central differences by default (Nocedal & Wright,
//! *Numerical Optimization*, 2nd ed., §8.1). The step actually used is the representable
//! difference `(x_j + h_j) - x_j`, which removes one rounding error from the quotient.
//!
//! Bounds are never crossed: a forward step that would leave the box is taken backwards
//! (inwards); a central difference that does not fit uses the one-sided three-point
//! formula `(-3 r(x) + 4 r(x + h) - r(x + 2h)) / 2h` (second order too) in the inward
//! direction; if the box is narrower than the step, the step is shrunk to fit.
//!
//! A recoverable failure at a difference point falls back to a first-order difference
//! with any point that did succeed, else to one point on the other side; only if that
//! fails too is the column reported as failed.
//!
//! Determinism: each column is computed independently from `x` and `r(x)` and placed by
//! its index (rayon's indexed `collect`); nothing is reduced across threads, so the
//! Jacobian is bit-identical for any number of threads.

use super::error::SolverError;
use super::problem::{evaluate, Bounds, EvalIssue, ResidualProblem};
use super::settings::FiniteDifference;
use super::{Matrix, Vector};
use rayon::prelude::*;
use std::error::Error as StdError;

/// Why a finite-difference Jacobian could not be formed.
#[derive(Debug, thiserror::Error)]
pub enum JacobianError {
    /// Every difference point tried for this column was rejected (recoverable failures).
    #[error("Jacobian column {column} could not be evaluated at x = {x:?}: {reason}")]
    ColumnFailed {
        /// The column (parameter) index.
        column: usize,
        /// The point at which the Jacobian was requested.
        x: Vec<f64>,
        /// Why the last point was rejected.
        reason: String,
    },
    /// The problem reported a fatal error at a difference point.
    #[error("fatal evaluation error in Jacobian column {column} at x = {x:?}: {source}")]
    Fatal {
        /// The column (parameter) index.
        column: usize,
        /// The difference point.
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
    /// `x`, `r(x)` or the bounds do not match the problem's dimensions.
    #[error(
        "finite-difference step of parameter {index} must be positive and finite, got {value}"
    )]
    InvalidStep {
        /// Parameter index.
        index: usize,
        /// The step given.
        value: f64,
    },
    #[error("dimension mismatch for {what}: expected {expected}, got {got}")]
    DimensionMismatch {
        /// Which quantity.
        what: &'static str,
        /// The size it should have.
        expected: usize,
        /// The size it has.
        got: usize,
    },
}

/// A Jacobian attempt: the result and the residual evaluations it spent (which are spent
/// whether or not the Jacobian could be formed).
#[derive(Debug)]
pub struct JacobianEvaluation {
    /// The `m × n` Jacobian `∂r_i/∂x_j`, or why it could not be formed.
    pub result: Result<Matrix, JacobianError>,
    /// Residual evaluations made (including failed ones).
    pub evaluations: u64,
    /// Of those, how many were rejected (recoverable failures or non-finite residuals).
    pub failed_evaluations: u64,
}

/// One column's outcome and cost.
struct Column {
    result: Result<Vector, JacobianError>,
    evaluations: u64,
    failed: u64,
}

/// Finite-difference Jacobian of `problem` at `x`, where `r0 = r(x)` is already known.
///
/// `relative_step` is the `step` of `h_j = step * max(|x_j|, typical_j)` (see the module
/// documentation and [`FiniteDifference::default_relative_step`]). Columns are evaluated
/// in parallel in the current rayon pool; the result does not depend on the pool size.
pub fn finite_difference_jacobian<P: ResidualProblem + ?Sized>(
    problem: &P,
    x: &Vector,
    r0: &Vector,
    bounds: &Bounds,
    kind: FiniteDifference,
    relative_step: f64,
) -> JacobianEvaluation {
    // Dimensions are checked by `jacobian_with_steps`; a short `x` gives short steps,
    // which it reports as the mismatch of `x`.
    let mut steps = Vec::with_capacity(x.len());
    for (j, xj) in x.iter().enumerate().take(problem.n_params()) {
        let typical = problem.typical_magnitude(j);
        if !(typical.is_finite() && typical > 0.0) {
            return JacobianEvaluation {
                result: Err(JacobianError::InvalidTypicalMagnitude {
                    index: j,
                    value: typical,
                }),
                evaluations: 0,
                failed_evaluations: 0,
            };
        }
        steps.push(relative_step * xj.abs().max(typical));
    }
    jacobian_with_steps(problem, x, r0, bounds, kind, &steps)
}

/// Finite-difference Jacobian of `problem` at `x` (`r0 = r(x)`) with the absolute step
/// `steps[j]` for parameter `j` (steps must be finite and > 0; a step that would cross a
/// bound is taken on the other side, as in [`finite_difference_jacobian`]).
///
/// For a covariance, choose the steps from the width the covariance describes
/// ([`curvature_steps`]): a step far below it resolves the integrator's tolerance noise
/// and the kinks of a sampled operator instead of the objective's curvature over the
/// posterior's width.
pub fn jacobian_with_steps<P: ResidualProblem + ?Sized>(
    problem: &P,
    x: &Vector,
    r0: &Vector,
    bounds: &Bounds,
    kind: FiniteDifference,
    steps: &[f64],
) -> JacobianEvaluation {
    let fail = |e: JacobianError| JacobianEvaluation {
        result: Err(e),
        evaluations: 0,
        failed_evaluations: 0,
    };
    let n = problem.n_params();
    let m = problem.n_residuals();
    for (what, got, expected) in [
        ("x", x.len(), n),
        ("bounds", bounds.len(), n),
        ("r(x)", r0.len(), m),
        ("steps", steps.len(), n),
    ] {
        if got != expected {
            return fail(JacobianError::DimensionMismatch {
                what,
                expected,
                got,
            });
        }
    }
    if let Some((index, &value)) = steps
        .iter()
        .enumerate()
        .find(|(_, h)| !(h.is_finite() && **h > 0.0))
    {
        return fail(JacobianError::InvalidStep { index, value });
    }

    let columns: Vec<Column> = (0..n)
        .into_par_iter()
        .map(|j| {
            let mut col = ColumnWork {
                problem,
                x,
                r0,
                j,
                lower: bounds.lower()[j],
                upper: bounds.upper()[j],
                evaluations: 0,
                failed: 0,
                last_reason: String::new(),
            };
            let result = match kind {
                FiniteDifference::Forward => col.forward(steps[j]),
                FiniteDifference::Central => col.central(steps[j]),
            };
            Column {
                result,
                evaluations: col.evaluations,
                failed: col.failed,
            }
        })
        .collect();

    let evaluations = columns.iter().map(|c| c.evaluations).sum();
    let failed_evaluations = columns.iter().map(|c| c.failed).sum();
    let mut jac = Matrix::zeros(m, n);
    // A fatal error anywhere wins over a recoverable one; ties go to the lowest column.
    let mut first_fatal = None;
    let mut first_failed = None;
    for (j, c) in columns.into_iter().enumerate() {
        match c.result {
            Ok(v) => jac.set_column(j, &v),
            Err(e @ JacobianError::ColumnFailed { .. }) => {
                first_failed.get_or_insert(e);
            }
            Err(e) => {
                first_fatal.get_or_insert(e);
            }
        }
    }
    let first_error = first_fatal.or(first_failed);
    JacobianEvaluation {
        result: match first_error {
            None => Ok(jac),
            Some(e) => Err(e),
        },
        evaluations,
        failed_evaluations,
    }
}

/// Steps for a covariance's Jacobian: `fraction` of each parameter's standard error
/// `sd[j]` (from a first covariance), but at least `min_relative * max(|x_j|, typical_j)`.
pub fn curvature_steps<P: ResidualProblem + ?Sized>(
    problem: &P,
    x: &Vector,
    sd: &[f64],
    fraction: f64,
    min_relative: f64,
) -> Vec<f64> {
    (0..x.len())
        .map(|j| {
            let floor = min_relative * x[j].abs().max(problem.typical_magnitude(j));
            let h = fraction * sd.get(j).copied().unwrap_or(0.0);
            if h.is_finite() && h > floor {
                h
            } else {
                floor
            }
        })
        .collect()
}

/// The working data of one column.
struct ColumnWork<'a, P: ?Sized> {
    problem: &'a P,
    x: &'a Vector,
    r0: &'a Vector,
    j: usize,
    lower: f64,
    upper: f64,
    evaluations: u64,
    failed: u64,
    last_reason: String,
}

/// A successful difference point: signed offset actually applied, and `r` there.
struct Point {
    offset: f64,
    r: Vector,
}

impl<P: ResidualProblem + ?Sized> ColumnWork<'_, P> {
    /// Room to move up / down from `x_j` inside the box.
    fn room(&self) -> (f64, f64) {
        let xj = self.x[self.j];
        (self.upper - xj, xj - self.lower)
    }

    /// Evaluates `r` at `x + offset e_j`. `Ok(None)` is a rejected point.
    fn point(&mut self, offset: f64) -> Result<Option<Point>, JacobianError> {
        let xj = self.x[self.j];
        let target = (xj + offset).clamp(self.lower, self.upper);
        let offset = target - xj;
        if offset == 0.0 {
            self.last_reason = "no room for a finite-difference step".to_string();
            return Ok(None);
        }
        let mut xt = self.x.clone();
        xt[self.j] = target;
        self.evaluations += 1;
        match evaluate(self.problem, &xt) {
            Ok(r) => Ok(Some(Point { offset, r })),
            Err(EvalIssue::Rejected { reason }) => {
                self.failed += 1;
                self.last_reason = reason;
                Ok(None)
            }
            Err(EvalIssue::Fatal { source }) => Err(JacobianError::Fatal {
                column: self.j,
                x: xt.iter().copied().collect(),
                source,
            }),
            Err(EvalIssue::WrongLength { expected, got }) => {
                Err(JacobianError::ResidualLengthMismatch { expected, got })
            }
        }
    }

    fn first_order(&self, p: &Point) -> Vector {
        (&p.r - self.r0) / p.offset
    }

    fn failed_column(&self) -> JacobianError {
        JacobianError::ColumnFailed {
            column: self.j,
            x: self.x.iter().copied().collect(),
            reason: self.last_reason.clone(),
        }
    }

    /// Offset for a one-sided step of nominal size `h`: `+h` if it fits, else `-h` if it
    /// fits, else the whole room on the roomier side.
    fn one_sided(&self, h: f64) -> f64 {
        let (up, down) = self.room();
        if h <= up {
            h
        } else if h <= down {
            -h
        } else if up >= down {
            up
        } else {
            -down
        }
    }

    /// Fallback: one point on the side opposite to `tried`, as far as `h` or the room.
    fn other_side(&mut self, tried: f64, h: f64) -> Result<Vector, JacobianError> {
        let (up, down) = self.room();
        let offset = if tried > 0.0 { -h.min(down) } else { h.min(up) };
        match self.point(offset)? {
            Some(p) => Ok(self.first_order(&p)),
            None => Err(self.failed_column()),
        }
    }

    fn forward(&mut self, h: f64) -> Result<Vector, JacobianError> {
        let offset = self.one_sided(h);
        match self.point(offset)? {
            Some(p) => Ok(self.first_order(&p)),
            None => self.other_side(offset, h),
        }
    }

    fn central(&mut self, h: f64) -> Result<Vector, JacobianError> {
        let (up, down) = self.room();
        if h <= up && h <= down {
            let plus = self.point(h)?;
            let minus = self.point(-h)?;
            return match (plus, minus) {
                (Some(p), Some(q)) => Ok((&p.r - &q.r) / (p.offset - q.offset)),
                (Some(p), None) | (None, Some(p)) => Ok(self.first_order(&p)),
                (None, None) => Err(self.failed_column()),
            };
        }
        // One-sided three-point formula, inwards.
        let (sign, h) = if 2.0 * h <= up {
            (1.0, h)
        } else if 2.0 * h <= down {
            (-1.0, h)
        } else if up >= down {
            (1.0, 0.5 * up)
        } else {
            (-1.0, 0.5 * down)
        };
        let Some(p1) = self.point(sign * h)? else {
            return self.other_side(sign * h, h);
        };
        let Some(p2) = self.point(2.0 * p1.offset)? else {
            return Ok(self.first_order(&p1));
        };
        // Derivative at 0 of the quadratic through (0, r0), (a, r1), (b, r2).
        let (a, b) = (p1.offset, p2.offset);
        let c0 = -(a + b) / (a * b);
        let c1 = b / (a * (b - a));
        let c2 = -a / (b * (b - a));
        Ok(self.r0 * c0 + &p1.r * c1 + &p2.r * c2)
    }
}

impl From<JacobianError> for SolverError {
    /// A failed column becomes [`SolverError::StartJacobianFailed`]: the solver only lets
    /// it abort a fit at the start point (elsewhere it is a rejected step).
    fn from(e: JacobianError) -> Self {
        match e {
            JacobianError::ColumnFailed { column, x, reason } => {
                SolverError::StartJacobianFailed { x, column, reason }
            }
            JacobianError::Fatal { x, source, .. } => SolverError::FatalEvaluation { x, source },
            JacobianError::ResidualLengthMismatch { expected, got } => {
                SolverError::ResidualLengthMismatch { expected, got }
            }
            JacobianError::InvalidTypicalMagnitude { index, value } => {
                SolverError::InvalidTypicalMagnitude { index, value }
            }
            JacobianError::InvalidStep { index, value } => {
                SolverError::InvalidStep { index, value }
            }
            JacobianError::DimensionMismatch {
                what,
                expected,
                got,
            } => SolverError::DimensionMismatch {
                what,
                expected,
                got,
            },
        }
    }
}
