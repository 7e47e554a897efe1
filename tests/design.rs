//! `beadfit design`: planning which recordings to make ([`beadfit::planning`]).

use beadfit::planning::{run_design, Design};
use std::path::Path;

mod common;

const PARAMETERS: &str = r#"
[[parameter]]
target = "material.polymer.youngs_modulus"
bounds = [1.0e8, 1.0e10]
prior = { distribution = "lognormal", median = 2.0e9, sigma = 1.0 }
design_prior = { distribution = "lognormal", median = 2.0e9, sigma = 0.05 }
[[parameter]]
target = "damping.polymer.polymer.alpha"
bounds = [0.0, 1.0]
prior = { distribution = "uniform" }
design_prior = { distribution = "normal", mean = 0.25, sd = 0.02 }
"#;

fn write(dir: &Path, rest: &str) -> std::path::PathBuf {
    std::fs::write(dir.join("setup.toml"), common::polymer12_text()).unwrap();
    let path = dir.join("design.toml");
    std::fs::write(
        &path,
        format!("name = \"polymer12_design\"\nsetup = \"setup.toml\"\n{rest}"),
    )
    .unwrap();
    path
}

#[test]
fn a_design_chooses_a_plan_that_beats_spread_and_random_plans_and_keeps_its_constraints() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(
        dir.path(),
        &format!(
            "{PARAMETERS}[candidates]\nspeeds = [1.0, 1.5]\n[plan]\nbudget = 8\ncriterion = \"damping.polymer.polymer.alpha\"\ndraws = 4\nexperiments = 100\nrandom_plans = 4\n"
        ),
    );
    let design = Design::from_path(&path).unwrap();
    let out = dir.path().join("out");
    let r = run_design(&design, &out).unwrap();
    for f in [
        "design.json",
        "plan.csv",
        "plan_unconstrained.csv",
        "report.md",
        "pilot/observations.csv",
        "sd_vs_strikes_damping_polymer_polymer_alpha.svg",
        "information_along_chain_material_polymer_youngs_modulus.svg",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    // The constraints: two speeds with two recordings each, every third of the chain.
    let c = &r.chosen;
    assert_eq!(c.strikes, 8);
    assert_eq!(c.speeds_used, 2);
    for v in [1.0, 1.5] {
        let n: usize = c
            .recordings
            .iter()
            .filter(|x| x.speed == v)
            .map(|x| x.strikes)
            .sum();
        assert!(n >= 2, "{v} m/s: {n}");
    }
    for s in 0..3 {
        assert!(
            c.recordings.iter().any(|x| (x.interface - 1) * 3 / 11 == s),
            "section {s}: {:?}",
            c.recordings
        );
    }
    // For its criterion, the chosen plan beats the spread plan and the random plans'
    // median at every size, and the constraints cost it no more than a quarter.
    let alpha = 1;
    for p in &r.curve {
        if let Some(every) = &p.every_interface {
            assert!(p.chosen[alpha] < every[alpha], "{} strikes", p.strikes);
        }
        assert!(
            p.chosen[alpha] < p.random[alpha][0],
            "{} strikes",
            p.strikes
        );
    }
    let free = &r.unconstrained.parameters[alpha];
    assert!(c.parameters[alpha].expected_sd < 1.25 * free.expected_sd);
    assert!(free.expected_sd <= c.parameters[alpha].expected_sd * 1.02);
    // The simulated means scatter by the expected posterior sd (100 experiments: the
    // scatter's standard error is about 7 %).
    for q in &c.parameters {
        assert!(
            (q.scatter / q.expected_sd - 1.0).abs() < 0.25,
            "{}: scatter {} vs expected sd {}",
            q.target,
            q.scatter,
            q.expected_sd
        );
    }
    // plan.csv is the chosen plan, strike by strike, as `synth --plan` reads it.
    let plan = beadfit::synth::read_plan(&out.join("plan.csv")).unwrap();
    assert_eq!(plan.len(), 8);
    for row in &c.recordings {
        let n = plan
            .iter()
            .filter(|p| p.interface == row.interface && p.speed == row.speed)
            .count();
        assert_eq!(n, row.strikes);
    }
    // e: Tsuji's is speed-free and depends on alpha alone, so its sd follows alpha's.
    assert!(c
        .restitution
        .iter()
        .all(|e| e.expected_sd > 0.0 && e.e > 0.0 && e.e < 1.0));
}

#[test]
fn a_design_does_not_depend_on_the_number_of_threads() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(
        dir.path(),
        &format!(
            "{PARAMETERS}[candidates]\ninterfaces = [2, 5, 8, 11]\nspeeds = [1.0, 1.5]\n[plan]\nbudget = 6\ndraws = 3\nexperiments = 40\nrandom_plans = 2\n"
        ),
    );
    let design = Design::from_path(&path).unwrap();
    let json = |threads: usize| {
        let out = dir.path().join(format!("out{threads}"));
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| run_design(&design, &out).unwrap());
        std::fs::read_to_string(out.join("design.json")).unwrap()
    };
    assert_eq!(json(1), json(3));
}

