//! The impurity-size sweep (the paper's Fig. 11) on the reference steel chain with an
//! impurity at n = 23, reduced to four radii (R/4, R/2, 3R/4, R) and 1.5 ms so the suite
//! stays fast. Paper values: about 0.025 J localized at the full-size PTFE impurity
//! (Fig. 10a, docs/model.md); smaller impurities give larger, longer-lived breathers
//! (Fig. 11).

use beadfit::chain::Chain;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use approx::assert_relative_eq;
use beadfit::setup::Setup;
use beadfit::sweep::{
    impurity_setup, run_sweep, write_sweep_dir, LifetimeStatus, SweepError, SweepPoint,
    SweepResult, SweepSettings, CSV_HEADER,
};

fn setup_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("data/setups")
        .join(name)
}

fn impurity_setup_file() -> Setup {
    Setup::from_path(setup_path("steel_ptfe_impurity.toml")).unwrap()
}

/// Four radii R/4 .. R, both materials, 1.5 ms (long enough for every breather of these
/// radii to end, short enough that the wall reflection, back at ~1.8 ms, never arrives).
fn reduced() -> SweepSettings {
    SweepSettings {
        duration: 1.5e-3,
        ..SweepSettings::default().with_points(4)
    }
}

/// The reduced sweep, run once for the tests that only read it.
fn reduced_sweep() -> &'static SweepResult {
    static SWEEP: OnceLock<SweepResult> = OnceLock::new();
    SWEEP.get_or_init(|| run_sweep(&impurity_setup_file(), &reduced()).unwrap())
}

/// A material's points ordered by radius.
fn by_radius<'a>(result: &'a SweepResult, material: &'a str) -> Vec<&'a SweepPoint> {
    let mut pts: Vec<&SweepPoint> = result.points_of(material).collect();
    pts.sort_by(|a, b| a.row.radius_m.total_cmp(&b.row.radius_m));
    pts
}

#[test]
fn localized_energy_is_positive_and_bounded_by_the_initial_energy() {
    let result = reduced_sweep();
    assert_eq!(result.points.len(), 8);
    // E0 = 1/2 m_1 V_s^2 of the chrome-steel striker, computed here independently.
    let m1 = 7780.0 * 4.0 / 3.0 * std::f64::consts::PI * 9.525e-3f64.powi(3);
    let e0 = 0.5 * m1 * 1.49 * 1.49;
    for p in &result.points {
        let r = &p.row;
        assert_relative_eq!(r.initial_energy_j, e0, max_relative = 1e-12);
        assert!(
            r.max_relative_balance_error < 1e-6,
            "{} r={}: balance error {}",
            r.material,
            r.radius_m,
            r.max_relative_balance_error
        );
        for (t, e) in p.time.iter().zip(&p.localized_energy) {
            assert!(
                *e >= 0.0,
                "{} r={}: E_loc({t}) = {e}",
                r.material,
                r.radius_m
            );
            assert!(
                *e <= e0,
                "{} r={}: E_loc({t}) = {e} > E0 = {e0}",
                r.material,
                r.radius_m
            );
            // The wave needs ~0.5 ms to reach bead 22; a definition reaching further
            // back along the chain (or an index slip toward the striker) shows up here.
            if *t < 0.3e-3 {
                assert!(*e < 1e-12 * e0, "E_loc({t}) = {e} before the wave arrives");
            }
        }
        assert!(
            r.peak_localized_energy_j > 0.5 * e0,
            "{} r={}: only {} J localized",
            r.material,
            r.radius_m,
            r.peak_localized_energy_j
        );
    }
}

