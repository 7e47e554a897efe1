//! Reference problems with known answers, and the checks every solver path must pass.

use super::*;
use approx::{assert_abs_diff_eq, assert_relative_eq};
use argmin::core::observers::{Observe, ObserverMode};
use argmin::core::{Error as ArgminError, Executor, State, KV};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

// ---------------------------------------------------------------------------------------
// Reference problems
// ---------------------------------------------------------------------------------------

/// `r = A x - b`; counts its evaluations.
struct Linear {
    a: Matrix,
    b: Vector,
    calls: AtomicU64,
}

impl Linear {
    fn new(a: Matrix, b: Vector) -> Self {
        Self {
            a,
            b,
            calls: AtomicU64::new(0),
        }
    }

    /// `(AᵀA)⁻¹` and `x* = (AᵀA)⁻¹ Aᵀ b`, the analytic answers.
    fn normal_equations(&self) -> (Vector, Matrix) {
        let ata = self.a.tr_mul(&self.a);
        let inv = ata.try_inverse().expect("test matrix has full rank");
        let x = &inv * self.a.tr_mul(&self.b);
        (x, inv)
    }
}

impl ResidualProblem for Linear {
    type Error = EvalError;
    fn n_params(&self) -> usize {
        self.a.ncols()
    }
    fn n_residuals(&self) -> usize {
        self.a.nrows()
    }
    fn residuals(&self, x: &Vector) -> Result<Vector, EvalError> {
        self.calls.fetch_add(1, Ordering::Relaxed);
        Ok(&self.a * x - &self.b)
    }
}

/// Quadratic-polynomial design with fixed pseudo-noise (non-zero residual at the optimum).
fn polynomial_design() -> Linear {
    let t: Vec<f64> = (0..9).map(|i| 0.5 * i as f64).collect();
    let noise = [0.03, -0.02, 0.05, -0.04, 0.01, 0.02, -0.05, 0.04, -0.01];
    let a = Matrix::from_fn(t.len(), 3, |i, j| t[i].powi(j as i32));
    let b = Vector::from_fn(t.len(), |i, _| {
        1.0 + 0.5 * t[i] - 0.1 * t[i] * t[i] + noise[i]
    });
    Linear::new(a, b)
}

/// What the Rosenbrock problem does for `x2 < threshold`.
#[derive(Clone, Copy)]
enum Region {
    Everywhere,
    FailBelow(f64),
    FatalBelow(f64),
}

/// Rosenbrock as residuals `[10 (x2 - x1²), 1 - x1]`, minimum `(1, 1)`.
struct Rosenbrock {
    region: Region,
    outside_box: AtomicBool,
    bounds: Option<Bounds>,
}

impl Rosenbrock {
    fn new(region: Region) -> Self {
        Self {
            region,
            outside_box: AtomicBool::new(false),
            bounds: None,
        }
    }
}

impl ResidualProblem for Rosenbrock {
    type Error = EvalError;
    fn n_params(&self) -> usize {
        2
    }
    fn n_residuals(&self) -> usize {
        2
    }
    fn residuals(&self, x: &Vector) -> Result<Vector, EvalError> {
        if let Some(b) = &self.bounds {
            if !b.contains(x.as_slice()) {
                self.outside_box.store(true, Ordering::Relaxed);
            }
        }
        match self.region {
            Region::FailBelow(t) if x[1] < t => {
                return Err(EvalError::Failed {
                    reason: format!("diverged at x2 = {}", x[1]),
                })
            }
            Region::FatalBelow(t) if x[1] < t => {
                return Err(EvalError::Fatal {
                    reason: "simulation input deck missing".to_string(),
                })
            }
            _ => {}
        }
        Ok(Vector::from_vec(vec![
            10.0 * (x[1] - x[0] * x[0]),
            1.0 - x[0],
        ]))
    }
}

/// `y = a exp(-b t)` (one term) or `a1 exp(-b1 t) + a2 exp(-b2 t)` (two terms).
struct Decay {
    t: Vec<f64>,
    y: Vec<f64>,
    terms: usize,
    calls: AtomicU64,
}

impl Decay {
    fn model(terms: usize, p: &[f64], t: f64) -> f64 {
        (0..terms)
            .map(|k| p[2 * k] * (-p[2 * k + 1] * t).exp())
            .sum()
    }

    fn exact(truth: &[f64], n: usize, dt: f64) -> Self {
        let terms = truth.len() / 2;
        let t: Vec<f64> = (0..n).map(|i| dt * i as f64).collect();
        let y = t.iter().map(|&t| Self::model(terms, truth, t)).collect();
        Self {
            t,
            y,
            terms,
            calls: AtomicU64::new(0),
        }
    }

    fn noisy(truth: &[f64], n: usize, dt: f64, sigma: f64, seed: u64) -> Self {
        let mut d = Self::exact(truth, n, dt);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for y in &mut d.y {
            *y += sigma * rng.random_range(-1.0..1.0);
        }
        d
    }
}

impl ResidualProblem for Decay {
    type Error = EvalError;
    fn n_params(&self) -> usize {
        2 * self.terms
    }
    fn n_residuals(&self) -> usize {
        self.t.len()
    }
    fn residuals(&self, x: &Vector) -> Result<Vector, EvalError> {
        self.calls.fetch_add(1, Ordering::Relaxed);
        Ok(Vector::from_iterator(
            self.t.len(),
            self.t
                .iter()
                .zip(&self.y)
                .map(|(&t, &y)| Self::model(self.terms, x.as_slice(), t) - y),
        ))
    }
}

/// One parameter, two minima: `r = [x² - 1, 0.3 (x + 1)]`. Global minimum `x = -1`
/// (`χ² = 0`), local minimum near `x = 0.955` (`χ² ≈ 0.35`).
struct DoubleWell;

impl ResidualProblem for DoubleWell {
    type Error = EvalError;
    fn n_params(&self) -> usize {
        1
    }
    fn n_residuals(&self) -> usize {
        2
    }
    fn residuals(&self, x: &Vector) -> Result<Vector, EvalError> {
        Ok(Vector::from_vec(vec![
            x[0] * x[0] - 1.0,
            0.3 * (x[0] + 1.0),
        ]))
    }
}

fn unbounded(n: usize) -> Bounds {
    Bounds::unbounded(n)
}

fn bounds(lower: &[f64], upper: &[f64]) -> Bounds {
    Bounds::new(lower.to_vec(), upper.to_vec()).expect("valid test bounds")
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool")
}

fn bits(v: impl IntoIterator<Item = f64>) -> Vec<u64> {
    v.into_iter().map(f64::to_bits).collect()
}

