//! Correlated observations: the bootstrap's correlations against the actual errors over
//! independent noise realizations, and a study's use of them (the companion file read by
//! default, `correlations = false`, the whitened chi-square, the Student-t refusal).

mod common;

use std::path::Path;

use beadfit::calibrate::fit::run_fit;
use beadfit::calibrate::study::Study;
use beadfit::dataset::{
    parse_traces, write_observations_with_correlations, Correlation, ObservationKind, Observations,
    Traces,
};
use beadfit::reduce::{reduce, ReduceSettings};
use beadfit::setup::Setup;
use beadfit::simulate::simulate;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

const N: usize = 12;

fn setup() -> Setup {
    chain_setup(N, 1.5e-3)
}

/// The PTFE reference chain shortened to `beads` and `duration` s.
fn chain_setup(beads: usize, duration: f64) -> Setup {
    let text = common::reference_text("ptfe_chain")
        .replace("beads = 47", &format!("beads = {beads}"))
        .replace("duration = 1.2e-2", &format!("duration = {duration:e}"));
    Setup::from_toml_str(&text, "ptfe.toml").unwrap()
}

/// Noise-free displacements of every bead at the paper's frame rate (row-major).
fn noise_free(setup: &Setup) -> (Vec<f64>, Vec<f64>) {
    assert!(setup.n_beads() > 1);
    let chain = beadfit::chain::Chain::from_setup(setup).unwrap();
    let settings = beadfit::simulate::SimulationSettings {
        output_interval: 9e-6,
        ..setup.spec().simulation
    };
    let tr = simulate(&chain, &settings).unwrap();
    (tr.time.clone(), tr.displacement.clone())
}

/// Traces with white noise of sd `sd` on every position, measured from the first frame
/// (eq. 1), as a camera gives them.
fn noisy(time: &[f64], u: &[f64], sd: f64, seed: u64) -> Traces {
    let n = u.len() / time.len();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let d = Normal::new(0.0, sd).unwrap();
    let e: Vec<f64> = (0..u.len()).map(|_| d.sample(&mut rng)).collect();
    let mut text = String::from("time_s");
    for b in 1..=n {
        text.push_str(&format!(",bead_{b}"));
    }
    text.push('\n');
    for (j, t) in time.iter().enumerate() {
        text.push_str(&format!("{t:e}"));
        for b in 0..n {
            let x = u[j * n + b] + e[j * n + b] - e[b];
            text.push_str(&format!(",{x:e}"));
        }
        text.push('\n');
    }
    parse_traces(text.as_bytes(), Path::new("traces.csv"), n).unwrap()
}

/// Over 60 noise realizations, the correlation of neighbouring peak forces' errors (in
/// units of their sigmas, against the noise-free traces through the same operator) is
/// clearly negative, and the bootstrap's mean estimate matches it; likewise a contact's
/// arrival with its own peak force.
#[test]
fn bootstrap_correlations_match_the_errors_over_noise_realizations() {
    let s = setup();
    let (time, u) = noise_free(&s);
    let sd = 2e-7;
    let settings = ReduceSettings {
        kinds: vec![ObservationKind::ArrivalTime, ObservationKind::PeakForce],
        bootstrap: Some(100),
        noise: Some(sd),
        ..ReduceSettings::default()
    };
    let exact = reduce(
        &noisy(&time, &u, 0.0, 0),
        &s,
        &ReduceSettings {
            bootstrap: Some(0),
            bias_correction: false,
            correlations: false,
            ..settings.clone()
        },
    )
    .unwrap()
    .observations;
    // Pairs (errors, bootstrap rho) per relation: neighbouring forces, own arrival-force.
    let mut errors: [Vec<(f64, f64)>; 2] = [Vec::new(), Vec::new()];
    let mut boot: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    for seed in 1..=60 {
        let obs = reduce(&noisy(&time, &u, sd, seed), &s, &settings)
            .unwrap()
            .observations;
        let z = |kind, k| -> Option<f64> {
            let o = obs.get(kind, k)?;
            Some((o.value - exact.get(kind, k)?.value) / o.sigma)
        };
        let row = |kind, k| {
            obs.iter()
                .position(|o| o.kind == kind && o.index == k)
                .unwrap()
        };
        let rho = |a: usize, b: usize| {
            let (a, b) = (a.min(b), a.max(b));
            obs.correlations()
                .iter()
                .find(|c| c.a == a && c.b == b)
                .map_or(0.0, |c| c.rho)
        };
        for k in 2..N - 2 {
            let (f, t) = (ObservationKind::PeakForce, ObservationKind::ArrivalTime);
            if let (Some(x), Some(y)) = (z(f, k), z(f, k + 1)) {
                errors[0].push((x, y));
                boot[0].push(rho(row(f, k), row(f, k + 1)));
            }
            if let (Some(x), Some(y)) = (z(t, k), z(f, k)) {
                errors[1].push((x, y));
                boot[1].push(rho(row(t, k), row(f, k)));
            }
        }
    }
    let corr = |v: &[(f64, f64)]| {
        let n = v.len() as f64;
        let (mx, my) = v
            .iter()
            .fold((0.0, 0.0), |(a, b), (x, y)| (a + x / n, b + y / n));
        let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
        for (x, y) in v {
            sxx += (x - mx).powi(2);
            syy += (y - my).powi(2);
            sxy += (x - mx) * (y - my);
        }
        sxy / (sxx * syy).sqrt()
    };
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (empirical, estimated) = (corr(&errors[0]), mean(&boot[0]));
    println!("neighbouring forces: errors {empirical:.3}, bootstrap {estimated:.3}");
    // About 480 pairs: the empirical correlation's standard error is about 0.045.
    assert!(empirical < -0.15, "{empirical}");
    assert!(
        (empirical - estimated).abs() < 0.15,
        "{empirical} vs {estimated}"
    );
    let (empirical, estimated) = (corr(&errors[1]), mean(&boot[1]));
    println!("arrival and own force: errors {empirical:.3}, bootstrap {estimated:.3}");
    assert!(
        (empirical - estimated).abs() < 0.15,
        "{empirical} vs {estimated}"
    );
}

