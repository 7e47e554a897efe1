//! `beadfit calibrate CAMPAIGN.toml --out DIR`: a lab's campaign from its camera files
//! to the report, every stage in order, none redone without cause (docs/guide.md, "A
//! campaign").
//!
//! # Stages and their folders in `DIR`
//! 1. `measure/<name>/<name>.csv` (and `.recording.json`): each recording's traces
//!    (`beadfit measure`; a recording given as a traces file is read, checked and
//!    copied);
//! 2. `observe1/observations.csv` (and its windows and correlations): the first reduction
//!    (`beadfit observe`) of the recordings `exclude` does not name;
//! 3. `fit1/`: the first fit, of `study_first.toml` (`beadfit fit`);
//! 4. `observe2/observations.csv`: the second pass, the noise calibrated on the first
//!    fit's model (`beadfit observe --at`);
//! 5. `runs/<name>/` and `report/<name>/` (the stage owns those two folders): the fit,
//!    the posterior and the report of `study.toml` on the second pass (`beadfit study`);
//! 6. with `[[compare]]` models: `runs/<name>_<model>/posterior/` each (`beadfit
//!    sample` of `study_compare_<model>.toml` with `setup_compare_<model>.toml`, on the
//!    second pass's observations), and
//!    `report/<name>/laws.csv` and `laws.md`, their comparison with the campaign's own
//!    model by PSIS leave-one-recording-out (`beadfit compare`);
//! 7. `report/<name>/checks.md`, `checks.csv`, `checks/`: the checks a lab looks at (the
//!    located edges on a frame at rest and at peak compression, and the flag table:
//!    [`super::checks`]).
//!
//! `DIR/setup.toml` is a copy of the campaign's setup and `DIR/strikes.csv` the measured
//! speeds; both study files name them, so `DIR` holds everything a run read. The study
//! files (`study_first.toml`, `study.toml`, a compared model's) are written by the stage
//! that runs them and recorded with its outputs.
//!
//! # What is not redone
//! Each stage has a key: the SHA-256 of its settings, the beadfit version and the
//! content of everything it reads (a recording's file or every file of its folder, the
//! setup's bytes, the outputs of the stages it follows). `DIR/stages.json` records, per
//! stage, the key it ran with and the SHA-256 of every file it wrote. A stage runs again
//! when its key changed, when it has no record (it never ran, or it was interrupted: the
//! record is removed before a stage starts and written when it ends), or when one of its
//! files is missing or no longer has its recorded hash (a corrupt output); otherwise it
//! is kept. So a changed prior re-runs the fits, the second pass and the sampling (the
//! second pass reads the first fit), a new recording is measured alone, and a run that
//! was killed or failed (a full disk) resumes at the stage it stopped in, with every
//! earlier stage's files intact. A stage's folder is emptied before it runs, so no file
//! of an earlier attempt survives into its outputs.
//!
//! `--dry-run` lists each stage with what would happen and why, and changes nothing.
//!
//! # One run at a time
//! A run holds an exclusive lock on `DIR/calibrate.lock` (`flock`, which the kernel
//! releases when the process ends, however it ends), and the file names the running
//! process; a second `calibrate` on the same `DIR` is refused naming it.
//!
//! # What DIR may be
//! A new or empty folder, or one an earlier `calibrate` of the same campaign wrote
//! (`stages.json` names the campaign); another folder is refused, so that no file of the
//! lab's is replaced, and so is a `DIR` that holds the setup or a recording. A stage this
//! campaign no longer has (a recording taken out, `[[compare]]` models removed) loses its
//! record and its files.

use std::collections::BTreeMap;
use std::fmt;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::campaign::{Campaign, CampaignRecording, RecordingKind};

/// The ledger of stages in `DIR` (module docs).
pub const LEDGER: &str = "stages.json";
/// The lock file in `DIR`.
pub const LOCK: &str = "calibrate.lock";
/// What a reduction left out, per recording (beside its observations; the checks read
/// the second pass's).
pub const LEFT_OUT: &str = "left_out.json";
/// The comparison of `[[compare]]` models, beside the report.
pub const LAWS_CSV: &str = "laws.csv";
/// Its table, as `beadfit compare` prints it.
pub const LAWS_MD: &str = "laws.md";
/// Version of the ledger's layout and of the stages' keys.
const LEDGER_VERSION: u32 = 1;

/// What a stage did.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StageStatus {
    /// Its record and files matched: kept.
    UpToDate,
    /// It ran, for the reason given.
    Ran(String),
    /// `--dry-run`: it would run, for the reason given.
    WouldRun(String),
}