// ---------------------------------------------------------------------------------------
// Levenberg–Marquardt against analytic answers
// ---------------------------------------------------------------------------------------

#[test]
fn linear_least_squares_should_match_normal_equations_and_covariance() {
    let problem = polynomial_design();
    let (x_exact, cov_exact) = problem.normal_equations();
    let fit = fit_bounded(
        &problem,
        &[0.0, 0.0, 0.0],
        &unbounded(3),
        &SolverSettings::default(),
    )
    .expect("fit");
    assert!(fit.status.is_converged(), "status {:?}", fit.status);
    assert_relative_eq!(fit.x, x_exact, max_relative = 1e-9, epsilon = 1e-10);
    assert_relative_eq!(fit.covariance.matrix, cov_exact, max_relative = 1e-10);
    assert_eq!(fit.covariance.status, CovarianceStatus::FullRank);
    assert_eq!(fit.at_bound, vec![AtBound::Free; 3]);
    let chi2_exact = (&problem.a * &x_exact - &problem.b).norm_squared();
    assert_relative_eq!(fit.chi_square, chi2_exact, max_relative = 1e-12);
    assert_relative_eq!(fit.chi_square, fit.residuals.norm_squared());
    assert_eq!(
        fit.counters.evaluations,
        problem.calls.load(Ordering::Relaxed)
    );
}

#[test]
fn rosenbrock_should_converge_to_one_one() {
    let problem = Rosenbrock::new(Region::Everywhere);
    let fit = fit_bounded(
        &problem,
        &[-1.2, 1.0],
        &unbounded(2),
        &SolverSettings::default(),
    )
    .expect("fit");
    assert!(fit.status.is_converged(), "status {:?}", fit.status);
    assert_abs_diff_eq!(fit.x[0], 1.0, epsilon = 1e-8);
    assert_abs_diff_eq!(fit.x[1], 1.0, epsilon = 1e-8);
    assert!(fit.chi_square < 1e-16);
}

#[test]
fn rosenbrock_with_central_differences_should_converge_too() {
    let problem = Rosenbrock::new(Region::Everywhere);
    let settings = SolverSettings {
        finite_difference: FiniteDifference::Central,
        ..SolverSettings::default()
    };
    let fit = fit_bounded(&problem, &[-1.2, 1.0], &unbounded(2), &settings).expect("fit");
    assert!(fit.status.is_converged(), "status {:?}", fit.status);
    assert_abs_diff_eq!(fit.x[0], 1.0, epsilon = 1e-8);
    assert_abs_diff_eq!(fit.x[1], 1.0, epsilon = 1e-8);
}

/// `min ‖A x - b‖²` with `x1 <= 0.5`, where the unconstrained optimum has `x1 > 0.5`.
fn bounded_linear_case() -> (Linear, Bounds) {
    let a = Matrix::from_row_slice(4, 2, &[1.0, 0.5, 0.5, 1.0, 1.0, 1.0, 0.2, -0.3]);
    let b = Vector::from_vec(vec![2.0, 1.0, 2.5, 0.1]);
    (Linear::new(a, b), bounds(&[-1.0, -5.0], &[0.5, 5.0]))
}

#[test]
fn bounded_problem_should_stop_on_projected_gradient_at_the_bound() {
    let (problem, bounds) = bounded_linear_case();
    let (x_free, _) = problem.normal_equations();
    assert!(
        x_free[0] > 0.5,
        "test needs the unconstrained optimum outside"
    );

    // Analytic bounded solution: x1 = 0.5, x2 minimises ‖a2 x2 - (b - a1 x1)‖².
    let a1 = problem.a.column(0).into_owned();
    let a2 = problem.a.column(1).into_owned();
    let rhs = &problem.b - &a1 * 0.5;
    let x2 = a2.dot(&rhs) / a2.dot(&a2);
    let x_exact = Vector::from_vec(vec![0.5, x2]);
    // KKT: the gradient pushes x1 out through its upper bound.
    let g = problem.a.tr_mul(&(&problem.a * &x_exact - &problem.b));
    assert!(g[0] < 0.0 && g[1].abs() < 1e-12);

    let fit = fit_bounded(&problem, &[0.0, 0.0], &bounds, &SolverSettings::default()).expect("fit");
    assert_eq!(fit.status, FitStatus::SmallGradient);
    assert_eq!(fit.at_bound, vec![AtBound::Upper, AtBound::Free]);
    assert_eq!(fit.x[0], 0.5, "a polished step lands exactly on the bound");
    assert_relative_eq!(fit.x[1], x2, max_relative = 1e-8);
    // Covariance of the free parameter only: 1 / ‖a2‖².
    assert_eq!(fit.covariance.free, vec![1]);
    assert_relative_eq!(
        fit.covariance.matrix[(1, 1)],
        1.0 / a2.dot(&a2),
        max_relative = 1e-7
    );
    assert_eq!(fit.covariance.matrix[(0, 0)], 0.0);
    assert_eq!(fit.covariance.matrix[(0, 1)], 0.0);
}

#[test]
fn bounded_rosenbrock_should_end_on_the_bound_at_the_analytic_point() {
    // With x1 <= 0.5 the minimum is (0.5, 0.25): there ∂χ²/∂x1 = -1 < 0 pushes outwards.
    let problem = Rosenbrock::new(Region::Everywhere);
    let b = bounds(&[-2.0, -1.0], &[0.5, 3.0]);
    let fit = fit_bounded(&problem, &[-1.2, 1.0], &b, &SolverSettings::default()).expect("fit");
    assert_eq!(fit.status, FitStatus::SmallGradient);
    assert_eq!(fit.at_bound, vec![AtBound::Upper, AtBound::Free]);
    assert_eq!(fit.x[0], 0.5);
    assert_abs_diff_eq!(fit.x[1], 0.25, epsilon = 1e-10);
    assert_relative_eq!(fit.chi_square, 0.25, max_relative = 1e-12);
    assert_eq!(fit.covariance.free, vec![1]);
}

#[test]
fn lower_bound_should_be_reported_as_lower() {
    // Same problem mirrored: x1 >= -0.5 with the optimum at x1 < -0.5.
    let (problem, _) = bounded_linear_case();
    let mirrored = Linear::new(problem.a.clone(), -problem.b.clone());
    let b = bounds(&[-0.5, -5.0], &[1.0, 5.0]);
    let fit = fit_bounded(&mirrored, &[0.0, 0.0], &b, &SolverSettings::default()).expect("fit");
    assert_eq!(fit.at_bound, vec![AtBound::Lower, AtBound::Free]);
    assert_eq!(fit.x[0], -0.5);
    assert_eq!(fit.status, FitStatus::SmallGradient);
}

