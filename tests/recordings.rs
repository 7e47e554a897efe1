//! Recordings in the data (docs/model.md, "The experiment's protocol"): observations.csv
//! with and without the `recording` column, traces files as recordings, and the
//! refusals (a contact mixing recordings, a recording named twice, a recording with no
//! usable pulse).

use std::path::Path;

use beadfit::dataset::{
    format_observations, parse_observations, parse_traces, DatasetError, Observation,
    ObservationError, ObservationKind, Observations, RecordingSet, Traces, SINGLE_RECORDING,
};
use beadfit::reduce::{reduce, reduce_recordings, ReduceError, ReduceSettings};
use beadfit::setup::Setup;
use beadfit::simulate::simulate;

const N: usize = 12;

fn parse(text: &str) -> Result<Observations, DatasetError> {
    parse_observations(text.as_bytes(), Path::new("obs.csv"), N)
}

#[test]
fn a_file_without_the_column_is_one_recording_and_stays_so() {
    let text = "kind,index,value,sigma\narrival_time_s,3,0.0001,1e-6\npeak_force_n,3,400,5\n";
    let obs = parse(text).unwrap();
    assert!(!obs.has_recording_column());
    assert_eq!(obs.recording_names(), [SINGLE_RECORDING]);
    assert_eq!(obs.recording_count(), 1);
    let groups = obs.recordings();
    assert_eq!(groups.len(), 1);
    assert_eq!(groups[0].rows().collect::<Vec<_>>(), [0, 1]);
    assert_eq!(obs.recording_of(1), SINGLE_RECORDING);
    // Written back without the column, byte for byte.
    assert_eq!(format_observations(&obs), text);
    // No rows: no recordings.
    assert_eq!(
        parse("kind,index,value,sigma\n").unwrap().recording_count(),
        0
    );
}

#[test]
fn the_recording_column_groups_rows_and_keeps_repeats() {
    let text = "recording,kind,index,value,sigma\n\
                interface_04,arrival_time_s,4,0.0001,1e-6\n\
                interface_04,peak_displacement_m,5,3.2e-5,1e-7\n\
                interface_05,peak_displacement_m,5,3.1e-5,1e-7\n\
                interface_05,arrival_time_s,5,0.00011,1e-6\n\
                interface_04,peak_force_n,4,300,4\n";
    let obs = parse(text).unwrap();
    assert!(obs.has_recording_column());
    assert_eq!(obs.len(), 5);
    assert_eq!(obs.recording_names(), ["interface_04", "interface_05"]);
    let groups = obs.recordings();
    assert_eq!(groups.len(), 2);
    assert_eq!(groups[0].name(), "interface_04");
    assert_eq!(groups[0].rows().collect::<Vec<_>>(), [0, 1, 4]);
    assert_eq!(groups[1].rows().collect::<Vec<_>>(), [2, 3]);
    // Bead 5 filmed in both recordings: one observation in each.
    let k = ObservationKind::PeakDisplacement;
    assert_eq!(groups[0].get(k, 5).unwrap().value, 3.2e-5);
    assert_eq!(groups[1].get(k, 5).unwrap().value, 3.1e-5);
    assert_eq!(obs.of_kind(k).count(), 2);
    // `get` without a recording: the first recording's.
    assert_eq!(obs.get(k, 5).unwrap().value, 3.2e-5);
    assert_eq!(obs.recording("interface_05").unwrap().len(), 2);
    assert!(obs.recording("interface_06").is_none());
    // Round trip, bit for bit.
    let again = parse(&format_observations(&obs)).unwrap();
    assert_eq!(again, obs);
    assert_eq!(format_observations(&again), text);
    // Other values for the same design keep the recordings.
    let values: Vec<f64> = obs.iter().map(|o| o.value * 2.0).collect();
    let doubled = obs.with_values(&values).unwrap();
    assert_eq!(doubled.recording_of(2), "interface_05");
    assert_eq!(doubled.as_slice()[2].value, 6.2e-5);
    assert!(obs.with_values(&values[..2]).is_err());
}