fn study_case(
    dir: &Path,
    extra: &str,
) -> Result<Study, Box<beadfit::calibrate::study::StudyError>> {
    let s = setup();
    std::fs::write(dir.join("setup.toml"), s.to_toml_string()).unwrap();
    let obs = common::virtual_observations(&s, &[2, 3, 4, 5, 6], &[]);
    // Perturbed values, so that the chi-square is not 0.
    let values: Vec<f64> = obs
        .iter()
        .enumerate()
        .map(|(i, o)| o.value + o.sigma * if i % 2 == 0 { 0.8 } else { -0.5 })
        .collect();
    let obs = obs.with_values(&values).unwrap();
    let list: Vec<Correlation> = (0..obs.len() - 2)
        .map(|a| Correlation {
            a,
            b: a + 2,
            rho: -0.35,
        })
        .chain((0..obs.len() / 2).map(|c| Correlation {
            a: 2 * c,
            b: 2 * c + 1,
            rho: 0.1,
        }))
        .collect();
    let obs = obs.with_correlations(list).unwrap();
    write_observations_with_correlations(&dir.join("observations.csv"), &obs).unwrap();
    std::fs::write(
        dir.join("study.toml"),
        format!(
            "name = \"c\"\nsetup = \"setup.toml\"\nobservations = \"observations.csv\"\n{extra}\n\
             [[parameter]]\ntarget = \"material.ptfe.youngs_modulus\"\nbounds = [1.0e8, 1.0e10]\n\
             prior = {{ distribution = \"uniform\" }}\n\
             [fit]\nstarts = 1\n"
        ),
    )
    .unwrap();
    Study::from_path(dir.join("study.toml")).map_err(Box::new)
}

fn quadratic_form(obs: &Observations, z: &[f64]) -> f64 {
    let n = z.len();
    let mut r = nalgebra::DMatrix::<f64>::identity(n, n);
    for c in obs.correlations() {
        r[(c.a, c.b)] = c.rho;
        r[(c.b, c.a)] = c.rho;
    }
    let z = nalgebra::DVector::from_column_slice(z);
    (z.transpose() * r.try_inverse().unwrap() * &z)[(0, 0)]
}

