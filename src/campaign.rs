//! The campaign file of `beadfit calibrate`: one lab's recordings of one chain in the
//! paper's protocol, and what to infer from them (docs/guide.md, "A campaign").
//!
//! ```toml
//! name = "nylon_2026_12"          # the report's name
//! setup = "setup.toml"            # relative to this file
//! exclude = ["rec_07"]            # recordings left out of inference (optional)
//!
//! [[recording]]
//! path = "film/rec_01_interface_01"   # a .cine file or a folder of frames
//! interface = 1                       # beads 1 and 2 are filmed
//! name = "rec_01"                     # default: the path's file stem
//! speed = 1.21                        # measured striker speed, m/s (optional) ...
//! speed_sd = 0.02                     # ... with its sd, m/s
//! frame_rate = 111111.0               # a folder's timing where recording.toml is silent
//! trigger_frame = 0
//! exposure_s = 4.5e-6
//! note = "striker re-seated"
//!
//! [[parameter]]                        # as in a study file
//! target = "material.nylon.youngs_modulus"
//! prior = { distribution = "lognormal", median = 5.4e9, sigma = 1.5 }
//!
//! [recordings]                         # the protocol's priors, as in a study file
//! velocity = { distribution = "normal", mean = 1.2, sd = 0.18 }
//! trigger_force = { distribution = "truncated_normal", mean = 0.7, sd = 0.07, lower = 0.0 }
//! ```
//!
//! Optional tables: `[measure]` (`method`, `pixel_size`, `reference_frames`, as `beadfit
//! measure`'s flags), `[reduce]` (as `beadfit observe --settings`), the study tables
//! `[fit]`, `[sample]`, `[report]`, `use`, and `[[compare]]`: other models of the chain
//! (`name`, `setup` with another contact law, its `[[compare.parameter]]`s), each sampled
//! on the same observations and compared with the campaign's own (`main`) by PSIS
//! leave-one-recording-out:
//!
//! ```toml
//! [[compare]]
//! name = "kuwabara_kono"
//! setup = "setup_kk.toml"
//! [[compare.parameter]]
//! target = "damping.nylon.nylon.gamma"
//! prior = { distribution = "lognormal", median = 3e-5, sigma = 1.0 }
//! ```
//!
//! `[recordings] mode` is the paper's protocol
//! (`per_recording`) and `[recordings] measured` is written by the campaign from the
//! recordings' `speed` keys; neither may be given. `[sample] loo_refit` defaults to 0 here
//! (a study's default refits up to 5 recordings exactly, a sampler run each): the
//! report's PSIS-LOO flags a recording whose estimate is unreliable, and a campaign that
//! wants the exact refits asks for them.
//!
//! Everything is checked when the file is read, before any stage runs: unknown keys, a
//! recording path that does not exist, an interface outside the chain (`1..N-1`: both
//! filmed beads must be in it), a recording (path or name) given twice, a `speed` without
//! its `speed_sd` or the other way round, an `exclude` naming no recording, a parameter
//! target the setup does not have or names twice, a prior not valid within its bounds, a
//! `[sample]` table the sampler refuses, a folder's timing `measure` would refuse, timing
//! keys on a `.cine` file, and `[[compare]]` models of another chain. Each refusal names
//! the file, the key and the value.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::calibrate::study::{FitSettings, ParameterSpec, ReportTable, SampleSpec};
use crate::file::FileError;
use crate::measure::recording::{Reference, TimingOptions};
use crate::measure::ExtractionMethod;
use crate::recordings::{RecordingsMode, RecordingsSpec};
use crate::reduce::ReduceSettings;
use crate::setup::{Setup, SetupError};

