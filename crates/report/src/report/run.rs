//! Running studies: `beadfit study`, `beadfit report`, `beadfit reproduce`.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::sweep::{run_sweep, write_sweep_dir, SweepSettings};
use beadfit_core::output::write_file_atomic;
use beadfit_core::paths::resolve;
use beadfit_infer::calibrate::fit::{run_fit, write_fit_dir};
use beadfit_infer::calibrate::study::{ReportTable, Study};
use beadfit_infer::posterior::run_sample;
use beadfit_infer::sbc::Shard;
use beadfit_model::setup::Setup;

use super::results::{ReportSpec, StudyResults, RESULTS_FILE};
use super::ReportError;

/// A sweep study file: a name, a setup, the sweep's settings and `[report]`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepStudySpec {
    /// Study name (the report folder's name).
    pub name: String,
    /// Setup file, relative to the study file.
    pub setup: PathBuf,
    /// Sweep settings ([`SweepSettings`]; every key optional).
    #[serde(default)]
    pub sweep: SweepSettings,
    /// Report inputs (`published`, `configuration`).
    #[serde(default)]
    pub report: ReportTable,
}

/// What kind of study a file holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StudyKind {
    /// Fit + posterior of a calibration study.
    Calibration,
    /// The impurity-size sweep.
    Sweep,
}

/// Options of [`run_study`].
#[derive(Debug, Clone)]
pub struct StudyOptions {
    /// Folder of the reports; the study writes `<reports>/<name>/`. Default `reports`.
    pub reports: PathBuf,
    /// Folder of the raw outputs; the study writes `<runs>/<name>/`. Default `runs`.
    pub runs: PathBuf,
    /// Shortened runs (sampler: 2 chains of 20 + 30 steps; sweep: 4 radii to 1.5 ms).
    pub quick: bool,
}

impl Default for StudyOptions {
    fn default() -> Self {
        StudyOptions {
            reports: PathBuf::from("reports"),
            runs: PathBuf::from("runs"),
            quick: false,
        }
    }
}

/// What a study produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StudyOutcome {
    /// Study name.
    pub name: String,
    /// Study file.
    pub file: PathBuf,
    /// Kind.
    pub kind: StudyKind,
    /// Report folder.
    pub report_dir: PathBuf,
    /// Wall time, s.
    pub wall_time_s: f64,
    /// One line for the index: the headline result.
    pub headline: String,
}