#[test]
fn a_study_reads_the_companion_file_by_default_and_its_chi_square_is_whitened() {
    let dir = tempfile::tempdir().unwrap();
    let study = study_case(dir.path(), "").unwrap();
    assert_eq!(
        study.correlations_file.as_deref(),
        Some(dir.path().join("observations.correlations.csv").as_path())
    );
    assert!(!study.observations.correlations().is_empty());
    let report = run_fit(&study).unwrap();
    let z: Vec<f64> = report.residuals.iter().map(|r| r.residual).collect();
    let plain: f64 = z.iter().map(|x| x * x).sum();
    let exact = quadratic_form(&study.observations, &z);
    assert!(
        (report.chi_square - exact).abs() < 1e-9 * exact.max(1.0),
        "{} vs {exact}",
        report.chi_square
    );
    assert!(
        (plain - exact).abs() > 1e-3 * exact,
        "the correlations matter here"
    );

    // Off: independent, and the chi-square is the plain sum.
    let off = study_case(dir.path(), "correlations = false").unwrap();
    assert!(off.correlations_file.is_none() && off.observations.correlations().is_empty());
    let report = run_fit(&off).unwrap();
    let plain: f64 = report.residuals.iter().map(|r| r.residual.powi(2)).sum();
    assert!((report.chi_square - plain).abs() < 1e-9 * plain.max(1.0));

    // A named file must exist, and the error names it.
    let e = study_case(dir.path(), "correlations = \"missing.csv\"")
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing.csv"), "{e}");
}

#[test]
fn a_student_t_likelihood_is_refused_with_correlations() {
    let dir = tempfile::tempdir().unwrap();
    let study = study_case(dir.path(), "").unwrap();
    let e = beadfit::posterior::Posterior::new(
        &study,
        beadfit::posterior::Likelihood::StudentT { nu: 4.0 },
    )
    .err()
    .expect("refused")
    .to_string();
    assert!(e.contains("correlations = false"), "{e}");
    let off = study_case(dir.path(), "correlations = false").unwrap();
    assert!(beadfit::posterior::Posterior::new(
        &off,
        beadfit::posterior::Likelihood::StudentT { nu: 4.0 }
    )
    .is_ok());
}

/// The 47-bead PTFE chain's calibration case: noise-free traces, arrivals and peak
/// forces without floors at a known noise of 0.17 um, the model's (noise-free) traces
/// and the operator's exact values on them; `bootstrap` replicas (default if `None`).
struct PtfeCase {
    s: Setup,
    time: Vec<f64>,
    u: Vec<f64>,
    sd: f64,
    settings: ReduceSettings,
    model: Traces,
    exact: Observations,
}

impl PtfeCase {
    fn new(beads: usize, bootstrap: Option<usize>) -> PtfeCase {
        let s = chain_setup(beads, 9e-3);
        let (time, u) = noise_free(&s);
        let sd = 1.7e-7;
        let defaults = ReduceSettings::default();
        let settings = ReduceSettings {
            kinds: vec![ObservationKind::ArrivalTime, ObservationKind::PeakForce],
            bootstrap: bootstrap.or(defaults.bootstrap),
            noise: Some(sd),
            arrival_floor_s: 0.0,
            force_floor_rel: 0.0,
            ..defaults
        };
        let model = noisy(&time, &u, 0.0, 0);
        let exact = reduce(
            &model,
            &s,
            &ReduceSettings {
                bootstrap: Some(0),
                bias_correction: false,
                ..settings.clone()
            },
        )
        .unwrap()
        .observations;
        PtfeCase {
            s,
            time,
            u,
            sd,
            settings,
            model,
            exact,
        }
    }
}

/// Mean and sd of `(value - exact) / sigma` of one kind over contacts 2..N-1.
fn z_stats(z: &[f64]) -> (f64, f64) {
    let n = z.len() as f64;
    let m = z.iter().sum::<f64>() / n;
    (
        m,
        (z.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n).sqrt(),
    )
}

