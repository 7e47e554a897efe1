//! The study file (TOML): the one input a user writes to calibrate a material.
//!
//! ```toml
//! name = "ptfe_chain"
//! setup = "../data/reference/ptfe_chain/setup.toml"        # paths relative to this file
//! observations = "../data/reference/ptfe_chain/observations.csv"
//! [[parameter]]
//! target = "material.ptfe.youngs_modulus"    # any numeric field of the setup, by path
//! bounds = [1.0e8, 1.0e10]
//! start = 1.0e9                               # optional; default: the prior's median
//! prior = { distribution = "lognormal", median = 1.0e9, sigma = 1.0 }
//! [[parameter]]
//! target = "damping.ptfe.ptfe.alpha"
//! bounds = [0.0, 1.0]
//! prior = { distribution = "uniform" }
//! [[parameter]]
//! target = "striker.velocity"                 # nuisance: measured with scatter
//! prior = { distribution = "normal", mean = 1.29, sd = 0.11 }
//! [fit]    # solver settings, documented defaults
//! [sample] # MCMC settings
//! ```
//!
//! [`Study::from_path`] reads and checks everything once: paths, the setup, the
//! observations, every target, bound, start and prior, and that the setup can produce
//! every observation at the start point.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::calibrate::solver::SolverSettings;
use crate::data_model::DataModel;
use crate::prior::{Prior, PriorError, PriorSpec};
use crate::recordings::{RecordingsConfig, RecordingsError, RecordingsSpec};
use crate::transform::Scaling;
use beadfit_core::dataset::{
    correlations_path_for, read_correlations, read_observations, read_windows, windows_path_for,
    DatasetError, ObservationKind, Observations,
};
use beadfit_core::file::FileError;
use beadfit_core::paths::resolve;
use beadfit_model::forward::{ForwardError, ForwardModel, Sampling};
use beadfit_model::setup::{Setup, SetupError};

/// A refused study.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    /// The file could not be read, is not TOML of the study file's shape, or a key's
    /// value is not allowed.
    #[error(transparent)]
    File(#[from] beadfit_core::file::FileError),
    /// The setup file named by the study is refused.
    #[error("setup of study {study}: {source}")]
    Setup {
        /// The study file.
        study: PathBuf,
        /// The cause.
        source: SetupError,
    },
    /// The observations file is refused.
    #[error("observations of study {study}: {source}")]
    Observations {
        /// The study file.
        study: PathBuf,
        /// The cause.
        source: DatasetError,
    },
    /// A parameter's prior is refused.
    #[error("{path}: key `parameter[{index}].prior` ({target}): {source}")]
    Prior {
        /// The study file.
        path: PathBuf,
        /// 1-based parameter number.
        index: usize,
        /// Its target.
        target: String,
        /// The cause.
        source: PriorError,
    },
    /// The setup cannot produce an observation at the start point.
    #[error("{path}: the setup cannot produce the observation {kind} at index {index} (data row {row} of the observations): {reason}")]
    Unproducible {
        /// The study file.
        path: PathBuf,
        /// Kind.
        kind: String,
        /// Index.
        index: usize,
        /// 1-based data row of observations.csv.
        row: usize,
        /// Why.
        reason: String,
    },
    /// The `[recordings]` table or its strikes file is refused.
    #[error("{path}: {source}")]
    Recordings {
        /// The study file.
        path: PathBuf,
        /// The cause.
        source: RecordingsError,
    },
    /// A recording whose observations the model cannot produce at the start point.
    #[error("{path}: recording {recording:?}: {reason}")]
    Recording {
        /// The study file.
        path: PathBuf,
        /// The recording.
        recording: String,
        /// Why.
        reason: String,
    },
    /// The forward model cannot be built or evaluated at the start.
    #[error("{path}: {source}")]
    Forward {
        /// The study file.
        path: PathBuf,
        /// The cause.
        source: ForwardError,
    },
}

/// Whether a target is a Tsuji alpha (a pair's or the wall's), whose restitution
/// coefficient the fit and the posterior report (`e(alpha)`, the same at every speed).
/// Kuwabara-Kono's gamma gives an `e` that depends on the pair and the impact speed:
/// `beadfit restitution --setup` tabulates it. A speed exponent of an alpha is not one.
pub fn is_tsuji_alpha(target: &str) -> bool {
    !target.starts_with("speed_exponent.") && target.ends_with(".alpha")
}

