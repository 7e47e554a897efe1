//! Bounded Levenberg–Marquardt as an argmin [`Solver`].
//!
//! # Iteration
//! At the current point `x` with residuals `r`, Jacobian `J` and gradient `g = Jᵀr`
//! (of `½‖r‖²`), one iteration
//!
//! 1. solves the box-constrained, damped Gauss–Newton subproblem
//!    `min ‖J p + r‖² + λ ‖D p‖²` subject to `lower - x <= p <= upper - x`, i.e. the QP with
//!    `P = JᵀJ + λ DᵀD`, `q = Jᵀr` (see [`qp`](super::qp)); the QP is posed in the scaled
//!    variable `u = D p`, which makes its Hessian `D⁻¹JᵀJD⁻¹ + λI` well conditioned;
//! 2. stops with [`FitStatus::SmallStep`] if `‖p‖ <= x_tol (‖x‖ + x_tol)`, before spending an
//!    evaluation;
//! 3. evaluates `r(x + p)` and the gain ratio `ρ = (χ²(x) - χ²(x + p)) / (χ²(x) - ‖r + Jp‖²)`
//!    (actual over predicted reduction, the prediction from the undamped linear model);
//! 4. accepts the step if `ρ > accept_ratio` (and the Jacobian at `x + p` can be formed),
//!    otherwise rejects it. A recoverable failed evaluation at `x + p` is a rejected step.
//!
//! # Damping update (Nielsen 1999)
//! H. B. Nielsen, "Damping parameter in Marquardt's method", IMM-REP-1999-05, DTU; also
//! Madsen, Nielsen & Tingleff (2004), *Methods for Non-Linear Least Squares Problems*, §3.2:
//! on acceptance `λ ← λ · max(1/3, 1 - (2ρ - 1)³)`, `ν ← 2`; on rejection (including a
//! failed evaluation or a failed subproblem) `λ ← λ ν`, `ν ← 2ν`. This avoids the
//! oscillation of the classical ×10 / ÷10 rule.
//!
//! # Scaling (Moré 1978)
//! J. J. Moré, "The Levenberg–Marquardt algorithm: implementation and theory", in
//! *Numerical Analysis*, Lecture Notes in Mathematics 630, Springer (1978), pp. 105–116:
//! `D = diag(d_j)` with `d_j` the largest column norm `‖J_j‖` seen so far (1 for a column
//! that starts at zero), as in MINPACK's `lmder` with `mode = 1`. It makes the method
//! invariant to a diagonal rescaling of the parameters and `λ` dimensionless.
//!
//! # Stopping rules (all in [`terminate`](Solver::terminate))
//! * [`FitStatus::SmallGradient`]: projected-gradient cosine test (see
//!   [`SolverSettings::gradient_tolerance`]); components of the gradient that push out of an
//!   active bound do not count. Checked after every iteration and at the start point.
//! * [`FitStatus::SmallStep`]: see step 2; reported as
//!   [`FitStatus::StalledAtFailedEvaluations`] instead if trial points failed to evaluate
//!   since the last accepted step (the damping grew because of the failures, not because
//!   the model stopped predicting the decrease).
//! * [`FitStatus::SmallCostChange`]: see [`SolverSettings::cost_tolerance`].
//! * [`FitStatus::MaxEvaluations`]: see [`SolverSettings::max_evaluations`].
//! * [`FitStatus::SubproblemFailed`]: see [`SolverSettings::max_subproblem_failures`].
//! * argmin's own `max_iters` gives [`FitStatus::MaxIterations`].

use super::error::SolverError;
use super::jacobian::{finite_difference_jacobian, JacobianError};
use super::problem::{evaluate, Bounds, ResidualProblem};
use super::qp::{solve_box_qp, QpFailure};
use super::settings::SolverSettings;
use super::{classify_bounds, AtBound, Matrix, Vector};
use argmin::core::{
    Error, IterState, Problem, Solver, State, TerminationReason, TerminationStatus, KV,
};
use argmin::kv;
use serde::{Deserialize, Serialize};
use std::fmt;