/// On white noise, the FWHM arrival of the long, shallow PTFE pulses far down the chain
/// is biased late by the noise in a way the data's own bootstrap does not correct (its
/// replicas carry twice the noise variance, and the bias is not monotone in the noise).
/// Calibrated on the noise-free model traces (here the truth), the observations are
/// unbiased and their sigmas (without floors) match their scatter.
#[test]
fn calibration_on_the_model_removes_the_noise_bias_and_matches_the_scatter() {
    const BEADS: usize = 47;
    let PtfeCase {
        s,
        time,
        u,
        sd,
        settings,
        model,
        exact,
    } = PtfeCase::new(BEADS, Some(100));
    let kinds = [ObservationKind::ArrivalTime, ObservationKind::PeakForce];
    let mut z_data: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    let mut z_model: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    for seed in 100..120 {
        let data = noisy(&time, &u, sd, seed);
        let plain = reduce(&data, &s, &settings).unwrap().observations;
        let at = beadfit::reduce::reduce_at_model(&data, &model, &s, &settings)
            .unwrap()
            .observations;
        for (i, &kind) in kinds.iter().enumerate() {
            for k in 20..BEADS {
                let Some(e) = exact.get(kind, k) else {
                    continue;
                };
                if let Some(o) = plain.get(kind, k) {
                    z_data[i].push((o.value - e.value) / o.sigma);
                }
                if let Some(o) = at.get(kind, k) {
                    z_model[i].push((o.value - e.value) / o.sigma);
                }
            }
        }
    }
    for (i, kind) in kinds.iter().enumerate() {
        let (md, sdd) = z_stats(&z_data[i]);
        let (mm, sdm) = z_stats(&z_model[i]);
        println!(
            "{kind}: data's bootstrap mean z {md:+.3} sd {sdd:.3}; on the model {mm:+.3} sd {sdm:.3} ({} values)",
            z_model[i].len()
        );
        // About 540 values: the mean's standard error is about 0.045.
        assert!(mm.abs() < 0.15, "{kind}: mean z {mm}");
        assert!((0.85..=1.15).contains(&sdm), "{kind}: sd of z {sdm}");
    }
}

/// The likelihood inverts the correlation matrix estimated from the replicas, so its
/// sampling error shows as an excess whitened chi-square at the truth (strongly
/// anticorrelated neighbouring forces leave smooth sums of them nearly singular). With
/// the default replica count, over 20 realizations of white noise on the 47-bead PTFE
/// chain calibrated on the truth, the whitened chi-square of the observations against
/// the operator on the noise-free traces has its expected mean: reduced 1 within 0.1
/// (the mean of 20 has a standard error of about 0.033). A statistical check of some
/// two minutes on 2 cores, so not in the default run:
/// `cargo test --release --test likelihood_calibration -- --ignored whitened --nocapture`.
#[test]
#[ignore = "statistical check, about 2 minutes: run with --ignored"]
fn the_whitened_chi_square_at_the_truth_has_its_expected_mean_with_the_default_replicas() {
    let PtfeCase {
        s,
        time,
        u,
        sd,
        settings,
        model,
        exact,
    } = PtfeCase::new(47, None);
    let mut reduced = Vec::new();
    for seed in 200..220 {
        let data = noisy(&time, &u, sd, seed);
        let at = beadfit::reduce::reduce_at_model(&data, &model, &s, &settings)
            .unwrap()
            .observations;
        let z: Vec<f64> = at
            .iter()
            .map(|o| (o.value - exact.get(o.kind, o.index).unwrap().value) / o.sigma)
            .collect();
        assert!(!at.correlations().is_empty());
        reduced.push(quadratic_form(&at, &z) / z.len() as f64);
    }
    let mean = reduced.iter().sum::<f64>() / reduced.len() as f64;
    println!("mean reduced whitened chi-square at the truth: {mean:.3}");
    assert!(
        (0.9..=1.1).contains(&mean),
        "mean reduced chi-square {mean}"
    );
}

/// Calibrated on a model, each bead's noise comes from the second differences of the
/// data minus the model, which the motion's curvature does not reach: on a steel chain,
/// whose pulses are a few frames wide, the data's own second differences overestimate
/// it, and the residuals' give the true sd (mean over the beads within 4 %: each bead's
/// robust estimate from about 220 samples has a relative sd near 6 %, their mean over
/// 24 beads about 1.3 %).
#[test]
fn calibrated_on_the_model_the_noise_is_measured_on_the_residuals() {
    let text = common::reference_text("steel_chain").replace("beads = 47", "beads = 24");
    let s = Setup::from_toml_str(&text, "steel.toml").unwrap();
    let (time, u) = noise_free(&s);
    let sd = 1.7e-7;
    let settings = ReduceSettings {
        kinds: vec![ObservationKind::ArrivalTime, ObservationKind::PeakForce],
        bootstrap: Some(10),
        ..ReduceSettings::default()
    };
    let model = noisy(&time, &u, 0.0, 0);
    let data = noisy(&time, &u, sd, 7);
    let mean_sd = |noise: &[(usize, f64)]| {
        noise.iter().map(|(_, s)| s).sum::<f64>() / noise.len() as f64 / sd
    };
    let plain = mean_sd(&reduce(&data, &s, &settings).unwrap().noise);
    let at = mean_sd(
        &beadfit::reduce::reduce_at_model(&data, &model, &s, &settings)
            .unwrap()
            .noise,
    );
    println!("noise / truth: from the data {plain:.3}, from data - model {at:.3}");
    assert!((at - 1.0).abs() < 0.04, "from data - model: {at}");
    assert!(plain > at, "from the data {plain}, from data - model {at}");
}

