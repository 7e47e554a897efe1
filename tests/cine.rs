//! Phantom .cine files written by the camera's software (PIMS's test data,
//! tests/data/cine/README.md gives the values PIMS reads) and crafted corruptions.

use beadfit::measure::cine::{CineError, CineFile};
use beadfit::measure::recording::cine_frame_times;
use std::path::{Path, PathBuf};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/cine")
        .join(name)
}

/// One ulp of a double holding a Unix time of 2008-2019 (2^-22 s): the resolution of
/// PIMS's time stamps.
const PIMS_ULP: f64 = 2.39e-7;

fn sum(f: &beadfit::measure::Frame) -> u64 {
    f.data().iter().map(|&v| u64::from(v)).sum()
}

#[test]
fn cine_781_should_match_pims_and_give_frames_111_us_apart() {
    let mut c = CineFile::open(&data("cine_781.cine")).expect("open");
    let h = c.header().clone();
    assert_eq!(c.len(), 15);
    assert_eq!((h.width, h.height), (256, 256));
    assert_eq!(h.bit_count, 16);
    assert_eq!(h.frame_rate_hz, 90_000.0);
    assert_eq!(h.first_image_no, -5417);
    assert_eq!(h.software_version, Some(781));
    // PIMS adds each stamp's fraction to its Unix seconds in a double: at 1.55e9 s
    // that keeps 0.24 us (one ulp), the "jitter" its README notes. Differences of
    // the integer and fraction parts apart are exact: 111.0714 us.
    let median = c.median_stamp_interval_s().expect("stamps");
    assert!((median - 111.103e-6).abs() < PIMS_ULP, "{median}");
    assert!((median - 111.0714e-6).abs() < 0.0001e-6, "{median}");
    let first = c.stamp_times_s().expect("stamps")[0];
    assert!((first - -0.601673).abs() < 1e-6, "{first}");
    assert_eq!(c.saved_every(), Some(10));
    // The frame times written: 111.1 us apart (9,000 fps), not the header's 11.1 us.
    let ft = cine_frame_times(&c).expect("times");
    let (index, times, period, resid) = (ft.index, ft.time_s, ft.line.1, ft.stamp_residual_max_s);
    assert_eq!(index, (-5417..-5402).collect::<Vec<i64>>());
    assert!((period - 111.1e-6).abs() < 0.05e-6, "{period}");
    for w in times.windows(2) {
        assert!((w[1] - w[0] - 111.1e-6).abs() < 0.05e-6, "{:?}", w);
    }
    assert!(resid.expect("stamps") < 0.5e-6, "{resid:?}");
    assert!((times[0] - first).abs() < 0.5e-6);
    let f0 = c.read_frame(0).expect("frame 0");
    assert_eq!((f0.width(), f0.height()), (256, 256));
    assert_eq!(f0.get(10, 10), Some(2928));
    assert_eq!(c.read_frame(5).expect("frame 5").get(100, 100), Some(694));
    assert_eq!(sum(&c.read_frame(3).expect("frame 3")), 176_673_855);
    // The exposure: block 1003's 41,646 units of 2^-32 s (9.70 us; the SETUP's
    // shutter setting says 10 us).
    assert_eq!(
        h.exposure,
        Some((
            41_646.0 / 4_294_967_296.0,
            "tagged block 1003 (image exposures)"
        ))
    );
}

#[test]
fn cine_legacy_should_match_pims() {
    let mut c = CineFile::open(&data("cine_legacy.cine")).expect("open");
    let h = c.header().clone();
    assert_eq!(c.len(), 97);
    assert_eq!((h.width, h.height), (128, 128));
    assert_eq!(h.bit_count, 16);
    assert_eq!(h.frame_rate_hz, 35_087.0);
    assert_eq!(h.first_image_no, -7722);
    let median = c.median_stamp_interval_s().expect("stamps");
    assert!((median - 28.491e-6).abs() < PIMS_ULP, "{median}");
    let first = c.stamp_times_s().expect("stamps")[0];
    assert!((first - -0.220048).abs() < 1e-6, "{first}");
    assert_eq!(c.saved_every(), Some(1));
    let ft = cine_frame_times(&c).expect("times");
    let (index, times) = (ft.index, ft.time_s);
    assert_eq!(index.len(), 97);
    assert_eq!(index[0], -7722);
    assert_eq!(*index.last().expect("last"), -7722 + 96);
    assert!((times[1] - times[0] - 1.0 / 35_087.0).abs() < 0.02e-6);
    assert_eq!(sum(&c.read_frame(3).expect("frame 3")), 3_908_743);
    assert_eq!(
        h.exposure,
        Some((
            4_295.0 / 4_294_967_296.0,
            "tagged block 1003 (image exposures)"
        ))
    );
}

