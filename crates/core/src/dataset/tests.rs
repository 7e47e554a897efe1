//! Tests for `dataset`: the documented examples, every refusal (variant, line and
//! value in the message), round trips, atomic writes, and no panics on any input.

use super::*;
use proptest::prelude::*;

const N: usize = 47;

fn obs_path() -> &'static Path {
    Path::new("data/observations.csv")
}

fn traces_path() -> &'static Path {
    Path::new("data/traces.csv")
}

fn parse_obs(text: &str) -> Result<Observations, DatasetError> {
    parse_observations(text.as_bytes(), obs_path(), N)
}

fn parse_tr(text: &str) -> Result<Traces, DatasetError> {
    parse_traces(text.as_bytes(), traces_path(), N)
}

/// The error message names the file, the line and the offending text.
fn assert_mentions(e: &DatasetError, path: &Path, line: u64, value: &str) {
    let msg = e.to_string();
    assert!(
        msg.starts_with(&format!("{}: line {line}: ", path.display())),
        "message does not name {} line {line}: {msg}",
        path.display()
    );
    assert!(
        msg.contains(value),
        "message does not quote {value:?}: {msg}"
    );
}

const HEADER: &str = "kind,index,value,sigma\n";

fn obs_with_row(row: &str) -> String {
    format!("{HEADER}arrival_time_s,1,1.0e-4,1.0e-6\n{row}\n")
}

// ====================================================================== observations

#[test]
fn reads_the_documented_observations_example() {
    let text = "kind,index,value,sigma
arrival_time_s,10,1.234e-4,2.0e-6
peak_force_n,10,412.0,20.0
peak_displacement_m,22,3.2e-4,5.0e-6
time_to_peak_s,22,1.9e-3,1.0e-5
wave_speed_m_s,0,735.0,10.0
arrival_time_s,3,2.0e-5,2.0e-6
";
    let obs = parse_obs(text).unwrap();
    assert_eq!(obs.len(), 6);
    assert_eq!(obs.n_beads(), N);
    assert_eq!(
        obs.as_slice()[0],
        Observation {
            kind: ObservationKind::ArrivalTime,
            index: 10,
            value: 1.234e-4,
            sigma: 2.0e-6
        }
    );
    let w = obs.get(ObservationKind::WaveSpeed, 0).unwrap();
    assert_eq!((w.value, w.sigma), (735.0, 10.0));
    assert!(obs.get(ObservationKind::WaveSpeed, 1).is_none());
    let arrivals: Vec<usize> = obs
        .of_kind(ObservationKind::ArrivalTime)
        .map(|o| o.index)
        .collect();
    assert_eq!(arrivals, [3, 10]);
    assert_eq!(obs.iter().count(), 6);
    assert_eq!((&obs).into_iter().last().unwrap().index, 3);
}

#[test]
fn observation_kinds_have_names_units_and_index_ranges() {
    let expected = [
        ("arrival_time_s", "s", IndexKind::Contact),
        ("peak_force_n", "N", IndexKind::Contact),
        ("peak_displacement_m", "m", IndexKind::Bead),
        ("time_to_peak_s", "s", IndexKind::Bead),
        ("wave_speed_m_s", "m/s", IndexKind::Chain),
    ];
    for (kind, (name, unit, index_kind)) in ObservationKind::ALL.into_iter().zip(expected) {
        assert_eq!(kind.as_str(), name);
        assert_eq!(kind.to_string(), name);
        assert_eq!(kind.unit(), unit);
        assert_eq!(kind.index_kind(), index_kind);
        assert_eq!(name.parse::<ObservationKind>().unwrap(), kind);
    }
    assert_eq!(ObservationKind::PeakForce.index_range(N), 1..=N);
    assert_eq!(ObservationKind::WaveSpeed.index_range(N), 0..=0);
    let e = "Arrival_Time_s".parse::<ObservationKind>().unwrap_err();
    assert_eq!(e.value, "Arrival_Time_s");
}

#[test]
fn accepts_whitespace_crlf_bom_quotes_and_blank_lines() {
    let text = "\u{feff}kind , index,value, sigma\r\n\r\n  peak_force_n , 47 , 1.5e2 , 3\r\n\"wave_speed_m_s\",0,735,10\r\n   \r\n";
    let obs = parse_obs(text).unwrap();
    assert_eq!(obs.len(), 2);
    assert_eq!(
        obs.get(ObservationKind::PeakForce, 47).unwrap().value,
        150.0
    );
}

#[test]
fn signed_integer_indices_are_integers() {
    let obs = parse_obs(&obs_with_row(
        "wave_speed_m_s,-0,735,10\npeak_force_n,+3,1,1",
    ))
    .unwrap();
    assert!(obs.get(ObservationKind::WaveSpeed, 0).is_some());
    assert!(obs.get(ObservationKind::PeakForce, 3).is_some());
}

#[test]
fn header_only_file_has_no_observations() {
    let obs = parse_obs(HEADER).unwrap();
    assert!(obs.is_empty());
}

#[test]
fn refuses_an_empty_file() {
    for text in ["", "\n\n", "   \n  \r\n", "\u{feff}"] {
        let e = parse_obs(text).unwrap_err();
        assert!(matches!(e, DatasetError::Empty { .. }), "{text:?}: {e:?}");
        let msg = e.to_string();
        assert!(
            msg.contains("data/observations.csv") && msg.contains("empty"),
            "{msg}"
        );
    }
}

