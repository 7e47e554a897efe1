//! The posterior of a study and `beadfit sample STUDY.toml --out DIR`.
//!
//! **Density.** Posterior = prior x likelihood. Each parameter is sampled in an
//! unconstrained space `y` ([`crate::transform::Transform::for_prior`]: logit of the
//! bounded support, log for half-lines), so
//! `ln p(y) = sum_j [ln prior_j(x_j(y_j)) + ln |dx_j/dy_j|] + ln L(x(y))`.
//! The likelihood is Gaussian in `(simulated - observed) / sigma` by default, or Student-t
//! with `nu` degrees of freedom (`[sample] likelihood = { kind = "student_t", nu = 4 }`)
//! for data with outliers. A failed simulation is a rejected proposal
//! ([`LogDensityError::Recoverable`]), counted and reported.
//!
//! **Noise scales.** When the sigmas of a kind of observation are not trusted (the
//! bootstrap sees white noise only, not the systematic part of an edge extraction), a
//! noise scale `s_k` per kind multiplies them and is sampled with its own prior:
//! `[sample.noise_scale] peak_force_n = { distribution = "lognormal", median = 1.0,
//! sigma = 0.5 }`. The likelihood of an observation of that kind becomes
//! `N(f; o, (s_k sigma)^2)`, i.e. `-r^2 / (2 s_k^2) - ln s_k` with `r = (f - o) / sigma`
//! (Gelman et al., *Bayesian Data Analysis*, 3rd ed., sec. 14.7, unknown variance
//! scale); for Student-t the scale is `s_k sigma`. Each scale is a column
//! `noise_scale.<kind>` after the study's parameters. The fit does not see them; the
//! sampler starts them at the fit's `sqrt(chi^2_k / n_k)`.
//!
//! **Derived quantities** stored with every draw: the restitution coefficient e(alpha)
//! of every calibrated alpha (`restitution.<target>`; interpolated on the parameter's
//! bounds within 1e-10 where the interpolant converges,
//! [`beadfit_model::restitution::RestitutionCurve`], as it does for Tsuji's law on
//! [0, 1.9]; computed directly otherwise), then the posterior-predictive value
//! of every observation (`predicted.<kind>.<index>`; in `per_recording` mode at the
//! draw's own speed, phase and trigger delay of each recording, so that it is a draw of
//! the prediction from the joint posterior), which the posterior predictive checks
//! ([`crate::ppc`], ppc.csv) and the report's bands use.
//!
//! **Start.** From draws of the Laplace approximation at the least-squares optimum (the
//! fit's covariance, widened by the noise scales; see `laplace_start`), or from prior
//! draws (`init = "prior"`).

use rand::Rng;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::calibrate::fit::run_fit;
use crate::calibrate::study::{SampleSpec, Study};
use crate::data_model::DataModel;
use crate::sample::diagnostics::{
    run_warnings, summarize, write_summary_file, DiagnosticThresholds, SummaryRow,
};
use crate::sample::{
    read_cmdstan_csv, Checkpoint, CmdStanCsv, ColumnNames, Evaluation, Initialization, LogDensity,
    LogDensityError, MemoryStorage, Progress, RunConfig, RunReport, Sampler,
};
use crate::transform::Transform;
use beadfit_core::dataset::{Observation, ObservationKind};

pub use crate::data_model::Likelihood;

pub use crate::calibrate::study::InitKind;

/// A noise scale of one kind of observation, sampled with its prior.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NoiseScale {
    /// The kind whose sigmas it multiplies.
    pub kind: ObservationKind,
    /// Its prior (support within (0, inf)).
    #[serde(serialize_with = "serialize_prior")]
    pub prior: crate::prior::Prior,
}

fn serialize_prior<S: serde::Serializer>(p: &crate::prior::Prior, s: S) -> Result<S::Ok, S::Error> {
    p.spec().serialize(s)
}

/// `[sample]` of a study: the run configuration plus likelihood and start.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct SampleSettings {
    /// Sampler run configuration (chains, walkers, warmup, steps, thin, seed, moves,
    /// checkpoint interval).
    pub run: RunConfig,
    /// Likelihood. Default Gaussian.
    pub likelihood: Likelihood,
    /// Start. Default `fit`.
    pub init: InitKind,
    /// Noise scales per observation kind. Default none (the sigmas are trusted).
    pub noise_scale: Vec<NoiseScale>,
    /// `loo_refit`: at most this many recordings whose PSIS-LOO estimate is unreliable
    /// (Pareto shape above `loo_refit_k`) are refitted exactly, each by a sampler run
    /// without it ([`RecordingsLoo`]); the worst first. Default [`DEFAULT_LOO_REFIT`];
    /// 0 never refits.
    pub loo_refit: usize,
    /// `loo_refit_k`: the Pareto shape above which a recording is refitted. Default
    /// (`None`): the draws' `good_k` ([`crate::loo::good_k`], 0.7 for 2200 draws or more).
    pub loo_refit_k: Option<f64>,
}

/// Default of `[sample] loo_refit`: up to 5 recordings refitted exactly, each costing
/// about one more sampler run.
pub const DEFAULT_LOO_REFIT: usize = 5;

/// Warmup iterations of a study's sampler when `[sample]` names none: 200 from the fit's
/// Laplace approximation (the shipped studies need 100), 1000 from prior draws.
pub const STUDY_WARMUP_FIT: u64 = 200;
/// See [`STUDY_WARMUP_FIT`].
pub const STUDY_WARMUP_PRIOR: u64 = 1000;
/// The largest number of sampling iterations of a study whose `[sample]` names no `steps`:
/// with the stop rule on (the default), the run ends when its target is met, and this only
/// bounds it.
pub const STUDY_MAX_STEPS: u64 = 20_000;

/// The studies' default move mixture, `(kind, weight)`, each move with its own defaults.
///
/// Half independence proposals (a Student-t fitted to the second half of warmup,
/// [`crate::sample::Move::Independence`]), half local moves: on near-Gaussian posteriors
/// the independence proposals give nearly independent draws, and the local moves
/// (differential evolution, with stretch moves for curved posteriors) keep the run
/// exploring where the fitted Student-t does not fit. Autocorrelation times: about 6 steps
/// on the PTFE posterior (bulk ESS 4475 against 1215 for 80 % differential evolution and
/// 20 % stretch at the same 450 steps, `beadfit bench --posterior`), 4 against 18 on a 5-D
/// Gaussian (`sample::tests::reference`).
pub const STUDY_MOVES: [(&str, f64); 3] = [
    ("differential_evolution", 0.4),
    ("stretch", 0.1),
    ("independence", 0.5),
];

/// The study-level defaults of `[sample]`, the sampler's settings validated on beadfit's
/// posteriors (the generic [`RunConfig`] defaults stay emcee's: stretch move, fixed
/// length). Only keys the table does not name are filled in:
/// - `moves`: 50 % independence proposals from a Student-t fitted to the second half of
///   warmup, 40 % differential evolution, 10 % stretch ([`STUDY_MOVES`]);
/// - `warmup`: [`STUDY_WARMUP_FIT`] or [`STUDY_WARMUP_PRIOR`];
/// - `steps`: [`STUDY_MAX_STEPS`], a maximum;
/// - `stop`: [`crate::sample::StopRule`]'s defaults (bulk ESS at least 1000, R-hat at most
///   1.01, at least 50 autocorrelation times, checked every 100 stored steps), its target
///   from `target_ess` when given; `target_ess = 0` turns the rule off (all `steps` run).
///
/// A table that names `steps` but not `target_ess` or `stop` keeps today's fixed length.
/// Checks a `[sample]` spec for a study of `n_params` sampled parameters without the
/// study (a campaign file checks its own before any stage runs): the sampler's run it
/// builds and that run's rules.
///
/// # Errors
/// The first rule broken, as the study's reading of it says.
pub fn check_sample_spec(spec: &SampleSpec, n_params: usize) -> Result<(), String> {
    let run = study_run(spec)?;
    run.validate(n_params).map_err(|e| e.to_string())
}