/// The argmin state used by [`BoundedLevenbergMarquardt`]: parameter, gradient (`Jᵀr`),
/// Jacobian and residual vectors; `cost` is `χ² = ‖r‖²`.
pub type LmState = IterState<Vector, Vector, Matrix, (), Vector, f64>;

/// Key under which residual evaluations are added to argmin's `Problem::counts`.
pub const RESIDUAL_COUNT: &str = "residual_count";

/// Why the fit stopped. Every stopping rule is its own variant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum FitStatus {
    /// The projected gradient is small (converged).
    SmallGradient,
    /// The computed step is small relative to `x` (converged).
    SmallStep,
    /// The step became small only because trial points kept failing to evaluate since the
    /// last accepted step: the fit is stuck at the edge of a region where the model cannot
    /// be evaluated (a hidden constraint). Not converged.
    StalledAtFailedEvaluations {
        /// Failed trial evaluations since the last accepted step.
        failed_since_accept: u64,
    },
    /// The relative change of `χ²` on an accepted step is small (converged).
    SmallCostChange,
    /// argmin's iteration limit.
    MaxIterations,
    /// The residual-evaluation budget.
    MaxEvaluations,
    /// The QP subproblem could not be solved this many times in a row.
    SubproblemFailed {
        /// The last failure.
        failure: QpFailure,
    },
    /// argmin's target cost was reached.
    TargetCostReached,
    /// Interrupted (argmin's Ctrl-C handling).
    Interrupted,
    /// argmin's timeout.
    Timeout,
    /// Stopped for a reason this module does not know (another argmin mechanism).
    Stopped {
        /// argmin's text.
        reason: String,
    },
}

impl FitStatus {
    /// `true` for the three convergence tests.
    pub fn is_converged(&self) -> bool {
        matches!(
            self,
            FitStatus::SmallGradient | FitStatus::SmallStep | FitStatus::SmallCostChange
        )
    }

    /// The argmin termination reason this status is reported as.
    pub fn termination_reason(&self) -> TerminationReason {
        match self {
            FitStatus::SmallGradient | FitStatus::SmallStep | FitStatus::SmallCostChange => {
                TerminationReason::SolverConverged
            }
            FitStatus::MaxIterations => TerminationReason::MaxItersReached,
            FitStatus::TargetCostReached => TerminationReason::TargetCostReached,
            FitStatus::Interrupted => TerminationReason::Interrupt,
            FitStatus::Timeout => TerminationReason::Timeout,
            other => TerminationReason::SolverExit(other.to_string()),
        }
    }
}

impl fmt::Display for FitStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FitStatus::SmallGradient => f.write_str("converged: small projected gradient"),
            FitStatus::SmallStep => f.write_str("converged: small step"),
            FitStatus::StalledAtFailedEvaluations {
                failed_since_accept,
            } => write!(
                f,
                "stalled: {failed_since_accept} trial points failed to evaluate since the \
                 last accepted step, until the step became small"
            ),
            FitStatus::SmallCostChange => {
                f.write_str("converged: small relative change of chi-square")
            }
            FitStatus::MaxIterations => f.write_str("maximum number of iterations reached"),
            FitStatus::MaxEvaluations => {
                f.write_str("maximum number of residual evaluations reached")
            }
            FitStatus::SubproblemFailed { failure } => {
                write!(f, "the step subproblem failed repeatedly: {failure}")
            }
            FitStatus::TargetCostReached => f.write_str("target cost reached"),
            FitStatus::Interrupted => f.write_str("interrupted"),
            FitStatus::Timeout => f.write_str("timeout reached"),
            FitStatus::Stopped { reason } => write!(f, "stopped: {reason}"),
        }
    }
}

