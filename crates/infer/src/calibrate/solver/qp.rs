//! The box-constrained step subproblem
//!
//! ```text
//! minimise ½ pᵀ H p + gᵀ p   subject to   lo <= p <= hi,
//! ```
//!
//! solved with Clarabel (Goulart & Chen 2024, "Clarabel: an interior-point solver for
//! conic programs with quadratic objectives") in its standard form
//! `min ½xᵀPx + qᵀx, Ax + s = b, s ∈ K`: `P = H` (upper triangle), `q = g`, and each
//! finite bound is one row of a `NonnegativeConeT` block (`p_j + s = hi_j` and
//! `-p_j + s = -lo_j`). Infinite bounds get no row; with no finite bound at all the step
//! is the Cholesky solution of `H p = -g` and Clarabel is not called.
//!
//! The interior-point solution is then polished (see [`QpSettings::polish`]).

use super::error::SolverError;
use super::settings::QpSettings;
use super::{Matrix, Vector};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use serde::{Deserialize, Serialize};

/// Clarabel's termination status, mirrored so that outcomes can be serialised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum QpStatus {
    /// The solver has not run.
    Unsolved,
    /// Solved to the requested accuracy.
    Solved,
    /// Certificate of primal infeasibility.
    PrimalInfeasible,
    /// Certificate of dual infeasibility (unbounded QP).
    DualInfeasible,
    /// Solved to reduced accuracy.
    AlmostSolved,
    /// Primal infeasible (reduced accuracy).
    AlmostPrimalInfeasible,
    /// Dual infeasible (reduced accuracy).
    AlmostDualInfeasible,
    /// Clarabel's iteration limit.
    MaxIterations,
    /// Clarabel's time limit.
    MaxTime,
    /// Numerical error inside Clarabel.
    NumericalError,
    /// Clarabel stopped for lack of progress.
    InsufficientProgress,
    /// Stopped by a user callback.
    CallbackTerminated,
}

impl From<SolverStatus> for QpStatus {
    fn from(status: SolverStatus) -> Self {
        match status {
            SolverStatus::Unsolved => QpStatus::Unsolved,
            SolverStatus::Solved => QpStatus::Solved,
            SolverStatus::PrimalInfeasible => QpStatus::PrimalInfeasible,
            SolverStatus::DualInfeasible => QpStatus::DualInfeasible,
            SolverStatus::AlmostSolved => QpStatus::AlmostSolved,
            SolverStatus::AlmostPrimalInfeasible => QpStatus::AlmostPrimalInfeasible,
            SolverStatus::AlmostDualInfeasible => QpStatus::AlmostDualInfeasible,
            SolverStatus::MaxIterations => QpStatus::MaxIterations,
            SolverStatus::MaxTime => QpStatus::MaxTime,
            SolverStatus::NumericalError => QpStatus::NumericalError,
            SolverStatus::InsufficientProgress => QpStatus::InsufficientProgress,
            SolverStatus::CallbackTerminated => QpStatus::CallbackTerminated,
        }
    }
}

/// Why a step subproblem gave no usable step. The LM iteration treats it like a rejected
/// step (raise `λ`, try again) and gives up after
/// [`max_subproblem_failures`](super::SolverSettings::max_subproblem_failures) in a row.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, thiserror::Error)]
pub enum QpFailure {
    /// Clarabel ended with a status other than `Solved` (or `AlmostSolved`, if accepted).
    #[error("Clarabel stopped with status {status:?} after {iterations} iterations")]
    NotSolved {
        /// Clarabel's status.
        status: QpStatus,
        /// Clarabel's iteration count.
        iterations: u32,
    },
    /// Without finite bounds, `H` was not numerically positive definite (Cholesky failed).
    #[error("the step system is not numerically positive definite")]
    NotPositiveDefinite,
    /// `H` or `g` contained NaN or ±inf (e.g. an overflowing Jacobian), or the step did;
    /// Clarabel is not called with such data.
    #[error("the step subproblem has non-finite data")]
    NonFinite,
}

/// A usable step.
#[derive(Debug, Clone)]
pub(crate) struct BoxQpSolution {
    /// The step, inside `[lo, hi]`.
    pub step: Vector,
    /// Components fixed on their lower / upper bound by polishing (exactly `lo_j` / `hi_j`).
    pub at_lower: Vec<bool>,
    /// See `at_lower`.
    pub at_upper: Vec<bool>,
    /// Clarabel iterations (0 without finite bounds).
    pub iterations: u32,
    /// Whether the polished step replaced Clarabel's.
    pub polished: bool,
}

fn objective(h: &Matrix, g: &Vector, p: &Vector) -> f64 {
    0.5 * p.dot(&(h * p)) + g.dot(p)
}

