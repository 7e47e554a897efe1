//! Diagnostics against known values: iid draws, AR(1) series with known autocorrelation
//! time, reference numbers from arviz-stats 0.8 / emcee 3.1.6, and non-mixed ensembles.

use std::ops::ControlFlow;

use approx::assert_relative_eq;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::sample::diagnostics::{
    acceptance_warnings, ess_bulk, ess_mean, ess_quantile, ess_tail, hdi, integrated_time,
    integrated_time_mean_chain, quantile, rhat, rhat_walkers, summarize, write_summary_csv,
    DiagnosticThresholds, DiagnosticWarning, Draws, Series, DEFAULT_WINDOW_C,
};
use crate::sample::{
    ColumnNames, Evaluation, Initialization, LogDensity, LogDensityError, MemoryStorage, RunConfig,
    Sampler,
};

/// `chains * walkers` independent AR(1) series of `steps` steps, stationary start, unit
/// innovation variance; layout `[chain][walker][step]`.
fn ar1(phi: f64, chains: usize, walkers: usize, steps: usize, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::with_capacity(chains * walkers * steps);
    for _ in 0..chains * walkers {
        let z: f64 = StandardNormal.sample(&mut rng);
        let mut x = z / (1.0 - phi * phi).sqrt();
        for _ in 0..steps {
            out.push(x);
            let e: f64 = StandardNormal.sample(&mut rng);
            x = phi * x + e;
        }
    }
    out
}

#[test]
fn iid_chains_should_give_rhat_one_and_ess_close_to_n() {
    let (chains, steps) = (4, 1000);
    let data = ar1(0.0, chains, 1, steps, 1);
    let s = Series::new(&data, chains, 1, steps).unwrap();
    let n = (chains * steps) as f64;
    let (r, eb, et, em) = (rhat(&s), ess_bulk(&s), ess_tail(&s), ess_mean(&s));
    eprintln!("iid 4x1000: rhat {r:.5}, ess_bulk {eb:.0}, ess_tail {et:.0}, ess_mean {em:.0}");
    assert!((r - 1.0).abs() < 0.01, "rhat {r}");
    for ess in [eb, em] {
        assert!((ess / n - 1.0).abs() < 0.15, "ess {ess} vs {n}");
    }
    // The tail ESS has a larger spread; it must still be of order n.
    assert!(et > 0.6 * n && et < 1.4 * n, "tail ess {et}");
}

#[test]
fn iid_ensembles_should_give_rhat_one_and_ess_close_to_n() {
    let (chains, walkers, steps) = (4, 16, 250);
    let data = ar1(0.0, chains, walkers, steps, 2);
    let s = Series::new(&data, chains, walkers, steps).unwrap();
    let n = (chains * walkers * steps) as f64;
    let (r, eb, em) = (rhat(&s), ess_bulk(&s), ess_mean(&s));
    eprintln!("iid 4x16x250: rhat {r:.5}, ess_bulk {eb:.0}, ess_mean {em:.0} (n = {n})");
    assert!((r - 1.0).abs() < 0.005, "rhat {r}");
    for ess in [eb, em] {
        assert!((ess / n - 1.0).abs() < 0.15, "ess {ess} vs {n}");
    }
    assert_relative_eq!(integrated_time(&s, DEFAULT_WINDOW_C), 1.0, epsilon = 0.15);
}

/// Sokal's approximation of the standard deviation of the windowed estimator:
/// `var(tau_hat) ≈ 2 (2M + 1) tau^2 / N` with window `M` and `N` draws in all.
fn tau_sd(tau: f64, total: usize) -> f64 {
    let m = DEFAULT_WINDOW_C * tau;
    (2.0 * (2.0 * m + 1.0) / total as f64).sqrt() * tau
}

#[test]
fn autocorrelation_time_of_ar1_should_be_one_plus_phi_over_one_minus_phi() {
    for (phi, walkers, steps) in [(0.5, 32, 4000), (0.9, 64, 8000)] {
        let tau_true = (1.0 + phi) / (1.0 - phi);
        let data = ar1(phi, 1, walkers, steps, 3);
        let s = Series::new(&data, 1, walkers, steps).unwrap();
        let tau = integrated_time(&s, DEFAULT_WINDOW_C);
        let sd = tau_sd(tau_true, walkers * steps);
        let tau_gw = integrated_time_mean_chain(&s, DEFAULT_WINDOW_C);
        eprintln!(
            "AR(1) phi = {phi}: tau {tau:.3} vs {tau_true:.3} (sd {sd:.3}, {:.2} sd); \
             ensemble-mean-chain tau {tau_gw:.2}",
            (tau - tau_true) / sd
        );
        assert!((tau - tau_true).abs() < 4.0 * sd, "tau {tau} vs {tau_true}");
    }
}