/// A refused campaign file.
#[derive(Debug, thiserror::Error)]
pub enum CampaignError {
    /// The file could not be read, parsed, or a key's value is refused.
    #[error(transparent)]
    File(#[from] FileError),
    /// The setup it names is refused.
    #[error("{campaign}: setup {}: {source}", setup.display())]
    Setup {
        /// The campaign file.
        campaign: PathBuf,
        /// The setup file.
        setup: PathBuf,
        /// Why.
        source: Box<SetupError>,
    },
}

/// `[[recording]]` as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordingEntry {
    /// A `.cine` file, a folder of frames, or a traces file (`.csv`: the two beads'
    /// displacements a lab's own tracker measured), relative to the campaign file.
    pub path: PathBuf,
    /// The interface filmed: beads `interface` and `interface + 1`.
    pub interface: usize,
    /// Its name (the recording's name in observations and reports). Default: the
    /// path's file stem.
    #[serde(default)]
    pub name: Option<String>,
    /// Measured striker speed, m/s.
    #[serde(default)]
    pub speed: Option<f64>,
    /// Its standard deviation, m/s.
    #[serde(default)]
    pub speed_sd: Option<f64>,
    /// A folder's frame rate, frames/s.
    #[serde(default)]
    pub frame_rate: Option<f64>,
    /// A folder's trigger frame (file-name index).
    #[serde(default)]
    pub trigger_frame: Option<i64>,
    /// A folder's exposure per frame, s.
    #[serde(default)]
    pub exposure_s: Option<f64>,
    /// A free note, shown in the report.
    #[serde(default)]
    pub note: Option<String>,
}

/// `[measure]`: how edges are located (`beadfit measure`'s flags). Every key optional.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MeasureTable {
    /// `"edge_fit"` (default) or `"half_intensity"`.
    pub method: ExtractionMethod,
    /// Pixel size, m. Default [`crate::measure::edge::DEFAULT_PIXEL_SIZE_M`].
    pub pixel_size: f64,
    /// `"rest"` (default) or a number of leading frames.
    pub reference_frames: String,
}

impl Default for MeasureTable {
    fn default() -> Self {
        MeasureTable {
            method: ExtractionMethod::EdgeFit,
            pixel_size: crate::measure::edge::DEFAULT_PIXEL_SIZE_M,
            reference_frames: "rest".into(),
        }
    }
}

/// The campaign file as written (module docs).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CampaignSpec {
    /// The campaign's name (its report's).
    pub name: String,
    /// The setup file, relative to the campaign file.
    pub setup: PathBuf,
    /// The recordings.
    #[serde(rename = "recording")]
    pub recordings: Vec<RecordingEntry>,
    /// Recordings (by name) left out of inference.
    #[serde(default)]
    pub exclude: Vec<String>,
    /// How edges are located.
    #[serde(default)]
    pub measure: MeasureTable,
    /// The data reduction.
    #[serde(default)]
    pub reduce: ReduceSettings,
    /// Calibrated parameters, as in a study file.
    #[serde(rename = "parameter")]
    pub parameters: Vec<ParameterSpec>,
    /// `[recordings]` of the study: the protocol's priors.
    #[serde(default, rename = "recordings")]
    pub protocol: RecordingsSpec,
    /// `[fit]` of the study.
    #[serde(default)]
    pub fit: FitSettings,
    /// `[sample]` of the study.
    #[serde(default)]
    pub sample: SampleSpec,
    /// `[report]` of the study.
    #[serde(default)]
    pub report: ReportTable,
    /// `use` of the study.
    #[serde(default, rename = "use", skip_serializing_if = "Option::is_none")]
    pub use_observations: Option<Vec<String>>,
    /// Other contact laws to compare with the setup's by leave-one-recording-out.
    #[serde(default, rename = "compare")]
    pub laws: Vec<LawEntry>,
}

/// `[[compare]]`: another model of the same chain (a setup with another contact law, and
/// its parameters), sampled on the same observations and compared with the campaign's
/// own by PSIS leave-one-recording-out.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LawEntry {
    /// Its name in the comparison (letters, digits, `_`, `-`).
    pub name: String,
    /// Its setup file, relative to the campaign file: the same chain.
    pub setup: PathBuf,
    /// Its calibrated parameters (its damping's own, e.g. Kuwabara-Kono's gamma).
    #[serde(rename = "parameter")]
    pub parameters: Vec<ParameterSpec>,
}

