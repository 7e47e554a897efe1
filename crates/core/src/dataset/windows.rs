//! `<stem>.windows.csv`: the frames each recording was filmed over, the companion of an
//! observations file that `beadfit observe` writes and a study reads by default
//! (docs/model.md, "What a recording is": whatever is compared with a recording is predicted
//! over that recording's own frames, not over the setup's `duration`).
//!
//! ```text
//! recording,first_time_s,frame_interval_s,frames
//! all,0,9.000009000009e-6,778
//! ```
//!
//! or, when a recording states its camera's exposure (the traces' `# exposure_s`
//! comment), with a fifth column `exposure_s`:
//!
//! ```text
//! recording,first_time_s,frame_interval_s,frames,exposure_s
//! rec_01_interface_03,-8.1e-5,9.000009000009e-6,320,4.5e-6
//! ```
//!
//! * One row per recording: its name (`all` for observations without a recording
//!   column), the time of its first frame on its own clock (s; since impact for one
//!   strike filmed everywhere, since the trigger's frame for a recording of the paper's
//!   protocol, so pre-trigger frames make it negative), the frame interval (s, > 0) and
//!   the number of frames (at least 2) of the contiguous run the observations come from.
//! * `exposure_s` (optional column, 0 when absent): how long each frame's exposure
//!   lasts, s, centred on the frame's time; at least 0 and at most the frame interval.
//!   A frame records the beads' mean position over its exposure (motion blur), and the
//!   model predicts the same mean (docs/model.md, "What a recording is").
//! * Every name must be a recording of the observations; a recording without a row is
//!   predicted over the setup's `duration`, as before windows existed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::{excerpt, read, rows, At, DatasetError, Observations};

/// Header of `windows.csv`.
pub const WINDOWS_HEADER: [&str; 4] = ["recording", "first_time_s", "frame_interval_s", "frames"];
/// The optional fifth column of `windows.csv` (module docs).
pub const EXPOSURE_COLUMN: &str = "exposure_s";

/// The frames of one recording: `first_time_s + j frame_interval_s`, `j = 0..frames`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordWindow {
    /// Time of the first frame on the recording's clock, s.
    pub first_time_s: f64,
    /// Frame interval, s.
    pub frame_interval_s: f64,
    /// Number of frames.
    pub frames: usize,
    /// Length of each frame's exposure, centred on its time, s (0: instantaneous).
    pub exposure_s: f64,
}

impl RecordWindow {
    /// Time of the last frame, s.
    pub fn last_time_s(&self) -> f64 {
        self.first_time_s + (self.frames.saturating_sub(1)) as f64 * self.frame_interval_s
    }

    /// The first frame's index on a grid `k frame_interval_s` from the clock's origin,
    /// when the first frame lies on that grid (within 1e-6 of a frame); `None` when the
    /// frames are off the grid by a phase.
    pub fn first_index(&self) -> Option<i64> {
        let k = self.first_time_s / self.frame_interval_s;
        let r = k.round();
        ((k - r).abs() <= 1e-6).then_some(r as i64)
    }

    /// The window as frames of a grid `k frame` from its clock's origin: (index of its
    /// first frame, number of frames).
    ///
    /// # Errors
    /// A message for frames at another interval than `frame` (relative 1e-9) or off that
    /// grid by a phase.
    pub fn on_grid(&self, frame: f64) -> Result<(i64, usize), String> {
        if (self.frame_interval_s - frame).abs() > 1e-9 * frame {
            return Err(format!(
                "its frames are {} s apart, the study's frame rate gives {frame} s",
                self.frame_interval_s
            ));
        }
        let k0 = self.first_index().ok_or_else(|| {
            format!(
                "its first frame at {} s is not a whole number of frames from its clock's origin",
                self.first_time_s
            )
        })?;
        Ok((k0, self.frames))
    }

    /// Why this window is not valid, if it is not.
    pub fn problem(&self) -> Option<String> {
        if !self.first_time_s.is_finite() {
            return Some(format!("first_time_s {} is not finite", self.first_time_s));
        }
        if !(self.frame_interval_s.is_finite() && self.frame_interval_s > 0.0) {
            return Some(format!(
                "frame_interval_s {} must be finite and > 0",
                self.frame_interval_s
            ));
        }
        if self.frames < 2 {
            return Some(format!("{} frames: at least 2 are needed", self.frames));
        }
        if !(self.exposure_s.is_finite()
            && self.exposure_s >= 0.0
            && self.exposure_s <= self.frame_interval_s * (1.0 + 1e-9))
        {
            return Some(format!(
                "exposure_s {} must be finite, at least 0 and at most the frame interval {} s",
                self.exposure_s, self.frame_interval_s
            ));
        }
        None
    }
}