#[test]
fn exponential_decay_should_be_recovered_from_a_start_two_times_off() {
    let truth = [2.5, 1.3];
    let problem = Decay::exact(&truth, 20, 0.25);
    let b = bounds(&[0.0, 0.0], &[100.0, 10.0]);
    let fit = fit_bounded(&problem, &[5.0, 2.6], &b, &SolverSettings::default()).expect("fit");
    assert!(fit.status.is_converged(), "status {:?}", fit.status);
    assert_abs_diff_eq!(fit.x[0], truth[0], epsilon = 1e-8);
    assert_abs_diff_eq!(fit.x[1], truth[1], epsilon = 1e-8);
    assert!(
        fit.counters.evaluations <= 40,
        "took {} evaluations",
        fit.counters.evaluations
    );
    assert_eq!(
        fit.counters.evaluations,
        problem.calls.load(Ordering::Relaxed)
    );
}

// ---------------------------------------------------------------------------------------
// Failed evaluations
// ---------------------------------------------------------------------------------------

#[test]
fn failed_evaluations_should_be_rejected_steps_and_the_fit_should_still_converge() {
    // The first Gauss–Newton step from (-1.2, 1) heads for x2 ≈ -3.8, and the valley
    // x2 = x1² grazes x2 = 0: many trial points fall into the failing half-plane.
    let problem = Rosenbrock::new(Region::FailBelow(0.0));
    let fit = fit_bounded(
        &problem,
        &[-1.2, 1.0],
        &unbounded(2),
        &SolverSettings::default(),
    )
    .expect("fit");
    assert!(fit.counters.failed_evaluations >= 10);
    assert!(fit.counters.rejected_steps >= fit.counters.failed_evaluations);
    assert!(fit.status.is_converged(), "status {:?}", fit.status);
    assert_abs_diff_eq!(fit.x[0], 1.0, epsilon = 1e-8);
    assert_abs_diff_eq!(fit.x[1], 1.0, epsilon = 1e-8);
}

#[test]
fn a_fit_stuck_at_the_edge_of_a_failing_region_should_say_so() {
    // With x2 < 0.2 failing, the valley towards (1, 1) is cut off; the fit stalls on the
    // edge and must not report convergence.
    let problem = Rosenbrock::new(Region::FailBelow(0.2));
    let fit = fit_bounded(
        &problem,
        &[-1.2, 1.0],
        &unbounded(2),
        &SolverSettings::default(),
    )
    .expect("fit");
    assert!(
        matches!(fit.status, FitStatus::StalledAtFailedEvaluations { failed_since_accept } if failed_since_accept > 0),
        "status {:?}",
        fit.status
    );
    assert!(!fit.status.is_converged());
    assert!(fit.x[1] >= 0.2);
}

#[test]
fn fatal_evaluation_error_should_abort_with_that_error() {
    let problem = Rosenbrock::new(Region::FatalBelow(-0.5));
    let err = fit_bounded(
        &problem,
        &[-1.2, 1.0],
        &unbounded(2),
        &SolverSettings::default(),
    )
    .expect_err("must abort");
    let SolverError::FatalEvaluation { x, source } = &err else {
        panic!("expected FatalEvaluation, got {err:?}");
    };
    assert!(x[1] < -0.5, "reported at the trial point {x:?}");
    assert_eq!(
        source.downcast_ref::<EvalError>(),
        Some(&EvalError::Fatal {
            reason: "simulation input deck missing".to_string()
        })
    );
    assert!(err.is_fatal());
}

#[test]
fn failure_at_the_start_point_should_be_a_typed_error() {
    let problem = Rosenbrock::new(Region::FailBelow(2.0));
    let err = fit_bounded(
        &problem,
        &[-1.2, 1.0],
        &unbounded(2),
        &SolverSettings::default(),
    )
    .expect_err("start fails");
    assert!(
        matches!(&err, SolverError::StartEvaluationFailed { x, .. } if x == &vec![-1.2, 1.0]),
        "{err:?}"
    );
}

#[test]
fn start_outside_bounds_should_be_rejected_with_the_value() {
    let problem = Rosenbrock::new(Region::Everywhere);
    let err = fit_bounded(
        &problem,
        &[3.0, 0.0],
        &bounds(&[-2.0, -2.0], &[2.0, 2.0]),
        &SolverSettings::default(),
    )
    .expect_err("outside");
    assert!(matches!(
        err,
        SolverError::StartOutsideBounds { index: 0, value, .. } if value == 3.0
    ));
}

#[test]
fn residual_vector_of_wrong_length_should_be_fatal() {
    struct Short;
    impl ResidualProblem for Short {
        type Error = EvalError;
        fn n_params(&self) -> usize {
            1
        }
        fn n_residuals(&self) -> usize {
            3
        }
        fn residuals(&self, x: &Vector) -> Result<Vector, EvalError> {
            Ok(Vector::from_vec(vec![x[0]]))
        }
    }
    let err = fit_bounded(&Short, &[1.0], &unbounded(1), &SolverSettings::default())
        .expect_err("wrong length");
    assert!(matches!(
        err,
        SolverError::ResidualLengthMismatch {
            expected: 3,
            got: 1
        }
    ));
}

#[test]
fn invalid_bounds_should_be_rejected_with_the_values() {
    assert!(matches!(
        Bounds::new(vec![1.0], vec![1.0]),
        Err(SolverError::InvalidBound { index: 0, .. })
    ));
    assert!(matches!(
        Bounds::new(vec![0.0, f64::NAN], vec![1.0, 1.0]),
        Err(SolverError::InvalidBound { index: 1, .. })
    ));
    assert!(matches!(
        Bounds::new(vec![0.0], vec![1.0, 2.0]),
        Err(SolverError::BoundsLengthMismatch { lower: 1, upper: 2 })
    ));
}

// ---------------------------------------------------------------------------------------
// Stopping rules and limits
// ---------------------------------------------------------------------------------------

#[test]
fn max_evaluations_should_stop_with_its_own_status_without_exceeding_the_budget() {
    let problem = Rosenbrock::new(Region::Everywhere);
    let settings = SolverSettings {
        max_evaluations: 12,
        ..SolverSettings::default()
    };
    let fit = fit_bounded(&problem, &[-1.2, 1.0], &unbounded(2), &settings).expect("fit");
    assert_eq!(fit.status, FitStatus::MaxEvaluations);
    assert!(fit.counters.evaluations <= 12);
    assert!(fit.counters.evaluations + 3 > 12, "stopped too early");
    assert!(!fit.status.is_converged());
    assert!(matches!(
        fit.termination_reason,
        argmin::core::TerminationReason::SolverExit(_)
    ));
}

