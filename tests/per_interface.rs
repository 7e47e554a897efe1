//! The paper's protocol in virtual experiments: one strike per interface, each with its
//! own speed, trigger delay and frame phase (docs/model.md, "The experiment's protocol").

use beadfit::dataset::{read_observations, read_traces, ObservationKind};
use beadfit::setup::Setup;
use beadfit::synth::{
    synthesize, synthesize_per_interface, write_per_interface_dataset, PerInterfaceDataset,
    PerInterfaceSettings, Protocol, SynthSettings,
};

const N: usize = 12;

fn setup() -> Setup {
    let text = std::fs::read_to_string(format!(
        "{}/data/setups/steel_chain.toml",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap()
    .replace("beads = 47", &format!("beads = {N}"))
    .replace("duration = 2.0e-3", "duration = 4.0e-4");
    Setup::from_toml_str(&text, "steel12.toml").unwrap()
}

fn settings(seed: u64) -> SynthSettings {
    SynthSettings {
        seed,
        protocol: Protocol::PerInterface(PerInterfaceSettings {
            trigger_force: 50.0,
            ..PerInterfaceSettings::default()
        }),
        ..SynthSettings::default()
    }
}

fn run(seed: u64) -> PerInterfaceDataset {
    synthesize_per_interface(&setup(), &settings(seed)).unwrap()
}

#[test]
fn every_interface_is_its_own_strike() {
    let data = run(7);
    let fps = SynthSettings::default().camera.frame_rate_hz;
    let truth = &data.truth;
    assert_eq!(data.recordings.len(), N - 1);
    assert_eq!(truth.recordings.len(), N - 1);
    for (i, ((name, traces), r)) in data.recordings.iter().zip(&truth.recordings).enumerate() {
        let iface = i + 1;
        assert_eq!(name, &format!("interface_{iface:02}"));
        assert_eq!(r.name, *name);
        // Two beads per recording: the interface's.
        assert_eq!(
            traces.bead_indices().collect::<Vec<_>>(),
            [iface, iface + 1]
        );
        assert_eq!(r.beads, [iface, iface + 1]);
        // The recording's clock starts at its first frame.
        assert_eq!(traces.time_s()[0], 0.0);
        assert!((0.0..1.0 / fps).contains(&r.frame_phase_s), "{r:?}");
        assert!(r.trigger_delay_s > 0.0 && r.trigger_delay_s < 5e-6, "{r:?}");
        assert_eq!(r.time_origin_s, r.trigger_delay_s + r.frame_phase_s);
        // Contact `iface` is observed in this recording, and only there (within four
        // contacts of the wall the reflection overtakes the incident pulse inside twice
        // its window, and the reduction leaves such a pulse out as ambiguous).
        let group = data.observations.recording(name).unwrap();
        if iface + 4 < N {
            assert!(
                group.get(ObservationKind::ArrivalTime, iface).is_some(),
                "{name}"
            );
        }
        for (_, o) in group.iter() {
            match o.kind.index_kind() {
                beadfit::dataset::IndexKind::Contact => {
                    assert!(
                        o.index == iface || (o.index == N && iface == N - 1),
                        "{o:?}"
                    )
                }
                beadfit::dataset::IndexKind::Bead => assert!(r.beads.contains(&o.index)),
                beadfit::dataset::IndexKind::Chain => {}
            }
        }
        // The noise-free truth on the recording's clock agrees with the measurement.
        let Some(measured) = group.get(ObservationKind::ArrivalTime, iface) else {
            continue;
        };
        let exact = r
            .noise_free_observations
            .iter()
            .find(|o| o.kind == ObservationKind::ArrivalTime && o.index == iface)
            .unwrap();
        let z = (measured.value - exact.value) / measured.sigma;
        assert!(z.abs() < 6.0, "{name}: arrival off by {z} sd");
    }
    // Speeds differ from strike to strike, around the nominal 1.49 m/s.
    let mut speeds: Vec<f64> = truth
        .recordings
        .iter()
        .map(|r| r.striker_velocity)
        .collect();
    let mean = speeds.iter().sum::<f64>() / speeds.len() as f64;
    assert!((mean - 1.49).abs() < 0.1, "mean speed {mean}");
    speeds.sort_by(f64::total_cmp);
    assert!(speeds.windows(2).all(|w| w[0] < w[1]), "{speeds:?}");
    // The same threshold fires sooner on a faster strike (trigger ~ V^(-1/5) t(F V^(-6/5))).
    let mut by_speed: Vec<(f64, f64)> = truth
        .recordings
        .iter()
        .map(|r| (r.striker_velocity, r.trigger_delay_s))
        .collect();
    by_speed.sort_by(|a, b| a.0.total_cmp(&b.0));
    assert!(by_speed.windows(2).all(|w| w[1].1 < w[0].1), "{by_speed:?}");
    // The phases are spread over the frame period.
    let phases: Vec<f64> = truth.recordings.iter().map(|r| r.frame_phase_s).collect();
    let spread = phases.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
        - phases.iter().cloned().fold(f64::INFINITY, f64::min);
    assert!(spread > 0.5 / fps, "{phases:?}");
}

#[test]
fn reproducible_from_the_seed_and_independent_of_threads() {
    let a = run(11);
    let b = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| run(11));
    assert_eq!(a.observations, b.observations);
    assert_eq!(
        serde_json::to_string(&a.truth).unwrap(),
        serde_json::to_string(&b.truth).unwrap()
    );
    for ((na, ta), (nb, tb)) in a.recordings.iter().zip(&b.recordings) {
        assert_eq!((na, ta), (nb, tb));
    }
    let c = run(12);
    assert_ne!(
        a.truth.recordings[0].striker_velocity,
        c.truth.recordings[0].striker_velocity
    );
}

#[test]
fn the_dataset_folder_holds_one_traces_file_per_recording() {
    let dir = tempfile::tempdir().unwrap();
    let data = run(3);
    let out = dir.path().join("ds");
    write_per_interface_dataset(&out, &setup(), &data, "test").unwrap();
    for (name, traces) in &data.recordings {
        let read = read_traces(&out.join(format!("{name}.csv")), N).unwrap();
        assert_eq!(&read, traces);
    }
    assert!(!out.join("traces.csv").exists());
    let path = out.join("observations.csv");
    let obs = read_observations(&path, N).unwrap();
    assert!(obs.has_recording_column());
    // With the correlations written beside them, the observations read back whole.
    let companion = beadfit::dataset::correlations_path_for(&path);
    let obs = beadfit::dataset::read_correlations(&companion, obs, &path).unwrap();
    assert!(!obs.correlations().is_empty());
    // And the frames of each recording.
    let windows = beadfit::dataset::windows_path_for(&path);
    let obs = beadfit::dataset::read_windows(&windows, obs, &path).unwrap();
    assert_eq!(obs.windows().len(), N - 1);
    assert_eq!(obs, data.observations);
    assert_eq!(obs.recording_count(), N - 1);
    let text = std::fs::read_to_string(out.join("observations.csv")).unwrap();
    assert!(text.starts_with("recording,kind,index,value,sigma\ninterface_01,"));
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("truth.json")).unwrap()).unwrap();
    assert_eq!(truth["protocol"], "per_interface");
    assert_eq!(truth["recordings"].as_array().unwrap().len(), N - 1);
    for key in ["striker_velocity", "trigger_delay_s", "frame_phase_s"] {
        assert!(truth["recordings"][0][key].is_f64(), "{key}");
    }
    assert_eq!(
        truth["settings"]["protocol"]["per_interface"]["trigger_force"],
        50.0
    );
}