/// What the solver did, counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FitCounters {
    /// Residual evaluations, including every Jacobian column and every failed evaluation.
    pub evaluations: u64,
    /// Evaluations that were rejected (recoverable failure or non-finite residuals).
    pub failed_evaluations: u64,
    /// Finite-difference Jacobians formed (or attempted).
    pub jacobians: u64,
    /// Accepted steps.
    pub accepted_steps: u64,
    /// Rejected steps (gain ratio too small, failed evaluation, failed Jacobian).
    pub rejected_steps: u64,
    /// QP subproblems that gave no usable step.
    pub subproblem_failures: u64,
}

/// Bounded Levenberg–Marquardt with a Clarabel QP step and finite-difference Jacobians.
///
/// Run it through argmin's [`Executor`](argmin::core::Executor) with the start point set on
/// the state (`state.param(x0)`), or use [`fit_bounded`](super::fit_bounded), which does
/// that and assembles a [`FitOutcome`](super::FitOutcome). A fatal evaluation error makes
/// `Executor::run` fail with an `argmin::core::Error` that downcasts to
/// [`SolverError::FatalEvaluation`].
#[derive(Debug, Clone)]
pub struct BoundedLevenbergMarquardt {
    bounds: Bounds,
    settings: SolverSettings,
    lambda: f64,
    nu: f64,
    scale: Vector,
    counters: FitCounters,
    consecutive_qp_failures: u32,
    failed_since_accept: u64,
    pending: Option<FitStatus>,
    status: Option<FitStatus>,
}

impl BoundedLevenbergMarquardt {
    /// A solver for the given bounds and settings.
    ///
    /// # Errors
    /// [`SolverError::InvalidSetting`] if the settings do not validate.
    pub fn new(bounds: Bounds, settings: SolverSettings) -> Result<Self, SolverError> {
        settings.validate()?;
        Ok(Self {
            bounds,
            lambda: settings.initial_lambda,
            settings,
            nu: 2.0,
            scale: Vector::zeros(0),
            counters: FitCounters::default(),
            consecutive_qp_failures: 0,
            failed_since_accept: 0,
            pending: None,
            status: None,
        })
    }

    /// The status recorded by the solver's own stopping rules (`None` while running, or if
    /// argmin stopped the run for its own reasons).
    pub fn status(&self) -> Option<&FitStatus> {
        self.status.as_ref()
    }

    /// The final status given argmin's termination reason.
    pub fn final_status(&self, reason: Option<&TerminationReason>) -> FitStatus {
        match reason {
            Some(TerminationReason::MaxItersReached) => FitStatus::MaxIterations,
            Some(TerminationReason::TargetCostReached) => FitStatus::TargetCostReached,
            Some(TerminationReason::Interrupt) => FitStatus::Interrupted,
            Some(TerminationReason::Timeout) => FitStatus::Timeout,
            other => match (&self.status, other) {
                (Some(s), _) => s.clone(),
                (None, Some(r)) => FitStatus::Stopped {
                    reason: r.text().to_string(),
                },
                (None, None) => FitStatus::Stopped {
                    reason: "not terminated".to_string(),
                },
            },
        }
    }

    /// Evaluation and step counters.
    pub fn counters(&self) -> FitCounters {
        self.counters
    }

    /// Current damping parameter `λ` (relative to `DᵀD`).
    pub fn lambda(&self) -> f64 {
        self.lambda
    }

    /// Current Moré scaling `d_j`.
    pub fn scale(&self) -> &Vector {
        &self.scale
    }

    /// The settings in effect.
    pub fn settings(&self) -> &SolverSettings {
        &self.settings
    }

    /// The bounds.
    pub fn bounds(&self) -> &Bounds {
        &self.bounds
    }

    fn record<P>(&mut self, problem: &mut Problem<P>, evaluations: u64, failed: u64) {
        self.counters.evaluations += evaluations;
        self.counters.failed_evaluations += failed;
        *problem.counts.entry(RESIDUAL_COUNT).or_insert(0) += evaluations;
    }