#[test]
fn max_iterations_should_stop_with_its_own_status() {
    let problem = Rosenbrock::new(Region::Everywhere);
    let settings = SolverSettings {
        max_iterations: 3,
        ..SolverSettings::default()
    };
    let fit = fit_bounded(&problem, &[-1.2, 1.0], &unbounded(2), &settings).expect("fit");
    assert_eq!(fit.status, FitStatus::MaxIterations);
    assert_eq!(fit.iterations, 3);
    assert_eq!(
        fit.termination_reason,
        argmin::core::TerminationReason::MaxItersReached
    );
}

#[test]
fn clarabel_failures_should_map_to_a_subproblem_status_not_a_panic() {
    // One interior-point iteration cannot reach the tolerances: Clarabel reports
    // MaxIterations for every subproblem.
    let (problem, bounds) = bounded_linear_case();
    let settings = SolverSettings {
        qp: QpSettings {
            max_iter: 1,
            ..QpSettings::default()
        },
        ..SolverSettings::default()
    };
    let fit = fit_bounded(&problem, &[0.0, 0.0], &bounds, &settings).expect("fit");
    assert_eq!(
        fit.status,
        FitStatus::SubproblemFailed {
            failure: QpFailure::NotSolved {
                status: QpStatus::MaxIterations,
                iterations: 1
            }
        }
    );
    assert_eq!(fit.counters.subproblem_failures, 5);
    assert_eq!(fit.iterations, 5);
    assert_eq!(fit.counters.evaluations, 3, "no trial point was evaluated");
    assert!(!fit.status.is_converged());
}

#[test]
fn non_finite_subproblem_data_should_be_a_failure_not_a_call_into_clarabel() {
    let h = Matrix::from_element(1, 1, f64::INFINITY);
    let g = Vector::from_element(1, 1.0);
    let out = qp::solve_box_qp(&h, &g, &[-1.0], &[1.0], &QpSettings::default()).expect("setup");
    assert!(matches!(out, Err(QpFailure::NonFinite)));
}

#[test]
fn start_at_the_optimum_should_stop_before_the_first_iteration() {
    let problem = polynomial_design();
    let (x_exact, _) = problem.normal_equations();
    let fit = fit_bounded(
        &problem,
        x_exact.as_slice(),
        &unbounded(3),
        &SolverSettings::default(),
    )
    .expect("fit");
    assert_eq!(fit.status, FitStatus::SmallGradient);
    assert_eq!(fit.iterations, 0);
    assert_eq!(fit.counters.evaluations, 4, "r(x0) and a 3-column Jacobian");
}

#[test]
fn small_step_and_small_cost_change_should_be_distinguishable() {
    // Zero-residual problem: the gradient cosine does not vanish, so the fit ends on a
    // small step.
    let problem = Decay::exact(&[2.5, 1.3], 20, 0.25);
    let fit = fit_bounded(
        &problem,
        &[5.0, 2.6],
        &unbounded(2),
        &SolverSettings::default(),
    )
    .expect("fit");
    assert_eq!(fit.status, FitStatus::SmallStep);

    // With the gradient and step tests switched off, a loose cost tolerance ends the fit.
    let settings = SolverSettings {
        gradient_tolerance: 0.0,
        x_tolerance: 0.0,
        cost_tolerance: 1e-3,
        ..SolverSettings::default()
    };
    let noisy = Decay::noisy(&[2.5, 1.3], 20, 0.25, 0.01, 7);
    let fit = fit_bounded(&noisy, &[2.0, 1.0], &unbounded(2), &settings).expect("fit");
    assert_eq!(fit.status, FitStatus::SmallCostChange);
    assert!(fit.status.is_converged());
}

// ---------------------------------------------------------------------------------------
// Determinism
// ---------------------------------------------------------------------------------------

#[test]
fn fit_should_be_bit_identical_with_one_and_two_threads() {
    let problem = Decay::noisy(&[2.0, 0.4, 1.0, 3.0], 40, 0.1, 0.01, 11);
    let b = bounds(&[0.0, 0.0, 0.0, 0.0], &[10.0, 10.0, 10.0, 10.0]);
    let run = |threads: usize, kind: FiniteDifference| {
        let settings = SolverSettings {
            finite_difference: kind,
            ..SolverSettings::default()
        };
        pool(threads).install(|| fit_bounded(&problem, &[1.5, 0.6, 1.5, 2.0], &b, &settings))
    };
    for kind in [FiniteDifference::Forward, FiniteDifference::Central] {
        let one = run(1, kind).expect("fit");
        let two = run(2, kind).expect("fit");
        assert!(one.status.is_converged(), "status {:?}", one.status);
        assert_eq!(bits(one.x.iter().copied()), bits(two.x.iter().copied()));
        assert_eq!(
            bits(one.covariance.matrix.iter().copied()),
            bits(two.covariance.matrix.iter().copied())
        );
        assert_eq!(one.chi_square.to_bits(), two.chi_square.to_bits());
        assert_eq!(one.counters, two.counters);
        assert_eq!(one.iterations, two.iterations);
    }
}

#[test]
fn jacobian_should_be_bit_identical_across_pool_sizes() {
    let problem = Decay::noisy(&[2.0, 0.4, 1.0, 3.0], 40, 0.1, 0.01, 3);
    let x = Vector::from_vec(vec![1.9, 0.5, 1.1, 2.7]);
    let r = problem.residuals(&x).expect("r");
    let b = unbounded(4);
    let jac = |threads: usize| {
        pool(threads).install(|| {
            finite_difference_jacobian(&problem, &x, &r, &b, FiniteDifference::Central, 1e-5)
                .result
                .expect("jacobian")
        })
    };
    assert_eq!(bits(jac(1).iter().copied()), bits(jac(2).iter().copied()));
}

// ---------------------------------------------------------------------------------------
// Finite differences
// ---------------------------------------------------------------------------------------

/// `r = [x0², x0 x1, sin x1]` with an analytic Jacobian; panics outside `[0, 1]²`.
struct BoxedSmooth;

impl BoxedSmooth {
    fn analytic(x: &Vector) -> Matrix {
        Matrix::from_row_slice(3, 2, &[2.0 * x[0], 0.0, x[1], x[0], 0.0, x[1].cos()])
    }
}

impl ResidualProblem for BoxedSmooth {
    type Error = EvalError;
    fn n_params(&self) -> usize {
        2
    }
    fn n_residuals(&self) -> usize {
        3
    }
    fn residuals(&self, x: &Vector) -> Result<Vector, EvalError> {
        if x.iter().any(|v| !(0.0..=1.0).contains(v)) {
            return Err(EvalError::Fatal {
                reason: format!("evaluated outside the box at {x:?}"),
            });
        }
        Ok(Vector::from_vec(vec![x[0] * x[0], x[0] * x[1], x[1].sin()]))
    }
}