/// Solves the box QP. `Err` is a setup error (a bug); `Ok(Err(_))` a numerical failure.
pub(crate) fn solve_box_qp(
    h: &Matrix,
    g: &Vector,
    lo: &[f64],
    hi: &[f64],
    settings: &QpSettings,
) -> Result<Result<BoxQpSolution, QpFailure>, SolverError> {
    let n = g.len();
    if h.iter().chain(g.iter()).any(|v| !v.is_finite()) {
        return Ok(Err(QpFailure::NonFinite));
    }
    let finite_rows: Vec<(usize, bool)> = (0..n)
        .flat_map(|j| {
            let up = hi[j].is_finite().then_some((j, true));
            let down = lo[j].is_finite().then_some((j, false));
            up.into_iter().chain(down)
        })
        .collect();

    if finite_rows.is_empty() {
        let Some(chol) = h.clone().cholesky() else {
            return Ok(Err(QpFailure::NotPositiveDefinite));
        };
        let step = -chol.solve(g);
        if step.iter().any(|v| !v.is_finite()) {
            return Ok(Err(QpFailure::NonFinite));
        }
        return Ok(Ok(BoxQpSolution {
            step,
            at_lower: vec![false; n],
            at_upper: vec![false; n],
            iterations: 0,
            polished: false,
        }));
    }

    // P: upper triangle of H, column by column.
    let mut colptr = Vec::with_capacity(n + 1);
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    colptr.push(0);
    for c in 0..n {
        for r in 0..=c {
            rowval.push(r);
            nzval.push(h[(r, c)]);
        }
        colptr.push(rowval.len());
    }
    let p_csc = CscMatrix::new(n, n, colptr, rowval, nzval);

    // A: one row per finite bound; rows are numbered in column order, so the row indices
    // inside each column are increasing as CSC requires.
    let m = finite_rows.len();
    let mut a_colptr = vec![0usize; n + 1];
    let mut a_rowval = Vec::with_capacity(m);
    let mut a_nzval = Vec::with_capacity(m);
    let mut b = Vec::with_capacity(m);
    for (row, &(j, is_upper)) in finite_rows.iter().enumerate() {
        a_rowval.push(row);
        if is_upper {
            a_nzval.push(1.0);
            b.push(hi[j]);
        } else {
            a_nzval.push(-1.0);
            b.push(-lo[j]);
        }
        a_colptr[j + 1] += 1;
    }
    for j in 0..n {
        a_colptr[j + 1] += a_colptr[j];
    }
    let a_csc = CscMatrix::new(m, n, a_colptr, a_rowval, a_nzval);

    let clarabel_settings = DefaultSettingsBuilder::<f64>::default()
        .verbose(false)
        .max_iter(settings.max_iter)
        .tol_gap_abs(settings.tol_gap_abs)
        .tol_gap_rel(settings.tol_gap_rel)
        .tol_feas(settings.tol_feas)
        .build()
        .map_err(|e| SolverError::QpSetup {
            message: e.to_string(),
        })?;
    let cones = [SupportedConeT::NonnegativeConeT(m)];
    let mut solver =
        DefaultSolver::new(&p_csc, g.as_slice(), &a_csc, &b, &cones, clarabel_settings).map_err(
            |e| SolverError::QpSetup {
                message: e.to_string(),
            },
        )?;
    solver.solve();
    let solution = &solver.solution;
    let status = QpStatus::from(solution.status);
    let usable = status == QpStatus::Solved
        || (settings.accept_almost_solved && status == QpStatus::AlmostSolved);
    if !usable || solution.x.iter().any(|v| !v.is_finite()) {
        return Ok(Err(QpFailure::NotSolved {
            status,
            iterations: solution.iterations,
        }));
    }
    let iterations = solution.iterations;
    let clamp = |p: Vector| -> Vector {
        Vector::from_iterator(n, p.iter().enumerate().map(|(j, v)| v.clamp(lo[j], hi[j])))
    };
    let interior = clamp(Vector::from_column_slice(&solution.x));

    let mut result = BoxQpSolution {
        step: interior,
        at_lower: vec![false; n],
        at_upper: vec![false; n],
        iterations,
        polished: false,
    };
    if settings.polish {
        // Active set: constraints whose multiplier exceeds their slack.
        let mut at_lower = vec![false; n];
        let mut at_upper = vec![false; n];
        for (row, &(j, is_upper)) in finite_rows.iter().enumerate() {
            if solution.z[row] > solution.s[row] {
                if is_upper {
                    at_upper[j] = true;
                } else {
                    at_lower[j] = true;
                }
            }
        }
        if let Some(polished) = polish(h, g, lo, hi, &at_lower, &at_upper) {
            // Not worse than the interior-point step, up to rounding of the objective.
            let (f_pol, f_ip) = (objective(h, g, &polished), objective(h, g, &result.step));
            if f_pol - f_ip <= 1e-12 * f_ip.abs() {
                result = BoxQpSolution {
                    step: polished,
                    at_lower,
                    at_upper,
                    iterations,
                    polished: true,
                };
            }
        }
    }
    Ok(Ok(result))
}

/// Fixes the active components on their bounds and solves the free block exactly:
/// `H_FF p_F = -(g_F + H_FA p_A)`. `None` if that system is not positive definite, a
/// component is flagged at both bounds, or the result leaves the box (beyond rounding).
fn polish(
    h: &Matrix,
    g: &Vector,
    lo: &[f64],
    hi: &[f64],
    at_lower: &[bool],
    at_upper: &[bool],
) -> Option<Vector> {
    let n = g.len();
    let mut p = Vector::zeros(n);
    let mut free = Vec::with_capacity(n);
    for j in 0..n {
        match (at_lower[j], at_upper[j]) {
            (true, true) => return None,
            (true, false) => p[j] = lo[j],
            (false, true) => p[j] = hi[j],
            (false, false) => free.push(j),
        }
    }
    if !free.is_empty() {
        let nf = free.len();
        let hff = Matrix::from_fn(nf, nf, |a, b| h[(free[a], free[b])]);
        // rhs = -(g + H p_fixed) restricted to the free components (p is zero there).
        let hp = h * &p;
        let rhs = Vector::from_fn(nf, |a, _| -(g[free[a]] + hp[free[a]]));
        let pf = hff.cholesky()?.solve(&rhs);
        for (a, &j) in free.iter().enumerate() {
            let v = pf[a];
            let slack = 1e-12 * (1.0 + lo[j].abs().min(hi[j].abs()));
            if !v.is_finite() || v < lo[j] - slack || v > hi[j] + slack {
                return None;
            }
            p[j] = v.clamp(lo[j], hi[j]);
        }
    }
    Some(p)
}
