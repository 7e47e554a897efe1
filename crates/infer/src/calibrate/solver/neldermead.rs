//! Derivative-free fallback: argmin's Nelder–Mead on `χ²`, with the bounds removed by a
//! change of variables.
//!
//! # Bounds without penalties
//! Nelder–Mead runs on unbounded variables `y`; each parameter is mapped into its box by
//! the transforms of MINUIT (F. James & M. Roos, "Minuit", *Comput. Phys. Commun.* 10
//! (1975) 343; *MINUIT User's Guide*, "parameter limits"):
//!
//! * two finite bounds: `x = l + (u - l) (1 + sin y) / 2`;
//! * lower bound only: `x = l - 1 + sqrt(y² + 1)`;
//! * upper bound only: `x = u + 1 - sqrt(y² + 1)`;
//! * no bound: `x = y`.
//!
//! Every `y` maps to a feasible `x`, so the problem is only ever evaluated inside the box,
//! and no penalty value is needed. The constants `1` in the one-sided maps assume the
//! well-scaled internal space. A bound is reached only asymptotically in the sense of a
//! stationary point of the map (`dx/dy = 0` there), which is the price of the transform.
//!
//! # Failed evaluations
//! A recoverable failure has cost `+inf`; Nelder–Mead never keeps a vertex that is worse
//! than the one it replaces, so such points are rejected by the method itself. A fatal
//! error aborts with [`SolverError::FatalEvaluation`]. Because argmin's `NelderMead::init`
//! evaluates the initial simplex without error handling, the initial vertices are
//! evaluated here first (so a fatal error there is returned, not a panic) and their costs
//! handed to `init` from a cache, at no extra evaluations.

use super::error::SolverError;
use super::problem::{evaluate, Bounds, ResidualProblem};
use super::settings::SolverSettings;
use super::Vector;
use argmin::core::{CostFunction, Error, Executor, IterState, State, TerminationReason};
use argmin::solver::neldermead::NelderMead;
use std::cell::{Cell, RefCell};

/// Result of [`nelder_mead_bounded`].
#[derive(Debug, Clone, PartialEq)]
pub struct NelderMeadOutcome {
    /// Best point found (inside the bounds).
    pub x: Vector,
    /// `χ² = ‖r(x)‖²` there.
    pub chi_square: f64,
    /// Residuals there.
    pub residuals: Vector,
    /// Residual evaluations (including failed ones).
    pub evaluations: u64,
    /// Evaluations rejected as recoverable failures.
    pub failed_evaluations: u64,
    /// Nelder–Mead iterations.
    pub iterations: u64,
    /// `true` if argmin's simplex test (`sd_tolerance`) stopped the run.
    pub converged: bool,
    /// argmin's termination reason.
    pub termination_reason: TerminationReason,
}

/// The map from an unbounded variable to one bounded parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum BoundTransform {
    Free,
    Lower(f64),
    Upper(f64),
    Both(f64, f64),
}

impl BoundTransform {
    pub(crate) fn new(lower: f64, upper: f64) -> Self {
        match (lower.is_finite(), upper.is_finite()) {
            (true, true) => BoundTransform::Both(lower, upper),
            (true, false) => BoundTransform::Lower(lower),
            (false, true) => BoundTransform::Upper(upper),
            (false, false) => BoundTransform::Free,
        }
    }

    /// `x(y)`, always inside the bounds.
    pub(crate) fn to_x(self, y: f64) -> f64 {
        match self {
            BoundTransform::Free => y,
            BoundTransform::Lower(l) => (l - 1.0 + (y * y + 1.0).sqrt()).max(l),
            BoundTransform::Upper(u) => (u + 1.0 - (y * y + 1.0).sqrt()).min(u),
            BoundTransform::Both(l, u) => (l + (u - l) * 0.5 * (1.0 + y.sin())).clamp(l, u),
        }
    }

    /// A `y` with `x(y) = x` (the branch through the interior, `y >= 0` one-sided).
    pub(crate) fn to_y(self, x: f64) -> f64 {
        match self {
            BoundTransform::Free => x,
            BoundTransform::Lower(l) => {
                let t = x - l + 1.0;
                (t * t - 1.0).max(0.0).sqrt()
            }
            BoundTransform::Upper(u) => {
                let t = u - x + 1.0;
                (t * t - 1.0).max(0.0).sqrt()
            }
            BoundTransform::Both(l, u) => (2.0 * (x - l) / (u - l) - 1.0).clamp(-1.0, 1.0).asin(),
        }
    }
}

/// `χ²` as a function of the unbounded variables, for argmin.
struct TransformedChiSquare<'a, P: ?Sized> {
    problem: &'a P,
    transforms: Vec<BoundTransform>,
    /// Costs of the initial simplex, handed to `NelderMead::init` without re-evaluation.
    cache: RefCell<Vec<(Vector, f64)>>,
    evaluations: Cell<u64>,
    failed: Cell<u64>,
    /// Best (χ², x, r) seen so far.
    best: RefCell<Option<(f64, Vector, Vector)>>,
}