    fn reject(&mut self) {
        self.counters.rejected_steps += 1;
        self.lambda *= self.nu;
        self.nu *= 2.0;
    }

    fn accept(&mut self, rho: f64, jacobian: &Matrix) {
        self.counters.accepted_steps += 1;
        self.failed_since_accept = 0;
        let t = 2.0 * rho - 1.0;
        self.lambda *= (1.0 / 3.0_f64).max(1.0 - t * t * t);
        self.nu = 2.0;
        for (j, d) in self.scale.iter_mut().enumerate() {
            *d = d.max(jacobian.column(j).norm());
        }
    }

    fn jacobian_at<P: ResidualProblem>(
        &mut self,
        problem: &mut Problem<P>,
        x: &Vector,
        r: &Vector,
    ) -> Result<Result<Matrix, JacobianError>, SolverError> {
        let inner = problem.problem.as_ref().ok_or_else(missing_problem)?;
        let eval = finite_difference_jacobian(
            inner,
            x,
            r,
            &self.bounds,
            self.settings.finite_difference,
            self.settings.effective_relative_step(),
        );
        self.counters.jacobians += 1;
        self.record(problem, eval.evaluations, eval.failed_evaluations);
        match eval.result {
            Ok(j) => Ok(Ok(j)),
            Err(e @ JacobianError::ColumnFailed { .. }) => Ok(Err(e)),
            Err(e) => Err(e.into()),
        }
    }

    /// The nominal number of evaluations of one more iteration.
    fn evaluations_per_iteration(&self, n: usize) -> u64 {
        1 + n as u64 * self.settings.finite_difference.evaluations_per_column()
    }

    fn decide(&mut self, state: &LmState) -> Option<FitStatus> {
        if let (Some(x), Some(r), Some(j)) = (
            state.get_param(),
            state.get_residuals(),
            state.get_jacobian(),
        ) {
            let measure =
                projected_gradient_measure(x, r, j, &self.bounds, self.settings.bound_tolerance);
            if measure <= self.settings.gradient_tolerance {
                return Some(FitStatus::SmallGradient);
            }
        }
        if let Some(status) = self.pending.take() {
            return Some(status);
        }
        let n = state.get_param().map_or(0, |x| x.len());
        if self.counters.evaluations + self.evaluations_per_iteration(n)
            > self.settings.max_evaluations
        {
            return Some(FitStatus::MaxEvaluations);
        }
        None
    }
}

fn missing_problem() -> SolverError {
    SolverError::Framework {
        message: "argmin's Problem holds no problem".to_string(),
    }
}

/// `max_j |g̃_j| / (‖J_j‖ ‖r‖)` with `g = Jᵀr` and `g̃` its projection: a component is
/// dropped when its parameter is at a bound and `-g_j` (the descent direction) points out
/// of the box. Zero when `r = 0`.
pub(crate) fn projected_gradient_measure(
    x: &Vector,
    r: &Vector,
    jacobian: &Matrix,
    bounds: &Bounds,
    bound_tolerance: f64,
) -> f64 {
    let rnorm = r.norm();
    if rnorm == 0.0 {
        return 0.0;
    }
    let sides = classify_bounds(x, bounds, bound_tolerance);
    let mut worst = 0.0_f64;
    for (j, side) in sides.iter().enumerate() {
        let col = jacobian.column(j);
        let g = col.dot(r);
        let blocked = match side {
            AtBound::Lower => g > 0.0,
            AtBound::Upper => g < 0.0,
            AtBound::Free => false,
        };
        let cn = col.norm();
        if blocked || cn == 0.0 {
            continue;
        }
        worst = worst.max(g.abs() / (cn * rnorm));
    }
    worst
}

impl<P: ResidualProblem> Solver<P, LmState> for BoundedLevenbergMarquardt {
    fn name(&self) -> &str {
        "Bounded Levenberg-Marquardt (Clarabel QP steps)"
    }

