//! report.md and the figures of `beadfit design` (display units here only).

use super::{DesignError, DesignResult, PlanReport};
use crate::figure::{self, Axis, Dash, LineSeries, LineStyle, Unit};
use beadfit_core::output::{write_file_atomic, AtomicDir};

/// A file-name stem for a target (`material.ptfe.youngs_modulus` ->
/// `material_ptfe_youngs_modulus`).
fn stem(target: &str) -> String {
    target
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect()
}

/// The display unit of a target's values.
fn unit(target: &str) -> Unit {
    if target.ends_with("youngs_modulus") {
        Unit::Megapascal
    } else {
        Unit::None
    }
}

/// A value in a target's display unit, with the unit.
fn show(target: &str, v: f64) -> String {
    let u = unit(target);
    let sym = u.symbol().to_string();
    let d = u.to_display(v);
    if sym.is_empty() {
        format!("{d:.4e}")
    } else {
        format!("{d:.4} {sym}")
    }
}

/// `1-46, 48` for a list of contacts.
fn ranges(v: &[usize]) -> String {
    let mut out: Vec<String> = Vec::new();
    let mut i = 0;
    while i < v.len() {
        let mut j = i;
        while j + 1 < v.len() && v[j + 1] == v[j] + 1 {
            j += 1;
        }
        out.push(if j > i {
            format!("{}-{}", v[i], v[j])
        } else {
            v[i].to_string()
        });
        i = j + 1;
    }
    out.join(", ")
}

fn styled(label: &str, x: Vec<f64>, y: Vec<f64>, dash: Dash, markers: bool) -> LineSeries {
    LineSeries::new(label, x, y).with_style(LineStyle {
        dash,
        markers,
        ..LineStyle::default()
    })
}

fn plan_rows(md: &mut String, result: &DesignResult, plans: &[&PlanReport]) {
    md.push_str("| plan | strikes | speeds |");
    for t in &result.targets {
        md.push_str(&format!(
            " {t}: expected sd (relative) | scatter of the means |"
        ));
    }
    md.push_str(" e: expected sd |\n|---|---|---|");
    for _ in &result.targets {
        md.push_str("---|---|");
    }
    md.push_str("---|\n");
    for p in plans {
        md.push_str(&format!(
            "| {} | {} | {} |",
            p.label, p.strikes, p.speeds_used
        ));
        for q in &p.parameters {
            md.push_str(&format!(
                " {} ({:.3} %) | {} |",
                show(&q.target, q.expected_sd),
                100.0 * q.expected_sd / q.nominal.abs(),
                show(&q.target, q.scatter)
            ));
        }
        let e: Vec<String> = p
            .restitution
            .iter()
            .map(|r| {
                format!(
                    "{:.5} ± {:.5} (contacts {})",
                    r.e,
                    r.expected_sd,
                    ranges(&r.contacts)
                )
            })
            .collect();
        md.push_str(&format!(" {} |\n", e.join("; ")));
    }
}