/// One calibrated parameter as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParameterSpec {
    /// Dotted path of a numeric setup field (see [`Setup::get`]).
    pub target: String,
    /// Bounds `[lower, upper]`; default: the prior's support.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bounds: Option<[f64; 2]>,
    /// Start of the fit; default: the prior's median.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start: Option<f64>,
    /// Prior distribution.
    pub prior: PriorSpec,
    /// Internal scaling: `"log"` or `"linear"`; default log for moduli and densities and
    /// for lognormal priors, linear otherwise (and for speed exponents).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<ScaleChoice>,
    /// A systematic: a quantity the data cannot reveal (the pixel size's error
    /// `observables.displacement_scale`, a bead's radius or density, the wall's modulus,
    /// the sensor bead's material), known only through its prior. The fit reports the
    /// share of every other parameter's variance it carries ([`crate::calibrate::fit::SystematicShare`]).
    /// Default false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub systematic: bool,
}

/// Internal scaling of a parameter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScaleChoice {
    /// ln x.
    Log,
    /// (x - centre) / scale.
    Linear,
}

/// How the fit runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FitMode {
    /// All parameters together against all observations (default).
    #[default]
    Joint,
    /// The paper's order: moduli (with the striker speed and other nuisances) from
    /// arrival times and wave speed, then same-material alphas (and the wall's) from peak
    /// forces, then interface alphas from displacement peaks; each stage holds the other
    /// parameters at their current values. The covariance is then computed from the
    /// full Jacobian at the final point.
    Sequential,
}

/// Default number of fit starts. One start from the prior's centre stopped in a local
/// minimum on 1 of 40 PTFE virtual experiments (reduced chi-square 742) and on nylon
/// virtual experiments (chi-square 116 against 84 at the truth); 8 found the global one on
/// all of them.
pub const DEFAULT_STARTS: usize = 8;

/// `[fit]` settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FitSettings {
    /// `"joint"` (default) or `"sequential"`.
    pub mode: FitMode,
    /// Number of starts: the study's start (the parameters' `start`, else their prior
    /// medians) plus `starts - 1` draws from the priors (seeded by `seed`), fitted in
    /// parallel; the best fit is kept, and [`crate::calibrate::fit::FitReport`] warns when
    /// the study's start stopped in a local minimum or only one start reached the best.
    /// Default [`DEFAULT_STARTS`]; 1 fits from the study's start only.
    pub starts: usize,
    /// Seed of the start draws. Default 1.
    pub seed: u64,
    /// Run the derivative-free Nelder-Mead fallback (then one more LM fit) when the
    /// Levenberg-Marquardt fit does not converge. Default true.
    pub fallback: bool,
    /// Sequential mode: most sweeps over the stages. Default 100.
    pub max_sweeps: usize,
    /// Sequential mode: stop when a sweep moves no parameter by more than this many of its
    /// stage standard deviations. Default 0.01.
    pub sequential_tolerance: f64,
    /// Include informative priors as residuals (penalized least squares: a MAP estimate).
    /// Default true; without them a nuisance such as the striker speed can be degenerate
    /// with the modulus.
    pub prior_residuals: bool,
    /// Solver settings (`[fit.solver]`). beadfit's default differs from the solver's in
    /// one field: the finite-difference step is `relative_step = 1e-4` (internal units)
    /// instead of sqrt(eps), because a simulation's output carries noise at the level of
    /// the integrator's tolerance (adaptive step sequences change discontinuously with
    /// the parameters) and sampled observables are piecewise smooth; a step of sqrt(eps)
    /// would differentiate that noise.
    pub solver: SolverSettings,
    /// The covariance's Jacobian is evaluated again at the optimum by central
    /// differences with steps of this many of each parameter's standard errors (from the
    /// LM's last Jacobian; at least `relative_step` in internal units): the Laplace
    /// covariance is the objective's curvature over the width it describes, not at the
    /// scale of the integrator's tolerance noise and of the sampled operator's kinks.
    /// On data from an independent model the forward-difference Jacobian at
    /// `relative_step = 1e-4` gave striker-speed sds 0.31 to 1.4 times those of central
    /// steps (one error of -7.7 sd over 60 fits). 0 keeps the LM's last Jacobian.
    /// Default [`DEFAULT_COVARIANCE_STEP_SDS`].
    pub covariance_step_sds: f64,
    /// In `per_recording` mode, move the least-squares fit to the log marginal
    /// likelihood's mode and report that function's curvature
    /// ([`crate::calibrate::marginal`]): the Laplace approximation of the posterior the
    /// sampler draws from. Default true; false reports the least-squares fit (its point
    /// fits noise-free data back exactly; its curvature of the phase windows' rows is
    /// too small, up to twice the posterior's sd of E on the PTFE reference).
    pub marginal_mode: bool,
}

