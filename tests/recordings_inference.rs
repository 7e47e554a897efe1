//! Inference for recordings of the paper's protocol ([`beadfit::recordings`]): every
//! recording its own strike, speed and frame phase, marginalized per recording.

use beadfit::calibrate::fit::run_fit;
use beadfit::calibrate::study::Study;
use beadfit::dataset::{write_observations, Observation, ObservationKind, Observations};
use beadfit::forward::Sampling;
use beadfit::posterior::run_sample;
use beadfit::protocol::{RecordingsModel, RecordingsSettings};
use beadfit::sample::diagnostics::ess_mean;
use beadfit::sample::{
    ColumnNames, Evaluation, Initialization, LogDensity, LogDensityError, MemoryStorage, Move,
    RunConfig, RunStatus, Sampler, SummaryRow,
};
use beadfit::setup::Setup;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use std::ops::ControlFlow;
use std::path::Path;

mod common;

const E_TRUE: f64 = common::POLYMER12_E;
const ALPHA_TRUE: f64 = common::POLYMER12_ALPHA;
const TRIGGER_N: f64 = 2.0;

/// Twelve polymer beads against a steel wall.
fn setup_text() -> String {
    common::polymer12_text()
}

struct Strike {
    name: String,
    interface: usize,
    velocity: f64,
    phase: f64,
}

fn strikes() -> Vec<Strike> {
    let speeds = [1.21, 1.37, 1.29, 1.18, 1.33, 1.26];
    let phases = [2.3e-6, 6.1e-6, 3.7e-6, 7.2e-6, 1.9e-6, 4.9e-6];
    [2usize, 3, 5, 7, 9, 10]
        .iter()
        .zip(speeds.iter().zip(phases))
        .map(|(&i, (&v, p))| Strike {
            name: format!("interface_{i:02}"),
            interface: i,
            velocity: v,
            phase: p,
        })
        .collect()
}

/// The rows one recording of interface `n` gives, with sigmas: arrival 0.2 us, peak
/// force 1 %, peak displacements 0.2 um.
fn design(n_beads: usize) -> Observations {
    let mut items = Vec::new();
    for s in strikes() {
        let i = s.interface;
        let row = |kind, index, sigma| {
            (
                s.name.clone(),
                Observation {
                    kind,
                    index,
                    value: 1.0,
                    sigma,
                },
            )
        };
        items.push(row(ObservationKind::ArrivalTime, i, 2e-7));
        items.push(row(ObservationKind::PeakForce, i, 1.0));
        items.push(row(ObservationKind::PeakDisplacement, i, 2e-7));
        items.push(row(ObservationKind::PeakDisplacement, i + 1, 2e-7));
    }
    Observations::with_recordings(items, n_beads).unwrap()
}

/// The truth's observations of every recording, with Gaussian noise of the rows'
/// sigmas when `seed` is given (peak-force sigmas: 1 % of the value).
fn observations(setup: &Setup, seed: Option<u64>) -> Observations {
    let template = design(setup.n_beads());
    let model = RecordingsModel::new(
        setup.clone(),
        vec![],
        &template,
        Sampling::default(),
        RecordingsSettings::default(),
    )
    .unwrap();
    let solve = model.solve(&[]).unwrap();
    let mut values = vec![0.0; template.len()];
    let mut sigmas = vec![0.0; template.len()];
    for (plan, s) in model.plans().iter().zip(strikes()) {
        assert_eq!(plan.name, s.name);
        let origin = solve.trigger_delay(s.velocity, TRIGGER_N).unwrap() + s.phase;
        let pred = solve.predict(plan, s.velocity, origin).unwrap();
        for (&row, p) in plan.rows.iter().zip(pred) {
            let o = template.as_slice()[row];
            values[row] = p;
            sigmas[row] = if o.kind == ObservationKind::PeakForce {
                0.01 * p
            } else {
                o.sigma
            };
        }
    }
    if let Some(seed) = seed {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        for (v, s) in values.iter_mut().zip(&sigmas) {
            *v += Normal::new(0.0, *s).unwrap().sample(&mut rng);
        }
    }
    let items = template
        .iter()
        .enumerate()
        .map(|(row, o)| {
            (
                template.recording_of(row).to_string(),
                Observation {
                    value: values[row],
                    sigma: sigmas[row],
                    ..*o
                },
            )
        })
        .collect();
    Observations::with_recordings(items, setup.n_beads()).unwrap()
}

const PARAMETERS: &str = r#"
[[parameter]]
target = "material.polymer.youngs_modulus"
bounds = [5.0e8, 1.0e10]
prior = { distribution = "lognormal", median = 3.0e9, sigma = 1.0 }
[[parameter]]
target = "damping.polymer.polymer.alpha"
bounds = [0.0, 1.0]
prior = { distribution = "uniform" }
"#;

fn write_study(
    dir: &Path,
    obs: &Observations,
    recordings: &str,
    extra: &str,
) -> std::path::PathBuf {
    std::fs::write(dir.join("setup.toml"), setup_text()).unwrap();
    write_observations(&dir.join("observations.csv"), obs).unwrap();
    let text = format!(
        "name = \"per_recording\"\nsetup = \"setup.toml\"\nobservations = \"observations.csv\"\n{extra}\n{PARAMETERS}\n{recordings}\n"
    );
    let path = dir.join("study.toml");
    std::fs::write(&path, text).unwrap();
    path
}

const RECORDINGS: &str = r#"
[recordings]
mode = "per_recording"
velocity = { distribution = "normal", mean = 1.28, sd = 0.1 }
trigger_force = 2.0
"#;

