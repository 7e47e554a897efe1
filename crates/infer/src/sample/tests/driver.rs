//! The driver: initialization refusals, progress reporting, configuration guards, and a
//! slow higher-dimensional check.

use std::ops::ControlFlow;

use super::harness::{assert_within, mc_estimate, names, run_memory};
use crate::sample::diagnostics::{summarize, DiagnosticThresholds};
use crate::sample::{
    ConfigError, Evaluation, Initialization, LogDensity, LogDensityError, MemoryStorage, Move,
    Phase, RunConfig, SampleError, Sampler,
};

/// Support `x0 > 0` only.
struct HalfPlane;

impl LogDensity for HalfPlane {
    fn dim(&self) -> usize {
        2
    }
    fn log_density(&self, x: &[f64]) -> Result<Evaluation, LogDensityError> {
        if x[0] <= 0.0 {
            return Ok(Evaluation::outside_support());
        }
        Ok((-0.5 * (x[0] * x[0] + x[1] * x[1])).into())
    }
}

fn small() -> RunConfig {
    RunConfig {
        chains: 2,
        warmup: 5,
        steps: 10,
        max_init_attempts: 20,
        ..Default::default()
    }
}

#[test]
fn ball_outside_the_support_should_fail_after_bounded_redraws() {
    let init = Initialization::Ball {
        center: vec![-50.0, 0.0],
        scale: vec![1.0, 1.0],
    };
    let err = Sampler::new(&HalfPlane, small(), &init).unwrap_err();
    assert!(
        matches!(
            err,
            SampleError::InitializationFailed {
                chain: 0,
                walker: 0,
                attempts: 20,
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn ball_straddling_the_support_boundary_should_be_redrawn_into_it() {
    let init = Initialization::Ball {
        center: vec![0.0, 0.0],
        scale: vec![1.0, 1.0],
    };
    let sampler = Sampler::new(&HalfPlane, small(), &init).unwrap();
    for c in sampler.chains() {
        for k in 0..c.walkers() {
            assert!(c.position(k)[0] > 0.0);
            assert!(c.log_densities()[k].is_finite());
        }
    }
}

#[test]
fn given_positions_outside_the_support_should_be_refused() {
    let walkers = small().effective_walkers(2);
    let mut positions: Vec<Vec<f64>> = (0..2 * walkers)
        .map(|i| vec![1.0 + i as f64 * 0.01, 0.1 * i as f64])
        .collect();
    positions[walkers + 3][0] = -1.0;
    let err = Sampler::new(&HalfPlane, small(), &Initialization::Positions(positions)).unwrap_err();
    assert!(
        matches!(
            err,
            SampleError::InitialPositionRejected {
                chain: 1,
                walker: 3,
                ..
            }
        ),
        "{err}"
    );
    let too_few = Initialization::Positions(vec![vec![1.0, 0.0]; 5]);
    assert!(matches!(
        Sampler::new(&HalfPlane, small(), &too_few).unwrap_err(),
        SampleError::InitPositionsCount {
            expected: 32,
            found: 5
        }
    ));
}

#[test]
fn identical_positions_should_be_refused_as_degenerate() {
    let walkers = small().effective_walkers(2);
    let positions: Vec<Vec<f64>> = (0..2 * walkers).map(|i| vec![1.0, i as f64]).collect();
    let err = Sampler::new(&HalfPlane, small(), &Initialization::Positions(positions)).unwrap_err();
    assert!(
        matches!(
            err,
            SampleError::DegenerateEnsemble {
                chain: 0,
                parameter: 0,
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn prior_draws_should_initialize_reproducibly_from_the_chain_rng() {
    use rand::Rng;
    let draw = |rng: &mut crate::sample::SampleRng| vec![rng.random::<f64>() * 3.0, rng.random()];
    let a = Sampler::new(&HalfPlane, small(), &Initialization::Draw(&draw)).unwrap();
    let b = Sampler::new(&HalfPlane, small(), &Initialization::Draw(&draw)).unwrap();
    assert_eq!(a.chains()[1].position(4), b.chains()[1].position(4));
    assert_ne!(a.chains()[0].position(4), a.chains()[1].position(4));
}

#[test]
fn fatal_failures_and_nan_should_abort_with_typed_errors() {
    struct Fatal;
    impl LogDensity for Fatal {
        fn dim(&self) -> usize {
            1
        }
        fn log_density(&self, x: &[f64]) -> Result<Evaluation, LogDensityError> {
            if x[0] > 0.5 {
                return Err(LogDensityError::fatal_from(
                    "solver state corrupted",
                    std::io::Error::other("disk full"),
                ));
            }
            if x[0] < -0.5 {
                return Ok(f64::NAN.into());
            }
            Ok((-x[0] * x[0]).into())
        }
    }
    let init = Initialization::Ball {
        center: vec![0.0],
        scale: vec![0.01],
    };
    let mut storage = MemoryStorage::new(names(1));
    // The walkers spread until one proposal reaches a failing region.
    let config = RunConfig {
        chains: 1,
        warmup: 0,
        steps: 5000,
        ..Default::default()
    };
    let mut sampler = Sampler::new(&Fatal, config, &init).unwrap();
    let err = sampler
        .run(&mut storage, |_| ControlFlow::Continue(()))
        .unwrap_err();
    match &err {
        SampleError::FatalLogDensity { source, .. } => {
            assert!(!source.is_recoverable());
            assert!(std::error::Error::source(source).is_some());
        }
        SampleError::NonFiniteLogDensity { value, .. } => assert!(value.is_nan()),
        other => panic!("unexpected {other}"),
    }
    assert!(!storage.is_finalized());
}

#[test]
fn progress_should_be_reported_once_per_iteration_with_phases() {
    let init = Initialization::Ball {
        center: vec![1.0, 0.0],
        scale: vec![0.1, 0.1],
    };
    let config = RunConfig { thin: 3, ..small() };
    let mut sampler = Sampler::new(&HalfPlane, config, &init).unwrap();
    let mut storage = MemoryStorage::new(names(2));
    let mut seen = Vec::new();
    let report = sampler
        .run(&mut storage, |p| {
            seen.push((p.iteration, p.phase, p.stored_steps));
            ControlFlow::Continue(())
        })
        .unwrap();
    assert_eq!(seen.len(), 15);
    for (i, (it, phase, _)) in seen.iter().enumerate() {
        assert_eq!(*it, i as u64 + 1);
        let expected = if i < 5 {
            Phase::Warmup
        } else {
            Phase::Sampling
        };
        assert_eq!(*phase, expected);
    }
    // Sampling iterations 2, 5, 8 (0-based within sampling) are stored: 10 / 3 = 3 steps.
    assert_eq!(seen.last().unwrap().2, 3);
    assert_eq!(storage.steps(), 3);
    assert_eq!(report.stored_steps, 3);
    assert_eq!(report.config.walkers, Some(16));
    assert!(report.chains.iter().all(|c| c.warmup.iterations == 5));
    assert!(report.chains.iter().all(|c| c.sampling.iterations == 10));
    assert!(sampler.step().unwrap().is_none());
}

#[test]
fn configuration_must_round_trip_through_json_exactly() {
    // serde_json's default float parser does not restore every 17-digit double; whether it
    // restores this one depends on its features, so check the guard against serde_json.
    let a = 1.9814292446101576_f64;
    let exact = serde_json::from_str::<f64>(&serde_json::to_string(&a).unwrap()).unwrap() == a;
    let config = RunConfig {
        moves: vec![Move::stretch(a)],
        ..Default::default()
    };
    match config.validate(2) {
        Ok(()) => assert!(exact),
        Err(ConfigError::NotExactlySerializable { .. }) => assert!(!exact),
        Err(e) => panic!("unexpected {e}"),
    }
}

/// An 8-dimensional Gaussian with unequal scales and correlations (ill-conditioned), run
/// long. Slow (about 35 s in release on two shared cores): `cargo test -- --ignored`.
#[test]
#[ignore = "slow: long 8-D run, about 35 s"]
fn eight_dimensional_gaussian_long_run_should_match_moments() {
    struct Gauss8 {
        scales: [f64; 8],
    }
    impl LogDensity for Gauss8 {
        fn dim(&self) -> usize {
            8
        }
        fn log_density(&self, x: &[f64]) -> Result<Evaluation, LogDensityError> {
            // y_i = (x_i - 0.5 x_{i-1}) / s_i: an AR-like chain of correlations.
            let mut q = 0.0;
            for i in 0..8 {
                let prev = if i == 0 { 0.0 } else { 0.5 * x[i - 1] };
                let y = (x[i] - prev) / self.scales[i];
                q += y * y;
            }
            Ok((-0.5 * q).into())
        }
    }
    let density = Gauss8 {
        scales: [1.0, 0.1, 10.0, 1.0, 0.5, 2.0, 1.0, 0.3],
    };
    // Var(x_i) = 0.25 Var(x_{i-1}) + s_i^2; means 0.
    let mut var = [0.0; 8];
    for i in 0..8 {
        var[i] = density.scales[i].powi(2) + if i == 0 { 0.0 } else { 0.25 * var[i - 1] };
    }
    let config = RunConfig {
        chains: 4,
        warmup: 3000,
        steps: 20000,
        moves: vec![
            Move::stretch(2.0).with_weight(0.5),
            Move::differential_evolution().with_weight(0.5),
        ],
        ..Default::default()
    };
    let init = Initialization::Ball {
        center: vec![0.0; 8],
        scale: vec![0.01; 8],
    };
    let (storage, _) = run_memory(&density, config, &init, names(8));
    let draws = storage.draws().unwrap();
    let summary = summarize(&draws, &DiagnosticThresholds::default());
    assert!(summary.warnings.is_empty(), "{:#?}", summary.warnings);
    for (i, v) in var.iter().enumerate() {
        let s = draws.series(i + 1);
        assert_within("mean", &mc_estimate(s.values(), &s), 0.0, 4.0);
        let sq: Vec<f64> = s.values().iter().map(|x| x * x).collect();
        assert_within("E x^2", &mc_estimate(&sq, &s), *v, 4.0);
    }
}