#[test]
fn duplicates_are_per_recording_and_names_are_checked() {
    let e = parse(
        "recording,kind,index,value,sigma\n\
         a,peak_force_n,3,1,0.1\nb,peak_force_n,3,1,0.1\na,peak_force_n,3,2,0.1\n",
    )
    .unwrap_err();
    match &e {
        DatasetError::DuplicateInRecording {
            line: 4,
            recording,
            first_line: 2,
            ..
        } if recording == "a" => {}
        other => panic!("{other:?}"),
    }
    assert!(e.to_string().contains("obs.csv: line 4"), "{e}");
    for (bad, why) in [
        ("", "empty"),
        ("run 1", "letters"),
        ("a.b", "letters"),
        (&"x".repeat(65), "at most"),
    ] {
        let e = parse(&format!(
            "recording,kind,index,value,sigma\n\"{bad}\",peak_force_n,3,1,0.1\n"
        ))
        .unwrap_err();
        assert!(
            matches!(e, DatasetError::InvalidRecording { line: 2, .. }),
            "{e:?}"
        );
        assert!(e.to_string().contains(why), "{e}");
    }
    // A row with the old width in a file with the column.
    let e = parse("recording,kind,index,value,sigma\npeak_force_n,3,1,0.1\n").unwrap_err();
    assert!(
        matches!(
            e,
            DatasetError::ColumnCount {
                expected: 5,
                found: 4,
                ..
            }
        ),
        "{e:?}"
    );
    // In memory, the same rules.
    let o = Observation {
        kind: ObservationKind::ArrivalTime,
        index: 2,
        value: 1e-4,
        sigma: 1e-6,
    };
    let twice = Observations::with_recordings(vec![("a".into(), o), ("a".into(), o)], N);
    assert!(matches!(
        twice,
        Err(ObservationError::DuplicateInRecording { .. })
    ));
    let ok = Observations::with_recordings(vec![("a".into(), o), ("b".into(), o)], N).unwrap();
    assert_eq!(ok.recording_count(), 2);
    let bad = Observations::with_recordings(vec![("a,b".into(), o)], N);
    assert!(matches!(
        bad,
        Err(ObservationError::InvalidRecording { .. })
    ));
}