/// Default [`FitSettings::covariance_step_sds`].
pub const DEFAULT_COVARIANCE_STEP_SDS: f64 = 0.1;

/// The default solver settings of a study (see [`FitSettings::solver`]).
pub fn default_study_solver() -> SolverSettings {
    SolverSettings {
        relative_step: Some(1e-4),
        ..SolverSettings::default()
    }
}

impl Default for FitSettings {
    fn default() -> Self {
        FitSettings {
            mode: FitMode::Joint,
            starts: DEFAULT_STARTS,
            seed: 1,
            fallback: true,
            max_sweeps: 100,
            sequential_tolerance: 0.01,
            prior_residuals: true,
            solver: default_study_solver(),
            covariance_step_sds: DEFAULT_COVARIANCE_STEP_SDS,
            marginal_mode: true,
        }
    }
}

/// How the ensembles start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum InitKind {
    /// Draws of the Laplace approximation at the least-squares optimum (default).
    #[default]
    Fit,
    /// Draws from the priors.
    Prior,
}

/// `[sample]` as written: every key optional. A key left out takes the study's default
/// ([`crate::posterior::SampleSettings::from_study`] fills them: the studies' move
/// mixture, warmup from the start, a stop rule on a maximum of steps), the others the
/// sampler's ([`crate::sample::config::RunConfig`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SampleSpec {
    /// The likelihood (default Gaussian; `{ kind = "student_t", nu = 4 }`).
    pub likelihood: crate::data_model::Likelihood,
    /// The start (default `fit`).
    pub init: InitKind,
    /// Noise scales: observation kind to the scale's prior (default none).
    pub noise_scale: std::collections::BTreeMap<String, PriorSpec>,
    /// The stop rule's target bulk ESS (0: all `steps` run).
    pub target_ess: Option<f64>,
    /// Recordings refitted exactly for leave-one-out (default
    /// [`crate::posterior::DEFAULT_LOO_REFIT`]).
    pub loo_refit: Option<i64>,
    /// The Pareto shape above which a recording is refitted (default: the draws'
    /// `good_k`).
    pub loo_refit_k: Option<f64>,
    /// Independent ensembles.
    pub chains: Option<usize>,
    /// Walkers per ensemble.
    pub walkers: Option<usize>,
    /// Warmup iterations.
    pub warmup: Option<u64>,
    /// Sampling iterations (a maximum under the stop rule).
    pub steps: Option<u64>,
    /// Thinning of the stored draws.
    pub thin: Option<u64>,
    /// Seed of the run.
    pub seed: Option<u64>,
    /// The move mixture.
    pub moves: Option<Vec<crate::sample::Move>>,
    /// Iterations between checkpoints.
    pub checkpoint_every: Option<u64>,
    /// Attempts to place each walker at a finite density.
    pub max_init_attempts: Option<u32>,
    /// Failed evaluations recorded in full.
    pub max_failure_records: Option<usize>,
    /// The stop rule's settings.
    pub stop: Option<crate::sample::StopRule>,
}