fn study_run(spec: &SampleSpec) -> Result<RunConfig, String> {
    let d = RunConfig::default();
    let moves = match &spec.moves {
        Some(m) => m.clone(),
        None => STUDY_MOVES
            .iter()
            .map(|&(kind, weight)| {
                let mut m = toml::Table::new();
                m.insert("kind".into(), kind.into());
                m.insert("weight".into(), weight.into());
                toml::Value::Table(m)
                    .try_into()
                    .map_err(|e: toml::de::Error| format!("moves: {e}"))
            })
            .collect::<Result<Vec<_>, _>>()?,
    };
    let warmup = spec.warmup.unwrap_or(match spec.init {
        InitKind::Fit => STUDY_WARMUP_FIT,
        InitKind::Prior => STUDY_WARMUP_PRIOR,
    });
    let fixed_length = spec.steps.is_some();
    let stop = match spec.target_ess {
        Some(t) if !(t.is_finite() && t >= 0.0) => {
            return Err(format!(
                "target_ess = {t}: must be finite and >= 0 (0 runs all `steps`)"
            ))
        }
        Some(0.0) => {
            if spec.stop.is_some() {
                return Err("target_ess = 0 and a `stop` table: give one of them".into());
            }
            None
        }
        Some(t) => Some(crate::sample::StopRule {
            target_ess: t,
            ..spec.stop.clone().unwrap_or_default()
        }),
        None if !fixed_length && spec.stop.is_none() => Some(crate::sample::StopRule::default()),
        None => spec.stop.clone(),
    };
    Ok(RunConfig {
        chains: spec.chains.unwrap_or(d.chains),
        walkers: spec.walkers.or(d.walkers),
        warmup,
        steps: spec.steps.unwrap_or(STUDY_MAX_STEPS),
        thin: spec.thin.unwrap_or(d.thin),
        seed: spec.seed.unwrap_or(d.seed),
        moves,
        checkpoint_every: spec.checkpoint_every.unwrap_or(d.checkpoint_every),
        max_init_attempts: spec.max_init_attempts.unwrap_or(d.max_init_attempts),
        max_failure_records: spec.max_failure_records.unwrap_or(d.max_failure_records),
        stop,
    })
}

