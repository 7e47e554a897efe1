//! Reference problems with known answers: moments, correlation and quantiles must match the
//! truth within a few Monte Carlo standard errors computed from the estimated ESS.

use statrs::distribution::{ChiSquared, Continuous, ContinuousCDF, Normal};

use super::harness::{assert_within, mc_estimate, names, run_memory, Banana, CorrelatedGaussian};
use crate::sample::diagnostics::{
    ess_quantile, integrated_time, quantile, rhat, run_warnings, summarize, DiagnosticThresholds,
    DiagnosticWarning, Series, DEFAULT_WINDOW_C,
};
use crate::sample::{Evaluation, Initialization, LogDensity, LogDensityError, Move, RunConfig};

/// Number of MC standard errors allowed (no loosening per test).
const K: f64 = 4.0;

fn check_correlated_gaussian(moves: Vec<Move>, seed: u64) {
    let rho = 0.95;
    let density = CorrelatedGaussian { rho };
    let config = RunConfig {
        chains: 4,
        warmup: 500,
        steps: 3000,
        seed,
        moves,
        ..Default::default()
    };
    let init = Initialization::Ball {
        center: vec![0.5, -0.5],
        scale: vec![0.1, 0.1],
    };
    let t0 = std::time::Instant::now();
    let (storage, report) = run_memory(&density, config, &init, names(2));
    let elapsed = t0.elapsed();
    let draws = storage.draws().unwrap();
    let x0 = draws.series(1);
    let x1 = draws.series(2);
    let like = x0;

    let m0 = mc_estimate(x0.values(), &like);
    let m1 = mc_estimate(x1.values(), &like);
    let sq0: Vec<f64> = x0.values().iter().map(|v| v * v).collect();
    let sq1: Vec<f64> = x1.values().iter().map(|v| v * v).collect();
    let prod: Vec<f64> = x0
        .values()
        .iter()
        .zip(x1.values())
        .map(|(a, b)| a * b)
        .collect();
    let v0 = mc_estimate(&sq0, &like);
    let v1 = mc_estimate(&sq1, &like);
    let c01 = mc_estimate(&prod, &like);
    let z = [
        assert_within("mean x0", &m0, 0.0, K),
        assert_within("mean x1", &m1, 0.0, K),
        assert_within("E x0^2", &v0, 1.0, K),
        assert_within("E x1^2", &v1, 1.0, K),
        assert_within("E x0 x1", &c01, rho, K),
    ];

    // Quantiles: the CDF at the true 5/95 % quantiles, and the estimated quantiles with the
    // delta-method error sqrt(p(1-p)/ESS_q) / f(q).
    let normal = Normal::standard();
    for (p, series) in [(0.05, &x0), (0.95, &x0), (0.05, &x1), (0.95, &x1)] {
        let q_true = normal.inverse_cdf(p);
        let ind: Vec<f64> = series
            .values()
            .iter()
            .map(|&v| if v <= q_true { 1.0 } else { 0.0 })
            .collect();
        assert_within(&format!("P(x <= q{p})"), &mc_estimate(&ind, &like), p, K);
        let q_hat = quantile(series.values(), p);
        let ess_q = ess_quantile(series, p);
        let se = (p * (1.0 - p) / ess_q).sqrt() / normal.pdf(q_true);
        assert!(
            (q_hat - q_true).abs() <= K * se,
            "q{p}: {q_hat} vs {q_true}, se {se}"
        );
    }

    // Mahalanobis distance: d^2 ~ chi^2(2).
    let chi2 = ChiSquared::new(2.0).unwrap();
    let q90 = chi2.inverse_cdf(0.9);
    let ind: Vec<f64> = x0
        .values()
        .iter()
        .zip(x1.values())
        .map(|(a, b)| {
            let d2 = (a * a - 2.0 * rho * a * b + b * b) / (1.0 - rho * rho);
            if d2 <= q90 {
                1.0
            } else {
                0.0
            }
        })
        .collect();
    assert_within("P(d^2 <= chi2_0.9)", &mc_estimate(&ind, &like), 0.9, K);

    let summary = summarize(&draws, &DiagnosticThresholds::default());
    for row in &summary.rows {
        assert!(row.rhat < 1.01, "{}: rhat {}", row.name, row.rhat);
        assert!(row.ess_bulk > 400.0, "{}: ess {}", row.name, row.ess_bulk);
    }
    // No convergence warning (R-hat, ESS, run length).
    assert!(summary.warnings.is_empty(), "{:#?}", summary.warnings);
    // In two dimensions the stretch move accepts about 70 % of proposals, at the edge of the
    // [0.1, 0.7] band, so acceptance warnings may appear; nothing else may.
    let run = run_warnings(&report.chains, &DiagnosticThresholds::default());
    assert!(
        run.iter()
            .all(|w| matches!(w, DiagnosticWarning::AcceptanceOutOfRange { .. })),
        "{run:#?}"
    );
    let acc: f64 = report
        .chains
        .iter()
        .map(|c| c.sampling.mean_acceptance())
        .sum::<f64>()
        / 4.0;
    assert!((0.1..0.8).contains(&acc), "acceptance {acc}");
    eprintln!(
        "gaussian {:?}: {:.2?}; z = {z:.2?}; mean x0 {:.4}±{:.4}, E x0^2 {:.4}±{:.4}, \
         E x0x1 {:.4}±{:.4}; rhat {:.4}/{:.4}; ess_bulk {:.0}/{:.0}; ess_tail {:.0}/{:.0}; \
         tau {:.1}/{:.1}; acceptance {acc:.3}",
        report.config.moves,
        elapsed,
        m0.estimate,
        m0.mcse,
        v0.estimate,
        v0.mcse,
        c01.estimate,
        c01.mcse,
        summary.rows[1].rhat,
        summary.rows[2].rhat,
        summary.rows[1].ess_bulk,
        summary.rows[2].ess_bulk,
        summary.rows[1].ess_tail,
        summary.rows[2].ess_tail,
        summary.rows[1].tau,
        summary.rows[2].tau,
    );
}