/// A `[[compare]]` model, checked.
#[derive(Debug, Clone)]
pub struct CampaignLaw {
    /// As written.
    pub spec: LawEntry,
    /// Its setup file, resolved.
    pub setup_path: PathBuf,
}

/// The campaign's own model's name in the comparison of `[[compare]]` models.
pub const MAIN_MODEL: &str = "main";

/// The copy of `[report] traces` beside a campaign's study files.
pub const REPORT_TRACES: &str = "report_traces.csv";
/// The copy of `[report] truth`.
pub const REPORT_TRUTH: &str = "report_truth.json";
/// The copy of `[report] published`.
pub const REPORT_PUBLISHED: &str = "report_published.csv";

/// What a recording's path holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecordingKind {
    /// A Phantom `.cine` file: measured.
    Cine,
    /// A folder of frames: measured.
    Frames,
    /// A traces file (`.csv`), already measured: checked and copied.
    Traces,
}

/// One recording of a campaign, checked and resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct CampaignRecording {
    /// Its name.
    pub name: String,
    /// The `.cine` file, folder or traces file, resolved against the campaign file's
    /// folder.
    pub path: PathBuf,
    /// What `path` is.
    pub kind: RecordingKind,
    /// The interface filmed.
    pub interface: usize,
    /// Measured striker speed and its sd, m/s.
    pub speed: Option<(f64, f64)>,
    /// A folder's timing.
    pub timing: TimingOptions,
    /// The note.
    pub note: Option<String>,
    /// Whether `exclude` leaves it out of inference.
    pub excluded: bool,
}

/// A campaign file read and checked (module docs).
#[derive(Debug, Clone)]
pub struct Campaign {
    /// The campaign file.
    pub path: PathBuf,
    /// As written.
    pub spec: CampaignSpec,
    /// The setup file, resolved.
    pub setup_path: PathBuf,
    /// The setup.
    pub setup: Setup,
    /// The recordings, in the file's order.
    pub recordings: Vec<CampaignRecording>,
    /// The reference of eq. 1.
    pub reference: Reference,
    /// The other models to compare.
    pub laws: Vec<CampaignLaw>,
}

impl Campaign {
    /// Reads and checks the campaign file at `path` (module docs).
    ///
    /// # Errors
    /// [`CampaignError`] naming the file, key and value of the first problem.
    pub fn read(path: &Path) -> Result<Campaign, CampaignError> {
        let text = crate::file::read_text(path, "campaign")?;
        let spec: CampaignSpec = crate::file::parse_toml(&text, path)?;
        // `[recordings] mode` reads as the study's default when absent, so a written
        // one is checked in the text.
        let table: toml::Table = crate::file::parse_toml(&text, path)?;
        let mode = table
            .get("recordings")
            .and_then(|r| r.get("mode"))
            .map(ToString::to_string);
        if let Some(mode) = mode.filter(|m| m != "\"per_recording\"") {
            return Err(FileError::invalid(
                path,
                "recordings.mode",
                mode,
                "a campaign is the paper's protocol: per_recording (the default here)",
            )
            .into());
        }
        Campaign::from_spec(path, spec)
    }