/// A study file as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudySpec {
    /// Study name (the report folder's name).
    pub name: String,
    /// Setup file, relative to the study file.
    pub setup: PathBuf,
    /// Observations file, relative to the study file.
    pub observations: PathBuf,
    /// Calibrated parameters.
    #[serde(rename = "parameter")]
    pub parameters: Vec<ParameterSpec>,
    /// How the measurement sampled the motion (default: the paper's camera).
    #[serde(default)]
    pub sampling: Sampling,
    /// Fit settings.
    #[serde(default)]
    pub fit: FitSettings,
    /// MCMC settings (`[sample]`), read by the sampler; checked when the study is read.
    #[serde(default)]
    pub sample: SampleSpec,
    /// What the report shows beside the posterior (`beadfit study`).
    #[serde(default)]
    pub report: ReportTable,
    /// How the recordings are modelled (`[recordings]`; default: one strike filmed
    /// everywhere). See [`crate::recordings`].
    #[serde(default)]
    pub recordings: RecordingsSpec,
    /// Which observations enter (`use = ["arrival_time_s", "peak_force_n",
    /// "peak_displacement_m:22-23"]`): a kind, optionally with a 1-based index or an
    /// inclusive index range. Default: every row of the file but the times to peak
    /// ([`default_use`]).
    #[serde(default, rename = "use", skip_serializing_if = "Option::is_none")]
    pub use_observations: Option<Vec<String>>,
    /// The correlations between the observations' errors
    /// ([`beadfit_core::dataset::read_correlations`]): `true` or absent (default) reads
    /// the observations' companion file ([`correlations_path_for`]) when it exists, a
    /// path (relative to the study file) reads that file and requires it, `false`
    /// treats the observations as independent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub correlations: Option<CorrelationsChoice>,
}

/// The study's `correlations` key.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum CorrelationsChoice {
    /// `true`: the companion file if present; `false`: none.
    Use(bool),
    /// This file.
    File(PathBuf),
}

/// The default selection of observations: every row but the `time_to_peak_s` ones.
/// `beadfit observe` gives a time to peak for every filmed bead whose displacement peak
/// is significant, and that operator jumps wherever two maxima of a trace are close in
/// height (the reflection and the incident pulse, a breather's oscillations): a step in
/// the likelihood that no curvature-based method represents (on nylon virtual
/// experiments, keeping them put alpha up to 84 sd from its truth). A study that wants
/// them names them in `use`.
pub fn default_use() -> Vec<String> {
    ObservationKind::ALL
        .iter()
        .filter(|k| **k != ObservationKind::TimeToPeak)
        .map(|k| k.as_str().to_string())
        .collect()
}

/// One entry of `use`: a kind and an inclusive 1-based index range.
fn parse_use(entry: &str) -> Result<(ObservationKind, [usize; 2]), String> {
    let (kind, range) = match entry.split_once(':') {
        Some((k, r)) => (k, Some(r)),
        None => (entry, None),
    };
    let kind: ObservationKind = kind.trim().parse().map_err(|_| {
        format!(
            "unknown kind {kind:?} (kinds: {})",
            ObservationKind::ALL
                .iter()
                .map(|k| k.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        )
    })?;
    let Some(range) = range else {
        return Ok((kind, [0, usize::MAX]));
    };
    let num = |t: &str| {
        t.trim()
            .parse::<usize>()
            .map_err(|_| format!("index {t:?} is not a whole number"))
    };
    let [a, b] = match range.split_once('-') {
        Some((a, b)) => [num(a)?, num(b)?],
        None => [num(range)?; 2],
    };
    if a > b {
        return Err(format!("range {a}-{b} is empty (need first <= last)"));
    }
    Ok((kind, [a, b]))
}

/// `[report]` of a study: inputs of the report that the calibration itself does not
/// need. Paths are relative to the study file; every key is optional.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReportTable {
    /// Measured displacement traces (traces.csv) for the waterfall figures.
    pub traces: Option<PathBuf>,
    /// Truth of a virtual experiment (truth.json of `beadfit synth`).
    pub truth: Option<PathBuf>,
    /// The paper's numbers (data/published/exp_mech_2014.csv).
    pub published: Option<PathBuf>,
    /// The paper's configuration name in that file (e.g. `ptfe_chain`).
    pub configuration: Option<String>,
}

/// One checked parameter.
#[derive(Debug, Clone)]
pub struct Parameter {
    /// Setup path.
    pub target: String,
    /// Bounds (finite or infinite).
    pub bounds: [f64; 2],
    /// Start value.
    pub start: f64,
    /// Prior (truncated to the bounds).
    pub prior: Prior,
    /// Internal scaling.
    pub scaling: Scaling,
    /// A systematic ([`ParameterSpec::systematic`]).
    pub systematic: bool,
}