#[test]
fn noise_free_recordings_are_fitted_back_exactly_with_every_strike() {
    let dir = tempfile::tempdir().unwrap();
    let setup = Setup::from_toml_str(&setup_text(), "polymer12.toml").unwrap();
    let obs = observations(&setup, None);
    // A vague speed prior, and phases well inside the frame period: the penalized fit's
    // optimum is then the truth itself.
    let vague = RECORDINGS.replace("sd = 0.1", "sd = 10.0");
    let tight =
        "[fit.solver]\nx_tolerance = 1e-12\ncost_tolerance = 1e-14\ngradient_tolerance = 1e-14\n";
    let path = write_study(dir.path(), &obs, &format!("{vague}\n{tight}"), "");
    let text = std::fs::read_to_string(&path).unwrap().replace(
        "{ distribution = \"lognormal\", median = 3.0e9, sigma = 1.0 }",
        "{ distribution = \"uniform\" }",
    );
    std::fs::write(&path, &text).unwrap();
    // By default the fit reports the log marginal's mode and curvature. With six
    // recordings and a vague speed prior, E is told only by the phase windows: the
    // marginal is flat-topped in E, tilted by the recordings' Laplace normalizations,
    // so its mode lies off the truth, but within the interval it reports; the
    // least-squares point it started from is the truth.
    let marginal = run_fit(&Study::from_path(&path).unwrap()).unwrap();
    let summary = marginal
        .marginal
        .as_ref()
        .expect("per_recording fits report it");
    assert!(summary.error.is_none(), "{:?}", summary.error);
    for (i, truth) in [E_TRUE, ALPHA_TRUE].into_iter().enumerate() {
        let p = &marginal.parameters[i];
        let z_ls = (summary.least_squares[i] - truth) / summary.least_squares_sd[i];
        assert!(z_ls.abs() < 0.1, "{}: least squares z {z_ls}", p.target);
        let z = (p.estimate - truth) / p.sd;
        assert!(z.abs() < 1.96, "{}: marginal mode z {z}", p.target);
        assert!(
            p.ci95[0] < truth && truth < p.ci95[1],
            "{}: {:?}",
            p.target,
            p.ci95
        );
    }
    // The least-squares fit, every recording's nuisances with it.
    std::fs::write(
        &path,
        text.replace("[fit.solver]", "[fit]\nmarginal_mode = false\n[fit.solver]"),
    )
    .unwrap();
    let study = Study::from_path(path).unwrap();
    let fit = run_fit(&study).unwrap();
    assert!(fit.marginal.is_none());
    let get = |t: &str| fit.parameters.iter().find(|p| p.target == t).unwrap();
    // The optimum is the truth, to a small fraction of the reported uncertainty: within
    // 0.1 sd, the solver's tolerance on this nearly flat objective (the recordings' sds
    // are conditional on E and alpha, so a tiny error of E shows up magnified there).
    let close = |t: &str, truth: f64| {
        let p = get(t);
        assert!(p.sd > 0.0, "{t}: sd {}", p.sd);
        let z = (p.estimate - truth) / p.sd;
        assert!(
            z.abs() < 0.1,
            "{t}: {} vs truth {truth}, sd {}: z {z}",
            p.estimate,
            p.sd
        );
    };
    close("material.polymer.youngs_modulus", E_TRUE);
    close("damping.polymer.polymer.alpha", ALPHA_TRUE);
    assert!(fit.chi_square < 1e-4, "chi-square {}", fit.chi_square);
    assert_eq!(fit.recordings.len(), 6);
    for (r, s) in fit.recordings.iter().zip(strikes()) {
        assert_eq!(r.name, s.name);
        assert!(r.trigger_delay_s > 0.0);
        close(
            &format!("recording.{}.striker_velocity", s.name),
            s.velocity,
        );
        close(&format!("recording.{}.frame_phase", s.name), s.phase);
        let v = get(&format!("recording.{}.striker_velocity", s.name));
        assert_eq!(v.estimate, r.striker_velocity);
    }
    // Six speeds and six phases are fitted besides E and alpha: 24 rows - 14, the vague
    // speed prior (sd 10 m/s) taking a negligible share of each speed's degree of freedom.
    assert!((fit.dof - (24 - 14) as f64).abs() < 1e-4, "dof {}", fit.dof);
}

/// The study of [`noise_free_recordings_are_fitted_back_exactly_with_every_strike`]'s
/// first part with every strike's speed measured (`strikes.csv`) at `measured_sd`, from
/// `noise` (Gaussian noise on the rows, and on the measured speeds, when given).
fn measured_speed_study(dir: &Path, measured_sd: f64, noise: Option<u64>) -> Study {
    let setup = Setup::from_toml_str(&setup_text(), "polymer12.toml").unwrap();
    let obs = observations(&setup, noise);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(noise.unwrap_or(0) ^ 0x5eed);
    let mut strikes_csv = String::from("recording,velocity,sd\n");
    for s in strikes() {
        let error = if noise.is_some() {
            Normal::new(0.0, measured_sd).unwrap().sample(&mut rng)
        } else {
            0.0
        };
        strikes_csv += &format!("{},{},{measured_sd:e}\n", s.name, s.velocity + error);
    }
    std::fs::write(dir.join("strikes.csv"), strikes_csv).unwrap();
    let recordings = format!(
        "{}measured = \"strikes.csv\"\n",
        RECORDINGS.replace("sd = 0.1", "sd = 10.0")
    );
    let path = write_study(dir, &obs, &recordings, "");
    Study::from_path(path).unwrap()
}

/// A speed pinned by a precise measurement takes none of its recording's degrees of
/// freedom; one the data alone determine takes one; in between, the data's share of its
/// curvature (`RecordingFit::fitted_dof`). Noise-free data: the fit is the truth.
#[test]
fn measured_speeds_take_their_share_of_the_degrees_of_freedom() {
    let dir = tempfile::tempdir().unwrap();
    // Pinned speeds: only the six phases and E, alpha are fitted.
    let pinned = run_fit(&measured_speed_study(dir.path(), 1e-7, None)).unwrap();
    assert!((pinned.dof - 16.0).abs() < 1e-3, "dof {}", pinned.dof);
    for r in &pinned.recordings {
        assert!(
            r.striker_velocity_sd < 1e-7,
            "{}: {}",
            r.name,
            r.striker_velocity_sd
        );
    }
    // Speeds measured as precisely as the data give them: each takes about half.
    let vague = run_fit(&measured_speed_study(dir.path(), 10.0, None)).unwrap();
    assert!((vague.dof - 10.0).abs() < 1e-3, "dof {}", vague.dof);
    let data_sd: Vec<f64> = vague
        .recordings
        .iter()
        .map(|r| r.striker_velocity_sd)
        .collect();
    let half = run_fit(&measured_speed_study(dir.path(), data_sd[0], None)).unwrap();
    let first = &half.recordings[0];
    // The first speed's posterior variance halves (data and measurement equally precise;
    // E and alpha held at the same point), so it takes half a degree of freedom.
    let ratio = (first.striker_velocity_sd / data_sd[0]).powi(2);
    assert!((ratio - 0.5).abs() < 0.02, "variance ratio {ratio}");
    assert!(half.dof > 10.4 && half.dof < 15.6, "dof {}", half.dof);
}

/// The chi-square at the fit is distributed with the reported degrees of freedom when
/// the speeds are measured as precisely as the data give them (counting a whole degree of
/// freedom per speed would make it about 6 / 13 too large): over 40 noisy virtual
/// experiments, the mean chi-square within 3 standard errors of the mean dof.
/// Statistical: run with `--ignored`.
#[test]
#[ignore = "statistical check over 40 fits (about a minute)"]
fn the_fit_chi_square_follows_its_effective_degrees_of_freedom() {
    let dir = tempfile::tempdir().unwrap();
    let vague = run_fit(&measured_speed_study(dir.path(), 10.0, None)).unwrap();
    let sd = vague.recordings[3].striker_velocity_sd;
    let n = 40;
    let (mut chi2, mut dof, mut rejected) = (Vec::new(), Vec::new(), 0);
    for seed in 0..n {
        let fit = run_fit(&measured_speed_study(dir.path(), sd, Some(1000 + seed))).unwrap();
        chi2.push(fit.chi_square);
        dof.push(fit.dof);
        rejected += usize::from(fit.misfit());
    }
    let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
    let (c, d) = (mean(&chi2), mean(&dof));
    let se = (2.0 * d / n as f64).sqrt();
    eprintln!("mean chi-square {c:.2}, mean dof {d:.2} (se {se:.2}); misfits {rejected}/{n}");
    assert!(
        (c - d).abs() < 3.0 * se,
        "mean chi-square {c} vs dof {d}, se {se}"
    );
    // At the 1 % level, 3 or more of 40 by chance has probability 0.008.
    assert!(rejected <= 2, "{rejected} of {n} flagged");
}