    /// Checks `spec`, read from `path` (module docs).
    ///
    /// # Errors
    /// As [`Campaign::read`].
    pub fn from_spec(path: &Path, spec: CampaignSpec) -> Result<Campaign, CampaignError> {
        let base = path.parent().unwrap_or(Path::new(""));
        let bad = |key: String, value: String, reason: &str| {
            CampaignError::File(FileError::invalid(path, key, value, reason))
        };
        if spec.name.trim().is_empty()
            || spec.name.contains(['/', '\\'])
            || spec.name.starts_with('.')
        {
            return Err(bad(
                "name".into(),
                format!("{:?}", spec.name),
                "must be a non-empty folder name (no `/`, not starting with `.`)",
            ));
        }
        let setup_path = base.join(&spec.setup);
        let setup = Setup::from_path(&setup_path).map_err(|source| CampaignError::Setup {
            campaign: path.to_path_buf(),
            setup: setup_path.clone(),
            source: Box::new(source),
        })?;
        let n = setup.n_beads();
        if spec.recordings.is_empty() {
            return Err(bad(
                "recording".into(),
                "[]".into(),
                "a campaign needs at least one [[recording]]",
            ));
        }
        let mut recordings = Vec::with_capacity(spec.recordings.len());
        let mut names = BTreeSet::new();
        let mut paths: Vec<(PathBuf, usize)> = Vec::new();
        for (i, r) in spec.recordings.iter().enumerate() {
            let key = |k: &str| format!("recording[{}].{k}", i + 1);
            let (canonical, checked) = check_recording(path, i, r, n)?;
            if let Some((_, j)) = paths.iter().find(|(p, _)| *p == canonical) {
                return Err(bad(
                    key("path"),
                    r.path.display().to_string(),
                    &format!("the same recording as recording[{j}]"),
                ));
            }
            paths.push((canonical, i + 1));
            // Case-insensitive: names are folder names, and some file systems fold case.
            if !names.insert(checked.name.to_lowercase()) {
                return Err(bad(
                    key("name"),
                    checked.name,
                    "another recording has this name",
                ));
            }
            recordings.push(checked);
        }
        for (i, x) in spec.exclude.iter().enumerate() {
            match recordings.iter_mut().find(|r| &r.name == x) {
                Some(r) => r.excluded = true,
                None => {
                    return Err(bad(
                        format!("exclude[{}]", i + 1),
                        format!("{x:?}"),
                        "no recording has this name",
                    ))
                }
            }
        }
        if recordings.iter().all(|r| r.excluded) {
            return Err(bad(
                "exclude".into(),
                format!("{:?}", spec.exclude),
                "leaves no recording to infer from",
            ));
        }
        if let Some(m) = &spec.protocol.measured {
            return Err(bad(
                "recordings.measured".into(),
                m.display().to_string(),
                "a campaign gives measured speeds as each [[recording]]'s speed and speed_sd",
            ));
        }
        if spec.parameters.is_empty() {
            return Err(bad(
                "parameter".into(),
                "[]".into(),
                "a campaign needs at least one [[parameter]]",
            ));
        }
        check_parameters(path, "parameter", &spec.parameters, &setup)?;
        let mut sample = spec.sample.clone();
        sample.loo_refit.get_or_insert(0);
        crate::posterior::check_sample_spec(&sample, spec.parameters.len())
            .map_err(|e| bad("sample".into(), "{..}".into(), &e))?;
        for (key, p) in [
            ("report.traces", &spec.report.traces),
            ("report.truth", &spec.report.truth),
            ("report.published", &spec.report.published),
        ] {
            if let Some(p) = p.as_ref().filter(|p| !base.join(p).is_file()) {
                return Err(bad(key.into(), p.display().to_string(), "no such file"));
            }
        }
        let m = &spec.measure;
        if !(m.pixel_size.is_finite() && m.pixel_size > 0.0) {
            return Err(bad(
                "measure.pixel_size".into(),
                m.pixel_size.to_string(),
                "must be positive, m",
            ));
        }
        let laws = check_laws(path, &spec, n)?;
        let reference: Reference = m.reference_frames.parse().map_err(|e: String| {
            bad(
                "measure.reference_frames".into(),
                m.reference_frames.clone(),
                &e,
            )
        })?;
        Ok(Campaign {
            path: path.to_path_buf(),
            setup_path,
            setup,
            recordings,
            reference,
            laws,
            spec,
        })
    }

    /// The recordings inference uses (those `exclude` does not name), in name order.
    pub fn included(&self) -> Vec<&CampaignRecording> {
        let mut r: Vec<&CampaignRecording> =
            self.recordings.iter().filter(|r| !r.excluded).collect();
        r.sort_by(|a, b| a.name.cmp(&b.name));
        r
    }