/// One stage's line of the outcome.
#[derive(Debug, Clone, Serialize)]
pub struct StageLine {
    /// The stage (`measure/<name>`, `observe1`, `fit1`, `observe2`, `study`).
    pub stage: String,
    /// What happened.
    pub status: StageStatus,
    /// Wall time, s (0 when kept).
    pub seconds: f64,
}

/// A stage's record in the ledger.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct StageRecord {
    /// The key it ran with.
    key: String,
    /// SHA-256 of each file it wrote, by path relative to `DIR`.
    outputs: BTreeMap<String, String>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
struct Ledger {
    version: u32,
    /// The campaign's name (a DIR holds one campaign).
    #[serde(default)]
    campaign: String,
    stages: BTreeMap<String, StageRecord>,
}

/// The options of a run.
#[derive(Debug, Clone, Default)]
pub struct CalibrateOptions {
    /// List what would run, change nothing.
    pub dry_run: bool,
}

/// A campaign run.
#[derive(Debug)]
pub struct Calibrated {
    /// The output folder.
    pub dir: PathBuf,
    /// Every stage, in order.
    pub stages: Vec<StageLine>,
    /// The report's folder and headline, when the last stage ran or was kept.
    pub report: Option<(PathBuf, String)>,
    /// Flags of the checks (each also a warning line).
    pub flags: usize,
    /// The comparison of the `[[compare]]` models (laws.md), when there are any.
    pub laws: Option<String>,
    /// Warnings of the stages that ran.
    pub warnings: Vec<String>,
}

impl super::Outcome for Calibrated {
    fn warnings(&self) -> Vec<String> {
        self.warnings.clone()
    }
}

impl fmt::Display for Calibrated {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for s in &self.stages {
            let what = match &s.status {
                StageStatus::UpToDate => "up to date".to_string(),
                StageStatus::Ran(why) => format!("ran in {:.1} s ({why})", s.seconds),
                StageStatus::WouldRun(why) => format!("would run ({why})"),
            };
            writeln!(f, "{:<28} {what}", s.stage)?;
        }
        if let Some((dir, headline)) = &self.report {
            writeln!(f, "report: {}", dir.display())?;
            writeln!(f, "{headline}")?;
            writeln!(
                f,
                "checks: {} flag(s), {}",
                self.flags,
                dir.join("checks.md").display()
            )?;
        }
        if let Some(t) = &self.laws {
            write!(f, "{t}")?;
        }
        Ok(())
    }
}

/// SHA-256 of a file's bytes, hex.
fn file_hash(path: &Path) -> Result<String> {
    let mut file =
        std::fs::File::open(path).with_context(|| format!("reading {}", path.display()))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = file
            .read(&mut buf)
            .with_context(|| format!("reading {}", path.display()))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex(&h.finalize()))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// SHA-256 of `parts`, each length-prefixed (so that no two lists collide by joining).
fn key_of(parts: &[String]) -> String {
    let mut h = Sha256::new();
    for p in parts {
        h.update((p.len() as u64).to_le_bytes());
        h.update(p.as_bytes());
    }
    hex(&h.finalize())
}

/// Every file under `path` (itself when a file), sorted, skipping nothing.
fn files_under(path: &Path) -> Result<Vec<PathBuf>> {
    if path.is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    let mut out = Vec::new();
    if !path.is_dir() {
        return Ok(out);
    }
    let mut entries: Vec<PathBuf> = std::fs::read_dir(path)
        .with_context(|| format!("listing {}", path.display()))?
        .map(|e| e.map(|e| e.path()))
        .collect::<std::io::Result<_>>()
        .with_context(|| format!("listing {}", path.display()))?;
    entries.sort();
    for e in entries {
        out.extend(files_under(&e)?);
    }
    Ok(out)
}

/// The content hash of a recording: its file's bytes, or a folder's frame files and
/// `recording.toml` with their names.
fn recording_hash(path: &Path) -> Result<String> {
    let mut parts = Vec::new();
    let files = if path.is_dir() {
        // What measure reads: the frame files and recording.toml (not a stray file).
        let mut f = crate::measure::frames::list_frame_files(path)?;
        let toml = path.join(crate::measure::recording::RECORDING_TOML);
        if toml.is_file() {
            f.push(toml);
        }
        f.sort();
        f
    } else {
        vec![path.to_path_buf()]
    };
    for f in files {
        let rel = f.strip_prefix(path).unwrap_or(&f).display().to_string();
        parts.push(rel);
        parts.push(file_hash(&f)?);
    }
    Ok(key_of(&parts))
}