/// A checked study. Its likelihood is built from its setup and observations when it is
/// read ([`Study::data_model`]): change a loaded study through [`Study::with_observations`]
/// or [`Study::with_setup`], which rebuild it, not by writing those fields.
#[derive(Debug, Clone)]
pub struct Study {
    /// As written.
    pub spec: StudySpec,
    /// The study file.
    pub path: PathBuf,
    /// The setup (nominal).
    pub setup: Setup,
    /// The observations.
    pub observations: Observations,
    /// The parameters: the `[[parameter]]`s (setup fields), then the protocol's shared
    /// parameters in `per_recording` mode ([`crate::recordings::RecordingsConfig::shared`]).
    pub parameters: Vec<Parameter>,
    /// The checked `[recordings]` table in `per_recording` mode.
    pub recordings: Option<RecordingsConfig>,
    /// The correlations file read (None: the observations are independent).
    pub correlations_file: Option<PathBuf>,
    /// How the data relate to the model, built once from the fields above when the study
    /// is loaded ([`Study::data_model`]; [`Study::with_observations`] and
    /// [`Study::with_setup`] rebuild it).
    data_model: DataModel,
}

/// The study's `[[parameter]]`s, checked: each target a numeric field of the setup named
/// once, its bounds, prior, start and scaling.
fn setup_parameters(
    spec: &StudySpec,
    path: &Path,
    setup: &Setup,
) -> Result<Vec<Parameter>, StudyError> {
    let invalid = |key: String, value: String, reason: &str| {
        StudyError::from(FileError::invalid(path, key, value, reason))
    };
    if spec.parameters.is_empty() {
        return Err(invalid(
            "parameter".into(),
            "[]".into(),
            "at least one [[parameter]] is required",
        ));
    }
    let mut parameters = Vec::with_capacity(spec.parameters.len());
    for (i, p) in spec.parameters.iter().enumerate() {
        let key = |f: &str| format!("parameter[{}].{f}", i + 1);
        if spec.parameters[..i].iter().any(|q| q.target == p.target) {
            return Err(invalid(
                key("target"),
                format!("\"{}\"", p.target),
                "calibrated twice",
            ));
        }
        setup
            .get(&p.target)
            .map_err(|e| invalid(key("target"), format!("\"{}\"", p.target), &e.to_string()))?;
        if let Some([lo, hi]) = p.bounds {
            if lo.is_nan() || hi.is_nan() || lo >= hi {
                return Err(invalid(
                    key("bounds"),
                    format!("[{lo}, {hi}]"),
                    "need lower < upper",
                ));
            }
        }
        let prior = Prior::new(p.prior.clone(), p.bounds).map_err(|source| StudyError::Prior {
            path: path.to_path_buf(),
            index: i + 1,
            target: p.target.clone(),
            source,
        })?;
        let (lo, hi) = prior.support();
        let start = p.start.unwrap_or_else(|| prior.median());
        if !(start.is_finite() && start > lo && start < hi) {
            return Err(invalid(
                key("start"),
                format!("{start}"),
                &format!("the start must lie strictly inside the bounds ({lo}, {hi})"),
            ));
        }
        let scaling = match p.scale {
            Some(ScaleChoice::Log) => Scaling::Log,
            Some(ScaleChoice::Linear) => Scaling::Linear,
            None => {
                // (A speed exponent of a modulus is a signed number.)
                let positive_kind = !p.target.starts_with("speed_exponent.")
                    && (p.target.ends_with("youngs_modulus") || p.target.ends_with("density"));
                if positive_kind || matches!(p.prior, PriorSpec::LogNormal { .. }) {
                    Scaling::Log
                } else {
                    Scaling::Linear
                }
            }
        };
        if scaling == Scaling::Log && lo < 0.0 {
            return Err(invalid(
                key("scale"),
                "\"log\"".into(),
                &format!("log scaling needs a support on x > 0 (lower bound {lo})"),
            ));
        }
        parameters.push(Parameter {
            target: p.target.clone(),
            bounds: [lo, hi],
            start,
            prior,
            scaling,
            systematic: p.systematic,
        });
    }
    Ok(parameters)
}

