//! Recordings with their own time base: frame numbers in file names, dropped
//! frames, Phantom .cine files against the same frames exported as PNG.

use beadfit::measure::cine::{time64, time64_offset, write_cine, CineFile, CineWriteSpec};
use beadfit::measure::recording::{
    measure_recording, metadata_path, read_indexed_frames, TimingOptions,
};
use beadfit::measure::{
    write_frames, BitDepth, Camera, CameraSettings, DisplacementTraces, ExtractionSettings,
    FrameFileFormat, InterfaceGeometry,
};
use rand::SeedableRng;
use std::path::Path;
use std::process::Command;

/// Writes each frame as `frame_<number>.png` (numbers may be negative).
fn write_numbered_pngs(dir: &Path, frames: &[(i64, beadfit::measure::Frame)]) {
    std::fs::create_dir_all(dir).unwrap();
    for (number, frame) in frames {
        let tmp = dir.join(format!(".one-{number}"));
        write_frames(&tmp, std::slice::from_ref(frame), FrameFileFormat::Png).unwrap();
        std::fs::rename(
            tmp.join("frame_00000.png"),
            dir.join(format!("frame_{number:05}.png")),
        )
        .unwrap();
        std::fs::remove_dir(&tmp).unwrap();
    }
}

#[test]
fn a_cine_file_and_its_frames_exported_as_png_should_give_the_same_traces() {
    // A virtual-camera film of two beads moving apart and back (16-bit frames).
    let rate = 111_111.0;
    let camera = Camera::new(
        CameraSettings {
            bit_depth: BitDepth::Sixteen,
            ..CameraSettings::default()
        },
        InterfaceGeometry::default(),
    )
    .unwrap();
    let n = 60;
    let time: Vec<f64> = (0..n).map(|k| k as f64 / rate).collect();
    let pulse = |t: f64, t0: f64| 3e-5 * (-((t - t0) * 4e4).powi(2)).exp();
    let motion = DisplacementTraces::new(
        time.clone(),
        time.iter().map(|&t| pulse(t, 2.0e-4)).collect(),
        time.iter().map(|&t| pulse(t, 2.6e-4)).collect(),
    )
    .unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let frames = camera.render_sequence(&motion, &mut rng).unwrap().frames;
    assert_eq!(frames.len(), n);

    // As a cine: image numbers -20..40 from the trigger, stamps exact on the grid.
    let first_no = -20i32;
    let trigger = 1_700_000_000.25;
    let tmp = tempfile::tempdir().unwrap();
    let cine_path = tmp.path().join("interface_03.cine");
    let stamps = (0..n)
        .map(|k| time64_offset(time64(trigger), f64::from(first_no + k as i32) / rate))
        .collect();
    write_cine(
        &cine_path,
        &frames,
        &CineWriteSpec {
            frame_rate_hz: 111_111,
            first_image_no: first_no,
            trigger_time: time64(trigger),
            stamps: Some(stamps),
            packed_bits: None,
        },
    )
    .unwrap();
    // The same frames as PNGs named by image number, frame rate in recording.toml.
    let png_dir = tmp.path().join("interface_03");
    let mut cine = CineFile::open(&cine_path).unwrap();
    let exported: Vec<(i64, _)> = (0..cine.len())
        .map(|k| (cine.image_number(k), cine.read_frame(k).unwrap()))
        .collect();
    assert_eq!(
        exported.iter().map(|(_, f)| f.clone()).collect::<Vec<_>>(),
        frames
    );
    write_numbered_pngs(&png_dir, &exported);
    std::fs::write(
        png_dir.join("recording.toml"),
        "frame_rate = 111111.0\ntrigger_frame = 0\n",
    )
    .unwrap();

    let settings = ExtractionSettings::default();
    let from_cine = measure_recording(&cine_path, TimingOptions::default(), &settings).unwrap();
    let from_png = measure_recording(&png_dir, TimingOptions::default(), &settings).unwrap();
    assert_eq!(from_cine.index, from_png.index);
    assert_eq!(from_cine.index[0], -20);
    assert_eq!(from_cine.u_left, from_png.u_left, "same frames, same edges");
    assert_eq!(from_cine.u_right, from_png.u_right);
    for (a, b) in from_cine.time_s.iter().zip(&from_png.time_s) {
        // TIME64 resolves 2^-32 s.
        assert!((a - b).abs() < 1e-9, "{a} vs {b}");
    }
    assert!((from_png.time_s[0] - -20.0 / rate).abs() < 1e-15);
    // The motion is seen: bead n+1 peaks 60 us after bead n.
    let peak = |u: &[f64]| {
        u.iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap()
            .0
    };
    assert!(peak(&from_cine.u_right) > peak(&from_cine.u_left) + 3);
    let tc = from_cine.to_traces(3, 10).unwrap();
    let tp = from_png.to_traces(3, 10).unwrap();
    assert_eq!(tc.beads(), tp.beads());
    let meta = from_cine.metadata.cine.as_ref().unwrap();
    assert_eq!(meta.saved_every, Some(1));
    assert!(meta.stamps);
    assert!(from_cine.metadata.gaps.is_empty());

    // Through the binary: rate, trigger and times from the file.
    let (stdout, _) = run(
        tmp.path(),
        &[
            "measure",
            "interface_03.cine",
            "--interface",
            "3",
            "--out",
            "t03.csv",
        ],
    );
    assert!(stdout.contains("60 frames"), "{stdout}");
    let text = std::fs::read_to_string(tmp.path().join("t03.csv")).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "time_s,bead_3,bead_4");
    assert_eq!(lines.len(), 61);
    let t0: f64 = lines[1].split(',').next().unwrap().parse().unwrap();
    assert!((t0 - -20.0 / rate).abs() < 1e-9, "{t0}");
    let side: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(tmp.path().join("t03.recording.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(side["kind"], "cine");
    assert_eq!(side["first_index"], -20);
    assert_eq!(side["cine"]["first_image_no"], -20);
    assert_eq!(side["cine"]["header_frame_rate_hz"], 111_111.0);
    let trig = side["cine"]["trigger_time_unix_s"].as_f64().unwrap();
    assert!((trig - trigger).abs() < 1e-6);
}

#[test]
fn a_cine_file_with_a_missing_stamp_period_should_carry_a_gap() {
    let frames: Vec<_> = (0..6)
        .map(|k| beadfit::measure::Frame::new(4, 2, BitDepth::Eight, vec![k as u16; 8]).unwrap())
        .collect();
    let rate = 1000.0;
    // Saved images 0, 1, 2, (3 lost), 4, 5, 6 at 1 ms, stamps 1 ms apart but one gap.
    let positions = [0, 1, 2, 4, 5, 6];
    let trigger = 1_600_000_000.0;
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("gap.cine");
    write_cine(
        &path,
        &frames,
        &CineWriteSpec {
            frame_rate_hz: 1000,
            first_image_no: 0,
            trigger_time: time64(trigger),
            stamps: Some(
                positions
                    .iter()
                    .map(|&p| time64_offset(time64(trigger), f64::from(p) / rate))
                    .collect(),
            ),
            packed_bits: None,
        },
    )
    .unwrap();
    let cine = CineFile::open(&path).unwrap();
    let ft = beadfit::measure::recording::cine_frame_times(&cine).unwrap();
    assert_eq!(ft.index, vec![0, 1, 2, 4, 5, 6]);
    assert!((ft.time_s[3] - 4e-3).abs() < 1e-9);
    assert!((ft.line.1 - 1e-3).abs() < 1e-10, "{:?}", ft.line);
}

#[test]
fn real_cine_frames_exported_as_png_should_read_back_identical_with_their_numbers() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/cine/cine_781.cine");
    let mut cine = CineFile::open(&path).unwrap();
    let exported: Vec<(i64, _)> = (0..cine.len())
        .map(|k| (cine.image_number(k), cine.read_frame(k).unwrap()))
        .collect();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("png");
    write_numbered_pngs(&dir, &exported);
    assert!(dir.join("frame_-5417.png").is_file());
    let (back, timing) = read_indexed_frames(
        &dir,
        TimingOptions {
            frame_rate: Some(9000.0),
            ..TimingOptions::default()
        },
    )
    .unwrap();
    assert_eq!((timing.frame_rate, timing.trigger_frame), (9000.0, 0));
    assert_eq!(back.len(), 15);
    for ((i, _, f), (j, g)) in back.iter().zip(&exported) {
        assert_eq!(i, j);
        assert_eq!(f, g);
    }
}