#[test]
fn refuses_a_wrong_header() {
    for header in [
        "kind,index,value",
        "kind,index,value,sd",
        "index,kind,value,sigma",
        "kind,index,value,sigma,note",
        "arrival_time_s,1,1.0,0.1",
    ] {
        let e = parse_obs(&format!("{header}\narrival_time_s,1,1.0,0.1\n")).unwrap_err();
        assert!(
            matches!(e, DatasetError::WrongHeader { line: 1, .. }),
            "{e:?}"
        );
        assert_mentions(&e, obs_path(), 1, header);
    }
    // A header after blank lines is reported on its true line.
    let e = parse_obs("\n\nkind,idx,value,sigma\n").unwrap_err();
    assert!(
        matches!(e, DatasetError::WrongHeader { line: 3, .. }),
        "{e:?}"
    );
}

#[test]
fn refuses_rows_with_the_wrong_number_of_cells() {
    for (row, found) in [
        ("arrival_time_s,2,1.0e-4", 3),
        ("arrival_time_s,2,1.0e-4,1e-6,extra", 5),
        ("arrival_time_s,2,1.0e-4,1e-6,", 5),
        ("arrival_time_s", 1),
    ] {
        let e = parse_obs(&obs_with_row(row)).unwrap_err();
        match &e {
            DatasetError::ColumnCount {
                line: 3,
                expected: 4,
                found: f,
                ..
            } => assert_eq!(*f, found),
            other => panic!("{row}: {other:?}"),
        }
        assert_mentions(&e, obs_path(), 3, row);
    }
}

#[test]
fn refuses_unknown_kinds() {
    for kind in ["arrival_time", "Arrival_time_s", "force", ""] {
        let row = format!("{kind},2,1.0,0.1");
        let e = parse_obs(&obs_with_row(&row)).unwrap_err();
        assert!(
            matches!(e, DatasetError::UnknownKind { line: 3, .. }),
            "{e:?}"
        );
        assert_mentions(&e, obs_path(), 3, &format!("{kind:?}"));
        assert!(e.to_string().contains("wave_speed_m_s"), "lists the kinds");
    }
}

#[test]
fn refuses_non_integer_indices() {
    for index in ["2.0", "two", "", "1e1", "0x2", "--1", "+"] {
        let row = format!("peak_force_n,{index},1.0,0.1");
        let e = parse_obs(&obs_with_row(&row)).unwrap_err();
        assert!(
            matches!(e, DatasetError::NonIntegerIndex { line: 3, .. }),
            "{index:?}: {e:?}"
        );
        assert_mentions(&e, obs_path(), 3, &format!("{index:?}"));
    }
}

#[test]
fn refuses_indices_out_of_range() {
    let cases = [
        ("arrival_time_s", "0", 1, N),
        ("arrival_time_s", "48", 1, N),
        ("peak_force_n", "-1", 1, N),
        ("peak_displacement_m", "48", 1, N),
        ("time_to_peak_s", "0", 1, N),
        ("wave_speed_m_s", "1", 0, 0),
        ("peak_force_n", "99999999999999999999999", 1, N),
    ];
    for (kind, index, lo, hi) in cases {
        let row = format!("{kind},{index},1.0,0.1");
        let e = parse_obs(&obs_with_row(&row)).unwrap_err();
        match &e {
            DatasetError::IndexOutOfRange {
                line: 3,
                kind: k,
                min,
                max,
                ..
            } => {
                assert_eq!((k.as_str(), *min, *max), (kind, lo, hi));
            }
            other => panic!("{row}: {other:?}"),
        }
        assert_mentions(&e, obs_path(), 3, index);
        assert!(e.to_string().contains(&format!("{lo}..={hi}")), "{e}");
    }
    // Contact N is the wall contact and is allowed.
    assert!(parse_obs(&obs_with_row("arrival_time_s,47,1.0,0.1")).is_ok());
}

#[test]
fn refuses_values_that_are_not_finite_numbers() {
    for value in ["abc", "", "1.2.3", "1,5"] {
        let row = format!("peak_force_n,2,{value},0.1");
        let e = parse_obs(&obs_with_row(&row)).unwrap_err();
        if value == "1,5" {
            assert!(matches!(e, DatasetError::ColumnCount { .. }));
            continue;
        }
        match &e {
            DatasetError::InvalidNumber {
                line: 3, column, ..
            } => assert_eq!(column, "value"),
            other => panic!("{value:?}: {other:?}"),
        }
        assert_mentions(&e, obs_path(), 3, &format!("{value:?}"));
    }
    for value in ["inf", "-inf", "NaN", "1e400"] {
        let row = format!("peak_force_n,2,{value},0.1");
        let e = parse_obs(&obs_with_row(&row)).unwrap_err();
        match &e {
            DatasetError::NonFiniteValue {
                line: 3, column, ..
            } => assert_eq!(column, "value"),
            other => panic!("{value:?}: {other:?}"),
        }
        assert_mentions(&e, obs_path(), 3, &format!("{value:?}"));
    }
}

#[test]
fn refuses_sigmas_that_are_not_finite_and_positive() {
    for sigma in ["0", "-0.1", "0.0", "-0", "inf", "NaN"] {
        let row = format!("peak_force_n,2,1.0,{sigma}");
        let e = parse_obs(&obs_with_row(&row)).unwrap_err();
        assert!(
            matches!(e, DatasetError::InvalidSigma { line: 3, .. }),
            "{sigma}: {e:?}"
        );
        assert_mentions(&e, obs_path(), 3, &format!("{sigma:?}"));
    }
    let e = parse_obs(&obs_with_row("peak_force_n,2,1.0,")).unwrap_err();
    assert!(matches!(&e, DatasetError::InvalidNumber { column, .. } if column == "sigma"));
    assert_mentions(&e, obs_path(), 3, "sigma \"\"");
}

