//! `results.json`: everything a calibration report shows, gathered once from the fit and
//! the sampler's outputs.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use beadfit_core::paths::resolve;
use beadfit_infer::calibrate::fit::FitReport;
use beadfit_infer::calibrate::study::{ReportTable, Study};
use beadfit_infer::posterior::PosteriorReport;
use beadfit_infer::ppc::PredictiveChecks;
use beadfit_infer::sample::diagnostics::SummaryRow;
use beadfit_infer::sample::read_cmdstan_csv;

use super::ReportError;

/// Reads numbers written by `serde_json`, which writes a NaN as `null`, back with
/// `null` as NaN.
fn numbers_or_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[f64; 3], D::Error> {
    let v: [Option<f64>; 3] = Deserialize::deserialize(d)?;
    Ok(v.map(|x| x.unwrap_or(f64::NAN)))
}

/// The resolved inputs of a report (paths relative to the current folder).
#[derive(Debug, Clone, Default)]
pub struct ReportSpec {
    /// Setup file.
    pub setup: PathBuf,
    /// Observations file.
    pub observations: PathBuf,
    /// Traces.
    pub traces: Option<PathBuf>,
    /// Truth.
    pub truth: Option<PathBuf>,
    /// The paper's numbers.
    pub published: Option<PathBuf>,
    /// The paper's configuration name.
    pub configuration: Option<String>,
}

impl ReportSpec {
    pub(crate) fn resolve(
        table: &ReportTable,
        study_file: &Path,
        setup: PathBuf,
        obs: PathBuf,
    ) -> Self {
        let base = study_file.parent().unwrap_or(Path::new(""));
        let at = |p: &Option<PathBuf>| p.as_ref().map(|p| resolve(base, p));
        ReportSpec {
            setup,
            observations: obs,
            traces: at(&table.traces),
            truth: at(&table.truth),
            published: at(&table.published),
            configuration: table.configuration.clone(),
        }
    }
}

/// File name of the gathered results in a report folder.
pub const RESULTS_FILE: &str = "results.json";
/// Most draws per parameter kept for the corner plot.
const CORNER_DRAWS: usize = 4000;
/// Most steps per walker kept for the trace plots.
const TRACE_STEPS: usize = 400;

/// Posterior-predictive summary of one observation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PredictiveRow {
    /// Kind (`arrival_time_s`, ...).
    pub kind: String,
    /// Contact or bead.
    pub index: usize,
    /// Observed value (SI).
    pub value: f64,
    /// Its sigma (SI), as given in the observations file.
    pub sigma: f64,
    /// Median of the model prediction over the posterior.
    pub model_median: f64,
    /// 5 % and 95 % quantiles of the posterior predictive (model plus noise of sd
    /// `noise_scale * sigma`).
    pub predictive_q5: f64,
    /// See `predictive_q5`.
    pub predictive_q95: f64,
    /// The noise-free value of the virtual experiment, when its truth is known.
    pub truth: Option<f64>,
    /// Its recording (empty without recordings).
    #[serde(default)]
    pub recording: String,
    /// Its two-sided posterior predictive p-value ([`beadfit_infer::ppc`]).
    #[serde(default)]
    pub p_value: f64,
    /// Whether the p-value is below the checks' level.
    #[serde(default)]
    pub flagged: bool,
}

/// A parameter estimate of the least-squares fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitRow {
    /// Target.
    pub name: String,
    /// Estimate.
    pub estimate: f64,
    /// Laplace standard deviation.
    pub sd: f64,
}

