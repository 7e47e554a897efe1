//! Calibration acceptance on noise-free virtual experiments (issue: calibration).

mod common;
use common::{fast, reference_text, virtual_observations, write_case};

use beadfit::calibrate::fit::run_fit;
use beadfit::calibrate::study::Study;
use beadfit::dataset::{write_observations, Observation, Observations};
use beadfit::setup::Setup;

#[test]
fn ptfe_modulus_and_alpha_recovered_from_a_start_2x_off() {
    let dir = tempfile::tempdir().unwrap();
    let contacts: Vec<usize> = (2..=40).step_by(2).collect();
    let params = r#"
[[parameter]]
target = "material.ptfe.youngs_modulus"
bounds = [1.0e8, 1.0e10]
start = 1.7128e9
prior = { distribution = "uniform" }
[[parameter]]
target = "damping.ptfe.ptfe.alpha"
bounds = [0.0, 1.0]
start = 0.15
prior = { distribution = "uniform" }
"#;
    let study = write_case(
        dir.path(),
        &fast(&reference_text("ptfe_chain")),
        &contacts,
        &[2, 3],
        params,
        // The LM from the given start alone (the default adds 7 prior draws).
        "[fit]\nstarts = 1",
    );
    let report = run_fit(&study).unwrap();
    println!(
        "{}",
        serde_json::to_string_pretty(&report.parameters).unwrap()
    );
    println!(
        "evaluations {} status {} chi2 {} params {:?}",
        report.forward_evaluations,
        report.status,
        report.chi_square,
        report
            .parameters
            .iter()
            .map(|p| p.estimate)
            .collect::<Vec<_>>()
    );
    let e = &report.parameters[0];
    let a = &report.parameters[1];
    assert!(
        ((e.estimate - 856.4e6) / 856.4e6).abs() < 1e-3,
        "E = {}",
        e.estimate
    );
    assert!(
        ((a.estimate - 0.30) / 0.30).abs() < 1e-3,
        "alpha = {}",
        a.estimate
    );
    assert!(
        report.forward_evaluations <= 300,
        "{} evaluations",
        report.forward_evaluations
    );
    assert!(report.chi_square < 1e-4, "chi-square {}", report.chi_square);
}

#[test]
fn steel_modulus_and_alpha_recovered_from_a_start_2x_off() {
    let dir = tempfile::tempdir().unwrap();
    let contacts: Vec<usize> = (2..=46).step_by(2).collect();
    let params = r#"
[[parameter]]
target = "material.chrome_steel.youngs_modulus"
bounds = [5.0e10, 1.0e12]
start = 4.2e11
prior = { distribution = "uniform" }
[[parameter]]
target = "damping.chrome_steel.chrome_steel.alpha"
bounds = [0.0, 0.5]
start = 0.02
prior = { distribution = "uniform" }
"#;
    let study = write_case(
        dir.path(),
        &fast(&reference_text("steel_chain")),
        &contacts,
        &[2, 3],
        params,
        // The LM from the given start alone (the default adds 7 prior draws).
        "[fit]\nstarts = 1",
    );
    let report = run_fit(&study).unwrap();
    println!(
        "evaluations {} status {} chi2 {} params {:?}",
        report.forward_evaluations,
        report.status,
        report.chi_square,
        report
            .parameters
            .iter()
            .map(|p| p.estimate)
            .collect::<Vec<_>>()
    );
    let e = &report.parameters[0];
    let a = &report.parameters[1];
    assert!(
        ((e.estimate - 210e9) / 210e9).abs() < 1e-3,
        "E = {}",
        e.estimate
    );
    assert!(
        ((a.estimate - 0.01) / 0.01).abs() < 1e-3,
        "alpha = {}",
        a.estimate
    );
    assert!(
        report.forward_evaluations <= 300,
        "{} evaluations",
        report.forward_evaluations
    );
}

#[test]
fn impurity_modulus_and_interface_alpha_recovered_from_a_start_2x_off() {
    let dir = tempfile::tempdir().unwrap();
    let contacts: Vec<usize> = (2..=46).step_by(2).collect();
    let params = r#"
[[parameter]]
target = "material.ptfe.youngs_modulus"
bounds = [1.0e8, 1.0e10]
start = 1.7128e9
prior = { distribution = "uniform" }
[[parameter]]
target = "damping.chrome_steel.ptfe.alpha"
bounds = [0.0, 1.0]
start = 0.236
prior = { distribution = "uniform" }
"#;
    let study = write_case(
        dir.path(),
        &fast(&reference_text("steel_ptfe_impurity")),
        &contacts,
        &[22],
        params,
        // The LM from the given start alone (the default adds 7 prior draws).
        "[fit]\nstarts = 1",
    );
    let report = run_fit(&study).unwrap();
    println!(
        "evaluations {} status {} chi2 {} params {:?}",
        report.forward_evaluations,
        report.status,
        report.chi_square,
        report
            .parameters
            .iter()
            .map(|p| p.estimate)
            .collect::<Vec<_>>()
    );
    let e = &report.parameters[0];
    let a = &report.parameters[1];
    assert!(
        ((e.estimate - 856.4e6) / 856.4e6).abs() < 1e-3,
        "E = {}",
        e.estimate
    );
    assert!(
        ((a.estimate - 0.118) / 0.118).abs() < 1e-3,
        "alpha = {}",
        a.estimate
    );
    assert!(
        report.forward_evaluations <= 300,
        "{} evaluations",
        report.forward_evaluations
    );
}