#[test]
fn stretch_move_should_recover_correlated_gaussian() {
    check_correlated_gaussian(vec![Move::stretch(2.0)], 1);
}

#[test]
fn de_move_should_recover_correlated_gaussian() {
    check_correlated_gaussian(vec![Move::differential_evolution()], 2);
}

#[test]
fn move_mixture_should_recover_correlated_gaussian() {
    check_correlated_gaussian(
        vec![
            Move::stretch(2.0).with_weight(0.8),
            Move::differential_evolution().with_weight(0.2),
        ],
        3,
    );
}

#[test]
fn independence_mixture_should_recover_correlated_gaussian() {
    check_correlated_gaussian(
        vec![
            Move::differential_evolution().with_weight(0.5),
            Move::independence().with_weight(0.5),
        ],
        4,
    );
}

/// Zero-mean Gaussian in `dim` dimensions with unit variances and correlation `rho`
/// between every pair (covariance `(1 - rho) I + rho 11^T`).
struct EquicorrelatedGaussian {
    dim: usize,
    rho: f64,
}

impl LogDensity for EquicorrelatedGaussian {
    fn dim(&self) -> usize {
        self.dim
    }
    fn log_density(&self, x: &[f64]) -> Result<Evaluation, LogDensityError> {
        // Sherman-Morrison: C^-1 = (I - rho/(1 - rho + d rho) 11^T) / (1 - rho).
        let (d, r) = (self.dim as f64, self.rho);
        let sum: f64 = x.iter().sum();
        let sq: f64 = x.iter().map(|v| v * v).sum();
        Ok((-0.5 * (sq - r / (1.0 - r + d * r) * sum * sum) / (1.0 - r)).into())
    }
}