/// The study's observations: the file, its correlations' and windows' companion files
/// when there are, and the rows `use` selects; and the correlations file read.
fn load_observations(
    spec: &StudySpec,
    path: &Path,
    base: &Path,
    setup: &Setup,
) -> Result<(Observations, Option<PathBuf>), StudyError> {
    let invalid = |key: String, value: String, reason: &str| {
        StudyError::from(FileError::invalid(path, key, value, reason))
    };
    let obs_path = resolve(base, &spec.observations);
    let observations = read_observations(&obs_path, setup.n_beads()).map_err(|source| {
        StudyError::Observations {
            study: path.to_path_buf(),
            source,
        }
    })?;
    if observations.is_empty() {
        return Err(invalid(
            "observations".into(),
            format!("\"{}\"", spec.observations.display()),
            "the file holds no observation",
        ));
    }
    let correlations_file = match &spec.correlations {
        None | Some(CorrelationsChoice::Use(true)) => {
            Some(correlations_path_for(&obs_path)).filter(|p| p.is_file())
        }
        Some(CorrelationsChoice::Use(false)) => None,
        Some(CorrelationsChoice::File(p)) => Some(resolve(base, p)),
    };
    let observations = match &correlations_file {
        Some(file) => read_correlations(file, observations, &obs_path).map_err(|source| {
            StudyError::Observations {
                study: path.to_path_buf(),
                source,
            }
        })?,
        None => observations,
    };
    // The frames each recording was filmed over, when `observe` wrote them: the model
    // predicts every recording over its own frames.
    let windows_file = windows_path_for(&obs_path);
    let observations = if windows_file.is_file() {
        read_windows(&windows_file, observations, &obs_path).map_err(|source| {
            StudyError::Observations {
                study: path.to_path_buf(),
                source,
            }
        })?
    } else {
        observations
    };
    let observations = {
        let entries = spec.use_observations.clone().unwrap_or_else(default_use);
        {
            let mut select = Vec::with_capacity(entries.len());
            for (i, e) in entries.iter().enumerate() {
                select.push(parse_use(e).map_err(|reason| {
                    invalid(format!("use[{}]", i + 1), format!("\"{e}\""), &reason)
                })?);
            }
            let keep = |o: &beadfit_core::dataset::Observation| {
                select
                    .iter()
                    .any(|(k, [a, b])| *k == o.kind && (*a..=*b).contains(&o.index))
            };
            let rows: Vec<usize> = observations
                .iter()
                .enumerate()
                .filter(|(_, o)| keep(o))
                .map(|(row, _)| row)
                .collect();
            // A subset keeps its recordings and the correlations among its rows.
            let kept = observations.select(&rows);
            if kept.is_empty() {
                return Err(invalid(
                    "use".into(),
                    format!("{entries:?}"),
                    "selects none of the file's observations",
                ));
            }
            kept
        }
    };
    Ok((observations, correlations_file))
}

impl Study {
    /// A warning for observations from several recordings (strikes): this version
    /// predicts every row from one simulation, i.e. as one strike with one striker
    /// speed and a clock starting at impact (docs/model.md, "The experiment's protocol").
    /// None for a single recording.
    pub fn recordings_warning(&self) -> Option<String> {
        let r = self.observations.recording_count();
        (r > 1 && self.recordings.is_none()).then(|| {
            format!(
                "the observations come from {r} recordings, modelled as one strike at the setup's striker speed with its clock at impact ([recordings] mode = \"same_strike\"); if each recording is its own strike (one camera moved between strikes), set [recordings] mode = \"per_recording\""
            )
        })
    }

    /// Reads and checks a study file.
    pub fn from_path(path: impl AsRef<Path>) -> Result<Study, StudyError> {
        let path = path.as_ref().to_path_buf();
        let text = beadfit_core::file::read_text(&path, "study")?;
        let spec: StudySpec = beadfit_core::file::parse_toml(&text, &path)?;
        Self::from_spec(spec, path)
    }

