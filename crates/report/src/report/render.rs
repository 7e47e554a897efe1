//! report.md and its figures, rendered from saved results.

use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::figure::{
    self, Axis, Band, BandFigure, Curve, LineSeries, LineStyle, Observations as FigPoints, Rgb,
    Unit, WaterfallTrace,
};
use beadfit_core::dataset::{read_observations, read_traces, Traces};
use beadfit_core::observe::{nesterenko_speed, wave_speed, ContactObservation};
use beadfit_core::output::write_file_atomic;
use beadfit_measure::smooth::SavitzkyGolay;
use beadfit_model::chain::Chain;
use beadfit_model::forward::{ForwardModel, Sampling};
use beadfit_model::setup::Setup;
use beadfit_model::simulate::{simulate, SimulationSettings, Trajectory};

use super::paper::{published_rows, PublishedRow};
use super::results::StudyResults;
use super::ReportError;

/// Saved description of a sweep study's run (`study.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SweepMeta {
    /// Study name.
    pub study: String,
    /// Study file.
    pub study_file: PathBuf,
    /// The paper's numbers.
    pub published: Option<PathBuf>,
    /// Shortened run.
    pub quick: bool,
    /// Wall time, s.
    pub wall_time_s: f64,
}

fn fmt(x: f64) -> String {
    if !x.is_finite() {
        return "–".into();
    }
    let a = x.abs();
    if a != 0.0 && !(1e-3..1e5).contains(&a) {
        format!("{x:.4e}")
    } else {
        format!("{:.5}", x)
            .trim_end_matches('0')
            .trim_end_matches('.')
            .to_string()
    }
}

/// Display unit of a parameter or derived quantity, by its name.
fn unit_of(name: &str) -> Unit {
    if name.ends_with("youngs_modulus") {
        Unit::Megapascal
    } else if name.ends_with("velocity") {
        Unit::MetrePerSecond
    } else if name.ends_with("radius") {
        Unit::Millimetre
    } else {
        Unit::None
    }
}

fn short(name: &str) -> String {
    // `noise_scale.arrival_time_s` -> `noise: arrival time` (short enough for an axis title).
    if let Some(kind) = name.strip_prefix("noise_scale.") {
        let words = ["_m_s", "_s", "_n", "_m"]
            .iter()
            .find_map(|u| kind.strip_suffix(u))
            .unwrap_or(kind);
        return format!("noise: {}", words.replace('_', " "));
    }
    name.replace("material.", "")
        .replace("damping.", "")
        .replace("restitution.", "e ")
        .replace(".youngs_modulus", " E")
        .replace(".alpha", " alpha")
}

/// One line for the index: the posterior of every target.
pub fn headline(r: &StudyResults) -> String {
    let mut parts = Vec::new();
    for t in &r.targets {
        if let Some(row) = r.row(t) {
            let u = unit_of(t);
            parts.push(format!(
                "{} = {} [{}, {}] {}",
                short(t),
                fmt(u.to_display(row.q50)),
                fmt(u.to_display(row.q5)),
                fmt(u.to_display(row.q95)),
                u.symbol()
            ));
        }
    }
    let rhat = r
        .summary
        .iter()
        .filter(|s| r.sampled.contains(&s.name))
        .map(|s| s.rhat)
        .fold(f64::NAN, f64::max);
    format!("{}; max R-hat {:.3}", parts.join(", "), rhat).replace("  ", " ")
}

/// Everything the figures and the paper table need, computed once.
struct Context {
    setup: Setup,
    nominal: Chain,
    model_chain: Chain,
    traces: Option<Traces>,
    model: Option<Trajectory>,
    impurity: Option<usize>,
    published: Vec<PublishedRow>,
}

/// The first bead (1-based) whose material differs from the chain's, if any.
fn impurity_bead(setup: &Setup) -> Option<usize> {
    let chain = &setup.spec().chain;
    chain
        .beads_override
        .iter()
        .find(|b| b.material.as_ref().is_some_and(|m| *m != chain.material))
        .map(|b| b.index)
}

fn context(r: &StudyResults) -> Result<Context, ReportError> {
    let setup = Setup::from_path(&r.setup_file)?;
    let n = setup.n_beads();
    let nominal = Chain::from_setup(&setup)?;
    let observations = read_observations(&r.observations_file, n)?;
    let forward = ForwardModel::new(
        setup.clone(),
        r.targets.clone(),
        &observations,
        Sampling::default(),
    )
    .map_err(|e| ReportError::Read {
        path: r.setup_file.clone(),
        message: e.to_string(),
    })?;
    let model_setup = forward
        .setup_at(&r.posterior_median)
        .map_err(|e| ReportError::Read {
            path: r.setup_file.clone(),
            message: e.to_string(),
        })?;
    let model_chain = Chain::from_setup(&model_setup)?;
    let traces = r
        .traces_file
        .as_ref()
        .map(|p| read_traces(p, n))
        .transpose()?;
    let model = match &traces {
        Some(t) if t.len() > 2 => {
            let dt = t.time_s()[1] - t.time_s()[0];
            let settings = SimulationSettings {
                duration: dt * (t.len() - 1) as f64,
                output_interval: dt,
                ..model_setup.spec().simulation
            };
            Some(simulate(&model_chain, &settings)?)
        }
        _ => None,
    };
    let published = match &r.published_file {
        Some(p) => published_rows(p)?,
        None => Vec::new(),
    };
    Ok(Context {
        impurity: impurity_bead(&setup),
        setup,
        nominal,
        model_chain,
        traces,
        model,
        published,
    })
}

impl Context {
    /// Measured displacement of bead `b` (1-based), with NaN for missing samples.
    fn measured_u(&self, b: usize) -> Option<Vec<f64>> {
        let t = self.traces.as_ref()?;
        t.beads()
            .iter()
            .find(|(x, _)| *x == b)
            .map(|(_, c)| c.iter().map(|v| v.unwrap_or(f64::NAN)).collect())
    }

    fn dt(&self) -> f64 {
        self.traces
            .as_ref()
            .map_or(f64::NAN, |t| t.time_s()[1] - t.time_s()[0])
    }

    fn time(&self) -> Vec<f64> {
        self.traces
            .as_ref()
            .map(|t| t.time_s().to_vec())
            .unwrap_or_default()
    }

    fn model_u(&self, b: usize, len: usize) -> Option<Vec<f64>> {
        let m = self.model.as_ref()?;
        let mut v = m.column(&m.displacement, b - 1);
        v.resize(len, f64::NAN);
        Some(v)
    }

