//! Reproducibility: bit-identical draws at any thread count, and checkpoint/resume giving
//! exactly the uninterrupted run (in memory and in the CSV files).

use std::ops::ControlFlow;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use crate::sample::{
    Checkpoint, CmdStanCsv, ColumnNames, Evaluation, Initialization, LogDensity, LogDensityError,
    MemoryStorage, Move, RunConfig, RunReport, RunStatus, SampleError, Sampler, Storage,
};

/// A 3-D density exercising every path: a blob, a `-inf` region and a recoverable-failure
/// region.
struct Busy;

impl LogDensity for Busy {
    fn dim(&self) -> usize {
        3
    }
    fn blob_len(&self) -> usize {
        2
    }
    fn log_density(&self, x: &[f64]) -> Result<Evaluation, LogDensityError> {
        if x[2] < -2.0 {
            return Ok(Evaluation::outside_support());
        }
        if x[0] > 1.5 {
            return Err(LogDensityError::recoverable("diverged"));
        }
        let lp = -0.5 * (x[0] * x[0] + 4.0 * (x[1] - x[0]).powi(2) + x[2] * x[2]);
        Ok(Evaluation::with_blob(lp, vec![x[0] * x[1], (x[2]).exp()]))
    }
    fn user_values(&self, x: &[f64]) -> Vec<f64> {
        vec![x[0], x[1].exp(), x[2]]
    }
}

fn busy_names() -> ColumnNames {
    ColumnNames::new(["a", "b.exp", "c"], ["ab", "exp_c"])
}

fn busy_config() -> RunConfig {
    RunConfig {
        chains: 3,
        warmup: 20,
        steps: 80,
        thin: 2,
        seed: 2024,
        checkpoint_every: 15,
        // All three kinds of move: the independence move's fit spans iterations 10..20, so
        // the checkpoints at 15 (inside it) and 30 and 40 (after it) carry its moments.
        moves: vec![
            Move::stretch(2.0).with_weight(0.5),
            Move::differential_evolution().with_weight(0.2),
            Move::independence().with_weight(0.3),
        ],
        ..Default::default()
    }
}

fn busy_init() -> Initialization<'static> {
    Initialization::Ball {
        center: vec![0.0, 0.0, 0.0],
        scale: vec![0.3, 0.3, 0.3],
    }
}

fn bits(storage: &MemoryStorage) -> Vec<u64> {
    let d = storage.draws().unwrap();
    let mut v: Vec<u64> = (0..d.names().len())
        .flat_map(|c| {
            d.series(c)
                .values()
                .iter()
                .map(|x| x.to_bits())
                .collect::<Vec<_>>()
        })
        .collect();
    for c in 0..storage.chains() {
        v.extend(storage.trace(c).accepted.iter().map(|&a| u64::from(a)));
    }
    v
}

fn final_state_bits<D: LogDensity>(s: &Sampler<'_, D>) -> Vec<u64> {
    let mut v = Vec::new();
    for c in s.chains() {
        for k in 0..c.walkers() {
            v.extend(c.position(k).iter().map(|x| x.to_bits()));
            v.extend(c.blob(k).iter().map(|x| x.to_bits()));
        }
        v.extend(c.log_densities().iter().map(|x| x.to_bits()));
    }
    v
}

#[test]
fn draws_should_be_bit_identical_with_one_and_two_threads() {
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut sampler = Sampler::new(&Busy, busy_config(), &busy_init()).unwrap();
            let mut storage = MemoryStorage::new(busy_names());
            let report = sampler
                .run(&mut storage, |_| ControlFlow::Continue(()))
                .unwrap();
            (bits(&storage), report.chains, final_state_bits(&sampler))
        })
    };
    let (a, stats_a, state_a) = run(1);
    let (b, stats_b, state_b) = run(2);
    assert_eq!(a.len(), b.len());
    assert!(a == b, "draws differ between 1 and 2 threads");
    assert_eq!(stats_a, stats_b);
    assert_eq!(state_a, state_b);
    // The run exercised rejections of both kinds.
    assert!(stats_a.iter().all(|s| s.total_failures() > 0));
    assert!(stats_a.iter().all(|s| s.total_outside_support() > 0));
}

