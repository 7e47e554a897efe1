//! The user-facing data files: `observations.csv` (the measured observables a
//! calibration fits) and `traces.csv` (measured displacement time series).
//!
//! Both are plain CSV, UTF-8 (a leading byte-order mark is accepted), with `\n` or
//! `\r\n` line ends. Whitespace around cells is ignored, fields may be quoted, blank
//! lines are skipped, and only traces.csv takes comment lines (before its header; see
//! below). Numbers are anything Rust's
//! `f64` parser accepts (`1.5`, `-2e-6`, `3.`); they must be finite (`inf` and `NaN`
//! are refused). Errors name the file, the 1-based line number (the header is line 1)
//! and the offending text.
//!
//! # observations.csv
//!
//! Long form, one observation a row:
//!
//! ```text
//! kind,index,value,sigma
//! arrival_time_s,10,1.234e-4,2.0e-6
//! peak_force_n,10,412.0,20.0
//! peak_displacement_m,22,3.2e-4,5.0e-6
//! time_to_peak_s,22,1.9e-3,1.0e-5
//! wave_speed_m_s,0,735.0,10.0
//! ```
//!
//! * `kind` is one of the [`ObservationKind`]s: `arrival_time_s` and `peak_force_n`
//!   are indexed by contact, `peak_displacement_m` and `time_to_peak_s` by bead, and
//!   `wave_speed_m_s` (a property of the chain) by `0`.
//! * Beads are numbered `1..=N` from the striker (bead 1). Contact `k` joins beads `k`
//!   and `k + 1`; contact `N` is the last bead against the wall, so contacts are also
//!   `1..=N`.
//! * `index` is written as an integer (`3`, not `3.0`).
//! * `value` is the measurement in the kind's SI unit ([`ObservationKind::unit`]),
//!   `sigma` > 0 its standard uncertainty in the same unit.
//! * Each `(kind, index)` appears at most once. Rows are kept in file order.
//! * A file with the header and no rows is valid (no observations).
//!
//! **Recordings.** A file may begin with a `recording` column (docs/model.md, "The
//! experiment's protocol": one recording is one strike, filmed by one camera):
//!
//! ```text
//! recording,kind,index,value,sigma
//! interface_04,arrival_time_s,4,1.234e-4,2.0e-6
//! interface_04,peak_displacement_m,5,3.2e-5,1.0e-7
//! interface_05,peak_displacement_m,5,3.1e-5,1.0e-7
//! ```
//!
//! * A recording name is 1 to 64 ASCII letters, digits, `_` or `-` (it becomes part of
//!   parameter names such as `recording.<name>.striker_velocity`).
//! * Each `(recording, kind, index)` appears at most once: a bead filmed in several
//!   recordings gives one observation in each (repeats are data, not duplicates).
//! * Without the column, the whole file is one recording (one strike filmed everywhere
//!   at once, [`SINGLE_RECORDING`]) and is written back without it.
//! * Rows of different recordings may interleave; [`Observations::recordings`] groups
//!   them.
//!
//! # traces.csv
//!
//! Wide form, one time sample a row:
//!
//! ```text
//! time_s,bead_2,bead_5,bead_3
//! 0.0,0.0,0.0,
//! 9.0e-6,1.2e-6,,0.0
//! 1.8e-5,4.9e-6,0.0,1.0e-8
//! ```
//!
//! * The header is `time_s` and then one `bead_<n>` column per measured bead, `n` in
//!   `1..=N` written without sign or leading zeros; any subset of beads, in any order,
//!   each at most once, at least one.
//! * `time_s` is the sample time in seconds, finite and strictly increasing, from the
//!   trigger (the time origin of every model prediction).
//! * Lines starting with `#` before the header are comments. One of them may state
//!   where the trigger is on the file's own clock, for files whose times are not from
//!   the trigger: `# trigger_time_s = 1.25e-3` (the first frame at 0 and the trigger
//!   1.25 ms later, say). The reader then subtracts it from every time, so a file shifted
//!   by a stated offset is the same recording. A comment that starts like that key in
//!   another spelling (`# Trigger_time_s: …`, `# trigger time = …`) is refused, so that
//!   a misspelt one does not silently leave the times unshifted; so is a shift that
//!   leaves the times not finite or not increasing.
//! * Another may state the camera's exposure: `# exposure_s = 4.5e-6`, how long each
//!   frame's exposure lasts (s, at least 0), centred on the frame's time. A frame then
//!   records each bead's mean position over its exposure, and the model predicts that
//!   mean (docs/model.md, "What a recording is"); without the comment the exposure is
//!   taken as instantaneous. Misspellings are refused as for the trigger's.
//! * Each bead cell is that bead's displacement in metres (positive toward the wall),
//!   or empty where the bead was not recorded at that sample: read as `None`.
//! * Every row has exactly as many cells as the header.
//!
//! Observables assume uniform sampling; [`Traces::sample_interval`] checks it.
//!
//! # Writing
//!
//! [`write_observations`] and [`write_traces`] write the same formats atomically: to a
//! temporary file in the target's directory, flushed to disk, then renamed over the
//! target, so a reader sees the old file or the new one, never a partial one. Numbers
//! are written in Rust's shortest round-trip form, so reading a written file gives back
//! the same values bit for bit.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;
use std::io::Write as _;
use std::ops::RangeInclusive;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::atomic::{AtomicU64, Ordering};

/// Header of `observations.csv`.
pub const OBSERVATIONS_HEADER: [&str; 4] = ["kind", "index", "value", "sigma"];

/// Header of `observations.csv` with a recording column (module docs, "Recordings").
pub const RECORDING_OBSERVATIONS_HEADER: [&str; 5] =
    ["recording", "kind", "index", "value", "sigma"];

/// Name of the one recording of observations without a recording column.
pub const SINGLE_RECORDING: &str = "all";

/// Longest recording name, characters.
pub const MAX_RECORDING_NAME: usize = 64;

/// Why `name` cannot name a recording (module docs, "Recordings"), or None if it can.
pub fn recording_name_problem(name: &str) -> Option<String> {
    if name.is_empty() {
        return Some("a recording name must not be empty".into());
    }
    if name.chars().count() > MAX_RECORDING_NAME {
        return Some(format!(
            "a recording name has at most {MAX_RECORDING_NAME} characters"
        ));
    }
    if !name
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
    {
        return Some("a recording name may contain only ASCII letters, digits, '_' and '-'".into());
    }
    None
}

/// Default relative tolerance of [`Traces::sample_interval`]: a spacing may differ
/// from the mean spacing by 0.1 %, enough for times written with 6 significant digits,
/// far too little to hide a dropped frame (100 %).
pub const DEFAULT_SAMPLING_REL_TOL: f64 = 1e-3;

/// Longest excerpt of a bad cell or row quoted in an error message.
const EXCERPT_CHARS: usize = 80;

// ====================================================================== errors

