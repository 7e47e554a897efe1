//! The real binary in a temporary directory: refusals of bad setup files, `simulate`
//! outputs and `restitution`.

use std::path::Path;
use std::process::{Command, Output};

const GOOD: &str = r#"
name = "small"
[[material]]
name = "steel"
density = 7780.0
youngs_modulus = 210e9
poisson_ratio = 0.28
[[damping]]
pair = ["steel", "steel"]
alpha = 0.01
[chain]
beads = 8
radius = 9.525e-3
material = "steel"
[striker]
velocity = 1.49
[simulation]
duration = 2.0e-4
output_interval = 1.0e-6
"#;

fn beadfit(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_beadfit"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("binary runs")
}

/// Writes `text` as setup.toml, runs `simulate`, returns (exit code, stderr).
fn simulate_text(text: &str) -> (i32, String) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("setup.toml"), text).unwrap();
    let out = beadfit(&["simulate", "setup.toml", "--out", "run"], dir.path());
    let code = out.status.code().unwrap_or(-1);
    if code != 0 {
        assert!(
            !dir.path().join("run").exists(),
            "a failed run left an output folder"
        );
    }
    (code, String::from_utf8_lossy(&out.stderr).into_owned())
}

fn assert_refused(text: &str, key: &str, value: &str) {
    let (code, err) = simulate_text(text);
    assert_eq!(
        code, 2,
        "expected refusal naming `{key}`, got exit {code}: {err}"
    );
    assert!(
        err.contains("setup.toml"),
        "message does not name the file: {err}"
    );
    assert!(err.contains(key), "message does not name `{key}`: {err}");
    assert!(
        err.contains(value),
        "message does not show the value `{value}`: {err}"
    );
}

#[test]
fn a_good_setup_simulates_and_writes_every_output() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("setup.toml"), GOOD).unwrap();
    let out = beadfit(&["simulate", "setup.toml", "--out", "run"], dir.path());
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = dir.path().join("run");
    for f in [
        "displacement.csv",
        "velocity.csv",
        "force.csv",
        "energy.csv",
        "observables.csv",
        "summary.json",
    ] {
        assert!(run.join(f).is_file(), "{f} missing");
    }
    let disp = std::fs::read_to_string(run.join("displacement.csv")).unwrap();
    let header = disp.lines().next().unwrap();
    assert_eq!(
        header,
        "time_s,bead_1,bead_2,bead_3,bead_4,bead_5,bead_6,bead_7,bead_8"
    );
    assert_eq!(disp.lines().count(), 1 + 201);
    let force = std::fs::read_to_string(run.join("force.csv")).unwrap();
    assert!(force
        .lines()
        .next()
        .unwrap()
        .ends_with("contact_7,contact_8"));
    let energy = std::fs::read_to_string(run.join("energy.csv")).unwrap();
    assert_eq!(
        energy.lines().next().unwrap(),
        "time_s,kinetic_j,potential_j,dissipated_j,balance_error_j"
    );
    let obs = std::fs::read_to_string(run.join("observables.csv")).unwrap();
    assert_eq!(
        obs.lines().next().unwrap(),
        "contact,arrival_time_s,peak_force_n"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    assert!(summary["integrator"]["rhs_evaluations"].as_u64().unwrap() > 100);
    assert_eq!(summary["max_displacement_m"].as_array().unwrap().len(), 8);
    // No temporary folder is left next to the output.
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names.len(), 2, "{names:?}");
}

#[test]
fn an_unknown_key_is_refused() {
    let (code, err) =
        simulate_text(&GOOD.replace("velocity = 1.49", "velocity = 1.49\nspeed = 2.0"));
    assert_eq!(code, 2);
    assert!(err.contains("speed") && err.contains("setup.toml"), "{err}");
}

#[test]
fn a_missing_material_is_refused() {
    assert_refused(
        &GOOD.replace(
            "material = \"steel\"\n[striker]",
            "material = \"brass\"\n[striker]",
        ),
        "chain.material",
        "brass",
    );
}

#[test]
fn a_pair_without_alpha_is_refused() {
    let ptfe = "[[material]]\nname = \"ptfe\"\ndensity = 2151.0\nyoungs_modulus = 856.4e6\npoisson_ratio = 0.46\n";
    let impurity = "[[chain.bead]]\nindex = 4\nmaterial = \"ptfe\"\n";
    let text = GOOD
        .replace("[chain]", &format!("{ptfe}[chain]"))
        .replace("[striker]", &format!("{impurity}[striker]"));
    assert_refused(&text, "damping", "ptfe");
}

