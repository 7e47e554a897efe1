//! Measured traces grouped into recordings (docs/model.md, "The experiment's protocol").
//!
//! One camera films one interface per strike in the paper's protocol, so each traces
//! file is one recording of one strike, named by its file stem
//! ([`RecordingSet::per_file`]). A multi-camera rig or a full-field view films several
//! interfaces of the same strike: [`RecordingSet::same_strike`] merges the files into one
//! recording, each bead from the first file that has it (beadfit's behaviour before
//! recordings existed).
//!
//! A contact's force and arrival come from the relative approach of its two beads, so
//! both must be filmed in the same recording: the approach of bead `k` in one strike and
//! bead `k + 1` in another is meaningless. [`RecordingSet::check_contacts`] refuses such
//! a contact, naming both recordings.

use std::path::{Path, PathBuf};

use super::{recording_name_problem, DatasetError, MixedContact, Traces, TracesError};

/// One recording: the traces of one strike.
#[derive(Debug, Clone)]
pub struct Recording {
    /// Its name (the traces file's stem; [`super::SINGLE_RECORDING`] for merged files).
    pub name: String,
    /// The traces.
    pub traces: Traces,
    /// The traces files it comes from (one, unless merged).
    pub files: Vec<PathBuf>,
}

impl Recording {
    /// Whether bead `bead` (1-based) is filmed in this recording.
    pub fn films(&self, bead: usize) -> bool {
        self.traces.bead(bead).is_some()
    }

    /// The file to name in messages (the first).
    pub fn file(&self) -> &Path {
        self.files.first().map_or(Path::new(""), PathBuf::as_path)
    }
}

/// Traces files as recordings.
#[derive(Debug, Clone)]
pub struct RecordingSet {
    recordings: Vec<Recording>,
    same_strike: bool,
}

/// A file's stem as a recording name.
///
/// # Errors
/// [`DatasetError::RecordingFileName`] for a path without a stem or a stem that cannot
/// name a recording (see the [dataset docs](super)).
pub fn recording_name_of(path: &Path) -> Result<String, DatasetError> {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    match recording_name_problem(&stem) {
        None => Ok(stem),
        Some(reason) => Err(DatasetError::RecordingFileName {
            path: path.to_path_buf(),
            value: stem,
            reason,
        }),
    }
}

impl RecordingSet {
    /// Each traces file its own recording, named by its file stem (traces built in
    /// memory, without a file, are named `recording_<n>`, n from 1), in name order.
    ///
    /// # Errors
    /// [`DatasetError::RecordingNamedTwice`] if two files give the same name (naming
    /// both files); [`DatasetError::RecordingFileName`] for a stem that cannot name a
    /// recording.
    pub fn per_file(list: Vec<Traces>) -> Result<RecordingSet, DatasetError> {
        let mut recordings: Vec<Recording> = Vec::with_capacity(list.len());
        for (i, traces) in list.into_iter().enumerate() {
            let (name, files) = match traces.path() {
                Some(p) => (recording_name_of(p)?, vec![p.to_path_buf()]),
                None => (format!("recording_{}", i + 1), Vec::new()),
            };
            if let Some(first) = recordings.iter().find(|r| r.name == name) {
                return Err(DatasetError::RecordingNamedTwice {
                    name,
                    first: first.file().to_path_buf(),
                    second: files.first().cloned().unwrap_or_default(),
                });
            }
            recordings.push(Recording {
                name,
                traces,
                files,
            });
        }
        Ok(RecordingSet::in_name_order(recordings))
    }

    /// A per-recording set in name order: the order in which the files are given carries
    /// no information, so it must not reach the observations or the fit.
    fn in_name_order(mut recordings: Vec<Recording>) -> RecordingSet {
        recordings.sort_by(|a, b| a.name.cmp(&b.name));
        RecordingSet {
            recordings,
            same_strike: false,
        }
    }

    /// Recordings named in memory (e.g. by a virtual experiment), in name order.
    ///
    /// # Errors
    /// [`DatasetError::RecordingNamedTwice`] for a name given twice,
    /// [`DatasetError::RecordingFileName`] for a name that cannot name a recording.
    pub fn named(list: Vec<(String, Traces)>) -> Result<RecordingSet, DatasetError> {
        let mut recordings: Vec<Recording> = Vec::with_capacity(list.len());
        for (name, traces) in list {
            let files: Vec<PathBuf> = traces.path().map(Path::to_path_buf).into_iter().collect();
            if let Some(reason) = recording_name_problem(&name) {
                return Err(DatasetError::RecordingFileName {
                    path: files.first().cloned().unwrap_or_default(),
                    value: name,
                    reason,
                });
            }
            if let Some(first) = recordings.iter().find(|r| r.name == name) {
                return Err(DatasetError::RecordingNamedTwice {
                    name,
                    first: first.file().to_path_buf(),
                    second: files.first().cloned().unwrap_or_default(),
                });
            }
            recordings.push(Recording {
                name,
                traces,
                files,
            });
        }
        Ok(RecordingSet::in_name_order(recordings))
    }