/// Errors reading or writing a data file. Every parse error names the file, the
/// 1-based line (the header is line 1) and the offending text.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// The file could not be read.
    #[error("{}: cannot read the file", .path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The file could not be written (or renamed into place).
    #[error("{}: cannot write the file", .path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The file has no header line (it is empty or blank).
    #[error("{}: the file is empty; expected the header line {expected:?}", .path.display())]
    Empty {
        /// The file.
        path: PathBuf,
        /// The header the format requires (or begins with).
        expected: String,
    },
    /// A line is not valid UTF-8.
    #[error("{}: line {line}: text is not valid UTF-8: {value:?}", .path.display())]
    NotUtf8 {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: u64,
        /// The cell, with invalid bytes replaced by U+FFFD.
        value: String,
    },
    /// The CSV reader failed.
    #[error("{}: line {line}: malformed CSV: {message}", .path.display())]
    Csv {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: u64,
        /// The reader's message.
        message: String,
    },
    /// The header of `observations.csv` is not `kind,index,value,sigma`.
    #[error("{}: line {line}: expected the header {expected:?}, found {found:?}", .path.display())]
    WrongHeader {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: u64,
        /// The header line found (cells joined by commas).
        found: String,
        /// The header required.
        expected: String,
    },
    /// A row with a different number of cells than the header.
    #[error("{}: line {line}: expected {expected} cells, found {found}: {row:?}", .path.display())]
    ColumnCount {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: u64,
        /// Cells in the header.
        expected: usize,
        /// Cells in this row.
        found: usize,
        /// The row (cells joined by commas).
        row: String,
    },
    /// An observation kind that is not one of [`ObservationKind::ALL`].
    #[error(
        "{}: line {line}: unknown observation kind {value:?} (expected one of {})",
        .path.display(), ObservationKind::list()
    )]
    UnknownKind {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: u64,
        /// The cell.
        value: String,
    },
    /// An index that is not written as an integer.
    #[error("{}: line {line}: index {value:?} is not an integer", .path.display())]
    NonIntegerIndex {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: u64,
        /// The cell.
        value: String,
    },
    /// An index outside the range its kind allows for this chain.
    #[error(
        "{}: line {line}: index {value} is out of range for {kind}: {}",
        .path.display(), range_phrase(.kind, .min, .max)
    )]
    IndexOutOfRange {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: u64,
        /// The observation kind.
        kind: ObservationKind,
        /// The cell.
        value: String,
        /// Smallest allowed index.
        min: usize,
        /// Largest allowed index.
        max: usize,
    },
    /// A cell that should be a number and is not.
    #[error("{}: line {line}: {column} {value:?} is not a number", .path.display())]
    InvalidNumber {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: u64,
        /// Column name (`value`, `sigma`, `time_s`, `bead_3`, ...).
        column: String,
        /// The cell.
        value: String,
    },
    /// A number that is infinite or NaN.
    #[error("{}: line {line}: {column} {value:?} is not finite", .path.display())]
    NonFiniteValue {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: u64,
        /// Column name.
        column: String,
        /// The cell.
        value: String,
    },
    /// A `sigma` that is not a finite number > 0.
    #[error("{}: line {line}: sigma {value:?} must be a finite number > 0", .path.display())]
    InvalidSigma {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: u64,
        /// The cell.
        value: String,
    },
    /// A second row with the same `(kind, index)`.
    #[error(
        "{}: line {line}: duplicate observation {kind} index {index} (first on line {first_line})",
        .path.display()
    )]
    DuplicateObservation {
        /// The file.
        path: PathBuf,
        /// 1-based line number of the repeat.
        line: u64,
        /// The observation kind.
        kind: ObservationKind,
        /// The index.
        index: usize,
        /// Line of the first occurrence.
        first_line: u64,
    },
    /// A `recording` cell that cannot name a recording.
    #[error("{}: line {line}: recording {value:?}: {reason}", .path.display())]
    InvalidRecording {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: u64,
        /// The cell.
        value: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A second row with the same `(recording, kind, index)`.
    #[error(
        "{}: line {line}: duplicate observation {kind} index {index} in recording {recording:?} (first on line {first_line})",
        .path.display()
    )]
    DuplicateInRecording {
        /// The file.
        path: PathBuf,
        /// 1-based line number of the repeat.
        line: u64,
        /// The recording.
        recording: String,
        /// The observation kind.
        kind: ObservationKind,
        /// The index.
        index: usize,
        /// Line of the first occurrence.
        first_line: u64,
    },
    /// Two traces files that give the same recording name.
    #[error(
        "recording {name:?} is named twice: by {} and by {} (each traces file is one recording, named by its file stem; rename one, or pass --same-strike if all files film one strike)",
        .first.display(), .second.display()
    )]
    RecordingNamedTwice {
        /// The recording name.
        name: String,
        /// The first file giving it.
        first: PathBuf,
        /// The second.
        second: PathBuf,
    },
    /// A row of `correlations.csv` that breaks a rule (see `correlations`).
    #[error("{}: line {line}: {value:?}: {reason}", .path.display())]
    InvalidCorrelation {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: u64,
        /// The offending cell or cells.
        value: String,
        /// What is wrong.
        reason: String,
    },
    /// The correlations of a file, valid row by row, that break a rule together (a
    /// matrix that is not positive definite).
    #[error("{}: {message}", .path.display())]
    Correlations {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A row of `windows.csv` that breaks a rule (see `windows`).
    #[error("{}:{line}: {value:?}: {reason}", .path.display())]
    InvalidWindow {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: u64,
        /// The offending text.
        value: String,
        /// What is wrong.
        reason: String,
    },
    /// A traces file whose stem cannot name a recording.
    #[error("{}: the file stem {value:?} cannot name a recording: {reason}", .path.display())]
    RecordingFileName {
        /// The file.
        path: PathBuf,
        /// Its stem.
        value: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A contact whose two beads were filmed in different recordings only.
    #[error("{0}")]
    ContactAcrossRecordings(Box<MixedContact>),
    /// A bad column name in the header of `traces.csv`.
    #[error(
        "{}: line {line}: column {column} header {value:?}: {reason}",
        .path.display()
    )]
    BadTraceHeader {
        /// The file.
        path: PathBuf,
        /// 1-based line number of the header.
        line: u64,
        /// 1-based column number.
        column: usize,
        /// The header cell.
        value: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A bead that has two columns in `traces.csv`.
    #[error(
        "{}: line {line}: column {column} header {value:?} repeats bead {bead} (first in column {first_column})",
        .path.display()
    )]
    DuplicateBead {
        /// The file.
        path: PathBuf,
        /// 1-based line number of the header.
        line: u64,
        /// 1-based column number of the repeat.
        column: usize,
        /// The header cell.
        value: String,
        /// The bead.
        bead: usize,
        /// 1-based column of the first occurrence.
        first_column: usize,
    },
    /// A `traces.csv` header with `time_s` only.
    #[error("{}: line {line}: no bead columns after time_s", .path.display())]
    NoBeadColumns {
        /// The file.
        path: PathBuf,
        /// 1-based line number of the header.
        line: u64,
    },
    /// A comment before a traces header that spells the trigger-time key another way,
    /// gives it a value that is not a finite number, or whose shift leaves the times not
    /// finite and increasing.
    #[error("{}: line {line}: {value:?}: {reason}", .path.display())]
    BadTraceComment {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: u64,
        /// The comment line.
        value: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A `time_s` cell that is infinite or NaN.
    #[error("{}: line {line}: time_s {value:?} is not finite", .path.display())]
    NonFiniteTime {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: u64,
        /// The cell.
        value: String,
    },
    /// A `time_s` not greater than the previous sample's.
    #[error(
        "{}: line {line}: time_s {value:?} is not after the previous sample's {previous:?}",
        .path.display()
    )]
    NonMonotonicTime {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: u64,
        /// The cell.
        value: String,
        /// The previous sample's time cell.
        previous: String,
    },
}

/// Errors validating [`Observations`] built in memory ([`Observations::new`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ObservationError {
    /// A recording window that names no recording of the observations, or breaks a rule
    /// (see [`windows`]).
    #[error("the window of recording {recording:?}: {reason}")]
    Window {
        /// The recording.
        recording: String,
        /// What is wrong.
        reason: String,
    },
    /// An index outside the range its kind allows.
    #[error("{kind} index {index} is out of range: {}", range_phrase(.kind, .min, .max))]
    IndexOutOfRange {
        /// The observation kind.
        kind: ObservationKind,
        /// The index given.
        index: usize,
        /// Smallest allowed index.
        min: usize,
        /// Largest allowed index.
        max: usize,
    },
    /// A value that is infinite or NaN.
    #[error("{kind} index {index}: value {value} is not finite")]
    NonFiniteValue {
        /// The observation kind.
        kind: ObservationKind,
        /// The index.
        index: usize,
        /// The value given.
        value: f64,
    },
    /// A sigma that is not a finite number > 0.
    #[error("{kind} index {index}: sigma {sigma} must be a finite number > 0")]
    InvalidSigma {
        /// The observation kind.
        kind: ObservationKind,
        /// The index.
        index: usize,
        /// The sigma given.
        sigma: f64,
    },
    /// Two observations with the same `(kind, index)`.
    #[error("duplicate observation {kind} index {index}")]
    Duplicate {
        /// The observation kind.
        kind: ObservationKind,
        /// The index.
        index: usize,
    },
    /// Two observations with the same `(recording, kind, index)`.
    #[error("duplicate observation {kind} index {index} in recording {recording:?}")]
    DuplicateInRecording {
        /// The recording.
        recording: String,
        /// The observation kind.
        kind: ObservationKind,
        /// The index.
        index: usize,
    },
    /// A name that cannot name a recording.
    #[error("recording {name:?}: {reason}")]
    InvalidRecording {
        /// The name given.
        name: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A pair of correlated observations that breaks a rule
    /// ([`Observations::with_correlations`]).
    #[error("correlation of {first} and {second}: {reason}")]
    Correlation {
        /// The first observation (kind, index, recording).
        first: String,
        /// The second.
        second: String,
        /// What is wrong.
        reason: String,
    },
    /// A recording whose correlation matrix is not positive definite.
    #[error("the correlations of recording {recording:?} do not form a positive-definite matrix")]
    NotPositiveDefinite {
        /// The recording.
        recording: String,
    },
    /// Replacement values of another length than the observations.
    #[error("{given} values for {expected} observations")]
    ValueCount {
        /// Values given.
        given: usize,
        /// Observations.
        expected: usize,
    },
}

