//! `beadfit observe TRACES... --setup SETUP --out OBS.csv [--at FIT]`: traces to
//! observations with sigmas and correlations (the Python `observe` calls the same
//! functions).

use std::fmt;
use std::path::{Path, PathBuf};

use anyhow::Result;

use crate::dataset::{IndexKind, RecordingSet, Traces};
use crate::reduce::{ReduceSettings, Reduced};
use crate::setup::Setup;

/// Reads traces files for a setup of `n` beads, each validated once.
pub fn read_traces(paths: &[PathBuf], n: usize) -> Result<Vec<Traces>> {
    let mut all = Vec::with_capacity(paths.len());
    for p in paths {
        all.push(crate::dataset::read_traces(p, n)?);
    }
    Ok(all)
}

/// Reduces traces to observations: each traces file one recording, or, with
/// `same_strike`, every file one strike's beads (merged, on one time grid); `at` a fit
/// (folder or fit.json) on whose model the noise is calibrated (the second pass).
pub fn reduce(
    setup: &Setup,
    traces: Vec<Traces>,
    same_strike: bool,
    settings: &ReduceSettings,
    at: Option<&Path>,
) -> Result<Reduced> {
    let n = setup.n_beads();
    let set = if same_strike {
        RecordingSet::same_strike(traces, n)?
    } else {
        RecordingSet::per_file(traces)?
    };
    Ok(match at {
        None => crate::reduce::reduce_recordings(&set, setup, settings)?,
        Some(at) => {
            let point = crate::measure::fit_point::FitPoint::read(at, setup)?;
            let model = |rec: &crate::dataset::Recording| point.model_traces(rec);
            crate::reduce::reduce_recordings_at_model(&set, setup, settings, &model)?
        }
    })
}

/// Observations written, with what the reduction left out.
#[derive(Debug)]
pub struct Observed {
    /// The observations file.
    pub out: PathBuf,
    /// Its correlations' companion file, if any pair is correlated.
    pub companion: Option<PathBuf>,
    /// The reduction.
    pub reduced: Reduced,
}

/// Writes the observations (and their correlations' companion file) to `out`.
pub fn write(out: &Path, reduced: Reduced) -> Result<Observed> {
    let companion =
        crate::dataset::write_observations_with_correlations(out, &reduced.observations)?;
    Ok(Observed {
        out: out.to_path_buf(),
        companion,
        reduced,
    })
}

/// The command: reads the setup, the traces and the settings, reduces and writes.
pub fn run(
    traces: &[PathBuf],
    same_strike: bool,
    setup: &Path,
    out: &Path,
    settings: Option<&Path>,
    at: Option<&Path>,
) -> Result<Observed> {
    let setup = Setup::from_path(setup)?;
    let all = read_traces(traces, setup.n_beads())?;
    let s = super::SettingsFile::read(settings)?.reduce;
    let reduced = reduce(&setup, all, same_strike, &s, at)?;
    write(out, reduced)
}

/// What a reduction left out or used only in part, one line each (the warnings
/// `observe` prints).
pub fn warnings(reduced: &Reduced) -> Vec<String> {
    let of_recording = |r: &Option<String>| {
        r.as_ref()
            .map(|r| format!(" (recording {r})"))
            .unwrap_or_default()
    };
    let mut w = Vec::new();
    if let Some(e) = reduced
        .observations
        .window(crate::dataset::SINGLE_RECORDING)
        .map(|w| w.exposure_s)
        .filter(|&e| e > 0.0)
    {
        w.push(format!(
            "the traces state an exposure of {e:e} s: a same-strike study predicts each \
             frame at its instant and does not average over the exposure (the paper's \
             per-recording protocol does)"
        ));
    }
    for (name, why) in &reduced.unmodelled {
        w.push(format!("left out recording {name}: {why}"));
    }
    for i in &reduced.incomplete {
        w.push(format!(
            "{}samples are missing (dropped frames or beads recorded for part of \
             the time); observables use rows {}..{} only (t = {:e} .. {:e} s) of {}",
            i.recording
                .as_ref()
                .map(|r| format!("recording {r}: "))
                .unwrap_or_default(),
            i.rows.start,
            i.rows.end,
            i.time_s.0,
            i.time_s.1,
            i.len
        ));
    }
    for c in &reduced.cut {
        w.push(format!(
            "left out contact {}{}: {}",
            c.contact,
            of_recording(&c.recording),
            c.why
        ));
    }
    for u in &reduced.unstable {
        w.push(format!(
            "left out {} of {} {}{}: in {:.0} % of the bootstrap replicas the noise moved it to another pulse or peak, or lost it",
            u.kind.as_str(),
            match u.kind.index_kind() {
                IndexKind::Bead => "bead",
                _ => "contact",
            },
            u.index,
            of_recording(&u.recording),
            100.0 * u.fraction
        ));
    }
    w
}

impl super::Outcome for Observed {
    fn warnings(&self) -> Vec<String> {
        warnings(&self.reduced)
    }
}

impl fmt::Display for Observed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let r = &self.reduced;
        writeln!(
            f,
            "wrote {}: {} observations from {} recording(s){}",
            self.out.display(),
            r.observations.len(),
            r.observations.recording_count(),
            if r.merged.is_empty() {
                String::new()
            } else {
                format!(" (left out merged pulses at contacts {:?})", r.merged)
            }
        )?;
        writeln!(f, "{}", r.noise_summary())?;
        if let Some(c) = &self.companion {
            writeln!(
                f,
                "wrote {}: {} correlated pairs (observations that share a bead's trace)",
                c.display(),
                r.observations.correlations().len()
            )?;
        }
        Ok(())
    }
}
