//! `beadfit bench`: the forward-model suite and the posterior benchmarks.

use std::path::PathBuf;

use anyhow::{Context, Result};

/// What `bench` is asked for.
#[derive(Debug, Clone)]
pub struct BenchRequest {
    /// The setups folder of the forward-model cases.
    pub setups: PathBuf,
    /// The study of the log-density case (and the first posterior case).
    pub study: PathBuf,
    /// Runs per case (the median is reported).
    pub runs: usize,
    /// Only the log-density case and the quick forward cases.
    pub quick: bool,
    /// One JSON document at the end instead of the table.
    pub json: bool,
    /// The posterior benchmarks too.
    pub posterior: bool,
    /// The per-recording study of the second posterior case (`none`: leave it out).
    pub protocol_study: PathBuf,
}

/// Runs the benchmarks; every line of the output (the table as cases finish, or the JSON
/// document at the end) goes to `line`.
pub fn run(r: &BenchRequest, line: &mut dyn FnMut(String)) -> Result<()> {
    let select = crate::bench::SuiteSelection {
        methods: !r.quick,
        scaling: !r.quick,
        log_density: true,
    };
    if !r.json {
        line(format!(
            "{:<34} {:>5}  {:>11}  {:>8}  {:>11}  {:>10}  method",
            "case", "beads", "ms/run", "rhs", "arrival err", "peak err"
        ));
    }
    let opt =
        |x: Option<f64>, scale: f64| x.map_or("-".to_string(), |v| format!("{:.2e}", v * scale));
    let cases = crate::bench::suite(&r.setups, &r.study, r.runs, select, &mut |c| {
        if !r.json {
            line(format!(
                "{:<34} {:>5}  {:>11.4}  {:>8}  {:>9} ns  {:>10}  {}",
                c.name,
                c.beads,
                c.median_s_per_run * 1e3,
                c.rhs_evaluations.map_or("-".to_string(), |e| e.to_string()),
                opt(c.arrival_error_s, 1e9),
                opt(c.peak_force_rel_error, 1.0),
                c.method
            ));
        }
    })
    .context("benchmark")?;
    if !r.json {
        if let Some(ld) = cases.iter().find(|c| c.name.ends_with("/log_density")) {
            line(format!(
                "{}: {:.0} log-density evaluations/s (single thread)",
                ld.name,
                1.0 / ld.median_s_per_run
            ));
        }
    }
    let mut post = Vec::new();
    if r.posterior {
        let mut runs = vec![(
            r.study.clone(),
            Some((
                crate::bench::POSTERIOR_WARMUP,
                crate::bench::POSTERIOR_STEPS,
            )),
        )];
        if r.protocol_study.as_os_str() != "none" {
            runs.push((r.protocol_study.clone(), None));
        }
        for (path, length) in runs {
            let p = crate::bench::posterior_case(&path, length)
                .with_context(|| format!("posterior benchmark of {}", path.display()))?;
            if !r.json {
                line(format!(
                    "{}: {} threads, {} + {} iterations{}, {} evaluations ({:.0}/s): fit {:.1} s, \
                     total {:.1} s; min bulk ESS {:.0} ({}), {:.1} ESS/s, max R-hat {:.4}",
                    p.name,
                    p.threads,
                    p.warmup,
                    p.steps,
                    match p.target_met {
                        Some(true) => " (stopped at its target)",
                        Some(false) => " (its target NOT met)",
                        None => "",
                    },
                    p.evaluations,
                    p.evaluations_per_s,
                    p.fit_s,
                    p.wall_s,
                    p.min_ess_bulk,
                    p.min_ess_parameter,
                    p.ess_bulk_per_s,
                    p.max_rhat
                ));
            }
            post.push(p);
        }
    }
    if r.json {
        let mut out = serde_json::json!({ "cases": cases });
        if !post.is_empty() {
            out["posterior"] = serde_json::to_value(&post)?;
        }
        line(serde_json::to_string_pretty(&out)?);
    }
    Ok(())
}
