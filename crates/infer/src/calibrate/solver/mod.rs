//! Bounded nonlinear least squares for calibration: `min ‖r(x)‖²` over a box, where
//! each evaluation of `r` is an expensive simulation.
//!
//! # Guide
//! * Describe the problem with [`ResidualProblem`] (weighted residuals in a well-scaled
//!   internal parameter space; evaluations may fail recoverably or fatally, see
//!   [`EvalFailure`]) and the box with [`Bounds`].
//! * [`fit_bounded`] runs [`BoundedLevenbergMarquardt`] — an argmin [`Solver`](argmin::core::Solver) whose steps
//!   are box-constrained QPs solved by Clarabel — through argmin's `Executor` and returns a
//!   [`FitOutcome`]: `x*`, `χ²`, residuals, Jacobian, which parameters sit on a bound, the
//!   Gauss–Newton covariance and the counts. Anything argmin offers (observers, timeouts,
//!   checkpointing) is available by running the solver through an `Executor` yourself.
//! * [`multi_start`] fits from several starts in parallel and keeps the best;
//!   [`uniform_starts`] draws starts from a seeded RNG.
//! * [`nelder_mead_bounded`] is the derivative-free fallback.
//! * Everything is configured by one [`SolverSettings`] (serde, documented defaults).
//!
//! # Conventions
//! * **Cost** is `χ² = ‖r‖²` everywhere in this module — in [`FitOutcome::chi_square`], in
//!   argmin's state `cost`, and in Nelder–Mead — not `½‖r‖²`. The gradient stored in the
//!   argmin state is `Jᵀr`, the gradient of `½‖r‖²`.
//! * **Determinism**: Jacobian columns and multi-start fits run in parallel but are placed
//!   by index with no floating-point reduction across threads, so results are
//!   bit-identical for any rayon pool size.
//! * The module never prints; Clarabel runs with `verbose = false`.
//!
//! # Example
//! ```
//! use beadfit_infer::calibrate::solver::{
//!     fit_bounded, Bounds, EvalError, ResidualProblem, SolverSettings, Vector,
//! };
//!
//! /// Fit y = a·exp(-b·t) to exact data generated with a = 2, b = 0.5.
//! struct Decay { t: Vec<f64>, y: Vec<f64> }
//!
//! impl ResidualProblem for Decay {
//!     type Error = EvalError;
//!     fn n_params(&self) -> usize { 2 }
//!     fn n_residuals(&self) -> usize { self.t.len() }
//!     fn residuals(&self, x: &Vector) -> Result<Vector, EvalError> {
//!         Ok(Vector::from_iterator(
//!             self.t.len(),
//!             self.t.iter().zip(&self.y).map(|(t, y)| x[0] * (-x[1] * t).exp() - y),
//!         ))
//!     }
//! }
//!
//! let t: Vec<f64> = (0..10).map(|i| 0.5 * i as f64).collect();
//! let y = t.iter().map(|t| 2.0 * (-0.5 * t).exp()).collect();
//! let problem = Decay { t, y };
//! let bounds = Bounds::new(vec![0.0, 0.0], vec![10.0, 5.0])?;
//! let fit = fit_bounded(&problem, &[1.0, 1.0], &bounds, &SolverSettings::default())?;
//! assert!(fit.status.is_converged());
//! assert!((fit.x[0] - 2.0).abs() < 1e-8 && (fit.x[1] - 0.5).abs() < 1e-8);
//! # Ok::<(), beadfit_infer::calibrate::solver::SolverError>(())
//! ```

pub mod covariance;
pub mod error;
pub mod jacobian;
pub mod lm;
pub mod multistart;
pub mod neldermead;
pub mod problem;
pub mod qp;
pub mod settings;

#[cfg(test)]
mod tests;

pub use covariance::{
    gauss_newton_covariance, with_bound_parameters, Covariance, CovarianceStatus,
};
pub use error::SolverError;
pub use jacobian::{
    curvature_steps, finite_difference_jacobian, jacobian_with_steps, JacobianError,
    JacobianEvaluation,
};
pub use lm::{BoundedLevenbergMarquardt, FitCounters, FitStatus, LmState, RESIDUAL_COUNT};
pub use multistart::{multi_start, uniform_starts, MultiStartOutcome};
pub use neldermead::{nelder_mead_bounded, NelderMeadOutcome};
pub use problem::{Bounds, EvalError, EvalFailure, ResidualProblem};
pub use qp::{QpFailure, QpStatus};
pub use settings::{FiniteDifference, NelderMeadSettings, QpSettings, SolverSettings};

use argmin::core::{Executor, State, TerminationReason};
use serde::{Deserialize, Serialize};

/// Column vector of `f64` (parameters, residuals).
pub type Vector = nalgebra::DVector<f64>;

/// Dense matrix of `f64` (Jacobians, covariances).
pub type Matrix = nalgebra::DMatrix<f64>;

