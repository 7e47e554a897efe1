//! Studies end to end (issue: the paper end to end): `beadfit reproduce --quick` through
//! the real binary, and `beadfit report` re-rendering from saved results.

use std::path::Path;
use std::process::Command;

fn beadfit() -> Command {
    Command::new(env!("CARGO_BIN_EXE_beadfit"))
}

/// Image links `![..](file)` of a report.
fn linked_figures(md: &str) -> Vec<String> {
    md.split("](")
        .skip(1)
        .filter_map(|s| s.split(')').next())
        .filter(|s| s.ends_with(".svg"))
        .map(str::to_string)
        .collect()
}

#[test]
fn quick_reproduce_writes_every_report_with_its_figures_and_report_rerenders_them() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tmp = tempfile::tempdir().unwrap();
    let reports = tmp.path().join("reports");
    let out = beadfit()
        .current_dir(root)
        .args(["reproduce", "--quick", "--reports"])
        .arg(&reports)
        .arg("--runs")
        .arg(tmp.path().join("runs"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let index = std::fs::read_to_string(reports.join("index.md")).unwrap();
    for name in [
        "impurity_size_sweep",
        "ptfe_chain",
        "steel_chain",
        "steel_ptfe_impurity",
        "ptfe_per_interface",
        "steel_per_interface",
        "steel_ptfe_impurity_per_interface",
    ] {
        assert!(
            index.contains(&format!("[{name}]({name}/report.md)")),
            "{index}"
        );
        let dir = reports.join(name);
        let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
        assert!(md.contains("Quick run"), "{name}: quick runs say so");
        let figs = linked_figures(&md);
        assert!(figs.len() >= 3, "{name}: {figs:?}");
        for f in &figs {
            let svg = std::fs::read_to_string(dir.join(f)).unwrap();
            assert!(
                svg.starts_with("<svg") && svg.contains("</svg>"),
                "{name}/{f}"
            );
        }
    }
    // The calibration reports carry the paper table and the truth column.
    let ptfe = std::fs::read_to_string(reports.join("ptfe_chain/report.md")).unwrap();
    assert!(
        ptfe.contains("| youngs_modulus_fitted | ptfe | 8.5640e8 Pa"),
        "{ptfe}"
    );
    assert!(ptfe.contains("| alpha | ptfe-ptfe | 0.3 "), "{ptfe}");
    for f in [
        "waterfall_displacement",
        "waterfall_velocity",
        "waterfall_force",
        "arrival_time_s",
        "arrival_time_s_residuals",
        "peak_force_n",
        "peak_force_n_residuals",
        "corner",
        "traces",
    ] {
        assert!(ptfe.contains(&format!("figures/{f}.svg")), "{f}");
    }
    let imp = std::fs::read_to_string(reports.join("steel_ptfe_impurity/report.md")).unwrap();
    assert!(imp.contains("figures/impurity_energy.svg"));
    assert!(
        imp.contains("| localized_energy | steel_ptfe_impurity |"),
        "{imp}"
    );

    // The paper's protocol: every strike's speed, trigger delay and phase against the
    // truth, and the strike-speed figure; the paper table stays.
    for name in [
        "ptfe_per_interface",
        "steel_per_interface",
        "steel_ptfe_impurity_per_interface",
    ] {
        let md = std::fs::read_to_string(reports.join(format!("{name}/report.md"))).unwrap();
        assert!(md.contains("## Recordings"), "{name}: {md}");
        assert!(md.contains("figures/strike_speeds.svg"), "{name}");
        assert!(md.contains("strike speeds lie inside their 90 % posterior interval"));
        assert!(md.contains("## Paper vs beadfit"), "{name}");
        let truth: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(root.join(format!("data/reference/{name}/truth.json")))
                .unwrap(),
        )
        .unwrap();
        let recordings = truth["recordings"].as_array().unwrap();
        assert_eq!(recordings.len(), 46);
        for r in recordings {
            let row = format!("| {} | ", r["name"].as_str().unwrap());
            let line = md.lines().find(|l| l.starts_with(&row)).unwrap_or_else(|| {
                panic!("{name}: no row for {row}");
            });
            // Posterior columns and the three truths are all filled in.
            assert_eq!(line.matches(" – ").count(), 0, "{name}: {line}");
        }
    }

    // `beadfit report` re-renders the same report from results.json alone.
    let dir = reports.join("ptfe_chain");
    let before = std::fs::read_to_string(dir.join("report.md")).unwrap();
    let corner_before = std::fs::read_to_string(dir.join("figures/corner.svg")).unwrap();
    std::fs::remove_file(dir.join("report.md")).unwrap();
    std::fs::remove_dir_all(dir.join("figures")).unwrap();
    let out = beadfit()
        .current_dir(root)
        .arg("report")
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        std::fs::read_to_string(dir.join("report.md")).unwrap(),
        before
    );
    assert_eq!(
        std::fs::read_to_string(dir.join("figures/corner.svg")).unwrap(),
        corner_before
    );
}

