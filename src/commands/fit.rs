//! `beadfit fit STUDY --out DIR`: the bounded least-squares fit of a study.

use std::fmt;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::calibrate::fit::FitReport;
use crate::calibrate::study::Study;

/// A fit and where it was written.
#[derive(Debug)]
pub struct Fitted {
    /// The output folder.
    pub out: PathBuf,
    /// The study's warning about its recordings, if any.
    pub recordings_warning: Option<String>,
    /// The correlations' companion file the study read, and its pair count.
    pub correlations: Option<(PathBuf, usize)>,
    /// The fit.
    pub report: FitReport,
}

/// Loads the study, fits it and writes the folder `out`.
pub fn run(study: &Path, out: &Path) -> Result<Fitted> {
    let study = Study::from_path(study)?;
    let report = crate::calibrate::fit::run_fit(&study)
        .with_context(|| format!("fitting {}", study.path.display()))?;
    crate::calibrate::fit::write_fit_dir(out, &report)
        .with_context(|| format!("writing {}", out.display()))?;
    Ok(Fitted {
        out: out.to_path_buf(),
        recordings_warning: study.recordings_warning(),
        correlations: study
            .correlations_file
            .clone()
            .map(|c| (c, study.observations.correlations().len())),
        report,
    })
}

impl super::Outcome for Fitted {
    fn warnings(&self) -> Vec<String> {
        let mut w: Vec<String> = self.recordings_warning.iter().cloned().collect();
        w.extend(self.report.warnings());
        w
    }
}

impl fmt::Display for Fitted {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some((c, pairs)) = &self.correlations {
            writeln!(
                f,
                "correlations: {} ({pairs} correlated pairs)",
                c.display()
            )?;
        }
        writeln!(f, "wrote {}", self.out.display())?;
        write!(f, "{}", Summary(&self.report))
    }
}

/// A fit's estimates, restitution coefficients, systematics and chi-square, as `beadfit
/// fit` prints them.
pub struct Summary<'a>(pub &'a FitReport);

impl fmt::Display for Summary<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let report = self.0;
        for p in &report.parameters {
            writeln!(
                f,
                "{:<40} {:>14.6e}  sd {:>11.4e}  95% [{:.6e}, {:.6e}]{}",
                p.target,
                p.estimate,
                p.sd,
                p.ci95[0],
                p.ci95[1],
                p.bound
                    .map(|b| format!("  AT {b} BOUND"))
                    .unwrap_or_default()
            )?;
        }
        for r in &report.restitution {
            writeln!(
                f,
                "restitution for {}: e = {:.4} (95% [{:.4}, {:.4}])",
                r.target, r.e, r.ci95[0], r.ci95[1]
            )?;
        }
        for r in &report.restitution_at_speed {
            writeln!(
                f,
                "restitution at {:.3} m/s, contacts {}: e = {:.4} (95% [{:.4}, {:.4}])",
                r.speed,
                super::contact_list(&r.contacts),
                r.e,
                r.ci95[0],
                r.ci95[1]
            )?;
        }
        for s in &report.systematics {
            let each: Vec<String> = s
                .each
                .iter()
                .map(|(t, share)| format!("{t} {:.0} %", 100.0 * share))
                .collect();
            writeln!(
                f,
                "systematics carry {:.0} % of the variance of {} ({}): without them its interval would be {:.2} as wide",
                100.0 * s.share,
                s.target,
                each.join(", "),
                (1.0 - s.share).max(0.0).sqrt()
            )?;
        }
        writeln!(
            f,
            "chi-square {:.3} for {:.1} dof (reduced {:.3}, p = {:.3}{}); {} forward runs ({} failed); status {}",
            report.chi_square,
            report.dof,
            report.reduced_chi_square,
            report.chi_square_p_value,
            if report.misfit() {
                ": the model does not fit the data"
            } else {
                ""
            },
            report.forward_evaluations,
            report.failed_evaluations,
            report.status
        )
    }
}
