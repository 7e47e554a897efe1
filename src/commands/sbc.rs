//! `beadfit sbc STUDY --out DIR` (simulation-based calibration, whole or one shard) and
//! `beadfit merge` (SBC shards, or the records of `reproduce --shard`).

use std::fmt;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::calibrate::study::Study;
use crate::sbc::{SbcResult, Shard};

/// What `sbc` is asked for.
#[derive(Debug, Clone)]
pub struct SbcRequest {
    /// The study file.
    pub study: PathBuf,
    /// The output folder.
    pub out: PathBuf,
    /// Replications (truths drawn from the prior).
    pub replications: usize,
    /// Seed of the replications.
    pub seed: u64,
    /// Posterior draws kept per replication for the ranks.
    pub draws: usize,
    /// Histogram bins of the ranks.
    pub bins: usize,
    /// One shard, `"K/N"` (default: the whole run).
    pub shard: Option<String>,
}

/// What `sbc` or `merge` wrote.
#[derive(Debug)]
pub enum SbcOutcome {
    /// The whole result: its folder and its report's text.
    Whole {
        /// The output folder.
        out: PathBuf,
        /// sbc.txt's text.
        report: String,
    },
    /// One shard's record.
    Shard {
        /// The shard file.
        path: PathBuf,
        /// Replications in the shard.
        done: usize,
        /// Replications of the whole run.
        of: usize,
        /// Wall time, s.
        wall_time_s: f64,
    },
    /// `reproduce` shards merged into their index.
    Reproduce {
        /// index.md.
        index: PathBuf,
        /// Studies.
        studies: usize,
        /// The shards' wall time summed, s.
        wall_time_s: f64,
    },
}

/// Runs SBC on the study (the study's own sampler at its fixed length).
pub fn run(r: &SbcRequest) -> Result<SbcOutcome> {
    let study = Study::from_path(&r.study)?;
    let model = crate::sbc::StudyModel::new(&study)
        .with_context(|| format!("SBC of {}", study.path.display()))?;
    let run = crate::posterior::SampleSettings::from_study(&study)?.run;
    let settings = crate::sbc::SbcSettings {
        replications: r.replications,
        seed: r.seed,
        draws: r.draws,
        bins: r.bins,
        // The study's own sampler, at its fixed length (ranks need a fixed run).
        run: crate::sample::config::RunConfig { stop: None, ..run },
    };
    let shard = match &r.shard {
        Some(text) => Shard::parse(text)?,
        None => Shard::WHOLE,
    };
    let t0 = std::time::Instant::now();
    let part = crate::sbc::run_sbc_shard(&model, &settings, shard)
        .with_context(|| format!("SBC of {}", study.path.display()))?;
    if shard == Shard::WHOLE {
        return write_whole(&r.out, crate::sbc::merge_shards(vec![part])?);
    }
    std::fs::create_dir_all(&r.out).with_context(|| format!("creating {}", r.out.display()))?;
    let path = r
        .out
        .join(format!("sbc_shard_{}_of_{}.json", shard.index, shard.count));
    crate::output::write_json_atomic(&path, &part)?;
    Ok(SbcOutcome::Shard {
        path,
        done: part.replications.len(),
        of: settings.replications,
        wall_time_s: t0.elapsed().as_secs_f64(),
    })
}

/// Writes sbc.json and sbc.txt into the folder `out`, atomically.
fn write_whole(out: &Path, result: SbcResult) -> Result<SbcOutcome> {
    let dir = crate::output::AtomicDir::new(out)?;
    crate::output::write_json_atomic(&dir.path("sbc.json"), &result)?;
    let report = result.report();
    std::fs::write(dir.path("sbc.txt"), &report)
        .with_context(|| format!("writing {}", out.join("sbc.txt").display()))?;
    dir.commit()?;
    Ok(SbcOutcome::Whole {
        out: out.to_path_buf(),
        report,
    })
}

/// Merges SBC shard files (or folders of them) into `out`; or, given one reports folder
/// of `reproduce --shard` records, writes its index.md (then `out` must be that folder).
pub fn merge(inputs: &[PathBuf], out: &Path) -> Result<SbcOutcome> {
    if let [dir] = inputs {
        let reproduce_records = dir.is_dir()
            && !crate::output::files_named(dir, "index_shard_", "")
                .with_context(|| format!("reading {}", dir.display()))?
                .is_empty();
        if reproduce_records {
            anyhow::ensure!(
                out == dir.as_path(),
                "merging reproduce shards writes index.md into their reports folder: give --out {}",
                dir.display()
            );
            let s = crate::report::merge_reproduce_shards(dir)?;
            return Ok(SbcOutcome::Reproduce {
                index: s.index,
                studies: s.studies.len(),
                wall_time_s: s.wall_time_s,
            });
        }
    }
    let shards = crate::sbc::read_shards(inputs)?;
    let result = crate::sbc::merge_shards(shards).context("merging the shards")?;
    write_whole(out, result)
}

impl super::Outcome for SbcOutcome {}

impl fmt::Display for SbcOutcome {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SbcOutcome::Whole { out, report } => {
                write!(f, "{report}")?;
                writeln!(f, "wrote {}", out.display())
            }
            SbcOutcome::Shard {
                path,
                done,
                of,
                wall_time_s,
            } => writeln!(
                f,
                "wrote {}: {done} of {of} replications in {wall_time_s:.0} s",
                path.display()
            ),
            SbcOutcome::Reproduce {
                index,
                studies,
                wall_time_s,
            } => writeln!(
                f,
                "wrote {} ({studies} studies, {wall_time_s:.1} s in all shards)",
                index.display()
            ),
        }
    }
}
