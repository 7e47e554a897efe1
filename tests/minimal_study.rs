//! A minimal study (parameters and priors only, library defaults) from a start 50 % off
//! in E and 3x off in alpha lands within 3 sd of the truth on 10 of 10 virtual
//! experiments of a material not in data/: polycarbonate beads (E 2.4 GPa), filmed by
//! the virtual camera, reduced by `observe`'s operator with its bootstrap sigmas.

use beadfit::calibrate::fit::run_fit;
use beadfit::calibrate::study::Study;
use beadfit::dataset::write_observations;
use beadfit::setup::Setup;
use beadfit::synth::{synthesize, SynthSettings};

const E_TRUE: f64 = 2.4e9;
const ALPHA_TRUE: f64 = 0.12;

fn setup_text() -> String {
    format!(
        r#"
name = "polycarbonate20"
[[material]]
name = "polycarbonate"
density = 1200.0
youngs_modulus = {E_TRUE}
poisson_ratio = 0.37
[[material]]
name = "steel"
density = 7780.0
youngs_modulus = 210e9
poisson_ratio = 0.28
[[damping]]
pair = ["polycarbonate", "polycarbonate"]
alpha = {ALPHA_TRUE}
[[damping]]
pair = ["polycarbonate", "steel"]
alpha = 0.1
[chain]
beads = 20
radius = 9.525e-3
material = "polycarbonate"
[striker]
velocity = 1.3
[wall]
material = "steel"
[simulation]
duration = 2.5e-3
output_interval = 5.0e-6
rtol = 1e-8
atol = 1e-8
"#
    )
}

/// Parameters and priors only; the start is 50 % above the true E and 3x the true alpha.
const STUDY: &str = r#"
name = "polycarbonate"
setup = "setup.toml"
observations = "observations.csv"
[[parameter]]
target = "material.polycarbonate.youngs_modulus"
bounds = [3.0e8, 3.0e10]
start = 3.6e9
prior = { distribution = "lognormal", median = 3.6e9, sigma = 1.0 }
[[parameter]]
target = "damping.polycarbonate.polycarbonate.alpha"
bounds = [0.0, 1.0]
start = 0.36
prior = { distribution = "uniform" }
[[parameter]]
target = "striker.velocity"
prior = { distribution = "normal", mean = 1.3, sd = 0.1 }
"#;

#[test]
fn a_minimal_study_lands_within_3_sd_on_10_of_10_virtual_experiments() {
    let nominal = Setup::from_toml_str(&setup_text(), "polycarbonate20.toml").unwrap();
    let mut report = Vec::new();
    for seed in 501..511u64 {
        let data = synthesize(
            &nominal,
            &SynthSettings {
                seed,
                ..SynthSettings::default()
            },
        )
        .unwrap();
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("setup.toml"), setup_text()).unwrap();
        write_observations(&dir.path().join("observations.csv"), &data.observations).unwrap();
        std::fs::write(dir.path().join("study.toml"), STUDY).unwrap();
        let study = Study::from_path(dir.path().join("study.toml")).unwrap();
        let fit = run_fit(&study).unwrap();
        let z = |target: &str, truth: f64| {
            let p = fit.parameters.iter().find(|p| p.target == target).unwrap();
            (p.estimate - truth) / p.sd
        };
        let ze = z("material.polycarbonate.youngs_modulus", E_TRUE);
        let za = z("damping.polycarbonate.polycarbonate.alpha", ALPHA_TRUE);
        let zv = z("striker.velocity", data.truth.striker_velocity);
        report.push(format!(
            "seed {seed}: z E {ze:+.2}, alpha {za:+.2}, striker {zv:+.2}, reduced chi-square {:.2}",
            fit.reduced_chi_square
        ));
        assert!(
            ze.abs() < 3.0 && za.abs() < 3.0,
            "seed {seed}: E z {ze}, alpha z {za}\n{}",
            report.join("\n")
        );
    }
    println!("{}", report.join("\n"));
}