/// Tolerance 6 %: the paper's 0.025 J is read off Fig. 10a to two significant figures
/// (+-2 % rounding) and docs/model.md expects our model within a few % of the paper. The
/// tolerance still separates our definition (beads 22-24, contacts 21-24) from its
/// neighbours: the impurity alone with its two contacts peaks near 0.017 J, and five beads
/// 21-25 with contacts 20-25 near 0.027 J, both outside.
#[test]
fn full_size_ptfe_impurity_localizes_about_0_025_j() {
    let result = reduced_sweep();
    let full = by_radius(result, "ptfe")
        .into_iter()
        .find(|p| p.row.radius_fraction == 1.0)
        .expect("the sweep has the full-size impurity");
    let e = full.row.peak_localized_energy_j;
    assert!(
        (e / 0.025 - 1.0).abs() < 0.06,
        "peak localized energy {e} J, paper 0.025 J"
    );
    // It peaks when bead 22 has penetrated into the PTFE, shortly after the wave arrives
    // (the paper's breather window opens at 0.52 ms, Fig. 10a).
    let t = full.row.time_of_peak_energy_s;
    assert!((0.5e-3..0.7e-3).contains(&t), "peak at {t} s");
}

#[test]
fn smaller_impurities_give_larger_breather_displacement() {
    // Paper, Fig. 11a-b: "a smaller impurity generates larger amplitude breathers".
    let result = reduced_sweep();
    for material in ["ptfe", "chrome_steel"] {
        let pts = by_radius(result, material);
        assert_eq!(pts.len(), 4);
        for w in pts.windows(2) {
            assert!(
                w[0].row.peak_displacement_m > w[1].row.peak_displacement_m,
                "{material}: u23 peak {} m at r = {} m is not above {} m at r = {} m",
                w[0].row.peak_displacement_m,
                w[0].row.radius_m,
                w[1].row.peak_displacement_m,
                w[1].row.radius_m
            );
        }
    }
    // The soft impurity moves several times further than the hard one (Fig. 9 vs 43 um).
    let soft = by_radius(result, "ptfe")[3].row.peak_displacement_m;
    let hard = by_radius(result, "chrome_steel")[3].row.peak_displacement_m;
    assert!(soft > 3.0 * hard, "PTFE {soft} m vs steel {hard} m");
}

#[test]
fn smaller_ptfe_impurities_live_longer_and_outlive_steel_ones() {
    // Paper, Fig. 11c-d: smaller impurities extend the breathers' life span, "more drastic
    // improvement can be obtained by using soft PTFE".
    let result = reduced_sweep();
    let ptfe = by_radius(result, "ptfe");
    let steel = by_radius(result, "chrome_steel");
    for p in ptfe.iter().chain(&steel) {
        assert_eq!(
            p.row.lifetime_status,
            LifetimeStatus::Complete,
            "{} r={}",
            p.row.material,
            p.row.radius_m
        );
        assert!(p.row.lifetime_start_s < p.row.time_of_peak_energy_s);
        assert!(p.row.time_of_peak_energy_s < p.row.lifetime_end_s);
    }
    for w in ptfe.windows(2) {
        assert!(
            w[0].row.lifetime_s > w[1].row.lifetime_s,
            "PTFE lifetime {} s at r = {} m is not above {} s at r = {} m",
            w[0].row.lifetime_s,
            w[0].row.radius_m,
            w[1].row.lifetime_s,
            w[1].row.radius_m
        );
    }
    for (p, s) in ptfe.iter().zip(&steel) {
        assert!(
            p.row.lifetime_s > 3.0 * s.row.lifetime_s,
            "r = {} m: PTFE {} s, steel {} s",
            p.row.radius_m,
            p.row.lifetime_s,
            s.row.lifetime_s
        );
    }
}

#[test]
fn full_size_steel_impurity_is_the_homogeneous_steel_chain() {
    let settings = SweepSettings {
        materials: vec!["chrome_steel".into()],
        radius_fractions: vec![1.0],
        duration: 1.0e-3,
        ..SweepSettings::default()
    };
    let result = run_sweep(&impurity_setup_file(), &settings).unwrap();
    let steel = Setup::from_path(setup_path("steel_chain.toml")).unwrap();
    let chain = Chain::from_setup(&steel).unwrap();
    let tr = beadfit::simulate::simulate(&chain, &settings.simulation(&steel)).unwrap();
    let u23 = tr.column(&tr.displacement, 22);
    let p = &result.points[0];
    assert_eq!(p.displacement.len(), u23.len());
    let scale = u23.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    for (a, b) in p.displacement.iter().zip(&u23) {
        assert_relative_eq!(*a, *b, epsilon = 1e-12 * scale);
    }
}