/// A failed sampling run.
#[derive(Debug, thiserror::Error)]
pub enum PosteriorError {
    /// A bad `[sample]` table.
    #[error("{path}: [sample]: {message}")]
    Settings {
        /// Study file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The study or its fit.
    #[error(transparent)]
    Fit(#[from] crate::calibrate::fit::FitError),
    /// The sampler.
    #[error(transparent)]
    Sample(#[from] crate::sample::SampleError),
    /// Reading back the draws.
    #[error(transparent)]
    Storage(#[from] crate::sample::StorageError),
    /// Checkpoints.
    #[error(transparent)]
    Checkpoint(#[from] crate::sample::CheckpointError),
    /// Writing outputs.
    #[error(transparent)]
    Output(#[from] beadfit_core::output::OutputError),
    /// Diagnostics.
    #[error(transparent)]
    Diagnostics(#[from] crate::sample::diagnostics::DiagnosticsError),
    /// Transforms.
    #[error(transparent)]
    Transform(#[from] crate::transform::TransformError),
}

impl SampleSettings {
    /// Reads `[sample]` of a study: `likelihood` and `init` keys, the rest is the
    /// [`RunConfig`].
    pub fn from_study(study: &Study) -> Result<SampleSettings, PosteriorError> {
        let err = |message: String| PosteriorError::Settings {
            path: study.path.clone(),
            message,
        };
        let spec = &study.spec.sample;
        let (likelihood, init) = (spec.likelihood, spec.init);
        let mut noise_scale = Vec::new();
        for (key, spec) in &spec.noise_scale {
            let kind: ObservationKind = key.parse().map_err(|_| {
                err(format!(
                    "noise_scale.{key}: unknown observation kind (one of {})",
                    ObservationKind::ALL.map(|k| k.as_str()).join(", ")
                ))
            })?;
            let prior = crate::prior::Prior::new(spec.clone(), None)
                .map_err(|e| err(format!("noise_scale.{key}: {e}")))?;
            if prior.support().0 < 0.0 {
                return Err(err(format!(
                    "noise_scale.{key}: the prior's support starts at {}; a noise scale \
                     is positive (use lognormal or half_normal)",
                    prior.support().0
                )));
            }
            noise_scale.push(NoiseScale { kind, prior });
        }
        let loo_refit = match spec.loo_refit {
            None => DEFAULT_LOO_REFIT,
            Some(i) if (0..=1_000_000).contains(&i) => i as usize,
            Some(v) => {
                return Err(err(format!(
                    "loo_refit = {v}: must be a whole number of recordings, 0 to 1000000 (0 never refits)"
                )))
            }
        };
        let loo_refit_k = match spec.loo_refit_k {
            Some(x) if !x.is_finite() => {
                return Err(err(format!(
                    "loo_refit_k = {x}: must be a finite Pareto shape (default: the draws' good_k)"
                )))
            }
            k => k,
        };
        let run = study_run(spec).map_err(err)?;
        if let Likelihood::StudentT { nu } = likelihood {
            if !(nu.is_finite() && nu > 0.0) {
                return Err(err(format!("likelihood.nu = {nu}: must be finite and > 0")));
            }
        }
        run.validate(study.parameters.len() + noise_scale.len())
            .map_err(|e| err(e.to_string()))?;
        Ok(SampleSettings {
            run,
            likelihood,
            init,
            noise_scale,
            loo_refit,
            loo_refit_k,
        })
    }
}

/// The posterior density of a study in the unconstrained space.
pub struct Posterior {
    /// How the data relate to the model (the study's, [`DataModel`]; module docs,
    /// "Recordings").
    data: DataModel,
    observations: Vec<Observation>,
    /// The validated observations (recordings and correlations), for the checks.
    dataset: beadfit_core::dataset::Observations,
    priors: Vec<crate::prior::Prior>,
    transforms: Vec<Transform>,
    alphas: Vec<usize>,
    /// Per entry of `alphas`: e(alpha) interpolated on the parameter's bounds, where it
    /// converges ([`beadfit_model::restitution::RestitutionCurve`]); e is computed
    /// directly elsewhere.
    restitution_curves: Vec<Option<beadfit_model::restitution::RestitutionCurve>>,
    likelihood: Likelihood,
    law: beadfit_model::contact::ContactLaw,
    names: ColumnNames,
    /// Study parameters (the first `n_model` coordinates go to the forward model).
    n_model: usize,
    /// Per observation: the index of its noise scale among the coordinates, if any.
    scale_of: Vec<Option<usize>>,
}

impl Posterior {
    /// The posterior of `study` with `likelihood`.
    pub fn new(study: &Study, likelihood: Likelihood) -> Result<Posterior, PosteriorError> {
        let data = study.data_model().clone();
        let transforms = study
            .parameters
            .iter()
            .map(|p| Transform::for_prior(&p.prior, p.scaling))
            .collect::<Result<Vec<_>, _>>()?;
        let alphas: Vec<usize> = study
            .parameters
            .iter()
            .enumerate()
            .filter(|(_, p)| crate::calibrate::study::is_tsuji_alpha(&p.target))
            .map(|(i, _)| i)
            .collect();
        if data.per_recording().is_some() && likelihood != Likelihood::Gaussian {
            return Err(PosteriorError::Settings {
                path: study.path.clone(),
                message: "likelihood: per_recording mode marginalizes each recording's speed and phase under a Gaussian likelihood; a Student-t likelihood is not available there".into(),
            });
        }
        if !study.observations.correlations().is_empty()
            && matches!(likelihood, Likelihood::StudentT { .. })
        {
            return Err(PosteriorError::Settings {
                path: study.path.clone(),
                message: format!(
                    "likelihood: a Student-t likelihood treats the observations as independent, but {} correlates them; set correlations = false in the study to use it",
                    study
                        .correlations_file
                        .as_ref()
                        .map_or("the study".into(), |p| p.display().to_string())
                ),
            });
        }
        let observations: Vec<Observation> = study.observations.iter().copied().collect();
        let mut derived: Vec<String> = alphas
            .iter()
            .map(|&i| format!("restitution.{}", study.parameters[i].target))
            .collect();
        derived.extend((0..observations.len()).map(|row| predicted_name(&study.observations, row)));
        if let Some(pr) = data.per_recording() {
            for plan in pr.model().plans() {
                for what in ["striker_velocity", "frame_phase", "trigger_delay"] {
                    derived.push(format!("recording.{}.{what}", plan.name));
                }
            }
            derived.extend((1..=pr.model().plans().len()).map(log_lik_name));
        }
        let law = study.setup.contact_law();
        let restitution_curves = alphas
            .iter()
            .map(|&i| {
                let [lo, hi] = study.parameters[i].bounds;
                beadfit_model::restitution::RestitutionCurve::new(law, lo.max(0.0), hi)
            })
            .collect();
        Ok(Posterior {
            data,
            observations,
            dataset: study.observations.clone(),
            priors: study.parameters.iter().map(|p| p.prior.clone()).collect(),
            transforms,
            alphas,
            restitution_curves,
            likelihood,
            law,
            names: ColumnNames::new(study.targets(), derived),
            n_model: study.parameters.len(),
            scale_of: vec![None; study.observations.len()],
        })
    }

    /// Adds a noise-scale parameter per entry of `scales` (module docs), after the
    /// study's parameters.
    pub fn with_noise_scales(mut self, scales: &[NoiseScale]) -> Result<Self, PosteriorError> {
        for s in scales {
            let j = self.transforms.len();
            self.transforms.push(Transform::for_prior(
                &s.prior,
                crate::transform::Scaling::Log,
            )?);
            self.priors.push(s.prior.clone());
            self.names
                .parameters
                .push(format!("noise_scale.{}", s.kind.as_str()));
            for (o, slot) in self.observations.iter().zip(self.scale_of.iter_mut()) {
                if o.kind == s.kind {
                    *slot = Some(j);
                }
            }
        }
        Ok(self)
    }

    /// Number of study parameters (the forward model's inputs); noise scales follow.
    pub fn n_model(&self) -> usize {
        self.n_model
    }

    /// `sqrt(chi^2 / n)` of the observations of `kind` at the model inputs `x` (the
    /// maximum-likelihood noise scale); 1 when none or the simulation fails.
    pub fn chi_scale(&self, x: &[f64], kind: ObservationKind) -> f64 {
        let Ok(pred) = self.predict(&x[..self.n_model], &[]) else {
            return 1.0;
        };
        let (mut c2, mut n) = (0.0, 0usize);
        for (o, &f) in self.observations.iter().zip(&pred) {
            if o.kind == kind {
                c2 += ((f - o.value) / o.sigma).powi(2);
                n += 1;
            }
        }
        if n == 0 || c2.is_nan() || c2 <= 0.0 {
            1.0
        } else {
            (c2 / n as f64).sqrt()
        }
    }

    /// Predictions of every observation at the model inputs `x` (in `per_recording`
    /// mode at every recording's conditional mode, with the rows' sigmas multiplied by
    /// `sigma_scale`).
    fn predict(
        &self,
        x: &[f64],
        sigma_scale: &[f64],
    ) -> Result<Vec<f64>, beadfit_model::forward::ForwardError> {
        self.data.predict(x, sigma_scale)
    }

    /// Number of observations of `kind`.
    pub fn count(&self, kind: ObservationKind) -> usize {
        self.observations.iter().filter(|o| o.kind == kind).count()
    }

    /// Column names of the draws files.
    pub fn names(&self) -> &ColumnNames {
        &self.names
    }

    /// External values of unconstrained `y`.
    pub fn external(&self, y: &[f64]) -> Vec<f64> {
        self.transforms
            .iter()
            .zip(y)
            .map(|(t, &v)| t.to_external(v))
            .collect()
    }

    /// Unconstrained values of external `x` (None outside the support).
    pub fn internal(&self, x: &[f64]) -> Option<Vec<f64>> {
        self.transforms
            .iter()
            .zip(x)
            .map(|(t, &v)| t.to_internal(v).ok())
            .collect()
    }

    /// In `per_recording` mode, prepares every recording's inner search for sampling
    /// near `x` (a fitted point; [`PerRecording::sample_near`]): warm starts at its
    /// modes there, and a search that ends at the derivatives' noise floor.
    pub fn sample_near(&mut self, x: &[f64]) {
        let n = self.n_model;
        if x.len() >= n {
            self.data.sample_near(&x[..n]);
        }
    }

    /// The transforms.
    pub fn transforms(&self) -> &[Transform] {
        &self.transforms
    }
}

impl LogDensity for Posterior {
    fn dim(&self) -> usize {
        self.transforms.len()
    }

    fn blob_len(&self) -> usize {
        self.alphas.len() + self.observations.len() + self.data.derived_len()
    }

    fn log_density(&self, y: &[f64]) -> Result<Evaluation, LogDensityError> {
        let x = self.external(y);
        let mut lp = 0.0;
        for ((p, t), (&xi, &yi)) in self
            .priors
            .iter()
            .zip(&self.transforms)
            .zip(x.iter().zip(y))
        {
            lp += p.ln_pdf(xi) + t.ln_abs_det_jacobian(yi);
        }
        if !lp.is_finite() {
            return Ok(Evaluation::outside_support());
        }
        let recoverable =
            |e: beadfit_model::forward::ForwardError| LogDensityError::recoverable(e.to_string());
        let scales: Vec<f64> = self
            .scale_of
            .iter()
            .map(|s| s.map_or(1.0, |j| x[j]))
            .collect();
        let scaled: Vec<bool> = self.scale_of.iter().map(Option::is_some).collect();
        let draws = self
            .data
            .add_log_likelihood(
                &mut lp,
                &x[..self.n_model],
                &scales,
                &scaled,
                self.likelihood,
                seed_of(y),
            )
            .map_err(recoverable)?;
        if !lp.is_finite() {
            return Ok(Evaluation::outside_support());
        }
        let mut blob: Vec<f64> = self
            .alphas
            .iter()
            .zip(&self.restitution_curves)
            .map(|(&i, curve)| {
                let alpha = x[i].max(0.0);
                curve
                    .as_ref()
                    .and_then(|c| c.eval(alpha))
                    .unwrap_or_else(|| {
                        beadfit_model::restitution::restitution(alpha, self.law).unwrap_or(f64::NAN)
                    })
            })
            .collect();
        blob.extend(draws.predictions);
        blob.extend(draws.recordings.into_iter().flatten());
        blob.extend(draws.log_lik);
        Ok(Evaluation::with_blob(lp, blob))
    }

    fn user_values(&self, y: &[f64]) -> Vec<f64> {
        self.external(y)
    }
}

/// The draws column of recording `r`'s log likelihood (1-based, in the observations'
/// order of recordings): `log_lik.<r>`, CmdStan's name of a vector's element, so that
/// ArviZ's `from_cmdstan(..., log_likelihood="log_lik")` reads them as one variable
/// ([`PerRecording::pointwise_log_likelihood`]; posterior.json's `loo` names the
/// recordings).
pub fn log_lik_name(r: usize) -> String {
    format!("log_lik.{r}")
}

/// The draws column of row `row`'s posterior-predictive value:
/// `predicted.<kind>.<index>`, or `predicted.<recording>.<kind>.<index>` when the
/// observations come from several recordings (a bead filmed in two recordings has a
/// row in each).
pub fn predicted_name(observations: &beadfit_core::dataset::Observations, row: usize) -> String {
    let o = observations.as_slice()[row];
    if observations.recording_count() > 1 {
        format!(
            "predicted.{}.{}.{}",
            observations.recording_of(row),
            o.kind.as_str(),
            o.index
        )
    } else {
        format!("predicted.{}.{}", o.kind.as_str(), o.index)
    }
}

/// A seed from a point's coordinates (FNV-1a over their bits): the stream of the
/// per-recording draws at that point, the same whichever thread evaluates it.
fn seed_of(y: &[f64]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for v in y {
        for b in v.to_bits().to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    }
    h
}

/// posterior.json.
#[derive(Debug, Clone, Serialize)]
pub struct PosteriorReport {
    /// beadfit version.
    pub beadfit_version: &'static str,
    /// Study name.
    pub study: String,
    /// Study file.
    pub study_file: PathBuf,
    /// Effective settings (seed included).
    pub settings: SampleSettings,
    /// Summary rows (lp__, parameters, derived quantities).
    pub summary: Vec<SummaryRow>,
    /// Posterior correlations of the parameters (user space).
    pub correlation: Vec<Vec<f64>>,
    /// Diagnostic warnings, each with what to do.
    pub warnings: Vec<String>,
    /// Log-density evaluations (forward simulations).
    pub evaluations: u64,
    /// Rejected proposals whose simulation failed.
    pub rejected_failures: u64,
    /// Where they were (user space), capped.
    pub failure_locations: Vec<Vec<f64>>,
    /// Wall time, s (the fit that starts the walkers included).
    pub wall_time_s: f64,
    /// Wall time of that fit, s (0 for `init = "prior"` and for a resumed run).
    pub fit_time_s: f64,
    /// Wall time of the exact leave-one-recording-out refits (`[sample] loo_refit`), s,
    /// included in `wall_time_s`: each refit is another sampler run, so up to
    /// `loo_refit` (default 5) of them can take several times the posterior's own run.
    pub loo_refit_time_s: f64,
    /// Smallest bulk ESS over the parameters per second of the posterior's own wall time
    /// (`wall_time_s - loo_refit_time_s`; `evaluations` count that run alone too).
    pub min_ess_bulk_per_s: f64,
    /// The draws files.
    pub draws_files: Vec<PathBuf>,
    /// Their CmdStan column names and the dotted names they stand for (also in each file's
    /// `# column` comments), in column order after `lp__,accept_stat__`.
    pub draws_columns: Vec<DrawsColumn>,
    /// The stop rule's last check (with `[sample] target_ess`, the default): where the
    /// run stopped and the ESS, R-hat and autocorrelation time it saw there.
    pub stop_check: Option<crate::sample::StopCheck>,
    /// In `per_recording` mode, leave-one-recording-out cross-validation of the draws
    /// (PSIS-LOO, [`crate::loo`]); its pointwise values are also in loo.csv. `null`
    /// otherwise.
    pub loo: Option<RecordingsLoo>,
    /// Posterior predictive checks of every observation, kind and recording
    /// ([`crate::ppc`]); every observation's also in ppc.csv. `null` when the draws
    /// carry no predictions.
    pub ppc: Option<crate::ppc::PredictiveChecks>,
    /// Where the restitution depends on the impact speed (a rate-dependent contact law or
    /// `[speed_dependence]`): the posterior of e of every contact kind at the slowest,
    /// median and fastest strike ([`posterior_speed_restitution`]). Empty otherwise.
    pub restitution_at_speed: Vec<PosteriorSpeedRestitution>,
}

/// The posterior of the restitution of one kind of contact at one impact speed
/// ([`posterior_speed_restitution`]).
#[derive(Debug, Clone, Serialize)]
pub struct PosteriorSpeedRestitution {
    /// The contacts (1-based; contact N is the wall's) of this kind.
    pub contacts: Vec<usize>,
    /// Relative impact speed, m/s.
    pub speed: f64,
    /// Posterior mean of e.
    pub mean: f64,
    /// Posterior standard deviation.
    pub sd: f64,
    /// 95 % highest-density interval.
    pub hdi95: [f64; 2],
    /// Draws it was computed from (a draw whose collision failed is left out).
    pub draws: usize,
}

/// PSIS-LOO over a study's recordings.
#[derive(Debug, Clone, Serialize)]
pub struct RecordingsLoo {
    /// The recordings, in the order of `pointwise` and of the draws' `log_lik.<r>`.
    pub recordings: Vec<String>,
    /// The recordings whose Pareto shape is above `good_k` and that were not refitted:
    /// their estimates need an exact refit without them (raise `[sample] loo_refit`).
    pub high_k: Vec<String>,
    /// The recordings refitted exactly (`[sample] loo_refit`): their `elpd` and `p` in
    /// `pointwise` are `ln mean_s p(y_r | theta_s)` over draws `theta_s` of a sampler run
    /// without recording `r`, and `lppd_r` minus that (Vehtari, Gelman & Gabry 2017,
    /// section 2.1: the exact leave-one-out density the importance sampling estimates).
    pub refit: Vec<String>,
    /// The importance-sampling estimate of every recording, before any refit (the
    /// same as the estimate without refits; what ArviZ's `loo` reproduces).
    pub psis: crate::loo::Loo,
    /// The estimate. `reff` is the mean over the sampled parameters of their ESS (the
    /// mean's) over the number of draws.
    #[serde(flatten)]
    pub loo: crate::loo::Loo,
}

/// Posterior predictive checks of the draws' `predicted.*` columns ([`crate::ppc`]), or
/// None without them.
fn predictive_checks(
    draws: &crate::sample::diagnostics::Draws,
    post: &Posterior,
    seed: u64,
) -> Option<crate::ppc::PredictiveChecks> {
    let names = draws.names();
    let column = |n: &str| names.iter().position(|m| m == n);
    let observations = &post.observations;
    let predicted: Vec<&[f64]> = (0..observations.len())
        .map(|row| {
            let name = post.names.derived.get(post.alphas.len() + row)?;
            column(name).map(|c| draws.series(c).values())
        })
        .collect::<Option<_>>()?;
    // A sampled noise scale whose column is missing leaves the checks undone, as a
    // missing prediction does.
    let scale: Vec<Option<&[f64]>> = post
        .scale_of
        .iter()
        .map(|s| match s {
            None => Some(None),
            Some(j) => column(&post.names.parameters[*j]).map(|c| Some(draws.series(c).values())),
        })
        .collect::<Option<_>>()?;
    let noise = match post.likelihood {
        Likelihood::Gaussian => crate::ppc::Noise::Gaussian,
        Likelihood::StudentT { nu } => crate::ppc::Noise::StudentT { nu },
    };
    Some(crate::ppc::predictive_checks(
        &post.dataset,
        &predicted,
        &scale,
        noise,
        seed,
    ))
}

/// PSIS-LOO of the draws' `log_lik.<r>` columns, or None without them.
fn recordings_loo(
    draws: &crate::sample::diagnostics::Draws,
    post: &Posterior,
    parameters: &[String],
) -> Option<RecordingsLoo> {
    let pr = post.data.per_recording()?;
    let names = draws.names();
    let column = |n: &str| names.iter().position(|m| m == n);
    let log_lik: Vec<Vec<f64>> = (1..=pr.model().plans().len())
        .map(|r| column(&log_lik_name(r)).map(|c| draws.series(c).values().to_vec()))
        .collect::<Option<_>>()?;
    let total = log_lik.first()?.len();
    let ess: Vec<f64> = parameters
        .iter()
        .filter_map(|p| column(p))
        .map(|c| crate::sample::diagnostics::ess_mean(&draws.series(c)))
        .filter(|e| e.is_finite() && *e > 0.0)
        .collect();
    let reff = if ess.is_empty() || total == 0 {
        1.0
    } else {
        ess.iter().sum::<f64>() / ess.len() as f64 / total as f64
    };
    let loo = crate::loo::psis_loo(&log_lik, reff);
    let recordings: Vec<String> = pr.model().plans().iter().map(|p| p.name.clone()).collect();
    let high_k = recordings
        .iter()
        .zip(&loo.pointwise)
        .filter(|(_, p)| p.pareto_k.is_nan() || p.pareto_k > loo.good_k)
        .map(|(n, _)| n.clone())
        .collect();
    Some(RecordingsLoo {
        recordings,
        high_k,
        refit: Vec::new(),
        psis: loo.clone(),
        loo,
    })
}

/// The posterior without recording `r`'s likelihood, `ln p(theta | y) - ln p(y_r |
/// theta)` (up to a constant): the target of an exact leave-one-recording-out refit. Its
/// blob is the full posterior's, so its draws carry `log_lik.<r>` of the left-out
/// recording.
struct LeaveOut<'a> {
    post: &'a Posterior,
    /// Index of recording `r`'s log likelihood in the blob.
    column: usize,
}

impl LogDensity for LeaveOut<'_> {
    fn dim(&self) -> usize {
        self.post.dim()
    }

    fn blob_len(&self) -> usize {
        self.post.blob_len()
    }

    fn log_density(&self, y: &[f64]) -> Result<Evaluation, LogDensityError> {
        let mut e = self.post.log_density(y)?;
        if e.log_density.is_finite() {
            let ll = e.blob.get(self.column).copied().unwrap_or(f64::NAN);
            e.log_density = if ll.is_finite() {
                e.log_density - ll
            } else {
                f64::NEG_INFINITY
            };
        }
        Ok(e)
    }

    fn user_values(&self, y: &[f64]) -> Vec<f64> {
        self.post.user_values(y)
    }
}

/// Replaces the PSIS-LOO estimates of up to `settings.loo_refit` recordings whose Pareto
/// shape exceeds `settings.loo_refit_k` (default `good_k`), the worst first, by exact
/// refits ([`RecordingsLoo::refit`]). Each refit is a sampler run of the study's
/// settings (seed offset by the recording's number) on [`LeaveOut`], started from a
/// Gaussian ball at the full posterior's mean and sds in the unconstrained space.
fn refit_high_k(
    loo: &mut RecordingsLoo,
    draws: &crate::sample::diagnostics::Draws,
    post: &Posterior,
    settings: &SampleSettings,
    progress: &mut dyn FnMut(&Progress) -> std::ops::ControlFlow<()>,
) -> Result<(), PosteriorError> {
    let threshold = settings.loo_refit_k.unwrap_or(loo.loo.good_k);
    let mut worst: Vec<usize> = (0..loo.recordings.len())
        .filter(|&r| {
            let k = loo.loo.pointwise[r].pareto_k;
            k.is_nan() || k > threshold
        })
        .collect();
    worst.sort_by(|&a, &b| {
        let k = |r: usize| {
            let k = loo.loo.pointwise[r].pareto_k;
            if k.is_nan() {
                f64::INFINITY
            } else {
                k
            }
        };
        k(b).total_cmp(&k(a)).then(a.cmp(&b))
    });
    worst.truncate(settings.loo_refit);
    if worst.is_empty() {
        return Ok(());
    }
    let names = draws.names();
    let column = |n: &str| names.iter().position(|m| m == n);
    // The start: the full posterior's mean and sd of every coordinate, unconstrained.
    let (mut center, mut scale) = (Vec::new(), Vec::new());
    for (name, t) in post.names().parameters.iter().zip(post.transforms()) {
        let values: Vec<f64> = column(name)
            .map(|c| draws.series(c).values().to_vec())
            .unwrap_or_default()
            .into_iter()
            .filter_map(|v| t.to_internal(v).ok())
            .filter(|v| v.is_finite())
            .collect();
        let n = values.len().max(1) as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
        center.push(mean);
        scale.push(if var > 0.0 { var.sqrt() } else { 1e-3 });
    }
    let n_rec = loo.recordings.len();
    let mut pointwise = loo.loo.pointwise.clone();
    for r in worst {
        let leave = LeaveOut {
            post,
            column: post.blob_len() - n_rec + r,
        };
        let mut config = settings.run.clone();
        config.seed = config
            .seed
            .wrapping_add(LOO_REFIT_SEED_STRIDE * (r as u64 + 1));
        let init = Initialization::Ball {
            center: center.clone(),
            scale: scale.clone(),
        };
        let mut storage = MemoryStorage::new(post.names().clone());
        let report = Sampler::new(&leave, config, &init)?.run(&mut storage, &mut *progress)?;
        if report.status != crate::sample::RunStatus::Completed {
            return Err(PosteriorError::Settings {
                path: PathBuf::new(),
                message: format!(
                    "the leave-one-out refit without recording {:?} was interrupted",
                    loo.recordings[r]
                ),
            });
        }
        let refit_draws = storage.draws().ok_or_else(|| PosteriorError::Settings {
            path: PathBuf::new(),
            message: "the leave-one-out refit stored no draws".into(),
        })?;
        let name = log_lik_name(r + 1);
        let held_out: Vec<f64> = refit_draws
            .column(&name)
            .map(|c| refit_draws.series(c).values().to_vec())
            .unwrap_or_default();
        let full: Vec<f64> = column(&name)
            .map(|c| draws.series(c).values().to_vec())
            .unwrap_or_default();
        let log_mean_exp = |x: &[f64]| crate::loo::log_sum_exp(x) - (x.len().max(1) as f64).ln();
        let elpd = log_mean_exp(&held_out);
        pointwise[r] = crate::loo::LooPoint {
            elpd,
            p: log_mean_exp(&full) - elpd,
            pareto_k: pointwise[r].pareto_k,
            refit: true,
        };
        loo.refit.push(loo.recordings[r].clone());
    }
    loo.loo =
        crate::loo::Loo::from_pointwise(pointwise, loo.loo.draws, loo.loo.reff, loo.loo.good_k);
    loo.high_k = loo
        .recordings
        .iter()
        .zip(&loo.loo.pointwise)
        .filter(|(_, p)| !p.refit && (p.pareto_k.is_nan() || p.pareto_k > loo.loo.good_k))
        .map(|(n, _)| n.clone())
        .collect();
    Ok(())
}

/// Seed offset between the exact leave-one-out refits of `refit_high_k` (recording `r`
/// uses the study's seed plus `(r + 1)` times this).
pub const LOO_REFIT_SEED_STRIDE: u64 = 0x9E37_79B9_7F4A_7C15;

/// One column of the draws files.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DrawsColumn {
    /// The CmdStan column name ([`crate::sample::cmdstan::cmdstan_column`]).
    pub column: String,
    /// The name in summary.csv and the study (a target path or a derived quantity).
    pub name: String,
}

/// Start of the ensembles for `init = "fit"`: the Laplace approximation of the posterior at
/// the least-squares optimum, in the unconstrained space `y`; returns its mean and the
/// lower Cholesky factor of its covariance. Every walker is one draw `mean + L z`.
///
/// - Model parameters: `N(y_hat, D C D)` with `C` the fit's correlation matrix and `D` the
///   fit's standard deviations mapped to `y` by the delta method (`sd_y = sd_x / |dx/dy|`),
///   each multiplied by the largest noise-scale start (the fit trusts the sigmas, the
///   sampled scales widen the posterior by about that factor).
/// - Noise scales: centred on the fit's maximum-likelihood scale `s_k = sqrt(chi^2_k / n_k)`
///   with sd `s_k / sqrt(2 n_k)` (`chi^2_k ~ s_k^2 chi^2(n_k)` has variance `2 n_k s_k^4`, so
///   `s_k^2` has sd `s_k^2 sqrt(2 / n_k)`), independent of the parameters.
///
/// Draws from it are close to posterior draws, so a short warmup suffices, and they are
/// dispersed over the posterior's width, which split R-hat needs. A standard deviation that
/// is not finite and positive (a direction the fit's covariance dropped) becomes `1e-3`, and
/// all are clamped to `[1e-8, 1]` in `y`; a correlation matrix that is not positive
/// definite is replaced by the identity. Walkers drawn outside the support are re-drawn by the sampler.
///
/// `noise_scale` must be the scales `post` samples (none for a posterior without them).
pub(crate) fn laplace_start(
    fit: &crate::calibrate::fit::FitReport,
    post: &Posterior,
    study: &Study,
    noise_scale: &[NoiseScale],
) -> (Vec<f64>, nalgebra::DMatrix<f64>) {
    // The study's parameters only: in per_recording mode the fit also lists every
    // recording's nuisances after them, which the posterior integrates out.
    let n_model = post.n_model().min(fit.parameters.len());
    let mut x: Vec<f64> = fit.parameters[..n_model]
        .iter()
        .map(|p| p.estimate)
        .collect();
    let widen = noise_scale
        .iter()
        .map(|s| post.chi_scale(&x, s.kind))
        .fold(1.0_f64, f64::max);
    let mut sds: Vec<f64> = fit.parameters[..n_model]
        .iter()
        .map(|p| widen * p.sd)
        .collect();
    for s in noise_scale {
        let value = post.chi_scale(&x, s.kind);
        let n = post.count(s.kind).max(1) as f64;
        x.push(value);
        sds.push(value / (2.0 * n).sqrt());
    }
    let mean = post.internal(&x).unwrap_or_else(|| {
        let mut start = study.starts();
        start.extend(noise_scale.iter().map(|s| s.prior.median()));
        post.internal(&start).unwrap_or_default()
    });
    let dim = mean.len();
    let sd_y: Vec<f64> = sds
        .iter()
        .zip(post.transforms())
        .zip(&mean)
        .map(|((&sd, t), &y)| {
            let d = t.dx_dy(y).abs();
            let s = if sd.is_finite() && sd > 0.0 && d > 0.0 {
                sd / d
            } else {
                1e-3
            };
            s.clamp(1e-8, 1.0)
        })
        .collect();
    let correlation = nalgebra::DMatrix::from_fn(dim, dim, |i, j| {
        if i == j {
            1.0
        } else if i < n_model && j < n_model {
            fit.correlation
                .get(i)
                .and_then(|r| r.get(j))
                .copied()
                .filter(|c| c.is_finite())
                .unwrap_or(0.0)
        } else {
            0.0
        }
    });
    (mean, gaussian_factor(&sd_y, correlation))
}

/// Lower-triangular `L` with `L L^T = D C D` (`D = diag(sd)`, `C` a correlation matrix):
/// `D` times the Cholesky factor of `C`, or `D` alone when `C` is not positive definite.
pub(crate) fn gaussian_factor(
    sd: &[f64],
    correlation: nalgebra::DMatrix<f64>,
) -> nalgebra::DMatrix<f64> {
    let dim = sd.len();
    let l = correlation
        .cholesky()
        .map(|c| c.l())
        .unwrap_or_else(|| nalgebra::DMatrix::identity(dim, dim));
    nalgebra::DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(sd)) * l
}

/// A draw `mean + L z`, `z ~ N(0, I)` (the walkers' start for `init = "fit"`); `factor` is
/// lower triangular.
pub(crate) fn gaussian_draw(
    mean: Vec<f64>,
    factor: nalgebra::DMatrix<f64>,
) -> impl Fn(&mut crate::sample::SampleRng) -> Vec<f64> + Send + Sync {
    move |rng| {
        let z: Vec<f64> = (0..mean.len())
            .map(|_| rng.sample(rand_distr::StandardNormal))
            .collect();
        (0..mean.len())
            .map(|i| mean[i] + (0..=i).map(|j| factor[(i, j)] * z[j]).sum::<f64>())
            .collect()
    }
}

/// Runs (or resumes) the sampler of a study into `dir`; `progress` sees every iteration.
pub fn run_sample(
    study: &Study,
    dir: &Path,
    resume: bool,
    progress: &mut dyn FnMut(&Progress) -> std::ops::ControlFlow<()>,
) -> Result<PosteriorReport, PosteriorError> {
    let t0 = Instant::now();
    let settings = SampleSettings::from_study(study)?;
    let mut post =
        Posterior::new(study, settings.likelihood)?.with_noise_scales(&settings.noise_scale)?;
    std::fs::create_dir_all(dir).map_err(|source| beadfit_core::output::OutputError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let checkpoint_path = dir.join("checkpoint.json");
    // The point the per-recording searches start from (PerRecording::sample_near):
    // saved with the run, so that a resumed run evaluates the same log density.
    let near_path = dir.join("recordings_start.json");
    if resume && post.data.per_recording().is_some() {
        if let Ok(text) = std::fs::read_to_string(&near_path) {
            let x: Vec<f64> =
                serde_json::from_str(&text).map_err(|e| PosteriorError::Settings {
                    path: near_path.clone(),
                    message: e.to_string(),
                })?;
            post.sample_near(&x);
        }
    }
    let mut storage = CmdStanCsv::new(dir, "draws_chain", study.name(), post.names().clone())?;
    let mut fit_time_s = 0.0;
    let report: RunReport = if resume {
        let cp = Checkpoint::load(&checkpoint_path)?;
        let mut s = Sampler::from_checkpoint(&post, cp)?.with_checkpoint_file(&checkpoint_path);
        s.run(&mut storage, &mut *progress)?
    } else {
        let (draw, draw_fit);
        let init = match settings.init {
            InitKind::Fit => {
                let fit = run_fit(study)?;
                fit_time_s = t0.elapsed().as_secs_f64();
                let (mean, factor) = laplace_start(&fit, &post, study, &settings.noise_scale);
                if post.data.per_recording().is_some() {
                    let near = post.external(&mean);
                    beadfit_core::output::write_json_atomic(&near_path, &near)?;
                    post.sample_near(&near);
                }
                draw_fit = gaussian_draw(mean, factor);
                Initialization::Draw(&draw_fit)
            }
            InitKind::Prior => {
                let priors: Vec<crate::prior::Prior> = study
                    .parameters
                    .iter()
                    .map(|p| p.prior.clone())
                    .chain(settings.noise_scale.iter().map(|s| s.prior.clone()))
                    .collect();
                let transforms = post.transforms().to_vec();
                draw = move |rng: &mut crate::sample::SampleRng| {
                    priors
                        .iter()
                        .zip(&transforms)
                        .map(|(p, t)| t.to_internal(p.sample(rng)).unwrap_or(0.0))
                        .collect::<Vec<f64>>()
                };
                Initialization::Draw(&draw)
            }
        };
        let mut s = Sampler::new(&post, settings.run.clone(), &init)?
            .with_checkpoint_file(&checkpoint_path);
        s.run(&mut storage, &mut *progress)?
    };
    let files: Vec<PathBuf> = (0..settings.run.chains)
        .map(|c| dir.join(format!("draws_chain_{c}.csv")))
        .collect();
    if report.status != crate::sample::RunStatus::Completed {
        return Err(PosteriorError::Settings {
            path: study.path.clone(),
            message: "the run was interrupted; continue it with --resume".into(),
        });
    }
    let run = read_cmdstan_csv(&files)?;
    let thresholds = DiagnosticThresholds::for_run(&report.config);
    let mut summary = summarize(&run.draws, &thresholds);
    // Diagnostics warn about the sampled parameters and the restitution coefficients;
    // a predicted observation that the data pin is not something to act on.
    summary.warnings.retain(|w| {
        w.quantity()
            .is_none_or(|q| !q.starts_with("predicted.") && !q.starts_with("log_lik."))
    });
    summary
        .warnings
        .extend(run_warnings(&report.chains, &thresholds));
    write_summary_file(&summary.rows, &dir.join("summary.csv"))?;
    let parameter_names = post.names().parameters.clone();
    let np = parameter_names.len();
    let names = run.draws.names().to_vec();
    let cols: Vec<Vec<f64>> = parameter_names
        .iter()
        .map(|t| {
            let c = names.iter().position(|n| n == t).unwrap_or(0);
            run.draws.series(c).values().to_vec()
        })
        .collect();
    let correlation = (0..np)
        .map(|i| (0..np).map(|j| corr(&cols[i], &cols[j])).collect())
        .collect();
    // One log-density evaluation per walker per iteration (plus initialization).
    let walkers = report.config.effective_walkers(np) as u64;
    let evaluations = report
        .chains
        .iter()
        .map(|c| (c.warmup.iterations + c.sampling.iterations) * walkers)
        .sum();
    let rejected_failures = report
        .chains
        .iter()
        .map(|c| c.warmup.rejected_failures + c.sampling.rejected_failures)
        .sum();
    let failure_locations = report
        .chains
        .iter()
        .flat_map(|c| c.failures.iter().map(|f| post.external(&f.point)))
        .take(100)
        .collect();
    let mut loo = recordings_loo(&run.draws, &post, &parameter_names);
    let refit_start = Instant::now();
    if let Some(l) = &mut loo {
        refit_high_k(l, &run.draws, &post, &settings, progress)?;
    }
    let loo_refit_time_s = refit_start.elapsed().as_secs_f64();
    if let Some(l) = &loo {
        let mut csv = String::from("recording,elpd_loo,p_loo,pareto_k,refit\n");
        for (name, p) in l.recordings.iter().zip(&l.loo.pointwise) {
            csv.push_str(&format!(
                "{name},{},{},{},{}\n",
                p.elpd,
                p.p,
                p.pareto_k,
                u8::from(p.refit)
            ));
        }
        beadfit_core::output::write_file_atomic(&dir.join("loo.csv"), csv.as_bytes())?;
    }
    let ppc = predictive_checks(&run.draws, &post, settings.run.seed);
    if let Some(c) = &ppc {
        beadfit_core::output::write_file_atomic(&dir.join("ppc.csv"), c.csv().as_bytes())?;
    }
    let restitution_at_speed = posterior_speed_restitution(&run.draws, &post, study);
    let wall = t0.elapsed().as_secs_f64();
    let min_ess = summary
        .rows
        .iter()
        .filter(|r| parameter_names.contains(&r.name))
        .map(|r| r.ess_bulk)
        .fold(f64::INFINITY, f64::min);
    let out = PosteriorReport {
        beadfit_version: beadfit_core::VERSION,
        study: study.name().to_string(),
        study_file: study.path.clone(),
        settings,
        summary: summary.rows,
        correlation,
        warnings: summary
            .warnings
            .iter()
            .map(|w| format!("{} — {}", w.message(), w.suggestion()))
            .collect(),
        evaluations,
        rejected_failures,
        failure_locations,
        wall_time_s: wall,
        fit_time_s,
        loo_refit_time_s,
        min_ess_bulk_per_s: min_ess / (wall - loo_refit_time_s),
        draws_files: files,
        draws_columns: post
            .names()
            .all()
            .map(|n| DrawsColumn {
                column: crate::sample::cmdstan::cmdstan_column(n),
                name: n.clone(),
            })
            .collect(),
        stop_check: report.stop_check.clone(),
        loo,
        ppc,
        restitution_at_speed,
    };
    beadfit_core::output::write_json_atomic(&dir.join("posterior.json"), &out)?;
    Ok(out)
}

/// The posterior of e(V) where the restitution depends on the impact speed (a law that is
/// not scale-free, such as Kuwabara-Kono's or the standard linear solid, or a setup with
/// `[speed_dependence]`; docs/model.md "Contact law", restitution of the viscoelastic laws):
/// e of every distinct contact kind in a two-body collision
/// ([`crate::calibrate::fit::restitution_at`]) at every draw's setup parameters, at the
/// speeds the fit reports ([`crate::calibrate::fit::report_speeds`] of the recordings'
/// posterior-mean striker speeds, in `per_recording` mode; else the setup's striker
/// speed). Each draw is independent of the others, so the draws run in parallel with
/// results that do not depend on the number of threads. Empty for a scale-free law.
pub fn posterior_speed_restitution(
    draws: &crate::sample::diagnostics::Draws,
    post: &Posterior,
    study: &Study,
) -> Vec<PosteriorSpeedRestitution> {
    use rayon::prelude::*;
    let setup = post.data.setup();
    if !crate::calibrate::fit::restitution_depends_on_speed(setup) {
        return Vec::new();
    }
    let names = draws.names();
    let column = |n: &str| names.iter().position(|m| m == n);
    let recording_speeds: Vec<f64> = post.data.per_recording().map_or_else(Vec::new, |pr| {
        pr.model()
            .plans()
            .iter()
            .filter_map(|p| column(&format!("recording.{}.striker_velocity", p.name)))
            .map(|c| crate::sample::diagnostics::mean(draws.series(c).values()))
            .collect()
    });
    let speeds =
        crate::calibrate::fit::report_speeds(recording_speeds, setup.spec().striker.velocity);
    let targets = study.setup_targets();
    let Some(cols) = targets
        .iter()
        .map(|t| column(t).map(|c| draws.series(c).values().to_vec()))
        .collect::<Option<Vec<Vec<f64>>>>()
    else {
        return Vec::new();
    };
    let n = cols.first().map_or(0, Vec::len);
    // Per draw, per speed: e of each contact kind (None where a collision failed).
    let per_draw: Vec<Vec<Option<Vec<beadfit_model::restitution::ContactRestitution>>>> = (0..n)
        .into_par_iter()
        .map(|d| {
            let values: Vec<f64> = cols.iter().map(|c| c[d]).collect();
            speeds
                .iter()
                .map(|&v| crate::calibrate::fit::restitution_at(setup, &targets, &values, v))
                .collect()
        })
        .collect();
    let mut out = Vec::new();
    for (j, &speed) in speeds.iter().enumerate() {
        // The kinds (which contacts share m*, A and the damping parameter) are those of
        // the first draw that gives them; a draw that groups the contacts otherwise is
        // left out with the failed ones.
        let Some(kinds) = per_draw.iter().find_map(|d| d[j].clone()) else {
            continue;
        };
        for (k, kind) in kinds.iter().enumerate() {
            let e: Vec<f64> = per_draw
                .iter()
                .filter_map(|d| d[j].as_ref())
                .filter(|r| r.len() == kinds.len() && r[k].contacts == kind.contacts)
                .map(|r| r[k].e)
                .filter(|e| e.is_finite())
                .collect();
            if e.is_empty() {
                continue;
            }
            let (lo, hi) = crate::sample::diagnostics::hdi(&e, 0.95);
            out.push(PosteriorSpeedRestitution {
                contacts: kind.contacts.clone(),
                speed,
                mean: crate::sample::diagnostics::mean(&e),
                sd: crate::sample::diagnostics::sd(&e),
                hdi95: [lo, hi],
                draws: e.len(),
            });
        }
    }
    out
}

fn corr(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len()) as f64;
    if n < 2.0 {
        return f64::NAN;
    }
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    sab / (saa * sbb).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn run_of(text: &str, init: InitKind) -> Result<RunConfig, String> {
        let spec: SampleSpec = toml::from_str(text).map_err(|e| e.to_string())?;
        study_run(&SampleSpec { init, ..spec })
    }

    #[test]
    fn a_minimal_sample_table_gets_the_validated_study_defaults() {
        let run = run_of("", InitKind::Fit).unwrap();
        assert_eq!(run.warmup, STUDY_WARMUP_FIT);
        assert_eq!(run.steps, STUDY_MAX_STEPS);
        assert_eq!(run.stop, Some(crate::sample::StopRule::default()));
        use crate::sample::Move;
        assert_eq!(
            run.moves,
            vec![
                Move::differential_evolution().with_weight(0.4),
                Move::stretch(2.0).with_weight(0.1),
                Move::independence().with_weight(0.5),
            ]
        );
        assert_eq!(
            run_of("", InitKind::Prior).unwrap().warmup,
            STUDY_WARMUP_PRIOR
        );
    }

    #[test]
    fn what_a_sample_table_names_is_kept() {
        // A fixed length (the shipped studies) stays fixed.
        let run = run_of("warmup = 100\nsteps = 1200", InitKind::Fit).unwrap();
        assert_eq!((run.warmup, run.steps, run.stop), (100, 1200, None));
        // A target with a fixed maximum.
        let run = run_of("steps = 5000\ntarget_ess = 2000", InitKind::Fit).unwrap();
        assert_eq!(run.steps, 5000);
        assert_eq!(run.stop.unwrap().target_ess, 2000.0);
        // target_ess = 0: all steps.
        assert_eq!(run_of("target_ess = 0", InitKind::Fit).unwrap().stop, None);
        let run = run_of("moves = [{ kind = \"stretch\" }]", InitKind::Fit).unwrap();
        assert_eq!(run.moves, vec![crate::sample::Move::default()]);
        // A full stop table.
        let run = run_of(
            "stop = { target_ess = 500, check_every = 50 }",
            InitKind::Fit,
        )
        .unwrap();
        let stop = run.stop.unwrap();
        assert_eq!((stop.target_ess, stop.check_every), (500.0, 50));
    }

    #[test]
    fn a_misspelt_or_mistyped_sample_key_is_refused_when_the_study_is_read() {
        let err = toml::from_str::<SampleSpec>("chain = 4")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("chain") && err.contains("unknown field"),
            "{err}"
        );
        let err = toml::from_str::<SampleSpec>("steps = \"many\"")
            .unwrap_err()
            .to_string();
        assert!(err.contains("steps") || err.contains("line 1"), "{err}");
        // Integers where a number is asked for are numbers.
        let spec: SampleSpec = toml::from_str("target_ess = 500\nloo_refit_k = 1").unwrap();
        assert_eq!(
            (spec.target_ess, spec.loo_refit_k),
            (Some(500.0), Some(1.0))
        );
    }

    #[test]
    fn a_bad_target_is_refused_with_its_value() {
        let err = run_of("target_ess = -3", InitKind::Fit).unwrap_err();
        assert!(err.contains("target_ess = -3"), "{err}");
        let err = run_of("target_ess = 0\nstop = { check_every = 5 }", InitKind::Fit).unwrap_err();
        assert!(err.contains("give one of them"), "{err}");
    }

    #[test]
    fn the_gaussian_factor_reproduces_the_covariance_d_c_d() {
        let corr = nalgebra::DMatrix::from_row_slice(2, 2, &[1.0, 0.5, 0.5, 1.0]);
        let l = gaussian_factor(&[2.0, 3.0], corr);
        assert_eq!(l[(0, 1)], 0.0, "lower triangular");
        let cov = &l * l.transpose();
        // D C D = [[4, 0.5 * 2 * 3], [3, 9]].
        for (got, want) in cov.iter().zip([4.0, 3.0, 3.0, 9.0]) {
            assert!((got - want).abs() < 1e-12, "{cov}");
        }
        // Not positive definite (|rho| > 1): the correlations are dropped, the sds kept.
        let bad = nalgebra::DMatrix::from_row_slice(2, 2, &[1.0, 1.5, 1.5, 1.0]);
        let l = gaussian_factor(&[2.0, 3.0], bad);
        assert_eq!(
            l,
            nalgebra::DMatrix::from_row_slice(2, 2, &[2.0, 0.0, 0.0, 3.0])
        );
    }

    #[test]
    fn gaussian_draws_have_the_requested_mean_and_covariance() {
        let corr = nalgebra::DMatrix::from_row_slice(2, 2, &[1.0, -0.8, -0.8, 1.0]);
        let draw = gaussian_draw(vec![1.0, -2.0], gaussian_factor(&[0.5, 2.0], corr));
        let mut rng = crate::sample::SampleRng::seed_from_u64(7);
        let n = 40_000;
        let xs: Vec<Vec<f64>> = (0..n).map(|_| draw(&mut rng)).collect();
        let mean = |i: usize| xs.iter().map(|x| x[i]).sum::<f64>() / n as f64;
        let (m0, m1) = (mean(0), mean(1));
        let cov = |i: usize, j: usize, mi: f64, mj: f64| {
            xs.iter().map(|x| (x[i] - mi) * (x[j] - mj)).sum::<f64>() / (n - 1) as f64
        };
        // Standard errors: sd / sqrt(n) for the means (0.0025, 0.01), about
        // sqrt((1 + rho^2) / n) sd_i sd_j for the covariances (<= 0.6 %).
        assert!((m0 - 1.0).abs() < 4.0 * 0.5 / (n as f64).sqrt(), "{m0}");
        assert!((m1 + 2.0).abs() < 4.0 * 2.0 / (n as f64).sqrt(), "{m1}");
        assert!((cov(0, 0, m0, m0) - 0.25).abs() < 0.25 * 0.03);
        assert!((cov(1, 1, m1, m1) - 4.0).abs() < 4.0 * 0.03);
        assert!((cov(0, 1, m0, m1) + 0.8).abs() < 0.8 * 0.03);
    }
}