/// Byte offset of the first tagged block of type `kind` in a cine file's bytes.
fn tagged_block_at(bytes: &[u8], kind: u16) -> usize {
    let u32_at = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().unwrap()) as usize;
    let u16_at = |o: usize| u16::from_le_bytes(bytes[o..o + 2].try_into().unwrap());
    let off_setup = u32_at(28);
    let mut at = off_setup + usize::from(u16_at(off_setup + 142));
    while u16_at(at + 4) != kind {
        at += u32_at(at);
    }
    at
}

#[test]
fn the_exposure_falls_back_from_the_images_own_to_the_shutter_settings() {
    // Without block 1003 (its type changed to one the reader skips): SETUP.ShutterNs.
    let (_tmp, path) = corrupt("cine_781.cine", |b| {
        let at = tagged_block_at(b, 1003);
        b[at + 4..at + 6].copy_from_slice(&1007u16.to_le_bytes());
    });
    let h = CineFile::open(&path).expect("open").header().clone();
    assert_eq!(h.exposure, Some((10_000.0 * 1e-9, "SETUP.ShutterNs")));
    // A block 1003 with another count than the images is refused, naming it.
    let (_tmp, path) = corrupt("cine_781.cine", |b| {
        let at = tagged_block_at(b, 1003);
        b[at..at + 4].copy_from_slice(&64u32.to_le_bytes());
        b[at + 64..at + 68].copy_from_slice(&[0; 4]);
    });
    let msg = open_err(&path).to_string();
    assert!(
        msg.contains("cine_781.cine") && msg.contains("1003") && msg.contains("14 exposures"),
        "{msg}"
    );
}

/// A copy of `name` in a temp dir with `edit` applied.
fn corrupt(name: &str, edit: impl FnOnce(&mut Vec<u8>)) -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().expect("tempdir");
    let path = tmp.path().join(name);
    let mut bytes = std::fs::read(data(name)).expect("read");
    edit(&mut bytes);
    std::fs::write(&path, bytes).expect("write");
    (tmp, path)
}

fn open_err(path: &Path) -> CineError {
    CineFile::open(path).expect_err("refused")
}

#[test]
fn truncated_files_should_be_refused_naming_path_and_structure() {
    for (cut, field) in [
        (30usize, "CINEFILEHEADER"),
        (60, "BITMAPINFOHEADER"),
        (200, "SETUP"),
        (10_830, "image offsets"),
    ] {
        let (_tmp, path) = corrupt("cine_781.cine", |b| b.truncate(cut));
        let err = open_err(&path);
        let msg = err.to_string();
        assert!(matches!(err, CineError::Truncated { .. }), "{msg}");
        assert!(msg.contains(&path.display().to_string()), "{msg}");
        assert!(msg.contains(field), "{cut}: {msg}");
    }
    // Cut inside the last image: the header opens, that frame is refused.
    let (_tmp, path) = corrupt("cine_781.cine", |b| {
        let n = b.len();
        b.truncate(n - 1000)
    });
    let mut c = CineFile::open(&path).expect("headers are complete");
    assert!(c.read_frame(13).is_ok());
    let msg = c.read_frame(14).expect_err("cut").to_string();
    assert!(
        msg.contains("truncated") && msg.contains("image 14") && msg.contains("cine_781.cine"),
        "{msg}"
    );
}

#[test]
fn unknown_versions_colour_images_and_other_files_should_be_refused_naming_the_field() {
    // (byte offset, bytes written there, the field the error must name)
    let cases: [(usize, Vec<u8>, &str); 5] = [
        (6, 2u16.to_le_bytes().to_vec(), "CINEFILEHEADER.Version = 2"),
        (0, b"PK".to_vec(), "CINEFILEHEADER.Type"),
        (
            4,
            1u16.to_le_bytes().to_vec(),
            "CINEFILEHEADER.Compression = 1",
        ),
        // biBitCount at OffImageHeader (44) + 14.
        (
            58,
            24u16.to_le_bytes().to_vec(),
            "BITMAPINFOHEADER.biBitCount = 24",
        ),
        // SETUP.CFA at OffSetup (84) + 808.
        (892, 3u32.to_le_bytes().to_vec(), "SETUP.CFA = 3"),
    ];
    for (at, bytes, field) in cases {
        let (_tmp, path) = corrupt("cine_781.cine", |b| {
            b[at..at + bytes.len()].copy_from_slice(&bytes)
        });
        let msg = open_err(&path).to_string();
        assert!(msg.contains(field), "{field}: {msg}");
        assert!(msg.contains(&path.display().to_string()), "{msg}");
    }
    // Colour is refused in the old file too (its SETUP is shorter).
    let (_tmp, path) = corrupt("cine_legacy.cine", |b| {
        b[58..60].copy_from_slice(&48u16.to_le_bytes())
    });
    assert!(open_err(&path).to_string().contains("colour"));
}