#[test]
fn a_contact_law_without_its_parameter_is_refused() {
    // Kuwabara-Kono's law reads gamma: a pair with alpha only is refused, naming it.
    let kk = GOOD.replace(
        "[[damping]]",
        "[contact]\nlaw = \"kuwabara_kono\"\n[[damping]]",
    );
    assert_refused(&kk, "damping", "gamma");
    assert_refused(
        &kk.replace("alpha = 0.01", "alpha = 0.01\ngamma = -1e-6"),
        "damping[1].gamma",
        "-1e-6",
    );
    assert_refused(
        &GOOD.replace("alpha = 0.01", "gamma = 1e-6"),
        "damping",
        "alpha",
    );
    let (code, err) =
        simulate_text(&GOOD.replace("[[damping]]", "[contact]\nlaw = \"maxwell\"\n[[damping]]"));
    assert_eq!(code, 2);
    assert!(
        err.contains("maxwell") && err.contains("setup.toml"),
        "{err}"
    );
    // With gamma given, the same chain runs.
    let (code, err) = simulate_text(&kk.replace("alpha = 0.01", "gamma = 1e-6"));
    assert_eq!(code, 0, "{err}");
}

#[test]
fn the_standard_linear_solid_needs_its_ratio_and_tau() {
    let sls = GOOD.replace(
        "[[damping]]",
        "[contact]\nlaw = \"standard_linear_solid\"\n[[damping]]",
    );
    assert_refused(&sls, "damping", "tau");
    assert_refused(
        &sls.replace("alpha = 0.01", "tau = 3e-5"),
        "damping",
        "ratio",
    );
    let both = sls.replace("alpha = 0.01", "ratio = 1.0\ntau = 3e-5");
    assert_refused(
        &both.replace("tau = 3e-5", "tau = 0.0"),
        "damping[1].tau",
        "0",
    );
    assert_refused(
        &both.replace("ratio = 1.0", "ratio = -0.5"),
        "damping[1].ratio",
        "-5e-1",
    );
    // With both given, the same chain runs.
    let (code, err) = simulate_text(&both);
    assert_eq!(code, 0, "{err}");
}

#[test]
fn non_finite_values_are_refused() {
    assert_refused(
        &GOOD.replace("youngs_modulus = 210e9", "youngs_modulus = nan"),
        "material[1].youngs_modulus",
        "NaN",
    );
    assert_refused(
        &GOOD.replace("velocity = 1.49", "velocity = inf"),
        "striker.velocity",
        "inf",
    );
}

#[test]
fn non_physical_values_are_refused() {
    assert_refused(
        &GOOD.replace("youngs_modulus = 210e9", "youngs_modulus = -210e9"),
        "material[1].youngs_modulus",
        "-2.1e11",
    );
    assert_refused(
        &GOOD.replace("density = 7780.0", "density = 0.0"),
        "material[1].density",
        "0e0",
    );
    assert_refused(
        &GOOD.replace("radius = 9.525e-3", "radius = -1.0"),
        "chain.radius",
        "-1e0",
    );
    assert_refused(
        &GOOD.replace("poisson_ratio = 0.28", "poisson_ratio = 0.5"),
        "material[1].poisson_ratio",
        "5e-1",
    );
    assert_refused(
        &GOOD.replace("poisson_ratio = 0.28", "poisson_ratio = -1.2"),
        "material[1].poisson_ratio",
        "-1.2e0",
    );
}

#[test]
fn too_few_beads_are_refused() {
    assert_refused(&GOOD.replace("beads = 8", "beads = 1"), "chain.beads", "1");
}

#[test]
fn a_bead_index_out_of_range_is_refused() {
    let text = GOOD.replace(
        "[striker]",
        "[[chain.bead]]\nindex = 9\nradius = 5e-3\n[striker]",
    );
    assert_refused(&text, "chain.bead[1].index", "9");
    let text = GOOD.replace(
        "[striker]",
        "[[chain.bead]]\nindex = 0\nradius = 5e-3\n[striker]",
    );
    assert_refused(&text, "chain.bead[1].index", "0");
}

#[test]
fn a_missing_file_and_garbage_are_errors_not_panics() {
    let dir = tempfile::tempdir().unwrap();
    let out = beadfit(&["simulate", "nope.toml", "--out", "run"], dir.path());
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("nope.toml"));
    for garbage in ["\u{0}\u{1}binary", "[[[", "name = 3", "beads = \"many\""] {
        let (code, _) = simulate_text(garbage);
        assert_eq!(code, 2, "input {garbage:?}");
    }
}

