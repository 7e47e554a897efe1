//! A recording of one interface: its frames, each frame's time from the
//! recording's own numbering, and the frames missing from it.
//!
//! Two sources (`beadfit measure PATH --interface N --out traces.csv`):
//! - **A folder of frames** (PNG/TIFF, [`super::frames`]). The number in each file
//!   name is the frame's index ([`frame_number`]): the last run of digits of the
//!   file stem, negative when a `-` directly precedes it and that `-` starts the
//!   stem or follows a character that is not a letter or digit (`frame_-0012.png`
//!   is -12, `frame_00012.png` 12, `shot-3_0012.tif` 12). Frame `i` is at
//!   `(i - trigger_frame) / frame_rate` seconds. The frame rate and trigger frame
//!   come from the command line or from `recording.toml` beside the frames
//!   ([`RecordingToml`]); a value given in both must agree. An index absent
//!   between the first and the last is a *gap*: no sample there, later frames keep
//!   their own times. Two files with one index, and a file name without a number,
//!   are refused, naming the files.
//! - **A Phantom `.cine` file** ([`super::cine`]): the file gives the times. With
//!   per-frame stamps, each frame's position in the saved sequence is its stamp's
//!   distance from the first stamp in saved periods (the median stamp interval),
//!   rounded; a jump of more than one is a gap. The times written are the
//!   least-squares line through the stamps against those positions, so the
//!   sampling is uniform apart from gaps (the stamps are quantized: PIMS's
//!   `cine_legacy.cine` has intervals of 28.0 to 29.0 us about a fitted 28.5000 us,
//!   and the frames of a high-speed camera follow its crystal clock, not the stamps'
//!   rounding). [`CineMetadata::stamp_residual_max_s`] reports the largest departure. Without stamps, image number `i` is at
//!   `i / FrameRate`. Times are seconds from the trigger either way.
//!
//! [`Measured::to_traces`] writes one row per frame index from the first to the
//! last, gaps included as rows with empty cells (traces.csv's "not recorded");
//! [`Measured::metadata`] names the gaps, the time origin and the source, for a
//! side file beside the traces ([`metadata_path`]).

use crate::cine::{CineError, CineFile};
use crate::edge::{extract_displacements_counted, EdgeError, EdgeFitCount, ExtractionSettings};
use crate::frame::Frame;
use crate::frames::{list_frame_files, read_frame, FrameIoError};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Name of the optional recording description beside a folder's frames.
pub const RECORDING_TOML: &str = "recording.toml";

/// `recording.toml`: how a folder of frames was recorded. Every key optional;
/// unknown keys are refused.
///
/// ```toml
/// frame_rate = 111111.0   # frames/s
/// trigger_frame = 0       # index (in the file names) of the trigger frame
/// exposure_s = 4.5e-6     # each frame's exposure, s, centred on its time
/// ```
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordingToml {
    /// Frame rate, frames/s: positive and finite.
    pub frame_rate: Option<f64>,
    /// File-name index of the trigger frame (time 0).
    pub trigger_frame: Option<i64>,
    /// Each frame's exposure, s, centred on its time: at least 0 and at most the frame
    /// period. Default: none stated (the model takes the exposure as instantaneous).
    pub exposure_s: Option<f64>,
}

/// Timing given on the command line (`None`: from `recording.toml`, else the
/// default: 111,111 frames/s (the paper's), trigger frame 0).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TimingOptions {
    /// Frame rate, frames/s.
    pub frame_rate: Option<f64>,
    /// File-name index of the trigger frame.
    pub trigger_frame: Option<i64>,
    /// Each frame's exposure, s ([`RecordingToml::exposure_s`]).
    pub exposure_s: Option<f64>,
}

/// A folder's timing ([`folder_timing`]).
#[derive(Debug, Clone, PartialEq)]
pub struct FolderTiming {
    /// Frame rate, frames/s.
    pub frame_rate: f64,
    /// File-name index of the trigger frame.
    pub trigger_frame: i64,
    /// Each frame's exposure, s, when stated, and where (the command line or the
    /// `recording.toml`'s path).
    pub exposure: Option<(f64, String)>,
}

/// Which frames form the reference `x(t0)` of eq. 1 (`beadfit measure --reference-frames`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Reference {
    /// The resting frames before the trigger ([`rest_frames`]), at least the first frame.
    /// Averaging `m` of them divides the reference's noise, an offset of every
    /// displacement of a bead, by `sqrt(m)` (with one frame, half of eq. 1's error in
    /// each sample is that of the reference). The default.
    #[default]
    Rest,
    /// The first this many frames (at least 1; 1 is the paper's eq. 1).
    Frames(usize),
}

impl std::str::FromStr for Reference {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "rest" {
            return Ok(Reference::Rest);
        }
        match s.parse::<usize>() {
            Ok(n) if n >= 1 => Ok(Reference::Frames(n)),
            _ => Err(format!(
                "{s:?}: expected `rest` or a number of frames of at least 1"
            )),
        }
    }
}