/// Errors validating [`Traces`] built in memory ([`Traces::new`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TracesError {
    /// No bead series at all.
    #[error("traces need at least one bead")]
    NoBeads,
    /// A camera exposure that is not finite or is negative.
    #[error("the exposure {value} s must be finite and at least 0")]
    BadExposure {
        /// The exposure given, s.
        value: f64,
    },
    /// Traces of one strike that state different camera exposures.
    #[error("traces of one strike state different exposures: {first:?} s and {other:?} s")]
    DifferentExposures {
        /// The first traces' exposure, s.
        first: Option<f64>,
        /// Another's, s.
        other: Option<f64>,
    },
    /// A bead index outside `1..=n_beads`.
    #[error("bead {bead} is out of range 1..={n_beads}")]
    BeadOutOfRange {
        /// The bead given.
        bead: usize,
        /// Beads in the chain.
        n_beads: usize,
    },
    /// A bead given twice.
    #[error("bead {bead} is given twice")]
    DuplicateBead {
        /// The bead.
        bead: usize,
    },
    /// A bead series whose length differs from the time grid's.
    #[error("bead {bead} has {found} samples, the time grid {expected}")]
    LengthMismatch {
        /// The bead.
        bead: usize,
        /// Samples in the time grid.
        expected: usize,
        /// Samples in the bead's series.
        found: usize,
    },
    /// A time that is infinite or NaN (0-based sample index).
    #[error("time of sample {sample} is {value}, not finite")]
    NonFiniteTime {
        /// 0-based sample index.
        sample: usize,
        /// The time given.
        value: f64,
    },
    /// A time not greater than the previous one (0-based sample index).
    #[error("time of sample {sample} ({value}) is not after the previous one ({previous})")]
    NonMonotonicTime {
        /// 0-based sample index.
        sample: usize,
        /// The time given.
        value: f64,
        /// The previous sample's time.
        previous: f64,
    },
    /// Traces of one strike, merged row by row ([`merge_same_strike`]), that do not share
    /// a time grid: first samples more than 1 % of a period apart, or periods more than
    /// 0.1 % apart.
    #[error(
        "{file} starts at {start:e} s with interval {interval:e} s, {first_file} at \
         {first_start:e} s with {first_interval:e} s: traces are merged row by row and must \
         share one time grid; reduce such recordings one by one and concatenate their \
         observations"
    )]
    DifferentTimeGrids {
        /// The traces that differ (its file, or `traces <k>` for traces built in memory,
        /// 1-based).
        file: String,
        /// Its first sample time, s.
        start: f64,
        /// Its mean sample interval, s.
        interval: f64,
        /// The first traces, which set the grid.
        first_file: String,
        /// Their first sample time, s.
        first_start: f64,
        /// Their mean sample interval, s.
        first_interval: f64,
    },
    /// A displacement that is infinite or NaN (use `None` for a missing sample).
    #[error("bead {bead} sample {sample}: displacement {value} is not finite")]
    NonFiniteValue {
        /// The bead.
        bead: usize,
        /// 0-based sample index.
        sample: usize,
        /// The value given.
        value: f64,
    },
}

/// Where a sample came from: a file and a 1-based line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Location {
    /// The file.
    pub path: PathBuf,
    /// 1-based line number.
    pub line: u64,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: line {}", self.path.display(), self.line)
    }
}

/// A contact whose two beads are filmed, but only in different recordings
/// ([`DatasetError::ContactAcrossRecordings`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "contact {contact} joins beads {left_bead} and {right_bead}, which are filmed in different recordings: bead {left_bead} in {left_recording:?} ({}), bead {right_bead} in {right_recording:?} ({}); a contact's force and arrival need both beads of one recording (one strike)",
    .left_file.display(), .right_file.display()
)]
pub struct MixedContact {
    /// The contact.
    pub contact: usize,
    /// Its left bead.
    pub left_bead: usize,
    /// A recording filming the left bead.
    pub left_recording: String,
    /// That recording's file.
    pub left_file: PathBuf,
    /// Its right bead.
    pub right_bead: usize,
    /// A recording filming the right bead.
    pub right_recording: String,
    /// That recording's file.
    pub right_file: PathBuf,
}

/// Errors from [`Traces::sample_interval`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SamplingError {
    /// Fewer than two samples: no interval.
    #[error("{found} time sample(s): at least 2 are needed for a sample interval")]
    TooFewSamples {
        /// Samples present.
        found: usize,
    },
    /// A tolerance that is negative or not finite.
    #[error("relative tolerance must be finite and >= 0, got {rel_tol}")]
    InvalidTolerance {
        /// The tolerance given.
        rel_tol: f64,
    },
    /// A spacing that differs from the median spacing by more than the tolerance.
    #[error(
        "{}time step of {spacing} s before sample {sample} differs from the median step {expected} s by more than {rel_tol} relative",
        location_prefix(.location)
    )]
    NonUniform {
        /// File and line of the later sample of the pair, when read from a file.
        location: Option<Location>,
        /// 0-based index of the later sample of the pair.
        sample: usize,
        /// The spacing found, s.
        spacing: f64,
        /// The median spacing, s.
        expected: f64,
        /// The tolerance applied.
        rel_tol: f64,
    },
}

fn location_prefix(location: &Option<Location>) -> String {
    location
        .as_ref()
        .map(|l| format!("{l}: "))
        .unwrap_or_default()
}

// ====================================================================== observations

/// What is observed; the string forms are the `kind` cells of `observations.csv`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum ObservationKind {
    /// Arrival time of the incident pulse at a contact (centre of its FWHM), s.
    #[serde(rename = "arrival_time_s")]
    ArrivalTime,
    /// Peak force of the incident pulse at a contact, N.
    #[serde(rename = "peak_force_n")]
    PeakForce,
    /// Peak displacement of a bead, m.
    #[serde(rename = "peak_displacement_m")]
    PeakDisplacement,
    /// Time for a bead to reach its peak displacement, s.
    #[serde(rename = "time_to_peak_s")]
    TimeToPeak,
    /// Wave speed along the chain (index 0), m/s.
    #[serde(rename = "wave_speed_m_s")]
    WaveSpeed,
}

/// What an observation's index counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IndexKind {
    /// Contacts `1..=N`: contact `k` joins beads `k` and `k + 1`, contact `N` is the wall.
    Contact,
    /// Beads `1..=N`, bead 1 the striker.
    Bead,
    /// The whole chain: index 0 only.
    Chain,
}

impl IndexKind {
    /// The allowed indices for a chain of `n_beads`.
    pub fn range(self, n_beads: usize) -> RangeInclusive<usize> {
        match self {
            IndexKind::Contact | IndexKind::Bead => 1..=n_beads,
            IndexKind::Chain => 0..=0,
        }
    }
}

fn range_phrase(kind: &ObservationKind, min: &usize, max: &usize) -> String {
    match kind.index_kind() {
        IndexKind::Contact => format!(
            "expected a contact in {min}..={max} (contact k joins beads k and k+1, contact {max} is the wall)"
        ),
        IndexKind::Bead => format!("expected a bead in {min}..={max} (bead 1 is the striker)"),
        IndexKind::Chain => format!("expected {min}..={max}: it is a property of the whole chain"),
    }
}

impl ObservationKind {
    /// Every kind, in file-documentation order.
    pub const ALL: [ObservationKind; 5] = [
        ObservationKind::ArrivalTime,
        ObservationKind::PeakForce,
        ObservationKind::PeakDisplacement,
        ObservationKind::TimeToPeak,
        ObservationKind::WaveSpeed,
    ];

    /// The `kind` cell: `"arrival_time_s"`, `"peak_force_n"`, `"peak_displacement_m"`,
    /// `"time_to_peak_s"` or `"wave_speed_m_s"`.
    pub fn as_str(self) -> &'static str {
        match self {
            ObservationKind::ArrivalTime => "arrival_time_s",
            ObservationKind::PeakForce => "peak_force_n",
            ObservationKind::PeakDisplacement => "peak_displacement_m",
            ObservationKind::TimeToPeak => "time_to_peak_s",
            ObservationKind::WaveSpeed => "wave_speed_m_s",
        }
    }

    /// SI unit of the value and sigma: `"s"`, `"N"`, `"m"` or `"m/s"`.
    pub fn unit(self) -> &'static str {
        match self {
            ObservationKind::ArrivalTime | ObservationKind::TimeToPeak => "s",
            ObservationKind::PeakForce => "N",
            ObservationKind::PeakDisplacement => "m",
            ObservationKind::WaveSpeed => "m/s",
        }
    }

    /// What the index counts.
    pub fn index_kind(self) -> IndexKind {
        match self {
            ObservationKind::ArrivalTime | ObservationKind::PeakForce => IndexKind::Contact,
            ObservationKind::PeakDisplacement | ObservationKind::TimeToPeak => IndexKind::Bead,
            ObservationKind::WaveSpeed => IndexKind::Chain,
        }
    }

    /// The allowed indices for a chain of `n_beads`.
    pub fn index_range(self, n_beads: usize) -> RangeInclusive<usize> {
        self.index_kind().range(n_beads)
    }

    fn list() -> String {
        ObservationKind::ALL.map(ObservationKind::as_str).join(", ")
    }
}