/// Reads the kind of a study file (a `[sweep]` table makes it a sweep).
pub fn study_kind(path: &Path) -> Result<StudyKind, ReportError> {
    let text = std::fs::read_to_string(path).map_err(|e| ReportError::Read {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let table: toml::Table = toml::from_str(&text).map_err(|e| ReportError::Read {
        path: path.to_path_buf(),
        message: e.to_string().trim_end().to_string(),
    })?;
    Ok(if table.contains_key("sweep") {
        StudyKind::Sweep
    } else {
        StudyKind::Calibration
    })
}

/// Runs one study file into `<reports>/<name>/` (module docs of [`crate::report`]);
/// `progress` sees the sampler's iterations.
pub fn run_study(
    path: &Path,
    options: &StudyOptions,
    progress: &mut dyn FnMut(&beadfit_infer::sample::Progress) -> std::ops::ControlFlow<()>,
) -> Result<StudyOutcome, ReportError> {
    match study_kind(path)? {
        StudyKind::Calibration => run_calibration(path, options, progress),
        StudyKind::Sweep => run_sweep_study(path, options),
    }
}

/// The `[sample]` overrides of `--quick`.
fn quicken(study: &mut Study) {
    let s = &mut study.spec.sample;
    s.chains = Some(2);
    s.warmup = Some(20);
    s.steps = Some(30);
    s.thin = Some(1);
}

fn run_calibration(
    path: &Path,
    options: &StudyOptions,
    progress: &mut dyn FnMut(&beadfit_infer::sample::Progress) -> std::ops::ControlFlow<()>,
) -> Result<StudyOutcome, ReportError> {
    let t0 = Instant::now();
    let mut study = Study::from_path(path)?;
    if options.quick {
        quicken(&mut study);
    }
    let base = path.parent().unwrap_or(Path::new(""));
    let spec = ReportSpec::resolve(
        &study.spec.report,
        path,
        resolve(base, &study.spec.setup),
        resolve(base, &study.spec.observations),
    );
    let runs = options.runs.join(study.name());
    let fit = run_fit(&study)?;
    write_fit_dir(&runs.join("fit"), &fit)?;
    let post = run_sample(&study, &runs.join("posterior"), false, progress)?;
    let results = StudyResults::gather(
        &study,
        &spec,
        &fit,
        &post,
        options.quick,
        t0.elapsed().as_secs_f64(),
    )?;
    let dir = options.reports.join(study.name());
    std::fs::create_dir_all(&dir).map_err(|source| beadfit_core::output::OutputError::Io {
        path: dir.clone(),
        source,
    })?;
    beadfit_core::output::write_json_atomic(&dir.join(RESULTS_FILE), &results)?;
    super::render::render(&dir, &results)?;
    Ok(StudyOutcome {
        name: study.name().to_string(),
        file: path.to_path_buf(),
        kind: StudyKind::Calibration,
        report_dir: dir,
        wall_time_s: t0.elapsed().as_secs_f64(),
        headline: super::render::headline(&results),
    })
}

/// The sweep of a sweep study, with `--quick` applied.
fn sweep_of(path: &Path, quick: bool) -> Result<(SweepStudySpec, Setup), ReportError> {
    let text = std::fs::read_to_string(path).map_err(|e| ReportError::Read {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let mut spec: SweepStudySpec = toml::from_str(&text).map_err(|e| ReportError::Read {
        path: path.to_path_buf(),
        message: e.to_string().trim_end().to_string(),
    })?;
    let base = path.parent().unwrap_or(Path::new(""));
    let setup = Setup::from_path(resolve(base, &spec.setup))?;
    if quick {
        spec.sweep.radius_fractions = vec![0.25, 0.5, 0.75, 1.0];
        spec.sweep.duration = spec.sweep.duration.min(1.5e-3);
        spec.sweep.output_interval = spec.sweep.output_interval.max(2e-6);
        spec.sweep.figure_radii = 4;
    }
    spec.sweep.validate(&setup)?;
    Ok((spec, setup))
}

fn run_sweep_study(path: &Path, options: &StudyOptions) -> Result<StudyOutcome, ReportError> {
    let t0 = Instant::now();
    let (spec, setup) = sweep_of(path, options.quick)?;
    let result = run_sweep(&setup, &spec.sweep)?;
    let dir = options.reports.join(&spec.name);
    write_sweep_dir(&dir, &result)?;
    let published = spec
        .report
        .published
        .as_ref()
        .map(|p| path.parent().unwrap_or(Path::new("")).join(p));
    let meta = super::render::SweepMeta {
        study: spec.name.clone(),
        study_file: path.to_path_buf(),
        published,
        quick: options.quick,
        wall_time_s: t0.elapsed().as_secs_f64(),
    };
    beadfit_core::output::write_json_atomic(&dir.join("study.json"), &meta)?;
    let headline = super::render::render_sweep(&dir, &meta)?;
    Ok(StudyOutcome {
        name: spec.name,
        file: path.to_path_buf(),
        kind: StudyKind::Sweep,
        report_dir: dir,
        wall_time_s: t0.elapsed().as_secs_f64(),
        headline,
    })
}

/// `beadfit report DIR`: re-renders the report in `dir` from its saved results
/// (`results.json` of a calibration, `sweep.json` + `study.json` of a sweep).
pub fn render_dir(dir: &Path) -> Result<String, ReportError> {
    let read = |name: &str| -> Result<String, ReportError> {
        let p = dir.join(name);
        std::fs::read_to_string(&p).map_err(|e| ReportError::Read {
            path: p,
            message: e.to_string(),
        })
    };
    if dir.join("study.json").exists() {
        let meta: super::render::SweepMeta =
            serde_json::from_str(&read("study.json")?).map_err(|e| ReportError::Read {
                path: dir.join("study.json"),
                message: e.to_string(),
            })?;
        return super::render::render_sweep(dir, &meta);
    }
    let results: StudyResults =
        serde_json::from_str(&read(RESULTS_FILE)?).map_err(|e| ReportError::Read {
            path: dir.join(RESULTS_FILE),
            message: e.to_string(),
        })?;
    super::render::render(dir, &results)?;
    Ok(super::render::headline(&results))
}

/// What `beadfit reproduce` did.
#[derive(Debug, Clone, Serialize)]
pub struct ReproduceSummary {
    /// One outcome per study, in file-name order.
    pub studies: Vec<StudyOutcome>,
    /// Wall time, s.
    pub wall_time_s: f64,
    /// The index written.
    pub index: PathBuf,
}

/// `beadfit reproduce`: every `*.toml` in `studies` (file-name order) through
/// [`run_study`], then `<reports>/index.md`.
pub fn reproduce(
    studies: &Path,
    options: &StudyOptions,
    log: &mut dyn FnMut(&str),
) -> Result<ReproduceSummary, ReportError> {
    let t0 = Instant::now();
    let outcomes = run_studies(&study_files(studies)?, options, Shard::WHOLE, log)?;
    let wall = t0.elapsed().as_secs_f64();
    write_index(studies, options, outcomes, wall)
}

/// One shard of `beadfit reproduce --shard K/N`: the studies of index `i % N == K` in
/// file-name order, each into its own report and runs folders as [`reproduce`] writes
/// them, and `<reports>/index_shard_K_of_N.json` (their outcomes, the shard and the
/// study list), from which [`merge_reproduce_shards`] writes index.md once every shard is
/// done. Shards may run at once on one shared file system: they write different folders.
pub fn reproduce_shard(
    studies: &Path,
    options: &StudyOptions,
    shard: Shard,
    log: &mut dyn FnMut(&str),
) -> Result<PathBuf, ReportError> {
    let t0 = Instant::now();
    let files = study_files(studies)?;
    let outcomes = run_studies(&files, options, shard, log)?;
    let part = ReproduceShard {
        studies: studies.to_path_buf(),
        files,
        quick: options.quick,
        shard,
        outcomes,
        wall_time_s: t0.elapsed().as_secs_f64(),
    };
    let path = options.reports.join(format!(
        "index_shard_{}_of_{}.json",
        shard.index, shard.count
    ));
    std::fs::create_dir_all(&options.reports).map_err(|e| ReportError::Read {
        path: options.reports.clone(),
        message: e.to_string(),
    })?;
    beadfit_core::output::write_json_atomic(&path, &part)?;
    Ok(path)
}

/// A shard's record of `reproduce --shard K/N` (see [`reproduce_shard`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReproduceShard {
    /// The studies folder.
    pub studies: PathBuf,
    /// Every study file of the folder, in order (the shards of one run agree on it).
    pub files: Vec<PathBuf>,
    /// Shortened runs.
    pub quick: bool,
    /// Which part this is.
    pub shard: Shard,
    /// Its studies' outcomes, in file order.
    pub outcomes: Vec<StudyOutcome>,
    /// Its wall time, s.
    pub wall_time_s: f64,
}

/// Writes `<reports>/index.md` from the shard records `index_shard_K_of_N.json` in
/// `reports` (every shard of one run, each once), as [`reproduce`] writes it; the time
/// given is the shards' total.
pub fn merge_reproduce_shards(reports: &Path) -> Result<ReproduceSummary, ReportError> {
    let bad = |message: String| ReportError::Read {
        path: reports.to_path_buf(),
        message,
    };
    let mut parts: Vec<ReproduceShard> = Vec::new();
    let names = beadfit_core::output::files_named(reports, "index_shard_", ".json")
        .map_err(|e| bad(e.to_string()))?;
    for p in &names {
        let text = std::fs::read_to_string(p).map_err(|e| ReportError::Read {
            path: p.clone(),
            message: e.to_string(),
        })?;
        let part: ReproduceShard = serde_json::from_str(&text).map_err(|e| ReportError::Read {
            path: p.clone(),
            message: format!("not a reproduce shard record: {e}"),
        })?;
        parts.push(part);
    }
    let first = parts
        .first()
        .ok_or_else(|| bad("no index_shard_K_of_N.json files".into()))?
        .clone();
    let count = first.shard.count;
    for p in &parts {
        if p.files != first.files || p.quick != first.quick || p.shard.count != count {
            return Err(bad(format!(
                "shard {}/{} is of another run (its study list, --quick or shard count differ)",
                p.shard.index, p.shard.count
            )));
        }
    }
    Shard::check_complete(count, parts.iter().map(|p| p.shard.index)).map_err(bad)?;
    let mut outcomes: Vec<StudyOutcome> = parts.iter().flat_map(|p| p.outcomes.clone()).collect();
    let order = |o: &StudyOutcome| first.files.iter().position(|f| *f == o.file);
    outcomes.sort_by_key(order);
    if outcomes.len() != first.files.len() {
        return Err(bad(format!(
            "the shards hold {} studies of {}",
            outcomes.len(),
            first.files.len()
        )));
    }
    let wall = parts.iter().map(|p| p.wall_time_s).sum();
    let options = StudyOptions {
        reports: reports.to_path_buf(),
        quick: first.quick,
        ..StudyOptions::default()
    };
    write_index(&first.studies, &options, outcomes, wall)
}

/// The study files of a folder, in file-name order.
fn study_files(studies: &Path) -> Result<Vec<PathBuf>, ReportError> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(studies)
        .map_err(|e| ReportError::Read {
            path: studies.to_path_buf(),
            message: e.to_string(),
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(ReportError::Read {
            path: studies.to_path_buf(),
            message: "no *.toml study files".into(),
        });
    }
    Ok(files)
}

/// Runs the studies of one shard, in file-name order.
fn run_studies(
    files: &[PathBuf],
    options: &StudyOptions,
    shard: Shard,
    log: &mut dyn FnMut(&str),
) -> Result<Vec<StudyOutcome>, ReportError> {
    let mut outcomes = Vec::new();
    for (i, f) in files.iter().enumerate() {
        if i % shard.count.max(1) != shard.index {
            continue;
        }
        log(&format!("study {}", f.display()));
        let mut quiet = |_: &beadfit_infer::sample::Progress| std::ops::ControlFlow::Continue(());
        let o = run_study(f, options, &mut quiet)?;
        log(&format!(
            "  {} in {:.1} s: {}",
            o.report_dir.display(),
            o.wall_time_s,
            o.headline
        ));
        outcomes.push(o);
    }
    Ok(outcomes)
}

/// `<reports>/index.md` for the outcomes of every study.
fn write_index(
    studies: &Path,
    options: &StudyOptions,
    outcomes: Vec<StudyOutcome>,
    wall: f64,
) -> Result<ReproduceSummary, ReportError> {
    let index = options.reports.join("index.md");
    let mut md = String::from("# beadfit reports\n\n");
    md.push_str(&format!(
        "Made by `beadfit reproduce{}` (beadfit {}) from the studies in `{}`; \
         {} studies in {:.0} s on this machine.{}\n\n",
        if options.quick { " --quick" } else { "" },
        beadfit_core::VERSION,
        studies.display(),
        outcomes.len(),
        wall,
        if options.quick {
            " **Quick run: shortened sampler and sweep, not for reading the numbers.**"
        } else {
            ""
        }
    ));
    md.push_str("| study | kind | result | time |\n|---|---|---|---|\n");
    for o in &outcomes {
        md.push_str(&format!(
            "| [{}]({}/report.md) | {} | {} | {:.0} s |\n",
            o.name,
            o.name,
            match o.kind {
                StudyKind::Calibration => "calibration",
                StudyKind::Sweep => "sweep",
            },
            o.headline,
            o.wall_time_s
        ));
    }
    md.push_str(
        "\nThe datasets are virtual experiments (data/reference/*/README.md): the seed \
         paper's raw data are not public.\n",
    );
    write_file_atomic(&index, md.as_bytes())?;
    Ok(ReproduceSummary {
        studies: outcomes,
        wall_time_s: wall,
        index,
    })
}