/// Frames before the end of a resting run kept out of the reference: the run's last
/// frames may already hold the first motion, below the detection threshold.
pub const REST_GUARD_FRAMES: usize = 2;

/// A frame departs from rest when a bead lies more than this many noise sds from the
/// mean of the frames before it ([`rest_frames`]).
pub const REST_SIGMAS: f64 = 4.0;

/// The resting frames at the start of a recording: the frames before the trigger
/// (`time_s < 0`) and before the first gap, up to the first frame at which either bead
/// lies more than [`REST_SIGMAS`] sds (`sd (1 + 1/j)^(1/2)`, `j` frames before it) from
/// the mean of the frames before it, less [`REST_GUARD_FRAMES`]; at least 1. Each bead's
/// sd is the second-difference estimate over the whole record
/// ([`crate::reduce::noise_sd`]). At rest, a frame leaves the run by chance with
/// probability 6e-5. Interface 1's beads may move before the trigger (the striker hits
/// bead 1 before the sensor's reading crosses the threshold): the run then ends there.
pub fn rest_frames(index: &[i64], time_s: &[f64], beads: [&[f64]; 2]) -> usize {
    let sd = beads.map(crate::reduce::noise_sd);
    let mut sum = [0.0; 2];
    let mut run = 0;
    for j in 0..index.len() {
        let contiguous = j == 0 || index[j] == index[j - 1] + 1;
        if time_s[j] >= 0.0 || !contiguous {
            break;
        }
        if j > 0 {
            let moved = (0..2).any(|b| {
                let mean = sum[b] / j as f64;
                (beads[b][j] - mean).abs() > REST_SIGMAS * sd[b] * (1.0 + 1.0 / j as f64).sqrt()
            });
            if moved {
                break;
            }
        }
        for b in 0..2 {
            sum[b] += beads[b][j];
        }
        run = j + 1;
    }
    run.saturating_sub(REST_GUARD_FRAMES).max(1)
}

/// The frame rate used when neither the command line nor `recording.toml` gives
/// one: the paper's 111,111 frames/s (the command line's earlier default).
pub const DEFAULT_FRAME_RATE: f64 = 111_111.0;

