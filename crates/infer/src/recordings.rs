//! Recordings of the paper's protocol in a study: every recording is its own strike, with
//! its own striker speed `V_r` and frame phase `phi_r`, triggered when the sensor's force
//! reaches a threshold `F_trig` shared by the rig (docs/model.md, "The experiment's protocol";
//! the predictions are [`beadfit_model::protocol`]'s).
//!
//! ```toml
//! [recordings]
//! mode = "per_recording"                  # default "same_strike": one strike filmed everywhere
//! velocity = { distribution = "normal", mean = 1.29, sd = 0.11 }  # each strike's speed
//! # or a population whose mean and sd are sampled:
//! # velocity = "population"
//! # [recordings.population]
//! # mean = { distribution = "normal", mean = 1.29, sd = 0.2 }
//! # sd = { distribution = "half_normal", sd = 0.2 }
//! trigger_force = { distribution = "truncated_normal", mean = 15.0, sd = 1.5, lower = 0.0 }  # N: the lab's threshold on the sensor's reading with its sd; or a number (known); default 0
//! frame_phase = { distribution = "uniform", lower = 0.0, upper = 9.0e-6 }  # default [0, 1/fps)
//! # or frame_phase = 0.0: known (the camera recorded the trigger within the frame)
//! # measured = "strikes.csv"             # recording,velocity,sd: each strike's measured speed
//! ```
//!
//! # The method: per-recording nuisances marginalized by Laplace's method
//!
//! Given the shared parameters `theta` (the study's `[[parameter]]`s, the trigger force,
//! the population's mean and sd), the recordings are conditionally independent, and
//! recording `r`'s nuisances `nu_r = (V_r, phi_r)` enter only its own observations
//! `y_r`. So the likelihood of `theta` is a product of two-dimensional integrals,
//!
//! ```text
//! p(y | theta) = prod_r  int p(y_r | theta, V, phi) p(V | theta) p(phi) dV dphi,
//! ```
//!
//! each a cheap computation: one shared solve per `theta` gives every recording's
//! prediction at any `(V, phi)` by a rescaled read ([`beadfit_model::protocol`]). For
//! each recording, a Gauss-Newton iteration finds the mode `nu*` of the Gaussian part
//! `Q(nu) = sum_i ((f_i(nu) - y_i) / sigma_i)^2 + sum_m ((V - mu_m) / tau_m)^2` (the
//! data and the speed's normal prior terms: the study's prior, or the population, and a
//! measured speed from `strikes.csv`) with the derivatives the speed scaling gives
//! ([`beadfit_model::protocol::RecordingsModel::speed_sensitivity`]), and
//! `H = J^T J` at the mode is its curvature. The frame phase has a uniform prior on a
//! window `[a, b]`: in the local linear-Gaussian model, integrating `V` out leaves
//! `phi ~ N(phi*, (H^-1)_phi,phi)`, and the window keeps the probability `P_r` of
//! `[a, b]` under it. So
//!
//! ```text
//! ln p(y_r | theta) = -Q*/2 + ln(2 pi) - ln(det H)/2 + ln P_r - ln(b - a)
//!                     - sum_m ln(sqrt(2 pi) tau_m)          (+ a constant)
//! ```
//!
//! (Laplace's method, exact for a model linear in `nu` with a Gaussian speed prior and a
//! uniform phase; Tierney & Kadane 1986, *JASA* 81:82; for the truncation, the phase's
//! exact Gaussian window probability). A known phase leaves the one-dimensional integral
//! over `V`: `-Q*/2 + ln(2 pi)/2 - ln(H_VV)/2 - sum_m ln(sqrt(2 pi) tau_m)`.
//!
//! The window matters: the arrival time on the recording's clock determines the phase
//! to a fraction of a frame given `theta`, so a recording's arrival informs `theta` only
//! through the phase having to lie within one frame period. The fixed-trigger
//! approximation `P_r = 1` would discard exactly that information.
//!
//! The sampler then explores the few shared parameters only; the fit (least squares)
//! uses the residuals `r_i(nu*)`, the speed terms at `nu*` and `sqrt(-2 ln P_r)` per
//! recording, a variable-projection fit (Golub & Pereyra 1973, *SIAM J. Numer. Anal.*
//! 10:413) that never forms a Jacobian in the nuisances' directions beyond each
//! recording's own 2 columns. From there it takes Newton steps on the log marginal
//! likelihood itself and reports its curvature ([`crate::calibrate::marginal`]): the
//! window rows' Gauss-Newton curvature is too small where a window cuts into a phase's
//! normal, so the least-squares covariance alone overstated E's sd (1.7 times the
//! posterior's on the PTFE reference).
//!
//! **Per-recording posteriors.** Each draw of `theta` carries one draw of every
//! recording's `(V_r, phi_r)` from its conditional Laplace approximation (the phase
//! from the truncated normal, the speed from its normal given the phase), from a
//! random stream seeded by the draw's own coordinates: reproducible, and independent of
//! the number of threads. Over the chain, these are draws of the nuisances' marginal
//! posterior.

use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::prior::{Prior, PriorSpec};
use beadfit_core::dataset::{Observations, Whitener};
use beadfit_model::forward::{ForwardError, Sampling};
use beadfit_model::protocol::{RecordingPlan, RecordingsModel, RecordingsSettings, SharedSolve};
use beadfit_model::setup::Setup;

/// How a study's recordings are modelled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RecordingsMode {
    /// One strike filmed everywhere at once, its clock at impact (a multi-camera rig, or
    /// a virtual experiment). The default, and the only mode for one recording.
    #[default]
    SameStrike,
    /// Every recording its own strike (module docs).
    PerRecording,
}

/// Each strike's speed: a normal prior, or a population.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum VelocitySpec {
    /// `"population"`: normal with a sampled mean and sd (`[recordings.population]`).
    Population(PopulationWord),
    /// The same normal prior for every strike.
    Prior(PriorSpec),
}

/// The word `"population"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PopulationWord {
    /// `velocity = "population"`.
    Population,
}

/// A known value or a prior.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ValueOrPrior {
    /// Known.
    Known(f64),
    /// Sampled with this prior.
    Prior(PriorSpec),
}