    /// Checks a study spec; relative paths are taken from `path`'s folder.
    pub fn from_spec(spec: StudySpec, path: PathBuf) -> Result<Study, StudyError> {
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let invalid = |key: String, value: String, reason: &str| {
            StudyError::from(FileError::invalid(&path, key, value, reason))
        };
        let setup =
            Setup::from_path(resolve(&base, &spec.setup)).map_err(|source| StudyError::Setup {
                study: path.clone(),
                source,
            })?;
        let (observations, correlations_file) = load_observations(&spec, &path, &base, &setup)?;
        let mut parameters = setup_parameters(&spec, &path, &setup)?;
        let recordings =
            RecordingsConfig::new(&spec.recordings, &observations, &spec.sampling, &base).map_err(
                |source| StudyError::Recordings {
                    path: path.clone(),
                    source,
                },
            )?;
        if let Some(config) = &recordings {
            if let Some(i) = parameters
                .iter()
                .position(|p| p.target == "striker.velocity")
            {
                return Err(invalid(
                    format!("parameter[{}].target", i + 1),
                    "\"striker.velocity\"".into(),
                    "in per_recording mode each recording has its own striker speed ([recordings] velocity); remove this parameter",
                ));
            }
            if spec.fit.mode == FitMode::Sequential {
                return Err(invalid(
                    "fit.mode".into(),
                    "\"sequential\"".into(),
                    "per_recording mode fits jointly (the recordings' nuisances are profiled per recording)",
                ));
            }
            for sp in &config.shared {
                let (lo, hi) = sp.prior.support();
                parameters.push(Parameter {
                    target: sp.name.to_string(),
                    bounds: [lo, hi],
                    start: sp.prior.median(),
                    prior: sp.prior.clone(),
                    scaling: Scaling::Linear,
                    systematic: false,
                });
            }
        }
        if spec.fit.starts == 0 {
            return Err(invalid("fit.starts".into(), "0".into(), "must be >= 1"));
        }
        let c = spec.fit.covariance_step_sds;
        if !(c.is_finite() && c >= 0.0) {
            return Err(invalid(
                "fit.covariance_step_sds".into(),
                format!("{c}"),
                "must be a finite number >= 0",
            ));
        }
        spec.fit
            .solver
            .validate()
            .map_err(|e| invalid("fit.solver".into(), "(see message)".into(), &e.to_string()))?;
        let n_setup = parameters.len() - recordings.as_ref().map_or(0, |c| c.shared.len());
        let data_model = DataModel::new(
            setup.clone(),
            parameters[..n_setup]
                .iter()
                .map(|p| p.target.clone())
                .collect(),
            &observations,
            spec.sampling,
            recordings.as_ref(),
        )
        .map_err(|source| StudyError::Forward {
            path: path.clone(),
            source,
        })?;
        let study = Study {
            spec,
            path,
            setup,
            observations,
            parameters,
            recordings,
            correlations_file,
            data_model,
        };
        study.check_producible()?;
        Ok(study)
    }

    /// The study's name.
    pub fn name(&self) -> &str {
        &self.spec.name
    }

    /// The targets, in parameter order (setup fields, then the protocol's shared
    /// parameters).
    pub fn targets(&self) -> Vec<String> {
        self.parameters.iter().map(|p| p.target.clone()).collect()
    }

    /// The setup fields calibrated: the `[[parameter]]` targets.
    pub fn setup_targets(&self) -> Vec<String> {
        self.parameters[..self.n_setup_parameters()]
            .iter()
            .map(|p| p.target.clone())
            .collect()
    }

    /// Number of `[[parameter]]`s (the shared protocol parameters follow them).
    pub fn n_setup_parameters(&self) -> usize {
        self.parameters.len() - self.recordings.as_ref().map_or(0, |c| c.shared.len())
    }

    /// How the data relate to the model (the protocol's likelihood), built when the study
    /// was loaded.
    pub fn data_model(&self) -> &DataModel {
        &self.data_model
    }

    /// The study with other observations (the same rows, e.g. simulated values), its data
    /// model rebuilt.
    ///
    /// # Errors
    /// [`StudyError::Forward`] if the model cannot be built from them.
    pub fn with_observations(&self, observations: Observations) -> Result<Study, StudyError> {
        let mut s = self.clone();
        s.observations = observations;
        s.rebuild_data_model()?;
        Ok(s)
    }

    /// The study with another setup (the same parameters), its data model rebuilt.
    ///
    /// # Errors
    /// [`StudyError::Forward`] if the model cannot be built from it.
    pub fn with_setup(&self, setup: Setup) -> Result<Study, StudyError> {
        let mut s = self.clone();
        s.setup = setup;
        s.rebuild_data_model()?;
        Ok(s)
    }