    /// `strikes.csv` of the included recordings' measured speeds (`recording,velocity,sd`),
    /// or `None` when no recording has one.
    pub fn strikes_csv(&self) -> Option<String> {
        let rows: Vec<String> = self
            .included()
            .iter()
            .filter_map(|r| r.speed.map(|(v, sd)| format!("{},{v:?},{sd:?}", r.name)))
            .collect();
        (!rows.is_empty()).then(|| format!("recording,velocity,sd\n{}\n", rows.join("\n")))
    }

    /// The study file of this campaign (TOML) on `observations`, with the setup at
    /// `setup` and the measured speeds in `strikes` (paths as the study file will read
    /// them).
    ///
    /// # Errors
    /// A message if a table does not serialize (a value TOML cannot hold).
    pub fn study_toml(
        &self,
        setup: &Path,
        observations: &Path,
        strikes: Option<&Path>,
    ) -> Result<String, toml::ser::Error> {
        toml::to_string(&self.study_table(setup, observations, strikes)?)
    }

    /// The tables of [`Campaign::study_toml`].
    fn study_table(
        &self,
        setup: &Path,
        observations: &Path,
        strikes: Option<&Path>,
    ) -> Result<toml::Table, toml::ser::Error> {
        let s = &self.spec;
        let mut protocol = s.protocol.clone();
        protocol.mode = RecordingsMode::PerRecording;
        protocol.measured = strikes.map(Path::to_path_buf);
        let mut t = toml::Table::new();
        t.insert("name".into(), s.name.clone().into());
        t.insert("setup".into(), setup.display().to_string().into());
        t.insert(
            "observations".into(),
            observations.display().to_string().into(),
        );
        if let Some(u) = &s.use_observations {
            t.insert("use".into(), toml::Value::try_from(u)?);
        }
        t.insert("parameter".into(), toml::Value::try_from(&s.parameters)?);
        t.insert("recordings".into(), toml::Value::try_from(&protocol)?);
        t.insert("fit".into(), toml::Value::try_from(&s.fit)?);
        // Exact leave-one-out refits cost a sampler run each: none unless asked.
        let mut sample = s.sample.clone();
        sample.loo_refit.get_or_insert(0);
        t.insert("sample".into(), toml::Value::try_from(&sample)?);
        let mut report = s.report.clone();
        for (slot, name) in [
            (&mut report.traces, REPORT_TRACES),
            (&mut report.truth, REPORT_TRUTH),
            (&mut report.published, REPORT_PUBLISHED),
        ] {
            if slot.is_some() {
                *slot = Some(PathBuf::from(name));
            }
        }
        t.insert("report".into(), toml::Value::try_from(&report)?);
        Ok(t)
    }

    /// The study file (TOML) of the `[[compare]]` model `law` on `observations`, its
    /// setup at `setup` (paths as the study file reads them): the campaign's study with
    /// the model's setup and parameters, no report.
    ///
    /// # Errors
    /// As [`Campaign::study_toml`].
    pub fn law_study_toml(
        &self,
        law: &CampaignLaw,
        setup: &Path,
        observations: &Path,
        strikes: Option<&Path>,
    ) -> Result<String, toml::ser::Error> {
        let mut t = self.study_table(setup, observations, strikes)?;
        t.insert(
            "name".into(),
            format!("{}_{}", self.spec.name, law.spec.name).into(),
        );
        t.insert(
            "parameter".into(),
            toml::Value::try_from(&law.spec.parameters)?,
        );
        t.remove("report");
        toml::to_string(&t)
    }

    /// The files `[report]` names (`traces`, `truth`, `published`), resolved, each with
    /// the name of its copy beside the generated study file.
    pub fn report_files(&self) -> Vec<(PathBuf, &'static str)> {
        let base = self.path.parent().unwrap_or(Path::new(""));
        let r = &self.spec.report;
        [
            (&r.traces, REPORT_TRACES),
            (&r.truth, REPORT_TRUTH),
            (&r.published, REPORT_PUBLISHED),
        ]
        .into_iter()
        .filter_map(|(p, name)| p.as_ref().map(|p| (base.join(p), name)))
        .collect()
    }
}