/// The frame phase: known, or uniform on a window.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum PhaseSpec {
    /// Known, s (the same for every recording).
    Known(f64),
    /// Uniform on `[lower, upper]`, s.
    Window(PhaseWindow),
}

/// `{ distribution = "uniform", lower, upper }`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhaseWindow {
    /// Must be `"uniform"`.
    pub distribution: UniformWord,
    /// Lower end, s.
    pub lower: f64,
    /// Upper end, s.
    pub upper: f64,
}

/// The word `"uniform"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UniformWord {
    /// `distribution = "uniform"`.
    Uniform,
}

/// `[recordings.population]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PopulationSpec {
    /// Prior of the population's mean speed, m/s.
    pub mean: PriorSpec,
    /// Prior of the population's sd, m/s.
    pub sd: PriorSpec,
}

/// `[recordings]` as written (module docs). Every key has a default.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecordingsSpec {
    /// Default `"same_strike"`.
    pub mode: RecordingsMode,
    /// Each strike's speed. Required in `per_recording` mode.
    pub velocity: Option<VelocitySpec>,
    /// The population (with `velocity = "population"`).
    pub population: Option<PopulationSpec>,
    /// The trigger threshold, N. Default 0: the camera starts at contact.
    pub trigger_force: Option<ValueOrPrior>,
    /// The frame phase. Default uniform on `[0, 1 / fps)`.
    pub frame_phase: Option<PhaseSpec>,
    /// `strikes.csv` (relative to the study file): `recording,velocity,sd`, each strike's
    /// measured speed and its sd, m/s (a normal likelihood term besides the prior).
    pub measured: Option<PathBuf>,
    /// Storage steps of the shared solve per frame interval. Default: from the pulse's
    /// duration ([`beadfit_model::protocol::storage_step`]: one step per frame, or 40 per
    /// shortest contact time if that is finer).
    pub steps_per_frame: Option<f64>,
    /// Spacing in `ln V` of the solves of a chain without the speed symmetry (a
    /// rate-dependent law, speed-dependent properties). Default
    /// [`beadfit_model::protocol::DEFAULT_SPEED_SPACING`].
    pub speed_spacing: Option<f64>,
}

/// Name of the shared trigger-force parameter.
pub const TRIGGER_FORCE: &str = "recordings.trigger_force";
/// Name of the population's mean speed.
pub const VELOCITY_MEAN: &str = "recordings.velocity_mean";
/// Name of the population's sd.
pub const VELOCITY_SD: &str = "recordings.velocity_sd";

/// A refused `[recordings]` table or strikes file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RecordingsError {
    /// A key with a bad value.
    #[error("key `recordings.{key}` = {value}: {reason}")]
    Invalid {
        /// Key under `[recordings]`.
        key: String,
        /// The value.
        value: String,
        /// Why.
        reason: String,
    },
    /// The strikes file is refused.
    #[error("{}: {message}", .path.display())]
    Strikes {
        /// The file.
        path: PathBuf,
        /// Line and reason.
        message: String,
    },
}

fn invalid(key: &str, value: impl std::fmt::Display, reason: impl Into<String>) -> RecordingsError {
    RecordingsError::Invalid {
        key: key.into(),
        value: value.to_string(),
        reason: reason.into(),
    }
}

/// Where the speed's prior terms of a recording come from.
#[derive(Debug, Clone, Copy, PartialEq)]
enum SpeedPrior {
    /// Normal(mean, sd), known.
    Fixed { mean: f64, sd: f64 },
    /// The population's, at the shared parameters.
    Population,
}

/// The protocol's shared parameters (appended to a study's parameters).
#[derive(Debug, Clone)]
pub struct SharedParameter {
    /// Its name ([`TRIGGER_FORCE`], ...).
    pub name: &'static str,
    /// Its prior.
    pub prior: Prior,
}

/// A checked `[recordings]` table in `per_recording` mode.
#[derive(Debug, Clone)]
pub struct RecordingsConfig {
    speed: SpeedPrior,
    /// Per recording: a measured speed `(value, sd)`.
    measured: Vec<Option<(f64, f64)>>,
    trigger: Option<f64>,
    phase: Result<[f64; 2], f64>,
    /// The sampled shared parameters, in order.
    pub shared: Vec<SharedParameter>,
    steps_per_frame: Option<f64>,
    speed_spacing: f64,
    /// The fastest strike to cover, m/s.
    fastest: f64,
}

fn normal_of(key: &str, spec: &PriorSpec) -> Result<(f64, f64), RecordingsError> {
    match *spec {
        PriorSpec::Normal { mean, sd } if mean > 0.0 && sd > 0.0 && mean.is_finite() => {
            Ok((mean, sd))
        }
        _ => Err(invalid(
            key,
            format!("{spec:?}"),
            "each strike's speed needs a normal prior with mean > 0 and sd > 0 (the marginalization is Gaussian in the speed)",
        )),
    }
}

fn shared(
    name: &'static str,
    key: &str,
    spec: &PriorSpec,
) -> Result<SharedParameter, RecordingsError> {
    let prior = Prior::new(spec.clone(), None)
        .map_err(|e| invalid(key, format!("{spec:?}"), e.to_string()))?;
    Ok(SharedParameter { name, prior })
}