#[test]
fn different_chains_and_seeds_should_give_different_draws() {
    let (m1, _) = super::harness::run_memory(&Busy, busy_config(), &busy_init(), busy_names());
    let other = RunConfig {
        seed: 2025,
        ..busy_config()
    };
    let (m2, _) = super::harness::run_memory(&Busy, other, &busy_init(), busy_names());
    assert_ne!(bits(&m1), bits(&m2));
    assert_ne!(m1.trace(0).values, m1.trace(1).values);
}

/// Reference: an uninterrupted run into memory and CSV files in `dir`.
fn reference_run(dir: &Path) -> (MemoryStorage, Vec<u64>, Vec<crate::sample::ChainStats>) {
    let mut sampler = Sampler::new(&Busy, busy_config(), &busy_init()).unwrap();
    let csv = CmdStanCsv::new(dir, "busy", "busy_model", busy_names()).unwrap();
    let mut storage = (csv, MemoryStorage::new(busy_names()));
    let report = sampler
        .run(&mut storage, |_| ControlFlow::Continue(()))
        .unwrap();
    assert_eq!(report.status, RunStatus::Completed);
    assert_eq!(report.iterations, 100);
    (storage.1, final_state_bits(&sampler), report.chains)
}

fn assert_same_files(a: &Path, b: &Path, chains: usize) {
    for c in 0..chains {
        let fa = std::fs::read(a.join(format!("busy_{c}.csv"))).unwrap();
        let fb = std::fs::read(b.join(format!("busy_{c}.csv"))).unwrap();
        assert!(fa == fb, "CSV of chain {c} differs");
        assert!(!b.join(format!("busy_{c}.csv.partial")).exists());
    }
}

/// Checks that a resumed memory storage holds exactly the reference's steps from its
/// `first_step` on.
fn assert_memory_tail(reference: &MemoryStorage, resumed: &MemoryStorage) {
    let first = resumed.first_step() as usize;
    let w = reference.walkers();
    let ncol = reference.names().len();
    assert_eq!(resumed.steps() + first, reference.steps());
    for c in 0..reference.chains() {
        let (r, s) = (reference.trace(c), resumed.trace(c));
        let lp: Vec<u64> = r.log_density[first * w..]
            .iter()
            .map(|x| x.to_bits())
            .collect();
        let lp2: Vec<u64> = s.log_density.iter().map(|x| x.to_bits()).collect();
        assert_eq!(lp, lp2);
        assert_eq!(r.accepted[first * w..], s.accepted[..]);
        let v: Vec<u64> = r.values[first * w * ncol..]
            .iter()
            .map(|x| x.to_bits())
            .collect();
        let v2: Vec<u64> = s.values.iter().map(|x| x.to_bits()).collect();
        assert_eq!(v, v2);
    }
}