/// `ln p(y_r | theta)` by brute force: the integrand on a fine (V, phi) grid.
fn quadrature(
    solve: &beadfit::protocol::SharedSolve,
    plan: &beadfit::protocol::RecordingPlan,
    obs: &Observations,
    prior: (f64, f64),
    window: [f64; 2],
) -> f64 {
    let (mu, tau) = prior;
    let (nv, np) = (301, 301);
    let (v_lo, v_hi) = (mu - 6.0 * tau, mu + 6.0 * tau);
    let mut terms = Vec::new();
    let dv = (v_hi - v_lo) / (nv - 1) as f64;
    let dp = (window[1] - window[0]) / (np - 1) as f64;
    for a in 0..nv {
        let v = v_lo + a as f64 * dv;
        let delay = solve.trigger_delay(v, TRIGGER_N).unwrap();
        for b in 0..np {
            let phi = window[0] + b as f64 * dp;
            let Ok(pred) = solve.predict(plan, v, delay + phi) else {
                continue;
            };
            let mut q = ((v - mu) / tau).powi(2);
            for (&row, p) in plan.rows.iter().zip(&pred) {
                let o = obs.as_slice()[row];
                q += ((p - o.value) / o.sigma).powi(2);
            }
            // Trapezoid weights.
            let w: f64 = if a == 0 || a == nv - 1 { 0.5 } else { 1.0 }
                * if b == 0 || b == np - 1 { 0.5 } else { 1.0 };
            terms.push(-0.5 * q + w.ln());
        }
    }
    let m = terms.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let sum: f64 = terms.iter().map(|t| (t - m).exp()).sum();
    m + (sum * dv * dp).ln()
        - (window[1] - window[0]).ln()
        - (tau * (2.0 * std::f64::consts::PI).sqrt()).ln()
}

#[test]
fn the_laplace_marginal_of_each_recording_matches_brute_force_quadrature() {
    let dir = tempfile::tempdir().unwrap();
    let setup = Setup::from_toml_str(&setup_text(), "polymer12.toml").unwrap();
    let obs = observations(&setup, Some(5));
    let study = Study::from_path(write_study(dir.path(), &obs, RECORDINGS, "")).unwrap();
    let pr = study.data_model().per_recording().unwrap().clone();
    let window = [0.0, 1.0 / 111_111.0];
    // Three points of theta: the truth and two a few posterior sds away.
    let points = [
        [E_TRUE, ALPHA_TRUE],
        [E_TRUE * 1.004, ALPHA_TRUE - 0.004],
        [E_TRUE * 0.996, ALPHA_TRUE + 0.003],
    ];
    let mut laplace = Vec::new();
    let mut brute = Vec::new();
    for x in points {
        let eval = pr.evaluate(&x, &[]).unwrap();
        laplace.push(eval.fits.iter().map(|f| f.ln_marginal).collect::<Vec<_>>());
        brute.push(
            pr.model()
                .plans()
                .iter()
                .take(4)
                .map(|plan| quadrature(&eval.solve, plan, &obs, (1.28, 0.1), window))
                .collect::<Vec<_>>(),
        );
    }
    // The normalizing constant of the data's Gaussian is left out by both; compare
    // per recording and across theta.
    for r in 0..4 {
        for p in 0..3 {
            let diff = laplace[p][r] - brute[p][r];
            assert!(
                diff.abs() < 0.05,
                "recording {r}, point {p}: Laplace {} vs quadrature {}",
                laplace[p][r],
                brute[p][r]
            );
        }
    }
}

/// The posterior's mean and sd of two parameters by quadrature of
/// `exp(sum_r ln p(y_r | theta))` (flat priors) on a grid of +-5 `sd` around `centre`,
/// spaced 0.5 `sd`: an integration of the marginal likelihood independent of the
/// fit's Newton iteration.
fn grid_moments(
    pr: &beadfit::recordings::PerRecording,
    centre: [f64; 2],
    sd: [f64; 2],
) -> [(f64, f64); 2] {
    use rayon::prelude::*;
    let k = 10;
    let grid: Vec<[f64; 2]> = (-k..=k)
        .flat_map(|i| (-k..=k).map(move |j| (i, j)))
        .map(|(i, j)| {
            [
                centre[0] + 0.5 * f64::from(i) * sd[0],
                centre[1] + 0.5 * f64::from(j) * sd[1],
            ]
        })
        .collect();
    let ln: Vec<f64> = grid
        .par_iter()
        .map(|x| pr.ln_likelihood(&pr.evaluate(x, &[]).unwrap()))
        .collect();
    let top = ln.iter().copied().fold(f64::MIN, f64::max);
    let (mut w, mut m, mut s2) = (0.0, [0.0; 2], [0.0; 2]);
    for (x, l) in grid.iter().zip(&ln) {
        let p = (l - top).exp();
        w += p;
        for c in 0..2 {
            m[c] += p * x[c];
            s2[c] += p * x[c] * x[c];
        }
    }
    [0, 1].map(|c| {
        let mean = m[c] / w;
        (mean, (s2[c] / w - mean * mean).sqrt())
    })
}

#[test]
fn the_fit_gives_the_marginal_posterior_s_mean_and_sd() {
    // The fit of a per_recording study reports the log marginal's mode and curvature
    // (calibrate::marginal: Newton's method on finite differences, the curvature over
    // the width it describes), against the posterior by quadrature ([grid_moments]).
    // On the PTFE reference in the paper's protocol (46 recordings) they agree within
    // Laplace's accuracy (a 10 % bound on the sds; measured: E's fit sd 0.95 of the
    // grid's, whose tails the local curvature does not see); the least-squares fit's sd
    // of E was 1.7 times the posterior's there.
    let root = env!("CARGO_MANIFEST_DIR");
    let study = Study::from_path(format!("{root}/studies/ptfe_per_interface.toml")).unwrap();
    let fit = run_fit(&study).unwrap();
    let mut pr = study.data_model().per_recording().unwrap().clone();
    let x = [fit.parameters[0].estimate, fit.parameters[1].estimate];
    pr.sample_near(&x);
    let sd = [fit.parameters[0].sd, fit.parameters[1].sd];
    // The study's priors: E lognormal with sigma 1 (flat to 1e-6 over the grid), alpha
    // uniform.
    for (c, (mean, post_sd)) in grid_moments(&pr, x, sd).into_iter().enumerate() {
        let p = &fit.parameters[c];
        let ls = fit.marginal.as_ref().unwrap().least_squares_sd[c];
        assert!(
            ((p.estimate - mean) / post_sd).abs() < 0.1,
            "{}: fit {} vs posterior mean {mean} (sd {post_sd})",
            p.target,
            p.estimate
        );
        assert!(
            (p.sd / post_sd - 1.0).abs() < 0.1,
            "{}: fit sd {} vs posterior sd {post_sd} (least squares {ls})",
            p.target,
            p.sd
        );
    }
    // Six recordings of a 12-bead chain: E is told mostly by the phase windows, and the
    // marginal is flat-topped in E. Laplace's method cannot describe that: Newton's
    // method stalls (the differences over one sd see a slope that no step along it
    // confirms), the fit says so in a warning, and its sd is the width rule's fixed
    // point, near the posterior's but not equal (measured: E 0.86 of the posterior's;
    // before the widths' iteration was damped it oscillated, did not converge, and
    // stopped at 0.95-2.5 times). The sampler describes it.
    let dir = tempfile::tempdir().unwrap();
    let setup = Setup::from_toml_str(&setup_text(), "polymer12.toml").unwrap();
    let path = write_study(dir.path(), &observations(&setup, Some(5)), RECORDINGS, "");
    let study = Study::from_path(&path).unwrap();
    let fit = run_fit(&study).unwrap();
    assert!(fit.marginal.as_ref().unwrap().stalled);
    assert!(
        fit.warnings().iter().any(|w| w.contains("not quadratic")),
        "{:?}",
        fit.warnings()
    );
    let pr = study.data_model().per_recording().unwrap().clone();
    let x = [fit.parameters[0].estimate, fit.parameters[1].estimate];
    let sd = [fit.parameters[0].sd, fit.parameters[1].sd];
    for (c, (mean, post_sd)) in grid_moments(&pr, x, sd).into_iter().enumerate() {
        let p = &fit.parameters[c];
        assert!(
            p.ci95[0] < mean && mean < p.ci95[1],
            "{}: posterior mean {mean} outside the fit's {:?}",
            p.target,
            p.ci95
        );
        let ratio = p.sd / post_sd;
        eprintln!("{}: fit sd / posterior sd {ratio:.3}", p.target);
        assert!(
            (0.8..1.25).contains(&ratio),
            "{}: fit sd {} vs posterior sd {post_sd}",
            p.target,
            p.sd
        );
    }
}