impl RecordingsConfig {
    /// Checks `spec` for `observations` of a setup sampled at `sampling`; `base` is the
    /// study file's folder (for `measured`). None in `same_strike` mode.
    ///
    /// # Errors
    /// A key with a bad value, or a strikes file with a bad row or an unknown recording.
    pub fn new(
        spec: &RecordingsSpec,
        observations: &Observations,
        sampling: &Sampling,
        base: &Path,
    ) -> Result<Option<RecordingsConfig>, RecordingsError> {
        if spec.mode == RecordingsMode::SameStrike {
            let set = [
                ("velocity", spec.velocity.is_some()),
                ("population", spec.population.is_some()),
                ("trigger_force", spec.trigger_force.is_some()),
                ("frame_phase", spec.frame_phase.is_some()),
                ("measured", spec.measured.is_some()),
                ("steps_per_frame", spec.steps_per_frame.is_some()),
                ("speed_spacing", spec.speed_spacing.is_some()),
            ];
            if let Some((key, _)) = set.iter().find(|(_, s)| *s) {
                return Err(invalid(
                    key,
                    "(set)",
                    "applies to mode = \"per_recording\" only (mode is \"same_strike\")",
                ));
            }
            return Ok(None);
        }
        let mut shared_params = Vec::new();
        let (speed, fastest) = match &spec.velocity {
            None => {
                return Err(invalid(
                    "velocity",
                    "(missing)",
                    "per_recording mode needs each strike's speed prior, e.g. velocity = { distribution = \"normal\", mean = 1.29, sd = 0.11 }",
                ))
            }
            Some(VelocitySpec::Prior(p)) => {
                if spec.population.is_some() {
                    return Err(invalid(
                        "population",
                        "(set)",
                        "needs velocity = \"population\"",
                    ));
                }
                let (mean, sd) = normal_of("velocity", p)?;
                (SpeedPrior::Fixed { mean, sd }, mean + 8.0 * sd)
            }
            Some(VelocitySpec::Population(_)) => {
                let pop = spec.population.as_ref().ok_or_else(|| {
                    invalid(
                        "population",
                        "(missing)",
                        "velocity = \"population\" needs [recordings.population] with mean and sd priors",
                    )
                })?;
                let mean = shared(VELOCITY_MEAN, "population.mean", &pop.mean)?;
                let sd = shared(VELOCITY_SD, "population.sd", &pop.sd)?;
                if sd.prior.support().0 < 0.0 {
                    return Err(invalid(
                        "population.sd",
                        format!("{:?}", pop.sd),
                        "the population's sd needs a prior on [0, inf) (e.g. half_normal)",
                    ));
                }
                let hi = mean.prior.quantile(0.999).unwrap_or(f64::NAN)
                    + 8.0 * sd.prior.quantile(0.999).unwrap_or(f64::NAN);
                shared_params.push(mean);
                shared_params.push(sd);
                (SpeedPrior::Population, hi)
            }
        };
        let trigger = match &spec.trigger_force {
            None => Some(0.0),
            Some(ValueOrPrior::Known(f)) => {
                if !(f.is_finite() && *f >= 0.0) {
                    return Err(invalid("trigger_force", f, "must be finite and >= 0 (N)"));
                }
                Some(*f)
            }
            Some(ValueOrPrior::Prior(p)) => {
                let param = shared(TRIGGER_FORCE, "trigger_force", p)?;
                if param.prior.support().0 < 0.0 {
                    return Err(invalid(
                        "trigger_force",
                        format!("{p:?}"),
                        "a trigger force needs a prior on [0, inf) (e.g. half_normal)",
                    ));
                }
                shared_params.push(param);
                None
            }
        };
        let frame = 1.0 / sampling.frame_rate;
        let phase = match spec.frame_phase {
            None => Ok([0.0, frame]),
            Some(PhaseSpec::Known(p)) => {
                if !p.is_finite() {
                    return Err(invalid("frame_phase", p, "must be finite (s)"));
                }
                Err(p)
            }
            Some(PhaseSpec::Window(w)) => {
                if !(w.lower.is_finite() && w.upper.is_finite() && w.lower < w.upper) {
                    return Err(invalid(
                        "frame_phase",
                        format!("[{}, {}]", w.lower, w.upper),
                        "needs finite lower < upper (s)",
                    ));
                }
                Ok([w.lower, w.upper])
            }
        };
        let steps_per_frame = spec.steps_per_frame;
        if let Some(steps) = steps_per_frame {
            if !(steps.is_finite() && steps >= 1.0) {
                return Err(invalid("steps_per_frame", steps, "must be >= 1"));
            }
        }
        let speed_spacing = spec
            .speed_spacing
            .unwrap_or(beadfit_model::protocol::DEFAULT_SPEED_SPACING);
        if !(speed_spacing.is_finite() && speed_spacing > 0.0 && speed_spacing <= 0.5) {
            return Err(invalid(
                "speed_spacing",
                speed_spacing,
                "must be in (0, 0.5]",
            ));
        }
        let names = observations.recording_names();
        let mut measured = vec![None; names.len()];
        let mut fastest = fastest;
        if let Some(file) = &spec.measured {
            let path = beadfit_core::paths::resolve(base, file);
            for (name, v, sd) in read_strikes(&path, names)? {
                let r = names.iter().position(|n| *n == name).unwrap_or(0);
                measured[r] = Some((v, sd));
                fastest = fastest.max(v + 8.0 * sd);
            }
        }
        if !fastest.is_finite() {
            return Err(invalid(
                "velocity",
                "(priors)",
                "the speed priors must have a finite 99.9 % quantile",
            ));
        }
        Ok(Some(RecordingsConfig {
            speed,
            measured,
            trigger,
            phase,
            shared: shared_params,
            steps_per_frame,
            speed_spacing,
            fastest,
        }))
    }

    /// The model's settings.
    pub fn model_settings(&self) -> RecordingsSettings {
        RecordingsSettings {
            steps_per_frame: self.steps_per_frame,
            speed_spacing: self.speed_spacing,
            fastest: Some(self.fastest),
        }
    }

    /// The phase window `[a, b]`, s; None when the phase is known.
    pub fn phase_window(&self) -> Option<[f64; 2]> {
        self.phase.ok()
    }

    /// Whether the phase is sampled (a window) rather than known.
    pub fn phase_unknown(&self) -> bool {
        self.phase.is_ok()
    }

    /// The central speed of recording `r` at the shared values `extra` (for starts).
    fn centre_speed(&self, r: usize, extra: &Extras) -> f64 {
        if let Some((v, _)) = self.measured[r] {
            return v;
        }
        match self.speed {
            SpeedPrior::Fixed { mean, .. } => mean,
            SpeedPrior::Population => extra.mean,
        }
    }