/// One `[[recording]]` (number `i`, 0-based) of the campaign file at `path` checked
/// against a chain of `n` beads: its path resolved (and canonical, to find a recording
/// given twice), kind, interface, name and measured speed.
fn check_recording(
    path: &Path,
    i: usize,
    r: &RecordingEntry,
    n: usize,
) -> Result<(PathBuf, CampaignRecording), CampaignError> {
    let base = path.parent().unwrap_or(Path::new(""));
    let bad = |key: String, value: String, reason: &str| {
        CampaignError::File(FileError::invalid(path, key, value, reason))
    };
    let key = |k: &str| format!("recording[{}].{k}", i + 1);
    let resolved = base.join(&r.path);
    let canonical = resolved.canonicalize().map_err(|e| {
        bad(
            key("path"),
            r.path.display().to_string(),
            &format!("cannot be opened ({e})"),
        )
    })?;
    if r.interface == 0 || r.interface >= n {
        return Err(bad(
            key("interface"),
            r.interface.to_string(),
            &format!("the chain of {n} beads has interfaces 1..{}", n - 1),
        ));
    }
    let name = match &r.name {
        Some(name) => name.clone(),
        None => r
            .path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default(),
    };
    let plain = !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
        && !name.starts_with('.');
    if !plain {
        return Err(bad(
            key("name"),
            format!("{name:?}"),
            "a recording's name is made of letters, digits, `_`, `-` and `.`",
        ));
    }
    let speed = match (r.speed, r.speed_sd) {
        (None, None) => None,
        (Some(v), Some(sd)) => {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(key("speed"), v.to_string(), "must be positive, m/s"));
            }
            if !(sd.is_finite() && sd > 0.0) {
                return Err(bad(
                    key("speed_sd"),
                    sd.to_string(),
                    "must be positive, m/s",
                ));
            }
            Some((v, sd))
        }
        (Some(v), None) => {
            return Err(bad(
                key("speed"),
                v.to_string(),
                "a measured speed needs its speed_sd",
            ))
        }
        (None, Some(sd)) => {
            return Err(bad(
                key("speed_sd"),
                sd.to_string(),
                "speed_sd without a speed",
            ))
        }
    };
    let kind = if crate::measure::recording::is_cine(&resolved) {
        RecordingKind::Cine
    } else if resolved.is_dir() {
        RecordingKind::Frames
    } else if resolved
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("csv"))
    {
        RecordingKind::Traces
    } else {
        return Err(bad(
            key("path"),
            r.path.display().to_string(),
            "is neither a .cine file, a folder of frames nor a traces file (.csv)",
        ));
    };
    let timing = TimingOptions {
        frame_rate: r.frame_rate,
        trigger_frame: r.trigger_frame,
        exposure_s: r.exposure_s,
    };
    match kind {
        RecordingKind::Frames => {
            // The folder's timing as measure will read it: recording.toml and these keys.
            if let Err(e) = crate::measure::recording::folder_timing(&resolved, timing) {
                return Err(bad(
                    key("path"),
                    r.path.display().to_string(),
                    &e.to_string(),
                ));
            }
        }
        RecordingKind::Cine if timing != TimingOptions::default() => {
            return Err(bad(
                key("path"),
                r.path.display().to_string(),
                "a .cine file gives its own rate, trigger and exposure: frame_rate, trigger_frame and exposure_s are for frame folders",
            ));
        }
        _ => {}
    }
    if kind == RecordingKind::Traces {
        let traces = crate::dataset::read_traces(&resolved, n)
            .map_err(|e| bad(key("path"), r.path.display().to_string(), &e.to_string()))?;
        let beads: Vec<usize> = traces.bead_indices().collect();
        if !(beads.contains(&r.interface) && beads.contains(&(r.interface + 1))) {
            return Err(bad(
                key("interface"),
                r.interface.to_string(),
                &format!(
                    "the traces file {} holds beads {beads:?}, not beads {} and {}",
                    r.path.display(),
                    r.interface,
                    r.interface + 1
                ),
            ));
        }
        let timing = [
            r.frame_rate.is_some(),
            r.trigger_frame.is_some(),
            r.exposure_s.is_some(),
        ];
        if timing.iter().any(|&t| t) {
            return Err(bad(
                    key("path"),
                    r.path.display().to_string(),
                    "a traces file carries its own times (and its exposure as a `# exposure_s` comment): frame_rate, trigger_frame and exposure_s are for frames",
                ));
        }
    }
    Ok((
        canonical,
        CampaignRecording {
            name,
            kind,
            path: resolved,
            interface: r.interface,
            speed,
            timing,
            note: r.note.clone(),
            excluded: false,
        },
    ))
}