#[test]
fn forward_jacobian_should_step_inward_at_the_bounds_and_cost_n_evaluations() {
    let b = bounds(&[0.0, 0.0], &[1.0, 1.0]);
    for x in [[1.0, 0.0], [0.0, 1.0], [0.5, 1.0]] {
        let x = Vector::from_column_slice(&x);
        let r = BoxedSmooth.residuals(&x).expect("r");
        let eval = finite_difference_jacobian(
            &BoxedSmooth,
            &x,
            &r,
            &b,
            FiniteDifference::Forward,
            f64::EPSILON.sqrt(),
        );
        assert_eq!(eval.evaluations, 2);
        let jac = eval.result.expect("inside the box");
        assert_relative_eq!(jac, BoxedSmooth::analytic(&x), epsilon = 1e-7);
    }
}

#[test]
fn central_jacobian_should_be_second_order_accurate_also_next_to_a_bound() {
    let b = bounds(&[0.0, 0.0], &[1.0, 1.0]);
    for x in [[0.4, 0.7], [1.0, 0.3], [0.2, 0.0]] {
        let x = Vector::from_column_slice(&x);
        let r = BoxedSmooth.residuals(&x).expect("r");
        let eval = finite_difference_jacobian(
            &BoxedSmooth,
            &x,
            &r,
            &b,
            FiniteDifference::Central,
            f64::EPSILON.cbrt(),
        );
        assert_eq!(eval.evaluations, 4);
        let err = (eval.result.expect("inside the box") - BoxedSmooth::analytic(&x)).amax();
        assert!(err < 1e-9, "central error {err:e} at {x:?}");
    }
}

#[test]
fn jacobian_column_should_fall_back_to_the_other_side_when_one_side_fails() {
    // Fails for x2 < 1 - 1e-9: the forward (upward) step is fine, a backward one is not.
    struct OneSided;
    impl ResidualProblem for OneSided {
        type Error = EvalError;
        fn n_params(&self) -> usize {
            1
        }
        fn n_residuals(&self) -> usize {
            1
        }
        fn residuals(&self, x: &Vector) -> Result<Vector, EvalError> {
            if x[0] > 1.0 {
                return Err(EvalError::Failed {
                    reason: "above 1".into(),
                });
            }
            Ok(Vector::from_vec(vec![3.0 * x[0]]))
        }
    }
    let x = Vector::from_vec(vec![1.0]);
    let r = OneSided.residuals(&x).expect("r");
    let eval = finite_difference_jacobian(
        &OneSided,
        &x,
        &r,
        &unbounded(1),
        FiniteDifference::Forward,
        1e-8,
    );
    assert_eq!(eval.evaluations, 2);
    assert_eq!(eval.failed_evaluations, 1);
    assert_relative_eq!(eval.result.expect("fallback")[(0, 0)], 3.0, epsilon = 1e-6);
}

// ---------------------------------------------------------------------------------------
// QP subproblem
// ---------------------------------------------------------------------------------------

#[test]
fn box_qp_with_diagonal_hessian_should_clip_the_newton_step() {
    let h = Matrix::from_diagonal(&Vector::from_vec(vec![2.0, 4.0, 1.0]));
    let g = Vector::from_vec(vec![-4.0, 2.0, -0.25]);
    // Unconstrained: (2, -0.5, 0.25); box clips the first two.
    let lo = [-1.0, -0.2, f64::NEG_INFINITY];
    let hi = [1.0, 1.0, f64::INFINITY];
    let sol = qp::solve_box_qp(&h, &g, &lo, &hi, &QpSettings::default())
        .expect("setup")
        .expect("solved");
    assert!(sol.polished);
    assert_eq!(sol.step[0], 1.0);
    assert_eq!(sol.step[1], -0.2);
    assert_relative_eq!(sol.step[2], 0.25, max_relative = 1e-14);
    assert_eq!(sol.at_upper, vec![true, false, false]);
    assert_eq!(sol.at_lower, vec![false, true, false]);
}

#[test]
fn box_qp_should_match_brute_force_active_set_enumeration() {
    // Coupled 3-variable QP; the optimum is the best feasible KKT point over all 3^3
    // assignments of (free, lower, upper).
    let m = Matrix::from_row_slice(3, 3, &[2.0, 0.3, -0.4, 0.1, 1.5, 0.2, -0.2, 0.5, 1.0]);
    let h = m.tr_mul(&m) + Matrix::identity(3, 3) * 0.1;
    let g = Vector::from_vec(vec![-3.0, 1.0, -0.5]);
    let lo = [-0.5, -0.5, -0.5];
    let hi = [0.5, 0.5, 0.5];
    let f = |p: &Vector| 0.5 * p.dot(&(&h * p)) + g.dot(p);
    let mut best = f64::INFINITY;
    for code in 0..27usize {
        let state: Vec<usize> = (0..3).map(|j| (code / 3usize.pow(j as u32)) % 3).collect();
        let free: Vec<usize> = (0..3).filter(|&j| state[j] == 0).collect();
        let mut p = Vector::from_fn(3, |j, _| match state[j] {
            1 => lo[j],
            2 => hi[j],
            _ => 0.0,
        });
        if !free.is_empty() {
            let hff = Matrix::from_fn(free.len(), free.len(), |a, b| h[(free[a], free[b])]);
            let hp = &h * &p;
            let rhs = Vector::from_fn(free.len(), |a, _| -(g[free[a]] + hp[free[a]]));
            let pf = hff.lu().solve(&rhs).expect("pd");
            for (a, &j) in free.iter().enumerate() {
                p[j] = pf[a];
            }
        }
        if (0..3).all(|j| p[j] >= lo[j] - 1e-15 && p[j] <= hi[j] + 1e-15) {
            best = best.min(f(&p));
        }
    }
    let sol = qp::solve_box_qp(&h, &g, &lo, &hi, &QpSettings::default())
        .expect("setup")
        .expect("solved");
    assert_relative_eq!(f(&sol.step), best, max_relative = 1e-13);
    assert!(sol.polished);
}

// ---------------------------------------------------------------------------------------
// Covariance
// ---------------------------------------------------------------------------------------