/// Why a recording could not be measured.
#[derive(Debug, Error)]
pub enum RecordingError {
    /// The frame files could not be listed or read.
    #[error(transparent)]
    Frames(#[from] FrameIoError),
    /// The cine file could not be read.
    #[error(transparent)]
    Cine(#[from] CineError),
    /// A frame file's name holds no frame number.
    #[error("{}: the file name holds no frame number (expected e.g. frame_00012.png or frame_-0012.png)", path.display())]
    NoFrameNumber {
        /// The file.
        path: PathBuf,
    },
    /// Two frame files carry the same number.
    #[error("{} and {} both carry frame number {index}", first.display(), second.display())]
    DuplicateFrameNumber {
        /// The frame number.
        index: i64,
        /// The first file.
        first: PathBuf,
        /// The second file.
        second: PathBuf,
    },
    /// `recording.toml` could not be read or parsed.
    #[error("{}: {message}", path.display())]
    RecordingToml {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A timing value is invalid or contradicts another source.
    #[error("{source_name}: {key} = {value}: {reason}")]
    BadTiming {
        /// Where the value came from (a file path or "the command line").
        source_name: String,
        /// The key.
        key: &'static str,
        /// The value.
        value: String,
        /// Why it is refused.
        reason: String,
    },
    /// The cine file's stamps do not increase.
    #[error("{}: time stamp of frame {frame} is not after the previous one", path.display())]
    StampsNotIncreasing {
        /// The file.
        path: PathBuf,
        /// The frame (0-based among the saved images).
        frame: usize,
    },
    /// Edge extraction failed on a frame (`path` is the frame file or the cine file).
    #[error("{}: {error}", path.display())]
    Edge {
        /// The frame file, or the recording.
        path: PathBuf,
        /// The extraction error (in the message, not repeated as a cause).
        error: EdgeError,
    },
}

/// The frame number in a frame file's name (see the module docs), `None` when
/// its stem holds no digit.
pub fn frame_number(path: &Path) -> Option<i64> {
    let stem = path.file_stem()?.to_str()?;
    let bytes = stem.as_bytes();
    let end = bytes.iter().rposition(u8::is_ascii_digit)? + 1;
    let start = bytes[..end]
        .iter()
        .rposition(|b| !b.is_ascii_digit())
        .map_or(0, |p| p + 1);
    let magnitude: i64 = stem[start..end].parse().ok()?;
    let negative = start >= 1
        && bytes[start - 1] == b'-'
        && (start == 1 || !bytes[start - 2].is_ascii_alphanumeric());
    Some(if negative { -magnitude } else { magnitude })
}

/// A frame missing from a recording.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Gap {
    /// Its frame index (file-name number, or the cine image number).
    pub index: i64,
    /// The time it would have had, seconds from the trigger.
    pub time_s: f64,
}

/// What the recording says about its time base (written beside the traces).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecordingMetadata {
    /// The folder or cine file measured.
    pub source: PathBuf,
    /// `"frames"` (a folder) or `"cine"`.
    pub kind: &'static str,
    /// Frame rate of the samples written, frames/s (`1 / period`).
    pub frame_rate_hz: f64,
    /// Sample period, s.
    pub frame_period_s: f64,
    /// The frames' time origin: 0 s is the trigger (trigger frame of a folder,
    /// trigger time of a cine file).
    pub time_origin: &'static str,
    /// Index of the first frame (file-name number, or cine image number).
    pub first_index: i64,
    /// Time of the first frame, s from the trigger.
    pub first_frame_time_s: f64,
    /// Trigger frame of a folder (its file-name index).
    pub trigger_frame: Option<i64>,
    /// Frames present.
    pub frames: usize,
    /// Frames missing between the first and the last.
    pub gaps: Vec<Gap>,
    /// Cine only: what the file's header says.
    pub cine: Option<CineMetadata>,
    /// Rows whose edge fit failed and kept their half-intensity crossings
    /// ([`EdgeFitCount`]).
    pub edge_fit: EdgeFitCount,
    /// The leading frames whose mean is the reference of eq. 1: every displacement
    /// written is a position minus their mean ([`Reference`]).
    pub reference_frames: usize,
    /// The first frame in which an edge could not be found (a bead left the view: on
    /// interface 1 the striker rebounds out of the frame), where the traces end
    /// ([`extract_until_lost`]); `None` when every frame was measured.
    pub edges_lost: Option<Gap>,
    /// Each frame's exposure, s, centred on its time, when the recording states it
    /// (written into the traces as `# exposure_s`).
    pub exposure_s: Option<f64>,
    /// Where the exposure was read: `recording.toml`, the command line, or the cine
    /// field ([`crate::cine::CineHeader::exposure`]).
    pub exposure_source: Option<String>,
}

/// The displacements of `frames` up to the first frame in which an edge is not found
/// (a bead that leaves the view, as the striker does on interface 1 some milliseconds
/// after impact): the traces end there, and the frame is returned, so the record is
/// measured as far as it shows both beads (the observations' local operator leaves out
/// a pulse the end cuts). A frame lost before [`MIN_FRAMES_KEPT`] frames, or within the
/// reference frames, is an error as before.
pub fn extract_until_lost(
    frames: &[Frame],
    settings: &ExtractionSettings,
) -> Result<
    (
        crate::displacement::DisplacementTraces,
        EdgeFitCount,
        Option<usize>,
    ),
    EdgeError,
> {
    match extract_displacements_counted(frames, settings) {
        Err(EdgeError::EdgeNotFound { frame, .. })
            if frame >= MIN_FRAMES_KEPT.max(settings.reference_frames + 1) =>
        {
            let (t, count) = extract_displacements_counted(&frames[..frame], settings)?;
            Ok((t, count, Some(frame)))
        }
        other => other.map(|(t, count)| (t, count, None)),
    }
}

/// Fewest leading frames a recording whose edges are lost later keeps
/// ([`extract_until_lost`]).
pub const MIN_FRAMES_KEPT: usize = 16;

/// The cine file's own time information.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CineMetadata {
    /// `FrameRate` of the SETUP: the recording rate, frames/s.
    pub header_frame_rate_hz: f64,
    /// `FirstImageNo`: first saved image, from the trigger image 0.
    pub first_image_no: i32,
    /// `ImageCount`.
    pub image_count: u32,
    /// `TriggerTime` as Unix seconds (with its fraction).
    pub trigger_time_unix_s: f64,
    /// Whether per-frame stamps were used.
    pub stamps: bool,
    /// Recorded frames per saved frame (from the stamps; 1 = saved whole).
    pub saved_every: Option<u32>,
    /// `SETUP.Decimation` as written (not used: see the cine module docs).
    pub setup_decimation: Option<u32>,
    /// First stamp minus the trigger time, s.
    pub first_stamp_minus_trigger_s: Option<f64>,
    /// Largest distance of a stamp from the fitted line, s.
    pub stamp_residual_max_s: Option<f64>,
}

/// A measured recording: the two beads' displacements at the frames present.
#[derive(Debug, Clone, PartialEq)]
pub struct Measured {
    /// Frame index of each frame present, increasing.
    pub index: Vec<i64>,
    /// Time of each frame present, s from the trigger.
    pub time_s: Vec<f64>,
    /// Displacement of bead n (left), m.
    pub u_left: Vec<f64>,
    /// Displacement of bead n+1 (right), m.
    pub u_right: Vec<f64>,
    /// Time of index `i` is `time_at_index.0 + time_at_index.1 * i`, s.
    pub time_at_index: (f64, f64),
    /// What the recording says about its time base.
    pub metadata: RecordingMetadata,
}