/// Runs the 5-D equicorrelated Gaussian (the studies' dimension: three parameters and two
/// noise scales) with `moves`; returns the largest integrated autocorrelation time over
/// the coordinates, after checking every mean and variance against the truth.
fn five_dimensional_gaussian_tau(moves: Vec<Move>, seed: u64) -> f64 {
    let density = EquicorrelatedGaussian { dim: 5, rho: 0.8 };
    let config = RunConfig {
        chains: 4,
        warmup: 300,
        steps: 2000,
        seed,
        moves,
        ..Default::default()
    };
    let init = Initialization::Ball {
        center: vec![0.0; 5],
        scale: vec![0.1; 5],
    };
    let (storage, _) = run_memory(&density, config, &init, names(5));
    let draws = storage.draws().unwrap();
    let mut tau = 0.0_f64;
    for i in 0..5 {
        let x = draws.series(i + 1);
        let sq: Vec<f64> = x.values().iter().map(|v| v * v).collect();
        assert_within("mean", &mc_estimate(x.values(), &x), 0.0, K);
        assert_within("variance", &mc_estimate(&sq, &x), 1.0, K);
        tau = tau.max(integrated_time(&x, DEFAULT_WINDOW_C));
    }
    tau
}

/// The studies' move mixture (80 % differential evolution, 20 % stretch) must be exact and
/// mix much faster than the stretch move alone in five dimensions (measured: tau about 18
/// against about 70 steps); the studies' run lengths rely on it.
#[test]
fn the_studies_move_mixture_mixes_faster_than_stretch_in_five_dimensions() {
    let stretch = five_dimensional_gaussian_tau(vec![Move::stretch(2.0)], 11);
    let mixture = five_dimensional_gaussian_tau(
        vec![
            Move::differential_evolution().with_weight(0.8),
            Move::stretch(2.0).with_weight(0.2),
        ],
        12,
    );
    println!("tau: mixture {mixture:.1} vs stretch {stretch:.1} steps");
    assert!(
        mixture < 0.5 * stretch,
        "tau: mixture {mixture:.1} vs stretch {stretch:.1} steps"
    );
}

/// Half independence moves: exact, and at least three times faster mixing than the studies'
/// mixture of local moves on the 5-D Gaussian (measured: tau about 4 against about 18).
#[test]
fn an_independence_move_mixes_faster_than_local_moves_in_five_dimensions() {
    let local = five_dimensional_gaussian_tau(
        vec![
            Move::differential_evolution().with_weight(0.8),
            Move::stretch(2.0).with_weight(0.2),
        ],
        13,
    );
    let independence = five_dimensional_gaussian_tau(
        vec![
            Move::differential_evolution().with_weight(0.5),
            Move::independence().with_weight(0.5),
        ],
        14,
    );
    println!("tau: with independence {independence:.1} vs local {local:.1} steps");
    assert!(
        independence < local / 3.0,
        "tau: with independence {independence:.1} vs local {local:.1} steps"
    );
}

#[test]
fn stretch_move_should_recover_banana_marginals() {
    check_banana(vec![Move::default()], 11);
}

/// The banana is far from the Gaussian the independence move fits: its marginals must still
/// come out right (the move is exact whatever its acceptance).
#[test]
fn independence_mixture_should_recover_banana_marginals() {
    check_banana(
        vec![
            Move::stretch(2.0).with_weight(0.5),
            Move::independence().with_weight(0.5),
        ],
        12,
    );
}