#[test]
fn restitution_converts_both_ways() {
    let dir = tempfile::tempdir().unwrap();
    let out = beadfit(&["restitution", "--alpha", "0.3", "--json"], dir.path());
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let e = v["e"].as_f64().unwrap();
    assert!(e > 0.5 && e < 0.8, "e(0.3) = {e}");
    let out = beadfit(
        &["restitution", "--e", &e.to_string(), "--json"],
        dir.path(),
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!((v["alpha"].as_f64().unwrap() - 0.3).abs() < 1e-6);
    let out = beadfit(&["restitution", "--e", "1.5"], dir.path());
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("1.5"));
}

#[test]
fn sizes_a_setup_asks_for_are_refused_before_memory_is_taken() {
    // A chain of 10^8 beads aborted with an out-of-memory error while the chain was built;
    // it is refused with the estimate, as is an output of 10^9 stored values.
    let huge = GOOD.replace("beads = 8", "beads = 100000000");
    assert_refused(&huge, "chain.beads", "100000000");
    let (_, err) = simulate_text(&huge);
    assert!(err.contains("44.000 GB"), "no estimate in: {err}");
    let long = GOOD
        .replace("beads = 8", "beads = 10000")
        .replace("duration = 2.0e-4", "duration = 0.1");
    assert_refused(&long, "simulation.output_interval", "1e-6");
    let (_, err) = simulate_text(&long);
    assert!(
        err.contains("100001 output samples") && err.contains("GB"),
        "no estimate in: {err}"
    );
}

#[test]
fn a_virtual_experiment_whose_frames_exceed_the_memory_bound_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let text = GOOD
        .replace("beads = 8", "beads = 30")
        .replace("duration = 2.0e-4", "duration = 0.2");
    std::fs::write(dir.path().join("setup.toml"), text).unwrap();
    let out = beadfit(
        &["synth", "setup.toml", "--out", "data", "--frames"],
        dir.path(),
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    for part in ["setup.toml", "simulation.duration", "2e-1", "GB"] {
        assert!(err.contains(part), "`{part}` missing in: {err}");
    }
    assert!(!dir.path().join("data").exists());
}

#[test]
fn a_sampler_run_whose_draws_exceed_the_memory_bound_is_refused_before_the_fit() {
    let root = env!("CARGO_MANIFEST_DIR");
    let study = std::fs::read_to_string(format!("{root}/studies/ptfe_chain.toml"))
        .unwrap()
        .replace("../data", &format!("{root}/data"))
        .replace("\nsteps = 1200", "\nsteps = 100000000");
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("study.toml"), study).unwrap();
    let start = std::time::Instant::now();
    let out = beadfit(&["sample", "study.toml", "--out", "run"], dir.path());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    for part in [
        "study.toml",
        "walkers = 16",
        "steps = 100000000",
        "307.200 GB",
    ] {
        assert!(err.contains(part), "`{part}` missing in: {err}");
    }
    // Refused from the settings, not after a fit.
    assert!(start.elapsed().as_secs_f64() < 10.0);
}

#[test]
fn compare_ranks_models_by_elpd_with_the_difference_s_se() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, elpd: [f64; 3]| {
        let mut text = String::from("recording,elpd_loo,p_loo,pareto_k\n");
        for (i, e) in elpd.iter().enumerate() {
            text.push_str(&format!(
                "r{i},{e},0.5,{}\n",
                if i == 2 { 0.9 } else { 0.1 }
            ));
        }
        std::fs::write(dir.path().join(name), text).unwrap();
    };
    write("a.csv", [-1.0, -2.0, -3.0]);
    write("b.csv", [-2.0, -2.5, -3.0]);
    let out = beadfit(
        &["compare", "worse=b.csv", "better=a.csv", "--out", "cmp.csv"],
        dir.path(),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = std::fs::read_to_string(dir.path().join("cmp.csv")).unwrap();
    let rows: Vec<Vec<&str>> = table
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(rows[0][0], "better");
    assert_eq!(rows[1][0], "worse");
    // Differences 1, 0.5, 0: elpd_diff 1.5, se sqrt(3 var) = sqrt(3 * 1/6).
    assert!((rows[1][4].parse::<f64>().unwrap() - 1.5).abs() < 1e-12);
    assert!((rows[1][5].parse::<f64>().unwrap() - 0.5f64.sqrt()).abs() < 1e-12);
    assert_eq!(rows[1][7], "1");
    // Models of other recordings are refused, naming the model.
    std::fs::write(
        dir.path().join("c.csv"),
        "recording,elpd_loo,p_loo,pareto_k\nx,-1,0,0\ny,-1,0,0\nz,-1,0,0\n",
    )
    .unwrap();
    let out = beadfit(&["compare", "a=a.csv", "c=c.csv"], dir.path());
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("`c`"));
}