/// The lock of `DIR` (module docs): an exclusive `flock` on `DIR/calibrate.lock`, held
/// for the run and released by the kernel when the process ends however it ends (so a
/// killed run's lock is free, and two runs cannot both take a stale one); the file holds
/// the holder's process id for the message, and is removed when the run ends.
struct Lock {
    path: PathBuf,
    _file: std::fs::File,
}

impl Lock {
    fn acquire(dir: &Path) -> Result<Lock> {
        use std::io::{Seek, Write};
        use std::os::unix::io::AsRawFd;
        let path = dir.join(LOCK);
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .with_context(|| format!("opening {}", path.display()))?;
        // SAFETY: flock on a descriptor this process owns; LOCK_NB returns at once.
        let r = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
        if r != 0 {
            let holder = std::fs::read_to_string(&path).unwrap_or_default();
            bail!(
                "{} is in use: process {} is running `beadfit calibrate` on it ({}); wait for it",
                dir.display(),
                holder.trim(),
                path.display()
            );
        }
        file.set_len(0)
            .and_then(|()| file.rewind())
            .and_then(|()| writeln!(file, "{}", std::process::id()))
            .and_then(|()| file.flush())
            .with_context(|| format!("writing {}", path.display()))?;
        Ok(Lock { path, _file: file })
    }
}

impl Drop for Lock {
    fn drop(&mut self) {
        // Removed while still held, so no other run can have taken it meanwhile.
        let _ = std::fs::remove_file(&self.path);
    }
}

/// The runner of the stages: the ledger, the log, the outcome's lines.
struct Runner<'a> {
    dir: PathBuf,
    ledger: Ledger,
    dry_run: bool,
    lines: Vec<StageLine>,
    warnings: Vec<String>,
    /// Stages that ran (or would) in this run: their outputs' digests are new.
    pending: Vec<String>,
    log: &'a mut dyn FnMut(&str),
}

impl Runner<'_> {
    /// Drops the records of stages this run did not meet (the campaign no longer has
    /// them), and removes the files they wrote.
    fn drop_stages_not_run(&mut self) -> Result<()> {
        let met: Vec<&str> = self.lines.iter().map(|l| l.stage.as_str()).collect();
        let gone: Vec<String> = self
            .ledger
            .stages
            .keys()
            .filter(|k| !met.contains(&k.as_str()))
            .cloned()
            .collect();
        if gone.is_empty() {
            return Ok(());
        }
        for stage in &gone {
            if let Some(record) = self.ledger.stages.remove(stage) {
                for rel in record.outputs.keys() {
                    let _ = std::fs::remove_file(self.dir.join(rel));
                }
            }
            (self.log)(&format!(
                "{stage}: no longer in the campaign, its files removed"
            ));
        }
        self.save()
    }

    fn ledger_path(&self) -> PathBuf {
        self.dir.join(LEDGER)
    }

    fn save(&self) -> Result<()> {
        let path = self.ledger_path();
        crate::output::write_json_atomic(&path, &self.ledger)
            .with_context(|| format!("writing {}", path.display()))
    }

    /// The digest of `stage`'s outputs (for the keys of the stages that read them), or
    /// `None` in a dry run when it would run first.
    fn digest(&self, stage: &str) -> Option<String> {
        if self.pending.iter().any(|s| s == stage) && self.dry_run {
            return None;
        }
        self.ledger.stages.get(stage).map(|r| {
            key_of(
                &r.outputs
                    .iter()
                    .flat_map(|(k, v)| [k.clone(), v.clone()])
                    .collect::<Vec<_>>(),
            )
        })
    }

    /// Why `stage` with `key` must run, or `None` when its record and files hold.
    fn reason(&self, stage: &str, key: Option<&str>) -> Result<Option<String>> {
        let Some(key) = key else {
            return Ok(Some("an earlier stage runs first".into()));
        };
        let Some(record) = self.ledger.stages.get(stage) else {
            return Ok(Some("not run yet, or interrupted".into()));
        };
        if record.key != key {
            return Ok(Some("its inputs or settings changed".into()));
        }
        for (rel, hash) in &record.outputs {
            let path = self.dir.join(rel);
            if !path.is_file() {
                return Ok(Some(format!("{rel} is missing")));
            }
            if &file_hash(&path)? != hash {
                return Ok(Some(format!("{rel} changed since it was written")));
            }
        }
        Ok(None)
    }

    /// Runs `stage` (key from `parts`, `None` parts: an input is pending in a dry run)
    /// unless it is up to date; `owns` are the folders it writes (emptied first).
    fn stage(
        &mut self,
        stage: &str,
        parts: Option<Vec<String>>,
        owns: &[PathBuf],
        run: impl FnOnce(&mut Vec<String>) -> Result<()>,
    ) -> Result<()> {
        let key = parts.map(|mut p| {
            p.insert(
                0,
                format!("stage {stage} v{LEDGER_VERSION} beadfit {}", crate::VERSION),
            );
            key_of(&p)
        });
        let Some(why) = self.reason(stage, key.as_deref())? else {
            (self.log)(&format!("{stage}: up to date"));
            self.lines.push(StageLine {
                stage: stage.to_string(),
                status: StageStatus::UpToDate,
                seconds: 0.0,
            });
            return Ok(());
        };
        self.pending.push(stage.to_string());
        if self.dry_run {
            self.lines.push(StageLine {
                stage: stage.to_string(),
                status: StageStatus::WouldRun(why),
                seconds: 0.0,
            });
            return Ok(());
        }
        let key = key.unwrap_or_default();
        (self.log)(&format!("{stage}: running ({why})"));
        let t0 = Instant::now();
        if self.ledger.stages.remove(stage).is_some() {
            self.save()?;
        }
        for d in owns {
            if d.is_dir() {
                std::fs::remove_dir_all(d).with_context(|| format!("emptying {}", d.display()))?;
            } else if d.is_file() {
                std::fs::remove_file(d).with_context(|| format!("removing {}", d.display()))?;
            }
        }
        let mut warnings = Vec::new();
        run(&mut warnings).with_context(|| format!("stage {stage}"))?;
        let mut outputs = BTreeMap::new();
        for d in owns {
            for f in files_under(d)? {
                let rel = f
                    .strip_prefix(&self.dir)
                    .unwrap_or(&f)
                    .display()
                    .to_string();
                outputs.insert(rel, file_hash(&f)?);
            }
        }
        self.ledger
            .stages
            .insert(stage.to_string(), StageRecord { key, outputs });
        self.save()?;
        let seconds = t0.elapsed().as_secs_f64();
        (self.log)(&format!("{stage}: done in {seconds:.1} s"));
        self.warnings
            .extend(warnings.into_iter().map(|w| format!("{stage}: {w}")));
        self.lines.push(StageLine {
            stage: stage.to_string(),
            status: StageStatus::Ran(why),
            seconds,
        });
        Ok(())
    }
}