#[test]
fn ess_of_ar1_ensembles_should_be_n_over_tau() {
    let phi = 0.8;
    let tau_true = (1.0 + phi) / (1.0 - phi);
    let (chains, walkers, steps) = (4, 16, 4000);
    let data = ar1(phi, chains, walkers, steps, 4);
    let s = Series::new(&data, chains, walkers, steps).unwrap();
    let n = (chains * walkers * steps) as f64;
    let expected = n / tau_true;
    let (em, eb, r) = (ess_mean(&s), ess_bulk(&s), rhat(&s));
    eprintln!(
        "AR(1) phi = {phi} ensembles: ess_mean {em:.0}, ess_bulk {eb:.0} vs n/tau = \
         {expected:.0}; rhat {r:.5}; rhat_walkers {:.4}",
        rhat_walkers(&s)
    );
    for ess in [em, eb] {
        assert!(
            (ess / expected - 1.0).abs() < 0.1,
            "ess {ess} vs {expected}"
        );
    }
    assert!(r < 1.005);
}

/// The data of `reference_values.py` (next to this file): a 64-bit LCG
/// (`s = 6364136223846793005 s + 1442695040888963407`), `u = (s >> 11) / 2^53`, chain `m` the
/// AR(1)
/// `x_t = phi x_{t-1} + (u - 0.5)` shifted by `shift * m`. Every step is one IEEE operation,
/// so Python and Rust produce identical doubles.
fn lcg_data(seed: u64, chains: usize, n: usize, phi: f64, shift: f64) -> Vec<f64> {
    let mut s = seed;
    let mut out = Vec::with_capacity(chains * n);
    for m in 0..chains {
        let mut x = 0.0;
        for _ in 0..n {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = (s >> 11) as f64 / 9007199254740992.0;
            x = phi * x + (u - 0.5);
            out.push(x + shift * m as f64);
        }
    }
    out
}

struct Reference {
    seed: u64,
    n: usize,
    phi: f64,
    shift: f64,
    first: f64,
    last: f64,
    rhat: f64,
    ess_bulk: f64,
    ess_tail: f64,
    ess_mean: f64,
    ess_q05: f64,
    tau: f64,
    q: [f64; 3],
    hdi: [f64; 2],
}

/// Printed by `python reference_values.py` (next to this file) with arviz-stats 0.8.0, emcee 3.1.6,
/// numpy 2.4.6.
const REFERENCES: [Reference; 2] = [
    Reference {
        seed: 12345,
        n: 200,
        phi: 0.7,
        shift: 0.05,
        first: -0.3904213940145054,
        last: 0.3685061362570773,
        rhat: 1.0610139555139668,
        ess_bulk: 76.70791821172071,
        ess_tail: 307.5037602361986,
        ess_mean: 68.92685392235818,
        ess_q05: 307.5037602361986,
        tau: 3.531914867970044,
        q: [-0.5692219693640159, 0.06375651091059133, 0.7997530968744462],
        hdi: [-0.6201297081055984, 0.9092566460072286],
    },
    Reference {
        seed: 777,
        n: 101,
        phi: 0.3,
        shift: 0.5,
        first: -0.3563904174578507,
        last: 1.8857900342061422,
        rhat: 2.0650228234513786,
        ess_bulk: 5.751909983011078,
        ess_tail: 32.697722037368834,
        ess_mean: 5.535327991427076,
        ess_q05: 46.10984536332341,
        tau: 1.931432015023987,
        q: [-0.29470253443803224, 0.6909089923080369, 1.8767335224816486],
        hdi: [-0.408920320752738, 1.92853672349099],
    },
];