    fn init(
        &mut self,
        problem: &mut Problem<P>,
        state: LmState,
    ) -> Result<(LmState, Option<KV>), Error> {
        self.counters = FitCounters::default();
        self.lambda = self.settings.initial_lambda;
        self.nu = 2.0;
        self.consecutive_qp_failures = 0;
        self.failed_since_accept = 0;
        self.pending = None;
        self.status = None;

        let x0 = state
            .get_param()
            .cloned()
            .ok_or(SolverError::MissingStart)?;
        let inner = problem.problem.as_ref().ok_or_else(missing_problem)?;
        let n = inner.n_params();
        if n == 0 {
            return Err(SolverError::DimensionMismatch {
                what: "number of parameters (at least one)",
                expected: 1,
                got: 0,
            }
            .into());
        }
        for (what, got) in [("start point", x0.len()), ("bounds", self.bounds.len())] {
            if got != n {
                return Err(SolverError::DimensionMismatch {
                    what,
                    expected: n,
                    got,
                }
                .into());
            }
        }
        self.bounds.check_start(x0.as_slice())?;

        let r0 = evaluate(inner, &x0);
        self.record(problem, 1, u64::from(r0.is_err()));
        let r0 = match r0 {
            Ok(r) => r,
            Err(issue) => {
                let reason = issue.recoverable_or_abort(&x0)?;
                return Err(SolverError::StartEvaluationFailed {
                    x: x0.iter().copied().collect(),
                    reason,
                }
                .into());
            }
        };
        let jac = match self.jacobian_at(problem, &x0, &r0)? {
            Ok(j) => j,
            Err(column_failed) => return Err(SolverError::from(column_failed).into()),
        };
        self.scale = Vector::from_fn(n, |j, _| {
            let d = jac.column(j).norm();
            if d > 0.0 {
                d
            } else {
                1.0
            }
        });
        let chi2 = r0.norm_squared();
        let g = jac.tr_mul(&r0);
        let kv = kv!(
            "chi_square" => chi2;
            "evaluations" => self.counters.evaluations;
        );
        Ok((
            state
                .param(x0)
                .cost(chi2)
                .residuals(r0)
                .jacobian(jac)
                .gradient(g),
            Some(kv),
        ))
    }