#[test]
fn same_strike_stays_the_default_and_the_protocols_do_not_mix() {
    let s = SynthSettings::default();
    assert!(s.protocol.is_same_strike());
    // The same-strike truth.json has no protocol key (unchanged datasets).
    let v = serde_json::to_value(&s).unwrap();
    assert!(v.get("protocol").is_none(), "{v}");
    assert!(synthesize_per_interface(&setup(), &s).is_err());
    assert!(synthesize(&setup(), &settings(1)).is_err());
    // A trigger force the sensor never reaches is an error naming the recording.
    let high = SynthSettings {
        protocol: Protocol::PerInterface(PerInterfaceSettings {
            trigger_force: 1e9,
            ..PerInterfaceSettings::default()
        }),
        ..SynthSettings::default()
    };
    let e = synthesize_per_interface(&setup(), &high)
        .unwrap_err()
        .to_string();
    assert!(e.contains("never reaches the trigger force"), "{e}");
    let negative = SynthSettings {
        protocol: Protocol::PerInterface(PerInterfaceSettings {
            trigger_force: -1.0,
            ..PerInterfaceSettings::default()
        }),
        ..SynthSettings::default()
    };
    assert!(synthesize_per_interface(&setup(), &negative).is_err());
}

/// One solve rescaled to every strike, sampled on each recording's frame clock, gives
/// the per-interface truth (made with one independent solve per strike): the
/// prediction a per-recording likelihood needs.
#[test]
fn one_rescaled_solve_predicts_every_recording() {
    use beadfit::scaling::{FrameClock, StrikeSet};
    let data = run(5);
    let setup = setup();
    let chain = beadfit::chain::Chain::from_setup(&setup).unwrap();
    let fps = SynthSettings::default().camera.frame_rate_hz;
    let speeds: Vec<f64> = data
        .truth
        .recordings
        .iter()
        .map(|r| r.striker_velocity)
        .collect();
    let sim = beadfit::simulate::SimulationSettings {
        output_interval: 1.0 / (16.0 * fps),
        ..setup.spec().simulation
    };
    let set = StrikeSet::new(&chain, &sim, &speeds).unwrap();
    assert!(set.is_rescaled());
    let ratio = vec![1.0; N];
    let mut compared = 0;
    for r in &data.truth.recordings {
        if !r.spurious_observations.is_empty() {
            continue;
        }
        let group = data.observations.recording(&r.name).unwrap();
        let clock = FrameClock {
            origin_s: r.time_origin_s,
            frame_rate_hz: fps,
            frames: r.frames,
        };
        let motion = set.motion(r.striker_velocity).unwrap();
        // The trigger located on the rescaled solve is the truth's.
        let trigger = motion
            .first_reaching(beadfit::setup::Sensor::default(), 50.0)
            .unwrap()
            .unwrap();
        assert!(
            (trigger - r.trigger_delay_s).abs() < 1e-6 * r.trigger_delay_s,
            "{}: trigger {trigger:e} vs {:e}",
            r.name,
            r.trigger_delay_s
        );
        let pred = motion
            .predict(&group, &clock, &setup.spec().observables, &ratio)
            .unwrap();
        assert_eq!(pred.len(), r.noise_free_observations.len());
        for (p, o) in pred.iter().zip(&r.noise_free_observations) {
            assert!(
                (p - o.value).abs() <= 1e-6 * o.value.abs(),
                "{} {} {}: {p:e} vs {:e}",
                r.name,
                o.kind,
                o.index,
                o.value
            );
            compared += 1;
        }
    }
    assert!(compared > 20, "{compared} observations compared");
}

