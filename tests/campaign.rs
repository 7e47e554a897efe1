//! `beadfit calibrate`: a campaign of camera-written frames (the virtual camera's PNG
//! folders, one strike per interface) from the frames to the report; stages not redone
//! without cause, a corrupt output redone, a second run on the same folder refused, a
//! killed run and a run stopped by a full disk resumed to the same bytes.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn beadfit(dir: &Path, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_beadfit"))
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap()
}

fn ok(dir: &Path, args: &[&str]) -> String {
    let out = beadfit(dir, args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The standard error of a run that must succeed.
fn warnings_of(dir: &Path, args: &[&str]) -> String {
    let out = beadfit(dir, args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{args:?}: {err}");
    err
}

/// A 12-bead steel chain filmed at `interfaces` (one strike each), frames in
/// `dir/ds/frames/interface_NN/`.
fn film(dir: &Path, interfaces: &str) {
    let setup = std::fs::read_to_string(format!(
        "{}/data/setups/steel_chain.toml",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap()
    .replace("beads = 47", "beads = 12")
    .replace("duration = 2.0e-3", "duration = 4.0e-4");
    std::fs::write(dir.join("setup.toml"), setup).unwrap();
    ok(
        dir,
        &[
            "synth",
            "setup.toml",
            "--out",
            "ds",
            "--protocol",
            "per-interface",
            "--interfaces",
            interfaces,
            "--frames",
            "--seed",
            "3",
            "--trigger-force",
            "5",
        ],
    );
}

/// The campaign file for the filmed `interfaces`, with `median` the modulus prior's
/// median and `steps` the sampler's steps.
fn campaign(interfaces: &[usize], median: f64, steps: usize) -> String {
    let mut s = String::from("name = \"steel_small\"\nsetup = \"setup.toml\"\n\n");
    for i in interfaces {
        s.push_str(&format!(
            "[[recording]]\npath = \"ds/frames/interface_{i:02}\"\ninterface = {i}\n\n"
        ));
    }
    s.push_str(&format!(
        r#"[[parameter]]
target = "material.chrome_steel.youngs_modulus"
bounds = [5.0e10, 5.0e11]
prior = {{ distribution = "lognormal", median = {median:e}, sigma = 1.0 }}

[[parameter]]
target = "damping.chrome_steel.chrome_steel.alpha"
bounds = [0.0, 1.0]
prior = {{ distribution = "uniform" }}

[recordings]
velocity = {{ distribution = "normal", mean = 1.49, sd = 0.102 }}
trigger_force = 5.0

[sample]
chains = 2
walkers = 8
warmup = 20
steps = {steps}
seed = 7
"#
    ));
    s
}

/// `stage -> status word` ("up", "ran", "would") of calibrate's summary.
fn statuses(stdout: &str) -> Vec<(String, String)> {
    stdout
        .lines()
        .take_while(|l| !l.starts_with("report:"))
        .filter_map(|l| {
            let mut w = l.split_whitespace();
            Some((w.next()?.to_string(), w.next()?.to_string()))
        })
        .collect()
}

fn status<'a>(s: &'a [(String, String)], stage: &str) -> &'a str {
    s.iter()
        .find(|(n, _)| n == stage)
        .map(|(_, w)| w.as_str())
        .unwrap_or_else(|| panic!("no stage {stage} in {s:?}"))
}

/// The files whose bytes a run determines (everything but wall times): the traces, the
/// observations, the draws.
fn determined(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out: Vec<(String, Vec<u8>)> = walk(dir)
        .into_iter()
        .filter_map(|p| {
            let rel = p.strip_prefix(dir).unwrap().display().to_string();
            let keep = rel.starts_with("measure/") && rel.ends_with(".csv")
                || rel.starts_with("observe")
                || rel.contains("draws_chain_")
                || rel.ends_with("study.toml");
            keep.then(|| (rel, std::fs::read(&p).unwrap()))
        })
        .collect();
    out.sort();
    out
}

#[test]
fn calibrate_runs_a_campaign_and_redoes_only_what_changed() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    film(dir, "2,4,6,8");
    std::fs::write(dir.join("campaign.toml"), campaign(&[2, 4, 6], 2.1e11, 40)).unwrap();
    let first = ok(dir, &["calibrate", "campaign.toml", "--out", "run"]);
    let s = statuses(&first);
    assert_eq!(s.len(), 3 + 5, "{first}");
    assert!(s.iter().all(|(_, w)| w == "ran"), "{first}");
    assert!(first.contains("chrome_steel E = "), "{first}");
    let report = dir.join("run/report/steel_small/report.md");
    assert!(report.is_file());
    // Nothing changed: nothing runs.
    let again = ok(dir, &["calibrate", "campaign.toml", "--out", "run"]);
    assert!(statuses(&again).iter().all(|(_, w)| w == "up"), "{again}");
    assert!(again.contains("chrome_steel E = "), "{again}");

    // A changed prior: the frames are not measured and the first reduction is kept;
    // the fits, the second pass (which reads the first fit) and the sampling run.
    std::fs::write(dir.join("campaign.toml"), campaign(&[2, 4, 6], 2.0e11, 40)).unwrap();
    let dry = ok(
        dir,
        &["calibrate", "campaign.toml", "--out", "run", "--dry-run"],
    );
    let d = statuses(&dry);
    assert_eq!(status(&d, "observe1"), "up", "{dry}");
    assert_eq!(status(&d, "fit1"), "would", "{dry}");
    assert_eq!(status(&d, "study"), "would", "{dry}");
    let prior = ok(dir, &["calibrate", "campaign.toml", "--out", "run"]);
    let p = statuses(&prior);
    for stage in [
        "measure/interface_02",
        "measure/interface_04",
        "measure/interface_06",
        "observe1",
    ] {
        assert_eq!(status(&p, stage), "up", "{prior}");
    }
    for stage in ["fit1", "observe2", "study"] {
        assert_eq!(status(&p, stage), "ran", "{prior}");
    }

    // One more recording: measured alone.
    std::fs::write(
        dir.join("campaign.toml"),
        campaign(&[2, 4, 6, 8], 2.0e11, 40),
    )
    .unwrap();
    let added = ok(dir, &["calibrate", "campaign.toml", "--out", "run"]);
    let a = statuses(&added);
    assert_eq!(status(&a, "measure/interface_08"), "ran", "{added}");
    assert_eq!(status(&a, "measure/interface_02"), "up", "{added}");
    assert_eq!(status(&a, "observe1"), "ran", "{added}");

    // A corrupt output is found by its hash and redone; being deterministic, the
    // redone file has its old bytes, so what reads it is kept.
    let obs = dir.join("run/observe1/observations.csv");
    let bytes = std::fs::read(&obs).unwrap();
    std::fs::write(&obs, b"kind,index,value,sigma\n").unwrap();
    let repaired = ok(dir, &["calibrate", "campaign.toml", "--out", "run"]);
    let r = statuses(&repaired);
    assert_eq!(status(&r, "observe1"), "ran", "{repaired}");
    assert!(
        repaired.contains("changed since it was written"),
        "{repaired}"
    );
    assert_eq!(status(&r, "fit1"), "up", "{repaired}");
    assert_eq!(std::fs::read(&obs).unwrap(), bytes);

    // A lab's own file beside the report survives the report being made again.
    std::fs::write(dir.join("run/report/notes.md"), "ours").unwrap();
    std::fs::write(
        dir.join("campaign.toml"),
        campaign(&[2, 4, 6, 8], 2.2e11, 40),
    )
    .unwrap();
    let again = ok(dir, &["calibrate", "campaign.toml", "--out", "run"]);
    assert_eq!(status(&statuses(&again), "study"), "ran", "{again}");
    assert_eq!(
        std::fs::read_to_string(dir.join("run/report/notes.md")).unwrap(),
        "ours"
    );
    // The study file is the study stage's own: removed, the stage runs again.
    std::fs::remove_file(dir.join("run/study.toml")).unwrap();
    let dry = ok(
        dir,
        &["calibrate", "campaign.toml", "--out", "run", "--dry-run"],
    );
    assert!(dry.contains("study.toml is missing"), "{dry}");
    assert_eq!(status(&statuses(&dry), "fit1"), "up", "{dry}");
    // A folder that is not empty and that no calibrate wrote is refused, untouched.
    std::fs::create_dir_all(dir.join("lab")).unwrap();
    std::fs::write(dir.join("lab/setup.toml"), "the lab's").unwrap();
    let out = beadfit(dir, &["calibrate", "campaign.toml", "--out", "lab"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("lab") && err.contains("not empty"), "{err}");
    assert_eq!(
        std::fs::read_to_string(dir.join("lab/setup.toml")).unwrap(),
        "the lab's"
    );
}

#[test]
fn the_checks_draw_the_edges_and_flag_a_spoiled_recording_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    film(dir, "2,4,6");
    // Glare in one frame of interface 4: the backlit gap of its top rows at full scale.
    let frame = dir.join("ds/frames/interface_04/frame_00010.png");
    let mut img = image::open(&frame).unwrap().to_luma16();
    let (full, bright) = (u16::MAX, u16::MAX / 2);
    for y in 0..6 {
        for x in 0..img.width() {
            if img.get_pixel(x, y).0[0] > bright {
                img.put_pixel(x, y, image::Luma([full]));
            }
        }
    }
    let depth8 = image::open(&frame).unwrap().color() == image::ColorType::L8;
    if depth8 {
        image::DynamicImage::ImageLuma16(img)
            .to_luma8()
            .save(&frame)
            .unwrap();
    } else {
        img.save(&frame).unwrap();
    }
    std::fs::write(dir.join("campaign.toml"), campaign(&[2, 4, 6], 2.1e11, 40)).unwrap();
    let err = warnings_of(dir, &["calibrate", "campaign.toml", "--out", "run"]);
    assert!(
        err.contains("check recording interface_04: saturated frames: 1 of"),
        "{err}"
    );
    assert!(
        !err.contains("check recording interface_02: saturated"),
        "{err}"
    );
    let report = dir.join("run/report/steel_small");
    let checks = std::fs::read_to_string(report.join("checks.md")).unwrap();
    assert!(
        checks.contains("| interface_04 | 4 | saturated frames |"),
        "{checks}"
    );
    assert!(checks.contains("frames 10"), "{checks}");
    // The overlays: at rest and at peak compression, the edges marked in colour.
    for name in ["interface_02_rest", "interface_06_peak"] {
        let png = image::open(report.join(format!("checks/{name}.png")))
            .unwrap()
            .to_rgb8();
        let red = png.pixels().filter(|p| p.0 == [230, 30, 30]).count();
        let blue = png.pixels().filter(|p| p.0 == [40, 90, 240]).count();
        assert!(red > 0 && blue > 0, "{name}: {red} red, {blue} blue");
    }
}

#[test]
fn a_bad_campaign_is_refused_naming_file_key_and_value_before_any_stage() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    film(dir, "2,4");
    let good = campaign(&[2, 4], 2.1e11, 40);
    let cases: Vec<(String, &str, &str)> = vec![
        (
            good.replace("ds/frames/interface_04", "ds/frames/interface_05"),
            "recording[2].path",
            "ds/frames/interface_05",
        ),
        (
            good.replace("interface = 4", "interface = 12"),
            "recording[2].interface",
            "12",
        ),
        (
            good.replace("ds/frames/interface_04", "ds/frames/../frames/interface_02"),
            "recording[2].path",
            "the same recording as recording[1]",
        ),
        (
            good.replace("interface = 4\n", "interface = 4\nspeeed = 1.2\n"),
            "speeed",
            "line",
        ),
        (
            good.replace(
                "name = \"steel_small\"",
                "name = \"steel_small\"\nexclude = [\"x\"]",
            ),
            "exclude[1]",
            "\"x\"",
        ),
        (
            good.replace(
                "material.chrome_steel.youngs_modulus",
                "material.chrome.youngs_modulus",
            ),
            "parameter[1].target",
            "material.chrome.youngs_modulus",
        ),
        (
            good.replace("[recordings]\n", "[recordings]\nmode = \"same_strike\"\n"),
            "recordings.mode",
            "same_strike",
        ),
        (
            good.replace(
                "median = 2.1e11, sigma = 1.0",
                "median = 2.1e11, sigma = -1.0",
            ),
            "parameter[1].prior",
            "-1",
        ),
        (good.replace("chains = 2", "chains = 0"), "sample", "chains"),
        (
            good.replace("interface = 4\n", "interface = 4\nframe_rate = -5.0\n"),
            "recording[2].path",
            "frame_rate = -5",
        ),
    ];
    for (text, key, value) in cases {
        std::fs::write(dir.join("bad.toml"), &text).unwrap();
        let out = beadfit(dir, &["calibrate", "bad.toml", "--out", "run"]);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("bad.toml") && err.contains(key) && err.contains(value),
            "{key}: {err}"
        );
        assert!(!dir.join("run").exists(), "{key}: a stage ran");
    }
}