    /// All files one strike, merged into one recording ([`super::SINGLE_RECORDING`]):
    /// the union of their beads, each bead from the first file that has it; the files
    /// must share the time grid (the shortest is used).
    ///
    /// # Errors
    /// [`TracesError`] if the merged traces do not validate (no beads at all).
    pub fn same_strike(list: Vec<Traces>, n_beads: usize) -> Result<RecordingSet, TracesError> {
        let files = list
            .iter()
            .filter_map(|t| t.path().map(Path::to_path_buf))
            .collect();
        let traces = merge_same_strike(&list, n_beads)?;
        Ok(RecordingSet {
            recordings: vec![Recording {
                name: super::SINGLE_RECORDING.to_string(),
                traces,
                files,
            }],
            same_strike: true,
        })
    }

    /// The recordings, in name order.
    pub fn recordings(&self) -> &[Recording] {
        &self.recordings
    }

    /// Whether all files were merged into one strike ([`RecordingSet::same_strike`]).
    pub fn is_same_strike(&self) -> bool {
        self.same_strike
    }

    /// Checks that each of `contacts` (1-based; contact `N` of a chain of `n_beads` is
    /// the wall and needs bead `N` only) that any recording can see at all has both its
    /// beads in one recording.
    ///
    /// # Errors
    /// [`DatasetError::ContactAcrossRecordings`] for the first contact whose two beads
    /// are filmed, but only in different recordings, naming a recording of each.
    pub fn check_contacts(&self, contacts: &[usize], n_beads: usize) -> Result<(), DatasetError> {
        for &k in contacts {
            if k == 0 || k >= n_beads {
                continue; // the wall contact needs one bead; out of range: not ours
            }
            let (left, right) = (k, k + 1);
            if self
                .recordings
                .iter()
                .any(|r| r.films(left) && r.films(right))
            {
                continue;
            }
            let l = self.recordings.iter().find(|r| r.films(left));
            let r = self.recordings.iter().find(|r| r.films(right));
            if let (Some(l), Some(r)) = (l, r) {
                return Err(DatasetError::ContactAcrossRecordings(Box::new(
                    MixedContact {
                        contact: k,
                        left_bead: left,
                        left_recording: l.name.clone(),
                        left_file: l.file().to_path_buf(),
                        right_bead: right,
                        right_recording: r.name.clone(),
                        right_file: r.file().to_path_buf(),
                    },
                )));
            }
        }
        Ok(())
    }
}

/// Merges traces of one strike: the union of their beads, each bead from the first
/// traces that has it, on the shortest time grid (the files must share the grid).
///
/// # Errors
/// [`TracesError::DifferentExposures`] if they state different camera exposures;
/// [`TracesError::DifferentTimeGrids`] if a traces' first sample is more than 1 % of a
/// period from the first traces' or its mean period differs by more than 0.1 % (rows would
/// pair samples of different times); [`TracesError`] if the merged traces do not validate
/// (no beads at all).
pub fn merge_same_strike(list: &[Traces], n_beads: usize) -> Result<Traces, TracesError> {
    check_same_time_grid(list)?;
    let len = list.iter().map(Traces::len).min().unwrap_or(0);
    let time = list
        .first()
        .map(|t| t.time_s()[..len].to_vec())
        .unwrap_or_default();
    let mut beads: Vec<(usize, Vec<Option<f64>>)> = Vec::new();
    for t in list {
        for (b, cells) in t.beads() {
            if !beads.iter().any(|(x, _)| x == b) {
                beads.push((*b, cells[..len].to_vec()));
            }
        }
    }
    beads.sort_by_key(|(b, _)| *b);
    let merged = Traces::new(time, beads, n_beads)?;
    let exposure = list.first().and_then(Traces::exposure_s);
    if let Some(other) = list.iter().find(|t| t.exposure_s() != exposure) {
        return Err(TracesError::DifferentExposures {
            first: exposure,
            other: other.exposure_s(),
        });
    }
    match exposure {
        Some(e) => merged.with_exposure(e),
        None => Ok(merged),
    }
}

/// [`merge_same_strike`]'s check: every traces on the first one's time grid.
fn check_same_time_grid(list: &[Traces]) -> Result<(), TracesError> {
    let grid = |t: &Traces| {
        let ts = t.time_s();
        let dt = (ts.len() >= 2).then(|| (ts[ts.len() - 1] - ts[0]) / (ts.len() - 1) as f64);
        (ts.first().copied().unwrap_or(0.0), dt)
    };
    let name = |k: usize, t: &Traces| {
        t.path()
            .map_or_else(|| format!("traces {}", k + 1), |p| p.display().to_string())
    };
    let Some(first) = list.first() else {
        return Ok(());
    };
    let (t0, dt0) = grid(first);
    for (k, t) in list.iter().enumerate().skip(1) {
        let (t1, dt1) = grid(t);
        let (Some(a), Some(b)) = (dt0, dt1) else {
            continue;
        };
        if !((a - b).abs() <= 1e-3 * a && (t1 - t0).abs() <= 0.01 * a) {
            return Err(TracesError::DifferentTimeGrids {
                file: name(k, t),
                start: t1,
                interval: b,
                first_file: name(0, first),
                first_start: t0,
                first_interval: a,
            });
        }
    }
    Ok(())
}