/// The key parts of a recording's measurement.
fn measure_parts(c: &Campaign, r: &CampaignRecording) -> Result<Vec<String>> {
    let m = &c.spec.measure;
    Ok(vec![
        format!("interface {}", r.interface),
        format!(
            "timing {:?} {:?} {:?}",
            r.timing.frame_rate, r.timing.trigger_frame, r.timing.exposure_s
        ),
        format!(
            "method {:?} pixel {:?} reference {:?}",
            m.method, m.pixel_size, c.reference
        ),
        format!("kind {:?}", r.kind),
        recording_hash(&r.path)?,
    ])
}

/// Reduces the included recordings' traces in `dir/measure` into `out` (at the fit in
/// `at` for the second pass).
fn observe_stage(
    c: &Campaign,
    dir: &Path,
    out: &Path,
    at: Option<&Path>,
    warnings: &mut Vec<String>,
) -> Result<()> {
    let traces: Vec<PathBuf> = c
        .included()
        .iter()
        .map(|r| traces_path(dir, &r.name))
        .collect();
    let all = super::observe::read_traces(&traces, c.setup.n_beads())?;
    let reduced = super::observe::reduce(&c.setup, all, false, &c.spec.reduce, at)?;
    let folder = out.parent().unwrap_or(dir);
    std::fs::create_dir_all(folder)?;
    let left_out = super::checks::left_out(&reduced);
    let observed = super::observe::write(out, reduced)?;
    warnings.extend(super::observe::warnings(&observed.reduced));
    crate::output::write_json_atomic(&folder.join(LEFT_OUT), &left_out)?;
    Ok(())
}

fn traces_path(dir: &Path, name: &str) -> PathBuf {
    dir.join("measure").join(name).join(format!("{name}.csv"))
}