impl fmt::Display for ObservationKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The text is not one of the [`ObservationKind`] names.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown observation kind {value:?}")]
pub struct UnknownKind {
    /// The text given.
    pub value: String,
}

impl FromStr for ObservationKind {
    type Err = UnknownKind;

    /// Parses the exact `kind` cell (case-sensitive).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        ObservationKind::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| UnknownKind {
                value: s.to_string(),
            })
    }
}

/// One measured observable.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// What is observed.
    pub kind: ObservationKind,
    /// Contact, bead or 0, per [`ObservationKind::index_kind`].
    pub index: usize,
    /// The measurement, in [`ObservationKind::unit`].
    pub value: f64,
    /// Its standard uncertainty (> 0), same unit.
    pub sigma: f64,
}

/// A validated set of observations for a chain of `n_beads`: indices in range, values
/// finite, sigmas finite and > 0, no `(recording, kind, index)` twice. Keeps the given
/// order.
///
/// Every observation belongs to a recording (one strike: docs/model.md, "The experiment's
/// protocol"). Observations built by [`Observations::new`] or read from a file without
/// a `recording` column form one recording, [`SINGLE_RECORDING`];
/// [`Observations::with_recordings`] names them. Consumers that predict every row from
/// one simulation treat all recordings as one strike; per-recording predictions group
/// the rows by [`Observations::recordings`].
#[derive(Debug, Clone, PartialEq)]
pub struct Observations {
    items: Vec<Observation>,
    n_beads: usize,
    /// `(kind, index, recording)` to row.
    lookup: BTreeMap<(ObservationKind, usize, usize), usize>,
    /// Recording (index into `recordings`) of each row.
    recording_of: Vec<usize>,
    /// Recording names, in order of first appearance.
    recordings: Vec<String>,
    /// Whether the recordings are named (written with a `recording` column).
    named: bool,
    /// Correlated pairs of rows (sorted, `a < b`; see [`correlations`]).
    correlations: Vec<Correlation>,
    /// Each recording's frames, by name, where known (see [`windows`]).
    windows: BTreeMap<String, RecordWindow>,
}

/// The observations of one recording (see [`Observations::recordings`]).
#[derive(Debug, Clone, Copy)]
pub struct RecordingObservations<'a> {
    observations: &'a Observations,
    index: usize,
}

impl<'a> RecordingObservations<'a> {
    /// 0-based position of the recording in [`Observations::recording_names`].
    pub fn index(&self) -> usize {
        self.index
    }

    /// The recording's name.
    pub fn name(&self) -> &'a str {
        &self.observations.recordings[self.index]
    }

    /// The rows (0-based positions in [`Observations::as_slice`]) of this recording, in
    /// order.
    pub fn rows(&self) -> impl Iterator<Item = usize> + 'a {
        let me = self.index;
        self.observations
            .recording_of
            .iter()
            .enumerate()
            .filter(move |(_, &r)| r == me)
            .map(|(i, _)| i)
    }

    /// `(row, observation)` of this recording, in order.
    pub fn iter(&self) -> impl Iterator<Item = (usize, &'a Observation)> + 'a {
        let items = &self.observations.items;
        self.rows().map(move |i| (i, &items[i]))
    }

    /// Number of observations in this recording.
    pub fn len(&self) -> usize {
        self.rows().count()
    }

    /// Whether the recording has none (never for a recording that exists).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The observation of `kind` at `index` in this recording, if present.
    pub fn get(&self, kind: ObservationKind, index: usize) -> Option<&'a Observation> {
        let o = self.observations;
        o.lookup
            .get(&(kind, index, self.index))
            .map(|&i| &o.items[i])
    }
}

fn check_observation(o: &Observation, n_beads: usize) -> Result<(), ObservationError> {
    let range = o.kind.index_range(n_beads);
    if !range.contains(&o.index) {
        return Err(ObservationError::IndexOutOfRange {
            kind: o.kind,
            index: o.index,
            min: *range.start(),
            max: *range.end(),
        });
    }
    if !o.value.is_finite() {
        return Err(ObservationError::NonFiniteValue {
            kind: o.kind,
            index: o.index,
            value: o.value,
        });
    }
    if !valid_sigma(o.sigma) {
        return Err(ObservationError::InvalidSigma {
            kind: o.kind,
            index: o.index,
            sigma: o.sigma,
        });
    }
    Ok(())
}

impl Observations {
    /// Validates `items` for a chain of `n_beads`, as one recording
    /// ([`SINGLE_RECORDING`]).
    ///
    /// # Errors
    /// [`ObservationError`] for the first observation that breaks a rule.
    pub fn new(items: Vec<Observation>, n_beads: usize) -> Result<Self, ObservationError> {
        let mut lookup = BTreeMap::new();
        for (i, o) in items.iter().enumerate() {
            check_observation(o, n_beads)?;
            if lookup.insert((o.kind, o.index, 0), i).is_some() {
                return Err(ObservationError::Duplicate {
                    kind: o.kind,
                    index: o.index,
                });
            }
        }
        Ok(Observations {
            recording_of: vec![0; items.len()],
            recordings: vec![SINGLE_RECORDING.to_string()],
            named: false,
            items,
            n_beads,
            lookup,
            correlations: Vec::new(),
            windows: BTreeMap::new(),
        })
    }

    /// Validates `(recording name, observation)` pairs for a chain of `n_beads`: the
    /// rules of [`Observations::new`] per recording, and names as the module docs say
    /// ("Recordings"). Recordings are numbered in order of first appearance.
    ///
    /// # Errors
    /// [`ObservationError`] for the first observation or name that breaks a rule.
    pub fn with_recordings(
        items: Vec<(String, Observation)>,
        n_beads: usize,
    ) -> Result<Self, ObservationError> {
        let mut recordings: Vec<String> = Vec::new();
        let mut recording_of = Vec::with_capacity(items.len());
        let mut lookup = BTreeMap::new();
        let mut rows = Vec::with_capacity(items.len());
        for (i, (name, o)) in items.into_iter().enumerate() {
            check_observation(&o, n_beads)?;
            let r = match recordings.iter().position(|x| *x == name) {
                Some(r) => r,
                None => {
                    if let Some(reason) = recording_name_problem(&name) {
                        return Err(ObservationError::InvalidRecording { name, reason });
                    }
                    recordings.push(name);
                    recordings.len() - 1
                }
            };
            if lookup.insert((o.kind, o.index, r), i).is_some() {
                return Err(ObservationError::DuplicateInRecording {
                    recording: recordings[r].clone(),
                    kind: o.kind,
                    index: o.index,
                });
            }
            recording_of.push(r);
            rows.push(o);
        }
        Ok(Observations {
            items: rows,
            n_beads,
            lookup,
            recording_of,
            recordings,
            named: true,
            correlations: Vec::new(),
            windows: BTreeMap::new(),
        })
    }

    /// The same observations (recordings, kinds, indices, sigmas) with other values, in
    /// row order: simulated data for the same design.
    ///
    /// # Errors
    /// [`ObservationError::ValueCount`] if `values` is not one per row;
    /// [`ObservationError::NonFiniteValue`] for a value that is not finite.
    pub fn with_values(&self, values: &[f64]) -> Result<Self, ObservationError> {
        if values.len() != self.items.len() {
            return Err(ObservationError::ValueCount {
                given: values.len(),
                expected: self.items.len(),
            });
        }
        let mut out = self.clone();
        for (o, &v) in out.items.iter_mut().zip(values) {
            if !v.is_finite() {
                return Err(ObservationError::NonFiniteValue {
                    kind: o.kind,
                    index: o.index,
                    value: v,
                });
            }
            o.value = v;
        }
        Ok(out)
    }

    /// The same observations with the correlations `list` between their errors
    /// (replacing any; see `correlations`).
    ///
    /// # Errors
    /// [`ObservationError::Correlation`] for a pair out of range, of a row with itself,
    /// spanning two recordings, given twice or with a coefficient outside (-1, 1);
    /// [`ObservationError::NotPositiveDefinite`] naming a recording whose matrix is not.
    pub fn with_correlations(mut self, list: Vec<Correlation>) -> Result<Self, ObservationError> {
        self.correlations = correlations::check(&self, list)?;
        Ok(self)
    }