    fn rebuild_data_model(&mut self) -> Result<(), StudyError> {
        self.data_model = DataModel::new(
            self.setup.clone(),
            self.setup_targets(),
            &self.observations,
            self.spec.sampling,
            self.recordings.as_ref(),
        )
        .map_err(|source| StudyError::Forward {
            path: self.path.clone(),
            source,
        })?;
        Ok(())
    }

    /// Start values, in parameter order.
    pub fn starts(&self) -> Vec<f64> {
        self.parameters.iter().map(|p| p.start).collect()
    }

    /// The one-strike forward model of this study's setup and observations (whatever its
    /// protocol: the benchmarks and simulation-based calibration simulate one strike).
    pub fn forward_model(&self) -> Result<ForwardModel, StudyError> {
        ForwardModel::new(
            self.setup.clone(),
            self.setup_targets(),
            &self.observations,
            self.spec.sampling,
        )
        .map_err(|source| StudyError::Forward {
            path: self.path.clone(),
            source,
        })
    }

    /// Refuses observations the setup cannot produce at the start point and at the
    /// setup's own values alike.
    fn check_producible(&self) -> Result<(), StudyError> {
        if let Some(pr) = self.data_model.per_recording() {
            let starts = self.starts();
            pr.model()
                .solve(&starts[..self.n_setup_parameters()])
                .map_err(|source| StudyError::Forward {
                    path: self.path.clone(),
                    source,
                })?;
            // As below: the setup's own values decide where the start cannot predict.
            let mut nominal = starts.clone();
            for (v, p) in nominal
                .iter_mut()
                .zip(&self.parameters[..self.n_setup_parameters()])
            {
                if let Ok(x) = self.setup.get(&p.target) {
                    *v = x;
                }
            }
            let x = if pr.evaluate(&starts, &[]).is_err() && pr.evaluate(&nominal, &[]).is_ok() {
                nominal
            } else {
                starts
            };
            return match pr.evaluate(&x, &[]) {
                Ok(_) => Ok(()),
                Err(e) => {
                    // Name the recording whose prediction fails at the start.
                    let bad = pr.model().plans().iter().find_map(|plan| {
                        let single = pr.check_recording(&x, plan).err()?;
                        Some((plan.name.clone(), single.to_string()))
                    });
                    let (recording, reason) =
                        bad.unwrap_or_else(|| ("(all)".to_string(), e.to_string()));
                    Err(StudyError::Recording {
                        path: self.path.clone(),
                        recording,
                        reason: format!("cannot be predicted at the start point: {reason}"),
                    })
                }
            };
        }
        // One strike (the per-recording case returned above).
        let Some(model) = self.data_model.same_strike() else {
            return Ok(());
        };
        // The first observation the setup cannot produce at parameter values `x`.
        let unproducible = |x: &[f64]| -> Result<Option<StudyError>, StudyError> {
            let forward = |source| StudyError::Forward {
                path: self.path.clone(),
                source,
            };
            let setup = model.setup_at(x).map_err(forward)?;
            let sim = model.observables_of(&setup).map_err(forward)?;
            Ok(self.observations.iter().enumerate().find_map(|(row, o)| {
                let e = beadfit_model::forward::pick(&sim, o.kind, o.index).err()?;
                let reason = match e {
                    ForwardError::Missing { reason, .. } => reason,
                    other => other.to_string(),
                };
                Some(StudyError::Unproducible {
                    path: self.path.clone(),
                    kind: o.kind.as_str().to_string(),
                    index: o.index,
                    row: row + 1,
                    reason,
                })
            }))
        };
        let starts = self.starts();
        let Some(at_start) = unproducible(&starts)? else {
            return Ok(());
        };
        // A pulse near the wall or an impurity rides on a larger one at some parameter
        // values and is then not measured (beadfit_core::observe::local); the start may
        // be such a point. The setup's own values, the lab's nominal, decide then: the
        // fit's other starts and its steps go on from points that produce everything.
        let nominal = model.nominal().map_err(|source| StudyError::Forward {
            path: self.path.clone(),
            source,
        })?;
        let mut nominal_full = starts.clone();
        nominal_full[..nominal.len()].copy_from_slice(&nominal);
        match unproducible(&nominal_full)? {
            None => Ok(()),
            Some(_) => Err(at_start),
        }
    }
}
