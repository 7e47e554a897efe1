//! `beadfit design DESIGN.toml --out DIR`: which recordings to make.

use std::fmt;
use std::path::{Path, PathBuf};

use anyhow::Result;

use crate::planning::{run_design, Design, DesignResult, PlanReport};

/// A design's result and where it was written.
#[derive(Debug)]
pub struct Designed {
    /// The output folder.
    pub out: PathBuf,
    /// The plans found and compared.
    pub result: DesignResult,
}

/// Reads the design file, searches its plans and writes the folder `out`.
pub fn run(path: &Path, out: &Path) -> Result<Designed> {
    let design = Design::from_path(path)?;
    let result = run_design(&design, out)?;
    Ok(Designed {
        out: out.to_path_buf(),
        result,
    })
}

fn plan_line(p: &PlanReport) -> String {
    let sds: Vec<String> = p
        .parameters
        .iter()
        .map(|q| {
            format!(
                "{} sd {:.4e} ({:.3} %)",
                q.target,
                q.expected_sd,
                100.0 * q.expected_sd / q.nominal.abs()
            )
        })
        .collect();
    format!(
        "{}: {} strikes at {} speed(s): {}",
        p.label,
        p.strikes,
        p.speeds_used,
        sds.join(", ")
    )
}

impl super::Outcome for Designed {
    fn warnings(&self) -> Vec<String> {
        let r = &self.result;
        let mut w = Vec::new();
        for p in [&r.chosen, &r.unconstrained, &r.every_interface] {
            if p.min_ess < crate::planning::MIN_ESS {
                w.push(format!(
                    "{}: a simulated experiment's importance sample has an effective size of {:.0}",
                    p.label, p.min_ess
                ));
            }
        }
        for (name, why) in &r.candidates_left_out {
            w.push(format!("candidate {name} left out: {why}"));
        }
        w
    }
}

impl fmt::Display for Designed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let r = &self.result;
        for p in [&r.chosen, &r.unconstrained, &r.every_interface] {
            writeln!(f, "{}", plan_line(p))?;
        }
        if let Some(p) = &r.evaluated {
            writeln!(f, "{}", plan_line(p))?;
        }
        writeln!(f, "wrote {}", self.out.display())
    }
}