#[test]
fn localized_energy_counts_beads_22_to_24_and_contacts_21_to_24() {
    let base = impurity_setup_file();
    let settings = SweepSettings {
        materials: vec!["ptfe".into()],
        radius_fractions: vec![0.5],
        duration: 1.0e-3,
        ..SweepSettings::default()
    };
    let result = run_sweep(&base, &settings).unwrap();
    assert_eq!(result.localized_beads, vec![22, 23, 24]);
    assert_eq!(result.localized_contacts, vec![21, 22, 23, 24]);
    let point_setup = impurity_setup(&base, &settings, "ptfe", 0.5).unwrap();
    let chain = Chain::from_setup(&point_setup).unwrap();
    // The impurity is a PTFE bead of radius R/2.
    let r = 0.5 * 9.525e-3;
    assert_relative_eq!(chain.radius[22], r, max_relative = 1e-15);
    assert_relative_eq!(
        chain.mass[22],
        2151.0 * 4.0 / 3.0 * std::f64::consts::PI * r.powi(3),
        max_relative = 1e-12
    );
    let tr = beadfit::simulate::simulate(&chain, &settings.simulation(&point_setup)).unwrap();
    let e = &result.points[0].localized_energy;
    assert_eq!(e.len(), tr.len());
    let n = tr.n;
    for (j, e_sweep) in e.iter().enumerate() {
        let u: Vec<f64> = (0..n)
            .map(|i| tr.displacement[j * n + i] + chain.rest[i])
            .collect();
        let v = &tr.velocity[j * n..(j + 1) * n];
        // 1-based beads 22, 23, 24 and contacts 21..=24 (contact k: beads k and k+1).
        let kinetic: f64 = [22usize, 23, 24]
            .iter()
            .map(|&b| 0.5 * chain.mass[b - 1] * v[b - 1] * v[b - 1])
            .sum();
        let potential: f64 = (21usize..=24)
            .map(|k| {
                let delta = u[k - 1] - u[k];
                if delta > 0.0 {
                    0.4 * chain.hertz[k - 1] * delta.powf(2.5)
                } else {
                    0.0
                }
            })
            .sum();
        assert_relative_eq!(
            *e_sweep,
            kinetic + potential,
            epsilon = 1e-12,
            max_relative = 1e-9
        );
    }
}

#[test]
fn interface_alpha_setting_replaces_the_setups() {
    let base = impurity_setup_file();
    let mut settings = SweepSettings::default();
    let default =
        Chain::from_setup(&impurity_setup(&base, &settings, "ptfe", 0.5).unwrap()).unwrap();
    // Contacts 22 and 23 (0-based 21, 22) touch the impurity: the paper's 0.118.
    assert_relative_eq!(default.alpha[21], 0.118);
    assert_relative_eq!(default.alpha[22], 0.118);
    assert_relative_eq!(default.alpha[20], 0.01);
    settings.interface_alpha.insert("ptfe".into(), 0.3);
    settings.host_alpha = Some(0.02);
    let changed =
        Chain::from_setup(&impurity_setup(&base, &settings, "ptfe", 0.5).unwrap()).unwrap();
    assert_relative_eq!(changed.alpha[21], 0.3);
    assert_relative_eq!(changed.alpha[22], 0.3);
    assert_relative_eq!(changed.alpha[20], 0.02);
    // The wall takes bead 47's own alpha: the host's.
    assert_relative_eq!(changed.alpha[46], 0.02);
}