#[test]
fn the_sampler_s_warm_started_search_gives_the_full_search_s_marginals() {
    let dir = tempfile::tempdir().unwrap();
    let setup = Setup::from_toml_str(&setup_text(), "polymer12.toml").unwrap();
    let obs = observations(&setup, Some(7));
    let study = Study::from_path(write_study(dir.path(), &obs, RECORDINGS, "")).unwrap();
    let full = study.data_model().per_recording().unwrap().clone();
    let mut warm = full.clone();
    warm.sample_near(&[E_TRUE, ALPHA_TRUE]);
    // Points a sampler visits: the warm starts' own point and a few posterior sds
    // away (E's sd is about 0.1 %, alpha's about 1 %). Ten sds away (E 1 % high) the
    // two searches' log marginals differ by 0.008: both stop where the speed scaling's
    // derivatives stop pointing downhill, and a density of e^-50 there is never drawn.
    let points = [
        [E_TRUE, ALPHA_TRUE],
        [E_TRUE * 1.003, ALPHA_TRUE - 0.006],
        [E_TRUE * 0.996, ALPHA_TRUE + 0.008],
        [E_TRUE * 0.998, ALPHA_TRUE - 0.01],
    ];
    for x in points {
        let (a, b) = (
            full.evaluate(&x, &[]).unwrap(),
            warm.evaluate(&x, &[]).unwrap(),
        );
        let (la, lb) = (full.ln_likelihood(&a), warm.ln_likelihood(&b));
        assert!(
            (la - lb).abs() < 1e-4,
            "at {x:?}: ln likelihood {la} (full search) vs {lb} (warm)"
        );
        for (fa, fb) in a.fits.iter().zip(&b.fits) {
            let sd = fa.covariance[0][0].sqrt();
            assert!(
                (fa.velocity - fb.velocity).abs() < 0.01 * sd,
                "at {x:?}: speed {} vs {} (sd {sd})",
                fa.velocity,
                fb.velocity
            );
        }
    }
}

#[test]
fn per_recording_inputs_are_checked_with_their_names() {
    let dir = tempfile::tempdir().unwrap();
    let setup = Setup::from_toml_str(&setup_text(), "polymer12.toml").unwrap();
    let obs = observations(&setup, None);
    let err = |recordings: &str, extra: &str| {
        let path = write_study(dir.path(), &obs, recordings, extra);
        Study::from_path(path).unwrap_err().to_string()
    };
    // The striker speed as a shared parameter.
    write_study(dir.path(), &obs, RECORDINGS, "");
    let path = dir.path().join("speed.toml");
    std::fs::write(
        &path,
        format!(
            "name = \"x\"\nsetup = \"setup.toml\"\nobservations = \"observations.csv\"\n{PARAMETERS}\n[[parameter]]\ntarget = \"striker.velocity\"\nprior = {{ distribution = \"normal\", mean = 1.3, sd = 0.1 }}\n{RECORDINGS}"
        ),
    )
    .unwrap();
    let e = Study::from_path(&path).unwrap_err().to_string();
    assert!(
        e.contains("parameter[3].target") && e.contains("striker.velocity"),
        "{e}"
    );
    // A strikes file naming an unknown recording, and one naming a recording twice.
    std::fs::write(
        dir.path().join("strikes.csv"),
        "recording,velocity,sd\ninterface_02,1.2,0.01\ninterface_99,1.3,0.01\n",
    )
    .unwrap();
    let e = err(&format!("{RECORDINGS}measured = \"strikes.csv\"\n"), "");
    assert!(
        e.contains("strikes.csv") && e.contains("line 3") && e.contains("interface_99"),
        "{e}"
    );
    std::fs::write(
        dir.path().join("strikes.csv"),
        "recording,velocity,sd\ninterface_02,1.2,0.01\ninterface_02,1.3,0.01\n",
    )
    .unwrap();
    let e = err(&format!("{RECORDINGS}measured = \"strikes.csv\"\n"), "");
    assert!(e.contains("line 3") && e.contains("listed twice"), "{e}");
    std::fs::write(
        dir.path().join("strikes.csv"),
        "recording,velocity,sd\ninterface_02,fast,0.01\n",
    )
    .unwrap();
    let e = err(&format!("{RECORDINGS}measured = \"strikes.csv\"\n"), "");
    assert!(e.contains("line 2") && e.contains("\"fast\""), "{e}");
    // A speed prior that is not normal; same-strike keys in same-strike mode.
    let e = err(
        "[recordings]\nmode = \"per_recording\"\nvelocity = { distribution = \"half_normal\", sd = 1.0 }\n",
        "",
    );
    assert!(
        e.contains("recordings.velocity") && e.contains("normal prior"),
        "{e}"
    );
    let e = err("[recordings]\ntrigger_force = 3.0\n", "");
    assert!(
        e.contains("recordings.trigger_force") && e.contains("per_recording"),
        "{e}"
    );
    // A selection naming an unknown kind, or selecting nothing.
    let e = err(RECORDINGS, "use = [\"arrival_time_s\", \"peak_forces\"]");
    assert!(e.contains("use[2]") && e.contains("peak_forces"), "{e}");
    let e = err(RECORDINGS, "use = [\"wave_speed_m_s\"]");
    assert!(e.contains("selects none"), "{e}");
}

#[test]
fn a_selection_keeps_the_named_kinds_and_index_ranges_only() {
    let dir = tempfile::tempdir().unwrap();
    let setup = Setup::from_toml_str(&setup_text(), "polymer12.toml").unwrap();
    let obs = observations(&setup, None);
    let path = write_study(
        dir.path(),
        &obs,
        RECORDINGS,
        "use = [\"arrival_time_s\", \"peak_displacement_m:5-8\"]",
    );
    let study = Study::from_path(path).unwrap();
    let kinds: Vec<(ObservationKind, usize)> = study
        .observations
        .iter()
        .map(|o| (o.kind, o.index))
        .collect();
    assert_eq!(
        kinds
            .iter()
            .filter(|k| k.0 == ObservationKind::ArrivalTime)
            .count(),
        6
    );
    let peaks: Vec<usize> = kinds
        .iter()
        .filter(|k| k.0 == ObservationKind::PeakDisplacement)
        .map(|k| k.1)
        .collect();
    assert_eq!(peaks, vec![5, 6, 7, 8]);
    assert!(kinds.iter().all(|k| k.0 != ObservationKind::PeakForce));
    // Recordings survive the selection.
    assert_eq!(study.observations.recording_count(), 6);
}