    /// The speed's normal terms `(mean, sd)` of recording `r`.
    fn speed_terms(&self, r: usize, extra: &Extras) -> Vec<(f64, f64)> {
        let mut t = vec![match self.speed {
            SpeedPrior::Fixed { mean, sd } => (mean, sd),
            SpeedPrior::Population => (extra.mean, extra.sd),
        }];
        if let Some(m) = self.measured[r] {
            t.push(m);
        }
        t
    }

    /// Residual rows a recording adds to the fit: its speed terms and, with an unknown
    /// phase, the window's.
    pub fn extra_rows(&self, r: usize) -> usize {
        1 + usize::from(self.measured[r].is_some()) + usize::from(self.phase_unknown())
    }
}

/// Reads `strikes.csv`: `recording,velocity,sd` per row, every recording known.
fn read_strikes(path: &Path, names: &[String]) -> Result<Vec<(String, f64, f64)>, RecordingsError> {
    let err = |message: String| RecordingsError::Strikes {
        path: path.to_path_buf(),
        message,
    };
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_path(path)
        .map_err(|e| err(format!("cannot read: {e}")))?;
    let header: Vec<String> = reader
        .headers()
        .map_err(|e| err(e.to_string()))?
        .iter()
        .map(str::to_string)
        .collect();
    if header != ["recording", "velocity", "sd"] {
        return Err(err(format!(
            "line 1: header {header:?}, expected recording,velocity,sd"
        )));
    }
    let mut out: Vec<(String, f64, f64)> = Vec::new();
    for (i, rec) in reader.records().enumerate() {
        let line = i + 2;
        let rec = rec.map_err(|e| err(format!("line {line}: {e}")))?;
        let name = rec.get(0).unwrap_or("").to_string();
        if !names.contains(&name) {
            return Err(err(format!(
                "line {line}: recording {name:?} is not in the observations (they have {})",
                names.join(", ")
            )));
        }
        if out.iter().any(|(n, _, _)| *n == name) {
            return Err(err(format!(
                "line {line}: recording {name:?} is listed twice"
            )));
        }
        let num = |j: usize, what: &str| -> Result<f64, RecordingsError> {
            let cell = rec.get(j).unwrap_or("");
            cell.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite() && *v > 0.0)
                .ok_or_else(|| {
                    err(format!(
                        "line {line}: {what} {cell:?} must be a number > 0 (m/s)"
                    ))
                })
        };
        out.push((name, num(1, "velocity")?, num(2, "sd")?));
    }
    Ok(out)
}

/// The protocol's shared values at one parameter point.
#[derive(Debug, Clone, Copy)]
struct Extras {
    trigger: f64,
    mean: f64,
    sd: f64,
}

/// One recording's nuisances at their conditional mode.
#[derive(Debug, Clone)]
pub struct RecordingFit {
    /// Striker speed at the mode, m/s.
    pub velocity: f64,
    /// Frame phase at the mode, s.
    pub phase: f64,
    /// Trigger delay at the mode's speed, s.
    pub trigger_delay: f64,
    /// Conditional covariance of `(V, phi)` (the inverse curvature); phase entries 0 when
    /// it is known.
    pub covariance: [[f64; 2]; 2],
    /// Predictions of the recording's rows at the mode.
    pub predictions: Vec<f64>,
    /// Data residuals `(f - y) / sigma` at the mode, whitened by the recording's
    /// correlations ([`Whitener`]).
    pub residuals: Vec<f64>,
    /// Speed-term residuals `(V - mu) / tau` at the mode.
    pub speed_residuals: Vec<f64>,
    /// `ln P_r`, the phase window's probability (0 with a known phase, or one that no
    /// observation informs).
    pub ln_window: f64,
    /// Whether the recording's observations inform its phase (some time on its clock).
    pub phase_informed: bool,
    /// Degrees of freedom of the recording's data that its fitted speed and phase take:
    /// the trace of the data's share of the curvature, `tr(H_data C) = dim - C_VV sum_k
    /// tau_k^-2` with `C` the conditional covariance of the searched `(V, phi)` (`dim` of
    /// them) and `tau_k` the sds of the speed's normal terms (the phase's window is
    /// flat). A speed the data alone determine takes a whole degree of freedom; one a
    /// precise measurement pins takes almost none (the effective number of parameters of
    /// a linear Gaussian model; Spiegelhalter et al. 2002, *JRSS B* 64:583, eq. 13).
    pub fitted_dof: f64,
    /// The recording's log marginal likelihood (module docs), up to a constant.
    pub ln_marginal: f64,
}

/// The per-recording likelihood of a study (module docs).
#[derive(Debug, Clone)]
pub struct PerRecording {
    model: RecordingsModel,
    config: RecordingsConfig,
    /// Observed value and sigma per row.
    values: Vec<(f64, f64)>,
    /// Per recording (plan), the whitening of its rows' residuals by their
    /// correlations (the identity without).
    whiteners: Vec<Whitener>,
    /// Number of the study's setup parameters (the model's inputs).
    n_setup: usize,
    /// Per recording, where its Gauss-Newton search starts: `None` (the default) at
    /// the speed terms' centre and the phase window's centre; after
    /// [`PerRecording::sample_near`], at its mode at a fitted point. The mode found does
    /// not depend on the start (to the search's tolerance, [`GN_TOLERANCE`]), so this
    /// changes only how many steps it takes.
    starts: Vec<Option<(f64, f64)>>,
    /// Where a rejected step ends the search (a full Gauss-Newton step's predicted
    /// decrease of `Q` below it): 0 by default, so the search runs to
    /// [`GN_TOLERANCE`], as the fit's finite differences in the shared parameters need;
    /// [`GN_STALL`] after [`PerRecording::sample_near`].
    stall: f64,
}

/// Everything one parameter point gives.
#[derive(Debug, Clone)]
pub struct Evaluation {
    /// The shared solve.
    pub solve: SharedSolve,
    /// Per recording, in the observations' order.
    pub fits: Vec<RecordingFit>,
}

const GN_MAX_ITERATIONS: usize = 60;