#[test]
fn sweep_is_bit_identical_with_one_and_two_threads() {
    let settings = SweepSettings {
        radius_fractions: vec![0.1, 0.55, 1.0],
        duration: 1.0e-3,
        ..SweepSettings::default()
    };
    let base = impurity_setup_file();
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| run_sweep(&base, &settings).unwrap())
    };
    let (one, two) = (run(1), run(2));
    assert_eq!(one.points.len(), 6);
    assert_eq!(one.points.len(), two.points.len());
    let bits = |x: &[f64]| x.iter().map(|v| v.to_bits()).collect::<Vec<u64>>();
    for (a, b) in one.points.iter().zip(&two.points) {
        assert_eq!(a.row.material, b.row.material);
        let ra = &a.row;
        let rb = &b.row;
        let scalars = |r: &beadfit::sweep::SweepRow| {
            bits(&[
                r.radius_m,
                r.peak_displacement_m,
                r.time_of_peak_s,
                r.peak_localized_energy_j,
                r.lifetime_s,
                r.lifetime_start_s,
                r.lifetime_end_s,
                r.max_relative_balance_error,
            ])
        };
        assert_eq!(
            scalars(ra),
            scalars(rb),
            "{} r={}",
            ra.material,
            ra.radius_m
        );
        assert_eq!(bits(&a.displacement), bits(&b.displacement));
        assert_eq!(bits(&a.localized_energy), bits(&b.localized_energy));
    }
    // And in sweep order: material-major, radii as given.
    let order: Vec<(String, f64)> = one
        .rows()
        .map(|r| (r.material.clone(), r.radius_fraction))
        .collect();
    assert_eq!(order[0], ("ptfe".to_string(), 0.1));
    assert_eq!(order[5], ("chrome_steel".to_string(), 1.0));
}

#[test]
fn write_sweep_dir_writes_the_table_json_and_figures() {
    let result = reduced_sweep();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("sweep");
    write_sweep_dir(&dir, result).unwrap();

    let csv = std::fs::read_to_string(dir.join("sweep.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next().unwrap(), CSV_HEADER.join(","));
    assert!(CSV_HEADER.join(",").starts_with(
        "material,radius_m,radius_fraction,peak_displacement_m,time_of_peak_s,peak_localized_energy_j,lifetime_s"
    ));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), result.points.len());
    for (fields, p) in rows.iter().zip(&result.points) {
        assert_eq!(fields[0], p.row.material);
        let radius: f64 = fields[1].parse().unwrap();
        let energy: f64 = fields[5].parse().unwrap();
        let lifetime: f64 = fields[6].parse().unwrap();
        assert_relative_eq!(radius, p.row.radius_m, max_relative = 1e-15);
        assert_relative_eq!(energy, p.row.peak_localized_energy_j, max_relative = 1e-15);
        assert_relative_eq!(lifetime, p.row.lifetime_s, max_relative = 1e-15);
    }

    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("sweep.json")).unwrap()).unwrap();
    assert_eq!(json["rows"].as_array().unwrap().len(), result.points.len());
    assert_eq!(json["settings"]["duration"].as_f64(), Some(1.5e-3));
    assert_eq!(json["beadfit_version"].as_str(), Some(beadfit::VERSION));
    assert_eq!(json["interface_alpha"][0]["alpha"].as_f64(), Some(0.118));

    for figure in [
        "displacement_ptfe.svg",
        "displacement_chrome_steel.svg",
        "localized_energy_ptfe.svg",
        "localized_energy_chrome_steel.svg",
        "lifetime.svg",
    ] {
        let svg = std::fs::read_to_string(dir.join(figure)).unwrap();
        assert!(svg.contains("<svg"), "{figure} is not an SVG");
        assert!(svg.contains("Time (ms)") || svg.contains("Impurity radius (mm)"));
    }
    let series = std::fs::read_to_string(dir.join("series_ptfe.csv")).unwrap();
    assert_eq!(series.lines().count(), 1 + result.points[0].time.len());
    assert!(series
        .lines()
        .next()
        .unwrap()
        .starts_with("time_s,u_m_r1,u_m_r2,u_m_r3,u_m_r4,e_loc_j_r1"));
    // Nothing but the finished folder is left behind.
    let left: Vec<_> = std::fs::read_dir(tmp.path()).unwrap().collect();
    assert_eq!(left.len(), 1);
}

fn refusal(settings: &SweepSettings) -> SweepError {
    run_sweep(&impurity_setup_file(), settings).expect_err("settings should be refused")
}

fn assert_refused_key(settings: SweepSettings, key: &str) {
    match refusal(&settings) {
        SweepError::Settings { key: k, .. } => assert_eq!(k, key),
        other => panic!("expected a refusal of `{key}`, got {other}"),
    }
}