    /// The correlated pairs of rows, sorted by `(a, b)` (none: independent errors).
    pub fn correlations(&self) -> &[Correlation] {
        &self.correlations
    }

    /// The same observations with the frames each recording was filmed over (replacing
    /// any; see [`windows`]).
    ///
    /// # Errors
    /// [`ObservationError::Window`] for a window of a recording these observations do not
    /// name, or with fewer than two frames, a frame interval not finite and > 0, or a first
    /// frame time not finite.
    pub fn with_windows(
        mut self,
        windows: BTreeMap<String, RecordWindow>,
    ) -> Result<Self, ObservationError> {
        for (name, w) in &windows {
            if !self.recordings.iter().any(|r| r == name) {
                return Err(ObservationError::Window {
                    recording: name.clone(),
                    reason: "no observation names this recording".into(),
                });
            }
            if let Some(reason) = w.problem() {
                return Err(ObservationError::Window {
                    recording: name.clone(),
                    reason,
                });
            }
        }
        self.windows = windows;
        Ok(self)
    }

    /// The frames recording `name` was filmed over, if known.
    pub fn window(&self, name: &str) -> Option<&RecordWindow> {
        self.windows.get(name)
    }

    /// Every known recording window, by name.
    pub fn windows(&self) -> &BTreeMap<String, RecordWindow> {
        &self.windows
    }

    /// The observations of `rows` (0-based, increasing, each once), with their
    /// recordings and the correlations among them: a subset keeps its meaning.
    ///
    /// # Panics
    /// If a row is out of range.
    pub fn select(&self, rows: &[usize]) -> Observations {
        let mut position = vec![usize::MAX; self.items.len()];
        for (i, &r) in rows.iter().enumerate() {
            position[r] = i;
        }
        let items: Vec<Observation> = rows.iter().map(|&r| self.items[r]).collect();
        let old_recording: Vec<usize> = rows.iter().map(|&r| self.recording_of[r]).collect();
        // Recordings renumbered in order of first appearance among the kept rows.
        let mut recordings: Vec<String> = Vec::new();
        let mut recording_of = Vec::with_capacity(rows.len());
        for &r in &old_recording {
            let name = &self.recordings[r];
            let k = match recordings.iter().position(|x| x == name) {
                Some(k) => k,
                None => {
                    recordings.push(name.clone());
                    recordings.len() - 1
                }
            };
            recording_of.push(k);
        }
        if recordings.is_empty() {
            recordings = self.recordings.iter().take(1).cloned().collect();
        }
        let lookup = items
            .iter()
            .zip(&recording_of)
            .enumerate()
            .map(|(i, (o, &r))| ((o.kind, o.index, r), i))
            .collect();
        let correlations = self
            .correlations
            .iter()
            .filter_map(|c| {
                let (a, b) = (position[c.a], position[c.b]);
                (a != usize::MAX && b != usize::MAX).then(|| Correlation {
                    a: a.min(b),
                    b: a.max(b),
                    rho: c.rho,
                })
            })
            .collect::<Vec<_>>();
        let mut correlations = correlations;
        correlations.sort_by_key(|c| (c.a, c.b));
        Observations {
            items,
            n_beads: self.n_beads,
            lookup,
            recording_of,
            recordings,
            named: self.named,
            correlations,
            windows: self.windows.clone(),
        }
    }

    /// Beads in the chain the observations were validated for.
    pub fn n_beads(&self) -> usize {
        self.n_beads
    }

    /// All observations, in the order given.
    pub fn as_slice(&self) -> &[Observation] {
        &self.items
    }

    /// Iterates over all observations, in the order given.
    pub fn iter(&self) -> std::slice::Iter<'_, Observation> {
        self.items.iter()
    }

    /// Number of observations.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// The observation of `kind` at `index`, if present; with several recordings, the
    /// one of the first recording (in [`Observations::recording_names`] order) that has
    /// it ([`RecordingObservations::get`] asks one recording).
    pub fn get(&self, kind: ObservationKind, index: usize) -> Option<&Observation> {
        self.lookup
            .range((kind, index, 0)..=(kind, index, usize::MAX))
            .next()
            .map(|(_, &i)| &self.items[i])
    }

    /// The observations of one kind, in increasing index order (and recording order
    /// within an index).
    pub fn of_kind(&self, kind: ObservationKind) -> impl Iterator<Item = &Observation> + '_ {
        self.lookup
            .range((kind, 0, 0)..=(kind, usize::MAX, usize::MAX))
            .map(|(_, &i)| &self.items[i])
    }

    /// Whether the recordings are named: read from a file with a `recording` column or
    /// built by [`Observations::with_recordings`] (and written with the column).
    pub fn has_recording_column(&self) -> bool {
        self.named
    }

    /// Recording names, in order of first appearance ([`SINGLE_RECORDING`] alone
    /// without a recording column).
    pub fn recording_names(&self) -> &[String] {
        &self.recordings
    }

    /// Number of recordings that have observations (0 for no observations).
    pub fn recording_count(&self) -> usize {
        if self.items.is_empty() {
            0
        } else {
            self.recordings.len()
        }
    }

    /// 0-based recording (position in [`Observations::recording_names`]) of row `row`.
    ///
    /// # Panics
    /// If `row` is not a row (`row >= len()`).
    pub fn recording_index(&self, row: usize) -> usize {
        self.recording_of[row]
    }

    /// Name of the recording of row `row`.
    ///
    /// # Panics
    /// If `row` is not a row (`row >= len()`).
    pub fn recording_of(&self, row: usize) -> &str {
        &self.recordings[self.recording_of[row]]
    }

    /// The recordings with their observations, in order of first appearance (none for
    /// no observations). Each recording is one strike: per-recording predictions read
    /// one simulation per group.
    pub fn recordings(&self) -> Vec<RecordingObservations<'_>> {
        (0..self.recording_count())
            .map(|index| RecordingObservations {
                observations: self,
                index,
            })
            .collect()
    }

    /// The observations of the recording named `name`, if it has any.
    pub fn recording(&self, name: &str) -> Option<RecordingObservations<'_>> {
        self.recordings().into_iter().find(|r| r.name() == name)
    }
}

impl<'a> IntoIterator for &'a Observations {
    type Item = &'a Observation;
    type IntoIter = std::slice::Iter<'a, Observation>;

    fn into_iter(self) -> Self::IntoIter {
        self.items.iter()
    }
}

fn valid_sigma(sigma: f64) -> bool {
    sigma.is_finite() && sigma > 0.0
}

/// Reads and validates `observations.csv` for a chain of `n_beads`.
///
/// # Errors
/// [`DatasetError::Read`] if the file cannot be read, else as [`parse_observations`].
pub fn read_observations(path: &Path, n_beads: usize) -> Result<Observations, DatasetError> {
    let bytes = read(path)?;
    parse_observations(&bytes, path, n_beads)
}