fn check_banana(moves: Vec<Move>, seed: u64) {
    let density = Banana { b: 0.03 };
    let config = RunConfig {
        chains: 4,
        warmup: 1500,
        steps: 8000,
        seed,
        moves,
        ..Default::default()
    };
    let init = Initialization::Ball {
        center: vec![0.0, 3.0],
        scale: vec![1.0, 0.5],
    };
    let t0 = std::time::Instant::now();
    let (storage, _) = run_memory(&density, config, &init, names(2));
    let elapsed = t0.elapsed();
    let draws = storage.draws().unwrap();
    let x0 = draws.series(1);
    let x1 = draws.series(2);
    let m0 = mc_estimate(x0.values(), &x0);
    let m1 = mc_estimate(x1.values(), &x1);
    let sq0: Vec<f64> = x0.values().iter().map(|v| v * v).collect();
    let sq1: Vec<f64> = x1.values().iter().map(|v| v * v).collect();
    let v0 = mc_estimate(&sq0, &x0);
    let v1 = mc_estimate(&sq1, &x1);
    let z = [
        assert_within("banana mean x1", &m0, 0.0, K),
        assert_within("banana mean x2", &m1, 0.0, K),
        assert_within("banana E x1^2", &v0, 100.0, K),
        assert_within("banana E x2^2", &v1, density.var_x2(), K),
    ];
    // x1 is exactly N(0, 10^2): check its 5/95 % quantiles on the probability scale.
    for p in [0.05, 0.95] {
        let q = 10.0 * Normal::standard().inverse_cdf(p);
        let ind: Vec<f64> = x0
            .values()
            .iter()
            .map(|&v| if v <= q { 1.0 } else { 0.0 })
            .collect();
        assert_within("banana P(x1 <= q)", &mc_estimate(&ind, &x0), p, K);
    }
    for s in [&x0, &x1] {
        assert!(rhat(s) < 1.01, "rhat {}", rhat(s));
    }
    eprintln!(
        "banana: {elapsed:.2?}; z = {z:.2?}; mean x1 {:.3}±{:.3}, mean x2 {:.3}±{:.3}, \
         E x1^2 {:.2}±{:.2} (100), E x2^2 {:.3}±{:.3} ({}); ess_mean {:.0}/{:.0}/{:.0}/{:.0}; \
         tau {:.1}/{:.1}; rhat {:.4}/{:.4}",
        m0.estimate,
        m0.mcse,
        m1.estimate,
        m1.mcse,
        v0.estimate,
        v0.mcse,
        v1.estimate,
        v1.mcse,
        density.var_x2(),
        m0.ess,
        m1.ess,
        v0.ess,
        v1.ess,
        integrated_time(&x0, DEFAULT_WINDOW_C),
        integrated_time(&x1, DEFAULT_WINDOW_C),
        rhat(&x0),
        rhat(&x1),
    );
}

/// Standard bivariate normal whose simulation "diverges" for `x0 > 1`: the sampler must
/// reject those proposals, so it samples the normal truncated to `x0 <= 1`.
struct FailsAboveOne;

const CUT: f64 = 1.0;

impl LogDensity for FailsAboveOne {
    fn dim(&self) -> usize {
        2
    }
    fn blob_len(&self) -> usize {
        1
    }
    fn log_density(&self, x: &[f64]) -> Result<Evaluation, LogDensityError> {
        if x[0] > CUT {
            return Err(LogDensityError::recoverable(format!(
                "simulation diverged at x0 = {}",
                x[0]
            )));
        }
        if x[1].abs() > 50.0 {
            return Ok(Evaluation::outside_support());
        }
        Ok(Evaluation::with_blob(
            -0.5 * (x[0] * x[0] + x[1] * x[1]),
            vec![x[0] + x[1]],
        ))
    }
}