/// Everything a calibration report shows (module docs of [`crate::report`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StudyResults {
    /// beadfit version that made the results.
    pub beadfit_version: String,
    /// Study name.
    pub study: String,
    /// Study file, as given on the command line.
    pub study_file: PathBuf,
    /// Setup file (resolved from the study file).
    pub setup_file: PathBuf,
    /// Observations file.
    pub observations_file: PathBuf,
    /// Measured traces (`[report] traces`), if any.
    pub traces_file: Option<PathBuf>,
    /// Truth of the virtual experiment (`[report] truth`), if any.
    pub truth_file: Option<PathBuf>,
    /// The paper's numbers (`[report] published`), if any.
    pub published_file: Option<PathBuf>,
    /// Configuration name of the paper's rows (`[report] configuration`).
    pub configuration: Option<String>,
    /// Shortened run (`--quick`).
    pub quick: bool,
    /// Targets of the study's parameters (the forward model's inputs).
    pub targets: Vec<String>,
    /// Sampled parameters: the targets, then the noise scales.
    pub sampled: Vec<String>,
    /// Effective fit settings.
    pub fit_settings: serde_json::Value,
    /// Effective sampler settings (seed included).
    pub sample_settings: serde_json::Value,
    /// The fit's estimates.
    pub fit: Vec<FitRow>,
    /// The fit's chi-square, degrees of freedom and reduced chi-square (`null` in the
    /// file when not a number: a reduced chi-square without degrees of freedom).
    #[serde(deserialize_with = "numbers_or_null")]
    pub fit_chi_square: [f64; 3],
    /// The fit's restitution coefficients (target, e).
    pub fit_restitution: Vec<(String, f64)>,
    /// Fit wall time, s.
    pub fit_wall_time_s: f64,
    /// Posterior summary: `lp__`, sampled parameters, restitution coefficients.
    pub summary: Vec<SummaryRow>,
    /// Posterior correlations of the sampled parameters.
    pub correlation: Vec<Vec<f64>>,
    /// Warnings: the fit's goodness of fit, then the sampler's diagnostics.
    pub warnings: Vec<String>,
    /// Log-density evaluations.
    pub evaluations: u64,
    /// Rejected proposals whose simulation failed.
    pub rejected_failures: u64,
    /// Sampler wall time, s.
    pub sample_wall_time_s: f64,
    /// Of it, the exact leave-one-recording-out refits, s (0 in results of earlier
    /// versions, which did not record it).
    #[serde(default)]
    pub loo_refit_time_s: f64,
    /// Smallest bulk ESS of the sampled parameters per second of the posterior's own run.
    pub min_ess_bulk_per_s: f64,
    /// Posterior medians of the targets.
    pub posterior_median: Vec<f64>,
    /// Posterior-predictive rows, one per observation.
    pub predictive: Vec<PredictiveRow>,
    /// The posterior predictive checks of kinds, recordings and all the data (their
    /// `observations` are in `predictive`, so empty here); `None` without predictions.
    #[serde(default)]
    pub checks: Option<PredictiveChecks>,
    /// Thinned draws per sampled parameter and restitution coefficient (same order as
    /// `corner_names`).
    pub corner_draws: Vec<Vec<f64>>,
    /// Names of `corner_draws`.
    pub corner_names: Vec<String>,
    /// Trace plots: `[chain][parameter]` series of walker 0, thinned.
    pub trace_draws: Vec<Vec<Vec<f64>>>,
    /// Truth of the targets (virtual experiments), in target order.
    pub truth: Option<Vec<f64>>,
    /// Wall time of the whole study, s.
    pub wall_time_s: f64,
    /// Per recording of a `per_recording` study, in the observations' order: its
    /// strike's truth where the virtual experiment's truth gives it (empty for a
    /// same-strike study).
    #[serde(default)]
    pub recordings: Vec<RecordingTruth>,
}

/// One recording of a `per_recording` study (its posterior is in
/// [`StudyResults::summary`] as `recording.<name>.striker_velocity`, `.frame_phase` and
/// `.trigger_delay`) with its truth, if known.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingTruth {
    /// The recording's name.
    pub name: String,
    /// The strike's speed, m/s.
    pub striker_velocity: Option<f64>,
    /// The camera's trigger delay after impact, s.
    pub trigger_delay_s: Option<f64>,
    /// The frame phase after the trigger, s.
    pub frame_phase_s: Option<f64>,
}

/// The truth of a virtual experiment: `truth.json` of `beadfit synth`.
#[derive(Debug, Clone, Deserialize)]
pub(crate) struct TruthFile {
    pub parameters: Vec<(String, f64)>,
    pub noise_free_observations: Vec<beadfit_core::dataset::Observation>,
    /// Per recording (`--protocol per-interface`); empty for one strike.
    #[serde(default)]
    pub recordings: Vec<TruthRecording>,
}