/// The state of one run: the campaign, `DIR`, the stages' runner and the keys the
/// stages share.
struct Pipeline<'a, 'l> {
    c: &'a Campaign,
    dir: &'a Path,
    dry_run: bool,
    runner: Runner<'l>,
    /// Key parts every inference stage shares: the setup, the measured speeds, the
    /// report's files.
    common: Vec<String>,
    strikes: Option<String>,
    /// The report's files' hashes (the study stage's key).
    report_keys: Vec<String>,
    /// The measure stages of the recordings inference uses, and of all.
    measured: Vec<String>,
    measured_all: Vec<String>,
    /// The recordings' keys (their content): the checks read the frames themselves.
    frame_keys: Vec<String>,
}

impl<'a, 'l> Pipeline<'a, 'l> {
    /// Reads the ledger of `dir` (a ledger of another layout, or damaged, is dropped:
    /// every stage runs again) and writes the files both study files name.
    fn open(
        c: &'a Campaign,
        dir: &'a Path,
        dry_run: bool,
        log: &'l mut dyn FnMut(&str),
    ) -> Result<Pipeline<'a, 'l>> {
        let ledger_path = dir.join(LEDGER);
        let fresh = Ledger {
            version: LEDGER_VERSION,
            campaign: c.spec.name.clone(),
            ..Ledger::default()
        };
        let ledger = if ledger_path.is_file() {
            let text = std::fs::read_to_string(&ledger_path)
                .with_context(|| format!("reading {}", ledger_path.display()))?;
            match serde_json::from_str::<Ledger>(&text) {
                Ok(l) if l.version == LEDGER_VERSION => {
                    if !l.campaign.is_empty() && l.campaign != c.spec.name {
                        bail!(
                            "{} holds the campaign {:?}, not {:?}: give each campaign its own folder",
                            dir.display(),
                            l.campaign,
                            c.spec.name
                        );
                    }
                    l
                }
                _ => fresh,
            }
        } else {
            fresh
        };
        let runner = Runner {
            dir: dir.to_path_buf(),
            ledger,
            dry_run,
            lines: Vec::new(),
            warnings: Vec::new(),
            pending: Vec::new(),
            log,
        };
        let setup_text = std::fs::read_to_string(&c.setup_path)
            .with_context(|| format!("reading {}", c.setup_path.display()))?;
        let strikes = c.strikes_csv();
        let mut p = Pipeline {
            c,
            dir,
            dry_run,
            runner,
            common: vec![
                format!("setup {setup_text}"),
                format!("strikes {}", strikes.clone().unwrap_or_default()),
            ],
            strikes,
            report_keys: Vec::new(),
            measured: Vec::new(),
            measured_all: Vec::new(),
            frame_keys: Vec::new(),
        };
        p.write("setup.toml", setup_text.as_bytes())?;
        match p.strikes.clone() {
            Some(s) => p.write("strikes.csv", s.as_bytes())?,
            None if !dry_run => {
                let _ = std::fs::remove_file(dir.join("strikes.csv"));
            }
            None => {}
        }
        // The report's files, copied beside the study files (their content in the study
        // stage's key: nothing else reads them).
        for (from, name) in c.report_files() {
            let bytes =
                std::fs::read(&from).with_context(|| format!("reading {}", from.display()))?;
            p.report_keys
                .push(format!("{name} {}", hex(&Sha256::digest(&bytes))));
            p.write(name, &bytes)?;
        }
        Ok(p)
    }

    /// Writes `bytes` to `DIR/name` atomically unless it holds them already (nothing in a
    /// dry run).
    fn write(&self, name: &str, bytes: &[u8]) -> Result<()> {
        let path = self.dir.join(name);
        if self.dry_run || std::fs::read(&path).ok().as_deref() == Some(bytes) {
            return Ok(());
        }
        crate::output::write_file_atomic(&path, bytes)
            .with_context(|| format!("writing {}", path.display()))
    }

    /// The study file on the observations of `pass` (`observe1` or `observe2`); the first
    /// pass's is only fitted, so it has no `[sample]` or `[report]` (which would re-run
    /// the fit when they change).
    fn study_text(&self, pass: &str) -> Result<String> {
        let text = self.c.study_toml(
            Path::new("setup.toml"),
            &Path::new(pass).join("observations.csv"),
            self.strikes.as_ref().map(|_| Path::new("strikes.csv")),
        )?;
        if pass != "observe1" {
            return Ok(text);
        }
        let mut t: toml::Table = toml::from_str(&text)?;
        t.remove("sample");
        t.remove("report");
        Ok(toml::to_string(&t)?)
    }

    /// `parts` with the output digests of `stages`; `None` in a dry run when one of them
    /// would run first.
    fn with(&self, stages: &[&str], mut parts: Vec<String>) -> Option<Vec<String>> {
        for s in stages {
            parts.push(format!("{s} {}", self.runner.digest(s)?));
        }
        Some(parts)
    }