fn refused(rest: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), rest);
    let result =
        Design::from_path(&path).map(|d| run_design(&d, &dir.path().join("out")).map(|_| ()));
    let e = match result {
        Ok(Ok(())) => panic!("accepted: {rest}"),
        Ok(Err(e)) | Err(e) => e.to_string(),
    };
    assert!(
        !dir.path().join("out").exists(),
        "an output was left for {rest}"
    );
    e
}

#[test]
fn bad_design_files_are_refused_with_the_key_and_the_value() {
    let e = refused(&format!(
        "{PARAMETERS}[candidates]\ninterfaces = [3, 12]\n[plan]\nbudget = 4\n"
    ));
    assert!(
        e.contains("candidates.interfaces")
            && e.contains("12 is not an interface of the 12-bead chain"),
        "{e}"
    );
    let e = refused(&format!("{PARAMETERS}[plan]\nbudget = 0\n"));
    assert!(
        e.contains("plan.budget") && e.contains("at least one strike"),
        "{e}"
    );
    let e = refused(&format!(
        "{PARAMETERS}[candidates]\nspeeds = [1.0, 1.5]\n[plan]\nbudget = 3\n"
    ));
    assert!(
        e.contains("budget of 3 strikes") && e.contains("at least 4"),
        "{e}"
    );
    let e = refused(&format!(
        "{PARAMETERS}[plan]\nbudget = 4\ncriterion = \"alpha\"\n"
    ));
    assert!(
        e.contains("plan.criterion") && e.contains("\"alpha\""),
        "{e}"
    );
    let e = refused(&format!("{PARAMETERS}[plan]\nbudget = 4\nbudgt = 5\n"));
    assert!(e.contains("budgt"), "{e}");
    let e = refused(&format!(
        "{PARAMETERS}[strikes]\nscatter = -0.1\n[plan]\nbudget = 4\n"
    ));
    assert!(e.contains("strikes.scatter") && e.contains("-0.1"), "{e}");
    let e = refused(&format!(
        "{PARAMETERS}[strikes]\nframes = 2\n[plan]\nbudget = 4\n"
    ));
    assert!(
        e.contains("strikes.frames") && e.contains("at least 3 frames"),
        "{e}"
    );
    // A plan to evaluate must use candidates only.
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("mine.csv"),
        "interface,speed\n3,1.3\n4,2.0\n",
    )
    .unwrap();
    let path = write(
        dir.path(),
        &format!("{PARAMETERS}[plan]\nbudget = 4\nmin_speeds = 1\ndraws = 2\nexperiments = 20\nrandom_plans = 1\nevaluate = \"mine.csv\"\n"),
    );
    let d = Design::from_path(&path).unwrap();
    let e = run_design(&d, &dir.path().join("out"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("plan.evaluate")
            && e.contains("strike 2 (interface 4 at 2 m/s) is not a candidate"),
        "{e}"
    );
    assert!(!dir.path().join("out").exists());
    // Frames per recording set the record's length.
    let dir = tempfile::tempdir().unwrap();
    let path = write(
        dir.path(),
        &format!("{PARAMETERS}[strikes]\nframes = 150\n[plan]\nbudget = 4\n"),
    );
    let d = Design::from_path(&path).unwrap();
    let duration = d.setup.spec().simulation.duration;
    assert!((duration * 111_111.0 - 150.0).abs() < 1e-6, "{duration}");
}

#[test]
fn a_candidate_set_that_cannot_identify_a_parameter_is_named() {
    // The wall contact's alpha, with only the first interfaces filmed: no recording
    // sees the wall before its record ends.
    let e = refused(&format!(
        "{PARAMETERS}[[parameter]]\ntarget = \"damping.polymer.steel.alpha\"\nbounds = [0.0, 1.0]\nprior = {{ distribution = \"uniform\" }}\n[candidates]\ninterfaces = [1, 2, 3, 4]\n[plan]\nbudget = 6\nsections = 1\nmin_speeds = 1\ndraws = 2\n"
    ));
    assert!(
        e.contains("cannot identify damping.polymer.steel.alpha"),
        "{e}"
    );
}

#[test]
fn the_shipped_design_files_are_valid() {
    let root = env!("CARGO_MANIFEST_DIR");
    for name in ["ptfe_chain", "steel_chain", "ptfe_chain_at_truth"] {
        let d = Design::from_path(format!("{root}/studies/design/{name}.toml")).unwrap();
        assert_eq!(d.targets.len(), 2);
        assert_eq!(d.interfaces.len(), 46);
        assert_eq!(d.speeds.len(), 3);
        assert_eq!(d.constraints.min_speeds, 2);
    }
}