/// One recording of a per-interface virtual experiment's truth.
#[derive(Debug, Clone, Deserialize)]
pub(crate) struct TruthRecording {
    pub name: String,
    pub striker_velocity: f64,
    pub trigger_delay_s: f64,
    pub frame_phase_s: f64,
    #[serde(default)]
    pub noise_free_observations: Vec<beadfit_core::dataset::Observation>,
}

pub(crate) fn read_truth(path: &Path) -> Result<TruthFile, ReportError> {
    let text = std::fs::read_to_string(path).map_err(|e| ReportError::Read {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    serde_json::from_str(&text).map_err(|e| ReportError::Read {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

fn quantile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let h = p * (sorted.len() - 1) as f64;
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

/// Sorted finite values.
fn sorted(v: impl IntoIterator<Item = f64>) -> Vec<f64> {
    let mut s: Vec<f64> = v.into_iter().filter(|x| x.is_finite()).collect();
    s.sort_by(f64::total_cmp);
    s
}

impl StudyResults {
    /// Gathers the results of `study` from its fit and its posterior run in
    /// `posterior_dir` (the draws files). The posterior-predictive noise draws are seeded
    /// by the sampler's seed.
    pub fn gather(
        study: &Study,
        report_spec: &ReportSpec,
        fit: &FitReport,
        post: &PosteriorReport,
        quick: bool,
        wall_time_s: f64,
    ) -> Result<StudyResults, ReportError> {
        let run = read_cmdstan_csv(&post.draws_files)?;
        let draws = &run.draws;
        let names = draws.names().to_vec();
        let targets = study.targets();
        let sampled: Vec<String> = post
            .summary
            .iter()
            .map(|r| r.name.clone())
            .filter(|n| targets.contains(n) || n.starts_with("noise_scale."))
            .collect();
        let column = |name: &str| names.iter().position(|n| n == name);
        let values = |name: &str| -> Vec<f64> {
            column(name)
                .map(|c| draws.series(c).values().to_vec())
                .unwrap_or_default()
        };
        let median_of = |name: &str| quantile(&sorted(values(name)), 0.5);
        let posterior_median: Vec<f64> = targets.iter().map(|t| median_of(t)).collect();

        // Posterior predictive: the sampler's checks (model draw plus noise of sd
        // scale * sigma, beadfit_infer::ppc), with the virtual experiment's truth.
        let truth_file = report_spec.truth.as_deref().map(read_truth).transpose()?;
        let mut checks = post.ppc.clone();
        let predictive = predictive_rows(study, checks.as_ref(), truth_file.as_ref());
        if let Some(c) = checks.as_mut() {
            c.observations.clear();
        }

        // Thinned draws for the corner and trace plots.
        let mut corner_names = sampled.clone();
        corner_names.extend(
            names
                .iter()
                .filter(|n| n.starts_with("restitution."))
                .cloned(),
        );
        let corner_draws: Vec<Vec<f64>> = corner_names
            .iter()
            .map(|n| {
                let v = values(n);
                let step = v.len().div_ceil(CORNER_DRAWS).max(1);
                v.into_iter().step_by(step).collect()
            })
            .collect();
        let trace_draws: Vec<Vec<Vec<f64>>> = (0..draws.chains())
            .map(|c| {
                sampled
                    .iter()
                    .map(|n| {
                        column(n)
                            .map(|col| {
                                let w = draws.series(col).walker(c, 0).to_vec();
                                let step = w.len().div_ceil(TRACE_STEPS).max(1);
                                w.into_iter().step_by(step).collect()
                            })
                            .unwrap_or_default()
                    })
                    .collect()
            })
            .collect();
        let truth = truth_file.as_ref().map(|t| {
            targets
                .iter()
                .map(|name| {
                    t.parameters
                        .iter()
                        .find(|(n, _)| n == name)
                        .map_or(f64::NAN, |p| p.1)
                })
                .collect()
        });
        let recordings = recording_truths(study, &names, truth_file.as_ref());
        let summary: Vec<SummaryRow> = post
            .summary
            .iter()
            .filter(|r| !r.name.starts_with("predicted."))
            .cloned()
            .collect();
        Ok(StudyResults {
            beadfit_version: beadfit_core::VERSION.to_string(),
            study: study.name().to_string(),
            study_file: study.path.clone(),
            setup_file: report_spec.setup.clone(),
            observations_file: report_spec.observations.clone(),
            traces_file: report_spec.traces.clone(),
            truth_file: report_spec.truth.clone(),
            published_file: report_spec.published.clone(),
            configuration: report_spec.configuration.clone(),
            quick,
            targets,
            sampled,
            fit_settings: serde_json::to_value(&study.spec.fit).unwrap_or_default(),
            sample_settings: serde_json::to_value(&post.settings).unwrap_or_default(),
            fit: fit
                .parameters
                .iter()
                .map(|p| FitRow {
                    name: p.target.clone(),
                    estimate: p.estimate,
                    sd: p.sd,
                })
                .collect(),
            fit_chi_square: [fit.chi_square, fit.dof, fit.reduced_chi_square],
            fit_restitution: fit
                .restitution
                .iter()
                .map(|r| (r.target.clone(), r.e))
                .collect(),
            fit_wall_time_s: fit.wall_time_s,
            summary,
            correlation: post.correlation.clone(),
            warnings: fit
                .warnings()
                .into_iter()
                .chain(post.warnings.iter().cloned())
                .collect(),
            evaluations: post.evaluations,
            rejected_failures: post.rejected_failures,
            sample_wall_time_s: post.wall_time_s,
            loo_refit_time_s: post.loo_refit_time_s,
            min_ess_bulk_per_s: post.min_ess_bulk_per_s,
            posterior_median,
            predictive,
            checks,
            corner_draws,
            corner_names,
            trace_draws,
            truth,
            wall_time_s,
            recordings,
        })
    }

    /// The summary row of `name`.
    pub fn row(&self, name: &str) -> Option<&SummaryRow> {
        self.summary.iter().find(|r| r.name == name)
    }
}

/// The sampler's posterior predictive checks as the report's rows (the model draw plus
/// noise of sd scale * sigma, `beadfit_infer::ppc`), with the virtual experiment's
/// truth where there is one: a per-interface truth lists each recording's own noise-free
/// observations.
fn predictive_rows(
    study: &Study,
    checks: Option<&PredictiveChecks>,
    truth_file: Option<&TruthFile>,
) -> Vec<PredictiveRow> {
    checks
        .map(|c| c.observations.as_slice())
        .unwrap_or_default()
        .iter()
        .map(|c| {
            let o = &study.observations.as_slice()[c.row];
            // A per-interface truth lists each recording's own noise-free
            // observations.
            let truth = truth_file.and_then(|t| {
                let recording = study.observations.recording_of(c.row);
                let own = t.recordings.iter().find(|r| r.name == recording);
                own.map_or(&t.noise_free_observations, |r| &r.noise_free_observations)
                    .iter()
                    .find(|x| x.kind == o.kind && x.index == o.index)
                    .map(|x| x.value)
            });
            PredictiveRow {
                kind: c.kind.clone(),
                index: c.index,
                value: c.value,
                sigma: c.sigma,
                model_median: c.model_median,
                predictive_q5: c.predictive_q5,
                predictive_q95: c.predictive_q95,
                truth,
                recording: c.recording.clone(),
                p_value: c.p_value,
                flagged: c.flagged,
            }
        })
        .collect()
}

/// Each recording's truth (speed, trigger delay, phase) for a per-recording study's
/// report, `None` fields without a truth file; empty for a same-strike study.
fn recording_truths(
    study: &Study,
    names: &[String],
    truth_file: Option<&TruthFile>,
) -> Vec<RecordingTruth> {
    let per_recording = names
        .iter()
        .any(|n| n.starts_with("recording.") && n.ends_with(".striker_velocity"));
    let recordings = if per_recording {
        study
            .observations
            .recordings()
            .iter()
            .map(|rec| {
                let name = rec.name();
                let t = truth_file
                    .as_ref()
                    .and_then(|t| t.recordings.iter().find(|r| r.name == name));
                RecordingTruth {
                    name: name.to_string(),
                    striker_velocity: t.map(|t| t.striker_velocity),
                    trigger_delay_s: t.map(|t| t.trigger_delay_s),
                    frame_phase_s: t.map(|t| t.frame_phase_s),
                }
            })
            .collect()
    } else {
        Vec::new()
    };
    recordings
}