#[test]
fn refuses_duplicate_kind_and_index() {
    let text = format!(
        "{HEADER}peak_force_n,5,1.0,0.1\narrival_time_s,5,1.0,0.1\n\npeak_force_n,5,2.0,0.1\n"
    );
    let e = parse_obs(&text).unwrap_err();
    match &e {
        DatasetError::DuplicateObservation {
            line: 5,
            kind: ObservationKind::PeakForce,
            index: 5,
            first_line: 2,
            ..
        } => {}
        other => panic!("{other:?}"),
    }
    assert_mentions(&e, obs_path(), 5, "peak_force_n index 5");
    assert!(e.to_string().contains("first on line 2"));
}

#[test]
fn refuses_text_that_is_not_utf8() {
    let mut bytes = HEADER.as_bytes().to_vec();
    bytes.extend_from_slice(b"peak_force_n,2,1.0,0.1\npeak_\xff_n,3,1.0,0.1\n");
    let e = parse_observations(&bytes, obs_path(), N).unwrap_err();
    assert!(matches!(e, DatasetError::NotUtf8 { line: 3, .. }), "{e:?}");
    assert_mentions(&e, obs_path(), 3, "peak_\u{fffd}_n");
}

#[test]
fn reports_true_line_numbers_after_blank_lines_and_quoted_newlines() {
    // A quoted index "3\n" spans lines 5-6 and is trimmed to 3; the bad sigma after a
    // whitespace-only line is on line 8.
    let text = "kind,index,value,sigma\n\n\r\npeak_force_n,2,1.0,0.1\n\"peak_force_n\",\"3\n\",1,1\n   \npeak_force_n,4,1.0,-1\n";
    let e = parse_obs(text).unwrap_err();
    assert!(
        matches!(e, DatasetError::InvalidSigma { line: 8, .. }),
        "{e:?}"
    );
    // A quoted cell spanning lines is reported on the line where its record starts.
    let text = "kind,index,value,sigma\n\n\"peak_force_n\",\"3\nx\",1,1\n";
    let e = parse_obs(text).unwrap_err();
    assert!(
        matches!(e, DatasetError::NonIntegerIndex { line: 3, .. }),
        "{e:?}"
    );
    let text =
        "kind,index,value,sigma\n\n\r\npeak_force_n,2,1.0,0.1\n   \n\npeak_force_n,4,1.0,-1\n";
    let e = parse_obs(text).unwrap_err();
    assert!(
        matches!(e, DatasetError::InvalidSigma { line: 7, .. }),
        "{e:?}"
    );
}

#[test]
fn long_bad_cells_are_quoted_in_part() {
    let long = "x".repeat(10_000);
    let e = parse_obs(&obs_with_row(&format!("{long},1,1,1"))).unwrap_err();
    let msg = e.to_string();
    assert!(msg.len() < 400 && msg.contains("xxx..."), "{}", msg.len());
}

#[test]
fn observations_new_validates_in_memory_data() {
    let ok = Observation {
        kind: ObservationKind::PeakForce,
        index: 3,
        value: 1.0,
        sigma: 0.1,
    };
    assert!(Observations::new(vec![ok], N).is_ok());
    let cases = [
        (
            Observation { index: 0, ..ok },
            ObservationError::IndexOutOfRange {
                kind: ObservationKind::PeakForce,
                index: 0,
                min: 1,
                max: N,
            },
        ),
        (
            Observation {
                value: f64::INFINITY,
                ..ok
            },
            ObservationError::NonFiniteValue {
                kind: ObservationKind::PeakForce,
                index: 3,
                value: f64::INFINITY,
            },
        ),
        (
            Observation { sigma: 0.0, ..ok },
            ObservationError::InvalidSigma {
                kind: ObservationKind::PeakForce,
                index: 3,
                sigma: 0.0,
            },
        ),
    ];
    for (bad, expected) in cases {
        assert_eq!(Observations::new(vec![bad], N).unwrap_err(), expected);
    }
    assert_eq!(
        Observations::new(vec![ok, ok], N).unwrap_err(),
        ObservationError::Duplicate {
            kind: ObservationKind::PeakForce,
            index: 3
        }
    );
    let e = Observations::new(
        vec![Observation {
            kind: ObservationKind::WaveSpeed,
            index: 2,
            ..ok
        }],
        N,
    )
    .unwrap_err();
    assert!(e.to_string().contains("0..=0"), "{e}");
}

#[test]
fn observations_write_then_read_round_trips_bit_for_bit() {
    let items = vec![
        Observation {
            kind: ObservationKind::ArrivalTime,
            index: 47,
            value: 1.234_567_890_123_456_7e-5,
            sigma: 1e-300,
        },
        Observation {
            kind: ObservationKind::PeakForce,
            index: 1,
            value: -0.0,
            sigma: 5e15,
        },
        Observation {
            kind: ObservationKind::WaveSpeed,
            index: 0,
            value: 735.0,
            sigma: 0.1 + 0.2,
        },
        Observation {
            kind: ObservationKind::PeakDisplacement,
            index: 22,
            value: 3.2e-4,
            sigma: f64::MIN_POSITIVE,
        },
    ];
    let obs = Observations::new(items, N).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("observations.csv");
    write_observations(&path, &obs).unwrap();
    let back = read_observations(&path, N).unwrap();
    assert_eq!(back.len(), obs.len());
    for (a, b) in obs.iter().zip(back.iter()) {
        assert_eq!((a.kind, a.index), (b.kind, b.index));
        assert_eq!(a.value.to_bits(), b.value.to_bits());
        assert_eq!(a.sigma.to_bits(), b.sigma.to_bits());
    }
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(
        text.starts_with("kind,index,value,sigma\narrival_time_s,47,"),
        "{text}"
    );
}