impl Measured {
    /// traces.csv content: `time_s,bead_n,bead_n+1`, one row per index from the
    /// first to the last frame, empty cells at gaps, and the exposure when the
    /// recording states it.
    pub fn to_traces(
        &self,
        interface: usize,
        n_beads: usize,
    ) -> Result<beadfit_core::dataset::Traces, beadfit_core::dataset::TracesError> {
        let (first, last) = match (self.index.first(), self.index.last()) {
            (Some(&a), Some(&b)) => (a, b),
            _ => (0, -1),
        };
        let (a, b) = self.time_at_index;
        let mut time = Vec::new();
        let mut left = Vec::new();
        let mut right = Vec::new();
        let mut k = 0;
        for i in first..=last {
            if self.index.get(k) == Some(&i) {
                time.push(self.time_s[k]);
                left.push(Some(self.u_left[k]));
                right.push(Some(self.u_right[k]));
                k += 1;
            } else {
                time.push(a + b * i as f64);
                left.push(None);
                right.push(None);
            }
        }
        let traces = beadfit_core::dataset::Traces::new(
            time,
            vec![(interface, left), (interface + 1, right)],
            n_beads,
        )?;
        match self.metadata.exposure_s {
            Some(e) => traces.with_exposure(e),
            None => Ok(traces),
        }
    }
}

/// The side file of `traces`: `traces.csv` -> `traces.recording.json`.
pub fn metadata_path(traces: &Path) -> PathBuf {
    traces.with_extension("recording.json")
}

/// True when `path` names a `.cine` file (by extension, any case).
pub fn is_cine(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("cine"))
}

/// [`measure_recording`] with the reference chosen by `reference`: the resting frames
/// before the trigger ([`Reference::Rest`], [`rest_frames`]) or a stated number (which
/// replaces `settings.reference_frames`). Eq. 1 is linear in the edge positions, so the
/// traces are measured from the first frame and then referred to the mean of the
/// chosen frames; the number is [`RecordingMetadata::reference_frames`].
///
/// # Errors
/// As [`measure_recording`]; a stated number larger than the recording is refused
/// there.
pub fn measure_recording_with(
    path: &Path,
    timing: TimingOptions,
    settings: &ExtractionSettings,
    reference: Reference,
) -> Result<Measured, RecordingError> {
    let first = ExtractionSettings {
        reference_frames: match reference {
            Reference::Rest => 1,
            Reference::Frames(m) => m,
        },
        ..settings.clone()
    };
    let mut m = measure_recording(path, timing, &first)?;
    if reference == Reference::Rest {
        let rest = rest_frames(&m.index, &m.time_s, [&m.u_left, &m.u_right]);
        for u in [&mut m.u_left, &mut m.u_right] {
            let mean = u[..rest].iter().sum::<f64>() / rest as f64;
            for x in u.iter_mut() {
                *x -= mean;
            }
        }
        m.metadata.reference_frames = rest;
    }
    Ok(m)
}

/// Measures a folder of frames or a `.cine` file (see the module docs).
/// `settings.frame_rate_hz` and `start_time_s` are not used: times come from the
/// recording. For a cine file, `timing` must be empty.
pub fn measure_recording(
    path: &Path,
    timing: TimingOptions,
    settings: &ExtractionSettings,
) -> Result<Measured, RecordingError> {
    if is_cine(path) {
        let given = [
            ("frame_rate", timing.frame_rate.map(|r| r.to_string())),
            ("trigger_frame", timing.trigger_frame.map(|t| t.to_string())),
            ("exposure_s", timing.exposure_s.map(|e| e.to_string())),
        ]
        .into_iter()
        .find_map(|(key, v)| v.map(|v| (key, v)));
        if let Some((key, value)) = given {
            return Err(RecordingError::BadTiming {
                source_name: "the command line".into(),
                key,
                value,
                reason: format!(
                    "{} gives its own frame rate, trigger, times and exposure",
                    path.display()
                ),
            });
        }
        measure_cine(path, settings)
    } else {
        measure_folder(path, timing, settings)
    }
}

/// The frame files of a folder sorted by their number, refusing names without a
/// number and duplicate numbers.
pub fn indexed_frame_files(dir: &Path) -> Result<Vec<(i64, PathBuf)>, RecordingError> {
    let files = list_frame_files(dir)?;
    let mut by_index: BTreeMap<i64, PathBuf> = BTreeMap::new();
    for path in files {
        let index = frame_number(&path)
            .ok_or_else(|| RecordingError::NoFrameNumber { path: path.clone() })?;
        if let Some(first) = by_index.get(&index) {
            return Err(RecordingError::DuplicateFrameNumber {
                index,
                first: first.clone(),
                second: path,
            });
        }
        by_index.insert(index, path);
    }
    Ok(by_index.into_iter().collect())
}