#[test]
fn several_speeds_film_each_interface_once_per_speed_with_measured_speeds() {
    let one = run(11);
    let mut s = settings(11);
    if let Protocol::PerInterface(p) = &mut s.protocol {
        p.speeds = vec![1.49, 0.9];
        p.interfaces = vec![7, 2, 5];
        p.speed_measurement_sd = 0.01;
    }
    let data = synthesize_per_interface(&setup(), &s).unwrap();
    let names: Vec<&str> = data
        .truth
        .recordings
        .iter()
        .map(|r| r.name.as_str())
        .collect();
    assert_eq!(
        names,
        [
            "v1_interface_02",
            "v1_interface_05",
            "v1_interface_07",
            "v2_interface_02",
            "v2_interface_05",
            "v2_interface_07"
        ]
    );
    for r in &data.truth.recordings {
        let group = if r.name.starts_with("v1") { 1.49 } else { 0.9 };
        assert_eq!(r.nominal_velocity, group);
        // Drawn around its own nominal speed (sd 0.10 m/s), measured to 0.01 m/s.
        assert!((r.striker_velocity - group).abs() < 0.5, "{r:?}");
        let measured = r.measured_velocity.unwrap();
        assert!((measured - r.striker_velocity).abs() < 0.05, "{r:?}");
        assert_ne!(measured, r.striker_velocity);
        // The first speed keeps the one-speed dataset's streams: the same strike.
        if r.nominal_velocity == 1.49 {
            let same = one
                .truth
                .recordings
                .iter()
                .find(|o| o.interface == r.interface)
                .unwrap();
            assert_eq!(same.striker_velocity, r.striker_velocity);
            assert_eq!(same.frame_phase_s, r.frame_phase_s);
        }
    }
    // strikes.csv: one row per recording in the observations, readable by a study.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    write_per_interface_dataset(&out, &setup(), &data, "test").unwrap();
    let text = std::fs::read_to_string(out.join("strikes.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("recording,velocity,sd"));
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), data.observations.recording_names().len());
    for row in rows {
        let cells: Vec<&str> = row.split(',').collect();
        let r = data
            .truth
            .recordings
            .iter()
            .find(|r| r.name == cells[0])
            .unwrap();
        assert_eq!(
            cells[1].parse::<f64>().unwrap(),
            (r.measured_velocity.unwrap() * 1e9).round() / 1e9
        );
        assert_eq!(cells[2].parse::<f64>().unwrap(), 0.01);
    }
    // Interfaces outside the chain are refused.
    if let Protocol::PerInterface(p) = &mut s.protocol {
        p.interfaces = vec![N];
    }
    assert!(synthesize_per_interface(&setup(), &s).is_err());
}