    fn model_v(&self, b: usize, len: usize) -> Option<Vec<f64>> {
        let m = self.model.as_ref()?;
        let mut v = m.column(&m.velocity, b - 1);
        v.resize(len, f64::NAN);
        Some(v)
    }

    /// Measured velocity of bead `b` (Savitzky-Golay derivative of the leading run).
    fn measured_v(&self, b: usize) -> Option<Vec<f64>> {
        let u = self.measured_u(b)?;
        let run: Vec<f64> = u.iter().copied().take_while(|x| x.is_finite()).collect();
        let mut v = SavitzkyGolay::default().apply(&run, self.dt(), 1).ok()?;
        v.resize(u.len(), f64::NAN);
        Some(v)
    }

    /// Measured force of contact `k` (1-based): `A_nom [u_k - u_(k+1)]_+^(3/2)`.
    fn measured_f(&self, k: usize) -> Option<Vec<f64>> {
        let n = self.nominal.len();
        let a = self.measured_u(k)?;
        let b = if k < n {
            self.measured_u(k + 1)?
        } else {
            vec![0.0; a.len()]
        };
        let h = self.nominal.hertz[k - 1];
        Some(
            a.iter()
                .zip(&b)
                .map(|(x, y)| {
                    let d = (x - y).max(0.0);
                    h * d * d.sqrt()
                })
                .collect(),
        )
    }

    /// Model force of contact `k` as the camera would report it (`A_nom / A` times the
    /// elastic force, see [`ForwardModel::observables_of`]).
    fn model_f(&self, k: usize, len: usize) -> Option<Vec<f64>> {
        let m = self.model.as_ref()?;
        let ratio = self.nominal.hertz[k - 1] / self.model_chain.hertz[k - 1];
        let mut v: Vec<f64> = m
            .column(&m.elastic_force, k - 1)
            .iter()
            .map(|f| f * ratio)
            .collect();
        v.resize(len, f64::NAN);
        Some(v)
    }

    /// Localized energy of the impurity at bead `i` (1-based): kinetic energy of beads
    /// `i-1..=i+1` plus Hertz energy of contacts `i-2..=i+1` ([`crate::sweep`]).
    fn localized_energy(&self, i: usize) -> Option<Vec<f64>> {
        let m = self.model.as_ref()?;
        let c = &self.model_chain;
        let n = c.len();
        if i < 3 || i + 1 > n {
            return None;
        }
        let beads: Vec<usize> = (i - 2..=i).collect();
        let contacts: Vec<usize> = (i - 3..=i).collect();
        Some(
            (0..m.len())
                .map(|j| {
                    crate::sweep::localized_energy_of(
                        c,
                        &m.displacement[j * n..(j + 1) * n],
                        &m.velocity[j * n..(j + 1) * n],
                        &beads,
                        &contacts,
                    )
                })
                .collect(),
        )
    }
}

fn peak_of(v: &[f64]) -> Option<(usize, f64)> {
    v.iter()
        .copied()
        .enumerate()
        .filter(|x| x.1.is_finite())
        .max_by(|a, b| a.1.total_cmp(&b.1))
}

/// A figure written and its caption, for report.md.
struct Fig {
    file: String,
    caption: String,
}

/// One recording's strike speed: its posterior summary and its truth, if known.
struct StrikeSpeed<'a> {
    row: &'a beadfit_infer::sample::SummaryRow,
    truth: Option<f64>,
}

impl StrikeSpeed<'_> {
    fn covered(&self) -> Option<bool> {
        self.truth.map(|t| t >= self.row.q5 && t <= self.row.q95)
    }
}

/// Every recording's speed of a `per_recording` study, in the observations' order
/// (None for a same-strike study, or if a recording has no posterior summary).
fn strike_speeds(r: &StudyResults) -> Option<Vec<StrikeSpeed<'_>>> {
    if r.recordings.is_empty() {
        return None;
    }
    r.recordings
        .iter()
        .map(|rec| {
            r.row(&format!("recording.{}.striker_velocity", rec.name))
                .map(|row| StrikeSpeed {
                    row,
                    truth: rec.striker_velocity,
                })
        })
        .collect()
}

/// The posterior predictive checks (`beadfit_infer::ppc`): one row per kind and for all
/// the data, the recordings and observations flagged.
fn checks_section(md: &mut String, r: &StudyResults) {
    let Some(c) = &r.checks else { return };
    md.push_str("## Posterior predictive checks\n\n");
    let _ = writeln!(
        md,
        "Does the fitted model reproduce the data within the likelihood's noise? For each \
         group, the discrepancy is the posterior mean of the whitened residuals' sum of \
         squares (a correct model's replicate has mean = observations) and p its \
         posterior predictive p-value, exact per draw ({} draws); a group is flagged below \
         {} divided by the number of tests ({}).\n",
        c.draws,
        c.level,
        c.kinds.len() + 1
    );
    md.push_str("| group | observations | discrepancy | p | flagged |\n|---|---|---|---|---|\n");
    for g in c.kinds.iter().chain(std::iter::once(&c.all)) {
        let _ = writeln!(
            md,
            "| {} | {} | {:.1} | {:.3} | {} |",
            g.name,
            g.observations,
            g.discrepancy,
            g.p_value,
            if g.flagged { "**misfit**" } else { "no" }
        );
    }
    let recordings: Vec<String> = c
        .recordings
        .iter()
        .filter(|g| g.flagged)
        .map(|g| format!("{} (p = {:.2e})", g.name, g.p_value))
        .collect();
    let observations: Vec<String> = r
        .predictive
        .iter()
        .filter(|p| p.flagged)
        .map(|p| {
            let at = if p.recording.is_empty() {
                String::new()
            } else {
                format!("{} ", p.recording)
            };
            format!("{at}{} {} (p = {:.2e})", p.kind, p.index, p.p_value)
        })
        .collect();
    let _ = writeln!(
        md,
        "\n{}.{} Observations outside their 99 % predictive interval: {} of {} ({:.1} \
         expected by chance){}.\n",
        if c.misfit {
            "**The model does not reproduce these data**"
        } else {
            "No misfit flagged"
        },
        if c.recordings.is_empty() {
            String::new()
        } else {
            format!(
                " Recordings flagged (each below {:.1e}): {}.",
                c.level / c.recordings.len() as f64,
                if recordings.is_empty() {
                    "none".to_string()
                } else {
                    recordings.join(", ")
                }
            )
        },
        c.flagged_observations,
        r.predictive.len(),
        c.expected_flagged,
        if observations.is_empty() {
            String::new()
        } else {
            format!(": {}", observations.join(", "))
        }
    );
}