    /// Stage 1: every recording measured (excluded ones too: the checks show them).
    fn measure(&mut self) -> Result<()> {
        let (c, dir) = (self.c, self.dir);
        for r in &c.recordings {
            let stage = format!("measure/{}", r.name);
            let parts = measure_parts(c, r)?;
            self.frame_keys.extend(parts.iter().cloned());
            let folder = dir.join("measure").join(&r.name);
            let request = super::measure::MeasureRequest {
                frames: r.path.clone(),
                interface: r.interface,
                out: traces_path(dir, &r.name),
                method: c.spec.measure.method,
                timing: r.timing,
                pixel_size: c.spec.measure.pixel_size,
                reference: c.reference,
            };
            let n = c.setup.n_beads();
            self.runner
                .stage(&stage, Some(parts), std::slice::from_ref(&folder), |w| {
                    std::fs::create_dir_all(&folder)?;
                    match r.kind {
                        RecordingKind::Traces => {
                            // Measured already: the two filmed beads' columns, as read.
                            let t = crate::dataset::read_traces(&r.path, n)?;
                            let pair = crate::dataset::Traces::new(
                                t.time_s().to_vec(),
                                [r.interface, r.interface + 1]
                                    .iter()
                                    .filter_map(|&b| t.bead(b).map(|s| (b, s.to_vec())))
                                    .collect(),
                                n,
                            )?;
                            let pair = match t.exposure_s() {
                                Some(e) => pair.with_exposure(e)?,
                                None => pair,
                            };
                            crate::dataset::write_traces(&request.out, &pair)?;
                        }
                        RecordingKind::Cine | RecordingKind::Frames => {
                            let m = super::measure::run(&request)?;
                            w.extend(super::Outcome::warnings(&m));
                        }
                    }
                    Ok(())
                })?;
            if !r.excluded {
                self.measured.push(stage.clone());
            }
            self.measured_all.push(stage);
        }
        Ok(())
    }

    /// Stages 2-4: the first reduction, the first fit, and the second pass on its model.
    fn reductions(&mut self) -> Result<()> {
        let (c, dir) = (self.c, self.dir);
        let study_first = self.study_text("observe1")?;
        let mut parts = self.common.clone();
        parts.push(format!("reduce {}", serde_json::to_string(&c.spec.reduce)?));
        let measured: Vec<String> = self.measured.clone();
        let mut refs: Vec<&str> = measured.iter().map(String::as_str).collect();
        let observe1 = dir.join("observe1");
        let keys = self.with(&refs, parts.clone());
        self.runner
            .stage("observe1", keys, std::slice::from_ref(&observe1), |w| {
                observe_stage(c, dir, &observe1.join("observations.csv"), None, w)
            })?;
        let fit1 = dir.join("fit1");
        let mut fit_parts = self.common.clone();
        fit_parts.push(format!("study {study_first}"));
        let keys = self.with(&["observe1"], fit_parts);
        self.runner.stage(
            "fit1",
            keys,
            &[fit1.clone(), dir.join("study_first.toml")],
            |w| {
                write_new(&dir.join("study_first.toml"), study_first.as_bytes())?;
                let fitted = super::fit::run(&dir.join("study_first.toml"), &fit1)?;
                w.extend(super::Outcome::warnings(&fitted));
                Ok(())
            },
        )?;
        let observe2 = dir.join("observe2");
        refs.push("fit1");
        let keys = self.with(&refs, parts);
        self.runner
            .stage("observe2", keys, std::slice::from_ref(&observe2), |w| {
                observe_stage(c, dir, &observe2.join("observations.csv"), Some(&fit1), w)
            })?;
        Ok(())
    }

    /// Stage 5: fit, posterior and report of the second pass; the report's headline when
    /// it ran.
    fn study(
        &mut self,
        progress: &mut dyn FnMut(&crate::sample::Progress) -> std::ops::ControlFlow<()>,
    ) -> Result<Option<String>> {
        let dir = self.dir;
        let study = self.study_text("observe2")?;
        let (runs, reports) = (dir.join("runs"), dir.join("report"));
        let mut parts = self.common.clone();
        parts.extend(self.report_keys.iter().cloned());
        parts.push(format!("study {study}"));
        let keys = self.with(&["observe2"], parts);
        let mut headline = None;
        let name = &self.c.spec.name;
        let owned = [runs.join(name), reports.join(name), dir.join("study.toml")];
        self.runner.stage("study", keys, &owned, |_| {
            write_new(&dir.join("study.toml"), study.as_bytes())?;
            let o = crate::report::run_study(
                &dir.join("study.toml"),
                &crate::report::StudyOptions {
                    reports: reports.clone(),
                    runs: runs.clone(),
                    quick: false,
                },
                progress,
            )?;
            headline = Some(o.headline);
            Ok(())
        })?;
        Ok(headline)
    }