#[test]
fn writes_are_atomic_and_leave_no_temporary_files() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("observations.csv");
    std::fs::write(&path, "old contents").unwrap();
    let obs = parse_obs(&obs_with_row("wave_speed_m_s,0,735,10")).unwrap();
    write_observations(&path, &obs).unwrap();
    write_observations(&path, &obs).unwrap();
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(names, ["observations.csv"]);
    assert_eq!(read_observations(&path, N).unwrap(), obs);

    let missing = dir.path().join("no/such/dir/observations.csv");
    let e = write_observations(&missing, &obs).unwrap_err();
    assert!(matches!(e, DatasetError::Write { .. }), "{e:?}");
    assert!(e.to_string().contains("no/such/dir/observations.csv"));
    // A directory where the file should go: the rename fails, the temp file is removed.
    let blocked = dir.path().join("blocked");
    std::fs::create_dir(&blocked).unwrap();
    std::fs::write(blocked.join("inside"), "x").unwrap();
    assert!(write_observations(&blocked, &obs).is_err());
    let count = std::fs::read_dir(dir.path()).unwrap().count();
    assert_eq!(count, 2, "a temporary file was left behind");
}

#[test]
fn reading_a_missing_file_names_it() {
    let e = read_observations(Path::new("/nonexistent/observations.csv"), N).unwrap_err();
    assert!(matches!(e, DatasetError::Read { .. }));
    assert!(e.to_string().contains("/nonexistent/observations.csv"));
    let e = read_traces(Path::new("/nonexistent/traces.csv"), N).unwrap_err();
    assert!(matches!(e, DatasetError::Read { .. }));
}

// ====================================================================== traces

const TRACES: &str = "time_s,bead_2,bead_5,bead_3
0.0,0.0,0.0,
9.0e-6,1.2e-6,,0.0
1.8e-5,4.9e-6,0.0,1.0e-8
";

#[test]
fn reads_the_documented_traces_example() {
    let t = parse_tr(TRACES).unwrap();
    assert_eq!(t.time_s(), [0.0, 9.0e-6, 1.8e-5]);
    assert_eq!(t.bead_indices().collect::<Vec<_>>(), [2, 5, 3]);
    assert_eq!(t.bead(2).unwrap(), [Some(0.0), Some(1.2e-6), Some(4.9e-6)]);
    assert_eq!(t.bead(5).unwrap(), [Some(0.0), None, Some(0.0)]);
    assert_eq!(t.bead(3).unwrap(), [None, Some(0.0), Some(1.0e-8)]);
    assert!(t.bead(4).is_none());
    assert_eq!(t.len(), 3);
    assert!(!t.is_empty());
    assert_eq!(t.path(), Some(traces_path()));
    assert_eq!(t.beads().len(), 3);
}

#[test]
fn a_stated_trigger_time_is_subtracted_from_every_time() {
    let shifted = "# exported by the lab's tracker\n\n# trigger_time_s = 1.0e-3\n\
                   time_s,bead_2\n1.0e-3,0.0\n1.009e-3,1.0e-6\n";
    let t = parse_tr(shifted).unwrap();
    assert_eq!(t.len(), 2);
    assert_eq!(t.time_s()[0], 0.0);
    assert!((t.time_s()[1] - 9e-6).abs() < 1e-18);
    // Other comments are comments (also ones about the trigger); lines keep their
    // numbers in later errors.
    let bad = "# a note = with an equals sign\n# triggered by hand = yes\ntime_s,bead_2\n0.0,x\n";
    assert_mentions(&parse_tr(bad).unwrap_err(), traces_path(), 4, "x");
    // A byte-order mark and CRLF line ends do not hide the statement.
    let bom =
        "\u{feff}# trigger_time_s = 1.0e-3\r\ntime_s,bead_2\r\n1.0e-3,0.0\r\n1.009e-3,0.0\r\n";
    assert_eq!(parse_tr(bom).unwrap().time_s()[0], 0.0);
}

#[test]
fn a_misspelt_or_bad_trigger_comment_is_refused_with_its_line() {
    for (text, line, value) in [
        (
            "# trigger_time = 1e-3\ntime_s,bead_2\n0.0,0.0\n",
            1,
            "trigger_time = 1e-3",
        ),
        (
            "\n# trigger_time_s = soon\ntime_s,bead_2\n0.0,0.0\n",
            2,
            "soon",
        ),
        ("# trigger_time_s = inf\ntime_s,bead_2\n0.0,0.0\n", 1, "inf"),
        (
            "# Trigger_time_s: 1e-3\ntime_s,bead_2\n0.0,0.0\n",
            1,
            "Trigger_time_s: 1e-3",
        ),
        (
            "# trigger time s 1e-3\ntime_s,bead_2\n0.0,0.0\n",
            1,
            "trigger time s 1e-3",
        ),
        // A shift that collapses the microsecond grid.
        (
            "# trigger_time_s = 1e12\ntime_s,bead_2\n0.0,0.0\n9e-6,0.0\n",
            1,
            "1e12",
        ),
    ] {
        let e = parse_tr(text).unwrap_err();
        assert!(matches!(e, DatasetError::BadTraceComment { .. }), "{e}");
        assert_mentions(&e, traces_path(), line, value);
    }
}