#[test]
fn a_report_folder_without_results_is_refused_with_its_path() {
    let tmp = tempfile::tempdir().unwrap();
    let out = beadfit().arg("report").arg(tmp.path()).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("results.json"), "{err}");
}

#[test]
fn the_template_study_parses() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let s = beadfit::calibrate::study::Study::from_path(
        root.join("studies/templates/new_material.toml"),
    )
    .unwrap();
    assert_eq!(s.parameters.len(), 3);
    let settings = beadfit::posterior::SampleSettings::from_study(&s).unwrap();
    assert_eq!(settings.noise_scale.len(), 2);
}

/// `reproduce --shard K/N` runs the studies of index `i % N == K`; two shards and `merge`
/// give the unsharded run's outputs (draws, summaries, fit tables and predictive checks
/// byte for byte; only wall times differ) and an index.md listing every study in order.
#[test]
fn sharded_reproduce_merges_into_the_unsharded_run() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tmp = tempfile::tempdir().unwrap();
    let studies = tmp.path().join("studies");
    std::fs::create_dir_all(&studies).unwrap();
    for s in ["steel_chain", "ptfe_chain"] {
        let text = std::fs::read_to_string(root.join(format!("studies/{s}.toml")))
            .unwrap()
            .replace("../data/", &format!("{}/data/", root.display()));
        std::fs::write(studies.join(format!("{s}.toml")), text).unwrap();
    }
    let run = |args: &[&str], reports: &str, runs: &str| {
        let out = beadfit()
            .current_dir(tmp.path())
            .args([
                "reproduce",
                "--quick",
                "--studies",
                "studies",
                "--reports",
                reports,
            ])
            .args(["--runs", runs])
            .args(args)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    run(&[], "whole", "runs_whole");
    run(&["--shard", "1/2"], "sharded", "runs_sharded");
    // Before every shard is done, merge refuses.
    let early = beadfit()
        .current_dir(tmp.path())
        .args(["merge", "sharded", "--out", "sharded"])
        .output()
        .unwrap();
    assert!(!early.status.success());
    assert!(
        String::from_utf8_lossy(&early.stderr).contains("shards [0] of 2 are missing"),
        "{}",
        String::from_utf8_lossy(&early.stderr)
    );
    run(&["--shard", "0/2"], "sharded", "runs_sharded");
    let out = beadfit()
        .current_dir(tmp.path())
        .args(["merge", "sharded", "--out", "sharded"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for s in ["steel_chain", "ptfe_chain"] {
        for f in [
            "fit/fit.csv",
            "posterior/draws_chain_0.csv",
            "posterior/draws_chain_1.csv",
            "posterior/summary.csv",
            "posterior/ppc.csv",
        ] {
            let a = std::fs::read(tmp.path().join(format!("runs_whole/{s}/{f}"))).unwrap();
            let b = std::fs::read(tmp.path().join(format!("runs_sharded/{s}/{f}"))).unwrap();
            assert!(a == b, "{s}/{f} differs");
        }
    }
    // The index's rows, without their time column, in the same order.
    let rows = |dir: &str| -> Vec<String> {
        std::fs::read_to_string(tmp.path().join(dir).join("index.md"))
            .unwrap()
            .lines()
            .filter(|l| l.starts_with("| ["))
            .map(|l| l.rsplitn(3, '|').nth(2).unwrap().to_string())
            .collect()
    };
    let whole = rows("whole");
    assert_eq!(whole.len(), 2);
    assert!(whole[0].contains("[ptfe_chain]") && whole[1].contains("[steel_chain]"));
    assert_eq!(whole, rows("sharded"));
}