/// Runs the busy configuration with checkpoints to `cp_path` and interrupts it after
/// `iteration` iterations (a checkpoint is written there).
fn run_until(iteration: u64, cp_path: &Path, storage: &mut impl Storage) -> RunReport {
    let mut sampler = Sampler::new(&Busy, busy_config(), &busy_init())
        .unwrap()
        .with_checkpoint_file(cp_path);
    let report = sampler
        .run(storage, |p| {
            if p.iteration == iteration {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        })
        .unwrap();
    assert_eq!(report.status, RunStatus::Interrupted);
    assert_eq!(report.iterations, iteration);
    report
}

#[test]
fn resume_after_interruption_should_match_uninterrupted_run_bit_for_bit() {
    let ref_dir = tempfile::tempdir().unwrap();
    let (ref_mem, ref_state, ref_stats) = reference_run(ref_dir.path());

    let dir = tempfile::tempdir().unwrap();
    let cp_path = dir.path().join("checkpoint.json");
    {
        // Run 40 iterations, stop (a checkpoint is written), drop everything.
        let csv = CmdStanCsv::new(dir.path(), "busy", "busy_model", busy_names()).unwrap();
        let mut storage = (csv, MemoryStorage::new(busy_names()));
        let report = run_until(40, &cp_path, &mut storage);
        // Checkpoints at 15 and 30 plus the one at the interruption.
        assert_eq!(report.checkpoints_written, 3);
        assert!(dir.path().join("busy_0.csv.partial").exists());
        assert!(!dir.path().join("busy_0.csv").exists());
    }
    let checkpoint = Checkpoint::load(&cp_path).unwrap();
    assert_eq!(checkpoint.iteration, 40);
    assert_eq!(checkpoint.stored_steps, 10); // sampling iterations 20..40, thin 2
    let mut sampler = Sampler::from_checkpoint(&Busy, checkpoint)
        .unwrap()
        .with_checkpoint_file(&cp_path);
    let csv = CmdStanCsv::new(dir.path(), "busy", "busy_model", busy_names()).unwrap();
    let mut storage = (csv, MemoryStorage::new(busy_names()));
    let report = sampler
        .run(&mut storage, |_| ControlFlow::Continue(()))
        .unwrap();
    assert_eq!(report.status, RunStatus::Completed);
    assert_eq!(report.iterations, 100);
    assert_eq!(storage.1.first_step(), 10);

    assert_eq!(final_state_bits(&sampler), ref_state);
    assert_eq!(report.chains, ref_stats);
    assert_memory_tail(&ref_mem, &storage.1);
    assert_same_files(ref_dir.path(), dir.path(), 3);
}

/// Interrupted inside the independence move's fit window (warmup iterations 10..20), the
/// run resumes to the same draws and final state: the checkpoint carries the moments of
/// the positions gathered so far. A checkpoint whose moments do not match its iteration is
/// refused.
#[test]
fn resume_inside_the_independence_fit_window_matches_the_uninterrupted_run() {
    let ref_dir = tempfile::tempdir().unwrap();
    let (ref_mem, ref_state, ref_stats) = reference_run(ref_dir.path());
    let dir = tempfile::tempdir().unwrap();
    let cp_path = dir.path().join("checkpoint.json");
    run_until(15, &cp_path, &mut MemoryStorage::new(busy_names()));
    let checkpoint = Checkpoint::load(&cp_path).unwrap();
    assert_eq!(checkpoint.iteration, 15);
    // 16 walkers (3-D default) x iterations 10..15.
    for c in &checkpoint.chains {
        assert_eq!(c.independence_moments.as_ref().unwrap().count, 5 * 16);
    }
    let mut corrupt = checkpoint.clone();
    corrupt.chains[1]
        .independence_moments
        .as_mut()
        .unwrap()
        .count += 1;
    assert!(matches!(
        Sampler::from_checkpoint(&Busy, corrupt),
        Err(SampleError::CheckpointMismatch { .. })
    ));
    let mut sampler = Sampler::from_checkpoint(&Busy, checkpoint).unwrap();
    let mut storage = MemoryStorage::new(busy_names());
    let report = sampler
        .run(&mut storage, |_| ControlFlow::Continue(()))
        .unwrap();
    assert_eq!(report.status, RunStatus::Completed);
    assert_eq!(final_state_bits(&sampler), ref_state);
    assert_eq!(report.chains, ref_stats);
    assert_eq!(bits(&storage), bits(&ref_mem));
    // The independence move ran: its proposal was fitted for every chain.
    assert!(sampler
        .chains()
        .iter()
        .all(|c| c.independence_proposal().is_some()));
}

/// Fails fatally once `limit` evaluations have been made (a simulated crash).
struct CrashAfter {
    limit: usize,
    count: AtomicUsize,
}

impl LogDensity for CrashAfter {
    fn dim(&self) -> usize {
        Busy.dim()
    }
    fn blob_len(&self) -> usize {
        Busy.blob_len()
    }
    fn log_density(&self, x: &[f64]) -> Result<Evaluation, LogDensityError> {
        if self.count.fetch_add(1, Ordering::SeqCst) >= self.limit {
            return Err(LogDensityError::fatal("simulated crash"));
        }
        Busy.log_density(x)
    }
    fn user_values(&self, x: &[f64]) -> Vec<f64> {
        Busy.user_values(x)
    }
}

#[test]
fn resume_after_crash_should_truncate_partial_csv_and_match_uninterrupted_run() {
    let ref_dir = tempfile::tempdir().unwrap();
    let (ref_mem, ref_state, ref_stats) = reference_run(ref_dir.path());

    let dir = tempfile::tempdir().unwrap();
    let cp_path = dir.path().join("checkpoint.json");
    // Initialization takes 3 chains * 16 walkers (+ re-draws); a crash during iteration ~52.
    let crashing = CrashAfter {
        limit: 3 * 16 * 53,
        count: AtomicUsize::new(0),
    };
    {
        let mut sampler = Sampler::new(&crashing, busy_config(), &busy_init())
            .unwrap()
            .with_checkpoint_file(&cp_path);
        let mut csv = CmdStanCsv::new(dir.path(), "busy", "busy_model", busy_names()).unwrap();
        let err = sampler
            .run(&mut csv, |_| ControlFlow::Continue(()))
            .unwrap_err();
        assert!(matches!(err, SampleError::FatalLogDensity { .. }), "{err}");
        assert!(sampler.iteration() > 45 && sampler.iteration() < 60);
        // The partial file holds rows beyond the checkpoint (flushed when the writer drops).
    }
    let checkpoint = Checkpoint::load(&cp_path).unwrap();
    assert_eq!(checkpoint.iteration, 45);
    let rows_in_partial = std::fs::read_to_string(dir.path().join("busy_0.csv.partial"))
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .count()
        - 1;
    assert!(rows_in_partial as u64 > checkpoint.stored_steps * 16);

    let mut sampler = Sampler::from_checkpoint(&Busy, checkpoint).unwrap();
    let csv = CmdStanCsv::new(dir.path(), "busy", "busy_model", busy_names()).unwrap();
    let mut storage = (csv, MemoryStorage::new(busy_names()));
    let report = sampler
        .run(&mut storage, |_| ControlFlow::Continue(()))
        .unwrap();
    assert_eq!(report.status, RunStatus::Completed);
    assert_eq!(final_state_bits(&sampler), ref_state);
    assert_eq!(report.chains, ref_stats);
    assert_memory_tail(&ref_mem, &storage.1);
    assert_same_files(ref_dir.path(), dir.path(), 3);
}

#[test]
fn checkpoint_should_round_trip_through_json_exactly() {
    let mut sampler = Sampler::new(&Busy, busy_config(), &busy_init()).unwrap();
    for _ in 0..30 {
        sampler.step().unwrap();
    }
    let cp = sampler.checkpoint();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cp.json");
    cp.save(&path).unwrap();
    let back = Checkpoint::load(&path).unwrap();
    assert_eq!(back, cp);
    assert!(!dir.path().join("cp.json.tmp").exists());
    // Restoring and stepping continues exactly like the original.
    let mut restored = Sampler::from_checkpoint(&Busy, back).unwrap();
    for _ in 0..10 {
        sampler.step().unwrap();
        restored.step().unwrap();
    }
    assert_eq!(final_state_bits(&sampler), final_state_bits(&restored));
}

#[test]
fn checkpoint_for_another_density_should_be_refused() {
    let sampler = Sampler::new(&Busy, busy_config(), &busy_init()).unwrap();
    let cp = sampler.checkpoint();
    let other = super::harness::CorrelatedGaussian { rho: 0.0 };
    let err = Sampler::from_checkpoint(&other, cp).unwrap_err();
    assert!(matches!(
        err,
        SampleError::CheckpointMismatch { what: "dim", .. }
    ));
}
