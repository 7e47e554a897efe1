//! Solver settings: one struct, a documented default per field, `serde(default)` so a
//! config file overrides only what it names (the Clarabel `DefaultSettings` pattern).

use super::error::SolverError;
use serde::{Deserialize, Serialize};

/// Finite-difference formula for the Jacobian.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FiniteDifference {
    /// One-sided, first order, `n` evaluations per Jacobian (default).
    #[default]
    Forward,
    /// Central (second order), `2n` evaluations per Jacobian; next to a bound the
    /// one-sided three-point formula (also second order) is used instead.
    Central,
}

impl FiniteDifference {
    /// Nominal residual evaluations per Jacobian column.
    pub fn evaluations_per_column(self) -> u64 {
        match self {
            FiniteDifference::Forward => 1,
            FiniteDifference::Central => 2,
        }
    }

    /// The default relative step: `eps^(1/2)` for forward differences (balances the
    /// `O(h)` truncation against the `O(eps/h)` rounding error) and `eps^(1/3)` for the
    /// second-order formulas (Nocedal & Wright, *Numerical Optimization*, 2nd ed., §8.1).
    pub fn default_relative_step(self) -> f64 {
        match self {
            FiniteDifference::Forward => f64::EPSILON.sqrt(),
            FiniteDifference::Central => f64::EPSILON.cbrt(),
        }
    }
}

/// Settings of the bounded Levenberg–Marquardt solver, of the finite-difference Jacobian
/// and of the derivative-free fallback.
///
/// All tolerances refer to the internal (well-scaled) parameter space and to
/// `χ² = ‖r‖²`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SolverSettings {
    /// Maximum number of LM iterations (argmin's `max_iters`; each iteration solves one
    /// QP and, unless the step is too small, evaluates one trial point). Default: `200`.
    pub max_iterations: u64,

    /// Budget of residual evaluations, counting every Jacobian column and every failed
    /// evaluation. Checked before each iteration: the solver stops with
    /// [`FitStatus::MaxEvaluations`](super::FitStatus::MaxEvaluations) if the next
    /// iteration's nominal cost (1 trial point + one Jacobian) would exceed it. Retries
    /// after a failed Jacobian column can exceed it by at most `n`. The start point's
    /// residuals and Jacobian are always evaluated. Default: `5000`.
    pub max_evaluations: u64,

    /// Small-step stop: `‖p‖₂ <= x_tolerance * (‖x‖₂ + x_tolerance)` for the computed
    /// step `p` (the stopping rule of Madsen, Nielsen & Tingleff 2004, §3.2), tested before the trial point
    /// is evaluated. Default: `1e-10`.
    pub x_tolerance: f64,

    /// Small-cost-change stop on an accepted step: the relative actual and predicted
    /// reductions of `χ²` are both `<= cost_tolerance` (MINPACK's `ftol`, Moré 1978).
    /// Default: `1e-12`.
    pub cost_tolerance: f64,

    /// Projected-gradient stop: `max_j |g̃_j| / (‖J_j‖ ‖r‖) <= gradient_tolerance`, the
    /// cosine of the angle between `r` and column `j` of `J` (MINPACK's `gtol`), where
    /// `g̃` is the gradient `Jᵀr` with the components that push out of an active bound set
    /// to zero. Forward-difference Jacobians carry a relative error of about `1e-8`, so
    /// much smaller values are rarely reached on problems with non-zero residuals.
    /// Default: `1e-8`.
    pub gradient_tolerance: f64,

    /// Initial damping `λ₀`, relative to the Moré scaling `DᵀD = diag(JᵀJ)`: the
    /// subproblem matrix is `JᵀJ + λ DᵀD`, so `λ` is dimensionless (this is `τ` of
    /// Madsen, Nielsen & Tingleff 2004, §3.2). Default: `1e-3`.
    pub initial_lambda: f64,

    /// A step is accepted when the gain ratio (actual / predicted reduction of `χ²`)
    /// exceeds this (Moré 1978 uses `1e-4`). Must be in `[0, 1)`. Default: `1e-4`.
    pub accept_ratio: f64,

    /// Finite-difference formula. Default: forward.
    pub finite_difference: FiniteDifference,

    /// Relative finite-difference step: `h_j = step * max(|x_j|, typical_j)`.
    /// `None` (default) means `eps^(1/2) ≈ 1.49e-8` for forward and
    /// `eps^(1/3) ≈ 6.06e-6` for central differences
    /// (see [`FiniteDifference::default_relative_step`]).
    pub relative_step: Option<f64>,

    /// A parameter counts as "at a bound" when `|x_j - b_j| <= bound_tolerance *
    /// max(1, |b_j|)`. Used by the projected-gradient test, by `at_bound` and by the
    /// covariance. Default: `1e-8`.
    pub bound_tolerance: f64,

    /// Singular values of the free-parameter Jacobian below `rcond * σ_max` are treated as
    /// zero in the covariance pseudo-inverse. `None` (default) means
    /// `eps * max(m, n_free)` (the NumPy / SciPy `curve_fit` convention).
    pub covariance_rcond: Option<f64>,

    /// The fit stops with
    /// [`FitStatus::SubproblemFailed`](super::FitStatus::SubproblemFailed) after this many
    /// consecutive QP subproblems that could not be solved (each one raises `λ`, which
    /// makes the next subproblem better conditioned). Default: `5`.
    pub max_subproblem_failures: u32,

    /// Settings passed to Clarabel for the box-constrained step subproblem.
    pub qp: QpSettings,

    /// Settings of the Nelder–Mead fallback.
    pub nelder_mead: NelderMeadSettings,
}