#[test]
fn rank_deficient_jacobian_should_give_the_pseudo_inverse_and_say_so() {
    // Columns 0 and 1 identical: only their sum is determined.
    let j = Matrix::from_row_slice(3, 3, &[1.0, 1.0, 0.0, 2.0, 2.0, 1.0, 0.0, 0.0, 3.0]);
    let cov = gauss_newton_covariance(&j, &[AtBound::Free; 3], None);
    assert_eq!(
        cov.status,
        CovarianceStatus::RankDeficient { rank: 2, n_free: 3 }
    );
    let jtj = j.tr_mul(&j);
    let pinv = jtj.clone().pseudo_inverse(1e-12).expect("pinv");
    assert_relative_eq!(cov.matrix, pinv, max_relative = 1e-10, epsilon = 1e-12);
    // Moore–Penrose property: A A⁺ A = A.
    assert_relative_eq!(&jtj * &cov.matrix * &jtj, jtj, epsilon = 1e-10);
}

#[test]
fn all_parameters_at_bounds_should_give_no_free_parameters() {
    let j = Matrix::identity(2, 2);
    let cov = gauss_newton_covariance(&j, &[AtBound::Lower, AtBound::Upper], None);
    assert_eq!(cov.status, CovarianceStatus::NoFreeParameters);
    assert_eq!(cov.matrix, Matrix::zeros(2, 2));
    assert_eq!(cov.standard_errors(), vec![0.0, 0.0]);
}

/// With the least-squares conditional covariance, adding the bound parameters back gives
/// `(JᵀJ)⁻¹` over all columns (the Schur complement identity), whichever is at a bound.
#[test]
fn bound_parameters_added_back_should_give_the_full_gauss_newton_covariance() {
    let j = Matrix::from_row_slice(
        5,
        3,
        &[
            1.0, 0.9, 0.1, 0.5, 0.7, -0.3, 2.0, 1.5, 0.4, -0.2, 0.1, 1.0, 0.3, 0.2, 0.8,
        ],
    );
    let full = gauss_newton_covariance(&j, &[AtBound::Free; 3], None).matrix;
    for at_bound in [
        [AtBound::Free, AtBound::Lower, AtBound::Free],
        [AtBound::Upper, AtBound::Free, AtBound::Lower],
    ] {
        let conditional = gauss_newton_covariance(&j, &at_bound, None);
        assert_eq!(
            conditional.matrix[(1, 1)] == 0.0,
            at_bound[1] != AtBound::Free
        );
        let with =
            with_bound_parameters(&conditional.matrix, &j, &at_bound, None).expect("full rank");
        assert_relative_eq!(with, full, max_relative = 1e-10, epsilon = 1e-14);
    }
    // Nothing at a bound, or a bound column the data do not inform: nothing to add.
    assert!(with_bound_parameters(&full, &j, &[AtBound::Free; 3], None).is_none());
    let mut blind = j.clone();
    blind.column_mut(2).fill(0.0);
    let at_bound = [AtBound::Free, AtBound::Free, AtBound::Lower];
    let conditional = gauss_newton_covariance(&blind, &at_bound, None).matrix;
    assert!(with_bound_parameters(&conditional, &blind, &at_bound, None).is_none());
}

/// Repeated linear experiments `y = a x1 + b x2 + e`, `b >= 0`, columns correlated so that
/// the estimates' correlation is 0.9, the truth of `b` one sd inside its bound. When the fit
/// pins `b` at 0 (about 16 % of draws), `a` is biased by 0.9 of its own sd: the interval
/// conditional on `b` (width `sqrt(1 - 0.9^2)` = 0.44 of it) covers `a` about 46 % of the
/// time there; with `b`'s uncertainty added back, 99.2 % there and 97.3 % over all (the
/// interval is conservative only where the bound is active; expected values by a 4e6-draw
/// simulation of the same Gaussians). 4,000 draws: every bound is 5 binomial sds or more
/// from its expected count.
#[test]
fn a_nuisance_at_its_bound_should_not_shrink_the_others_interval() {
    let mut rng = ChaCha8Rng::seed_from_u64(37);
    let m = 20;
    // x2 = 0.9 x1 + sqrt(1 - 0.81) w, with x1, w orthonormal: corr(x1, x2) = 0.9, so
    // corr(a_hat, b_hat) = -0.9 (the sign does not matter).
    let x1: Vec<f64> = (0..m)
        .map(|i| if i % 2 == 0 { 1.0 } else { -1.0 } / (m as f64).sqrt())
        .collect();
    let w: Vec<f64> = (0..m)
        .map(|i| if (i / 2) % 2 == 0 { 1.0 } else { -1.0 } / (m as f64).sqrt())
        .collect();
    let x2: Vec<f64> = x1
        .iter()
        .zip(&w)
        .map(|(a, b)| 0.9 * a + 0.19_f64.sqrt() * b)
        .collect();
    let j = Matrix::from_fn(m, 2, |i, k| if k == 0 { x1[i] } else { x2[i] });
    let full = gauss_newton_covariance(&j, &[AtBound::Free; 2], None).matrix;
    let (a_true, b_true) = (1.0, full[(1, 1)].sqrt());
    let normal = rand_distr::StandardNormal;
    let (mut n_pinned, mut pinned_conditional, mut pinned_with, mut all_with) = (0, 0, 0, 0);
    let draws = 4000;
    for _ in 0..draws {
        let y: Vec<f64> = (0..m)
            .map(|i| a_true * x1[i] + b_true * x2[i] + rng.sample::<f64, _>(normal))
            .collect();
        let jty = [
            x1.iter().zip(&y).map(|(a, b)| a * b).sum::<f64>(),
            x2.iter().zip(&y).map(|(a, b)| a * b).sum::<f64>(),
        ];
        let b_hat = full[(1, 0)] * jty[0] + full[(1, 1)] * jty[1];
        let (a_hat, at_bound) = if b_hat >= 0.0 {
            (
                full[(0, 0)] * jty[0] + full[(0, 1)] * jty[1],
                [AtBound::Free; 2],
            )
        } else {
            // b = 0: a from x1 alone (|x1| = 1).
            (jty[0], [AtBound::Free, AtBound::Lower])
        };
        let conditional = gauss_newton_covariance(&j, &at_bound, None).matrix;
        let reported =
            with_bound_parameters(&conditional, &j, &at_bound, None).unwrap_or(conditional.clone());
        let covers = |c: &Matrix| (a_hat - a_true).abs() <= 1.96 * c[(0, 0)].sqrt();
        all_with += usize::from(covers(&reported));
        if at_bound[1] != AtBound::Free {
            n_pinned += 1;
            pinned_conditional += usize::from(covers(&conditional));
            pinned_with += usize::from(covers(&reported));
        }
    }
    let share = |k: usize, n: usize| k as f64 / n as f64;
    assert!(
        (500..780).contains(&n_pinned),
        "{n_pinned} pinned of {draws}"
    );
    assert!(
        share(pinned_conditional, n_pinned) < 0.6,
        "{pinned_conditional}/{n_pinned}"
    );
    assert!(
        share(pinned_with, n_pinned) > 0.97,
        "{pinned_with}/{n_pinned}"
    );
    let overall = share(all_with, draws);
    assert!((0.96..0.986).contains(&overall), "{all_with}/{draws}");
}