/// Calibrated on a model, an observation the data do not show stably is left out, as it
/// is without a model. The model's replicas perturb the model's traces and cannot see
/// that the data's detection is a matter of noise: a bump on bead 4 before the pulse
/// reaches it, near the detection threshold, is taken for contact 4's incident pulse in
/// the data or in some of the data's replicas, while the model shows only the real pulse
/// (a virtual experiment's second pass once fitted such a "pulse" of 0.21 +- 0.12 N
/// against a model's 6 N, chi-square 17,682 for 40 dof). Over bump heights from the
/// marginal to the plain: wherever the data's own bootstrap finds contact 4 unstable,
/// the calibrated pass leaves it out too; a bump the noise cannot move is kept (the
/// data then show a pulse the model lacks, which is the fit's business, not the
/// operator's).
#[test]
fn calibrated_on_the_model_a_detection_the_data_do_not_show_stably_is_left_out() {
    let s = setup();
    let (time, u) = noise_free(&s);
    let sd = 1.7e-7;
    let settings = ReduceSettings {
        kinds: vec![ObservationKind::ArrivalTime, ObservationKind::PeakForce],
        bootstrap: Some(200),
        noise: Some(sd),
        ..ReduceSettings::default()
    };
    let model = noisy(&time, &u, 0.0, 0);
    let exact = reduce(&model, &s, &settings).unwrap().observations;
    // Contact 4: further down the 1.5 ms record, a pulse's doubled window ends after the
    // record or the wall's reflection overtakes it, and the reduction leaves it out.
    let contact = 4;
    let arrival = exact
        .get(ObservationKind::ArrivalTime, contact)
        .expect("the model's pulse at contact 4")
        .value;
    // The bump: a Gaussian of 3 samples' sd on bead 4, centred well before the pulse.
    let dt = time[1] - time[0];
    let centre = 0.4 * arrival;
    let delta_sd = 2f64.sqrt() * sd;
    let (mut unstable_in_data, mut kept_when_stable) = (0, 0);
    for height in [12.0, 14.0, 16.0, 18.0, 20.0, 22.0, 25.0, 30.0] {
        let mut bumped = u.clone();
        for (j, t) in time.iter().enumerate() {
            let z = (t - centre) / (3.0 * dt);
            bumped[j * N + contact - 1] += height * delta_sd * (-0.5 * z * z).exp();
        }
        let data = noisy(&time, &bumped, 0.0, 0);
        let plain = reduce(&data, &s, &settings).unwrap();
        let at = beadfit::reduce::reduce_at_model(&data, &model, &s, &settings).unwrap();
        let fraction = |r: &beadfit::reduce::Reduced| {
            r.unstable
                .iter()
                .find(|u| u.kind == ObservationKind::ArrivalTime && u.index == contact)
                .map(|u| u.fraction)
        };
        let found = |r: &beadfit::reduce::Reduced| {
            r.observations
                .get(ObservationKind::ArrivalTime, contact)
                .map(|o| o.value)
        };
        println!(
            "bump {height} sd: data's bootstrap {:?} (unstable {:?}), on the model {:?} (unstable {:?}); model's arrival {arrival:.4e}",
            found(&plain),
            fraction(&plain),
            found(&at),
            fraction(&at)
        );
        if fraction(&plain).is_some_and(|f| f > 0.2) {
            unstable_in_data += 1;
            assert!(
                found(&at).is_none(),
                "bump {height} sd: kept on the model at {:?} though the data's bootstrap finds it unstable",
                found(&at)
            );
        }
        if let Some(t) = found(&plain) {
            if (t - centre).abs() < 10.0 * dt {
                // The data's bootstrap keeps the bump: so does the calibrated pass.
                kept_when_stable += 1;
                let t_at = found(&at).expect("a stable detection kept on the model");
                assert!((t_at - centre).abs() < 10.0 * dt, "{t_at} vs {centre}");
            }
        }
    }
    assert!(unstable_in_data >= 1, "no bump height was marginal");
    assert!(kept_when_stable >= 1, "no bump height was stable");
}