#[test]
fn rhat_ess_tau_quantiles_should_match_arviz_and_emcee_reference_values() {
    for r in &REFERENCES {
        let data = lcg_data(r.seed, 4, r.n, r.phi, r.shift);
        assert_eq!(data[0], r.first);
        assert_eq!(data[4 * r.n - 1], r.last);
        let s = Series::new(&data, 4, 1, r.n).unwrap();
        let eps = 1e-9;
        assert_relative_eq!(rhat(&s), r.rhat, max_relative = eps);
        assert_relative_eq!(ess_bulk(&s), r.ess_bulk, max_relative = eps);
        assert_relative_eq!(ess_tail(&s), r.ess_tail, max_relative = eps);
        assert_relative_eq!(ess_mean(&s), r.ess_mean, max_relative = eps);
        assert_relative_eq!(ess_quantile(&s, 0.05), r.ess_q05, max_relative = eps);
        // emcee treats the 4 series as walkers of one ensemble.
        let as_walkers = Series::new(&data, 1, 4, r.n).unwrap();
        assert_relative_eq!(
            integrated_time(&as_walkers, DEFAULT_WINDOW_C),
            r.tau,
            max_relative = eps
        );
        for (p, q) in [0.05, 0.5, 0.95].iter().zip(r.q) {
            assert_relative_eq!(quantile(&data, *p), q, max_relative = 1e-14);
        }
        let (lo, hi) = hdi(&data, 0.95);
        assert_eq!([lo, hi], r.hdi);
    }
}

/// Equal mixture of N(-8, 1) and N(8, 1): the stretch move cannot cross between the modes.
struct TwoModes;

impl LogDensity for TwoModes {
    fn dim(&self) -> usize {
        1
    }
    fn log_density(&self, x: &[f64]) -> Result<Evaluation, LogDensityError> {
        let a = -0.5 * (x[0] + 8.0).powi(2);
        let b = -0.5 * (x[0] - 8.0).powi(2);
        let m = a.max(b);
        Ok((m + ((a - m).exp() + (b - m).exp()).ln()).into())
    }
}

#[test]
fn rhat_should_detect_ensembles_stuck_in_different_modes() {
    let config = RunConfig {
        chains: 4,
        warmup: 100,
        steps: 300,
        seed: 9,
        ..Default::default()
    };
    let walkers = config.effective_walkers(1);
    // Ensembles 0 and 1 start in the left mode, 2 and 3 in the right one.
    let positions: Vec<Vec<f64>> = (0..4 * walkers)
        .map(|i| {
            let chain = i / walkers;
            let centre = if chain < 2 { -8.0 } else { 8.0 };
            vec![centre + 0.1 * ((i % walkers) as f64 - 7.5)]
        })
        .collect();
    let init = Initialization::Positions(positions);
    let mut sampler = Sampler::new(&TwoModes, config, &init).unwrap();
    let mut storage = MemoryStorage::new(ColumnNames::new(["x"], Vec::<String>::new()));
    sampler
        .run(&mut storage, |_| ControlFlow::Continue(()))
        .unwrap();
    let draws = storage.draws().unwrap();
    let summary = summarize(&draws, &DiagnosticThresholds::default());
    let x = &summary.rows[1];
    eprintln!(
        "two modes: rhat {:.3}, rhat_walkers {:.3}, ess_bulk {:.1}; warnings: {}",
        x.rhat,
        rhat_walkers(&draws.series(1)),
        x.ess_bulk,
        summary.warnings.len()
    );
    assert!(x.rhat > 1.01, "rhat {}", x.rhat);
    // Rank normalization bounds R-hat: two perfectly separated halves of the ensembles give
    // about sqrt(1 + 0.64 / 0.36) ≈ 1.7 (z-scores of each half have mean ±0.8, variance 0.36).
    assert!(
        x.rhat > 1.5,
        "modes 16 sd apart must give a large R-hat: {}",
        x.rhat
    );
    let warning = summary
        .warnings
        .iter()
        .find(|w| matches!(w, DiagnosticWarning::HighRhat { quantity, .. } if quantity == "x"))
        .expect("a HighRhat warning for x");
    assert!(warning.suggestion().contains("run longer"));
    assert!(warning.to_string().contains("R-hat"));
    assert!(summary
        .warnings
        .iter()
        .any(|w| matches!(w, DiagnosticWarning::LowEss { .. })));

    // Within each mode the ensembles did mix: chains 0-1 alone give R-hat near 1.
    let left = Series::new(
        &draws.series(1).values()[..2 * walkers * 300],
        2,
        walkers,
        300,
    )
    .unwrap();
    assert!(rhat(&left) < 1.05, "left-mode rhat {}", rhat(&left));
}