fn figures(dir: &Path, r: &StudyResults, ctx: &Context) -> Result<Vec<Fig>, ReportError> {
    let fdir = dir.join("figures");
    std::fs::create_dir_all(&fdir).map_err(|source| beadfit_core::output::OutputError::Io {
        path: fdir.clone(),
        source,
    })?;
    let mut out = Vec::new();
    trace_figures(dir, ctx, &mut out)?;
    observation_figures(dir, r, &mut out)?;
    impurity_figures(dir, ctx, &mut out)?;
    sampler_figures(dir, r, &mut out)?;
    strike_speed_figure(dir, r, &mut out)?;
    Ok(out)
}

/// The measured and modelled traces of every filmed bead (displacement, velocity, force).
fn trace_figures(dir: &Path, ctx: &Context, out: &mut Vec<Fig>) -> Result<(), ReportError> {
    let time_axis = Axis::new("Time", Unit::Millisecond);
    let n = ctx.nominal.len();
    let t = ctx.time();
    if ctx.traces.is_some() && ctx.model.is_some() {
        let even: Vec<usize> = (2..=n).step_by(2).collect();
        type Get<'a> = Box<dyn Fn(usize) -> (Option<Vec<f64>>, Option<Vec<f64>>) + 'a>;
        let kinds: [(&str, &str, Unit, Get); 3] = [
            (
                "displacement",
                "Displacement",
                Unit::Micrometre,
                Box::new(|b| (ctx.measured_u(b), ctx.model_u(b, t.len()))),
            ),
            (
                "velocity",
                "Velocity",
                Unit::MetrePerSecond,
                Box::new(|b| (ctx.measured_v(b), ctx.model_v(b, t.len()))),
            ),
            (
                "force",
                "Contact force",
                Unit::Newton,
                Box::new(|k| (ctx.measured_f(k), ctx.model_f(k, t.len()))),
            ),
        ];
        for (stem, label, unit, get) in kinds {
            let traces: Vec<WaterfallTrace> = even
                .iter()
                .map(|&b| {
                    let (measured, model) = get(b);
                    WaterfallTrace {
                        label: if stem == "force" {
                            format!("k = {b}")
                        } else {
                            format!("n = {b}")
                        },
                        x: t.clone(),
                        measured,
                        model,
                    }
                })
                .collect();
            let top = traces
                .iter()
                .flat_map(|w| w.model.iter().flatten().copied())
                .filter(|x| x.is_finite())
                .fold(0.0f64, |a, b| a.max(b.abs()));
            let file = format!("figures/waterfall_{stem}.svg");
            figure::waterfall(
                &dir.join(&file),
                &format!(
                    "{} at even {}: measured vs model",
                    label,
                    if stem == "force" { "contacts" } else { "beads" }
                ),
                &time_axis,
                &Axis::new(label, unit),
                &traces,
                0.35 * top.max(f64::MIN_POSITIVE),
            )?;
            out.push(Fig {
                file,
                caption: format!(
                    "{label} at every even {} (impact side on top), measured (solid blue; \
                     {}) and the model at the posterior median (dashed red){}. Cf. the \
                     paper's Figs. 5 and 7.",
                    if stem == "force" { "contact" } else { "bead" },
                    match stem {
                        "displacement" => "edge-extracted traces",
                        "velocity" => "Savitzky-Golay derivative of the traces",
                        _ => "Hertz force of the measured approach with the nominal A",
                    },
                    if stem == "force" {
                        ", both as the camera reports them: nominal A times approach^(3/2)"
                    } else {
                        ""
                    }
                ),
            });
        }
    }
    Ok(())
}

/// Every kind of observation with its posterior-predictive band and checks, and the residuals.
fn observation_figures(
    dir: &Path,
    r: &StudyResults,
    out: &mut Vec<Fig>,
) -> Result<(), ReportError> {
    // Every kind of observation with its posterior-predictive band and checks.
    for (kind, label, unit, paper) in [
        ("arrival_time_s", "Arrival time", Unit::Millisecond, "6a/8a"),
        ("peak_force_n", "Peak force", Unit::Newton, "6b/8b"),
        (
            "peak_displacement_m",
            "Peak displacement",
            Unit::Micrometre,
            "",
        ),
        (
            "time_to_peak_s",
            "Time to peak displacement",
            Unit::Millisecond,
            "",
        ),
    ] {
        let rows: Vec<_> = r.predictive.iter().filter(|p| p.kind == kind).collect();
        if rows.is_empty() {
            continue;
        }
        let (at, index_label) = if kind.starts_with("arrival") || kind.starts_with("peak_force") {
            ("each contact", "Contact k")
        } else {
            ("each bead", "Bead n")
        };
        let flagged = rows.iter().filter(|p| p.flagged).count();
        let check = r
            .checks
            .as_ref()
            .and_then(|c| c.kinds.iter().find(|k| k.name == kind))
            .map_or(String::new(), |k| {
                format!(
                    " Predictive check of the kind: discrepancy {:.1} on {} observations, \
                     p = {:.3}{}; {flagged} observations outside their 99 % predictive \
                     interval (two-sided p < 0.01).",
                    k.discrepancy,
                    k.observations,
                    k.p_value,
                    if k.flagged {
                        ", flagged as a misfit"
                    } else {
                        ""
                    }
                )
            });
        let cf = if paper.is_empty() {
            String::new()
        } else {
            format!(" Cf. the paper's Fig. {paper}.")
        };
        let x: Vec<f64> = rows.iter().map(|p| p.index as f64).collect();
        let data = BandFigure {
            observed: Some(FigPoints {
                label: "observed ± sigma".into(),
                x: x.clone(),
                y: rows.iter().map(|p| p.value).collect(),
                sigma: Some(rows.iter().map(|p| p.sigma).collect()),
            }),
            model: Some(Curve {
                label: "posterior median model".into(),
                x: x.clone(),
                y: rows.iter().map(|p| p.model_median).collect(),
            }),
            band: Some(Band {
                label: "90 % posterior predictive".into(),
                x: x.clone(),
                lower: rows.iter().map(|p| p.predictive_q5).collect(),
                upper: rows.iter().map(|p| p.predictive_q95).collect(),
            }),
            truth: rows.iter().all(|p| p.truth.is_some()).then(|| Curve {
                label: "noise-free truth".into(),
                x: x.clone(),
                y: rows.iter().map(|p| p.truth.unwrap_or(f64::NAN)).collect(),
            }),
        };
        let file = format!("figures/{kind}.svg");
        figure::points_with_band(
            &dir.join(&file),
            &format!("{label} against {}", index_label.to_lowercase()),
            &Axis::new(index_label, Unit::None),
            &Axis::new(label, unit),
            &data,
        )?;
        let inside = rows
            .iter()
            .filter(|p| p.value >= p.predictive_q5 && p.value <= p.predictive_q95)
            .count();
        out.push(Fig {
            file,
            caption: format!(
                "{label} at {at}: observations with ±sigma bars (blue), the \
                 posterior-median model (red) and its 90 % posterior predictive band \
                 (model plus noise of the sampled scale){}; {inside} of {} observations \
                 inside the band.{check}{cf}",
                if data.truth.is_some() {
                    ", and the noise-free truth of the virtual experiment (black dashed)"
                } else {
                    ""
                },
                rows.len()
            ),
        });
        // The same in units of sigma about the posterior-median model: on the straight
        // arrival line (or the smooth force decay) a misfit of a few sigma is invisible.
        let scaled =
            |v: f64, p: &&crate::report::results::PredictiveRow| (v - p.model_median) / p.sigma;
        let residuals = BandFigure {
            observed: Some(FigPoints {
                label: "(observed - model) / sigma, ± 1".into(),
                x: x.clone(),
                y: rows.iter().map(|p| scaled(p.value, p)).collect(),
                sigma: Some(vec![1.0; rows.len()]),
            }),
            model: Some(Curve {
                label: "posterior median model".into(),
                x: x.clone(),
                y: vec![0.0; rows.len()],
            }),
            band: Some(Band {
                label: "90 % posterior predictive".into(),
                x: x.clone(),
                lower: rows.iter().map(|p| scaled(p.predictive_q5, p)).collect(),
                upper: rows.iter().map(|p| scaled(p.predictive_q95, p)).collect(),
            }),
            truth: data.truth.as_ref().map(|t| Curve {
                label: "noise-free truth".into(),
                x: x.clone(),
                y: rows.iter().zip(&t.y).map(|(p, &v)| scaled(v, p)).collect(),
            }),
        };
        let file = format!("figures/{kind}_residuals.svg");
        figure::points_with_band(
            &dir.join(&file),
            &format!("{label} residuals against {}", index_label.to_lowercase()),
            &Axis::new(index_label, Unit::None),
            &Axis::new("(observed - model) / sigma", Unit::None),
            &residuals,
        )?;
        let rms = (rows.iter().map(|p| scaled(p.value, p).powi(2)).sum::<f64>()
            / rows.len() as f64)
            .sqrt();
        out.push(Fig {
            file,
            caption: format!(
                "{label} residuals: the previous figure about the posterior-median model, \
                 in units of each observation's sigma (rms {rms:.2}; 1 if the sigmas are \
                 right, the sampled noise scale if they are not){}.",
                if residuals.truth.is_some() {
                    "; black dashed: the noise-free truth, i.e. the model's error"
                } else {
                    ""
                }
            ),
        });
    }
    Ok(())
}