/// Frame rate and trigger frame of a folder: the command line, `recording.toml`
/// (which must agree where both give a value), else the defaults.
pub fn folder_timing(dir: &Path, cli: TimingOptions) -> Result<FolderTiming, RecordingError> {
    let toml_path = dir.join(RECORDING_TOML);
    let file = if toml_path.is_file() {
        let text =
            std::fs::read_to_string(&toml_path).map_err(|e| RecordingError::RecordingToml {
                path: toml_path.clone(),
                message: e.to_string(),
            })?;
        toml::from_str::<RecordingToml>(&text).map_err(|e| RecordingError::RecordingToml {
            path: toml_path.clone(),
            message: e.to_string().trim_end().to_string(),
        })?
    } else {
        RecordingToml::default()
    };
    let file_name = toml_path.display().to_string();
    let check_rate = |source_name: &str, r: f64| {
        if r.is_finite() && r > 0.0 {
            Ok(r)
        } else {
            Err(RecordingError::BadTiming {
                source_name: source_name.to_string(),
                key: "frame_rate",
                value: r.to_string(),
                reason: "must be positive and finite (frames/s)".into(),
            })
        }
    };
    if let Some(r) = file.frame_rate {
        check_rate(&file_name, r)?;
    }
    if let Some(r) = cli.frame_rate {
        check_rate("the command line", r)?;
    }
    let disagree = |key: &'static str, cli: String, file: String| RecordingError::BadTiming {
        source_name: file_name.clone(),
        key,
        value: file,
        reason: format!("the command line says {cli}"),
    };
    if let (Some(c), Some(f)) = (cli.frame_rate, file.frame_rate) {
        if c != f {
            return Err(disagree("frame_rate", c.to_string(), f.to_string()));
        }
    }
    if let (Some(c), Some(f)) = (cli.trigger_frame, file.trigger_frame) {
        if c != f {
            return Err(disagree("trigger_frame", c.to_string(), f.to_string()));
        }
    }
    if let (Some(c), Some(f)) = (cli.exposure_s, file.exposure_s) {
        if c != f {
            return Err(disagree("exposure_s", c.to_string(), f.to_string()));
        }
    }
    let frame_rate = cli
        .frame_rate
        .or(file.frame_rate)
        .unwrap_or(DEFAULT_FRAME_RATE);
    let exposure_s = match (cli.exposure_s, file.exposure_s) {
        (Some(c), _) => Some(("the command line".to_string(), c)),
        (None, Some(f)) => Some((file_name.clone(), f)),
        (None, None) => None,
    };
    if let Some((source_name, e)) = &exposure_s {
        if !(e.is_finite() && *e >= 0.0 && *e <= (1.0 + 1e-9) / frame_rate) {
            return Err(RecordingError::BadTiming {
                source_name: source_name.clone(),
                key: "exposure_s",
                value: e.to_string(),
                reason: format!(
                    "must be at least 0 and at most the frame period {} s",
                    1.0 / frame_rate
                ),
            });
        }
    }
    Ok(FolderTiming {
        frame_rate,
        trigger_frame: cli.trigger_frame.or(file.trigger_frame).unwrap_or(0),
        exposure: exposure_s.map(|(source, e)| (e, source)),
    })
}

/// Frames with their index and file, sorted by index.
pub type IndexedFrames = Vec<(i64, PathBuf, Frame)>;

/// Reads a folder's frames with their indices and times (see the module docs):
/// `(index, path, frame)` sorted by index, and the folder's timing.
pub fn read_indexed_frames(
    dir: &Path,
    timing: TimingOptions,
) -> Result<(IndexedFrames, FolderTiming), RecordingError> {
    let timing = folder_timing(dir, timing)?;
    let files = indexed_frame_files(dir)?;
    let mut out: Vec<(i64, PathBuf, Frame)> = Vec::with_capacity(files.len());
    for (index, path) in files {
        let frame = read_frame(&path)?;
        if let Some((_, _, first)) = out.first() {
            let expected = (first.width(), first.height());
            let found = (frame.width(), frame.height());
            if found != expected {
                return Err(FrameIoError::MixedSizes {
                    path,
                    expected,
                    found,
                }
                .into());
            }
            if frame.bit_depth() != first.bit_depth() {
                return Err(FrameIoError::MixedBitDepths {
                    path,
                    expected: first.bit_depth().bits(),
                    found: frame.bit_depth().bits(),
                }
                .into());
            }
        }
        out.push((index, path, frame));
    }
    Ok((out, timing))
}

fn gaps_of(index: &[i64], time_at: (f64, f64)) -> Vec<Gap> {
    index
        .windows(2)
        .flat_map(|w| (w[0] + 1)..w[1])
        .map(|i| Gap {
            index: i,
            time_s: time_at.0 + time_at.1 * i as f64,
        })
        .collect()
}

