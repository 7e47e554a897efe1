//! The stop rule ([`crate::sample::StopRule`]): a run ends when its draws meet the target,
//! not before, the same at any number of threads and after a resume.

use std::ops::ControlFlow;

use super::harness::{names, run_memory, CorrelatedGaussian};
use crate::sample::diagnostics::{summarize, DiagnosticThresholds};
use crate::sample::{
    Checkpoint, Initialization, MemoryStorage, Move, RunConfig, RunStatus, Sampler, StopCheck,
    StopRule,
};

fn config(target_ess: f64) -> RunConfig {
    RunConfig {
        chains: 4,
        walkers: Some(16),
        warmup: 100,
        steps: 20_000,
        seed: 11,
        moves: vec![
            Move::DifferentialEvolution {
                gamma0: None,
                sigma: 1.0e-5,
                weight: 0.8,
            },
            Move::Stretch {
                a: 2.0,
                weight: 0.2,
            },
        ],
        stop: Some(StopRule {
            target_ess,
            ..StopRule::default()
        }),
        ..Default::default()
    }
}

fn ball() -> Initialization<'static> {
    Initialization::Ball {
        center: vec![0.0, 0.0],
        scale: vec![0.5, 0.5],
    }
}

#[test]
fn a_run_should_stop_once_every_coordinate_meets_the_target_and_not_before() {
    let density = CorrelatedGaussian { rho: 0.9 };
    let (storage, report) = run_memory(&density, config(2000.0), &ball(), names(2));
    assert_eq!(report.status, RunStatus::Completed);
    let check = report.stop_check.clone().expect("a check was made");
    assert!(check.met, "{check:?}");
    let steps = storage.steps() as u64;
    assert_eq!(check.stored_steps, steps);
    assert!(
        steps < 20_000,
        "the rule never stopped the run: {steps} steps"
    );
    assert_eq!(steps % 100, 0, "checks are 100 stored steps apart");
    // The stored draws, as the summary sees them (user space), meet the target ...
    let draws = storage.draws().unwrap();
    let summary = summarize(&draws, &DiagnosticThresholds::default());
    for row in summary.rows.iter().filter(|r| r.name != "lp__") {
        assert!(row.ess_bulk >= 2000.0, "{}: ess {}", row.name, row.ess_bulk);
        assert!(row.rhat <= 1.01, "{}: rhat {}", row.name, row.rhat);
        assert!(
            steps as f64 >= 50.0 * row.tau,
            "{}: tau {}",
            row.name,
            row.tau
        );
    }
    // ... and the check one interval earlier did not: the run stopped at the first chance.
    let (shorter, _) = run_memory(
        &density,
        RunConfig {
            steps: steps - 100,
            stop: None,
            ..config(2000.0)
        },
        &ball(),
        names(2),
    );
    let trail = positions_of(&shorter, 2);
    let earlier = StopCheck::evaluate(
        &StopRule {
            target_ess: 2000.0,
            ..StopRule::default()
        },
        &trail,
        16,
        2,
    );
    assert!(!earlier.met, "{earlier:?}");
}

/// The stored positions of a memory run as the driver's trail (`[step][walker][dim]` per
/// ensemble); the densities here have the identity transform, so user values are positions.
fn positions_of(storage: &MemoryStorage, dim: usize) -> Vec<Vec<f64>> {
    let draws = storage.draws().unwrap();
    let (chains, walkers, steps) = (draws.chains(), draws.walkers(), draws.steps());
    let cols: Vec<usize> = (0..dim)
        .map(|j| draws.column(&format!("x{j}")).unwrap())
        .collect();
    (0..chains)
        .map(|c| {
            let mut t = Vec::with_capacity(steps * walkers * dim);
            for s in 0..steps {
                for w in 0..walkers {
                    for &col in &cols {
                        t.push(draws.series(col).walker(c, w)[s]);
                    }
                }
            }
            t
        })
        .collect()
}

#[test]
fn the_stop_should_not_depend_on_the_number_of_threads() {
    let density = CorrelatedGaussian { rho: 0.5 };
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| run_memory(&density, config(1000.0), &ball(), names(2)))
    };
    let (a, ra) = run(1);
    let (b, rb) = run(3);
    assert_eq!(ra.stop_check, rb.stop_check);
    assert_eq!(a.draws(), b.draws());
}

#[test]
fn a_resumed_run_should_stop_where_the_uninterrupted_one_does() {
    let density = CorrelatedGaussian { rho: 0.5 };
    let (whole, whole_report) = run_memory(&density, config(1000.0), &ball(), names(2));
    let dir = tempfile::tempdir().unwrap();
    let cp_path = dir.path().join("checkpoint.json");
    let mut storage = MemoryStorage::new(names(2));
    let mut sampler = Sampler::new(&density, config(1000.0), &ball())
        .unwrap()
        .with_checkpoint_file(&cp_path);
    // Interrupt after 350 iterations: warmup and 250 stored steps, between two checks.
    let report = sampler
        .run(&mut storage, |p| {
            if p.iteration >= 350 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        })
        .unwrap();
    assert_eq!(report.status, RunStatus::Interrupted);
    let cp = Checkpoint::load(&cp_path).unwrap();
    assert_eq!(cp.trail.len(), 4);
    let mut resumed = Sampler::from_checkpoint(&density, cp).unwrap();
    let report = resumed
        .run(&mut storage, |_| ControlFlow::Continue(()))
        .unwrap();
    assert_eq!(report.status, RunStatus::Completed);
    assert_eq!(report.stop_check, whole_report.stop_check);
    assert_eq!(storage.draws(), whole.draws());
}

#[test]
fn ensembles_stuck_apart_should_not_meet_the_rule() {
    // Two ensembles of 4 walkers in 1-D, white noise around 0 and around 10: plenty of
    // ESS per ensemble, but R-hat far above 1.01.
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(3);
    let steps = 2000;
    let trail: Vec<Vec<f64>> = [0.0, 10.0]
        .iter()
        .map(|&centre| {
            (0..steps * 4)
                .map(|_| {
                    centre
                        + rand_distr::Distribution::<f64>::sample(
                            &rand_distr::StandardNormal,
                            &mut rng,
                        )
                })
                .collect()
        })
        .collect();
    let rule = StopRule {
        target_ess: 100.0,
        ..StopRule::default()
    };
    let check = StopCheck::evaluate(&rule, &trail, 4, 1);
    assert!(check.max_rhat > 1.1, "{check:?}");
    assert!(!check.met);
    // Two ensembles around the same centre meet it: R-hat, not the ESS or the run
    // length, is what fails above.
    let together: Vec<Vec<f64>> = vec![trail[0].clone(), trail[0].iter().rev().copied().collect()];
    assert!(StopCheck::evaluate(&rule, &together, 4, 1).met);
}

#[test]
fn a_stop_rule_out_of_range_should_be_refused_naming_the_setting() {
    for (rule, key) in [
        (
            StopRule {
                target_ess: 0.0,
                ..StopRule::default()
            },
            "target_ess",
        ),
        (
            StopRule {
                rhat_max: 1.0,
                ..StopRule::default()
            },
            "rhat_max",
        ),
        (
            StopRule {
                tau_multiple: f64::NAN,
                ..StopRule::default()
            },
            "tau_multiple",
        ),
        (
            StopRule {
                check_every: 0,
                ..StopRule::default()
            },
            "check_every",
        ),
    ] {
        let c = RunConfig {
            stop: Some(rule),
            ..config(1000.0)
        };
        let err = c.validate(2).unwrap_err().to_string();
        assert!(err.contains(&format!("stop.{key}")), "{err}");
    }
}