#[test]
fn a_stated_exposure_is_read_written_and_refused_when_bad() {
    let text = "# exposure_s = 4.5e-6\ntime_s,bead_2\n0.0,0.0\n9e-6,1e-6\n";
    let t = parse_tr(text).unwrap();
    assert_eq!(t.exposure_s(), Some(4.5e-6));
    // Written back as stated, and read back equal (equality includes the exposure).
    let back = parse_tr(&format_traces(&t)).unwrap();
    assert_eq!(back, t);
    assert_ne!(
        back,
        parse_tr("time_s,bead_2\n0.0,0.0\n9e-6,1e-6\n").unwrap()
    );
    assert_eq!(
        parse_tr("time_s,bead_2\n0.0,0.0\n").unwrap().exposure_s(),
        None
    );
    for (text, value) in [
        (
            "# exposure = 4.5e-6\ntime_s,bead_2\n0.0,0.0\n",
            "exposure = 4.5e-6",
        ),
        (
            "# Exposure_s: 4.5e-6\ntime_s,bead_2\n0.0,0.0\n",
            "Exposure_s: 4.5e-6",
        ),
        ("# exposure_s = -1e-6\ntime_s,bead_2\n0.0,0.0\n", "-1e-6"),
        ("# exposure_s = short\ntime_s,bead_2\n0.0,0.0\n", "short"),
    ] {
        let e = parse_tr(text).unwrap_err();
        assert!(matches!(e, DatasetError::BadTraceComment { .. }), "{e}");
        assert_mentions(&e, traces_path(), 1, value);
    }
    assert!(matches!(
        t.clone().with_exposure(f64::NAN),
        Err(TracesError::BadExposure { .. })
    ));
}

#[test]
fn windows_read_the_exposure_column_when_there_is_one() {
    let obs = Observations::with_recordings(
        vec![(
            "r1".to_string(),
            Observation {
                kind: ObservationKind::ArrivalTime,
                index: 2,
                value: 1e-4,
                sigma: 1e-6,
            },
        )],
        5,
    )
    .unwrap();
    let path = Path::new("obs.windows.csv");
    let obs_path = Path::new("obs.csv");
    let old = "recording,first_time_s,frame_interval_s,frames\nr1,-1e-5,1e-5,40\n";
    let read = parse_windows(old.as_bytes(), path, obs.clone(), obs_path).unwrap();
    assert_eq!(read.window("r1").unwrap().exposure_s, 0.0);
    // Without exposures the file is written in the old form, byte for byte.
    assert_eq!(format_windows(&read), old);
    let new =
        "recording,first_time_s,frame_interval_s,frames,exposure_s\nr1,-1e-5,1e-5,40,4.5e-6\n";
    let read = parse_windows(new.as_bytes(), path, obs.clone(), obs_path).unwrap();
    assert_eq!(read.window("r1").unwrap().exposure_s, 4.5e-6);
    assert_eq!(format_windows(&read), new);
    // An exposure longer than a frame, or a row without the column, is refused by line.
    let long = new.replace("4.5e-6", "2e-5");
    let e = parse_windows(long.as_bytes(), path, obs.clone(), obs_path)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("obs.windows.csv:2") && e.contains("2e-5") && e.contains("exposure_s"),
        "{e}"
    );
    let short = new.replace(",4.5e-6", "");
    let e = parse_windows(short.as_bytes(), path, obs, obs_path).unwrap_err();
    assert!(e.to_string().contains("obs.windows.csv"), "{e}");
}

#[test]
fn header_only_traces_have_no_samples() {
    let t = parse_tr("time_s,bead_1\n").unwrap();
    assert!(t.is_empty());
    assert_eq!(
        t.sample_interval(DEFAULT_SAMPLING_REL_TOL).unwrap_err(),
        SamplingError::TooFewSamples { found: 0 }
    );
}

#[test]
fn refuses_bad_trace_headers() {
    let cases = [
        ("time,bead_2", 1, "time"),
        ("bead_2,time_s", 1, "bead_2"),
        ("time_s,bead_x", 2, "bead_x"),
        ("time_s,bead_", 2, "bead_"),
        ("time_s,bead_02", 2, "bead_02"),
        ("time_s,bead_+2", 2, "bead_+2"),
        ("time_s,Bead_2", 2, "Bead_2"),
        ("time_s,bead_2,", 3, ""),
        ("time_s,bead_2,bead_0", 3, "bead_0"),
        ("time_s,bead_48", 2, "bead_48"),
        ("time_s,bead_99999999999999999999999", 2, "bead_9999"),
    ];
    for (header, column, value) in cases {
        let e = parse_tr(&format!("{header}\n0,1\n")).unwrap_err();
        match &e {
            DatasetError::BadTraceHeader {
                line: 1, column: c, ..
            } => assert_eq!(*c, column, "{header}"),
            other => panic!("{header}: {other:?}"),
        }
        assert_mentions(&e, traces_path(), 1, value);
        assert!(e.to_string().contains(&format!("column {column}")), "{e}");
    }
    let e = parse_tr("time_s,bead_48\n").unwrap_err();
    assert!(e.to_string().contains("out of range 1..=47"), "{e}");
}

#[test]
fn refuses_a_bead_named_twice() {
    let e = parse_tr("time_s,bead_2,bead_3,bead_2\n0,1,2,3\n").unwrap_err();
    match &e {
        DatasetError::DuplicateBead {
            line: 1,
            column: 4,
            bead: 2,
            first_column: 2,
            ..
        } => {}
        other => panic!("{other:?}"),
    }
    assert_mentions(&e, traces_path(), 1, "\"bead_2\"");
}