impl Default for SolverSettings {
    fn default() -> Self {
        Self {
            max_iterations: 200,
            max_evaluations: 5000,
            x_tolerance: 1e-10,
            cost_tolerance: 1e-12,
            gradient_tolerance: 1e-8,
            initial_lambda: 1e-3,
            accept_ratio: 1e-4,
            finite_difference: FiniteDifference::Forward,
            relative_step: None,
            bound_tolerance: 1e-8,
            covariance_rcond: None,
            max_subproblem_failures: 5,
            qp: QpSettings::default(),
            nelder_mead: NelderMeadSettings::default(),
        }
    }
}

/// The Clarabel settings exposed for the step subproblem. Clarabel always runs with
/// `verbose = false` (the library never prints).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QpSettings {
    /// Clarabel `max_iter`. Default: `100` (a box QP of a few variables needs ~10–20).
    pub max_iter: u32,
    /// Clarabel `tol_gap_abs`. Default: `1e-10` (Clarabel's own: `1e-8`).
    pub tol_gap_abs: f64,
    /// Clarabel `tol_gap_rel`. Default: `1e-10` (Clarabel's own: `1e-8`).
    pub tol_gap_rel: f64,
    /// Clarabel `tol_feas`. Default: `1e-10` (Clarabel's own: `1e-8`).
    pub tol_feas: f64,
    /// Accept Clarabel's `AlmostSolved` (reduced accuracy) as a usable step. The gain ratio
    /// checks every step anyway. Default: `true`.
    pub accept_almost_solved: bool,
    /// Active-set polishing: from Clarabel's interior-point solution take the active set
    /// (constraints whose dual exceeds their slack), fix those components on their bounds
    /// and solve the remaining equality-constrained system exactly by Cholesky; keep the
    /// polished step when it is feasible and not worse. This removes the interior-point
    /// residual error from the step so that the outer iteration converges to full
    /// accuracy. Default: `true`.
    pub polish: bool,
}

impl Default for QpSettings {
    fn default() -> Self {
        Self {
            max_iter: 100,
            tol_gap_abs: 1e-10,
            tol_gap_rel: 1e-10,
            tol_feas: 1e-10,
            accept_almost_solved: true,
            polish: true,
        }
    }
}

/// Settings of the Nelder–Mead fallback ([`nelder_mead_bounded`](super::nelder_mead_bounded)).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NelderMeadSettings {
    /// Maximum Nelder–Mead iterations (each costs 1, 2 or, for a shrink, `n + 1`
    /// evaluations). Default: `2000`.
    pub max_iterations: u64,
    /// argmin's stopping rule: the standard deviation of `χ²` over the simplex vertices
    /// falls below this absolute value. Default: `1e-10`.
    pub sd_tolerance: f64,
    /// Initial simplex: vertex `j` is the start moved by
    /// `initial_step * max(|x_j|, typical_j)` along parameter `j` (towards the interior
    /// if that would cross a bound), then mapped to the unbounded space. Default: `0.1`.
    pub initial_step: f64,
}