/// The impurity's neighbourhood (the paper's Figs. 9, 10).
fn impurity_figures(dir: &Path, ctx: &Context, out: &mut Vec<Fig>) -> Result<(), ReportError> {
    let time_axis = Axis::new("Time", Unit::Millisecond);
    let n = ctx.nominal.len();
    let t = ctx.time();
    // Impurity neighbourhood (Figs. 9, 10).
    if let (Some(i), Some(m)) = (ctx.impurity, ctx.model.as_ref()) {
        if i >= 3 && i < n {
            let mut series = Vec::new();
            for (k, b) in (i - 1..=i + 1).enumerate() {
                let colour = figure::palette(k);
                if let Some(u) = ctx.measured_u(b) {
                    series.push(
                        LineSeries::new(format!("u{b} measured"), t.clone(), u)
                            .with_style(LineStyle::solid(colour)),
                    );
                }
                if let Some(u) = ctx.model_u(b, t.len()) {
                    series.push(
                        LineSeries::new(format!("u{b} model"), t.clone(), u)
                            .with_style(LineStyle::dashed(colour)),
                    );
                }
            }
            let file = "figures/impurity_displacement.svg".to_string();
            figure::lines(
                &dir.join(&file),
                &format!("Displacements around the impurity at bead {i}"),
                &time_axis,
                &Axis::new("Displacement", Unit::Micrometre),
                &series,
            )?;
            out.push(Fig {
                file,
                caption: format!(
                    "Displacements of beads {}, {i} (the impurity) and {}: measured (solid) \
                     and model at the posterior median (dashed). Cf. the paper's Fig. 9.",
                    i - 1,
                    i + 1
                ),
            });
            let tm = m.time.clone();
            let kin: Vec<f64> = m.energy.iter().map(|e| e.kinetic).collect();
            let pot: Vec<f64> = m.energy.iter().map(|e| e.potential).collect();
            let tot: Vec<f64> = kin.iter().zip(&pot).map(|(a, b)| a + b).collect();
            let mut series = vec![
                LineSeries::new("kinetic (chain)", tm.clone(), kin)
                    .with_style(LineStyle::solid(Rgb(31, 119, 180))),
                LineSeries::new("potential (chain)", tm.clone(), pot)
                    .with_style(LineStyle::solid(Rgb(255, 127, 14))),
                LineSeries::new("K + P (chain)", tm.clone(), tot)
                    .with_style(LineStyle::dashed(Rgb(80, 80, 80))),
            ];
            if let Some(e) = ctx.localized_energy(i) {
                series.push(
                    LineSeries::new(format!("localized at {i}"), tm.clone(), e)
                        .with_style(LineStyle::solid(Rgb(214, 39, 40)).with_width(3)),
                );
            }
            let file = "figures/impurity_energy.svg".to_string();
            figure::lines(
                &dir.join(&file),
                "Energies of the model at the posterior median",
                &time_axis,
                &Axis::new("Energy", Unit::Millijoule),
                &series,
            )?;
            out.push(Fig {
                file,
                caption: format!(
                    "Kinetic, potential and their sum over the whole chain, and the energy \
                     localized at the impurity (kinetic energy of beads {}..{} plus the Hertz \
                     energy of their contacts), model at the posterior median; the sum falls \
                     by what Tsuji damping dissipates. Cf. the paper's Fig. 10.",
                    i - 1,
                    i + 1
                ),
            });
        }
    }
    Ok(())
}