fn run(dir: &Path, args: &[&str]) -> (String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_beadfit"))
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `(value, sigma)` of an observation in an observations.csv.
/// The value and sigma of one observation, by the file's column names (observations.csv
/// may start with a `recording` column).
fn observation(path: &Path, kind: &str, index: usize) -> Option<(f64, f64)> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next()?.split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (k, i, v, s) = (col("kind"), col("index"), col("value"), col("sigma"));
    lines.find_map(|l| {
        let c: Vec<&str> = l.split(',').collect();
        (c[k] == kind && c[i] == index.to_string())
            .then(|| (c[v].parse().unwrap(), c[s].parse().unwrap()))
    })
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

#[test]
fn a_dropped_frame_should_be_a_gap_at_its_time_and_leave_later_arrivals_unchanged() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let setup_text = std::fs::read_to_string(format!(
        "{}/data/setups/steel_chain.toml",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap()
    .replace("beads = 47", "beads = 12")
    .replace("duration = 2.0e-3", "duration = 4.0e-4");
    std::fs::write(dir.join("setup.toml"), setup_text).unwrap();
    run(
        dir,
        &[
            "synth",
            "setup.toml",
            "--out",
            "ds",
            "--frames",
            "--seed",
            "5",
        ],
    );
    let n = 6usize;
    let full = dir.join(format!("ds/frames/interface_{n:02}"));
    let count = std::fs::read_dir(&full).unwrap().count();
    // Drop frame 5 (before the pulse reaches interface 6).
    let dropped = 5usize;
    let gapped = dir.join("gapped");
    copy_dir(&full, &gapped);
    let name = |k: usize| format!("frame_{k:05}.png");
    std::fs::remove_file(gapped.join(name(dropped))).unwrap();
    // What the earlier reader did: the frames after the drop one period early.
    let shifted = dir.join("shifted");
    copy_dir(&gapped, &shifted);
    for k in dropped + 1..count {
        std::fs::rename(shifted.join(name(k)), shifted.join(name(k - 1))).unwrap();
    }

    let ns = n.to_string();
    let measure = |frames: &Path, out: &str| {
        run(
            dir,
            &[
                "measure",
                frames.to_str().unwrap(),
                "--interface",
                &ns,
                "--out",
                out,
            ],
        )
    };
    measure(&full, "full.csv");
    let (_, warning) = measure(&gapped, "gapped.csv");
    assert!(
        warning.contains("missing") && warning.contains(&format!("{dropped} (t = ")),
        "{warning}"
    );
    measure(&shifted, "shifted.csv");

    // The gap is a row at its own time with empty cells; other rows are unchanged.
    let full_text = std::fs::read_to_string(dir.join("full.csv")).unwrap();
    let gapped_text = std::fs::read_to_string(dir.join("gapped.csv")).unwrap();
    let (fl, gl): (Vec<&str>, Vec<&str>) =
        (full_text.lines().collect(), gapped_text.lines().collect());
    assert_eq!(fl.len(), gl.len());
    let gap_row = 1 + dropped;
    let gap_time: f64 = gl[gap_row].split(',').next().unwrap().parse().unwrap();
    assert!((gap_time - dropped as f64 / 111_111.0).abs() < 1e-12);
    assert!(gl[gap_row].ends_with(",,"), "{}", gl[gap_row]);
    // The edge fit starts each frame from the previous one's blur and levels, so a
    // frame after the gap may converge to another point within the fit's tolerance:
    // the same to 1e-10 m (2e-6 px).
    for (i, (a, b)) in fl.iter().zip(&gl).enumerate() {
        if i == gap_row || i == 0 {
            continue;
        }
        let cells = |l: &str| -> Vec<f64> { l.split(',').map(|c| c.parse().unwrap()).collect() };
        let (x, y) = (cells(a), cells(b));
        assert_eq!(x[0], y[0], "row {i}: times");
        for (p, q) in x.iter().zip(&y).skip(1) {
            assert!((p - q).abs() <= 1e-10, "row {i}: {a} vs {b}");
        }
    }
    assert_eq!(fl[0], gl[0]);
    let side = std::fs::read_to_string(metadata_path(&dir.join("gapped.csv"))).unwrap();
    let side: serde_json::Value = serde_json::from_str(&side).unwrap();
    assert_eq!(side["gaps"][0]["index"], dropped as i64);
    assert_eq!(side["kind"], "frames");

    let observe = |traces: &str, out: &str| {
        run(
            dir,
            &["observe", traces, "--setup", "ds/setup.toml", "--out", out],
        )
    };
    observe("full.csv", "full_obs.csv");
    let (_, warning) = observe("gapped.csv", "gapped_obs.csv");
    assert!(warning.contains("rows 6.."), "{warning}");
    observe("shifted.csv", "shifted_obs.csv");
    let arrival = |f: &str| observation(&dir.join(f), "arrival_time_s", n).unwrap();
    let (a_full, s_full) = arrival("full_obs.csv");
    let (a_gap, s_gap) = arrival("gapped_obs.csv");
    let (a_shift, _) = arrival("shifted_obs.csv");
    println!(
        "arrival at contact {n}: full {a_full:e} (sigma {s_full:e}), gapped {a_gap:e} (sigma {s_gap:e}), shifted {a_shift:e}"
    );
    assert!(
        (a_gap - a_full).abs() < s_full.min(s_gap),
        "gapped {a_gap} vs full {a_full} (sigma {s_full})"
    );
    // The test can fail: closing the gap moves the arrival one frame early.
    assert!(a_full - a_shift > 5.0 * s_full, "{a_shift} vs {a_full}");
}

#[test]
fn observe_should_refuse_to_merge_traces_with_different_time_origins() {
    // Merging (--same-strike) needs one time grid; as separate recordings (the default)
    // each file keeps its own clock.
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let rows = |t0: f64| {
        let mut s = String::from("time_s,bead_5,bead_6\n");
        for k in 0..20 {
            s.push_str(&format!("{},0,0\n", t0 + k as f64 * 9e-6));
        }
        s
    };
    std::fs::write(dir.join("a.csv"), rows(0.0)).unwrap();
    std::fs::write(dir.join("b.csv"), rows(-0.6)).unwrap();
    let setup = format!(
        "{}/data/setups/steel_chain.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let out = Command::new(env!("CARGO_BIN_EXE_beadfit"))
        .args([
            "observe",
            "a.csv",
            "b.csv",
            "--same-strike",
            "--setup",
            &setup,
            "--out",
            "o.csv",
        ])
        .current_dir(dir)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("b.csv") && err.contains("a.csv") && err.contains("one time grid"),
        "{err}"
    );
    assert!(!dir.join("o.csv").exists());
}