#[test]
fn acceptance_warnings_should_name_the_walkers_outside_the_range() {
    let fractions = vec![vec![0.3, 0.05, 0.4], vec![0.3, 0.3, 0.9]];
    let w = acceptance_warnings(&fractions, &DiagnosticThresholds::default());
    assert_eq!(w.len(), 2);
    assert!(matches!(
        &w[0],
        DiagnosticWarning::AcceptanceOutOfRange { chain: 0, walkers, .. } if walkers == &vec![1]
    ));
    assert!(matches!(
        &w[1],
        DiagnosticWarning::AcceptanceOutOfRange { chain: 1, walkers, .. } if walkers == &vec![2]
    ));
    assert!(w[0].suggestion().contains("walkers"));
}

#[test]
fn short_runs_should_warn_that_they_are_shorter_than_fifty_tau() {
    let data = ar1(0.95, 4, 8, 200, 6); // tau ≈ 39, 50 tau ≈ 1950 > 200
    let draws = Draws::new(vec!["slow".into()], 4, 8, 200, data).unwrap();
    let summary = summarize(&draws, &DiagnosticThresholds::default());
    assert!(summary
        .warnings
        .iter()
        .any(|w| matches!(w, DiagnosticWarning::RunTooShort { steps: 200, .. })));
}

#[test]
fn constant_draws_should_warn_instead_of_passing_silently() {
    let draws = Draws::new(vec!["fixed".into()], 2, 4, 50, vec![3.0; 400]).unwrap();
    let summary = summarize(&draws, &DiagnosticThresholds::default());
    assert!(summary.rows[0].rhat.is_nan());
    assert!(summary
        .warnings
        .iter()
        .any(|w| matches!(w, DiagnosticWarning::Undefined { .. })));
}

#[test]
fn summary_csv_should_have_the_documented_columns() {
    let data = ar1(0.3, 2, 4, 100, 7);
    let draws = Draws::new(vec!["material.ptfe.youngs_modulus".into()], 2, 4, 100, data).unwrap();
    let summary = summarize(&draws, &DiagnosticThresholds::default());
    let mut out = Vec::new();
    write_summary_csv(&summary.rows, &mut out).unwrap();
    let text = String::from_utf8(out).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "name,mean,sd,q5,q50,q95,hdi95_low,hdi95_high,rhat,ess_bulk,ess_tail,tau"
    );
    let row: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(row.len(), 12);
    assert_eq!(row[0], "material.ptfe.youngs_modulus");
    let mean: f64 = row[1].parse().unwrap();
    assert_eq!(mean, summary.rows[0].mean);
    assert!(lines.next().is_none());

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("summary.csv");
    crate::sample::diagnostics::write_summary_file(&summary.rows, &path).unwrap();
    assert_eq!(std::fs::read_to_string(&path).unwrap(), text);
}

/// A walker accepting 80 % of its proposals is flagged under the stretch-move band
/// [0.1, 0.7], not in a run with an independence move; one accepting 5 % is flagged in both.
#[test]
fn an_independence_move_lifts_only_the_upper_acceptance_bound() {
    use crate::sample::diagnostics::{acceptance_warnings, DiagnosticThresholds};
    use crate::sample::{Move, RunConfig};
    let run = |moves| RunConfig {
        moves,
        ..Default::default()
    };
    let local = DiagnosticThresholds::for_run(&run(vec![Move::stretch(2.0)]));
    assert_eq!(local, DiagnosticThresholds::default());
    let mixed = DiagnosticThresholds::for_run(&run(vec![Move::stretch(2.0), Move::independence()]));
    let high = [vec![0.5, 0.8]];
    let low = [vec![0.5, 0.05]];
    assert_eq!(acceptance_warnings(&high, &local).len(), 1);
    assert!(acceptance_warnings(&high, &mixed).is_empty());
    assert_eq!(acceptance_warnings(&low, &local).len(), 1);
    assert_eq!(acceptance_warnings(&low, &mixed).len(), 1);
}