    fn next_iter(
        &mut self,
        problem: &mut Problem<P>,
        state: LmState,
    ) -> Result<(LmState, Option<KV>), Error> {
        let x = state
            .get_param()
            .cloned()
            .ok_or(SolverError::MissingStart)?;
        let (Some(r), Some(jac)) = (
            state.get_residuals().cloned(),
            state.get_jacobian().cloned(),
        ) else {
            return Err(SolverError::Framework {
                message: "the state has no residuals or Jacobian: was `init` run?".to_string(),
            }
            .into());
        };
        let chi2 = state.get_cost();
        let n = x.len();

        // Scaled subproblem in u = D p: H = D⁻¹JᵀJD⁻¹ + λI, g = D⁻¹Jᵀr.
        let dinv = self.scale.map(|d| 1.0 / d);
        let jtj = jac.tr_mul(&jac);
        let grad = jac.tr_mul(&r);
        let h = Matrix::from_fn(n, n, |a, b| {
            jtj[(a, b)] * dinv[a] * dinv[b] + if a == b { self.lambda } else { 0.0 }
        });
        let g = grad.component_mul(&dinv);
        let lo: Vec<f64> = (0..n)
            .map(|j| (self.bounds.lower()[j] - x[j]) * self.scale[j])
            .collect();
        let hi: Vec<f64> = (0..n)
            .map(|j| (self.bounds.upper()[j] - x[j]) * self.scale[j])
            .collect();

        let qp = match solve_box_qp(&h, &g, &lo, &hi, &self.settings.qp)? {
            Ok(sol) => {
                self.consecutive_qp_failures = 0;
                sol
            }
            Err(failure) => {
                self.counters.subproblem_failures += 1;
                self.consecutive_qp_failures += 1;
                self.reject();
                if self.consecutive_qp_failures >= self.settings.max_subproblem_failures {
                    self.pending = Some(FitStatus::SubproblemFailed { failure });
                }
                let kv = kv!(
                    "lambda" => self.lambda;
                    "accepted" => false;
                    "subproblem_failed" => true;
                );
                return Ok((state, Some(kv)));
            }
        };
        let step = qp.step.component_mul(&dinv);
        let step_norm = step.norm();
        let xtol = self.settings.x_tolerance;
        if step_norm <= xtol * (x.norm() + xtol) {
            self.pending = Some(if self.failed_since_accept > 0 {
                FitStatus::StalledAtFailedEvaluations {
                    failed_since_accept: self.failed_since_accept,
                }
            } else {
                FitStatus::SmallStep
            });
            let kv = kv!(
                "lambda" => self.lambda;
                "step_norm" => step_norm;
                "accepted" => false;
            );
            return Ok((state, Some(kv)));
        }

        let mut x_trial = self.bounds.clamp(&(&x + &step));
        for j in 0..n {
            if qp.at_lower[j] {
                x_trial[j] = self.bounds.lower()[j];
            } else if qp.at_upper[j] {
                x_trial[j] = self.bounds.upper()[j];
            }
        }
        let inner = problem.problem.as_ref().ok_or_else(missing_problem)?;
        let trial = evaluate(inner, &x_trial);
        self.record(problem, 1, u64::from(trial.is_err()));

        let mut rho = f64::NEG_INFINITY;
        let mut accepted = false;
        let mut new_state = None;
        match trial {
            Err(issue) => {
                // A recoverable failure is a rejected step; a fatal one aborts.
                issue.recoverable_or_abort(&x_trial)?;
                self.failed_since_accept += 1;
            }
            Ok(r_trial) => {
                let chi2_trial = r_trial.norm_squared();
                // Actual and predicted reductions of χ² (the prediction uses the undamped
                // linear model ‖r + Jp‖²).
                let jp = &jac * &step;
                let predicted = -2.0 * r.dot(&jp) - jp.norm_squared();
                let actual = chi2 - chi2_trial;
                if predicted > 0.0 {
                    rho = actual / predicted;
                }
                if rho > self.settings.accept_ratio {
                    let jac_trial = self.jacobian_at(problem, &x_trial, &r_trial)?;
                    if jac_trial.is_err() {
                        self.failed_since_accept += 1;
                    }
                    if let Ok(jac_trial) = jac_trial {
                        self.accept(rho, &jac_trial);
                        accepted = true;
                        let ftol = self.settings.cost_tolerance;
                        if chi2 > 0.0 && actual <= ftol * chi2 && predicted <= ftol * chi2 {
                            self.pending = Some(FitStatus::SmallCostChange);
                        }
                        let g_trial = jac_trial.tr_mul(&r_trial);
                        new_state = Some((x_trial, chi2_trial, r_trial, jac_trial, g_trial));
                    }
                }
            }
        }
        if !accepted {
            self.reject();
        }
        let kv = kv!(
            "lambda" => self.lambda;
            "gain_ratio" => rho;
            "step_norm" => step_norm;
            "accepted" => accepted;
            "qp_iterations" => qp.iterations;
            "qp_polished" => qp.polished;
            "evaluations" => self.counters.evaluations;
        );
        let state = match new_state {
            Some((x_new, chi2_new, r_new, j_new, g_new)) => state
                .param(x_new)
                .cost(chi2_new)
                .residuals(r_new)
                .jacobian(j_new)
                .gradient(g_new),
            None => state,
        };
        Ok((state, Some(kv)))
    }

    fn terminate(&mut self, state: &LmState) -> TerminationStatus {
        match self.decide(state) {
            Some(status) => {
                let reason = status.termination_reason();
                self.status = Some(status);
                TerminationStatus::Terminated(reason)
            }
            None => TerminationStatus::NotTerminated,
        }
    }
}