/// Where a parameter sits relative to its bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum AtBound {
    /// Not at a bound.
    Free,
    /// At its lower bound (within the tolerance).
    Lower,
    /// At its upper bound (within the tolerance).
    Upper,
}

/// Classifies each parameter: at its lower bound if `x_j - l_j <= tol * max(1, |l_j|)`,
/// at its upper bound likewise, the nearer one if both hold, otherwise free.
pub fn classify_bounds(x: &Vector, bounds: &Bounds, tolerance: f64) -> Vec<AtBound> {
    x.iter()
        .zip(bounds.lower().iter().zip(bounds.upper()))
        .map(|(&v, (&l, &u))| {
            let dl = v - l;
            let du = u - v;
            let near_l = l.is_finite() && dl <= tolerance * l.abs().max(1.0);
            let near_u = u.is_finite() && du <= tolerance * u.abs().max(1.0);
            match (near_l, near_u) {
                (true, true) if du < dl => AtBound::Upper,
                (true, _) => AtBound::Lower,
                (false, true) => AtBound::Upper,
                (false, false) => AtBound::Free,
            }
        })
        .collect()
}

/// The result of a bounded least-squares fit.
#[derive(Debug, Clone, PartialEq)]
pub struct FitOutcome {
    /// The solution `x*` (the last accepted point).
    pub x: Vector,
    /// `χ² = ‖r(x*)‖²` (not `½‖r‖²`).
    pub chi_square: f64,
    /// `r(x*)`.
    pub residuals: Vector,
    /// Finite-difference Jacobian at `x*` (the one the last iteration used).
    pub jacobian: Matrix,
    /// Which parameters are at a bound (within
    /// [`bound_tolerance`](SolverSettings::bound_tolerance)).
    pub at_bound: Vec<AtBound>,
    /// Gauss–Newton covariance `(JᵀJ)⁻¹` of the free parameters (see [`covariance`]).
    pub covariance: Covariance,
    /// Evaluation and step counts (`counters.evaluations` includes Jacobian columns).
    pub counters: FitCounters,
    /// Iterations run by argmin's executor.
    pub iterations: u64,
    /// Why the fit stopped.
    pub status: FitStatus,
    /// argmin's termination reason for the same event.
    pub termination_reason: TerminationReason,
    /// Final damping `λ` (relative to `DᵀD`).
    pub lambda: f64,
}

/// Fits `problem` from `x0` inside `bounds` with [`BoundedLevenbergMarquardt`], run by
/// argmin's `Executor` with `max_iters = settings.max_iterations` (Ctrl-C handling off).
///
/// Numerical outcomes (including hitting a limit) are reported in
/// [`FitOutcome::status`]; check [`FitStatus::is_converged`].
///
/// # Errors
/// Invalid settings, dimensions or start point; the start point (or its Jacobian) cannot
/// be evaluated; a fatal evaluation error anywhere ([`SolverError::FatalEvaluation`],
/// whose `source` is the problem's own error).
pub fn fit_bounded<P: ResidualProblem + ?Sized>(
    problem: &P,
    x0: &[f64],
    bounds: &Bounds,
    settings: &SolverSettings,
) -> Result<FitOutcome, SolverError> {
    settings.validate()?;
    let n = problem.n_params();
    for (what, got) in [("start point", x0.len()), ("bounds", bounds.len())] {
        if got != n {
            return Err(SolverError::DimensionMismatch {
                what,
                expected: n,
                got,
            });
        }
    }
    bounds.check_start(x0)?;
    let solver = BoundedLevenbergMarquardt::new(bounds.clone(), settings.clone())?;
    let start = Vector::from_column_slice(x0);
    let max_iters = settings.max_iterations;
    let result = Executor::new(problem, solver)
        .configure(|state: LmState| state.param(start).max_iters(max_iters))
        .ctrlc(false)
        .run()
        .map_err(SolverError::from_framework)?;

    let solver = result.solver;
    let mut state = result.state;
    let status = solver.final_status(state.get_termination_reason());
    let termination_reason = state
        .get_termination_reason()
        .cloned()
        .unwrap_or_else(|| status.termination_reason());
    let iterations = state.get_iter();
    let chi_square = state.get_cost();
    let missing = |what: &str| SolverError::Framework {
        message: format!("the final argmin state has no {what}"),
    };
    let x = state.take_param().ok_or_else(|| missing("parameter"))?;
    let residuals = state.take_residuals().ok_or_else(|| missing("residuals"))?;
    let jacobian = state.take_jacobian().ok_or_else(|| missing("Jacobian"))?;
    let at_bound = classify_bounds(&x, bounds, settings.bound_tolerance);
    let covariance = gauss_newton_covariance(&jacobian, &at_bound, settings.covariance_rcond);
    Ok(FitOutcome {
        x,
        chi_square,
        residuals,
        jacobian,
        at_bound,
        covariance,
        counters: solver.counters(),
        iterations,
        status,
        termination_reason,
        lambda: solver.lambda(),
    })
}