/// Writes report.md and the figures into `dir`.
///
/// # Errors
/// A figure or the file could not be written.
pub fn write_report(dir: &AtomicDir, result: &DesignResult) -> Result<(), DesignError> {
    let mut md = format!(
        "# Experiment design: {}\n\nbeadfit {}. The expected posterior sds are averages over {} simulated experiments of each plan (the linearized model at {} draws from the design prior, every phase window exact); the scatter is that of the simulated posterior means about the truth. The plan was chosen for `{}`{}.\n\n",
        result.name,
        result.beadfit_version,
        result.chosen.experiments,
        result.draws,
        result.criterion,
        if result.draws_failed > 0 {
            format!(" ({} design draws the model could not simulate were left out)", result.draws_failed)
        } else {
            String::new()
        }
    );
    let min_ess = [
        &result.chosen,
        &result.unconstrained,
        &result.every_interface,
    ]
    .iter()
    .map(|p| p.min_ess)
    .fold(f64::INFINITY, f64::min);
    if min_ess < super::MIN_ESS {
        md.push_str(&format!(
            "**Warning:** a simulated experiment's importance sample had an effective size of only {min_ess:.0}; its posterior sd is uncertain.\n\n"
        ));
    }
    md.push_str("## Plans\n\n");
    let mut plans = vec![
        &result.chosen,
        &result.unconstrained,
        &result.every_interface,
    ];
    if let Some(p) = &result.evaluated {
        plans.push(p);
    }
    plan_rows(&mut md, result, &plans);
    let c = &result.constraints;
    md.push_str(&format!(
        "\nThe chosen plan keeps the constraints that let it show the model wrong: at least {} speeds with {} recordings each, and a recording in each of {} stretches of the chain (at most {} strikes of one candidate). The unconstrained optimum is the same search without them: under the scale-free physics it crowds the budget where the information is largest, which cannot reveal a rate-dependent bead or a misfit along the chain.\n\n",
        c.min_speeds, c.per_speed, c.sections, c.max_repeats
    ));
    md.push_str(
        "## The recommended plan\n\n| interface | nominal speed (m/s) | strikes |\n|---|---|---|\n",
    );
    for r in &result.chosen.recordings {
        md.push_str(&format!(
            "| {} | {:.3} | {} |\n",
            r.interface, r.speed, r.strikes
        ));
    }
    md.push_str("\nplan.csv lists it strike by strike (`beadfit synth --plan plan.csv` makes a virtual experiment of it).\n\n");
    if !result.candidates_left_out.is_empty() {
        md.push_str("Candidates the pilot could not observe, left out:\n\n");
        for (name, why) in &result.candidates_left_out {
            md.push_str(&format!("- {name}: {why}\n"));
        }
        md.push('\n');
    }
    if !result.unstable_observations.is_empty() {
        md.push_str(&format!(
            "{} observations of the pilot were left out as unstable under the noise (the noise decides which pulse or peak they measure; `observe` leaves them out of real data the same way):\n\n",
            result.unstable_observations.len()
        ));
        for (name, kind, index) in &result.unstable_observations {
            md.push_str(&format!("- {name}: {kind} {index}\n"));
        }
        md.push('\n');
    }
    md.push_str("## Figures\n\n");
    let strikes: Vec<f64> = result.curve.iter().map(|p| p.strikes as f64).collect();
    for (j, t) in result.targets.iter().enumerate() {
        let name = format!("sd_vs_strikes_{}.svg", stem(t));
        let chosen: Vec<f64> = result.curve.iter().map(|p| p.chosen[j]).collect();
        let every: Vec<f64> = result
            .curve
            .iter()
            .map(|p| p.every_interface.as_ref().map_or(f64::NAN, |v| v[j]))
            .collect();
        let q = |k: usize| -> Vec<f64> { result.curve.iter().map(|p| p.random[j][k]).collect() };
        figure::lines(
            &dir.path(&name),
            &format!("Expected posterior sd of {t}"),
            &Axis::new("Strikes", Unit::None),
            &Axis::new(format!("sd of {t}"), unit(t)).log(),
            &[
                styled("chosen plan", strikes.clone(), chosen, Dash::Solid, true),
                styled(
                    "interfaces spread, nominal speed",
                    strikes.clone(),
                    every,
                    Dash::Dashed,
                    true,
                ),
                styled(
                    "random plans: median",
                    strikes.clone(),
                    q(0),
                    Dash::Dotted,
                    false,
                ),
                styled(
                    "random plans: 10 %",
                    strikes.clone(),
                    q(1),
                    Dash::Dotted,
                    false,
                ),
                styled(
                    "random plans: 90 %",
                    strikes.clone(),
                    q(2),
                    Dash::Dotted,
                    false,
                ),
            ],
        )?;
        md.push_str(&format!("![sd of {t} against strikes]({name})\n\n"));
        let along = format!("information_along_chain_{}.svg", stem(t));
        let mut speeds: Vec<f64> = result.candidates.iter().map(|c| c.speed).collect();
        speeds.sort_by(f64::total_cmp);
        speeds.dedup();
        let series: Vec<LineSeries> = speeds
            .iter()
            .map(|&v| {
                let (x, y): (Vec<f64>, Vec<f64>) = result
                    .candidates
                    .iter()
                    .filter(|c| c.speed == v)
                    .map(|c| (c.interface as f64, 100.0 * c.variance_reduction[j]))
                    .unzip();
                styled(&format!("{v:.3} m/s"), x, y, Dash::Solid, true)
            })
            .collect();
        figure::lines(
            &dir.path(&along),
            &format!("One more recording: variance of {t} removed"),
            &Axis::new("Interface", Unit::None),
            &Axis::new("Variance removed (%)", Unit::None),
            &series,
        )?;
        md.push_str(&format!(
            "![information along the chain about {t}]({along})\n\nThe share of {t}'s expected variance (Gaussian approximation) that one more recording of each interface would remove from the chosen plan, per speed.\n\n"
        ));
    }
    write_file_atomic(&dir.path("report.md"), md.as_bytes())?;
    Ok(())
}