#[test]
fn refuses_traces_without_bead_columns_or_header() {
    let e = parse_tr("time_s\n0.0\n").unwrap_err();
    assert!(
        matches!(e, DatasetError::NoBeadColumns { line: 1, .. }),
        "{e:?}"
    );
    assert!(e.to_string().starts_with("data/traces.csv: line 1: "));
    for text in ["", "\r\n\n"] {
        let e = parse_tr(text).unwrap_err();
        assert!(matches!(e, DatasetError::Empty { .. }), "{e:?}");
    }
}

#[test]
fn refuses_non_monotonic_time() {
    for (t3, line) in [("1.0e-5", 4), ("9.0e-6", 4), ("-1", 4)] {
        let text = format!("time_s,bead_2\n0,0\n1.0e-5,0\n{t3},0\n");
        let e = parse_tr(&text).unwrap_err();
        match &e {
            DatasetError::NonMonotonicTime {
                line: l, previous, ..
            } => {
                assert_eq!((*l, previous.as_str()), (line, "1.0e-5"))
            }
            other => panic!("{t3}: {other:?}"),
        }
        assert_mentions(&e, traces_path(), line, &format!("{t3:?}"));
        assert!(e.to_string().contains("\"1.0e-5\""));
    }
}

#[test]
fn refuses_times_that_are_not_finite_numbers() {
    for t in ["inf", "NaN", "-inf"] {
        let e = parse_tr(&format!("time_s,bead_2\n0,0\n{t},0\n")).unwrap_err();
        assert!(
            matches!(e, DatasetError::NonFiniteTime { line: 3, .. }),
            "{e:?}"
        );
        assert_mentions(&e, traces_path(), 3, &format!("{t:?}"));
    }
    for t in ["", "t0", "1.0s"] {
        let e = parse_tr(&format!("time_s,bead_2\n0,0\n{t},0\n")).unwrap_err();
        match &e {
            DatasetError::InvalidNumber {
                line: 3, column, ..
            } => assert_eq!(column, "time_s"),
            other => panic!("{t:?}: {other:?}"),
        }
        assert_mentions(&e, traces_path(), 3, &format!("time_s {t:?}"));
    }
}

#[test]
fn refuses_bead_cells_that_are_neither_empty_nor_finite_numbers() {
    for cell in ["abc", "1.2.3", "1e-6m", "-"] {
        let e = parse_tr(&format!("time_s,bead_2,bead_7\n0,0,0\n1e-5,0,{cell}\n")).unwrap_err();
        match &e {
            DatasetError::InvalidNumber {
                line: 3, column, ..
            } => assert_eq!(column, "bead_7"),
            other => panic!("{cell:?}: {other:?}"),
        }
        assert_mentions(&e, traces_path(), 3, &format!("bead_7 {cell:?}"));
    }
    for cell in ["inf", "NaN"] {
        let e = parse_tr(&format!("time_s,bead_2,bead_7\n0,0,0\n1e-5,0,{cell}\n")).unwrap_err();
        assert!(
            matches!(&e, DatasetError::NonFiniteValue { line: 3, column, .. } if column == "bead_7"),
            "{e:?}"
        );
        assert_mentions(&e, traces_path(), 3, &format!("{cell:?}"));
    }
}

#[test]
fn refuses_trace_rows_with_the_wrong_number_of_cells() {
    for (row, found) in [("1e-5,0", 2), ("1e-5,0,0,0", 4), ("1e-5", 1)] {
        let e = parse_tr(&format!("time_s,bead_2,bead_3\n0,0,0\n{row}\n")).unwrap_err();
        match &e {
            DatasetError::ColumnCount {
                line: 3,
                expected: 3,
                found: f,
                ..
            } => assert_eq!(*f, found),
            other => panic!("{row}: {other:?}"),
        }
        assert_mentions(&e, traces_path(), 3, row);
    }
}

#[test]
fn sample_interval_of_a_uniform_grid_is_its_step() {
    // 111,111 frames/s, times written to 1e-12 s.
    let dt = 1.0 / 111_111.0;
    let mut text = String::from("time_s,bead_2\n");
    for i in 0..1000 {
        text.push_str(&format!("{:.12},{}\n", i as f64 * dt, 1e-6 * i as f64));
    }
    let t = parse_tr(&text).unwrap();
    let step = t.sample_interval(DEFAULT_SAMPLING_REL_TOL).unwrap();
    assert!((step / dt - 1.0).abs() < 1e-9, "{step}");
}

#[test]
fn sample_interval_names_the_line_where_the_spacing_deviates() {
    // A dropped frame between the samples on lines 5 and 7 (line 6 is blank).
    let text = "time_s,bead_2\n0,0\n1e-5,0\n2e-5,0\n3e-5,0\n\n5e-5,0\n6e-5,0\n";
    let t = parse_tr(text).unwrap();
    let e = t.sample_interval(1e-2).unwrap_err();
    match &e {
        SamplingError::NonUniform {
            location: Some(loc),
            sample: 4,
            spacing,
            expected,
            ..
        } => {
            assert_eq!(loc.line, 7);
            assert_eq!(loc.path, traces_path());
            assert!((spacing - 2e-5).abs() < 1e-15 && (expected - 1e-5).abs() < 1e-15);
        }
        other => panic!("{other:?}"),
    }
    let msg = e.to_string();
    assert!(msg.starts_with("data/traces.csv: line 7: "), "{msg}");
    assert!(msg.contains("0.00002"), "{msg}");
}