/// The corner and trace plots of the draws.
fn sampler_figures(dir: &Path, r: &StudyResults, out: &mut Vec<Fig>) -> Result<(), ReportError> {
    // Corner and trace plots.
    let axes: Vec<Axis> = r
        .corner_names
        .iter()
        .map(|nm| Axis::new(short(nm), unit_of(nm)))
        .collect();
    let truth: Option<Vec<f64>> = r.truth.as_ref().map(|tv| {
        r.corner_names
            .iter()
            .map(|nm| {
                r.targets
                    .iter()
                    .position(|t| t == nm)
                    .map_or(f64::NAN, |j| tv[j])
            })
            .collect()
    });
    let file = "figures/corner.svg".to_string();
    figure::corner(
        &dir.join(&file),
        "Posterior",
        &axes,
        &r.corner_draws,
        truth.as_deref(),
    )?;
    out.push(Fig {
        file,
        caption: format!(
            "Posterior corner plot: marginal histograms with median and 5/95 % quantiles, \
             pairwise scatter of {} thinned draws{}.",
            r.corner_draws.first().map_or(0, Vec::len),
            if truth.is_some() {
                "; red: the virtual experiment's truth"
            } else {
                ""
            }
        ),
    });
    let file = "figures/traces.svg".to_string();
    let taxes: Vec<Axis> = r
        .sampled
        .iter()
        .map(|nm| Axis::new(short(nm), unit_of(nm)))
        .collect();
    figure::traces(&dir.join(&file), "Trace plots", &taxes, &r.trace_draws)?;
    out.push(Fig {
        file,
        caption: "Trace of walker 0 of each independent ensemble over the stored steps, one \
                  colour per ensemble: no trend and overlapping ensembles are what mixing \
                  looks like."
            .into(),
    });
    Ok(())
}

/// Every strike's speed against its truth (per-recording studies).
fn strike_speed_figure(
    dir: &Path,
    r: &StudyResults,
    out: &mut Vec<Fig>,
) -> Result<(), ReportError> {
    if let Some(speeds) = strike_speeds(r) {
        let file = "figures/strike_speeds.svg".to_string();
        let x: Vec<f64> = (1..=speeds.len()).map(|i| i as f64).collect();
        let data = BandFigure {
            observed: speeds.iter().all(|s| s.truth.is_some()).then(|| FigPoints {
                label: "truth".into(),
                x: x.clone(),
                y: speeds.iter().map(|s| s.truth.unwrap_or(f64::NAN)).collect(),
                sigma: None,
            }),
            model: Some(Curve {
                label: "posterior median".into(),
                x: x.clone(),
                y: speeds.iter().map(|s| s.row.q50).collect(),
            }),
            band: Some(Band {
                label: "90 % posterior interval".into(),
                x: x.clone(),
                lower: speeds.iter().map(|s| s.row.q5).collect(),
                upper: speeds.iter().map(|s| s.row.q95).collect(),
            }),
            truth: None,
        };
        figure::points_with_band(
            &dir.join(&file),
            "Every strike's speed",
            &Axis::new("Recording (in the observations' order)", Unit::None),
            &Axis::new("Striker speed", Unit::MetrePerSecond),
            &data,
        )?;
        let covered = speeds.iter().filter(|s| s.covered() == Some(true)).count();
        out.push(Fig {
            file,
            caption: format!(
                "Every recording's striker speed: the posterior median (red) and its 90 % \
                 interval (band){}. Each recording is its own strike, its speed \
                 marginalized given the material's parameters and drawn with them.",
                if data.observed.is_some() {
                    format!(
                        ", and the virtual experiment's truth (blue): {covered} of {} \
                         inside their interval",
                        speeds.len()
                    )
                } else {
                    String::new()
                }
            ),
        });
    }
    Ok(())
}

/// A row of the "paper vs beadfit" table.
struct Compared {
    quantity: String,
    configuration: String,
    paper: f64,
    unit: String,
    source: String,
    beadfit: f64,
    how: String,
    truth: Option<f64>,
}

fn posterior(r: &StudyResults, name: &str) -> Option<f64> {
    r.row(name).map(|s| s.mean)
}

fn truth_of(r: &StudyResults, name: &str) -> Option<f64> {
    let j = r.targets.iter().position(|t| t == name)?;
    r.truth.as_ref().map(|t| t[j]).filter(|x| x.is_finite())
}