    /// Stage 6: the `[[compare]]` models, each sampled on the second pass's
    /// observations, and their comparison with the campaign's own; laws.md's text when
    /// there are any.
    fn laws(
        &mut self,
        report_dir: &Path,
        progress: &mut dyn FnMut(&crate::sample::Progress) -> std::ops::ControlFlow<()>,
    ) -> Result<Option<String>> {
        let (c, dir) = (self.c, self.dir);
        if c.laws.is_empty() {
            return Ok(None);
        }
        let runs = dir.join("runs");
        let mut compared = vec![format!(
            "{}={}",
            crate::campaign::MAIN_MODEL,
            runs.join(&c.spec.name).join("posterior").display()
        )];
        let mut stages = vec!["study".to_string()];
        for law in &c.laws {
            let name = &law.spec.name;
            let setup_name = format!("setup_compare_{name}.toml");
            let law_setup = std::fs::read_to_string(&law.setup_path)
                .with_context(|| format!("reading {}", law.setup_path.display()))?;
            let law_study = c.law_study_toml(
                law,
                Path::new(&setup_name),
                Path::new("observe2/observations.csv"),
                self.strikes.as_ref().map(|_| Path::new("strikes.csv")),
            )?;
            let study_name = format!("study_compare_{name}.toml");
            let mut parts = self.common.clone();
            parts.push(format!("law setup {law_setup}"));
            parts.push(format!("law study {law_study}"));
            let stage = format!("law/{name}");
            let out = runs
                .join(format!("{}_{name}", c.spec.name))
                .join("posterior");
            let keys = self.with(&["observe2"], parts);
            self.runner.stage(
                &stage,
                keys,
                &[out.clone(), dir.join(&setup_name), dir.join(&study_name)],
                |w| {
                    write_new(&dir.join(&setup_name), law_setup.as_bytes())?;
                    write_new(&dir.join(&study_name), law_study.as_bytes())?;
                    let sampled =
                        super::sample::run(&dir.join(&study_name), &out, false, progress)?;
                    w.extend(super::Outcome::warnings(&sampled));
                    Ok(())
                },
            )?;
            compared.push(format!("{name}={}", out.display()));
            stages.push(stage);
        }
        let refs: Vec<&str> = stages.iter().map(String::as_str).collect();
        let keys = self.with(&refs, vec![format!("models {compared:?}")]);
        let csv = report_dir.join(LAWS_CSV);
        let md = report_dir.join(LAWS_MD);
        self.runner
            .stage("compare", keys, &[csv.clone(), md.clone()], |_| {
                let table = super::compare::run(&compared, Some(&csv))?;
                let text = format!(
                    "# Contact laws compared\n\nBy PSIS leave-one-recording-out on the second \
                     pass's observations (`{}` is the campaign's own model), best first:\n\n```\n{table}```\n",
                    crate::campaign::MAIN_MODEL
                );
                crate::output::write_file_atomic(&md, text.as_bytes())?;
                Ok(())
            })?;
        Ok(if self.dry_run {
            None
        } else {
            std::fs::read_to_string(&md).ok()
        })
    }

    /// Stage 7: the checks a lab looks at, beside the report; their flags (as written,
    /// when the stage is kept).
    fn checks(&mut self, report_dir: &Path) -> Result<Vec<super::checks::Flag>> {
        let (c, dir) = (self.c, self.dir);
        let mut parts = vec![format!(
            "notes {:?}",
            c.recordings
                .iter()
                .map(|r| (&r.name, &r.note, r.excluded))
                .collect::<Vec<_>>()
        )];
        parts.extend(self.frame_keys.iter().cloned());
        let all = self.measured_all.clone();
        let mut refs: Vec<&str> = all.iter().map(String::as_str).collect();
        refs.extend(["observe2", "study"]);
        let keys = self.with(&refs, parts);
        let owned = [
            report_dir.join("checks.md"),
            report_dir.join("checks.csv"),
            report_dir.join("checks"),
        ];
        let mut flags = None;
        self.runner.stage("checks", keys, &owned, |_| {
            flags = Some(super::checks::write(c, dir, report_dir, &c.spec.name)?);
            Ok(())
        })?;
        Ok(match flags {
            Some(f) => f,
            None if self.dry_run => Vec::new(),
            None => read_flags(&report_dir.join("checks.csv")),
        })
    }
}