/// The per-recording search's tolerance on `Q` (a chi-square): it stops when a step,
/// or the full Gauss-Newton step's predicted decrease, is below it, so the mode is
/// found to `sqrt(1e-10) = 1e-5` of its conditional sd and the log marginal to about
/// `1e-10`. (A tighter tolerance met the predictions' rounding: near the mode, about
/// 13 of every 14 predictions went to rejected trial steps.)
const GN_TOLERANCE: f64 = 1e-10;

/// Where the search stops at a rejected step: when the full Gauss-Newton step would
/// lower `Q` by less than this (the mode within `sqrt(1e-6) = 1e-3` of its sd, the
/// log marginal within about 1e-6), the derivatives' own error dominates.
const GN_STALL: f64 = 1e-6;

impl PerRecording {
    /// The per-recording likelihood of `observations` of `setup`, calibrating `targets`
    /// (the first `targets.len()` coordinates; the config's shared parameters follow).
    ///
    /// # Errors
    /// As [`RecordingsModel::new`].
    pub fn new(
        setup: Setup,
        targets: Vec<String>,
        observations: &Observations,
        sampling: Sampling,
        config: RecordingsConfig,
    ) -> Result<PerRecording, ForwardError> {
        let n_setup = targets.len();
        let model = RecordingsModel::new(
            setup,
            targets,
            observations,
            sampling,
            config.model_settings(),
        )?;
        let whiteners = model
            .plans()
            .iter()
            .map(|plan| Whitener::new(observations, &plan.rows))
            .collect();
        Ok(PerRecording {
            model,
            whiteners,
            values: observations.iter().map(|o| (o.value, o.sigma)).collect(),
            config,
            n_setup,
            starts: Vec::new(),
            stall: 0.0,
        })
    }

    /// Prepares the searches for a sampler that spends its time near `x` (a fitted
    /// point): every recording's search starts at its mode at `x` instead of at the
    /// speed terms' and the phase window's centres, and a rejected step within
    /// `GN_STALL` of the mode ends it. Near `x` a search then takes 2-3 predictions
    /// instead of about 14 (13 of them rejected trial steps at the derivatives' noise
    /// floor); the log marginal changes by about 1e-6, far below what a sampler feels.
    /// (The fit keeps the full search: its finite differences in the shared parameters
    /// need the modes to `GN_TOLERANCE`.) A recording whose search fails at `x`
    /// starts at the centres.
    pub fn sample_near(&mut self, x: &[f64]) {
        if x.len() != self.n_params() {
            return;
        }
        let extra = self.extras(x);
        let Ok(solve) = self.model.solve(&x[..self.n_setup]) else {
            return;
        };
        self.starts.clear();
        let starts = self
            .model
            .plans()
            .iter()
            .enumerate()
            .map(|(r, plan)| {
                self.fit_recording(&solve, r, plan, &extra, &[])
                    .ok()
                    .map(|f| (f.velocity, f.phase))
            })
            .collect();
        self.starts = starts;
        self.stall = GN_STALL;
    }

    /// The model.
    pub fn model(&self) -> &RecordingsModel {
        &self.model
    }

    /// The config.
    pub fn config(&self) -> &RecordingsConfig {
        &self.config
    }

    /// Number of parameters: the setup's plus the shared ones.
    pub fn n_params(&self) -> usize {
        self.n_setup + self.config.shared.len()
    }

    fn extras(&self, x: &[f64]) -> Extras {
        let mut e = Extras {
            trigger: self.config.trigger.unwrap_or(0.0),
            mean: f64::NAN,
            sd: f64::NAN,
        };
        for (p, &v) in self.config.shared.iter().zip(&x[self.n_setup..]) {
            match p.name {
                TRIGGER_FORCE => e.trigger = v,
                VELOCITY_MEAN => e.mean = v,
                VELOCITY_SD => e.sd = v,
                _ => {}
            }
        }
        e
    }

    /// Fit residual rows beyond the observations, in order: per recording its
    /// [`RecordingsConfig::extra_rows`].
    pub fn n_extra_rows(&self) -> usize {
        (0..self.model.plans().len())
            .map(|r| self.config.extra_rows(r))
            .sum()
    }