// ---------------------------------------------------------------------------------------
// Nelder–Mead and multi-start
// ---------------------------------------------------------------------------------------

#[test]
fn nelder_mead_should_find_the_rosenbrock_minimum_within_bounds() {
    let b = bounds(&[-2.0, -1.0], &[2.0, 3.0]);
    let mut problem = Rosenbrock::new(Region::Everywhere);
    problem.bounds = Some(b.clone());
    let settings = SolverSettings {
        nelder_mead: NelderMeadSettings {
            sd_tolerance: 1e-14,
            ..NelderMeadSettings::default()
        },
        ..SolverSettings::default()
    };
    let nm = nelder_mead_bounded(&problem, &[-1.2, 1.0], &b, &settings).expect("nm");
    assert!(nm.converged, "{:?}", nm.termination_reason);
    assert_abs_diff_eq!(nm.x[0], 1.0, epsilon = 1e-5);
    assert_abs_diff_eq!(nm.x[1], 1.0, epsilon = 1e-5);
    assert!(!problem.outside_box.load(Ordering::Relaxed));
    assert_relative_eq!(nm.chi_square, nm.residuals.norm_squared());
}

#[test]
fn nelder_mead_should_stay_inside_the_box_when_the_optimum_is_outside() {
    // Box excludes (1, 1): the constrained minimum of Rosenbrock on x1 <= 0.5 lies on the
    // bound x1 = 0.5 with x2 = 0.25.
    let b = bounds(&[-2.0, -1.0], &[0.5, 3.0]);
    let mut problem = Rosenbrock::new(Region::Everywhere);
    problem.bounds = Some(b.clone());
    let nm =
        nelder_mead_bounded(&problem, &[-1.2, 1.0], &b, &SolverSettings::default()).expect("nm");
    assert!(!problem.outside_box.load(Ordering::Relaxed));
    assert!(nm.x[0] <= 0.5);
    assert_abs_diff_eq!(nm.x[0], 0.5, epsilon = 1e-4);
    assert_abs_diff_eq!(nm.x[1], 0.25, epsilon = 1e-3);
}

#[test]
fn nelder_mead_should_treat_failed_evaluations_as_infinite_cost_and_abort_on_fatal() {
    let b = bounds(&[-2.0, -1.0], &[2.0, 3.0]);
    let failing = Rosenbrock::new(Region::FailBelow(0.0));
    let nm =
        nelder_mead_bounded(&failing, &[-1.2, 1.0], &b, &SolverSettings::default()).expect("nm");
    assert_abs_diff_eq!(nm.x[0], 1.0, epsilon = 1e-3);
    assert_abs_diff_eq!(nm.x[1], 1.0, epsilon = 1e-3);

    let fatal = Rosenbrock::new(Region::FatalBelow(0.9));
    let err = nelder_mead_bounded(&fatal, &[-1.2, 1.0], &b, &SolverSettings::default())
        .expect_err("fatal");
    assert!(
        matches!(err, SolverError::FatalEvaluation { .. }),
        "{err:?}"
    );
}

#[test]
fn multi_start_should_find_the_global_minimum_of_a_double_well() {
    let b = bounds(&[-2.0], &[2.0]);
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let starts = uniform_starts(&b, 6, &mut rng).expect("finite bounds");
    assert!(starts.iter().all(|s| b.contains(s)));
    let ms = multi_start(&DoubleWell, &b, starts.clone(), &SolverSettings::default())
        .expect("multi-start");
    let fits: Vec<&FitOutcome> = ms
        .outcomes
        .iter()
        .map(|o| o.as_ref().expect("fit"))
        .collect();
    // Both basins were visited, and the best is the global minimum.
    assert!(
        fits.iter().any(|f| f.x[0] > 0.0),
        "no start found the local minimum"
    );
    assert_abs_diff_eq!(ms.best.x[0], -1.0, epsilon = 1e-8);
    assert!(ms.best.chi_square < 1e-16);
    assert_eq!(ms.best, *fits[ms.best_index]);

    // Outcomes are in start order and equal to sequential fits, whatever the pool size.
    let two = pool(2).install(|| {
        multi_start(&DoubleWell, &b, starts.clone(), &SolverSettings::default())
            .expect("multi-start")
    });
    for (i, start) in starts.iter().enumerate() {
        let alone = pool(1)
            .install(|| fit_bounded(&DoubleWell, start, &b, &SolverSettings::default()))
            .expect("fit");
        let in_pool = two.outcomes[i].as_ref().expect("fit");
        assert_eq!(alone.x[0].to_bits(), in_pool.x[0].to_bits());
        assert_eq!(alone.counters, in_pool.counters);
    }
    assert_eq!(two.best_index, ms.best_index);
}

#[test]
fn multi_start_should_abort_on_a_fatal_error_and_report_bad_starts() {
    let b = bounds(&[-3.0, -3.0], &[3.0, 3.0]);
    let fatal = Rosenbrock::new(Region::FatalBelow(-0.5));
    let err = multi_start(
        &fatal,
        &b,
        vec![vec![0.5, 0.5], vec![-1.2, 1.0]],
        &SolverSettings::default(),
    )
    .expect_err("fatal");
    assert!(
        matches!(err, SolverError::FatalEvaluation { .. }),
        "{err:?}"
    );

    let failing = Rosenbrock::new(Region::FailBelow(0.0));
    let ms = multi_start(
        &failing,
        &b,
        vec![vec![0.5, -1.0], vec![0.5, 0.5]],
        &SolverSettings::default(),
    )
    .expect("one start works");
    assert!(matches!(
        ms.outcomes[0],
        Err(SolverError::StartEvaluationFailed { .. })
    ));
    assert_eq!(ms.best_index, 1);

    assert!(matches!(
        multi_start(&failing, &b, vec![], &SolverSettings::default()),
        Err(SolverError::NoStarts)
    ));
}