#[test]
fn bad_settings_are_refused_naming_the_key() {
    let d = SweepSettings::default;
    assert_refused_key(
        SweepSettings {
            materials: vec!["ptfe".into(), "unobtainium".into()],
            ..d()
        },
        "materials[2]",
    );
    assert_refused_key(
        SweepSettings {
            impurity_index: 2,
            ..d()
        },
        "impurity_index",
    );
    assert_refused_key(
        SweepSettings {
            impurity_index: 47,
            ..d()
        },
        "impurity_index",
    );
    assert_refused_key(
        SweepSettings {
            radius_fractions: vec![0.5, -1.0],
            ..d()
        },
        "radius_fractions[2]",
    );
    assert_refused_key(d().with_points(0), "radius_fractions");
    assert_refused_key(
        SweepSettings {
            lifetime_fraction: 1.0,
            ..d()
        },
        "lifetime_fraction",
    );
    let mut host_interface = d();
    host_interface
        .interface_alpha
        .insert("chrome_steel".into(), 0.2);
    assert_refused_key(host_interface, "interface_alpha.chrome_steel");
    // The message names the key and the value.
    let msg = refusal(&SweepSettings {
        materials: vec!["unobtainium".into()],
        ..d()
    })
    .to_string();
    assert!(
        msg.contains("materials[1]") && msg.contains("unobtainium"),
        "{msg}"
    );
    // Unknown keys in a settings file are refused too, naming the file.
    match SweepSettings::from_toml_str("durration = 1e-3", "sweep.toml") {
        Err(SweepError::SettingsFile { path, message }) => {
            assert_eq!(path, PathBuf::from("sweep.toml"));
            assert!(message.contains("durration"), "{message}");
        }
        other => panic!("expected a refusal, got {other:?}"),
    }
}

#[test]
fn a_pair_without_alpha_is_an_error_unless_the_settings_give_it() {
    // The steel chain plus a PTFE material but no steel-PTFE [[damping]] entry.
    let text = std::fs::read_to_string(setup_path("steel_chain.toml")).unwrap()
        + "\n[[material]]\nname = \"ptfe\"\ndensity = 2151.0\nyoungs_modulus = 856.4e6\npoisson_ratio = 0.46\n";
    let setup = Setup::from_toml_str(&text, "steel_plus_ptfe.toml").unwrap();
    let mut settings = SweepSettings {
        materials: vec!["ptfe".into()],
        radius_fractions: vec![0.5],
        duration: 2.0e-4,
        ..SweepSettings::default()
    };
    match run_sweep(&setup, &settings) {
        Err(SweepError::MissingAlpha { a, b, .. }) => {
            assert_eq!((a.as_str(), b.as_str()), ("chrome_steel", "ptfe"))
        }
        other => panic!("expected MissingAlpha, got {other:?}"),
    }
    settings.interface_alpha.insert("ptfe".into(), 0.118);
    let result = run_sweep(&setup, &settings).unwrap();
    assert_eq!(result.interface_alpha[0].source, "settings");
    assert_relative_eq!(result.points[0].row.interface_alpha, 0.118);
}

#[test]
fn cli_sweep_writes_the_folder_and_maps_refusals_to_exit_2() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(tmp.path().join("short.toml"), "duration = 1.0e-3\n").unwrap();
    let setup = setup_path("steel_ptfe_impurity.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_beadfit"))
        .args(["sweep", setup.to_str().unwrap(), "--out", "run"])
        .args(["--points", "2", "--settings", "short.toml"])
        .current_dir(tmp.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(tmp.path().join("run/sweep.csv").exists());
    assert!(
        stdout.contains("ptfe") && stdout.contains("chrome_steel"),
        "{stdout}"
    );
    assert!(stdout.contains("4 points"), "{stdout}");

    std::fs::write(
        tmp.path().join("bad.toml"),
        "materials = [\"unobtainium\"]\n",
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_beadfit"))
        .args(["sweep", setup.to_str().unwrap(), "--out", "bad_run"])
        .args(["--settings", "bad.toml"])
        .current_dir(tmp.path())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("materials[1]") && stderr.contains("unobtainium"),
        "{stderr}"
    );
    assert!(!tmp.path().join("bad_run").exists());
}