fn compare(r: &StudyResults, ctx: &Context) -> Vec<Compared> {
    let conf = r.configuration.clone().unwrap_or_default();
    let n = ctx.nominal.len();
    let arrivals: Vec<ContactObservation> = r
        .predictive
        .iter()
        .filter(|p| p.kind == "arrival_time_s")
        .map(|p| ContactObservation {
            contact: p.index,
            arrival_time: p.value,
            peak_force: f64::NAN,
            merged: false,
        })
        .collect();
    let arrival = |k: usize| {
        arrivals
            .iter()
            .find(|a| a.contact == k)
            .map(|a| a.arrival_time)
    };
    let max_v = (2..=5.min(n))
        .filter_map(|b| ctx.measured_v(b).and_then(|v| peak_of(&v)).map(|p| p.1))
        .fold(f64::NAN, f64::max);
    let bead_in = |c: &str| -> Option<usize> { c.split("bead ").nth(1)?.trim().parse().ok() };
    let mut rows = Vec::new();
    for p in &ctx.published {
        let mut push = |beadfit: Option<f64>, how: &str, truth: Option<f64>| {
            if let Some(b) = beadfit.filter(|x| x.is_finite()) {
                rows.push(Compared {
                    quantity: p.quantity.clone(),
                    configuration: p.configuration.clone(),
                    paper: p.value,
                    unit: p.unit.clone(),
                    source: p.source.clone(),
                    beadfit: b,
                    how: how.into(),
                    truth,
                });
            }
        };
        let c = p.configuration.as_str();
        let pair_target = |prefix: &str| -> Option<String> {
            let (a, b) = c.split_once('-')?;
            [
                format!("damping.{a}.{b}.alpha"),
                format!("damping.{b}.{a}.alpha"),
            ]
            .into_iter()
            .map(|t| format!("{prefix}{t}"))
            .find(|t| r.row(t).is_some())
        };
        match p.quantity.as_str() {
            "youngs_modulus_fitted" => {
                let t = format!("material.{c}.youngs_modulus");
                push(posterior(r, &t), "posterior mean", truth_of(r, &t));
            }
            "alpha" => {
                if let Some(t) = pair_target("") {
                    push(posterior(r, &t), "posterior mean", truth_of(r, &t));
                }
            }
            "restitution" => {
                if let Some(t) = pair_target("restitution.") {
                    let truth = pair_target("").and_then(|a| truth_of(r, &a)).and_then(|a| {
                        beadfit_model::restitution::restitution(a, ctx.model_chain.law).ok()
                    });
                    push(
                        posterior(r, &t),
                        "posterior mean of e(alpha) (m* convention, docs/model.md)",
                        truth,
                    );
                }
            }
            _ if c != conf && !c.starts_with(&format!("{conf} ")) => {}
            "striker_velocity_mean" => push(
                posterior(r, "striker.velocity"),
                "posterior mean (one strike; the paper: mean of ten)",
                truth_of(r, "striker.velocity"),
            ),
            "wave_speed_measured" => push(
                wave_speed(
                    &arrivals,
                    &ctx.nominal.contact_position,
                    ctx.setup.spec().observables.wave_speed_range(n),
                )
                .map(|w| w.speed),
                "slope of the observed arrival times",
                None,
            ),
            "wave_speed_analytic" => {
                let k = 5.min(n - 1);
                push(
                    Some(nesterenko_speed(
                        ctx.model_chain.radius[k],
                        ctx.model_chain.hertz[k],
                        ctx.model_chain.mass[k],
                        max_v,
                    )),
                    "eq. 8 at the posterior median with the measured peak particle velocity",
                    None,
                )
            }
            "max_displacement" => {
                let b = bead_in(c).unwrap_or(2);
                push(
                    ctx.measured_u(b).and_then(|u| peak_of(&u)).map(|x| x.1),
                    &format!("largest measured displacement of bead {b}"),
                    None,
                )
            }
            "max_particle_velocity" => {
                push(Some(max_v), "largest measured velocity of beads 2-5", None)
            }
            "flight_time_to_wall" => push(arrival(n), "observed arrival at the wall contact", None),
            "penetration_time" => {
                // The paper's 0.44 ms after the 0.53 ms travel to bead 22: the time from
                // the wave's arrival at the bead (contact b - 1) to the bead's peak.
                let b = bead_in(c).unwrap_or(22);
                let peak = ctx
                    .measured_u(b)
                    .and_then(|u| peak_of(&u))
                    .map(|(j, _)| ctx.time()[j]);
                push(
                    peak.zip(arrival(b - 1)).map(|(p, a)| p - a),
                    &format!(
                        "time of the measured peak of bead {b} after the arrival at contact {}",
                        b - 1
                    ),
                    None,
                )
            }
            "travel_time_to_bead_22" => push(arrival(21), "observed arrival at contact 21", None),
            "hertz_ratio" => {
                if let Some(i) = ctx.impurity {
                    push(
                        Some(ctx.nominal.hertz[i - 1] / ctx.nominal.hertz[0]),
                        "A of the impurity contact / A of a host contact (nominal setup)",
                        None,
                    )
                }
            }
            "mass_ratio" => {
                if let Some(i) = ctx.impurity {
                    push(
                        Some(ctx.nominal.mass[0] / ctx.nominal.mass[i - 1]),
                        "host / impurity mass",
                        None,
                    )
                }
            }
            "localized_energy" => {
                if let Some(i) = ctx.impurity {
                    push(
                        ctx.localized_energy(i)
                            .and_then(|e| peak_of(&e))
                            .map(|x| x.1),
                        &format!(
                            "peak localized energy at bead {i} (model, at this strike's speed; \
                             energy scales as its square)"
                        ),
                        None,
                    )
                }
            }
            "kinetic_potential_split" => {
                if let (Some(m), Some(i)) = (ctx.model.as_ref(), ctx.impurity) {
                    // Before the wave reaches the impurity: until the arrival at contact i-2.
                    let until = arrival(i - 2).unwrap_or(0.0);
                    let (k, tot) = m
                        .energy
                        .iter()
                        .zip(&m.time)
                        .filter(|(_, &t)| t > 0.0 && t < until)
                        .fold((0.0, 0.0), |(k, s), (e, _)| {
                            (k + e.kinetic, s + e.kinetic + e.potential)
                        });
                    push(
                        (tot > 0.0).then(|| k / tot),
                        "kinetic share of K + P before the wave reaches the impurity (model)",
                        None,
                    )
                }
            }
            _ => {}
        }
    }
    rows
}

fn paper_table(md: &mut String, rows: &[Compared]) {
    md.push_str(
        "| quantity | configuration | paper | beadfit | difference | truth | how beadfit gets it | paper's source |\n|---|---|---|---|---|---|---|---|\n",
    );
    for c in rows {
        let diff = if c.paper != 0.0 {
            format!("{:+.1} %", 100.0 * (c.beadfit / c.paper - 1.0))
        } else {
            "–".into()
        };
        let _ = writeln!(
            md,
            "| {} | {} | {} {} | {} {} | {} | {} | {} | {} |",
            c.quantity,
            c.configuration,
            fmt(c.paper),
            c.unit,
            fmt(c.beadfit),
            c.unit,
            diff,
            c.truth.map_or("–".into(), fmt),
            c.how,
            c.source.replace('|', "/")
        );
    }
}

/// The recordings of a `per_recording` study: every strike's speed, trigger delay and
/// frame phase, posterior against truth (nothing for a same-strike study).
fn recordings_section(md: &mut String, r: &StudyResults) {
    let Some(speeds) = strike_speeds(r) else {
        return;
    };
    let us = |x: f64| fmt(x * 1e6);
    md.push_str("## Recordings\n\n");
    let with_truth: Vec<bool> = speeds.iter().filter_map(|s| s.covered()).collect();
    let _ = writeln!(
        md,
        "{} recordings, each its own strike (docs/model.md, \"The experiment's protocol\"): its \
         speed and frame phase are marginalized per recording given the material's \
         parameters, and drawn with every posterior draw.{}\n",
        speeds.len(),
        if with_truth.is_empty() {
            String::new()
        } else {
            format!(
                " {} of {} strike speeds lie inside their 90 % posterior interval.",
                with_truth.iter().filter(|&&c| c).count(),
                with_truth.len()
            )
        }
    );
    md.push_str(
        "| recording | speed (m/s): posterior mean ± sd | 90 % interval | truth | trigger delay (us): posterior median | truth | frame phase (us): posterior mean ± sd | truth |\n|---|---|---|---|---|---|---|---|\n",
    );
    for (rec, s) in r.recordings.iter().zip(&speeds) {
        let row = |what: &str| r.row(&format!("recording.{}.{what}", rec.name));
        let delay = row("trigger_delay");
        let phase = row("frame_phase");
        let _ = writeln!(
            md,
            "| {} | {} ± {} | [{}, {}] | {} | {} | {} | {} | {} |",
            rec.name,
            fmt(s.row.mean),
            fmt(s.row.sd),
            fmt(s.row.q5),
            fmt(s.row.q95),
            match (s.truth, s.covered()) {
                (Some(t), Some(false)) => format!("**{}**", fmt(t)),
                (Some(t), _) => fmt(t),
                _ => "–".into(),
            },
            delay.map_or("–".into(), |d| us(d.q50)),
            rec.trigger_delay_s.map_or("–".into(), us),
            phase.map_or("–".into(), |p| format!("{} ± {}", us(p.mean), us(p.sd))),
            rec.frame_phase_s.map_or("–".into(), us),
        );
    }
    md.push('\n');
}