#[test]
fn uniform_starts_should_need_finite_bounds_and_follow_the_seed() {
    let b = bounds(&[0.0, -1.0], &[1.0, f64::INFINITY]);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    assert!(matches!(
        uniform_starts(&b, 3, &mut rng),
        Err(SolverError::InfiniteBound { index: 1 })
    ));
    let b = bounds(&[0.0, -1.0], &[1.0, 1.0]);
    let a = uniform_starts(&b, 4, &mut ChaCha8Rng::seed_from_u64(5)).expect("starts");
    let c = uniform_starts(&b, 4, &mut ChaCha8Rng::seed_from_u64(5)).expect("starts");
    assert_eq!(a, c);
    assert_eq!(a.len(), 4);
    assert!(a.iter().all(|s| b.contains(s)));
}

// ---------------------------------------------------------------------------------------
// argmin integration
// ---------------------------------------------------------------------------------------

struct Recorder(Arc<Mutex<Vec<f64>>>);

impl Observe<LmState> for Recorder {
    fn observe_iter(&mut self, state: &LmState, kv: &KV) -> Result<(), ArgminError> {
        let lambda = kv.get("lambda").and_then(|v| v.get_float());
        if let (Ok(mut log), Some(_)) = (self.0.lock(), lambda) {
            log.push(state.get_cost());
        }
        Ok(())
    }
}

#[test]
fn solver_should_run_under_a_plain_argmin_executor_with_observers() {
    let problem = Rosenbrock::new(Region::Everywhere);
    let solver =
        BoundedLevenbergMarquardt::new(unbounded(2), SolverSettings::default()).expect("solver");
    let log = Arc::new(Mutex::new(Vec::new()));
    let result = Executor::new(&problem, solver)
        .configure(|s: LmState| s.param(Vector::from_vec(vec![-1.2, 1.0])).max_iters(100))
        .add_observer(Recorder(Arc::clone(&log)), ObserverMode::Always)
        .ctrlc(false)
        .run()
        .expect("run");
    let costs = log.lock().expect("log").clone();
    assert_eq!(costs.len() as u64, result.state.get_iter());
    assert!(costs.windows(2).all(|w| w[1] <= w[0]), "χ² never increases");
    assert!(result.solver.status().is_some_and(FitStatus::is_converged));
    assert_eq!(
        result.problem.counts.get(RESIDUAL_COUNT).copied(),
        Some(result.solver.counters().evaluations)
    );
}

// ---------------------------------------------------------------------------------------
// Settings
// ---------------------------------------------------------------------------------------

#[test]
fn default_settings_should_validate_and_round_trip_through_serde() {
    let d = SolverSettings::default();
    d.validate().expect("defaults are valid");
    let json = serde_json::to_string(&d).expect("serialise");
    let back: SolverSettings = serde_json::from_str(&json).expect("deserialise");
    assert_eq!(back, d);
    assert_eq!(d.effective_relative_step(), f64::EPSILON.sqrt());
}

#[test]
fn partial_config_should_override_only_the_named_fields() {
    let s: SolverSettings = serde_json::from_str(
        r#"{"max_iterations": 50, "finite_difference": "central", "qp": {"max_iter": 30}}"#,
    )
    .expect("partial config");
    assert_eq!(s.max_iterations, 50);
    assert_eq!(s.finite_difference, FiniteDifference::Central);
    assert_eq!(s.qp.max_iter, 30);
    assert_eq!(s.qp.tol_feas, QpSettings::default().tol_feas);
    assert_eq!(s.max_evaluations, SolverSettings::default().max_evaluations);
    assert_eq!(s.effective_relative_step(), f64::EPSILON.cbrt());
}

#[test]
fn unknown_setting_should_be_rejected() {
    let err = serde_json::from_str::<SolverSettings>(r#"{"max_iteration": 5}"#)
        .expect_err("typo must not pass");
    assert!(err.to_string().contains("max_iteration"));
    assert!(serde_json::from_str::<SolverSettings>(r#"{"qp": {"polsh": true}}"#).is_err());
}

#[test]
fn out_of_range_setting_should_name_the_field() {
    let s = SolverSettings {
        accept_ratio: 1.5,
        ..SolverSettings::default()
    };
    assert!(matches!(
        s.validate(),
        Err(SolverError::InvalidSetting {
            name: "accept_ratio",
            ..
        })
    ));
    let problem = Rosenbrock::new(Region::Everywhere);
    assert!(fit_bounded(&problem, &[0.0, 0.0], &unbounded(2), &s).is_err());
}

/// A linear problem whose residuals carry a tiny, fast "tolerance noise" (as an adaptive
/// integrator's output does): `r = A x - b + 1e-8 sin(1e7 x_0 + i)`.
struct Jagged(Linear);

impl ResidualProblem for Jagged {
    type Error = EvalError;
    fn n_params(&self) -> usize {
        self.0.n_params()
    }
    fn n_residuals(&self) -> usize {
        self.0.n_residuals()
    }
    fn residuals(&self, x: &Vector) -> Result<Vector, EvalError> {
        let mut r = self.0.residuals(x)?;
        for (i, v) in r.iter_mut().enumerate() {
            *v += 1e-8 * (1e7 * x[0] + i as f64).sin();
        }
        Ok(r)
    }
}

/// With steps of a tenth of the standard errors, central differences give the exact
/// covariance `(A^T A)^-1` of a linear problem through noise that ruins a Jacobian at
/// sqrt(eps) steps.
#[test]
fn curvature_steps_see_through_tolerance_noise() {
    let p = Jagged(polynomial_design());
    let (x, exact) = p.0.normal_equations();
    let bounds = Bounds::unbounded(3);
    let r0 = p.residuals(&x).unwrap();
    let fine = finite_difference_jacobian(
        &p,
        &x,
        &r0,
        &bounds,
        FiniteDifference::Forward,
        FiniteDifference::Forward.default_relative_step(),
    )
    .result
    .unwrap();
    let free = vec![AtBound::Free; 3];
    let noisy = gauss_newton_covariance(&fine, &free, None);
    let sd: Vec<f64> = noisy.standard_errors();
    let steps = curvature_steps(&p, &x, &sd, 0.1, 1e-4);
    let j = jacobian_with_steps(&p, &x, &r0, &bounds, FiniteDifference::Central, &steps)
        .result
        .unwrap();
    let cov = gauss_newton_covariance(&j, &free, None);
    let rel = |c: &Covariance, k: usize| (c.matrix[(k, k)] / exact[(k, k)]).sqrt() - 1.0;
    // The sqrt(eps) Jacobian differentiates the noise (its x_0 column is off by ~1e-8 *
    // 1e7 = 0.1 per row); the curvature steps average it out.
    assert!(rel(&noisy, 0).abs() > 0.01, "{}", rel(&noisy, 0));
    for k in 0..3 {
        assert!(rel(&cov, k).abs() < 1e-3, "parameter {k}: {}", rel(&cov, k));
    }
}