/// The `[[compare]]` models of the campaign file at `path`, each checked against a chain
/// of `n` beads.
fn check_laws(
    path: &Path,
    spec: &CampaignSpec,
    n: usize,
) -> Result<Vec<CampaignLaw>, CampaignError> {
    let base = path.parent().unwrap_or(Path::new(""));
    let bad = |key: String, value: String, reason: &str| {
        CampaignError::File(FileError::invalid(path, key, value, reason))
    };
    let mut laws = Vec::new();
    for (i, l) in spec.laws.iter().enumerate() {
        let key = |k: &str| format!("compare[{}].{k}", i + 1);
        let plain = !l.name.is_empty()
            && l.name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-'));
        if !plain || l.name == MAIN_MODEL || spec.laws[..i].iter().any(|o| o.name == l.name) {
            return Err(bad(
                key("name"),
                format!("{:?}", l.name),
                &format!(
                    "a model's name is letters, digits, `_` and `-`, not `{MAIN_MODEL}`, each once"
                ),
            ));
        }
        let law_setup = base.join(&l.setup);
        let other = Setup::from_path(&law_setup).map_err(|source| CampaignError::Setup {
            campaign: path.to_path_buf(),
            setup: law_setup.clone(),
            source: Box::new(source),
        })?;
        if other.n_beads() != n {
            return Err(bad(
                key("setup"),
                l.setup.display().to_string(),
                &format!(
                    "{} beads, the campaign's setup {n}: the same chain is compared",
                    other.n_beads()
                ),
            ));
        }
        if l.parameters.is_empty() {
            return Err(bad(
                key("parameter"),
                "[]".into(),
                "a model needs at least one [[compare.parameter]]",
            ));
        }
        check_parameters(
            path,
            &format!("compare[{}].parameter", i + 1),
            &l.parameters,
            &other,
        )?;
        laws.push(CampaignLaw {
            spec: l.clone(),
            setup_path: law_setup,
        });
    }
    Ok(laws)
}

/// The `[[parameter]]`s under `key` of the campaign file at `path`, against `setup`: each
/// target a field of the setup, named once, and each prior valid within its bounds.
fn check_parameters(
    path: &Path,
    key: &str,
    parameters: &[ParameterSpec],
    setup: &Setup,
) -> Result<(), CampaignError> {
    let bad = |k: String, value: String, reason: &str| {
        CampaignError::File(FileError::invalid(path, k, value, reason))
    };
    for (j, p) in parameters.iter().enumerate() {
        let at = |k: &str| format!("{key}[{}].{k}", j + 1);
        if let Err(e) = setup.field(&p.target) {
            return Err(bad(at("target"), p.target.clone(), &e.to_string()));
        }
        if parameters[..j].iter().any(|q| q.target == p.target) {
            return Err(bad(at("target"), p.target.clone(), "named twice"));
        }
        if let Err(e) = crate::prior::Prior::new(p.prior.clone(), p.bounds) {
            return Err(bad(at("prior"), format!("{:?}", p.prior), &e.to_string()));
        }
    }
    Ok(())
}