    /// Every recording's nuisances at their conditional mode at parameters `x` (setup
    /// parameters, then the shared ones), with `sigma_scale[row]` multiplying each
    /// row's sigma (noise scales; all 1 without).
    ///
    /// # Errors
    /// A failed solve, or a recording whose prediction fails at its start.
    pub fn evaluate(&self, x: &[f64], sigma_scale: &[f64]) -> Result<Evaluation, ForwardError> {
        if x.len() != self.n_params() {
            return Err(ForwardError::Dimension {
                given: x.len(),
                expected: self.n_params(),
            });
        }
        let extra = self.extras(x);
        if let Some(bad) = [extra.trigger, extra.sd]
            .into_iter()
            .find(|v| v.is_finite() && *v < 0.0)
        {
            return Err(ForwardError::Strike(format!(
                "a trigger force or speed sd of {bad} is below 0"
            )));
        }
        let solve = self.model.solve(&x[..self.n_setup])?;
        let fits = self
            .model
            .plans()
            .iter()
            .enumerate()
            .map(|(r, plan)| self.fit_recording(&solve, r, plan, &extra, sigma_scale))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Evaluation { solve, fits })
    }

    /// [`PerRecording::evaluate`] for one recording only: its error, if it has one.
    ///
    /// # Errors
    /// The solve's or the recording's error.
    pub fn check_recording(&self, x: &[f64], plan: &RecordingPlan) -> Result<(), ForwardError> {
        let extra = self.extras(x);
        let solve = self.model.solve(&x[..self.n_setup])?;
        let r = self
            .model
            .plans()
            .iter()
            .position(|p| p.name == plan.name)
            .unwrap_or(0);
        self.fit_recording(&solve, r, plan, &extra, &[]).map(|_| ())
    }

    /// Predictions of every row at the conditional modes, in row order.
    pub fn predictions(&self, eval: &Evaluation) -> Vec<f64> {
        let mut out = vec![f64::NAN; self.values.len()];
        for (plan, fit) in self.model.plans().iter().zip(&eval.fits) {
            for (&row, &p) in plan.rows.iter().zip(&fit.predictions) {
                out[row] = p;
            }
        }
        out
    }

    /// The fit's residuals (module docs): data residuals in row order, then per
    /// recording its speed terms and `sqrt(-2 ln P_r)` with an unknown phase.
    pub fn fit_residuals(&self, eval: &Evaluation) -> Vec<f64> {
        let mut out = vec![0.0; self.values.len()];
        for (plan, fit) in self.model.plans().iter().zip(&eval.fits) {
            for (&row, &e) in plan.rows.iter().zip(&fit.residuals) {
                out[row] = e;
            }
        }
        for fit in &eval.fits {
            out.extend(&fit.speed_residuals);
            if self.config.phase_unknown() {
                out.push((-2.0 * fit.ln_window).max(0.0).sqrt());
            }
        }
        out
    }

    /// The log likelihood of the shared parameters: the sum of the recordings' log
    /// marginals (module docs).
    pub fn ln_likelihood(&self, eval: &Evaluation) -> f64 {
        eval.fits.iter().map(|f| f.ln_marginal).sum()
    }

    /// Every recording's log likelihood `ln p(y_r | theta)`, normalized: its log
    /// marginal (module docs) plus the data's Gaussian normalization
    /// `-sum_i ln(sigma_i s_i sqrt(2 pi)) - ln det R_r / 2` (`s_i` the rows' noise
    /// scales, `R_r` their correlations), in the observations' order of recordings.
    /// The pointwise log likelihood of leave-one-recording-out cross-validation
    /// ([`crate::loo`]): with it, `elpd_loo` is a proper log predictive density of the
    /// recordings' observations.
    pub fn pointwise_log_likelihood(&self, eval: &Evaluation, sigma_scale: &[f64]) -> Vec<f64> {
        let half_ln_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
        eval.fits
            .iter()
            .zip(self.model.plans())
            .zip(&self.whiteners)
            .map(|((f, plan), w)| {
                let norm: f64 = plan
                    .rows
                    .iter()
                    .map(|&row| {
                        let s = sigma_scale.get(row).copied().unwrap_or(1.0);
                        (self.values[row].1 * s).ln() + half_ln_2pi
                    })
                    .sum();
                f.ln_marginal - norm - 0.5 * w.ln_det()
            })
            .collect()
    }

    /// Recording `r`'s whitening of its rows' residuals (in its plan's order of rows).
    pub fn whitener(&self, r: usize) -> &Whitener {
        &self.whiteners[r]
    }

    /// Predictions of every row, in row order, with each recording at its own
    /// `(V_r, phi_r, trigger delay)` of `draws` ([`PerRecording::conditional_draws`]):
    /// a draw of the model's prediction from the joint posterior, as posterior
    /// predictive checks need it ([`crate::ppc`]). A recording whose draw cannot be
    /// simulated keeps its predictions at the conditional mode.
    pub fn predictions_at(&self, eval: &Evaluation, draws: &[[f64; 3]]) -> Vec<f64> {
        let mut out = vec![f64::NAN; self.values.len()];
        for ((plan, fit), d) in self.model.plans().iter().zip(&eval.fits).zip(draws) {
            let pred = eval
                .solve
                .predict(plan, d[0], d[2] + d[1])
                .ok()
                .filter(|p| p.iter().all(|x| x.is_finite()))
                .unwrap_or_else(|| fit.predictions.clone());
            for (&row, &p) in plan.rows.iter().zip(&pred) {
                out[row] = p;
            }
        }
        out
    }

    /// One draw of every recording's `(V_r, phi_r, trigger delay)` from its conditional
    /// Laplace approximation, from a stream seeded by `seed` (module docs).
    pub fn conditional_draws(&self, eval: &Evaluation, x: &[f64], seed: u64) -> Vec<[f64; 3]> {
        use rand::Rng;
        let extra = self.extras(x);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        eval.fits
            .iter()
            .map(|f| {
                let c = f.covariance;
                let z: f64 = rng.sample(rand_distr::StandardNormal);
                let (v, phi) = match self.config.phase {
                    Ok([a, b]) if !f.phase_informed => {
                        let u: f64 = rng.random();
                        (f.velocity + c[0][0].max(0.0).sqrt() * z, a + u * (b - a))
                    }
                    Ok([a, b]) => {
                        let s = c[1][1].max(0.0).sqrt();
                        let phi = if s > 0.0 {
                            Prior::new(
                                PriorSpec::TruncatedNormal {
                                    mean: f.phase,
                                    sd: s,
                                    lower: Some(a),
                                    upper: Some(b),
                                },
                                None,
                            )
                            .map(|p| p.sample(&mut rng))
                            .unwrap_or(f.phase.clamp(a, b))
                        } else {
                            f.phase.clamp(a, b)
                        };
                        let (mean, var) = if c[1][1] > 0.0 {
                            (
                                f.velocity + c[0][1] / c[1][1] * (phi - f.phase),
                                c[0][0] - c[0][1] * c[0][1] / c[1][1],
                            )
                        } else {
                            (f.velocity, c[0][0])
                        };
                        (mean + var.max(0.0).sqrt() * z, phi)
                    }
                    Err(known) => (f.velocity + c[0][0].max(0.0).sqrt() * z, known),
                };
                let delay = eval
                    .solve
                    .trigger_delay(v.max(1e-6), extra.trigger)
                    .unwrap_or(f64::NAN);
                [v, phi, delay]
            })
            .collect()
    }

    /// Gauss-Newton for recording `r`'s mode, then its Laplace marginal (module docs).
    fn fit_recording(
        &self,
        solve: &SharedSolve,
        r: usize,
        plan: &RecordingPlan,
        extra: &Extras,
        sigma_scale: &[f64],
    ) -> Result<RecordingFit, ForwardError> {
        let terms = self.config.speed_terms(r, extra);
        let whitener = &self.whiteners[r];
        let known_phase = self.config.phase.err();
        let sigma: Vec<f64> = plan
            .rows
            .iter()
            .map(|&row| self.values[row].1 * sigma_scale.get(row).copied().unwrap_or(1.0))
            .collect();
        let obs: Vec<f64> = plan.rows.iter().map(|&row| self.values[row].0).collect();
        let trigger = |v: f64| solve.trigger_delay(v, extra.trigger);
        // State: (V, phi); its residuals (data rows, then the speed terms) and their
        // sum of squares, the Gaussian part Q.
        struct Point {
            v: f64,
            phi: f64,
            delay: f64,
            pred: Vec<f64>,
            e: Vec<f64>,
            q: f64,
        }
        let eval_at = |v: f64, phi: f64| -> Result<Point, ForwardError> {
            if !(v.is_finite() && v > 0.0 && phi.is_finite()) {
                return Err(ForwardError::Strike(format!(
                    "strike speed {v} m/s, phase {phi} s"
                )));
            }
            let delay = trigger(v)?;
            let pred = solve.predict(plan, v, delay + phi)?;
            let mut e: Vec<f64> = pred
                .iter()
                .zip(&obs)
                .zip(&sigma)
                .map(|((f, y), s)| (f - y) / s)
                .collect();
            whitener.whiten(&mut e);
            e.extend(terms.iter().map(|(m, t)| (v - m) / t));
            let q = e.iter().map(|x| x * x).sum();
            Ok(Point {
                v,
                phi,
                delay,
                pred,
                e,
                q,
            })
        };
        let [a, b] = self.config.phase.unwrap_or([0.0, 0.0]);
        let phi0 = known_phase.unwrap_or(0.5 * (a + b));
        let centre = (self.config.centre_speed(r, extra), phi0);
        let mut pt = match self.starts.get(r).copied().flatten() {
            // A warm start (PerRecording::sample_near); the phase stays put when known.
            Some((v, phi)) => {
                eval_at(v, known_phase.unwrap_or(phi)).or_else(|_| eval_at(centre.0, centre.1))?
            }
            None => eval_at(centre.0, centre.1)?,
        };
        // A recording without a time on its clock (only peaks kept) says nothing of its
        // phase: the phase's posterior is its prior, integrated out exactly; the speed
        // alone is searched (the phase stays at the window's centre, which the
        // predictions of peaks do not feel but through the frame grid).
        let so = RecordingsModel::clock_sensitivity(plan);
        let clock_free = so.iter().all(|&c| c == 0.0);
        let dim = if known_phase.is_some() || clock_free {
            1
        } else {
            2
        };
        // Jacobian (rows: data, speed terms; columns V, phi) at a point.
        let jacobian = |p: &Point| -> Result<Vec<[f64; 2]>, ForwardError> {
            let eps = 1e-6;
            let slope = if extra.trigger > 0.0 {
                let hi = trigger(p.v * (1.0 + eps))?;
                let lo = trigger(p.v * (1.0 - eps))?;
                (hi - lo) / (2.0 * eps * p.v)
            } else {
                0.0
            };
            let origin = p.delay + p.phi;
            let sv = solve.speed_sensitivity(plan, &p.pred, p.v, origin)?;
            let (mut c0, mut c1): (Vec<f64>, Vec<f64>) = sv
                .iter()
                .zip(&so)
                .zip(&sigma)
                .map(|((dv, dox), s)| ((dv + dox * slope) / s, dox / s))
                .unzip();
            whitener.whiten(&mut c0);
            whitener.whiten(&mut c1);
            let mut j: Vec<[f64; 2]> = c0.into_iter().zip(c1).map(|(a, b)| [a, b]).collect();
            j.extend(terms.iter().map(|(_, t)| [1.0 / t, 0.0]));
            Ok(j)
        };
        let normal = |j: &[[f64; 2]]| -> [[f64; 2]; 2] {
            let mut h = [[0.0; 2]; 2];
            for row in j {
                for i in 0..2 {
                    for k in 0..2 {
                        h[i][k] += row[i] * row[k];
                    }
                }
            }
            h
        };
        let mut lambda = 1e-9;
        for _ in 0..GN_MAX_ITERATIONS {
            let j = jacobian(&pt)?;
            let h = normal(&j);
            let mut g = [0.0; 2];
            for (row, ei) in j.iter().zip(&pt.e) {
                g[0] += row[0] * ei;
                g[1] += row[1] * ei;
            }
            // Converged when the full Gauss-Newton step would lower Q by less than
            // GN_TOLERANCE (the mode then lies within sqrt(GN_TOLERANCE) of its sd):
            // trying it anyway would only meet the predictions' rounding, which
            // rejects step after step.
            let full_decrease = solve_damped(&h, &g, 0.0, dim)
                .map_or(f64::INFINITY, |full| -(g[0] * full[0] + g[1] * full[1]));
            if full_decrease < GN_TOLERANCE {
                break;
            }
            let mut accepted = false;
            let mut step = [0.0; 2];
            for _ in 0..30 {
                let d = solve_damped(&h, &g, lambda, dim);
                let Some(d) = d else {
                    lambda *= 10.0;
                    continue;
                };
                if -(g[0] * d[0] + g[1] * d[1]) < GN_TOLERANCE {
                    // Damped to below the tolerance: nothing left to gain.
                    break;
                }
                let trial = eval_at(pt.v + d[0], pt.phi + d[1]);
                match trial {
                    Ok(t) if t.q <= pt.q => {
                        step = d;
                        pt = t;
                        accepted = true;
                        lambda = (lambda * 0.1).max(1e-12);
                        break;
                    }
                    // Within GN_STALL of the mode, a rejected step means the
                    // derivatives (the speed scaling's, which do not see the frame
                    // grid's effect on sampled peaks) no longer point downhill: stop.
                    _ if full_decrease < self.stall => break,
                    _ => lambda = (lambda * 10.0).max(1e-6),
                }
            }
            // Converged when the step is negligible against the conditional posterior's
            // width (its squared Mahalanobis length below GN_TOLERANCE).
            let q_step = h[0][0] * step[0] * step[0]
                + 2.0 * h[0][1] * step[0] * step[1]
                + h[1][1] * step[1] * step[1];
            if !accepted || q_step < GN_TOLERANCE {
                break;
            }
        }
        let j = jacobian(&pt)?;
        let h = normal(&j);
        let mut residuals = std::mem::take(&mut pt.e);
        let speed_residuals = residuals.split_off(obs.len());
        let ln_norm: f64 = terms
            .iter()
            .map(|(_, t)| (t * (2.0 * std::f64::consts::PI).sqrt()).ln())
            .sum();
        let two_pi = 2.0 * std::f64::consts::PI;
        let (covariance, ln_window, ln_marginal) = if dim == 1 {
            let hvv = h[0][0];
            // With an unknown phase that nothing informs, its variance is the window's.
            let phase_var = if known_phase.is_none() {
                (b - a).powi(2) / 12.0
            } else {
                0.0
            };
            (
                [[1.0 / hvv, 0.0], [0.0, phase_var]],
                0.0,
                -0.5 * pt.q + 0.5 * two_pi.ln() - 0.5 * hvv.ln() - ln_norm,
            )
        } else {
            let det = h[0][0] * h[1][1] - h[0][1] * h[1][0];
            if !(det.is_finite() && det > 0.0) {
                return Err(ForwardError::Strike(format!(
                    "recording {:?}: its speed and phase are not determined by its observations (curvature determinant {det})",
                    plan.name
                )));
            }
            let c = [
                [h[1][1] / det, -h[0][1] / det],
                [-h[1][0] / det, h[0][0] / det],
            ];
            let s = c[1][1].sqrt();
            let lw = ln_normal_interval((a - pt.phi) / s, (b - pt.phi) / s);
            (
                c,
                lw,
                -0.5 * pt.q + two_pi.ln() - 0.5 * det.ln() + lw - (b - a).ln() - ln_norm,
            )
        };
        let speed_precision: f64 = terms.iter().map(|(_, t)| 1.0 / (t * t)).sum();
        let fitted_dof = (dim as f64 - covariance[0][0] * speed_precision).clamp(0.0, dim as f64);
        Ok(RecordingFit {
            velocity: pt.v,
            phase: pt.phi,
            fitted_dof,
            trigger_delay: pt.delay,
            covariance,
            predictions: pt.pred,
            residuals,
            speed_residuals,
            ln_window,
            ln_marginal,
            phase_informed: !clock_free,
        })
    }
}