#[test]
fn sample_interval_of_in_memory_traces_names_the_sample() {
    let t = Traces::new(vec![0.0, 1.0, 2.0, 3.5, 4.5], vec![(1, vec![None; 5])], N).unwrap();
    let e = t.sample_interval(0.01).unwrap_err();
    assert!(matches!(
        e,
        SamplingError::NonUniform {
            location: None,
            sample: 3,
            ..
        }
    ));
    assert!(
        e.to_string()
            .starts_with("time step of 1.5 s before sample 3"),
        "{e}"
    );
    assert_eq!(t.sample_interval(0.6).unwrap(), 1.125);
    for bad in [-0.1, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            t.sample_interval(bad),
            Err(SamplingError::InvalidTolerance { .. })
        ));
    }
    let one = Traces::new(vec![0.0], vec![(1, vec![Some(0.0)])], N).unwrap();
    assert_eq!(
        one.sample_interval(0.1).unwrap_err(),
        SamplingError::TooFewSamples { found: 1 }
    );
}

#[test]
fn traces_new_validates_in_memory_data() {
    let t = || vec![0.0, 1.0];
    let s = || vec![Some(0.0), None];
    let cases = [
        (t(), vec![], TracesError::NoBeads),
        (
            t(),
            vec![(0, s())],
            TracesError::BeadOutOfRange {
                bead: 0,
                n_beads: N,
            },
        ),
        (
            t(),
            vec![(48, s())],
            TracesError::BeadOutOfRange {
                bead: 48,
                n_beads: N,
            },
        ),
        (
            t(),
            vec![(2, s()), (2, s())],
            TracesError::DuplicateBead { bead: 2 },
        ),
        (
            t(),
            vec![(2, vec![None])],
            TracesError::LengthMismatch {
                bead: 2,
                expected: 2,
                found: 1,
            },
        ),
        (
            vec![0.0, f64::NAN],
            vec![(2, s())],
            TracesError::NonFiniteTime {
                sample: 1,
                value: f64::NAN,
            },
        ),
        (
            vec![1.0, 1.0],
            vec![(2, s())],
            TracesError::NonMonotonicTime {
                sample: 1,
                value: 1.0,
                previous: 1.0,
            },
        ),
        (
            t(),
            vec![(2, vec![None, Some(f64::INFINITY)])],
            TracesError::NonFiniteValue {
                bead: 2,
                sample: 1,
                value: f64::INFINITY,
            },
        ),
    ];
    for (times, beads, expected) in cases {
        let e = Traces::new(times, beads, N).unwrap_err();
        // NaN != NaN, so compare the Debug forms.
        assert_eq!(format!("{e:?}"), format!("{expected:?}"));
    }
}