impl Default for NelderMeadSettings {
    fn default() -> Self {
        Self {
            max_iterations: 2000,
            sd_tolerance: 1e-10,
            initial_step: 0.1,
        }
    }
}

fn require(
    ok: bool,
    name: &'static str,
    value: impl std::fmt::Display,
    requirement: &'static str,
) -> Result<(), SolverError> {
    if ok {
        Ok(())
    } else {
        Err(SolverError::InvalidSetting {
            name,
            value: value.to_string(),
            requirement,
        })
    }
}

fn nonneg(x: f64) -> bool {
    x.is_finite() && x >= 0.0
}

fn positive(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

impl SolverSettings {
    /// The relative finite-difference step in effect.
    pub fn effective_relative_step(&self) -> f64 {
        self.relative_step
            .unwrap_or_else(|| self.finite_difference.default_relative_step())
    }

    /// Checks every field's range.
    ///
    /// # Errors
    /// [`SolverError::InvalidSetting`] naming the first offending field.
    pub fn validate(&self) -> Result<(), SolverError> {
        require(
            self.max_iterations > 0,
            "max_iterations",
            self.max_iterations,
            "must be at least 1",
        )?;
        require(
            self.max_evaluations > 0,
            "max_evaluations",
            self.max_evaluations,
            "must be at least 1",
        )?;
        require(
            nonneg(self.x_tolerance),
            "x_tolerance",
            self.x_tolerance,
            "must be finite and >= 0",
        )?;
        require(
            nonneg(self.cost_tolerance),
            "cost_tolerance",
            self.cost_tolerance,
            "must be finite and >= 0",
        )?;
        require(
            nonneg(self.gradient_tolerance),
            "gradient_tolerance",
            self.gradient_tolerance,
            "must be finite and >= 0",
        )?;
        require(
            positive(self.initial_lambda),
            "initial_lambda",
            self.initial_lambda,
            "must be finite and > 0",
        )?;
        require(
            nonneg(self.accept_ratio) && self.accept_ratio < 1.0,
            "accept_ratio",
            self.accept_ratio,
            "must be in [0, 1)",
        )?;
        if let Some(step) = self.relative_step {
            require(
                positive(step) && step < 1.0,
                "relative_step",
                step,
                "must be in (0, 1)",
            )?;
        }
        require(
            nonneg(self.bound_tolerance),
            "bound_tolerance",
            self.bound_tolerance,
            "must be finite and >= 0",
        )?;
        if let Some(rcond) = self.covariance_rcond {
            require(
                nonneg(rcond) && rcond < 1.0,
                "covariance_rcond",
                rcond,
                "must be in [0, 1)",
            )?;
        }
        require(
            self.max_subproblem_failures > 0,
            "max_subproblem_failures",
            self.max_subproblem_failures,
            "must be at least 1",
        )?;
        require(
            self.qp.max_iter > 0,
            "qp.max_iter",
            self.qp.max_iter,
            "must be at least 1",
        )?;
        require(
            positive(self.qp.tol_gap_abs),
            "qp.tol_gap_abs",
            self.qp.tol_gap_abs,
            "must be finite and > 0",
        )?;
        require(
            positive(self.qp.tol_gap_rel),
            "qp.tol_gap_rel",
            self.qp.tol_gap_rel,
            "must be finite and > 0",
        )?;
        require(
            positive(self.qp.tol_feas),
            "qp.tol_feas",
            self.qp.tol_feas,
            "must be finite and > 0",
        )?;
        require(
            self.nelder_mead.max_iterations > 0,
            "nelder_mead.max_iterations",
            self.nelder_mead.max_iterations,
            "must be at least 1",
        )?;
        require(
            nonneg(self.nelder_mead.sd_tolerance),
            "nelder_mead.sd_tolerance",
            self.nelder_mead.sd_tolerance,
            "must be finite and >= 0",
        )?;
        require(
            positive(self.nelder_mead.initial_step),
            "nelder_mead.initial_step",
            self.nelder_mead.initial_step,
            "must be finite and > 0",
        )?;
        Ok(())
    }
}