/// Writes `dir/report.md` and `dir/figures/*.svg` from `r`.
pub fn render(dir: &Path, r: &StudyResults) -> Result<(), ReportError> {
    let ctx = context(r)?;
    let figs = figures(dir, r, &ctx)?;
    let mut md = String::new();
    let _ = writeln!(md, "# Study `{}`\n", r.study);
    if r.quick {
        md.push_str(
            "**Quick run** (`--quick`: a shortened sampler): the numbers below are not \
             converged and are not for reading.\n\n",
        );
    }
    let _ = writeln!(
        md,
        "Calibration of {} from `{}` (setup `{}`){}. beadfit {}; the whole study took \
         {:.1} s (fit {:.1} s, sampler {:.1} s{}).\n",
        r.targets.join(", "),
        r.observations_file.display(),
        r.setup_file.display(),
        if r.truth_file.is_some() {
            ": a virtual experiment (synthetic data) whose truth is known and shown"
        } else {
            ""
        },
        r.beadfit_version,
        r.wall_time_s,
        r.fit_wall_time_s,
        r.sample_wall_time_s,
        if r.loo_refit_time_s > 0.0 {
            format!(
                ", of it {:.1} s the exact leave-one-recording-out refits",
                r.loo_refit_time_s
            )
        } else {
            String::new()
        }
    );
    md.push_str("## Parameters\n\n");
    md.push_str("| parameter | fit ± sd | posterior mean ± sd | 90 % interval | truth | truth in 90 %? | R-hat | ESS bulk | ESS tail |\n|---|---|---|---|---|---|---|---|---|\n");
    let names: Vec<&String> = r.corner_names.iter().collect();
    for nm in names {
        let Some(s) = r.row(nm) else { continue };
        let u = unit_of(nm);
        let d = |x: f64| fmt(u.to_display(x));
        let fit = r
            .fit
            .iter()
            .find(|f| &f.name == nm)
            .map(|f| format!("{} ± {}", d(f.estimate), d(f.sd)))
            .or_else(|| {
                r.fit_restitution
                    .iter()
                    .find(|(t, _)| format!("restitution.{t}") == *nm)
                    .map(|(_, e)| fmt(*e))
            })
            .unwrap_or_else(|| "–".into());
        let truth = truth_of(r, nm);
        let _ = writeln!(
            md,
            "| {} ({}) | {} | {} ± {} | [{}, {}] | {} | {} | {:.4} | {:.0} | {:.0} |",
            nm,
            if u.symbol().is_empty() {
                "–"
            } else {
                u.symbol()
            },
            fit,
            d(s.mean),
            d(s.sd),
            d(s.q5),
            d(s.q95),
            truth.map_or("–".into(), d),
            truth.map_or("–", |t| if t >= s.q5 && t <= s.q95 {
                "yes"
            } else {
                "**no**"
            }),
            s.rhat,
            s.ess_bulk,
            s.ess_tail
        );
    }
    let _ = writeln!(
        md,
        "\nFit: chi-square {:.1} for {:.1} degrees of freedom (reduced {:.3}). Posterior: {} \
         log-density evaluations, {} rejected for a failed simulation; smallest bulk ESS \
         per second {:.2}.\n",
        r.fit_chi_square[0],
        r.fit_chi_square[1],
        r.fit_chi_square[2],
        r.evaluations,
        r.rejected_failures,
        r.min_ess_bulk_per_s
    );
    if r.sampled.len() > 1 {
        md.push_str("Posterior correlations:\n\n| | ");
        md.push_str(
            &r.sampled
                .iter()
                .map(|s| short(s))
                .collect::<Vec<_>>()
                .join(" | "),
        );
        md.push_str(" |\n|---");
        md.push_str(&"|---".repeat(r.sampled.len()));
        md.push_str("|\n");
        for (i, row) in r.correlation.iter().enumerate() {
            let _ = writeln!(
                md,
                "| {} | {} |",
                short(&r.sampled[i]),
                row.iter()
                    .map(|c| format!("{c:+.3}"))
                    .collect::<Vec<_>>()
                    .join(" | ")
            );
        }
        md.push('\n');
    }
    recordings_section(&mut md, r);
    checks_section(&mut md, r);
    md.push_str("## Diagnostics\n\n");
    if r.warnings.is_empty() {
        md.push_str("No warnings: R-hat <= 1.01, ESS >= 400 and runs of at least 50 autocorrelation times for every parameter.\n\n");
    } else {
        for w in &r.warnings {
            let _ = writeln!(md, "- {w}");
        }
        md.push('\n');
    }
    let compared = compare(r, &ctx);
    if !compared.is_empty() {
        md.push_str("## Paper vs beadfit\n\n");
        md.push_str(
            "Every number of data/published/exp_mech_2014.csv that this study can produce. \
             The data are a virtual experiment made from the paper's parameters, not the \
             paper's measurements: ",
        );
        md.push_str(if r.recordings.is_empty() {
            "quantities measured on the data differ from the paper's where this one strike \
             differs from the paper's (striker speed drawn from the paper's scatter), and \
             the model columns show what the calibrated model gives.\n\n"
        } else {
            "quantities measured on the data are read off every recording on its own clock \
             (from its first frame, which follows impact by the trigger delay and the frame \
             phase) across strikes of different speeds, as the paper's were, and the model columns show what the \
             calibrated model gives.\n\n"
        });
        paper_table(&mut md, &compared);
        md.push('\n');
    }
    md.push_str("## Figures\n\n");
    for f in &figs {
        let _ = writeln!(md, "![{}]({})\n\n{}\n", f.file, f.file, f.caption);
    }
    md.push_str("## Settings\n\n");
    let _ = writeln!(
        md,
        "Study file `{}`; fit settings:\n\n```json\n{}\n```\n\nSampler settings (seed \
         included):\n\n```json\n{}\n```\n\nRegenerate with `beadfit study {}` (or \
         `beadfit reproduce`); re-render from results.json with `beadfit report {}`.",
        r.study_file.display(),
        serde_json::to_string_pretty(&r.fit_settings).unwrap_or_default(),
        serde_json::to_string_pretty(&r.sample_settings).unwrap_or_default(),
        r.study_file.display(),
        dir.display()
    );
    write_file_atomic(&dir.join("report.md"), md.as_bytes())?;
    Ok(())
}