#[test]
fn recoverable_failures_should_be_rejected_counted_and_leave_sampler_correct() {
    let config = RunConfig {
        chains: 4,
        warmup: 300,
        steps: 2500,
        seed: 5,
        max_failure_records: 25,
        ..Default::default()
    };
    let init = Initialization::Ball {
        center: vec![-0.5, 0.0],
        scale: vec![0.2, 0.2],
    };
    let names = crate::sample::ColumnNames::new(["x0", "x1"], ["sum"]);
    let (storage, report) = run_memory(&FailsAboveOne, config, &init, names);
    let draws = storage.draws().unwrap();
    let x0 = draws.series(1);
    let x1 = draws.series(2);
    let sum = draws.series(3);

    // Truncated normal: E[x | x <= c] = -phi(c)/Phi(c), E[x^2 | x <= c] = 1 - c phi/Phi.
    let n = Normal::standard();
    let lambda = n.pdf(CUT) / n.cdf(CUT);
    let m0 = mc_estimate(x0.values(), &x0);
    let sq0: Vec<f64> = x0.values().iter().map(|v| v * v).collect();
    let v0 = mc_estimate(&sq0, &x0);
    let m1 = mc_estimate(x1.values(), &x1);
    let z = [
        assert_within("truncated mean", &m0, -lambda, K),
        assert_within("truncated E x^2", &v0, 1.0 - CUT * lambda, K),
        assert_within("untouched mean", &m1, 0.0, K),
    ];
    assert!(x0.values().iter().all(|&v| v <= CUT));
    // The blob is stored with its draw.
    for ((a, b), s) in x0.values().iter().zip(x1.values()).zip(sum.values()) {
        assert_eq!((a + b).to_bits(), s.to_bits());
    }

    let mut total_failures = 0;
    for stats in &report.chains {
        let failures = stats.total_failures();
        assert!(failures > 100, "failures {failures}");
        assert_eq!(stats.failures.len(), 25);
        assert_eq!(stats.failures_not_recorded + 25, failures);
        for f in &stats.failures {
            assert!(f.point[0] > CUT);
            assert!(f.reason.contains("diverged"));
        }
        total_failures += failures;
    }
    let thresholds = DiagnosticThresholds {
        failure_fraction_max: 0.001,
        ..Default::default()
    };
    let w = run_warnings(&report.chains, &thresholds);
    assert!(w
        .iter()
        .any(|w| matches!(w, DiagnosticWarning::FrequentFailures { .. })));
    let _ = Series::new(x0.values(), 4, 16, 2500).unwrap();
    eprintln!(
        "failures: z = {z:.2?}; truncated mean {:.4}±{:.4} (truth {:.4}); failures {} of {} \
         proposals",
        m0.estimate,
        m0.mcse,
        -lambda,
        total_failures,
        4 * 16 * 2800
    );
}

/// Calibration of the Monte Carlo standard errors over independent replicates: if the ESS
/// of the ensembles were overestimated (e.g. by ignoring correlation between walkers), the
/// standardized errors would spread wider than N(0, 1). Slow (40 runs, about 10-30 s):
/// `cargo test --release -- --ignored`.
///
/// Measured with 150 replicates: rms z = 1.02 for the mean and 1.14 for `E x^2` (mean z of
/// `E x^2` -0.08, so no warmup bias); an ESS computed from the ensemble-mean chain, which
/// includes the covariance between walkers, was on average 1.10 (mean) and 0.99 (`E x^2`)
/// times the walker-averaged ESS, so ignoring that covariance does not make the MC errors
/// optimistic here.
#[test]
#[ignore = "slow: 40 replicate runs, about 30 s"]
fn mc_standard_errors_should_be_calibrated_over_replicates() {
    let density = CorrelatedGaussian { rho: 0.95 };
    let mut z = Vec::new();
    for seed in 0..40 {
        let config = RunConfig {
            chains: 4,
            warmup: 500,
            steps: 2000,
            seed: 1000 + seed,
            ..Default::default()
        };
        let init = Initialization::Ball {
            center: vec![0.5, -0.5],
            scale: vec![0.1, 0.1],
        };
        let (storage, _) = run_memory(&density, config, &init, names(2));
        let draws = storage.draws().unwrap();
        let x0 = draws.series(1);
        let m = mc_estimate(x0.values(), &x0);
        z.push(m.estimate / m.mcse);
        let sq: Vec<f64> = x0.values().iter().map(|v| v * v).collect();
        let v = mc_estimate(&sq, &x0);
        z.push((v.estimate - 1.0) / v.mcse);
    }
    let n = z.len() as f64;
    let sd_z = (z.iter().map(|v| v * v).sum::<f64>() / n).sqrt();
    eprintln!("replicates: rms of {n} standardized errors = {sd_z:.3} (1 if calibrated)");
    // The rms of 80 standard normals is 1 ± 0.08.
    assert!((sd_z - 1.0).abs() < 4.0 * (0.5 / n).sqrt(), "rms z {sd_z}");
}