#[test]
fn traces_write_then_read_round_trips_bit_for_bit() {
    let times: Vec<f64> = (0..50).map(|i| i as f64 / 111_111.0).collect();
    let series = |k: f64| -> Vec<Option<f64>> {
        (0..50)
            .map(|i| (i % 7 != 3).then(|| k * (i as f64 * 0.37).sin() * 1e-4))
            .collect()
    };
    let t = Traces::new(
        times,
        vec![(22, series(1.0)), (3, series(-2.5)), (47, vec![None; 50])],
        N,
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("traces.csv");
    write_traces(&path, &t).unwrap();
    let back = read_traces(&path, N).unwrap();
    assert_eq!(back, t);
    for ((_, a), (_, b)) in t.beads().iter().zip(back.beads()) {
        for (x, y) in a.iter().zip(b) {
            assert_eq!(x.map(f64::to_bits), y.map(f64::to_bits));
        }
    }
    assert_eq!(back.path(), Some(path.as_path()));
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(
        text.starts_with("time_s,bead_22,bead_3,bead_47\n0,"),
        "{text}"
    );
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

// ====================================================================== properties

fn token() -> impl Strategy<Value = &'static str> {
    prop::sample::select(vec![
        "kind",
        "index",
        "value",
        "sigma",
        "time_s",
        "bead_2",
        "bead_47",
        "bead_0",
        "bead_02",
        "arrival_time_s",
        "peak_force_n",
        "wave_speed_m_s",
        "time_to_peak_s",
        "0",
        "1",
        "2",
        "47",
        "48",
        "-1",
        "1.5",
        "1e-6",
        "-0",
        "inf",
        "NaN",
        "",
        " ",
        ",",
        ",",
        ",",
        "\n",
        "\n",
        "\r\n",
        "\"",
        "\u{feff}",
        "\u{fffd}",
        "99999999999999999999999",
    ])
}

/// Free-form text from the formats' own tokens.
fn csv_like() -> impl Strategy<Value = String> {
    prop::collection::vec(token(), 0..60).prop_map(|t| t.concat())
}

fn number() -> impl Strategy<Value = String> {
    prop_oneof![
        8 => any::<f64>().prop_map(|v| format!("{v}")),
        4 => (-1.0e-3f64..1.0e-3).prop_map(|v| format!("{v:e}")),
        1 => prop::sample::select(vec!["", "inf", "NaN", "x", "0", "-0", "1e400"]).prop_map(String::from),
    ]
}

/// An observations file whose rows are mostly well formed, so that parses succeed
/// often and every row check is reached.
fn observations_text() -> impl Strategy<Value = String> {
    let kind = prop::sample::select(vec![
        "arrival_time_s",
        "peak_force_n",
        "peak_displacement_m",
        "time_to_peak_s",
        "wave_speed_m_s",
        "wave_speed_m_s",
        "force",
    ]);
    let index = prop_oneof![
        8 => (0usize..=48).prop_map(|i| i.to_string()),
        1 => prop::sample::select(vec!["-1", "1.0", "", "x"]).prop_map(String::from),
    ];
    let row =
        (kind, index, number(), number(), 0u8..20).prop_map(|(k, i, v, s, shape)| match shape {
            0 => format!("{k},{i},{v}"),
            1 => format!("{k},{i},{v},{s},"),
            _ => format!("{k},{i},{v},{s}"),
        });
    prop::collection::vec(row, 0..8).prop_map(|rows| {
        let mut text = String::from("kind,index,value,sigma\n");
        for r in rows {
            text.push_str(&r);
            text.push('\n');
        }
        text
    })
}

/// A traces file with a mostly valid header and mostly well-formed rows.
fn traces_text() -> impl Strategy<Value = String> {
    let bead = prop_oneof![
        10 => (1usize..=47).prop_map(|b| format!("bead_{b}")),
        1 => prop::sample::select(vec!["bead_0", "bead_48", "bead_02", "x"]).prop_map(String::from),
    ];
    (prop::collection::vec(bead, 0..4), 0usize..10, any::<u64>())
        .prop_flat_map(|(beads, n_rows, _)| {
            let width = beads.len();
            let cell = prop_oneof![4 => number(), 1 => Just(String::new())];
            let row = (
                0.0f64..1.0,
                prop::collection::vec(cell, width..=width + usize::from(width == 3)),
            );
            (Just(beads), prop::collection::vec(row, n_rows..=n_rows))
        })
        .prop_map(|(beads, rows)| {
            let mut text = String::from("time_s");
            for b in &beads {
                text.push(',');
                text.push_str(b);
            }
            text.push('\n');
            let mut t = 0.0;
            for (dt, cells) in rows {
                // Mostly increasing times; dt < 0.1 occasionally repeats or reverses.
                t += dt - 0.1;
                text.push_str(&format!("{t}"));
                for c in cells {
                    text.push(',');
                    text.push_str(&c);
                }
                text.push('\n');
            }
            text
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1000))]

    /// Neither parser panics on arbitrary bytes.
    #[test]
    fn parsers_never_panic_on_arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        let _ = parse_observations(&bytes, obs_path(), N);
        let _ = parse_traces(&bytes, traces_path(), N);
    }

    /// Neither parser panics on arbitrary text; messages always name the file.
    #[test]
    fn parsers_never_panic_on_arbitrary_text(text in "(?s).{0,300}") {
        if let Err(e) = parse_obs(&text) {
            prop_assert!(e.to_string().starts_with("data/observations.csv: "));
        }
        if let Err(e) = parse_tr(&text) {
            prop_assert!(e.to_string().starts_with("data/traces.csv: "));
        }
    }

    /// On CSV-like text built from the formats' own tokens (which reaches the row
    /// checks), neither parser panics, and whatever parses round-trips.
    #[test]
    fn csv_like_text_parses_or_is_refused_and_round_trips(
        body in csv_like(),
        obs_header in any::<bool>(),
    ) {
        let header = if obs_header { "kind,index,value,sigma\n" } else { "time_s,bead_2,bead_47\n" };
        let text = format!("{header}{body}");
        if let Ok(obs) = parse_obs(&text) {
            let again = parse_obs(&format_observations(&obs)).unwrap();
            prop_assert_eq!(again, obs);
        }
        if let Ok(t) = parse_tr(&text) {
            let again = parse_tr(&format_traces(&t)).unwrap();
            prop_assert_eq!(again, t);
        }
    }

    /// Mostly well-formed files: no panic, and whatever parses round-trips exactly.
    #[test]
    fn structured_files_parse_or_are_refused_and_round_trip(
        obs_text in observations_text(),
        traces_text in traces_text(),
    ) {
        if let Ok(obs) = parse_obs(&obs_text) {
            let again = parse_obs(&format_observations(&obs)).unwrap();
            prop_assert_eq!(again, obs);
        }
        if let Ok(t) = parse_tr(&traces_text) {
            let again = parse_tr(&format_traces(&t)).unwrap();
            prop_assert_eq!(again, t);
        }
    }

    /// Any valid set of observations survives format -> parse exactly.
    #[test]
    fn valid_observations_round_trip(
        rows in prop::collection::btree_map(
            (0usize..5, 0usize..=N),
            (any::<f64>(), 1e-300f64..1e300),
            0..40,
        ),
    ) {
        let items: Vec<Observation> = rows
            .into_iter()
            .map(|((k, i), (value, sigma))| {
                let kind = ObservationKind::ALL[k];
                let index = if kind == ObservationKind::WaveSpeed { 0 } else { i.max(1) };
                let value = if value.is_finite() { value } else { 1.0 };
                Observation { kind, index, value, sigma }
            })
            .collect();
        let mut seen = std::collections::BTreeSet::new();
        let items: Vec<_> = items.into_iter().filter(|o| seen.insert((o.kind, o.index))).collect();
        let obs = Observations::new(items, N).unwrap();
        let back = parse_obs(&format_observations(&obs)).unwrap();
        for (a, b) in obs.iter().zip(back.iter()) {
            prop_assert_eq!(a.value.to_bits(), b.value.to_bits());
            prop_assert_eq!(a.sigma.to_bits(), b.sigma.to_bits());
        }
        prop_assert_eq!(back, obs);
    }
}