fn steel_setup() -> Setup {
    let text = std::fs::read_to_string(format!(
        "{}/data/setups/steel_chain.toml",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap()
    .replace("beads = 47", &format!("beads = {N}"))
    .replace("duration = 2.0e-3", "duration = 1.0e-3");
    Setup::from_toml_str(&text, "steel.toml").unwrap()
}

/// Noise-free traces of `beads` sampled at the paper's frame rate, as a file named
/// `name` would give them.
fn traces_of(setup: &Setup, beads: &[usize], name: &str) -> Traces {
    parse_traces(
        traces_text(setup, beads, 0.0).as_bytes(),
        Path::new(name),
        N,
    )
    .unwrap()
}

/// The text of [`traces_of`]'s file, its times on a clock `shift` seconds ahead of the
/// trigger's (stated in a `# trigger_time_s` comment when `shift` is not zero).
fn traces_text(setup: &Setup, beads: &[usize], shift: f64) -> String {
    let chain = beadfit::chain::Chain::from_setup(setup).unwrap();
    let settings = beadfit::simulate::SimulationSettings {
        output_interval: 9e-6,
        ..setup.spec().simulation
    };
    let tr = simulate(&chain, &settings).unwrap();
    let mut text = if shift == 0.0 {
        String::new()
    } else {
        format!("# written by a lab's own software\n# trigger_time_s = {shift:e}\n")
    };
    text.push_str("time_s");
    for b in beads {
        text.push_str(&format!(",bead_{b}"));
    }
    text.push('\n');
    for (j, t) in tr.time.iter().enumerate() {
        text.push_str(&format!("{:e}", t + shift));
        for b in beads {
            text.push_str(&format!(",{:e}", tr.displacement[j * N + b - 1]));
        }
        text.push('\n');
    }
    text
}

fn quick() -> ReduceSettings {
    ReduceSettings {
        bootstrap: Some(20),
        noise: Some(1e-8),
        ..ReduceSettings::default()
    }
}

#[test]
fn each_traces_file_is_one_recording() {
    let setup = steel_setup();
    let a = traces_of(&setup, &[3, 4], "data/interface_03.csv");
    let b = traces_of(&setup, &[4, 5], "data/interface_04.csv");
    let set = RecordingSet::per_file(vec![a.clone(), b.clone()]).unwrap();
    assert_eq!(set.recordings().len(), 2);
    assert_eq!(set.recordings()[1].name, "interface_04");
    let reduced = reduce_recordings(&set, &setup, &quick()).unwrap();
    let obs = &reduced.observations;
    assert!(obs.has_recording_column());
    assert_eq!(obs.recording_names(), ["interface_03", "interface_04"]);
    // Contact 3 from recording 1, contact 4 from recording 2, never across them; bead 4
    // is filmed in both and gives a peak in each.
    let r = obs.recordings();
    let contacts = |i: usize| -> Vec<usize> {
        r[i].iter()
            .filter(|(_, o)| o.kind == ObservationKind::ArrivalTime)
            .map(|(_, o)| o.index)
            .collect()
    };
    assert_eq!(contacts(0), [3]);
    assert_eq!(contacts(1), [4]);
    let k = ObservationKind::PeakDisplacement;
    assert!(r[0].get(k, 4).is_some() && r[1].get(k, 4).is_some());
    // The first recording reduces as it would alone with its own seed, keyed by its
    // name.
    let own = ReduceSettings {
        seed: beadfit::reduce::recording_seed(quick().seed, "interface_03"),
        ..quick()
    };
    let alone = reduce(&a, &setup, &own).unwrap();
    assert_eq!(r[0].len(), alone.observations.len());
    for ((_, x), y) in r[0].iter().zip(alone.observations.iter()) {
        assert_eq!(x, y);
    }

    // Same strike: merged, as before recordings existed.
    let merged = RecordingSet::same_strike(vec![a, b], N).unwrap();
    let reduced = reduce_recordings(&merged, &setup, &quick()).unwrap();
    assert!(!reduced.observations.has_recording_column());
    assert_eq!(reduced.observations.recording_count(), 1);
}

#[test]
fn a_contact_mixing_recordings_is_refused_naming_both() {
    let setup = steel_setup();
    let a = traces_of(&setup, &[2, 3], "rec_a.csv");
    let b = traces_of(&setup, &[4, 5], "rec_b.csv");
    let set = RecordingSet::per_file(vec![a, b]).unwrap();
    let settings = ReduceSettings {
        contacts: Some(vec![2, 3, 4]),
        ..quick()
    };
    let e = reduce_recordings(&set, &setup, &settings).unwrap_err();
    let text = e.to_string();
    assert!(
        matches!(
            &e,
            ReduceError::Recordings(DatasetError::ContactAcrossRecordings(m))
                if m.contact == 3 && m.left_recording == "rec_a" && m.right_recording == "rec_b"
        ),
        "{e:?}"
    );
    assert!(
        text.contains("\"rec_a\"") && text.contains("\"rec_b\"") && text.contains("contact 3"),
        "{text}"
    );
    assert!(
        text.contains("rec_a.csv") && text.contains("rec_b.csv"),
        "{text}"
    );
}

#[test]
fn a_recording_named_twice_is_refused_naming_both_files() {
    let setup = steel_setup();
    let a = traces_of(&setup, &[2, 3], "day1/traces.csv");
    let b = traces_of(&setup, &[3, 4], "day2/traces.csv");
    let e = RecordingSet::per_file(vec![a, b]).unwrap_err();
    let text = e.to_string();
    assert!(
        matches!(&e, DatasetError::RecordingNamedTwice { name, .. } if name == "traces"),
        "{e:?}"
    );
    assert!(
        text.contains("day1/traces.csv") && text.contains("day2/traces.csv"),
        "{text}"
    );
    // A stem that cannot name a recording.
    let c = traces_of(&setup, &[2, 3], "run 1.csv");
    let e = RecordingSet::per_file(vec![c]).unwrap_err();
    assert!(matches!(e, DatasetError::RecordingFileName { .. }), "{e:?}");
}

#[test]
fn a_recording_with_no_usable_pulse_is_refused_naming_it() {
    let setup = steel_setup();
    let a = traces_of(&setup, &[2, 3], "good.csv");
    // Beads at rest for the whole record: no pulse, no peak.
    let still = parse_traces(
        b"time_s,bead_11,bead_12\n0,0,0\n9e-6,0,0\n1.8e-5,0,0\n2.7e-5,0,0\n3.6e-5,0,0\n",
        Path::new("still.csv"),
        N,
    )
    .unwrap();
    let set = RecordingSet::per_file(vec![a, still]).unwrap();
    let e = reduce_recordings(&set, &setup, &quick()).unwrap_err();
    let text = e.to_string();
    assert!(
        matches!(&e, ReduceError::Recording { name, .. } if name == "still"),
        "{e:?}"
    );
    assert!(
        text.contains("still.csv") && text.contains("no pulse"),
        "{text}"
    );
}

/// Every consumer predicts each row from one simulation, so a file naming two
/// recordings of the same strike (the same observations repeated under two names)
/// fits, samples and predicts like the single-recording file: repeats are data.
#[test]
fn consumers_read_a_multi_recording_file() {
    use beadfit::calibrate::fit::run_fit;
    use beadfit::calibrate::study::Study;
    use beadfit::forward::{ForwardModel, Sampling};
    use beadfit::posterior::{Likelihood, Posterior};
    use beadfit::sample::density::LogDensity;

    let dir = tempfile::tempdir().unwrap();
    let setup = steel_setup();
    std::fs::write(dir.path().join("setup.toml"), setup.to_toml_string()).unwrap();
    let mut req = Vec::new();
    for k in [3, 5, 7] {
        for (kind, sigma) in [
            (ObservationKind::ArrivalTime, 1e-6),
            (ObservationKind::PeakForce, 5.0),
        ] {
            req.push(Observation {
                kind,
                index: k,
                value: 0.0,
                sigma,
            });
        }
    }
    let template = Observations::new(req.clone(), N).unwrap();
    let model = ForwardModel::new(setup.clone(), vec![], &template, Sampling::default()).unwrap();
    let values = model.predict(&[]).unwrap();
    let truth = template.with_values(&values).unwrap();
    let named: Vec<(String, Observation)> = ["strike_a", "strike_b"]
        .iter()
        .flat_map(|r| truth.iter().map(move |o| (r.to_string(), *o)))
        .collect();
    let obs = Observations::with_recordings(named, N).unwrap();
    beadfit::dataset::write_observations(&dir.path().join("observations.csv"), &obs).unwrap();
    std::fs::write(
        dir.path().join("study.toml"),
        r#"name = "two_recordings"
setup = "setup.toml"
observations = "observations.csv"
[[parameter]]
target = "material.chrome_steel.youngs_modulus"
bounds = [1.0e11, 4.0e11]
start = 2.3e11
prior = { distribution = "uniform" }
"#,
    )
    .unwrap();
    let study = Study::from_path(dir.path().join("study.toml")).unwrap();
    assert_eq!(study.observations.recording_count(), 2);
    let warning = study.recordings_warning().unwrap();
    assert!(warning.contains("2 recordings"), "{warning}");
    assert_eq!(study.observations.len(), 12);
    let report = run_fit(&study).unwrap();
    let e = report.parameters[0].estimate;
    assert!(((e - 210e9) / 210e9).abs() < 1e-4, "E = {e}");
    assert!(report.chi_square < 1e-3, "chi-square {}", report.chi_square);
    let post = Posterior::new(&study, Likelihood::default()).unwrap();
    let y = vec![0.0; post.dim()];
    assert!(post.log_density(&y).unwrap().log_density.is_finite());
}

/// `beadfit observe a.csv b.csv`: one recording per file (the recording column);
/// `--same-strike`: one merged recording, the four-column file.
#[test]
fn observe_names_recordings_by_file_unless_same_strike() {
    let dir = tempfile::tempdir().unwrap();
    let setup = steel_setup();
    std::fs::write(dir.path().join("setup.toml"), setup.to_toml_string()).unwrap();
    for (name, beads) in [("interface_03", [3, 4]), ("interface_04", [4, 5])] {
        let t = traces_of(&setup, &beads, name);
        beadfit::dataset::write_traces(&dir.path().join(format!("{name}.csv")), &t).unwrap();
    }
    let bin = env!("CARGO_BIN_EXE_beadfit");
    let run = |extra: &[&str], out: &str| {
        let mut args = vec!["observe", "interface_03.csv", "interface_04.csv"];
        args.extend(extra);
        args.extend(["--setup", "setup.toml", "--out", out]);
        let o = std::process::Command::new(bin)
            .args(&args)
            .current_dir(dir.path())
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        std::fs::read_to_string(dir.path().join(out)).unwrap()
    };
    let per_file = run(&[], "per_file.csv");
    assert!(per_file.starts_with("recording,kind,index,value,sigma\ninterface_03,"));
    assert!(per_file.contains("\ninterface_04,arrival_time_s,4,"));
    let merged = run(&["--same-strike"], "merged.csv");
    assert!(merged.starts_with("kind,index,value,sigma\n"));
    // The same file twice is one recording named twice.
    let o = std::process::Command::new(bin)
        .args([
            "observe",
            "interface_03.csv",
            "./interface_03.csv",
            "--setup",
            "setup.toml",
            "--out",
            "x.csv",
        ])
        .current_dir(dir.path())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("named twice"), "{err}");
}

/// Calibrated on a model (`observe --at`), a recording the model has no point for (a
/// fit whose data had no observation of it) is left out and named; the others are
/// reduced on their model. Any other failure of the model still names its recording.
#[test]
fn a_recording_the_model_does_not_know_is_left_out_and_named() {
    let setup = steel_setup();
    let a = traces_of(&setup, &[3, 4], "data/interface_03.csv");
    let b = traces_of(&setup, &[4, 5], "data/interface_04.csv");
    let set = RecordingSet::per_file(vec![a.clone(), b]).unwrap();
    let model = |rec: &beadfit::dataset::Recording| {
        if rec.name == "interface_03" {
            Ok(rec.traces.clone())
        } else {
            Err(beadfit::reduce::ReduceError::NoModel(format!(
                "no point for {}",
                rec.name
            )))
        }
    };
    let reduced =
        beadfit::reduce::reduce_recordings_at_model(&set, &setup, &quick(), &model).unwrap();
    assert_eq!(reduced.observations.recording_names(), ["interface_03"]);
    assert_eq!(
        reduced.unmodelled,
        [(
            "interface_04".to_string(),
            "no point for interface_04".to_string()
        )]
    );
    let broken =
        |_: &beadfit::dataset::Recording| Err(beadfit::reduce::ReduceError::Model("bad".into()));
    let err = beadfit::reduce::reduce_recordings_at_model(&set, &setup, &quick(), &broken)
        .unwrap_err()
        .to_string();
    assert!(err.contains("interface_03"), "{err}");
}

#[test]
fn recordings_given_in_another_order_give_the_same_observations_to_the_bit() {
    let setup = steel_setup();
    let a = traces_of(&setup, &[3, 4], "data/interface_03.csv");
    let b = traces_of(&setup, &[4, 5], "data/interface_04.csv");
    let c = traces_of(&setup, &[5, 6], "data/interface_05.csv");
    let forward = RecordingSet::per_file(vec![a.clone(), b.clone(), c.clone()]).unwrap();
    let reverse = RecordingSet::per_file(vec![c, a, b]).unwrap();
    let x = reduce_recordings(&forward, &setup, &quick()).unwrap();
    let y = reduce_recordings(&reverse, &setup, &quick()).unwrap();
    assert_eq!(
        x.observations.recording_names(),
        ["interface_03", "interface_04", "interface_05"]
    );
    assert_eq!(
        beadfit::dataset::format_observations(&x.observations),
        beadfit::dataset::format_observations(&y.observations)
    );
    assert_eq!(x.observations.correlations(), y.observations.correlations());
    assert_eq!(x.noise.len(), y.noise.len());
    for (p, q) in x.noise.iter().zip(&y.noise) {
        assert_eq!(p.0, q.0);
        assert_eq!(p.1.to_bits(), q.1.to_bits());
    }
}

/// A file whose times are on its own clock, the trigger's time stated in its preamble, is
/// the same recording: the same frames, the same bootstrap draws, the same observations
/// (to rounding: the times are read as `t + shift` and the shift subtracted).
#[test]
fn times_shifted_by_a_stated_trigger_offset_give_the_same_observations() {
    let setup = steel_setup();
    let read = |shift: f64| {
        let text = traces_text(&setup, &[3, 4], shift);
        let t = parse_traces(text.as_bytes(), Path::new("data/interface_03.csv"), N).unwrap();
        reduce_recordings(&RecordingSet::per_file(vec![t]).unwrap(), &setup, &quick()).unwrap()
    };
    let (x, y) = (read(0.0), read(3.217e-3));
    let (a, b) = (x.observations.as_slice(), y.observations.as_slice());
    assert_eq!(a.len(), b.len());
    assert!(a.len() >= 3, "{} observations", a.len());
    for (p, q) in a.iter().zip(b) {
        assert_eq!((p.kind, p.index), (q.kind, q.index));
        let scale = if p.kind == ObservationKind::ArrivalTime {
            3.217e-3
        } else {
            p.value.abs()
        };
        assert!((p.value - q.value).abs() <= 1e-12 * scale, "{p:?} {q:?}");
        assert!((p.sigma - q.sigma).abs() <= 1e-9 * p.sigma, "{p:?} {q:?}");
    }
    // Without the statement the times are read as written.
    let text = traces_text(&setup, &[3, 4], 3.217e-3).replace("# trigger_time_s", "# noted");
    let t = parse_traces(text.as_bytes(), Path::new("data/interface_03.csv"), N).unwrap();
    assert!((t.time_s()[0] - 3.217e-3).abs() < 1e-15);
}

#[test]
fn a_recording_s_seed_is_keyed_by_its_name_not_its_position() {
    use beadfit::reduce::recording_seed;
    assert_eq!(
        recording_seed(1, "interface_03"),
        recording_seed(1, "interface_03")
    );
    assert_ne!(
        recording_seed(1, "interface_03"),
        recording_seed(1, "interface_04")
    );
    assert_ne!(
        recording_seed(1, "interface_03"),
        recording_seed(2, "interface_03")
    );
}