#[derive(Deserialize)]
struct SweepJson {
    rows: Vec<crate::sweep::SweepRow>,
    wall_time_s: f64,
}

/// Writes `dir/report.md` of a sweep study from `dir/sweep.json`; returns the headline.
pub fn render_sweep(dir: &Path, meta: &SweepMeta) -> Result<String, ReportError> {
    let p = dir.join("sweep.json");
    let text = std::fs::read_to_string(&p).map_err(|e| ReportError::Read {
        path: p.clone(),
        message: e.to_string(),
    })?;
    let sweep: SweepJson = serde_json::from_str(&text).map_err(|e| ReportError::Read {
        path: p.clone(),
        message: e.to_string(),
    })?;
    let mut md = format!("# Study `{}`\n\n", meta.study);
    if meta.quick {
        md.push_str("**Quick run** (`--quick`: 4 radii, 1.5 ms): not for reading.\n\n");
    }
    let _ = writeln!(
        md,
        "The impurity-size sweep of the paper's Fig. 11 (study file `{}`): one impurity \
         bead of each material and of radius R/40 to R in the chain, struck as in the \
         paper; sweep {:.1} s of wall time, study {:.1} s. beadfit {}.\n",
        meta.study_file.display(),
        sweep.wall_time_s,
        meta.wall_time_s,
        beadfit_core::VERSION
    );
    let mut materials: Vec<String> = sweep.rows.iter().map(|r| r.material.clone()).collect();
    materials.dedup();
    let mut headline = Vec::new();
    let mut compared = Vec::new();
    let published = match &meta.published {
        Some(p) => published_rows(p)?,
        None => Vec::new(),
    };
    for m in &materials {
        let rows: Vec<_> = sweep.rows.iter().filter(|r| &r.material == m).collect();
        let _ = writeln!(
            md,
            "## {m} impurity\n\n| radius / R | radius (mm) | peak displacement (um) | time of peak (ms) | peak localized energy (mJ) | breather lifetime (ms) | interface alpha |\n|---|---|---|---|---|---|---|"
        );
        for r in &rows {
            let _ = writeln!(
                md,
                "| {:.3} | {:.3} | {:.2} | {:.3} | {:.3} | {:.3} ({:?}) | {} |",
                r.radius_fraction,
                r.radius_m * 1e3,
                r.peak_displacement_m * 1e6,
                r.time_of_peak_s * 1e3,
                r.peak_localized_energy_j * 1e3,
                r.lifetime_s * 1e3,
                r.lifetime_status,
                r.interface_alpha
            );
        }
        md.push('\n');
        let smallest = rows
            .iter()
            .min_by(|a, b| a.radius_fraction.total_cmp(&b.radius_fraction));
        let full = rows.iter().find(|r| (r.radius_fraction - 1.0).abs() < 1e-9);
        if let Some(s) = smallest {
            headline.push(format!(
                "{m}: lifetime {:.2} ms at R/{:.0}",
                s.lifetime_s * 1e3,
                1.0 / s.radius_fraction
            ));
        }
        for p in &published {
            let word = if m == "chrome_steel" {
                "steel"
            } else {
                m.as_str()
            };
            if p.quantity == "diffusion_time_smallest"
                && p.configuration.starts_with(&format!("{word} impurity"))
            {
                if let Some(s) = smallest {
                    compared.push(Compared {
                        quantity: p.quantity.clone(),
                        configuration: p.configuration.clone(),
                        paper: p.value,
                        unit: p.unit.clone(),
                        source: p.source.clone(),
                        beadfit: s.lifetime_s,
                        how: format!(
                            "breather lifetime at the smallest radius of the sweep (R x {:.4})",
                            s.radius_fraction
                        ),
                        truth: None,
                    });
                }
            }
            if p.quantity == "localized_energy" && m == "ptfe" {
                if let Some(f) = full {
                    compared.push(Compared {
                        quantity: p.quantity.clone(),
                        configuration: p.configuration.clone(),
                        paper: p.value,
                        unit: p.unit.clone(),
                        source: p.source.clone(),
                        beadfit: f.peak_localized_energy_j,
                        how: "peak localized energy of a PTFE impurity of radius R".into(),
                        truth: None,
                    });
                }
            }
        }
    }
    if !compared.is_empty() {
        md.push_str("## Paper vs beadfit\n\nThe breather lifetime is the length of the stretch where the localized energy stays above 1/e of its peak (`beadfit::sweep::breather_lifetime`); the paper does not state its threshold, which is why the smallest-radius lifetimes differ from its \"diffusion times\" by a constant factor rather than in trend.\n\n");
        paper_table(&mut md, &compared);
        md.push('\n');
    }
    md.push_str("## Figures\n\n");
    let mut svgs: Vec<String> = std::fs::read_dir(dir)
        .map_err(|e| ReportError::Read {
            path: dir.to_path_buf(),
            message: e.to_string(),
        })?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|n| n.ends_with(".svg"))
        .collect();
    svgs.sort();
    for s in &svgs {
        let what = if s.starts_with("displacement_") {
            "Impurity displacement for several radii (colour bar: radius). Cf. Fig. 11a-b."
        } else if s.starts_with("localized_energy_") {
            "Localized energy (kinetic energy of the impurity and its neighbours plus the Hertz energy of their contacts) for several radii. Cf. Fig. 11c-d."
        } else if s.starts_with("lifetime") {
            "Breather lifetime against impurity radius, both materials."
        } else {
            "Sweep summary against impurity radius."
        };
        let _ = writeln!(md, "![{s}]({s})\n\n{what}\n");
    }
    let _ = writeln!(
        md,
        "Regenerate with `beadfit study {}`; re-render with `beadfit report {}`.",
        meta.study_file.display(),
        dir.display()
    );
    write_file_atomic(&dir.join("report.md"), md.as_bytes())?;
    Ok(headline.join("; "))
}

#[cfg(test)]
mod tests {
    use super::short;

    #[test]
    fn short_names_fit_an_axis_title() {
        assert_eq!(short("material.ptfe.youngs_modulus"), "ptfe E");
        assert_eq!(short("damping.ptfe.ptfe.alpha"), "ptfe.ptfe alpha");
        assert_eq!(short("noise_scale.arrival_time_s"), "noise: arrival time");
        assert_eq!(short("noise_scale.peak_force_n"), "noise: peak force");
        assert_eq!(short("noise_scale.wave_speed_m_s"), "noise: wave speed");
        assert_eq!(short("striker.velocity"), "striker.velocity");
    }
}