/// Writes a stage's own input file (a study file it runs), atomically: written by the
/// stage that reads it, so that DIR never holds a study file its results did not come
/// from, and recorded with its outputs.
fn write_new(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::output::write_file_atomic(path, bytes)
        .with_context(|| format!("writing {}", path.display()))
}

/// Refuses a `DIR` that is neither new, empty, nor an earlier run's (it holds
/// `stages.json`), and one that holds the campaign's setup or a recording (module docs).
fn check_dir(c: &Campaign, dir: &Path) -> Result<()> {
    if !dir.exists() {
        return Ok(());
    }
    let empty = std::fs::read_dir(dir)
        .with_context(|| format!("listing {}", dir.display()))?
        .next()
        .is_none();
    if !empty && !dir.join(LEDGER).is_file() {
        bail!(
            "{} is not empty and no earlier `calibrate` wrote it (no {LEDGER}): give a new or \
             empty folder, so that none of its files is replaced",
            dir.display()
        );
    }
    let root = dir.canonicalize().unwrap_or_else(|_| dir.to_path_buf());
    let inputs = std::iter::once(&c.setup_path).chain(c.recordings.iter().map(|r| &r.path));
    for p in inputs {
        if p.canonicalize().is_ok_and(|p| p.starts_with(&root)) {
            bail!(
                "{} holds {}, an input of the campaign: give an output folder apart from the inputs",
                dir.display(),
                p.display()
            );
        }
    }
    Ok(())
}

/// The report's folder and headline: the study stage's when it ran, else read from the
/// results it wrote (nothing is rendered again); none in a dry run or without a report.
fn report_of(
    report_dir: PathBuf,
    headline: Option<String>,
    dry_run: bool,
) -> Result<Option<(PathBuf, String)>> {
    if let Some(h) = headline {
        return Ok(Some((report_dir, h)));
    }
    let results = report_dir.join(crate::report::RESULTS_FILE);
    let text = match std::fs::read_to_string(&results) {
        Ok(text) if !dry_run => text,
        _ => return Ok(None),
    };
    let r: crate::report::StudyResults =
        serde_json::from_str(&text).with_context(|| format!("reading {}", results.display()))?;
    Ok(Some((report_dir, crate::report::headline(&r))))
}

/// Runs the campaign at `campaign` into `dir` (module docs); stage lines go to `log`,
/// the sampler's progress to `progress`.
///
/// # Errors
/// The campaign file refused (before any stage runs), the lock held by another run, or
/// the first stage that fails (its record is not written, so the next run redoes it).
pub fn run(
    campaign: &Path,
    dir: &Path,
    options: &CalibrateOptions,
    log: &mut dyn FnMut(&str),
    progress: &mut dyn FnMut(&crate::sample::Progress) -> std::ops::ControlFlow<()>,
) -> Result<Calibrated> {
    let c = Campaign::read(campaign)?;
    check_dir(&c, dir)?;
    if !options.dry_run {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let _lock = if options.dry_run {
        None
    } else {
        Some(Lock::acquire(dir)?)
    };
    let mut p = Pipeline::open(&c, dir, options.dry_run, log)?;
    p.measure()?;
    p.reductions()?;
    let headline = p.study(progress)?;
    let report_dir = dir.join("report").join(&c.spec.name);
    let laws = p.laws(&report_dir, progress)?;
    let flags = p.checks(&report_dir)?;
    let report = report_of(report_dir, headline, options.dry_run)?;
    if !options.dry_run {
        p.runner.drop_stages_not_run()?;
    }
    let mut warnings = p.runner.warnings;
    warnings.extend(
        flags
            .iter()
            .map(|f| format!("check recording {}: {}: {}", f.recording, f.flag, f.detail)),
    );
    Ok(Calibrated {
        dir: dir.to_path_buf(),
        stages: p.runner.lines,
        report,
        flags: flags.len(),
        laws,
        warnings,
    })
}

/// The flags of a checks.csv (empty when it does not read).
fn read_flags(path: &Path) -> Vec<super::checks::Flag> {
    let Ok(mut rd) = csv::Reader::from_path(path) else {
        return Vec::new();
    };
    rd.records()
        .filter_map(Result::ok)
        .filter_map(|r| {
            Some(super::checks::Flag {
                recording: r.get(0)?.to_string(),
                flag: r.get(1)?.to_string(),
                detail: r.get(2)?.to_string(),
            })
        })
        .collect()
}
