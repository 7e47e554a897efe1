//! Posterior sampling of studies (issue: Bayesian uncertainty).

mod common;
use common::write_case;

use std::path::Path;
use std::process::Command;

/// A cheap chain: 8 steel beads, 0.25 ms.
fn small_setup() -> String {
    common::reference_text("steel_chain")
        .replace("beads = 47", "beads = 8")
        .replace("duration = 2.0e-3", "duration = 2.5e-4")
        .replace("[simulation]", "[simulation]\nrtol = 1e-8\natol = 1e-8")
}

const PARAMS: &str = r#"
[[parameter]]
target = "material.chrome_steel.youngs_modulus"
bounds = [5.0e10, 1.0e12]
prior = { distribution = "lognormal", median = 2.0e11, sigma = 0.5 }
[[parameter]]
target = "damping.chrome_steel.chrome_steel.alpha"
bounds = [0.0, 0.5]
prior = { distribution = "uniform" }
"#;

fn study_dir(sample: &str) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let _ = write_case(
        dir.path(),
        &small_setup(),
        &[2, 3, 4, 5, 6],
        &[2],
        PARAMS,
        sample,
    );
    dir
}

#[test]
fn sampling_a_small_chain_writes_cmdstan_draws_summary_and_posterior() {
    let dir = study_dir("[sample]\nchains = 2\nwarmup = 30\nsteps = 40\nseed = 3\ninit = \"fit\"");
    let out = Command::new(env!("CARGO_BIN_EXE_beadfit"))
        .args(["sample", "study.toml", "--out", "post"])
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let post = dir.path().join("post");
    let draws = std::fs::read_to_string(post.join("draws_chain_0.csv")).unwrap();
    let header = draws.lines().find(|l| !l.starts_with('#')).unwrap();
    // CmdStan identifiers (a dot is an array index there), mapped back in the comments.
    assert!(header.starts_with("lp__,accept_stat__,material__chrome_steel__youngs_modulus,damping__chrome_steel__chrome_steel__alpha,restitution__damping__chrome_steel__chrome_steel__alpha,predicted__"), "{header}");
    assert!(draws.contains(
        "# column material__chrome_steel__youngs_modulus = material.chrome_steel.youngs_modulus\n"
    ));
    let rows = draws.lines().filter(|l| !l.starts_with('#')).count() - 1;
    assert_eq!(rows, 40 * 16, "40 stored steps of 16 walkers");
    let summary = std::fs::read_to_string(post.join("summary.csv")).unwrap();
    assert!(summary
        .starts_with("name,mean,sd,q5,q50,q95,hdi95_low,hdi95_high,rhat,ess_bulk,ess_tail,tau"));
    let pj: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(post.join("posterior.json")).unwrap())
            .unwrap();
    let e = pj["summary"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["name"] == "material.chrome_steel.youngs_modulus")
        .unwrap();
    let (q5, q95) = (e["q5"].as_f64().unwrap(), e["q95"].as_f64().unwrap());
    // Noise-free data at the truth: the posterior concentrates around 210 GPa.
    assert!(q5 < 210e9 && 210e9 < q95, "[{q5:e}, {q95:e}]");
    assert!(pj["correlation"].as_array().unwrap().len() == 2);
}

#[test]
fn resume_after_sigkill_gives_the_same_draws() {
    let sample = "[sample]\nchains = 2\nwarmup = 20\nsteps = 200\nseed = 9\ninit = \"prior\"\ncheckpoint_every = 10";
    let dir = study_dir(sample);
    kill_and_resume(dir.path(), "study.toml", 2);
}

/// The paper's protocol: the resumed run's per-recording searches start where the
/// killed run's did (recordings_start.json), so its draws are the same.
#[test]
fn a_resumed_per_recording_run_gives_the_same_draws() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let data = root.join("data/reference/nylon_per_interface");
    let text = std::fs::read_to_string(root.join("studies/templates/paper_protocol.toml"))
        .unwrap()
        .replace(
            "../../data/reference/nylon_per_interface",
            &data.display().to_string(),
        );
    let head = text.split("[sample]").next().unwrap();
    let study = format!(
        "{head}[sample]\nchains = 2\nwalkers = 8\nwarmup = 10\nsteps = 60\nseed = 4\ncheckpoint_every = 10\n"
    );
    std::fs::write(dir.path().join("study.toml"), study).unwrap();
    kill_and_resume(dir.path(), "study.toml", 2);
    assert!(dir.path().join("killed/recordings_start.json").exists());
}

/// Runs `study` in `dir` uninterrupted (`full/`) and killed part-way then resumed
/// (`killed/`), and asserts the draws of every chain are the same.
fn kill_and_resume(dir: &Path, study: &str, chains: usize) {
    let bin = env!("CARGO_BIN_EXE_beadfit");
    // Uninterrupted reference run.
    let out = Command::new(bin)
        .args(["sample", study, "--out", "full"])
        .current_dir(dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A run killed with SIGKILL part-way, then resumed.
    let mut child = Command::new(bin)
        .args(["sample", study, "--out", "killed"])
        .current_dir(dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let cp = dir.join("killed/checkpoint.json");
    let t0 = std::time::Instant::now();
    while !cp.exists() && t0.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    std::thread::sleep(std::time::Duration::from_millis(150));
    child.kill().unwrap(); // SIGKILL on Unix
    child.wait().unwrap();
    assert!(cp.exists(), "no checkpoint was written before the kill");
    assert!(
        !dir.join("killed/posterior.json").exists(),
        "the run finished before it was killed"
    );
    let out = Command::new(bin)
        .args(["sample", study, "--out", "killed", "--resume"])
        .current_dir(dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for c in 0..chains {
        let body = |d: &str| -> Vec<String> {
            std::fs::read_to_string(dir.join(d).join(format!("draws_chain_{c}.csv")))
                .unwrap()
                .lines()
                .filter(|l| !l.starts_with('#'))
                .map(String::from)
                .collect()
        };
        let (a, b) = (body("full"), body("killed"));
        assert_eq!(a.len(), b.len());
        assert!(a == b, "chain {c}: resumed draws differ");
    }
}
