//! `beadfit sample STUDY --out DIR`: the study's posterior by the ensemble sampler.

use std::fmt;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::calibrate::study::Study;
use crate::posterior::PosteriorReport;

/// A posterior run and where it was written.
#[derive(Debug)]
pub struct Sampled {
    /// The output folder.
    pub out: PathBuf,
    /// The study's warning about its recordings, if any.
    pub recordings_warning: Option<String>,
    /// The run.
    pub report: PosteriorReport,
}

/// Loads the study and samples its posterior into `out` (continuing a checkpoint there
/// with `resume`); the sampler's progress goes to `progress`.
pub fn run(
    study: &Path,
    out: &Path,
    resume: bool,
    progress: &mut dyn FnMut(&crate::sample::Progress) -> std::ops::ControlFlow<()>,
) -> Result<Sampled> {
    let study = Study::from_path(study)?;
    let report = crate::posterior::run_sample(&study, out, resume, progress)
        .with_context(|| format!("sampling {}", study.path.display()))?;
    Ok(Sampled {
        out: out.to_path_buf(),
        recordings_warning: study.recordings_warning(),
        report,
    })
}

impl super::Outcome for Sampled {
    fn warnings(&self) -> Vec<String> {
        let mut w: Vec<String> = self.recordings_warning.iter().cloned().collect();
        w.extend(self.report.warnings.iter().cloned());
        if let Some(c) = &self.report.stop_check {
            if !c.met {
                w.push(format!(
                    "the stop target was not met in the maximum {} stored steps (min bulk \
                     ESS {:.0}, max R-hat {:.4}, {:.0} autocorrelation times); raise [sample] steps",
                    c.stored_steps,
                    c.min_ess_bulk,
                    c.max_rhat,
                    c.stored_steps as f64 / c.max_tau
                ));
            }
        }
        w
    }
}

impl fmt::Display for Sampled {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let report = &self.report;
        writeln!(f, "wrote {}", self.out.display())?;
        writeln!(
            f,
            "{:<44} {:>13} {:>12} {:>13} {:>13} {:>7} {:>8}",
            "name", "mean", "sd", "q5", "q95", "rhat", "ess_bulk"
        )?;
        for r in report
            .summary
            .iter()
            .filter(|r| !r.name.starts_with("predicted.") && !r.name.starts_with("log_lik."))
        {
            writeln!(
                f,
                "{:<44} {:>13.6e} {:>12.4e} {:>13.6e} {:>13.6e} {:>7.4} {:>8.0}",
                r.name, r.mean, r.sd, r.q5, r.q95, r.rhat, r.ess_bulk
            )?;
        }
        for r in &report.restitution_at_speed {
            writeln!(
                f,
                "restitution at {:.3} m/s, contacts {}: e = {:.4} sd {:.4} (95% HDI [{:.4}, {:.4}])",
                r.speed,
                super::contact_list(&r.contacts),
                r.mean,
                r.sd,
                r.hdi95[0],
                r.hdi95[1]
            )?;
        }
        writeln!(
            f,
            "{} evaluations ({} failed simulations rejected), {:.1} s{}, min bulk ESS/s {:.2}",
            report.evaluations,
            report.rejected_failures,
            report.wall_time_s,
            if report.loo_refit_time_s > 0.0 {
                format!(
                    " ({:.1} s of it the exact leave-one-out refits, [sample] loo_refit)",
                    report.loo_refit_time_s
                )
            } else {
                String::new()
            },
            report.min_ess_bulk_per_s
        )?;
        if let Some(l) = &report.loo {
            writeln!(
                f,
                "leave one recording out (PSIS-LOO, {} recordings): elpd_loo {:.2} ± {:.2}, \
                 p_loo {:.2}; Pareto k above {:.2}: {}",
                l.recordings.len(),
                l.loo.elpd,
                l.loo.se,
                l.loo.p_loo,
                l.loo.good_k,
                if l.high_k.is_empty() {
                    "none".to_string()
                } else {
                    l.high_k.join(", ")
                }
            )?;
            if !l.refit.is_empty() {
                writeln!(
                    f,
                    "  refitted exactly without them (Pareto k too high for importance sampling): {}",
                    l.refit.join(", ")
                )?;
            }
        }
        if let Some(c) = &report.ppc {
            writeln!(f, "{}", c.summary_line())?;
        }
        if let Some(c) = &report.stop_check {
            if c.met {
                writeln!(
                    f,
                    "stopped at {} stored steps: target met (min bulk ESS {:.0}, max R-hat {:.4}, \
                     {:.0} autocorrelation times)",
                    c.stored_steps,
                    c.min_ess_bulk,
                    c.max_rhat,
                    c.stored_steps as f64 / c.max_tau
                )?;
            }
        }
        Ok(())
    }
}