/// Parses the contents of an `observations.csv`; `path` is used only in error
/// messages.
///
/// # Errors
/// A [`DatasetError`] naming the path, line and text for: an empty file, a header
/// other than `kind,index,value,sigma` or `recording,kind,index,value,sigma`, a row
/// with another number of cells than the header, a recording name that breaks the rules
/// of the module docs, an unknown kind, a non-integer or out-of-range index, a value
/// that is not a finite number, a sigma that is not a finite number > 0, a repeated
/// `(kind, index)` (within a recording, with the recording column), or text that is
/// not UTF-8.
pub fn parse_observations(
    bytes: &[u8],
    path: &Path,
    n_beads: usize,
) -> Result<Observations, DatasetError> {
    let expected = OBSERVATIONS_HEADER.join(",");
    let mut rows = rows(bytes, path)?.into_iter();
    let Some(header) = rows.next() else {
        return Err(DatasetError::Empty {
            path: path.to_path_buf(),
            expected,
        });
    };
    let named = header.cells == RECORDING_OBSERVATIONS_HEADER;
    if !named && header.cells != OBSERVATIONS_HEADER {
        return Err(DatasetError::WrongHeader {
            path: path.to_path_buf(),
            line: header.line,
            found: excerpt(&header.cells.join(",")),
            expected: format!(
                "{expected} (or {})",
                RECORDING_OBSERVATIONS_HEADER.join(",")
            ),
        });
    }
    let width = header.cells.len();
    let mut items = Vec::new();
    let mut recordings: Vec<String> = Vec::new();
    let mut recording_of = Vec::new();
    let mut lookup = BTreeMap::new();
    let mut first_lines = BTreeMap::new();
    for row in rows {
        let at = At {
            path,
            line: row.line,
        };
        if row.cells.len() != width {
            return Err(at.column_count(width, &row.cells));
        }
        let (recording, rest) = if named {
            (Some(row.cells[0].as_str()), &row.cells[1..])
        } else {
            (None, &row.cells[..])
        };
        let [kind, index, value, sigma] = rest else {
            return Err(at.column_count(width, &row.cells));
        };
        let r = match recording {
            None => 0,
            Some(name) => match recordings.iter().position(|x| x == name) {
                Some(r) => r,
                None => {
                    if let Some(reason) = recording_name_problem(name) {
                        return Err(DatasetError::InvalidRecording {
                            path: path.to_path_buf(),
                            line: row.line,
                            value: excerpt(name),
                            reason,
                        });
                    }
                    recordings.push(name.to_string());
                    recordings.len() - 1
                }
            },
        };
        let kind: ObservationKind = kind.parse().map_err(|_| DatasetError::UnknownKind {
            path: path.to_path_buf(),
            line: row.line,
            value: excerpt(kind),
        })?;
        let index = parse_index(index, kind, n_beads, &at)?;
        let value_num = at.number("value", value)?;
        if !value_num.is_finite() {
            return Err(at.non_finite("value", value));
        }
        let sigma_num = at.number("sigma", sigma)?;
        if !valid_sigma(sigma_num) {
            return Err(DatasetError::InvalidSigma {
                path: path.to_path_buf(),
                line: row.line,
                value: excerpt(sigma),
            });
        }
        if let Some(&first_line) = first_lines.get(&(kind, index, r)) {
            return Err(match recording {
                None => DatasetError::DuplicateObservation {
                    path: path.to_path_buf(),
                    line: row.line,
                    kind,
                    index,
                    first_line,
                },
                Some(name) => DatasetError::DuplicateInRecording {
                    path: path.to_path_buf(),
                    line: row.line,
                    recording: name.to_string(),
                    kind,
                    index,
                    first_line,
                },
            });
        }
        first_lines.insert((kind, index, r), row.line);
        lookup.insert((kind, index, r), items.len());
        recording_of.push(r);
        items.push(Observation {
            kind,
            index,
            value: value_num,
            sigma: sigma_num,
        });
    }
    if !named {
        recordings.push(SINGLE_RECORDING.to_string());
    }
    Ok(Observations {
        items,
        n_beads,
        lookup,
        recording_of,
        recordings,
        named,
        correlations: Vec::new(),
        windows: BTreeMap::new(),
    })
}

/// An index cell: an optionally signed run of ASCII digits, then in the kind's range.
fn parse_index(
    text: &str,
    kind: ObservationKind,
    n_beads: usize,
    at: &At<'_>,
) -> Result<usize, DatasetError> {
    let digits = text
        .strip_prefix('-')
        .or_else(|| text.strip_prefix('+'))
        .unwrap_or(text);
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return Err(DatasetError::NonIntegerIndex {
            path: at.path.to_path_buf(),
            line: at.line,
            value: excerpt(text),
        });
    }
    let range = kind.index_range(n_beads);
    // A negative or overflowing integer is out of range, like one that is too large.
    match text.parse::<i128>().map(usize::try_from) {
        Ok(Ok(i)) if range.contains(&i) => Ok(i),
        _ => Err(DatasetError::IndexOutOfRange {
            path: at.path.to_path_buf(),
            line: at.line,
            kind,
            value: excerpt(text),
            min: *range.start(),
            max: *range.end(),
        }),
    }
}

/// Writes `observations.csv` atomically (see the [module docs](self)).
///
/// # Errors
/// [`DatasetError::Write`] if the temporary file cannot be created, written, synced or
/// renamed.
pub fn write_observations(path: &Path, observations: &Observations) -> Result<(), DatasetError> {
    write_atomic(path, format_observations(observations).as_bytes())
}

/// The text [`write_observations`] writes.
///
/// With named recordings ([`Observations::has_recording_column`]) the first column is
/// `recording`; otherwise the file has the four columns of a single recording.
pub fn format_observations(observations: &Observations) -> String {
    let named = observations.has_recording_column();
    let mut out = if named {
        RECORDING_OBSERVATIONS_HEADER.join(",")
    } else {
        OBSERVATIONS_HEADER.join(",")
    };
    out.push('\n');
    for (row, o) in observations.iter().enumerate() {
        if named {
            out.push_str(observations.recording_of(row));
            out.push(',');
        }
        out.push_str(&format!(
            "{},{},{},{}\n",
            o.kind,
            o.index,
            fmt_f64(o.value),
            fmt_f64(o.sigma)
        ));
    }
    out
}

// ====================================================================== traces

/// Measured displacement traces: a strictly increasing time grid and, for each
/// measured bead, one displacement per sample (`None` where not recorded).
///
/// Equality compares the data only, not where it was read from.
#[derive(Debug, Clone)]
pub struct Traces {
    time_s: Vec<f64>,
    beads: Vec<(usize, Vec<Option<f64>>)>,
    exposure_s: Option<f64>,
    origin: Option<Origin>,
}

/// The file a [`Traces`] was read from and the line of each sample.
#[derive(Debug, Clone)]
struct Origin {
    path: PathBuf,
    lines: Vec<u64>,
}

impl PartialEq for Traces {
    fn eq(&self, other: &Self) -> bool {
        self.time_s == other.time_s
            && self.beads == other.beads
            && self.exposure_s == other.exposure_s
    }
}

impl Traces {
    /// Validates traces for a chain of `n_beads`: at least one bead, bead indices in
    /// `1..=n_beads` and distinct, every series as long as the time grid, times finite
    /// and strictly increasing, displacements finite.
    ///
    /// # Errors
    /// [`TracesError`] for the first rule broken.
    pub fn new(
        time_s: Vec<f64>,
        beads: Vec<(usize, Vec<Option<f64>>)>,
        n_beads: usize,
    ) -> Result<Traces, TracesError> {
        if beads.is_empty() {
            return Err(TracesError::NoBeads);
        }
        for (sample, &t) in time_s.iter().enumerate() {
            if !t.is_finite() {
                return Err(TracesError::NonFiniteTime { sample, value: t });
            }
            if sample > 0 && t <= time_s[sample - 1] {
                return Err(TracesError::NonMonotonicTime {
                    sample,
                    value: t,
                    previous: time_s[sample - 1],
                });
            }
        }
        let mut seen = Vec::new();
        for (bead, series) in &beads {
            let bead = *bead;
            if !(1..=n_beads).contains(&bead) {
                return Err(TracesError::BeadOutOfRange { bead, n_beads });
            }
            if seen.contains(&bead) {
                return Err(TracesError::DuplicateBead { bead });
            }
            seen.push(bead);
            if series.len() != time_s.len() {
                return Err(TracesError::LengthMismatch {
                    bead,
                    expected: time_s.len(),
                    found: series.len(),
                });
            }
            if let Some((sample, value)) = series
                .iter()
                .enumerate()
                .find_map(|(i, v)| v.filter(|v| !v.is_finite()).map(|v| (i, v)))
            {
                return Err(TracesError::NonFiniteValue {
                    bead,
                    sample,
                    value,
                });
            }
        }
        Ok(Traces {
            time_s,
            beads,
            exposure_s: None,
            origin: None,
        })
    }

    /// These traces with the camera's exposure stated (module docs): each frame the
    /// beads' mean position over `exposure_s` seconds centred on its time.
    ///
    /// # Errors
    /// [`TracesError::BadExposure`] for an exposure that is not finite or negative.
    pub fn with_exposure(mut self, exposure_s: f64) -> Result<Traces, TracesError> {
        if !(exposure_s.is_finite() && exposure_s >= 0.0) {
            return Err(TracesError::BadExposure { value: exposure_s });
        }
        self.exposure_s = Some(exposure_s);
        Ok(self)
    }

    /// The camera's exposure, s, when the traces state it.
    pub fn exposure_s(&self) -> Option<f64> {
        self.exposure_s
    }

    /// Sample times, s.
    pub fn time_s(&self) -> &[f64] {
        &self.time_s
    }

    /// `(bead index, displacement series in m)` for each measured bead, in column order.
    pub fn beads(&self) -> &[(usize, Vec<Option<f64>>)] {
        &self.beads
    }

    /// The series of one bead, if it was measured.
    pub fn bead(&self, bead: usize) -> Option<&[Option<f64>]> {
        self.beads
            .iter()
            .find(|(b, _)| *b == bead)
            .map(|(_, s)| s.as_slice())
    }

