//! `beadfit study`, `beadfit report` and `beadfit reproduce`: a study run end to end
//! into a report, a report rendered again, and every shipped study.

use std::fmt;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::report::StudyOptions;

/// A report written.
#[derive(Debug)]
pub struct Reported {
    /// The report's folder.
    pub dir: PathBuf,
    /// Its headline.
    pub headline: String,
    /// The run's wall time, s (`None` for a report rendered again).
    pub wall_time_s: Option<f64>,
}

/// Runs the study file `study` (fit, sample, report) with `options`; the sampler's
/// progress goes to `progress`.
pub fn run_study(
    study: &Path,
    options: &StudyOptions,
    progress: &mut dyn FnMut(&crate::sample::Progress) -> std::ops::ControlFlow<()>,
) -> Result<Reported> {
    let o = crate::report::run_study(study, options, progress)
        .with_context(|| format!("study {}", study.display()))?;
    Ok(Reported {
        dir: o.report_dir,
        headline: o.headline,
        wall_time_s: Some(o.wall_time_s),
    })
}

/// Renders the report of the run folder `dir` again.
pub fn render(dir: &Path) -> Result<Reported> {
    let headline =
        crate::report::render_dir(dir).with_context(|| format!("report {}", dir.display()))?;
    Ok(Reported {
        dir: dir.to_path_buf(),
        headline,
        wall_time_s: None,
    })
}

impl super::Outcome for Reported {}

impl fmt::Display for Reported {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.wall_time_s {
            Some(t) => writeln!(
                f,
                "wrote {}/report.md in {t:.1} s: {}",
                self.dir.display(),
                self.headline
            ),
            None => writeln!(
                f,
                "wrote {}/report.md: {}",
                self.dir.display(),
                self.headline
            ),
        }
    }
}

/// What `reproduce` wrote.
#[derive(Debug)]
pub enum Reproduced {
    /// Every study: the index, the number of studies and the wall time.
    All {
        /// index.md.
        index: PathBuf,
        /// Studies run.
        studies: usize,
        /// Wall time, s.
        wall_time_s: f64,
    },
    /// One shard's record.
    Shard(PathBuf),
}

/// Runs every shipped study under `studies` (or one shard of them, `"K/N"`), each line
/// of progress to `log`.
pub fn reproduce(
    studies: &Path,
    options: &StudyOptions,
    shard: Option<&str>,
    log: &mut dyn FnMut(&str),
) -> Result<Reproduced> {
    if let Some(text) = shard {
        let shard = crate::sbc::Shard::parse(text)?;
        let path = crate::report::reproduce_shard(studies, options, shard, log)
            .with_context(|| format!("reproduce {} (shard {text})", studies.display()))?;
        return Ok(Reproduced::Shard(path));
    }
    let s = crate::report::reproduce(studies, options, log)
        .with_context(|| format!("reproduce {}", studies.display()))?;
    Ok(Reproduced::All {
        index: s.index,
        studies: s.studies.len(),
        wall_time_s: s.wall_time_s,
    })
}

impl super::Outcome for Reproduced {}

impl fmt::Display for Reproduced {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Reproduced::Shard(p) => writeln!(f, "wrote {}", p.display()),
            Reproduced::All {
                index,
                studies,
                wall_time_s,
            } => writeln!(
                f,
                "wrote {} ({studies} studies) in {wall_time_s:.1} s",
                index.display()
            ),
        }
    }
}