fn measure_folder(
    dir: &Path,
    timing: TimingOptions,
    settings: &ExtractionSettings,
) -> Result<Measured, RecordingError> {
    let (frames, timing) = read_indexed_frames(dir, timing)?;
    let (rate, trigger) = (timing.frame_rate, timing.trigger_frame);
    let paths: Vec<PathBuf> = frames.iter().map(|(_, p, _)| p.clone()).collect();
    let index: Vec<i64> = frames.iter().map(|(i, _, _)| *i).collect();
    let frames: Vec<Frame> = frames.into_iter().map(|(_, _, f)| f).collect();
    let (t, edge_fit, lost) = extract_until_lost(&frames, settings).map_err(|source| {
        let path = source
            .frame()
            .and_then(|k| paths.get(k))
            .cloned()
            .unwrap_or_else(|| dir.to_path_buf());
        RecordingError::Edge {
            path,
            error: source,
        }
    })?;
    let time_at = (-(trigger as f64) / rate, 1.0 / rate);
    let edges_lost = lost.map(|k| Gap {
        index: index[k],
        time_s: time_at.0 + time_at.1 * index[k] as f64,
    });
    let mut index = index;
    index.truncate(t.u_left.len());
    let time_s: Vec<f64> = index.iter().map(|&i| (i - trigger) as f64 / rate).collect();
    let gaps = gaps_of(&index, time_at);
    let metadata = RecordingMetadata {
        source: dir.to_path_buf(),
        kind: "frames",
        frame_rate_hz: rate,
        frame_period_s: 1.0 / rate,
        time_origin: "trigger frame",
        first_index: index[0],
        first_frame_time_s: time_s[0],
        trigger_frame: Some(trigger),
        frames: index.len(),
        gaps,
        cine: None,
        edge_fit,
        reference_frames: settings.reference_frames,
        edges_lost,
        exposure_s: timing.exposure.as_ref().map(|(e, _)| *e),
        exposure_source: timing.exposure.map(|(_, source)| source),
    };
    Ok(Measured {
        index,
        time_s,
        u_left: t.u_left,
        u_right: t.u_right,
        time_at_index: time_at,
        metadata,
    })
}

/// Frame indices and times of a cine file's frames ([`cine_frame_times`]).
#[derive(Debug, Clone, PartialEq)]
pub struct FrameTimes {
    /// Image number of each frame (from the trigger image 0; gaps skipped).
    pub index: Vec<i64>,
    /// Time of each frame, s from the trigger.
    pub time_s: Vec<f64>,
    /// `(a, b)`: image number `i` is at `a + b i` seconds.
    pub line: (f64, f64),
    /// Largest distance of a stamp from that line, s (`None` without stamps).
    pub stamp_residual_max_s: Option<f64>,
}

/// Frame indices (image numbers) and times of a cine file's frames (module docs).
pub fn cine_frame_times(cine: &CineFile) -> Result<FrameTimes, RecordingError> {
    let n = cine.len();
    let first = cine.image_number(0);
    let Some(stamps) = cine.stamp_times_s() else {
        let rate = cine.header().frame_rate_hz;
        let index: Vec<i64> = (0..n).map(|k| cine.image_number(k)).collect();
        let times = index.iter().map(|&i| i as f64 / rate).collect();
        return Ok(FrameTimes {
            index,
            time_s: times,
            line: (0.0, 1.0 / rate),
            stamp_residual_max_s: None,
        });
    };
    for k in 1..n {
        if stamps[k] <= stamps[k - 1] {
            return Err(RecordingError::StampsNotIncreasing {
                path: cine.path().to_path_buf(),
                frame: k,
            });
        }
    }
    let period = cine.saved_period_s();
    let position: Vec<i64> = stamps
        .iter()
        .map(|&t| ((t - stamps[0]) / period).round() as i64)
        .collect();
    for k in 1..n {
        if position[k] <= position[k - 1] {
            return Err(RecordingError::StampsNotIncreasing {
                path: cine.path().to_path_buf(),
                frame: k,
            });
        }
    }
    let index: Vec<i64> = position.iter().map(|&p| first + p).collect();
    // Least-squares line t = a + b i through the stamps.
    let (a, b) = if n >= 2 {
        let m = n as f64;
        let mi = index.iter().map(|&i| (i - first) as f64).sum::<f64>() / m;
        let mt = stamps.iter().sum::<f64>() / m;
        let (mut sxy, mut sxx) = (0.0, 0.0);
        for (&i, &t) in index.iter().zip(&stamps) {
            let x = (i - first) as f64 - mi;
            sxy += x * (t - mt);
            sxx += x * x;
        }
        let b = sxy / sxx;
        (mt - b * mi - b * first as f64, b)
    } else {
        (stamps[0] - period * first as f64, period)
    };
    let times: Vec<f64> = index.iter().map(|&i| a + b * i as f64).collect();
    let resid = times
        .iter()
        .zip(&stamps)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    Ok(FrameTimes {
        index,
        time_s: times,
        line: (a, b),
        stamp_residual_max_s: Some(resid),
    })
}