    /// The measured beads, in column order.
    pub fn bead_indices(&self) -> impl Iterator<Item = usize> + '_ {
        self.beads.iter().map(|(b, _)| *b)
    }

    /// Number of time samples.
    pub fn len(&self) -> usize {
        self.time_s.len()
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.time_s.is_empty()
    }

    /// The file these traces were read from, if any.
    pub fn path(&self) -> Option<&Path> {
        self.origin.as_ref().map(|o| o.path.as_path())
    }

    /// Checks that the time grid is uniform and returns its sample interval, s.
    ///
    /// Every spacing must lie within `rel_tol` (relative) of the median spacing (the
    /// median, so that one dropped frame is blamed on its own line rather than shifting
    /// the reference for all); [`DEFAULT_SAMPLING_REL_TOL`] is a reasonable choice.
    /// The interval returned is then the mean spacing `(t_last - t_first) / (n - 1)`,
    /// the best estimate from rounded time stamps.
    ///
    /// # Errors
    /// [`SamplingError::NonUniform`] for the first spacing that deviates, naming the
    /// file and line of its later sample when the traces were read from a file;
    /// [`SamplingError::TooFewSamples`] below 2 samples;
    /// [`SamplingError::InvalidTolerance`] for a negative or non-finite `rel_tol`.
    pub fn sample_interval(&self, rel_tol: f64) -> Result<f64, SamplingError> {
        if !(rel_tol.is_finite() && rel_tol >= 0.0) {
            return Err(SamplingError::InvalidTolerance { rel_tol });
        }
        let t = &self.time_s;
        let n = t.len();
        if n < 2 {
            return Err(SamplingError::TooFewSamples { found: n });
        }
        let mut spacings: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
        spacings.sort_by(f64::total_cmp);
        let expected = spacings[(n - 1) / 2];
        for sample in 1..n {
            let spacing = t[sample] - t[sample - 1];
            if (spacing - expected).abs() > rel_tol * expected {
                return Err(SamplingError::NonUniform {
                    location: self.origin.as_ref().map(|o| Location {
                        path: o.path.clone(),
                        line: o.lines[sample],
                    }),
                    sample,
                    spacing,
                    expected,
                    rel_tol,
                });
            }
        }
        Ok((t[n - 1] - t[0]) / (n - 1) as f64)
    }
}

/// Reads and validates `traces.csv` for a chain of `n_beads`.
///
/// # Errors
/// [`DatasetError::Read`] if the file cannot be read, else as [`parse_traces`].
pub fn read_traces(path: &Path, n_beads: usize) -> Result<Traces, DatasetError> {
    let bytes = read(path)?;
    parse_traces(&bytes, path, n_beads)
}

/// Parses the contents of a `traces.csv`; `path` is used in error messages and
/// recorded for [`Traces::sample_interval`]'s.
///
/// # Errors
/// A [`DatasetError`] naming the path, line and text for: an empty file; a header
/// whose first cell is not `time_s`, a bead column not named `bead_<n>` with `n` in
/// `1..=n_beads`, a bead named twice, or no bead column; a row with a different number
/// of cells than the header; a time that is not a finite number or not after the
/// previous one; a bead cell that is neither empty nor a finite number; text that is
/// not UTF-8.
pub fn parse_traces(bytes: &[u8], path: &Path, n_beads: usize) -> Result<Traces, DatasetError> {
    let (bytes, stated) = trace_preamble(bytes, path)?;
    let mut traces = parse_trace_rows(&bytes, path, n_beads)?;
    traces.exposure_s = stated.exposure_s;
    if let Some((t0, line, text)) = stated.trigger {
        for t in &mut traces.time_s {
            *t -= t0;
        }
        let ok = traces.time_s.iter().all(|t| t.is_finite())
            && traces.time_s.windows(2).all(|w| w[1] > w[0]);
        if !ok {
            return Err(DatasetError::BadTraceComment {
                path: path.to_path_buf(),
                line,
                value: excerpt(&text),
                reason: "less this trigger time, the times are not finite and increasing"
                    .to_string(),
            });
        }
    }
    Ok(traces)
}

/// The `#` comment lines before a traces header (module docs): blanked out, keeping the
/// line numbers of the rest, and the stated trigger time if there is one.
/// The stated trigger time comes with its line and text, for an error about the shift.
type StatedTrigger = (f64, u64, String);

/// What a traces preamble states: the trigger's time and the camera's exposure.
#[derive(Default)]
struct Preamble {
    trigger: Option<StatedTrigger>,
    exposure_s: Option<f64>,
}

fn trace_preamble<'a>(
    bytes: &'a [u8],
    path: &Path,
) -> Result<(std::borrow::Cow<'a, [u8]>, Preamble), DatasetError> {
    let mut end = 0;
    let mut stated = Preamble::default();
    let mut line = 0_u64;
    while end < bytes.len() {
        let stop = bytes[end..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |p| end + p + 1);
        let text = String::from_utf8_lossy(&bytes[end..stop]);
        let text = text.trim_start_matches('\u{feff}').trim();
        line += 1;
        if text.is_empty() {
            end = stop;
            continue;
        }
        let Some(comment) = text.strip_prefix('#') else {
            break;
        };
        let bad = |reason: String| DatasetError::BadTraceComment {
            path: path.to_path_buf(),
            line,
            value: excerpt(text),
            reason,
        };
        let body = comment.trim();
        let lower = body.to_ascii_lowercase().replace(['-', ' '], "_");
        if lower.starts_with("trigger_time") {
            let value = body
                .split_once('=')
                .filter(|(key, _)| key.trim() == "trigger_time_s")
                .map(|(_, v)| v.trim())
                .ok_or_else(|| {
                    bad("the trigger's time on the file's clock is written \
                         `# trigger_time_s = <seconds>`"
                        .to_string())
                })?;
            let v: f64 = value
                .parse()
                .map_err(|_| bad("trigger_time_s must be a number of seconds".to_string()))?;
            if !v.is_finite() {
                return Err(bad("trigger_time_s must be finite".to_string()));
            }
            stated.trigger = Some((v, line, text.to_string()));
        } else if lower.starts_with("exposure") {
            let value = body
                .split_once('=')
                .filter(|(key, _)| key.trim() == "exposure_s")
                .map(|(_, v)| v.trim())
                .ok_or_else(|| {
                    bad("the camera's exposure is written `# exposure_s = <seconds>`".to_string())
                })?;
            let v: f64 = value
                .parse()
                .map_err(|_| bad("exposure_s must be a number of seconds".to_string()))?;
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad("exposure_s must be finite and at least 0".to_string()));
            }
            stated.exposure_s = Some(v);
        }
        end = stop;
    }
    if end == 0 {
        return Ok((std::borrow::Cow::Borrowed(bytes), stated));
    }
    let mut owned = bytes.to_vec();
    for b in &mut owned[..end] {
        if *b != b'\n' && *b != b'\r' {
            *b = b' ';
        }
    }
    Ok((std::borrow::Cow::Owned(owned), stated))
}

/// [`parse_traces`] after the preamble.
fn parse_trace_rows(bytes: &[u8], path: &Path, n_beads: usize) -> Result<Traces, DatasetError> {
    let mut rows = rows(bytes, path)?.into_iter();
    let Some(header) = rows.next() else {
        return Err(DatasetError::Empty {
            path: path.to_path_buf(),
            expected: "time_s,bead_<n>,...".to_string(),
        });
    };
    let bad_header = |column: usize, value: &str, reason: String| DatasetError::BadTraceHeader {
        path: path.to_path_buf(),
        line: header.line,
        column,
        value: excerpt(value),
        reason,
    };
    match header.cells.first() {
        Some(first) if first == "time_s" => {}
        first => {
            return Err(bad_header(
                1,
                first.map(String::as_str).unwrap_or(""),
                "the first column must be time_s".to_string(),
            ))
        }
    }
    let mut beads: Vec<(usize, Vec<Option<f64>>)> = Vec::new();
    for (j, name) in header.cells.iter().enumerate().skip(1) {
        let column = j + 1;
        let bead = parse_bead_name(name).ok_or_else(|| {
            bad_header(
                column,
                name,
                "expected bead_<n>, n a bead number without sign or leading zeros".to_string(),
            )
        })?;
        if !(1..=n_beads).contains(&bead) {
            return Err(bad_header(
                column,
                name,
                format!("bead number out of range 1..={n_beads}"),
            ));
        }
        if let Some(first) = beads.iter().position(|(b, _)| *b == bead) {
            return Err(DatasetError::DuplicateBead {
                path: path.to_path_buf(),
                line: header.line,
                column,
                value: excerpt(name),
                bead,
                first_column: first + 2,
            });
        }
        beads.push((bead, Vec::new()));
    }
    if beads.is_empty() {
        return Err(DatasetError::NoBeadColumns {
            path: path.to_path_buf(),
            line: header.line,
        });
    }
    let mut time_s: Vec<f64> = Vec::new();
    let mut lines = Vec::new();
    let mut previous: Option<String> = None;
    for row in rows {
        let at = At {
            path,
            line: row.line,
        };
        if row.cells.len() != header.cells.len() {
            return Err(at.column_count(header.cells.len(), &row.cells));
        }
        let time_text = &row.cells[0];
        let t = at.number("time_s", time_text)?;
        if !t.is_finite() {
            return Err(DatasetError::NonFiniteTime {
                path: path.to_path_buf(),
                line: row.line,
                value: excerpt(time_text),
            });
        }
        if let (Some(&last), Some(prev)) = (time_s.last(), &previous) {
            if t <= last {
                return Err(DatasetError::NonMonotonicTime {
                    path: path.to_path_buf(),
                    line: row.line,
                    value: excerpt(time_text),
                    previous: excerpt(prev),
                });
            }
        }
        for ((bead, series), cell) in beads.iter_mut().zip(&row.cells[1..]) {
            if cell.is_empty() {
                series.push(None);
                continue;
            }
            // The column name is built only on the error path: this loop is the bulk.
            match cell.parse::<f64>() {
                Ok(v) if v.is_finite() => series.push(Some(v)),
                Ok(_) => return Err(at.non_finite(&format!("bead_{bead}"), cell)),
                Err(_) => return Err(at.invalid_number(&format!("bead_{bead}"), cell)),
            }
        }
        time_s.push(t);
        lines.push(row.line);
        previous = Some(time_text.clone());
    }
    Ok(Traces {
        time_s,
        beads,
        exposure_s: None,
        origin: Some(Origin {
            path: path.to_path_buf(),
            lines,
        }),
    })
}