/// The step `-(H + lambda diag H) d = g` in the first `dim` coordinates; None if singular.
fn solve_damped(h: &[[f64; 2]; 2], g: &[f64; 2], lambda: f64, dim: usize) -> Option<[f64; 2]> {
    let a = h[0][0] * (1.0 + lambda);
    if dim == 1 {
        return (a > 0.0).then(|| [-g[0] / a, 0.0]);
    }
    let d = h[1][1] * (1.0 + lambda);
    let det = a * d - h[0][1] * h[1][0];
    if !(det.is_finite() && det > 0.0) {
        return None;
    }
    Some([
        -(d * g[0] - h[0][1] * g[1]) / det,
        -(a * g[1] - h[1][0] * g[0]) / det,
    ])
}

/// `ln(Phi(hi) - Phi(lo))` for the standard normal, accurate in both tails.
pub fn ln_normal_interval(lo: f64, hi: f64) -> f64 {
    if hi <= lo {
        return f64::NEG_INFINITY;
    }
    // Upper tail Q(x) = erfc(x / sqrt 2) / 2; use the side where both are small.
    if lo > 0.0 {
        let (ql, qh) = (ln_upper_tail(lo), ln_upper_tail(hi));
        ql + (-(qh - ql).exp()).ln_1p()
    } else if hi < 0.0 {
        ln_normal_interval(-hi, -lo)
    } else {
        let tails = 0.5 * statrs::function::erf::erfc(-lo / std::f64::consts::SQRT_2)
            + 0.5 * statrs::function::erf::erfc(hi / std::f64::consts::SQRT_2);
        // tails = Phi(lo) + Q(hi) < 1.
        (-tails).ln_1p()
    }
}