#[test]
fn a_second_run_is_refused_and_a_killed_run_resumes_to_the_same_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    film(dir, "2,4,6");
    // Long enough a sampling stage to be caught running.
    std::fs::write(dir.join("campaign.toml"), campaign(&[2, 4, 6], 2.1e11, 400)).unwrap();
    ok(dir, &["calibrate", "campaign.toml", "--out", "clean"]);

    let mut child = Command::new(env!("CARGO_BIN_EXE_beadfit"))
        .args(["calibrate", "campaign.toml", "--out", "run"])
        .current_dir(dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let mut seen = Vec::new();
    for line in lines.by_ref() {
        let line = line.unwrap();
        let sampling = line.starts_with("study: running");
        seen.push(line);
        if sampling {
            break;
        }
    }
    assert!(
        seen.last().is_some_and(|l| l.starts_with("study: running")),
        "{seen:?}"
    );
    // Another run on the folder is refused, naming the running process.
    let second = beadfit(dir, &["calibrate", "campaign.toml", "--out", "run"]);
    assert!(!second.status.success());
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(
        err.contains("in use") && err.contains(&child.id().to_string()),
        "{err}"
    );
    child.kill().unwrap();
    child.wait().unwrap();
    drop(lines);
    assert!(
        dir.join("run/calibrate.lock").is_file(),
        "a killed run leaves its lock"
    );
    let resumed = ok(dir, &["calibrate", "campaign.toml", "--out", "run"]);
    let s = statuses(&resumed);
    assert_eq!(status(&s, "observe2"), "up", "{resumed}");
    assert_eq!(status(&s, "study"), "ran", "{resumed}");
    assert!(!dir.join("run/calibrate.lock").exists());
    assert_eq!(determined(&dir.join("run")), determined(&dir.join("clean")));
}