/// `bead_<n>` with `n` a positive decimal integer without sign or leading zeros.
fn parse_bead_name(name: &str) -> Option<usize> {
    let digits = name.strip_prefix("bead_")?;
    let canonical = !digits.is_empty()
        && digits.bytes().all(|b| b.is_ascii_digit())
        && !digits.starts_with('0');
    if canonical {
        // Too many digits for usize: treated as out of range by the caller.
        Some(digits.parse().unwrap_or(usize::MAX))
    } else {
        None
    }
}

/// Writes `traces.csv` atomically (see the [module docs](self)).
///
/// # Errors
/// [`DatasetError::Write`] if the temporary file cannot be created, written, synced or
/// renamed.
pub fn write_traces(path: &Path, traces: &Traces) -> Result<(), DatasetError> {
    write_atomic(path, format_traces(traces).as_bytes())
}

/// The text [`write_traces`] writes.
pub fn format_traces(traces: &Traces) -> String {
    let mut out = String::new();
    if let Some(e) = traces.exposure_s {
        out.push_str(&format!("# exposure_s = {}\n", fmt_f64(e)));
    }
    out.push_str("time_s");
    for (bead, _) in &traces.beads {
        out.push_str(&format!(",bead_{bead}"));
    }
    out.push('\n');
    for (i, t) in traces.time_s.iter().enumerate() {
        out.push_str(&fmt_f64(*t));
        for (_, series) in &traces.beads {
            out.push(',');
            if let Some(v) = series[i] {
                out.push_str(&fmt_f64(v));
            }
        }
        out.push('\n');
    }
    out
}

// ====================================================================== shared

/// A non-blank CSV record and the line it starts on.
struct Row {
    line: u64,
    cells: Vec<String>,
}

/// Splits `bytes` into trimmed records with true 1-based line numbers, skipping blank
/// (and whitespace-only) lines.
///
/// The csv crate's own line counter lags over skipped blank lines, so the line is
/// computed from the record's byte offset: the offset points just past the previous
/// record's terminator, and any blank lines before the record are skipped first.
fn rows(bytes: &[u8], path: &Path) -> Result<Vec<Row>, DatasetError> {
    let newlines: Vec<usize> = bytes
        .iter()
        .enumerate()
        .filter_map(|(i, &b)| (b == b'\n').then_some(i))
        .collect();
    let line_at = |offset: usize| -> u64 {
        let start = bytes
            .get(offset..)
            .and_then(|rest| rest.iter().position(|&b| b != b'\n' && b != b'\r'))
            .map_or(bytes.len(), |skip| offset + skip);
        1 + newlines.partition_point(|&p| p < start) as u64
    };
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(bytes);
    let mut record = csv::ByteRecord::new();
    let mut rows = Vec::new();
    loop {
        let offset = reader.position().byte() as usize;
        match reader.read_byte_record(&mut record) {
            Ok(false) => break,
            Ok(true) => {}
            Err(e) => {
                return Err(DatasetError::Csv {
                    path: path.to_path_buf(),
                    line: line_at(offset),
                    message: e.to_string(),
                })
            }
        }
        let offset = record.position().map_or(offset, |p| p.byte() as usize);
        let line = line_at(offset);
        let cells = record
            .iter()
            .map(|cell| match std::str::from_utf8(cell) {
                Ok(s) => Ok(s.to_string()),
                Err(_) => Err(DatasetError::NotUtf8 {
                    path: path.to_path_buf(),
                    line,
                    value: excerpt(&String::from_utf8_lossy(cell)),
                }),
            })
            .collect::<Result<Vec<_>, _>>()?;
        if cells.len() == 1 && cells[0].is_empty() {
            continue;
        }
        rows.push(Row { line, cells });
    }
    Ok(rows)
}

/// A line of a file, for building errors.
struct At<'a> {
    path: &'a Path,
    line: u64,
}

impl At<'_> {
    fn number(&self, column: &str, text: &str) -> Result<f64, DatasetError> {
        text.parse::<f64>()
            .map_err(|_| self.invalid_number(column, text))
    }

    fn invalid_number(&self, column: &str, text: &str) -> DatasetError {
        DatasetError::InvalidNumber {
            path: self.path.to_path_buf(),
            line: self.line,
            column: column.to_string(),
            value: excerpt(text),
        }
    }

    fn non_finite(&self, column: &str, text: &str) -> DatasetError {
        DatasetError::NonFiniteValue {
            path: self.path.to_path_buf(),
            line: self.line,
            column: column.to_string(),
            value: excerpt(text),
        }
    }

    fn column_count(&self, expected: usize, cells: &[String]) -> DatasetError {
        DatasetError::ColumnCount {
            path: self.path.to_path_buf(),
            line: self.line,
            expected,
            found: cells.len(),
            row: excerpt(&cells.join(",")),
        }
    }
}

/// At most [`EXCERPT_CHARS`] characters of `text`, with `...` if cut.
fn excerpt(text: &str) -> String {
    match text.char_indices().nth(EXCERPT_CHARS) {
        None => text.to_string(),
        Some((cut, _)) => format!("{}...", &text[..cut]),
    }
}

fn read(path: &Path) -> Result<Vec<u8>, DatasetError> {
    std::fs::read(path).map_err(|source| DatasetError::Read {
        path: path.to_path_buf(),
        source,
    })
}

/// Shortest round-trip decimal: plain for magnitudes in [1e-4, 1e15), else exponent.
fn fmt_f64(x: f64) -> String {
    let a = x.abs();
    if a == 0.0 || (1e-4..1e15).contains(&a) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

/// Distinguishes temporary files of concurrent writers within one process.
static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Writes `bytes` to a temporary file beside `path`, syncs it and renames it over
/// `path`. The temporary file is removed if any step fails.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DatasetError> {
    let error = |source| DatasetError::Write {
        path: path.to_path_buf(),
        source,
    };
    let name = path.file_name().ok_or_else(|| {
        error(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "the path has no file name",
        ))
    })?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let tmp = dir.join(format!(
        ".{}.tmp-{}-{}",
        name.to_string_lossy(),
        std::process::id(),
        TEMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let result = (|| {
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        drop(file);
        std::fs::rename(&tmp, path)
    })();
    result.map_err(|e| {
        // Best effort: the temporary file may not exist if creating it failed.
        let _ = std::fs::remove_file(&tmp);
        error(e)
    })
}

mod correlations;
pub use correlations::{
    correlations_path_for, format_correlations, parse_correlations, read_correlations,
    write_correlations, write_observations_with_correlations, Correlation, Whitener,
    CORRELATIONS_HEADER, RECORDING_CORRELATIONS_HEADER,
};
mod recordings;
pub use recordings::{merge_same_strike, recording_name_of, Recording, RecordingSet};
mod windows;
pub use windows::{
    format_windows, parse_windows, read_windows, windows_path_for, RecordWindow, WINDOWS_HEADER,
};

#[cfg(test)]
mod tests;