/// The companion windows file of an observations file: `<stem>.windows.csv` in the same
/// folder (`observations.csv` -> `observations.windows.csv`).
pub fn windows_path_for(observations: &Path) -> PathBuf {
    super::correlations::companion_path(observations, "windows")
}

/// The windows file of `obs` (module docs), rows in name order; numbers in Rust's
/// shortest round-trip form. The `exposure_s` column is written when a window has a
/// non-zero exposure (so that files without exposures read as they always did).
pub fn format_windows(obs: &Observations) -> String {
    let exposed = obs.windows().values().any(|w| w.exposure_s != 0.0);
    let mut out = WINDOWS_HEADER.join(",");
    if exposed {
        out.push(',');
        out.push_str(EXPOSURE_COLUMN);
    }
    out.push('\n');
    for (name, w) in obs.windows() {
        out.push_str(&format!(
            "{name},{:?},{:?},{}",
            w.first_time_s, w.frame_interval_s, w.frames
        ));
        if exposed {
            out.push_str(&format!(",{:?}", w.exposure_s));
        }
        out.push('\n');
    }
    out
}

/// Reads `windows.csv` at `path` for `obs` (read from `obs_path`, named in messages) and
/// returns `obs` with them.
///
/// # Errors
/// [`DatasetError::Read`] if the file cannot be read, else as [`parse_windows`].
pub fn read_windows(
    path: &Path,
    obs: Observations,
    obs_path: &Path,
) -> Result<Observations, DatasetError> {
    let bytes = read(path)?;
    parse_windows(&bytes, path, obs, obs_path)
}

/// Parses a `windows.csv` for `obs`; `path` and `obs_path` are used only in messages.
///
/// # Errors
/// A [`DatasetError`] naming the file, line and text for: an empty file, another header,
/// a row with another number of cells, a number that does not parse, a recording not in
/// `obs_path` or given twice, and a window that breaks a rule of the module docs.
pub fn parse_windows(
    bytes: &[u8],
    path: &Path,
    obs: Observations,
    obs_path: &Path,
) -> Result<Observations, DatasetError> {
    let expected = WINDOWS_HEADER.join(",");
    let mut lines = rows(bytes, path)?.into_iter();
    let Some(header) = lines.next() else {
        return Err(DatasetError::Empty {
            path: path.to_path_buf(),
            expected,
        });
    };
    let exposed = header.cells.len() == WINDOWS_HEADER.len() + 1
        && header.cells.last().is_some_and(|c| c == EXPOSURE_COLUMN);
    let given = header.cells[..header.cells.len() - usize::from(exposed)].join(",");
    if given != expected {
        return Err(DatasetError::WrongHeader {
            path: path.to_path_buf(),
            line: header.line,
            found: excerpt(&header.cells.join(",")),
            expected: format!("{expected} (and optionally ,{EXPOSURE_COLUMN})"),
        });
    }
    let columns = WINDOWS_HEADER.len() + usize::from(exposed);
    let mut windows = BTreeMap::new();
    for row in lines {
        let at = At {
            path,
            line: row.line,
        };
        if row.cells.len() != columns {
            return Err(at.column_count(columns, &row.cells));
        }
        let (name, first, interval, frames) =
            (&row.cells[0], &row.cells[1], &row.cells[2], &row.cells[3]);
        let invalid = |value: &str, reason: String| DatasetError::InvalidWindow {
            path: path.to_path_buf(),
            line: row.line,
            value: excerpt(value),
            reason,
        };
        if !obs.recording_names().iter().any(|r| r == name) {
            return Err(invalid(
                name,
                format!("no recording of that name in {}", obs_path.display()),
            ));
        }
        let window = RecordWindow {
            first_time_s: at.number("first_time_s", first)?,
            frame_interval_s: at.number("frame_interval_s", interval)?,
            frames: frames
                .parse()
                .map_err(|_| invalid(frames, "frames must be a whole number".into()))?,
            exposure_s: match row.cells.get(4) {
                Some(cell) => at.number(EXPOSURE_COLUMN, cell)?,
                None => 0.0,
            },
        };
        if let Some(reason) = window.problem() {
            return Err(invalid(&row.cells.join(","), reason));
        }
        if windows.insert(name.clone(), window).is_some() {
            return Err(invalid(name, "the recording has a window already".into()));
        }
    }
    obs.with_windows(windows)
        .map_err(|e| DatasetError::Correlations {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
}