/// The shipped virtual experiment in the paper's protocol (data/reference/
/// nylon_per_interface: 29 strikes filmed through the virtual camera, speed sd 0.07 m/s,
/// a 5 N trigger, random frame phases) and its template study: E and alpha within 3 sd of
/// the truth, every strike's speed found, from the study as shipped.
#[test]
fn the_paper_protocol_template_recovers_the_virtual_nylon_experiment() {
    let root = env!("CARGO_MANIFEST_DIR");
    let study = Study::from_path(format!("{root}/studies/templates/paper_protocol.toml")).unwrap();
    assert_eq!(study.observations.recording_count(), 29);
    assert!(study
        .observations
        .iter()
        .all(|o| o.kind != ObservationKind::TimeToPeak));
    let fit = run_fit(&study).unwrap();
    let truth: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(format!(
            "{root}/data/reference/nylon_per_interface/truth.json"
        ))
        .unwrap(),
    )
    .unwrap();
    let true_value = |name: &str| {
        truth["parameters"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p[0] == name)
            .unwrap()[1]
            .as_f64()
            .unwrap()
    };
    for target in ["material.nylon.youngs_modulus", "damping.nylon.nylon.alpha"] {
        let p = fit.parameters.iter().find(|p| p.target == target).unwrap();
        let z = (p.estimate - true_value(target)) / p.sd;
        assert!(z.abs() < 3.0, "{target}: {} sd {} z {z}", p.estimate, p.sd);
    }
    // Every strike's speed within 4 of its conditional sds of its truth (the errors
    // scatter about 1.4 sds: the sigmas `observe` gives for peaks are too small on
    // camera data, studies/observables/README.md).
    let strikes = truth["recordings"].as_array().unwrap();
    assert_eq!(fit.recordings.len(), strikes.len());
    for (r, s) in fit.recordings.iter().zip(strikes) {
        assert_eq!(r.name, s["name"].as_str().unwrap());
        let v = s["striker_velocity"].as_f64().unwrap();
        let z = (r.striker_velocity - v) / r.striker_velocity_sd;
        assert!(
            z.abs() < 4.0,
            "{}: {} vs {v}, z {z}",
            r.name,
            r.striker_velocity
        );
    }
}

/// The joint posterior of E, alpha and every recording's (V_r, phi_r), for
/// `the_per_recording_posterior_matches_brute_force_joint_sampling`, with the exact
/// likelihood. Coordinates: E in GPa, alpha, then per recording its speed (m/s) and its
/// phase in frame periods, so that no coordinate is 1e9 times another (the ensemble's
/// moves are affine invariant, so the scaling matters for the starting ball and the
/// rounding only, not for the mixing).
struct JointPosterior {
    model: RecordingsModel,
    /// Observed value and sigma per row.
    data: Vec<(f64, f64)>,
    /// The phase window, s.
    window: [f64; 2],
}

impl JointPosterior {
    /// The point's user values `(E in Pa, alpha, [(V_r, phi_r in s)])`.
    fn unpack(&self, x: &[f64]) -> (f64, f64, Vec<(f64, f64)>) {
        let [a, b] = self.window;
        let nuisances = x[2..]
            .chunks(2)
            .map(|c| (c[0], a + c[1] * (b - a)))
            .collect();
        (x[0] * 1e9, x[1], nuisances)
    }
}

impl LogDensity for JointPosterior {
    fn dim(&self) -> usize {
        2 + 2 * self.model.plans().len()
    }

    fn log_density(&self, x: &[f64]) -> Result<Evaluation, LogDensityError> {
        let (e, alpha, nuisances) = self.unpack(x);
        // The supports: the study's bounds, positive speeds, phases within the window.
        let inside = (5.0e8..=1.0e10).contains(&e)
            && (0.0..=1.0).contains(&alpha)
            && x[2..]
                .chunks(2)
                .all(|c| c[0] > 0.0 && (0.0..=1.0).contains(&c[1]));
        if !inside {
            return Ok(Evaluation::outside_support());
        }
        // Priors, as densities in these coordinates (the linear maps to them add
        // constants only): lognormal E (median 3 GPa, sigma 1), uniform alpha and phases,
        // each speed N(1.28, 0.1).
        let mut lp = -e.ln() - 0.5 * (e / 3.0e9).ln().powi(2);
        let recoverable =
            |err: beadfit::forward::ForwardError| LogDensityError::recoverable(err.to_string());
        // One shared solve per theta serves every recording.
        let solve = self.model.solve(&[e, alpha]).map_err(recoverable)?;
        for (plan, &(v, phi)) in self.model.plans().iter().zip(&nuisances) {
            let delay = solve.trigger_delay(v, TRIGGER_N).map_err(recoverable)?;
            let pred = solve.predict(plan, v, delay + phi).map_err(recoverable)?;
            let mut q = ((v - 1.28) / 0.1).powi(2);
            for (&row, p) in plan.rows.iter().zip(&pred) {
                let (y, sigma) = self.data[row];
                q += ((p - y) / sigma).powi(2);
            }
            lp -= 0.5 * q;
        }
        Ok(Evaluation::new(lp))
    }
}