/// `ln Q(x)`, the standard normal's upper tail, for x >= 0.
fn ln_upper_tail(x: f64) -> f64 {
    if x < 30.0 {
        (0.5 * statrs::function::erf::erfc(x / std::f64::consts::SQRT_2)).ln()
    } else {
        // Mills' ratio: Q(x) = phi(x) / x (1 - 1/x^2 + 3/x^4 - ...).
        let x2 = x * x;
        -0.5 * x2 - x.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln()
            + (-1.0 / x2 + 3.0 / (x2 * x2)).ln_1p()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use statrs::distribution::{ContinuousCDF, Normal};

    #[test]
    fn the_window_probability_matches_statrs_and_its_tails() {
        let n = Normal::new(0.0, 1.0).unwrap();
        for (lo, hi) in [
            (-1.0, 1.0),
            (-3.0, 0.5),
            (0.2, 2.0),
            (-2.5, -0.3),
            (4.0, 6.0),
        ] {
            let want = (n.cdf(hi) - n.cdf(lo)).ln();
            let got = ln_normal_interval(lo, hi);
            assert!(
                (got - want).abs() < 1e-9 * want.abs().max(1.0),
                "{lo} {hi}: {got} {want}"
            );
        }
        // Far in a tail, where the difference of CDFs is 0 in f64: the Mills-ratio value.
        let far = ln_normal_interval(40.0, 41.0);
        let want = -800.0 - 40f64.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln();
        assert!((far - want).abs() < 1e-3, "{far} {want}");
        assert_eq!(ln_normal_interval(1.0, 1.0), f64::NEG_INFINITY);
        assert_eq!(
            ln_normal_interval(-40.0, -39.0),
            ln_normal_interval(39.0, 40.0)
        );
    }

    #[test]
    fn the_damped_step_solves_the_normal_equations() {
        let h = [[4.0, 1.0], [1.0, 3.0]];
        let g = [1.0, 2.0];
        let d = solve_damped(&h, &g, 0.0, 2).unwrap();
        assert!((4.0 * d[0] + d[1] + 1.0).abs() < 1e-14);
        assert!((d[0] + 3.0 * d[1] + 2.0).abs() < 1e-14);
        let d1 = solve_damped(&h, &g, 0.0, 1).unwrap();
        assert_eq!(d1, [-0.25, 0.0]);
    }
}