#[test]
fn sequential_mode_agrees_with_joint_on_ptfe() {
    let dir = tempfile::tempdir().unwrap();
    let contacts: Vec<usize> = (2..=40).step_by(2).collect();
    let params = r#"
[[parameter]]
target = "material.ptfe.youngs_modulus"
bounds = [1.0e8, 1.0e10]
start = 1.2e9
prior = { distribution = "uniform" }
[[parameter]]
target = "damping.ptfe.ptfe.alpha"
bounds = [0.0, 1.0]
start = 0.2
prior = { distribution = "uniform" }
"#;
    let joint = run_fit(&write_case(
        dir.path(),
        &fast(&reference_text("ptfe_chain")),
        &contacts,
        &[2],
        params,
        // The LM from the given start alone (the default adds 7 prior draws).
        "[fit]\nstarts = 1",
    ))
    .unwrap();
    let seq = run_fit(&write_case(
        dir.path(),
        &fast(&reference_text("ptfe_chain")),
        &contacts,
        &[2],
        params,
        "[fit]\nmode = \"sequential\"\nstarts = 1",
    ))
    .unwrap();
    for (j, s) in joint.parameters.iter().zip(&seq.parameters) {
        println!(
            "{}: joint {} +- {}, sequential {} +- {}",
            j.target, j.estimate, j.sd, s.estimate, s.sd
        );
        assert!(
            s.estimate >= j.ci95[0] && s.estimate <= j.ci95[1],
            "{} outside joint interval",
            s.target
        );
        assert!(
            j.estimate >= s.ci95[0] && j.estimate <= s.ci95[1],
            "{} outside sequential interval",
            j.target
        );
    }
}

#[test]
fn noisy_ptfe_intervals_cover_the_truth_and_chi_square_is_near_one() {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let dir = tempfile::tempdir().unwrap();
    let setup_text = fast(&reference_text("ptfe_chain"));
    std::fs::write(dir.path().join("setup.toml"), &setup_text).unwrap();
    let setup = Setup::from_path(dir.path().join("setup.toml")).unwrap();
    let contacts: Vec<usize> = (2..=40).step_by(2).collect();
    let clean = virtual_observations(&setup, &contacts, &[2, 3]);
    let params = r#"
[[parameter]]
target = "material.ptfe.youngs_modulus"
bounds = [1.0e8, 1.0e10]
start = 1.0e9
prior = { distribution = "uniform" }
[[parameter]]
target = "damping.ptfe.ptfe.alpha"
bounds = [0.0, 1.0]
start = 0.25
prior = { distribution = "uniform" }
"#;
    let seeds = 20;
    let (mut cover_e, mut cover_a, mut chi_sum) = (0, 0, 0.0);
    for seed in 0..seeds {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1000 + seed);
        let noisy: Vec<Observation> = clean
            .iter()
            .map(|o| Observation {
                value: o.value + Normal::new(0.0, o.sigma).unwrap().sample(&mut rng),
                ..*o
            })
            .collect();
        write_observations(
            &dir.path().join("observations.csv"),
            &Observations::new(noisy, 47).unwrap(),
        )
        .unwrap();
        std::fs::write(
            dir.path().join("study.toml"),
            format!("name = \"noisy\"\nsetup = \"setup.toml\"\nobservations = \"observations.csv\"\n{params}"),
        )
        .unwrap();
        let report = run_fit(&Study::from_path(dir.path().join("study.toml")).unwrap()).unwrap();
        let (e, a) = (&report.parameters[0], &report.parameters[1]);
        cover_e += (e.ci95[0] <= 856.4e6 && 856.4e6 <= e.ci95[1]) as usize;
        cover_a += (a.ci95[0] <= 0.30 && 0.30 <= a.ci95[1]) as usize;
        chi_sum += report.reduced_chi_square;
    }
    let mean_chi = chi_sum / seeds as f64;
    println!("coverage E {cover_e}/{seeds}, alpha {cover_a}/{seeds}, mean reduced chi-square {mean_chi:.3}");
    assert!(
        cover_e >= 17 && cover_a >= 17,
        "coverage E {cover_e}, alpha {cover_a}"
    );
    // 80 observations - 2 parameters: the mean of 20 reduced chi-squares has sd ~0.036.
    assert!(
        (mean_chi - 1.0).abs() < 0.15,
        "mean reduced chi-square {mean_chi}"
    );
}

#[test]
fn the_fit_is_bit_identical_at_one_and_two_threads() {
    let dir = tempfile::tempdir().unwrap();
    let contacts: Vec<usize> = (2..=40).step_by(4).collect();
    let params = r#"
[[parameter]]
target = "material.ptfe.youngs_modulus"
bounds = [1.0e8, 1.0e10]
start = 1.2e9
prior = { distribution = "uniform" }
[[parameter]]
target = "damping.ptfe.ptfe.alpha"
bounds = [0.0, 1.0]
start = 0.2
prior = { distribution = "uniform" }
[[parameter]]
target = "striker.velocity"
prior = { distribution = "normal", mean = 1.29, sd = 0.11 }
"#;
    let study = write_case(
        dir.path(),
        &fast(&reference_text("ptfe_chain")),
        &contacts,
        &[2],
        params,
        "[fit]\nstarts = 3",
    );
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| run_fit(&study).unwrap())
    };
    let (a, b) = (run(1), run(2));
    for (p, q) in a.parameters.iter().zip(&b.parameters) {
        assert_eq!(p.estimate.to_bits(), q.estimate.to_bits(), "{}", p.target);
        assert_eq!(p.sd.to_bits(), q.sd.to_bits(), "{}", p.target);
    }
    assert_eq!(a.forward_evaluations, b.forward_evaluations);
    assert_eq!(a.chi_square.to_bits(), b.chi_square.to_bits());
}