/// Per-recording inference against brute force: the posterior of E and alpha that
/// `run_sample` gives with every recording's speed and phase marginalized by Laplace's
/// method (2 sampled dimensions) matches, in mean and sd, the posterior of joint sampling
/// of all 10 dimensions (E, alpha and each recording's (V_r, phi_r), one shared solve per
/// point) with the exact likelihood, on the first 4 recordings with noise. Where the
/// quadrature test checks each recording's marginal at fixed theta, this checks what the
/// marginals add up to over the posterior. Run it with
/// `cargo test --release --test recordings_inference -- --ignored brute_force_joint`.
#[test]
#[ignore = "slow: about 150 s in release mode on 2 shared cores (a 2-D and a 10-D ensemble run, 80,000 solves)"]
fn the_per_recording_posterior_matches_brute_force_joint_sampling() {
    let t0 = std::time::Instant::now();
    let dir = tempfile::tempdir().unwrap();
    let setup = Setup::from_toml_str(&setup_text(), "polymer12.toml").unwrap();
    let all = observations(&setup, Some(5));
    let first: Vec<String> = strikes().iter().take(4).map(|s| s.name.clone()).collect();
    let items = all
        .iter()
        .enumerate()
        .filter(|(row, _)| first.iter().any(|n| n == all.recording_of(*row)))
        .map(|(row, o)| (all.recording_of(row).to_string(), *o))
        .collect();
    let obs = Observations::with_recordings(items, setup.n_beads()).unwrap();
    assert_eq!(obs.recording_count(), 4);
    let sample = "[sample]\nchains = 4\nwarmup = 100\nsteps = 250\nseed = 11\nmoves = [{ kind = \"differential_evolution\", weight = 0.8 }, { kind = \"stretch\", weight = 0.2 }]\n";
    let path = write_study(dir.path(), &obs, &format!("{RECORDINGS}\n{sample}"), "");
    let study = Study::from_path(path).unwrap();

    // Laplace: the library's sampler over theta = (E, alpha) only.
    let report = run_sample(&study, &dir.path().join("laplace"), false, &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    let t_laplace = t0.elapsed().as_secs_f64();
    let row = |name: &str| {
        report
            .summary
            .iter()
            .find(|r| r.name == name)
            .unwrap()
            .clone()
    };
    let laplace = [
        row("material.polymer.youngs_modulus"),
        row("damping.polymer.polymer.alpha"),
    ];

    // Brute force: the library's sampler over all 10 dimensions.
    let pr = study.data_model().per_recording().unwrap().clone();
    let window = pr.config().phase_window().unwrap();
    let joint = JointPosterior {
        model: pr.model().clone(),
        data: study
            .observations
            .iter()
            .map(|o| (o.value, o.sigma))
            .collect(),
        window,
    };
    // A ball around the truth, about the posterior's sds wide in E, alpha and the speeds
    // (0.15 %, 0.003, 0.005 m/s) and narrower in the phases (0.02 of a frame period
    // against 0.07-0.24): the warmup spreads the ensemble over the posterior.
    let period = window[1] - window[0];
    let mut center = vec![E_TRUE / 1e9, ALPHA_TRUE];
    let mut scale = vec![0.003, 0.002];
    for (plan, s) in joint.model.plans().iter().zip(strikes()) {
        assert_eq!(plan.name, s.name);
        center.extend([s.velocity, (s.phase - window[0]) / period]);
        scale.extend([0.005, 0.02]);
    }
    let config = RunConfig {
        chains: 4,
        warmup: 200,
        steps: 450,
        seed: 7,
        moves: vec![
            Move::differential_evolution().with_weight(0.8),
            Move::stretch(2.0).with_weight(0.2),
        ],
        ..RunConfig::default()
    };
    let mut names = vec!["E_GPa".to_string(), "alpha".to_string()];
    for plan in joint.model.plans() {
        names.push(format!("{}.velocity", plan.name));
        names.push(format!("{}.phase_frames", plan.name));
    }
    let mut storage = MemoryStorage::new(ColumnNames::new(names, Vec::<String>::new()));
    let init = Initialization::Ball { center, scale };
    let mut sampler = Sampler::new(&joint, config, &init).unwrap();
    let run = sampler
        .run(&mut storage, |_| ControlFlow::Continue(()))
        .unwrap();
    assert_eq!(run.status, RunStatus::Completed);
    let t_joint = t0.elapsed().as_secs_f64() - t_laplace;
    let draws = storage.draws().unwrap();
    let summary = |name: &str, unit: f64| {
        let series = draws.series(draws.column(name).unwrap());
        let row = SummaryRow::compute(name, &series);
        (
            row.mean * unit,
            row.sd * unit,
            row.ess_bulk,
            ess_mean(&series),
            row.rhat,
        )
    };
    let brute = [summary("E_GPa", 1e9), summary("alpha", 1.0)];
    let failures: u64 = run
        .chains
        .iter()
        .map(|c| c.warmup.rejected_failures + c.sampling.rejected_failures)
        .sum();
    println!(
        "Laplace run {t_laplace:.1} s ({} evaluations, its start's fit {:.1} s), joint run {t_joint:.1} s ({} evaluations, {failures} failed solves)",
        report.evaluations,
        report.fit_time_s,
        run.chains
            .iter()
            .map(|c| c.warmup.iterations + c.sampling.iterations)
            .sum::<u64>()
            * sampler.walkers() as u64
    );
    for (l, &(mean, sd, ess, ess_of_mean, rhat)) in laplace.iter().zip(&brute) {
        println!(
            "{}: Laplace mean {:.6e} sd {:.4e} (ESS bulk {:.0}, R-hat {:.3}); joint mean {mean:.6e} sd {sd:.4e} (ESS bulk {ess:.0}, ESS mean {ess_of_mean:.0}, R-hat {rhat:.3})",
            l.name, l.mean, l.sd, l.ess_bulk, l.rhat
        );
    }
    for name in draws.names().iter().skip(3) {
        let s = SummaryRow::compute(name, &draws.series(draws.column(name).unwrap()));
        println!(
            "  joint {name}: mean {:.6} sd {:.3e} ESS {:.0} R-hat {:.3}",
            s.mean, s.sd, s.ess_bulk, s.rhat
        );
    }
    // The bounds against the Monte Carlo error of both runs: a posterior mean from an
    // ESS of n errs by sd / sqrt(n), and a posterior sd by about sd / sqrt(2 n) (a
    // near-Gaussian posterior), so the difference of the means has an MC sd of
    // sqrt(1/n_L + 1/n_J) posterior sds and the sd ratio one of
    // sqrt(1/(2 n_L) + 1/(2 n_J)). These runs give n_L ~ 1700-2200 and n_J ~ 1000
    // (MC sds about 0.04 and 0.03): 0.2 sd and +-15 % are 5 MC sds, which a correct
    // method passes at any seeds (the Laplace approximation's own error, below 0.05 in
    // each recording's log marginal, moves neither by a visible amount), while a
    // marginalization that shifts the posterior by a fifth of its sd or scales its
    // width by 15 % fails. The ESS and R-hat floors keep the bounds wide in MC sds (at
    // n = 500 in both runs: 3.2 and 3.4 MC sds).
    for (l, &(mean, sd, ess, _, rhat)) in laplace.iter().zip(&brute) {
        assert!(
            l.ess_bulk > 500.0 && ess > 500.0,
            "{}: ESS {} (Laplace) and {ess} (joint) are too few for the bounds",
            l.name,
            l.ess_bulk
        );
        assert!(
            l.rhat < 1.02 && rhat < 1.02,
            "{}: R-hat {} (Laplace) and {rhat} (joint)",
            l.name,
            l.rhat
        );
        let z = (l.mean - mean) / sd;
        let ratio = l.sd / sd;
        let mc_mean = (1.0 / l.ess_bulk + 1.0 / ess).sqrt();
        let mc_ratio = (0.5 / l.ess_bulk + 0.5 / ess).sqrt();
        println!(
            "{}: mean difference {z:.3} sd (MC sd {mc_mean:.3}), sd ratio {ratio:.3} (MC sd {mc_ratio:.3})",
            l.name
        );
        assert!(z.abs() < 0.2, "{}: mean difference {z} sd", l.name);
        assert!(
            (0.85..=1.15).contains(&ratio),
            "{}: sd ratio {ratio}",
            l.name
        );
    }
    println!("total {:.1} s", t0.elapsed().as_secs_f64());
}

/// Posterior predictive checks ([`beadfit::ppc`]) of a per-recording posterior: data
/// the model made pass, with every prediction drawn at its recording's own strike; the
/// same data with peak forces 4 % high and peak displacements 3 % low (4 sigma each,
/// and in opposite directions, which no strike speed or modulus makes) are flagged as a
/// misfit. (Peak forces 4 % high alone were absorbed: each recording's speed rose by
/// about 3 %, within its prior, and only the displacements showed the strain, at
/// p = 0.012, below the flag's 0.0025.)
#[test]
fn the_predictive_checks_pass_the_model_s_data_and_flag_a_misfit() {
    const SAMPLE: &str =
        "[sample]\nchains = 2\nwalkers = 8\nwarmup = 100\nsteps = 200\ntarget_ess = 0\nseed = 3\n";
    let setup = Setup::from_toml_str(&setup_text(), "polymer12.toml").unwrap();
    let good = observations(&setup, Some(5));
    let items = good
        .iter()
        .enumerate()
        .map(|(row, o)| {
            let value = match o.kind {
                ObservationKind::PeakForce => 1.04 * o.value,
                ObservationKind::PeakDisplacement => 0.97 * o.value,
                _ => o.value,
            };
            (
                good.recording_of(row).to_string(),
                Observation { value, ..*o },
            )
        })
        .collect();
    let bad = Observations::with_recordings(items, setup.n_beads()).unwrap();
    let mut checks = Vec::new();
    for (tag, obs) in [("good", &good), ("bad", &bad)] {
        let dir = tempfile::tempdir().unwrap();
        let path = write_study(dir.path(), obs, &format!("{RECORDINGS}\n{SAMPLE}"), "");
        let study = Study::from_path(&path).unwrap();
        let out = dir.path().join("post");
        let report = run_sample(&study, &out, false, &mut |_| ControlFlow::Continue(())).unwrap();
        let c = report
            .ppc
            .expect("a per-recording posterior has predictive checks");
        let csv = std::fs::read_to_string(out.join("ppc.csv")).unwrap();
        assert_eq!(csv.lines().count(), 1 + obs.len(), "{tag}");
        assert_eq!(c.observations.len(), obs.len());
        assert_eq!(c.recordings.len(), strikes().len());
        assert!(c
            .observations
            .iter()
            .all(|o| o.predictive_sd > 0.0 && o.predictive_q5 < o.predictive_q95));
        checks.push(c);
    }
    let (good, bad) = (&checks[0], &checks[1]);
    assert!(!good.misfit, "{}", good.summary_line());
    assert!(good.all.p_value > 0.01, "{}", good.summary_line());
    assert!(bad.misfit, "{}", bad.summary_line());
    assert!(bad.all.flagged, "{}", bad.summary_line());
    assert!(bad.all.p_value < 0.01 * good.all.p_value);
    assert!(bad.flagged_observations > good.flagged_observations);
}

/// Exact leave-one-recording-out refits (`[sample] loo_refit`) agree with PSIS-LOO where
/// importance sampling is reliable, and correct it where it is not: every recording of
/// the six refitted (`loo_refit_k = -1`), each refit's `elpd_loo,r` within 0.05 of the
/// importance-sampling estimate of the same posterior run where its Pareto shape is below
/// 0.5. (Measured with 4,000 draws: differences 0.010-0.014 at k <= 0.12; at k = 0.98 and
/// 1.12, two recordings that alone pin the speed-modulus trade-off, PSIS was 0.23 and 0.16
/// too optimistic.) loo.csv and posterior.json say which estimates are refits;
/// `elpd_loo` is their sum.
#[test]
fn exact_leave_one_out_refits_agree_with_psis_where_it_is_reliable() {
    const SAMPLE: &str = "[sample]\nchains = 2\nwalkers = 8\nwarmup = 100\nsteps = 250\n\
                          target_ess = 0\nseed = 11\nloo_refit = 6\nloo_refit_k = -1.0\n";
    let setup = Setup::from_toml_str(&setup_text(), "polymer12.toml").unwrap();
    let obs = observations(&setup, Some(17));
    let dir = tempfile::tempdir().unwrap();
    let path = write_study(dir.path(), &obs, &format!("{RECORDINGS}\n{SAMPLE}"), "");
    let study = Study::from_path(&path).unwrap();
    let out = dir.path().join("post");
    let report = run_sample(&study, &out, false, &mut |_| ControlFlow::Continue(())).unwrap();
    // Six refits, each another sampler run: most of the wall time, reported apart, and the
    // ESS rate is the posterior's own run's.
    assert!(
        report.loo_refit_time_s > 0.5 * report.wall_time_s
            && report.loo_refit_time_s < report.wall_time_s,
        "refits {} s of {} s",
        report.loo_refit_time_s,
        report.wall_time_s
    );
    let min_ess = report
        .summary
        .iter()
        .filter(|r| study.parameters.iter().any(|p| p.target == r.name))
        .map(|r| r.ess_bulk)
        .fold(f64::INFINITY, f64::min);
    let own = report.wall_time_s - report.loo_refit_time_s;
    assert!((report.min_ess_bulk_per_s * own / min_ess - 1.0).abs() < 1e-9);
    let loo = report.loo.expect("per-recording posteriors have LOO");
    let csv = std::fs::read_to_string(out.join("loo.csv")).unwrap();
    assert!(csv.starts_with("recording,elpd_loo,p_loo,pareto_k,refit\n"));
    assert_eq!(csv.lines().filter(|l| l.ends_with(",1")).count(), 6);
    assert_eq!(loo.refit.len(), 6);
    assert!(loo.high_k.is_empty(), "{:?}", loo.high_k);
    let mut reliable = 0;
    for (r, (a, b)) in loo
        .psis
        .pointwise
        .iter()
        .zip(&loo.loo.pointwise)
        .enumerate()
    {
        eprintln!(
            "{r}: k {:.3} psis {:.4} (p {:.3}) refit {:.4} (p {:.3})",
            a.pareto_k, a.elpd, a.p, b.elpd, b.p
        );
        assert!(!a.refit && b.refit);
        assert_eq!(a.pareto_k.to_bits(), b.pareto_k.to_bits());
        assert!(b.p.is_finite());
        if a.pareto_k < 0.5 {
            reliable += 1;
            assert!(
                (a.elpd - b.elpd).abs() < 0.05,
                "recording {r}: PSIS {} vs refit {}",
                a.elpd,
                b.elpd
            );
        }
    }
    assert!(reliable >= 3, "only {reliable} recordings with k < 0.5");
    let sum: f64 = loo.loo.pointwise.iter().map(|p| p.elpd).sum();
    assert!((loo.loo.elpd - sum).abs() < 1e-9);
}

/// The posterior of a rate-dependent law's restitution e(V)
/// ([`beadfit::posterior::posterior_speed_restitution`]): Kuwabara-Kono recordings of the
/// twelve-bead chain (gamma = 25 us, e falling with the speed), sampled in
/// `per_recording` mode. At the slowest, median and fastest strike, e's posterior
/// agrees with the fit's delta-method value and sd (the posterior of a well-identified
/// two-parameter model is close to Gaussian: means within 0.5 posterior sd, sds within
/// 25 %), covers the truth's e, and falls with the speed as the law's does.
#[test]
fn the_posterior_of_a_rate_dependent_restitution_agrees_with_the_fit_s_delta_method() {
    let gamma_true = 2.5e-5;
    let text = setup_text()
        .replace(
            &format!("alpha = {ALPHA_TRUE}"),
            &format!("gamma = {gamma_true}"),
        )
        .replace("alpha = 0.2", "gamma = 1.0e-5")
        .replacen(
            "[chain]",
            "[contact]\nlaw = \"kuwabara_kono\"\n\n[chain]",
            1,
        );
    let setup = Setup::from_toml_str(&text, "polymer12_kk.toml").unwrap();
    let obs = observations(&setup, Some(17));
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("setup.toml"), &text).unwrap();
    write_observations(&dir.path().join("observations.csv"), &obs).unwrap();
    let parameters = PARAMETERS.replace(
        "target = \"damping.polymer.polymer.alpha\"\nbounds = [0.0, 1.0]\nprior = { distribution = \"uniform\" }",
        "target = \"damping.polymer.polymer.gamma\"\nbounds = [1.0e-7, 1.0e-3]\nprior = { distribution = \"lognormal\", median = 3.0e-5, sigma = 2.0 }",
    );
    assert!(parameters.contains("gamma"));
    let study_text = format!(
        "name = \"kk\"\nsetup = \"setup.toml\"\nobservations = \"observations.csv\"\n{parameters}\n{RECORDINGS}\n\
         [sample]\nchains = 2\nwalkers = 8\nwarmup = 100\nsteps = 300\ntarget_ess = 0\nseed = 5\nloo_refit = 0\n"
    );
    let path = dir.path().join("study.toml");
    std::fs::write(&path, study_text).unwrap();
    let study = Study::from_path(&path).unwrap();
    let fit = run_fit(&study).unwrap();
    let post = run_sample(&study, &dir.path().join("post"), false, &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    // Every contact kind (polymer-polymer, the wall's) at three speeds.
    assert_eq!(fit.restitution_at_speed.len(), 6);
    assert_eq!(post.restitution_at_speed.len(), 6);
    for p in &post.restitution_at_speed {
        let f = fit
            .restitution_at_speed
            .iter()
            .find(|f| f.contacts == p.contacts && (f.speed - p.speed).abs() < 0.02)
            .unwrap_or_else(|| panic!("no fit row at {} m/s for {:?}", p.speed, p.contacts));
        let z = (p.mean - f.e) / p.sd;
        let ratio = p.sd / f.sd;
        println!(
            "{:?} at {:.3} m/s: posterior e {:.5} sd {:.2e}, fit {:.5} sd {:.2e} (z {z:+.2}, sd ratio {ratio:.3})",
            p.contacts, p.speed, p.mean, p.sd, f.e, f.sd
        );
        assert!(
            z.abs() < 0.5,
            "{:?} at {}: posterior {} sd {}, fit {}",
            p.contacts,
            p.speed,
            p.mean,
            p.sd,
            f.e
        );
        assert!(
            (0.8..1.25).contains(&ratio),
            "{:?} at {}: sd ratio {ratio}",
            p.contacts,
            p.speed
        );
        assert_eq!(p.draws, 2 * 8 * 300);
        assert!(p.hdi95[0] < p.mean && p.mean < p.hdi95[1]);
        // The truth's e at that speed, in the HDI (the polymer-polymer contacts: the
        // wall's gamma is not calibrated).
        if p.contacts.len() > 1 {
            let truth = beadfit::calibrate::fit::restitution_at(&setup, &[], &[], p.speed)
                .unwrap()
                .into_iter()
                .find(|c| c.contacts == p.contacts)
                .unwrap()
                .e;
            assert!(
                (p.hdi95[0]..=p.hdi95[1]).contains(&truth),
                "at {} m/s: truth {truth}, HDI {:?}",
                p.speed,
                p.hdi95
            );
        }
    }
    let bb: Vec<_> = post
        .restitution_at_speed
        .iter()
        .filter(|p| p.contacts.len() > 1)
        .collect();
    assert!(bb
        .windows(2)
        .all(|w| w[0].speed < w[1].speed && w[0].mean > w[1].mean));
}

/// The information of recordings ([`beadfit::design::recording_information`]), summed
/// over the six strikes at the truth, against the fit's covariance on their noise-free
/// data, each strike's speed measured to `sd` (the paper's 0.01 m/s and a coarser
/// 0.03 m/s): alpha's sd is the fit's; E's lies between the information's with no phase
/// prior and with a Gaussian of the window's sd, since the fit's exact phase window
/// informs E through the speed symmetry (design module docs, "The phase window").
#[test]
fn the_information_of_recordings_gives_the_fit_s_covariance() {
    use beadfit::design::linear::{noise_free_posterior, LinearRecording, LocalPrior};
    use beadfit::design::{recording_information, recording_jacobian, Strike};
    let setup = Setup::from_toml_str(&setup_text(), "polymer12.toml").unwrap();
    let obs = observations(&setup, None);
    let targets = vec![
        "material.polymer.youngs_modulus".to_string(),
        "damping.polymer.polymer.alpha".to_string(),
    ];
    let model = RecordingsModel::new(
        setup.clone(),
        targets.clone(),
        &obs,
        Sampling::default(),
        RecordingsSettings::default(),
    )
    .unwrap();
    let x = [E_TRUE, ALPHA_TRUE];
    for sd in [0.01, 0.03] {
        let dir = tempfile::tempdir().unwrap();
        let study = measured_speed_study(dir.path(), sd, None);
        let fit = run_fit(&study).unwrap();
        let mut sds = Vec::new();
        for phase_sd in [
            f64::INFINITY,
            Strike::uniform_phase_sd(model.frame_interval()),
        ] {
            let mut total = nalgebra::DMatrix::<f64>::zeros(2, 2);
            for (r, s) in strikes().iter().enumerate() {
                assert_eq!(model.plans()[r].name, s.name);
                let strike = Strike {
                    speed: s.velocity,
                    speed_sd: sd,
                    trigger_force: TRIGGER_N,
                    phase: s.phase,
                    phase_sd,
                };
                total += recording_information(&model, &obs, &x, r, &strike).unwrap();
            }
            let cov = total.try_inverse().unwrap();
            for (i, t) in targets.iter().enumerate() {
                let p = fit.parameters.iter().find(|p| &p.target == t).unwrap();
                println!(
                    "speed sd {sd}, phase sd {phase_sd:e}: {t}: fit sd {:.4e}, information {:.4e}",
                    p.sd,
                    cov[(i, i)].sqrt()
                );
            }
            sds.push(cov.diagonal().map(f64::sqrt));
        }
        // The posterior of the linearized model with the windows exact (the design's
        // simulated experiments), at the recordings' own phases and noise-free data,
        // against the marginal posterior itself by quadrature.
        let dt = model.frame_interval();
        let mut linear = Vec::new();
        for (r, s) in strikes().iter().enumerate() {
            let strike = Strike {
                speed: s.velocity,
                speed_sd: sd,
                trigger_force: TRIGGER_N,
                phase: s.phase,
                phase_sd: f64::INFINITY,
            };
            let j = recording_jacobian(&model, &obs, &x, r, &strike).unwrap();
            linear.push((LinearRecording::new(&j, sd.powi(-2), true), s.phase));
        }
        // Priors far wider than the posterior (the grid's are flat).
        let prior = LocalPrior::centred(nalgebra::DMatrix::from_diagonal(
            &nalgebra::DVector::from_vec(vec![E_TRUE.powi(-2), 12.0]),
        ));
        let post = noise_free_posterior(&linear, dt, &prior, 5);
        let post_sd = post.covariance.diagonal().map(f64::sqrt);
        let pr = study.data_model().per_recording().unwrap().clone();
        let grid = grid_moments(&pr, x, [1.5 * post_sd[0], 1.5 * post_sd[1]]);
        println!(
            "speed sd {sd}: linear model's posterior: E {:.4e}, alpha {:.4e} (ess {:.0}); quadrature: E {:.4e}, alpha {:.4e}",
            post_sd[0], post_sd[1], post.ess, grid[0].1, grid[1].1
        );
        for c in 0..2 {
            assert!(
                (post_sd[c] / grid[c].1 - 1.0).abs() < 0.03,
                "{}: linear model {} vs quadrature {}",
                targets[c],
                post_sd[c],
                grid[c].1
            );
            assert!(
                (post.error[c] - (grid[c].0 - x[c])).abs() < 0.1 * grid[c].1,
                "{}: mean error {} vs quadrature's {}",
                targets[c],
                post.error[c],
                grid[c].0 - x[c]
            );
        }
        let sd_of = |t: &str| fit.parameters.iter().find(|p| p.target == t).unwrap().sd;
        let (e, alpha) = (sd_of(&targets[0]), sd_of(&targets[1]));
        let (free, window) = (&sds[0], &sds[1]);
        // alpha: the nuisances' treatment does not matter, the information is the fit's.
        for s in [free, window] {
            assert!(
                (s[1] / alpha - 1.0).abs() < 0.02,
                "alpha: {} vs {alpha}",
                s[1]
            );
        }
        // E: the window's edges inform it, between no phase prior and a Gaussian one.
        assert!(
            free[0] > e && e > window[0],
            "E: fit {e}, no phase prior {}, Gaussian window {}",
            free[0],
            window[0]
        );
    }
}