fn measure_cine(path: &Path, settings: &ExtractionSettings) -> Result<Measured, RecordingError> {
    let mut cine = CineFile::open(path)?;
    let frames = cine.read_frames()?;
    let FrameTimes {
        index,
        time_s,
        line: time_at,
        stamp_residual_max_s: resid,
    } = cine_frame_times(&cine)?;
    let (t, edge_fit, lost) =
        extract_until_lost(&frames, settings).map_err(|error| RecordingError::Edge {
            path: path.to_path_buf(),
            error,
        })?;
    let edges_lost = lost.map(|k| Gap {
        index: index[k],
        time_s: time_s[k],
    });
    let (mut index, mut time_s) = (index, time_s);
    index.truncate(t.u_left.len());
    time_s.truncate(t.u_left.len());
    let h = cine.header().clone();
    let (ts, tf) = h.trigger_time;
    let metadata = RecordingMetadata {
        source: path.to_path_buf(),
        kind: "cine",
        frame_rate_hz: 1.0 / time_at.1,
        frame_period_s: time_at.1,
        time_origin: "cine TriggerTime",
        first_index: index[0],
        first_frame_time_s: time_s[0],
        trigger_frame: None,
        frames: index.len(),
        gaps: gaps_of(&index, time_at),
        cine: Some(CineMetadata {
            header_frame_rate_hz: h.frame_rate_hz,
            first_image_no: h.first_image_no,
            image_count: h.image_count,
            trigger_time_unix_s: f64::from(ts) + f64::from(tf) / 4_294_967_296.0,
            stamps: cine.has_stamps(),
            saved_every: cine.saved_every(),
            setup_decimation: h.decimation,
            first_stamp_minus_trigger_s: cine.stamp_times_s().and_then(|s| s.first().copied()),
            stamp_residual_max_s: resid,
        }),
        edge_fit,
        reference_frames: settings.reference_frames,
        edges_lost,
        exposure_s: h.exposure.map(|(e, _)| e),
        exposure_source: h.exposure.map(|(_, f)| f.to_string()),
    };
    Ok(Measured {
        index,
        time_s,
        u_left: t.u_left,
        u_right: t.u_right,
        time_at_index: time_at,
        metadata,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gap_frame(a: f64, b: f64) -> Frame {
        let row: Vec<u16> = (0..64)
            .map(|i| {
                let x = i as f64 + 0.5;
                let t = crate::pixel::edge_fraction(a - x, 0.6)
                    - crate::pixel::edge_fraction(b - x, 0.6);
                (10.0 + 200.0 * t).round() as u16
            })
            .collect();
        Frame::new(
            64,
            2,
            crate::frame::BitDepth::Eight,
            [row.clone(), row].concat(),
        )
        .expect("frame")
    }

    #[test]
    fn traces_end_where_a_bead_leaves_the_view() {
        let s = ExtractionSettings {
            rows: crate::edge::RowSelection::Range { start: 0, end: 2 },
            ..Default::default()
        };
        // 20 frames with both edges, then the left bead gone (bright to the left edge).
        let mut frames: Vec<Frame> = (0..20)
            .map(|k| gap_frame(20.0 + 0.01 * k as f64, 40.0))
            .collect();
        frames.extend((0..5).map(|_| gap_frame(-30.0, 40.0)));
        let (t, _, lost) = extract_until_lost(&frames, &s).expect("measured");
        assert_eq!(lost, Some(20));
        assert_eq!(t.u_left.len(), 20);
        // 8-bit rounding of a 200-level gap: within 0.01 px.
        assert!(
            (t.u_left[19] / s.pixel_size_m - 0.19).abs() < 0.01,
            "{}",
            t.u_left[19]
        );
        // Lost within the first frames: an error, as before.
        let early: Vec<Frame> = frames[15..].to_vec();
        assert!(matches!(
            extract_until_lost(&early, &s),
            Err(EdgeError::EdgeNotFound { frame: 5, .. })
        ));
    }

    #[test]
    fn frame_numbers_should_be_read_from_the_last_digits_with_an_optional_sign() {
        let n = |s: &str| frame_number(Path::new(s));
        assert_eq!(n("frame_00012.png"), Some(12));
        assert_eq!(n("frame_-0012.png"), Some(-12));
        assert_eq!(n("-0012.tif"), Some(-12));
        assert_eq!(n("shot-3_0012.tif"), Some(12));
        assert_eq!(n("frame-0012.png"), Some(12));
        assert_eq!(n("cam2 -7.png"), Some(-7));
        assert_eq!(n("frame.png"), None);
        assert_eq!(n("99999999999999999999999.png"), None);
    }

    #[test]
    fn recording_toml_should_refuse_unknown_keys_bad_values_and_contradictions() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path();
        let write = |text: &str| std::fs::write(dir.join(RECORDING_TOML), text).expect("write");
        assert_eq!(
            folder_timing(dir, TimingOptions::default()).expect("defaults"),
            FolderTiming {
                frame_rate: DEFAULT_FRAME_RATE,
                trigger_frame: 0,
                exposure: None
            }
        );
        write("frame_rate = 50000.0\ntrigger_frame = -20\nexposure_s = 4.5e-6\n");
        assert_eq!(
            folder_timing(dir, TimingOptions::default()).expect("file"),
            FolderTiming {
                frame_rate: 50_000.0,
                trigger_frame: -20,
                exposure: Some((4.5e-6, dir.join(RECORDING_TOML).display().to_string()))
            }
        );
        for (cli, key) in [
            (
                TimingOptions {
                    exposure_s: Some(2e-6),
                    ..TimingOptions::default()
                },
                "exposure_s",
            ),
            (
                TimingOptions {
                    trigger_frame: Some(3),
                    ..TimingOptions::default()
                },
                "trigger_frame",
            ),
        ] {
            let msg = folder_timing(dir, cli).expect_err(key).to_string();
            assert!(msg.contains("recording.toml") && msg.contains(key), "{msg}");
        }
        // An exposure longer than the frame period (20 us at 50,000 frames/s).
        write("frame_rate = 50000.0\nexposure_s = 2.5e-5\n");
        let msg = folder_timing(dir, TimingOptions::default())
            .expect_err("too long")
            .to_string();
        assert!(
            msg.contains("recording.toml") && msg.contains("exposure_s = 0.000025"),
            "{msg}"
        );
        write("frame_rate = 50000.0\ntrigger_frame = -20\n");
        let err = folder_timing(
            dir,
            TimingOptions {
                frame_rate: Some(40_000.0),
                ..TimingOptions::default()
            },
        )
        .expect_err("contradiction");
        let msg = err.to_string();
        assert!(
            msg.contains("recording.toml") && msg.contains("frame_rate") && msg.contains("50000"),
            "{msg}"
        );
        write("frame_rate = -3.0\n");
        let msg = folder_timing(dir, TimingOptions::default())
            .expect_err("negative")
            .to_string();
        assert!(
            msg.contains("recording.toml") && msg.contains("frame_rate = -3"),
            "{msg}"
        );
        write("fps = 3.0\n");
        let msg = folder_timing(dir, TimingOptions::default())
            .expect_err("unknown key")
            .to_string();
        assert!(
            msg.contains("recording.toml") && msg.contains("fps"),
            "{msg}"
        );
    }

    fn frame(v: u16) -> Frame {
        Frame::new(4, 4, crate::frame::BitDepth::Eight, vec![v; 16]).expect("frame")
    }

    fn save(dir: &Path, name: &str, v: u16) {
        let tmp = dir.join(format!(".tmp-{name}"));
        crate::frames::write_frames(&tmp, &[frame(v)], crate::frames::FrameFileFormat::Png)
            .expect("write");
        std::fs::rename(tmp.join("frame_00000.png"), dir.join(name)).expect("rename");
        std::fs::remove_dir(&tmp).expect("rmdir");
    }

    #[test]
    fn frames_should_be_ordered_by_number_and_duplicates_or_unnumbered_names_refused() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("a");
        std::fs::create_dir(&dir).expect("mkdir");
        save(&dir, "frame_-0002.png", 1);
        save(&dir, "frame_0010.png", 3);
        save(&dir, "frame_-0001.png", 2);
        let files = indexed_frame_files(&dir).expect("indexed");
        let idx: Vec<i64> = files.iter().map(|(i, _)| *i).collect();
        assert_eq!(idx, vec![-2, -1, 10], "by number, not by name");
        let (frames, timing) = read_indexed_frames(
            &dir,
            TimingOptions {
                frame_rate: Some(1000.0),
                trigger_frame: Some(-1),
                exposure_s: None,
            },
        )
        .expect("read");
        assert_eq!((timing.frame_rate, timing.trigger_frame), (1000.0, -1));
        assert_eq!(frames[0].2, frame(1));
        assert_eq!(gaps_of(&idx, (0.0, 1e-3)).len(), 10);
        assert_eq!(gaps_of(&idx, (0.0, 1e-3))[0].index, 0);

        save(&dir, "img_10.png", 4);
        let err = indexed_frame_files(&dir).expect_err("duplicate");
        let msg = err.to_string();
        assert!(matches!(
            err,
            RecordingError::DuplicateFrameNumber { index: 10, .. }
        ));
        assert!(
            msg.contains("frame_0010.png") && msg.contains("img_10.png"),
            "{msg}"
        );
        std::fs::remove_file(dir.join("img_10.png")).expect("rm");

        save(&dir, "last.png", 5);
        let err = indexed_frame_files(&dir).expect_err("no number");
        assert!(matches!(err, RecordingError::NoFrameNumber { .. }));
        assert!(err.to_string().contains("last.png"), "{err}");
    }

    #[test]
    fn a_cine_file_should_refuse_timing_from_the_command_line() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let path = tmp.path().join("x.cine");
        let err = measure_recording(
            &path,
            TimingOptions {
                frame_rate: Some(5.0),
                ..TimingOptions::default()
            },
            &ExtractionSettings::default(),
        )
        .expect_err("refused");
        assert!(err.to_string().contains("its own frame rate"), "{err}");
    }
}