#[test]
fn a_run_stopped_by_a_full_disk_keeps_its_finished_stages_and_resumes() {
    // A small filesystem (tmpfs in a private mount namespace) fills up during the run.
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    film(dir, "2,4,6");
    std::fs::write(dir.join("campaign.toml"), campaign(&[2, 4, 6], 2.1e11, 40)).unwrap();
    ok(dir, &["calibrate", "campaign.toml", "--out", "clean"]);
    let size: u64 = walk(&dir.join("clean"))
        .iter()
        .map(|p| p.metadata().unwrap().len())
        .sum();
    let small = dir.join("small");
    let copy = dir.join("copy");
    std::fs::create_dir_all(&small).unwrap();
    std::fs::create_dir_all(&copy).unwrap();
    let script = format!(
        "mount -t tmpfs -o size={}k none '{small}' && '{bin}' calibrate campaign.toml --out '{small}/run' > '{dir}/full.out' 2> '{dir}/full.err'; echo $? > '{dir}/full.rc'; cp -a '{small}/run' '{copy}/'",
        (size / 2 / 1024).max(64),
        small = small.display(),
        bin = env!("CARGO_BIN_EXE_beadfit"),
        dir = dir.display(),
        copy = copy.display(),
    );
    let ns = Command::new("unshare")
        .args(["-rm", "sh", "-c", &script])
        .current_dir(dir)
        .output()
        .expect("unshare (util-linux) runs the run in a private mount namespace");
    assert!(
        ns.status.success(),
        "{}",
        String::from_utf8_lossy(&ns.stderr)
    );
    let rc = std::fs::read_to_string(dir.join("full.rc")).unwrap();
    let err = std::fs::read_to_string(dir.join("full.err")).unwrap();
    assert_eq!(
        rc.trim(),
        "2",
        "the run did not fail on the full disk: {err}"
    );
    assert!(
        err.contains("No space left") || err.contains("os error 28"),
        "{err}"
    );
    println!(
        "the full disk stopped the run: {}",
        err.lines().last().unwrap_or("")
    );
    // On a disk with room, the copy resumes: the stages that ended are kept.
    let run = copy.join("run");
    let _ = std::fs::remove_file(run.join("calibrate.lock"));
    let resumed = ok(
        dir,
        &["calibrate", "campaign.toml", "--out", run.to_str().unwrap()],
    );
    let s = statuses(&resumed);
    assert_eq!(status(&s, "measure/interface_02"), "up", "{resumed}");
    assert!(s.iter().any(|(_, w)| w == "ran"), "{resumed}");
    assert_eq!(determined(&run), determined(&dir.join("clean")));
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

#[test]
fn init_writes_a_campaign_that_calibrate_reads_once_its_placeholders_are_set() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    film(dir, "2,4");
    // A third recording whose name does not give its interface.
    let frames = dir.join("ds/frames");
    let odd = frames.join("shot_3");
    std::fs::create_dir_all(&odd).unwrap();
    for e in std::fs::read_dir(frames.join("interface_04")).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), odd.join(e.file_name())).unwrap();
    }
    let out = beadfit(
        dir,
        &[
            "init",
            "ds/frames",
            "--setup",
            "setup.toml",
            "--out",
            "c.toml",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let warn = String::from_utf8_lossy(&out.stderr);
    assert!(
        warn.contains("shot_3") && warn.contains("interface"),
        "{warn}"
    );
    let text = std::fs::read_to_string(dir.join("c.toml")).unwrap();
    assert!(
        text.contains("interface = 2") && text.contains("interface = 4"),
        "{text}"
    );
    assert!(
        text.contains("material.chrome_steel.youngs_modulus"),
        "{text}"
    );
    // The trigger threshold's placeholder is refused, naming its key ...
    let refused = beadfit(dir, &["calibrate", "c.toml", "--out", "run", "--dry-run"]);
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(
        err.contains("c.toml") && err.contains("trigger_force"),
        "{err}"
    );
    let threshold = text
        .lines()
        .find(|l| l.starts_with("trigger_force = "))
        .unwrap()
        .to_string();
    let text = text.replace(&threshold, "trigger_force = 5.0");
    std::fs::write(dir.join("c.toml"), &text).unwrap();
    // ... so is the interface's, naming the recording's key ...
    let refused = beadfit(dir, &["calibrate", "c.toml", "--out", "run", "--dry-run"]);
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(
        err.contains("recording[3].interface") && err.contains("= 0"),
        "{err}"
    );
    // ... and once both are set, calibrate reads the file and plans every stage.
    std::fs::write(
        dir.join("c.toml"),
        text.replacen("interface = 0", "interface = 4", 1),
    )
    .unwrap();
    let plan = ok(dir, &["calibrate", "c.toml", "--out", "run", "--dry-run"]);
    let s = statuses(&plan);
    assert_eq!(s.len(), 3 + 5, "{plan}");
    assert!(s.iter().all(|(_, w)| w == "would"), "{plan}");
    assert!(!dir.join("run").exists(), "a dry run writes nothing");
    // An existing campaign file is not replaced.
    let again = beadfit(
        dir,
        &[
            "init",
            "ds/frames",
            "--setup",
            "setup.toml",
            "--out",
            "c.toml",
        ],
    );
    assert!(!again.status.success());
}

#[test]
fn another_contact_law_is_sampled_and_compared_and_redone_alone() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    film(dir, "2,4,6");
    let kk = std::fs::read_to_string(dir.join("setup.toml"))
        .unwrap()
        .replace(
            "[[damping]]\npair = [\"chrome_steel\", \"chrome_steel\"]\nalpha = 0.01",
            "[contact]\nlaw = \"kuwabara_kono\"\n\n[[damping]]\npair = [\"chrome_steel\", \"chrome_steel\"]\ngamma = 1.0e-6\n# alpha = 0.01",
        );
    assert!(
        kk.contains("kuwabara_kono"),
        "the setup's damping line moved"
    );
    std::fs::write(dir.join("setup_kk.toml"), kk).unwrap();
    let law = |median: f64| {
        format!(
            "{}\n[[compare]]\nname = \"kuwabara_kono\"\nsetup = \"setup_kk.toml\"\n\n\
             [[compare.parameter]]\ntarget = \"material.chrome_steel.youngs_modulus\"\n\
             bounds = [5.0e10, 5.0e11]\n\
             prior = {{ distribution = \"lognormal\", median = 2.1e11, sigma = 1.0 }}\n\n\
             [[compare.parameter]]\ntarget = \"damping.chrome_steel.chrome_steel.gamma\"\n\
             bounds = [1.0e-9, 1.0e-4]\n\
             prior = {{ distribution = \"lognormal\", median = {median:e}, sigma = 2.0 }}\n",
            campaign(&[2, 4, 6], 2.1e11, 40)
        )
    };
    std::fs::write(dir.join("campaign.toml"), law(1e-6)).unwrap();
    let first = ok(dir, &["calibrate", "campaign.toml", "--out", "run"]);
    assert_eq!(
        status(&statuses(&first), "law/kuwabara_kono"),
        "ran",
        "{first}"
    );
    let csv = std::fs::read_to_string(dir.join("run/report/steel_small/laws.csv")).unwrap();
    let models: Vec<&str> = csv
        .lines()
        .skip(1)
        .filter_map(|l| l.split(',').next())
        .collect();
    assert_eq!(models.len(), 2, "{csv}");
    assert!(
        models.contains(&"main") && models.contains(&"kuwabara_kono"),
        "{csv}"
    );
    assert!(first.contains("Contact laws compared"), "{first}");
    // The other model's prior changed: it and the comparison run again, nothing else.
    std::fs::write(dir.join("campaign.toml"), law(2e-6)).unwrap();
    let again = ok(dir, &["calibrate", "campaign.toml", "--out", "run"]);
    let s = statuses(&again);
    assert_eq!(status(&s, "study"), "up", "{again}");
    assert_eq!(status(&s, "law/kuwabara_kono"), "ran", "{again}");
    assert_eq!(status(&s, "compare"), "ran", "{again}");
    assert_eq!(status(&s, "checks"), "up", "{again}");
    // Without the other model, its comparison does not stay beside the report.
    std::fs::write(dir.join("campaign.toml"), campaign(&[2, 4, 6], 2.1e11, 40)).unwrap();
    let without = ok(dir, &["calibrate", "campaign.toml", "--out", "run"]);
    assert!(!without.contains("Contact laws compared"), "{without}");
    assert!(!dir.join("run/report/steel_small/laws.csv").exists());
    assert!(!dir.join("run/report/steel_small/laws.md").exists());
}