impl<P: ResidualProblem + ?Sized> TransformedChiSquare<'_, P> {
    fn to_x(&self, y: &Vector) -> Vector {
        Vector::from_iterator(
            y.len(),
            y.iter().zip(&self.transforms).map(|(&v, t)| t.to_x(v)),
        )
    }

    fn evaluate_y(&self, y: &Vector) -> Result<f64, SolverError> {
        let x = self.to_x(y);
        self.evaluations.set(self.evaluations.get() + 1);
        match evaluate(self.problem, &x) {
            Ok(r) => {
                let chi2 = r.norm_squared();
                let mut best = self.best.borrow_mut();
                if best.as_ref().is_none_or(|(c, _, _)| chi2 < *c) {
                    *best = Some((chi2, x, r));
                }
                Ok(chi2)
            }
            Err(issue) => {
                issue.recoverable_or_abort(&x)?;
                self.failed.set(self.failed.get() + 1);
                Ok(f64::INFINITY)
            }
        }
    }
}

impl<P: ResidualProblem + ?Sized> CostFunction for TransformedChiSquare<'_, P> {
    type Param = Vector;
    type Output = f64;

    fn cost(&self, y: &Vector) -> Result<f64, Error> {
        {
            let mut cache = self.cache.borrow_mut();
            if let Some(pos) = cache.iter().position(|(v, _)| v == y) {
                return Ok(cache.swap_remove(pos).1);
            }
        }
        Ok(self.evaluate_y(y)?)
    }
}

/// Minimises `χ²` with argmin's Nelder–Mead inside the bounds (see the module docs for the
/// transform), from `x0`, with [`SolverSettings::nelder_mead`].
///
/// Use it when the Levenberg–Marquardt fit fails (e.g. the residuals are not smooth), or
/// to get a start point for [`fit_bounded`](super::fit_bounded), which also gives the
/// covariance.
///
/// # Errors
/// Invalid settings, dimensions or start; [`SolverError::StartEvaluationFailed`] if every
/// vertex of the initial simplex failed; a fatal evaluation error.
pub fn nelder_mead_bounded<P: ResidualProblem + ?Sized>(
    problem: &P,
    x0: &[f64],
    bounds: &Bounds,
    settings: &SolverSettings,
) -> Result<NelderMeadOutcome, SolverError> {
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
    let transforms: Vec<BoundTransform> = bounds
        .lower()
        .iter()
        .zip(bounds.upper())
        .map(|(&l, &u)| BoundTransform::new(l, u))
        .collect();

    // Initial simplex in x, then mapped to y.
    let mut vertices = vec![x0.to_vec()];
    for j in 0..n {
        let typical = problem.typical_magnitude(j);
        if !(typical.is_finite() && typical > 0.0) {
            return Err(SolverError::InvalidTypicalMagnitude {
                index: j,
                value: typical,
            });
        }
        let delta = settings.nelder_mead.initial_step * x0[j].abs().max(typical);
        let (up, down) = (bounds.upper()[j] - x0[j], x0[j] - bounds.lower()[j]);
        let offset = if delta <= up {
            delta
        } else if delta <= down {
            -delta
        } else if up >= down {
            0.5 * up
        } else {
            -0.5 * down
        };
        let mut v = x0.to_vec();
        v[j] += offset;
        vertices.push(v);
    }
    let simplex: Vec<Vector> = vertices
        .iter()
        .map(|v| Vector::from_iterator(n, v.iter().zip(&transforms).map(|(&x, t)| t.to_y(x))))
        .collect();

    let cost = TransformedChiSquare {
        problem,
        transforms,
        cache: RefCell::new(Vec::with_capacity(n + 1)),
        evaluations: Cell::new(0),
        failed: Cell::new(0),
        best: RefCell::new(None),
    };
    let mut initial = Vec::with_capacity(n + 1);
    for y in &simplex {
        initial.push((y.clone(), cost.evaluate_y(y)?));
    }
    if initial.iter().all(|(_, c)| c.is_infinite()) {
        return Err(SolverError::StartEvaluationFailed {
            x: x0.to_vec(),
            reason: "every vertex of the initial Nelder-Mead simplex failed".to_string(),
        });
    }
    *cost.cache.borrow_mut() = initial;

    let solver = NelderMead::new(simplex)
        .with_sd_tolerance(settings.nelder_mead.sd_tolerance)
        .map_err(SolverError::from_framework)?;
    let max_iters = settings.nelder_mead.max_iterations;
    let result = Executor::new(cost, solver)
        .configure(|s: IterState<Vector, (), (), (), (), f64>| s.max_iters(max_iters))
        .ctrlc(false)
        .run()
        .map_err(SolverError::from_framework)?;

    let iterations = result.state.get_iter();
    let termination_reason = result
        .state
        .get_termination_reason()
        .cloned()
        .unwrap_or_default();
    let Some(cost) = result.problem.problem else {
        return Err(SolverError::Framework {
            message: "argmin returned no problem".to_string(),
        });
    };
    let Some((chi_square, x, residuals)) = cost.best.into_inner() else {
        return Err(SolverError::StartEvaluationFailed {
            x: x0.to_vec(),
            reason: "no evaluation succeeded".to_string(),
        });
    };
    Ok(NelderMeadOutcome {
        x,
        chi_square,
        residuals,
        evaluations: cost.evaluations.get(),
        failed_evaluations: cost.failed.get(),
        iterations,
        converged: termination_reason == TerminationReason::SolverConverged,
        termination_reason,
    })
}