#[test]
fn a_strike_far_faster_than_the_others_is_flagged_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    film(dir, "2");
    // Five strikes, one of them at 2.4 m/s where the others are struck at 1.49.
    std::fs::write(
        dir.join("plan.csv"),
        "interface,speed\n2,1.49\n3,1.49\n4,2.4\n5,1.49\n6,1.49\n",
    )
    .unwrap();
    ok(
        dir,
        &[
            "synth",
            "setup.toml",
            "--out",
            "fast",
            "--protocol",
            "per-interface",
            "--plan",
            "plan.csv",
            "--velocity-sd",
            "0.005",
            "--frames",
            "--seed",
            "3",
            "--trigger-force",
            "5",
        ],
    );
    let mut text = campaign(&[], 2.1e11, 40);
    for name in [
        "v1_interface_02",
        "v1_interface_03",
        "v2_interface_04",
        "v1_interface_05",
        "v1_interface_06",
    ] {
        let i: usize = name[name.len() - 2..].parse().unwrap();
        text = text.replacen(
            "[[parameter]]",
            &format!(
                "[[recording]]\npath = \"fast/frames/{name}\"\ninterface = {i}\n\n[[parameter]]"
            ),
            1,
        );
    }
    let text = text.replace("sd = 0.102", "sd = 0.5");
    std::fs::write(dir.join("campaign.toml"), text).unwrap();
    let err = warnings_of(dir, &["calibrate", "campaign.toml", "--out", "run"]);
    assert!(
        err.contains("check recording v2_interface_04: speed: striker speed 2.4"),
        "{err}"
    );
    assert!(
        !err.contains("check recording v1_interface_03: speed"),
        "{err}"
    );
}
