//! Planning an experiment (`beadfit design DESIGN.toml --out DIR`): which interfaces to
//! film, at which striker speeds and how often, for a target precision of the
//! material's parameters, before the camera is booked.
//!
//! ```toml
//! name = "ptfe_design"
//! setup = "../data/reference/synth_setups/ptfe_chain.toml"   # the nominal chain
//! [[parameter]]                      # as in a study, plus what the lab believes now
//! target = "material.ptfe.youngs_modulus"
//! bounds = [1.0e8, 1.0e10]
//! prior = { distribution = "lognormal", median = 1.0e9, sigma = 1.0 }   # the analysis's
//! design_prior = { distribution = "lognormal", median = 8.5e8, sigma = 0.1 }  # default: prior
//! [strikes]
//! scatter = 0.11          # sd of a strike's speed about its ramp's nominal, m/s (0.10)
//! measured_sd = 0.0       # sd of a measured speed, m/s; 0 (default): not measured
//! trigger_force = 5.0     # the rig's trigger threshold, N, known (default 5)
//! phase = "window"        # "window" (default): uniform over a frame; "known"
//! frames = 1000           # frames per recording; default: the setup's duration
//! [camera]                # the virtual camera's settings (frame rate, pixel size, noise)
//! [candidates]
//! interfaces = [1, 4, 7]  # default: every interface
//! speeds = [1.0, 1.29, 1.6]   # nominal speeds of the ramp heights, m/s; default the setup's
//! [plan]
//! budget = 23             # strikes
//! criterion = "damping.ptfe.ptfe.alpha"   # a parameter's expected sd, or "d_optimal" (default)
//! evaluate = "plan.csv"  # optional: a plan of your own, evaluated beside the chosen one
//! ```
//!
//! **Method.** A pilot virtual experiment films every candidate once at the nominal
//! point with the design's camera, and `observe`'s second pass at the truth gives each
//! recording's rows, sigmas and correlations: the noise model of the likelihood
//! ([`beadfit_measure::reduce::reduce_recordings_at_model`]), with the rows a study uses
//! by default (every kind but the times to peak,
//! [`beadfit_infer::calibrate::study::default_use`]). At each of `draws`
//! points from the design prior, every candidate's whitened sensitivities to the
//! parameters, its speed and its phase ([`beadfit_infer::design::recording_jacobian`])
//! give (a) the information with its speed and phase marginalized, the phase window as
//! a normal of its variance, which ranks candidates in the plan's search
//! ([`beadfit_infer::design::plan`]), and (b) the linearized model in which simulated
//! experiments, every window exact, give the plan's expected posterior sds and the
//! scatter of its posterior means ([`beadfit_infer::design::linear`]). Experiment `m`
//! uses draw `m mod draws`: the sds are averaged over the design prior.
//!
//! The sds of the pilot are those at the nominal point; at other draws the same sigmas
//! are used (peak-force sigmas scale with the force, so a design prior that moves the
//! force much makes them approximate).

use std::path::{Path, PathBuf};

use nalgebra::DMatrix;
use rand::SeedableRng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use beadfit_core::dataset::{write_observations_with_correlations, Observations, RecordingSet};
use beadfit_core::file::FileError;
use beadfit_core::output::{write_file_atomic, write_json_atomic, AtomicDir, OutputError};
use beadfit_core::paths::resolve;
use beadfit_infer::design::linear::{
    simulate_plan, LinearRecording, LocalPrior, SimulationSummary,
};
use beadfit_infer::design::plan::{Candidate, Constraints, Criterion, PlanError, Problem};
use beadfit_infer::design::{
    conditional_information, recording_jacobian_with, shared_solves, Strike,
};
use beadfit_infer::prior::{Prior, PriorSpec};
use beadfit_measure::fit_point::FitPoint;
use beadfit_measure::reduce::{reduce_recordings_at_model, ReduceSettings};
use beadfit_measure::synth::{
    plan_strikes, synthesize_per_interface, PerInterfaceSettings, PlannedStrike, Protocol,
    SynthError, SynthSettings,
};
use beadfit_measure::{CameraSettings, ExtractionSettings};
use beadfit_model::forward::{ForwardError, Sampling};
use beadfit_model::protocol::{RecordingsModel, RecordingsSettings};
use beadfit_model::setup::{Setup, SetupError};

mod render;

/// A parameter of the design: a study's, with the lab's present belief.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DesignParameter {
    /// Dotted path of a numeric setup field.
    pub target: String,
    /// Bounds; default the prior's support.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bounds: Option<[f64; 2]>,
    /// The analysis's prior (its precision adds to the plan's information).
    pub prior: PriorSpec,
    /// What the lab believes before the experiment: the design draws come from it.
    /// Default: the prior.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub design_prior: Option<PriorSpec>,
}

/// How a recording's phase is known.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PhaseChoice {
    /// Uniform over one frame (a free-running frame clock). The default.
    #[default]
    Window,
    /// Known (the camera records the trigger within the frame).
    Known,
}

/// `[strikes]`: what is known of each strike. Every key has a default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StrikesSpec {
    /// sd of a strike's speed about its ramp's nominal, m/s (the speed's prior).
    /// Default 0.10 (the paper's spread over ten strikes: 0.102 steel, 0.110 PTFE).
    pub scatter: f64,
    /// sd of each strike's measured speed, m/s; 0: not measured. Default 0.
    pub measured_sd: f64,
    /// The trigger threshold on the sensor's force, N, known. Default 5.
    pub trigger_force: f64,
    /// The phase. Default a window of one frame.
    pub phase: PhaseChoice,
    /// Frames per recording: the record spans `frames / frame_rate` s after impact
    /// (the setup's `simulation.duration` is set to it). Default: the setup's duration.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frames: Option<usize>,
}

impl Default for StrikesSpec {
    fn default() -> Self {
        StrikesSpec {
            scatter: 0.10,
            measured_sd: 0.0,
            trigger_force: beadfit_measure::synth::DEFAULT_TRIGGER_FORCE,
            phase: PhaseChoice::Window,
            frames: None,
        }
    }
}

/// `[candidates]`: the recordings a plan may use.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CandidatesSpec {
    /// Interfaces that can be filmed. Default: every one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub interfaces: Option<Vec<usize>>,
    /// Nominal speeds of the ramp heights, m/s. Default: the setup's speed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub speeds: Option<Vec<f64>>,
}

/// `[plan]`: the budget, the criterion, the constraints and the simulation's sizes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlanSpec {
    /// Strikes. Default 0: must be given (at least 1).
    pub budget: usize,
    /// `"d_optimal"` (default) or a parameter's target: its expected posterior sd.
    pub criterion: String,
    /// Distinct speeds a plan must use. Default 2 (1 with one candidate speed).
    pub min_speeds: Option<usize>,
    /// Recordings at each of those speeds. Default 2.
    pub per_speed: usize,
    /// Equal stretches of the chain, each filmed at least once. Default 3.
    pub sections: usize,
    /// Times one candidate may be filmed. Default 4.
    pub max_repeats: usize,
    /// Points drawn from the design prior. Default 16.
    pub draws: usize,
    /// Simulated experiments per reported plan. Default 400.
    pub experiments: usize,
    /// Random plans per budget in the figures. Default 10.
    pub random_plans: usize,
    /// Seed of every random draw (design points, the pilot, simulated experiments).
    /// Default 1.
    pub seed: u64,
    /// A plan to evaluate beside the chosen one (a plan.csv: `interface,speed` rows, one
    /// per strike, relative to the design file), e.g. the lab's usual protocol. Its
    /// strikes must be candidates. Default: none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub evaluate: Option<PathBuf>,
}

impl Default for PlanSpec {
    fn default() -> Self {
        PlanSpec {
            budget: 0,
            criterion: "d_optimal".into(),
            min_speeds: None,
            per_speed: 2,
            sections: 3,
            max_repeats: 4,
            draws: 16,
            experiments: 400,
            random_plans: 10,
            seed: 1,
            evaluate: None,
        }
    }
}

/// A design file as written (module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DesignSpec {
    /// Name.
    pub name: String,
    /// The nominal setup, relative to the design file.
    pub setup: PathBuf,
    /// The shared parameters.
    #[serde(rename = "parameter")]
    pub parameters: Vec<DesignParameter>,
    /// What is known of each strike.
    #[serde(default)]
    pub strikes: StrikesSpec,
    /// The camera.
    #[serde(default)]
    pub camera: CameraSettings,
    /// Edge extraction of the pilot.
    #[serde(default)]
    pub extraction: ExtractionSettings,
    /// Reduction of the pilot's traces.
    #[serde(default)]
    pub reduce: ReduceSettings,
    /// The candidates.
    #[serde(default)]
    pub candidates: CandidatesSpec,
    /// The plan.
    pub plan: PlanSpec,
}

/// A refused design or a failed run.
#[derive(Debug, thiserror::Error)]
pub enum DesignError {
    /// The file could not be read, is not TOML of the design file's shape, or a key's
    /// value is not allowed.
    #[error(transparent)]
    File(#[from] beadfit_core::file::FileError),
    /// The setup is refused.
    #[error("setup of design {design}: {source}")]
    Setup {
        /// The design file.
        design: PathBuf,
        /// The cause.
        source: Box<SetupError>,
    },
    /// The pilot virtual experiment failed.
    #[error("pilot experiment of design {design}: {source}")]
    Pilot {
        /// The design file.
        design: PathBuf,
        /// The cause.
        source: Box<SynthError>,
    },
    /// The forward model failed.
    #[error("design {design}: {source}")]
    Model {
        /// The design file.
        design: PathBuf,
        /// The cause.
        source: Box<ForwardError>,
    },
    /// No plan meets the constraints.
    #[error("{path}: [plan]: {source}")]
    Plan {
        /// The design file.
        path: PathBuf,
        /// The cause.
        source: PlanError,
    },
    /// A candidate set that cannot identify a parameter.
    #[error("{path}: the candidates cannot identify {target}: {reason}")]
    Unidentified {
        /// The design file.
        path: PathBuf,
        /// The parameter.
        target: String,
        /// Why.
        reason: String,
    },
    /// Writing the outputs.
    #[error(transparent)]
    Output(#[from] OutputError),
    /// Writing the pilot's observations.
    #[error(transparent)]
    Dataset(#[from] beadfit_core::dataset::DatasetError),
    /// A figure.
    #[error(transparent)]
    Figure(#[from] crate::figure::FigureError),
}

/// A checked design.
#[derive(Debug, Clone)]
pub struct Design {
    /// As written.
    pub spec: DesignSpec,
    /// The design file.
    pub path: PathBuf,
    /// The nominal setup.
    pub setup: Setup,
    /// The targets.
    pub targets: Vec<String>,
    /// Their nominal values (the setup's).
    pub nominal: Vec<f64>,
    /// The analysis priors.
    pub priors: Vec<Prior>,
    /// The design priors.
    pub design_priors: Vec<Prior>,
    /// The candidate interfaces.
    pub interfaces: Vec<usize>,
    /// The candidate speeds, increasing.
    pub speeds: Vec<f64>,
    /// The criterion.
    pub criterion: Criterion,
    /// The constraints.
    pub constraints: Constraints,
}

impl Design {
    /// Reads and checks a design file (every key, once; module docs).
    ///
    /// # Errors
    /// [`DesignError`] naming the file, the key and the bad value.
    pub fn from_path(path: impl AsRef<Path>) -> Result<Design, DesignError> {
        let path = path.as_ref().to_path_buf();
        let text = beadfit_core::file::read_text(&path, "design")?;
        let spec: DesignSpec = beadfit_core::file::parse_toml(&text, &path)?;
        Design::from_spec(spec, path)
    }

    /// Checks `spec`, read from `path`.
    ///
    /// # Errors
    /// As [`Design::from_path`].
    pub fn from_spec(spec: DesignSpec, path: PathBuf) -> Result<Design, DesignError> {
        let invalid = |key: &str, value: String, reason: &str| {
            DesignError::from(FileError::invalid(&path, key, value, reason))
        };
        let base = path.parent().unwrap_or(Path::new("."));
        let setup =
            Setup::from_path(resolve(base, &spec.setup)).map_err(|source| DesignError::Setup {
                design: path.clone(),
                source: Box::new(source),
            })?;
        spec.camera
            .validate()
            .map_err(|e| invalid("camera", "{..}".into(), &e.to_string()))?;
        let setup = match spec.strikes.frames {
            None => setup,
            Some(frames) => {
                if frames < 3 {
                    return Err(invalid(
                        "strikes.frames",
                        frames.to_string(),
                        "a recording needs at least 3 frames",
                    ));
                }
                let mut s = setup.spec().clone();
                s.simulation.duration = frames as f64 / spec.camera.frame_rate_hz;
                Setup::from_spec(s, resolve(base, &spec.setup))
                    .map_err(|e| invalid("strikes.frames", frames.to_string(), &e.to_string()))?
            }
        };
        if spec.parameters.is_empty() {
            return Err(invalid(
                "parameter",
                "[]".into(),
                "a design needs at least one [[parameter]]",
            ));
        }
        let (targets, nominal, priors, design_priors) = design_parameters(&spec, &setup, &invalid)?;
        let (interfaces, speeds) = candidates(&spec, &setup, &invalid)?;
        let n = setup.n_beads();
        let s = &spec.strikes;
        if !(s.scatter.is_finite() && s.scatter > 0.0) {
            return Err(invalid(
                "strikes.scatter",
                s.scatter.to_string(),
                "the sd of a strike's speed must be > 0 (m/s)",
            ));
        }
        if !(s.measured_sd.is_finite() && s.measured_sd >= 0.0) {
            return Err(invalid(
                "strikes.measured_sd",
                s.measured_sd.to_string(),
                "must be >= 0 (m/s; 0: not measured)",
            ));
        }
        if !(s.trigger_force.is_finite() && s.trigger_force >= 0.0) {
            return Err(invalid(
                "strikes.trigger_force",
                s.trigger_force.to_string(),
                "must be >= 0 (N)",
            ));
        }
        let p = &spec.plan;
        if p.budget < 1 {
            return Err(invalid(
                "plan.budget",
                p.budget.to_string(),
                "a plan needs at least one strike",
            ));
        }
        let criterion = if p.criterion == "d_optimal" {
            Criterion::DOptimal
        } else {
            match targets.iter().position(|t| *t == p.criterion) {
                Some(j) => Criterion::Variance(j),
                None => {
                    return Err(invalid(
                        "plan.criterion",
                        format!("{:?}", p.criterion),
                        &format!(
                            "expected \"d_optimal\" or a parameter's target ({})",
                            targets.join(", ")
                        ),
                    ))
                }
            }
        };
        if p.random_plans >= 1 << 20 {
            return Err(invalid(
                "plan.random_plans",
                p.random_plans.to_string(),
                "must be below 1048576",
            ));
        }
        for (key, v, min) in [
            ("plan.max_repeats", p.max_repeats, 1),
            ("plan.draws", p.draws, 1),
            ("plan.experiments", p.experiments, 10),
        ] {
            if v < min {
                return Err(invalid(key, v.to_string(), &format!("must be >= {min}")));
            }
        }
        let constraints = Constraints {
            min_speeds: p.min_speeds.unwrap_or(speeds.len().min(2)),
            per_speed: p.per_speed,
            sections: p.sections,
            max_repeats: p.max_repeats,
        };
        if constraints.sections > n - 1 {
            return Err(invalid(
                "plan.sections",
                constraints.sections.to_string(),
                &format!("the chain has {} interfaces", n - 1),
            ));
        }
        Ok(Design {
            spec,
            path,
            setup,
            targets,
            nominal,
            priors,
            design_priors,
            interfaces,
            speeds,
            criterion,
            constraints,
        })
    }

    /// The speed's prior precision of each strike, 1/(m/s)^2.
    pub fn speed_precision(&self) -> f64 {
        let s = &self.spec.strikes;
        let mut p = s.scatter.powi(-2);
        if s.measured_sd > 0.0 {
            p += s.measured_sd.powi(-2);
        }
        p
    }

    /// The candidates as planned strikes, in order: speed by speed, interface by
    /// interface.
    pub fn candidate_strikes(&self) -> Vec<PlannedStrike> {
        self.speeds
            .iter()
            .flat_map(|&speed| {
                self.interfaces
                    .iter()
                    .map(move |&interface| PlannedStrike { interface, speed })
            })
            .collect()
    }
}

/// One recording of a plan in design.json.
#[derive(Debug, Clone, Serialize)]
pub struct PlannedRow {
    /// Interface.
    pub interface: usize,
    /// Nominal speed, m/s.
    pub speed: f64,
    /// Strikes.
    pub strikes: usize,
}

/// A parameter's expected precision under a plan.
#[derive(Debug, Clone, Serialize)]
pub struct ParameterPrecision {
    /// Target.
    pub target: String,
    /// Nominal value.
    pub nominal: f64,
    /// Expected posterior sd (simulated experiments, module docs).
    pub expected_sd: f64,
    /// The scatter (rms) of the simulated posterior means about the truth.
    pub scatter: f64,
    /// The Gaussian approximation's sd (the search's ranking).
    pub gaussian_sd: f64,
}

/// The expected sd of e for a plan.
#[derive(Debug, Clone, Serialize)]
pub struct RestitutionPrecision {
    /// Contacts.
    pub contacts: Vec<usize>,
    /// Impact speed, m/s.
    pub speed: f64,
    /// e at the nominal point.
    pub e: f64,
    /// Its expected sd (delta method on the expected covariance).
    pub expected_sd: f64,
}

/// A plan and what it is expected to give.
#[derive(Debug, Clone, Serialize)]
pub struct PlanReport {
    /// What it is.
    pub label: String,
    /// Strikes.
    pub strikes: usize,
    /// Its recordings.
    pub recordings: Vec<PlannedRow>,
    /// Every parameter's expected precision.
    pub parameters: Vec<ParameterPrecision>,
    /// e of every contact kind at the nominal speed.
    pub restitution: Vec<RestitutionPrecision>,
    /// Distinct speeds used.
    pub speeds_used: usize,
    /// Simulated experiments and their smallest importance sample.
    pub experiments: usize,
    /// Smallest effective sample size of an experiment's importance sample.
    pub min_ess: f64,
}

/// One point of a curve of expected sd against strikes.
#[derive(Debug, Clone, Serialize)]
pub struct CurvePoint {
    /// Strikes.
    pub strikes: usize,
    /// Expected sd of each parameter, the design's chosen plan of this size.
    pub chosen: Vec<f64>,
    /// The same, interfaces spread evenly at the nominal speed (the paper's plan
    /// thinned); None beyond the number of interfaces.
    pub every_interface: Option<Vec<f64>>,
    /// Random plans: per parameter, the median, 10 % and 90 % of their expected sds.
    pub random: Vec<[f64; 3]>,
}

/// One candidate's value along the chain.
#[derive(Debug, Clone, Serialize)]
pub struct CandidateValue {
    /// Interface.
    pub interface: usize,
    /// Nominal speed.
    pub speed: f64,
    /// Rows its recording gives.
    pub rows: usize,
    /// Per parameter: the fraction by which one more such recording lowers the
    /// expected variance of the chosen plan (Gaussian approximation).
    pub variance_reduction: Vec<f64>,
}

/// design.json.
#[derive(Debug, Clone, Serialize)]
pub struct DesignResult {
    /// beadfit version.
    pub beadfit_version: &'static str,
    /// Name.
    pub name: String,
    /// The targets.
    pub targets: Vec<String>,
    /// Their nominal values.
    pub nominal: Vec<f64>,
    /// The setup file, as resolved (absolute where it could be).
    pub setup: PathBuf,
    /// The criterion.
    pub criterion: String,
    /// The constraints.
    pub constraints: Constraints,
    /// Design draws used (of those asked; a draw the model cannot simulate is left out).
    pub draws: usize,
    /// Draws left out.
    pub draws_failed: usize,
    /// Candidates the pilot could not observe (left out), with why.
    pub candidates_left_out: Vec<(String, String)>,
    /// Observations of the pilot left out as unstable under the noise (the noise
    /// decides which pulse or peak they measure): candidate, kind, index.
    pub unstable_observations: Vec<(String, String, usize)>,
    /// The chosen plan.
    pub chosen: PlanReport,
    /// The unconstrained optimum.
    pub unconstrained: PlanReport,
    /// Every candidate interface once at the speed nearest the setup's (the paper's).
    pub every_interface: PlanReport,
    /// The plan of `[plan] evaluate`, when given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub evaluated: Option<PlanReport>,
    /// Expected sds against strikes.
    pub curve: Vec<CurvePoint>,
    /// Every candidate's value.
    pub candidates: Vec<CandidateValue>,
    /// The effective design file.
    pub spec: DesignSpec,
}

/// The per-candidate, per-draw model of a design.
struct Prepared {
    /// Per draw: the candidates' linear recordings.
    linear: Vec<Vec<LinearRecording>>,
    /// Per draw: the analysis prior about it.
    prior: Vec<LocalPrior>,
    /// The search problem.
    problem: Problem,
    /// Frame interval, s.
    dt: f64,
    /// Rows per candidate.
    rows: Vec<usize>,
}

/// Step of the prior's derivatives, as a fraction of its scale (its sd, else the width of
/// its bounds, else the value).
const PRIOR_STEP: f64 = 1e-3;

/// The analysis prior at `x` to second order ([`LocalPrior`]): its gradient and a
/// diagonal precision `-d^2 ln p / dx^2`, both by central differences, the precision at
/// least that of a normal of the prior's variance over its bounds (`12 / (hi - lo)^2`
/// for a uniform), so that a flat prior keeps the information regular.
fn local_prior(priors: &[Prior], x: &[f64]) -> LocalPrior {
    let mut precision = DMatrix::zeros(priors.len(), priors.len());
    let mut gradient = nalgebra::DVector::zeros(priors.len());
    for (j, (p, &x)) in priors.iter().zip(x).enumerate() {
        let (lo, hi) = p.support();
        let width = hi - lo;
        let scale = match p.sd() {
            Some(sd) if sd.is_finite() && sd > 0.0 => sd,
            _ if width.is_finite() && width > 0.0 => width,
            _ => x.abs().max(1e-12),
        };
        // Keep the stencil inside the support.
        let h = (PRIOR_STEP * scale).min(0.5 * (x - lo)).min(0.5 * (hi - x));
        let floor = match p.sd() {
            Some(sd) if sd.is_finite() && sd > 0.0 => sd.powi(-2),
            _ if width.is_finite() && width > 0.0 => 12.0 / (width * width),
            _ => 0.0,
        };
        let (up, mid, down) = (p.ln_pdf(x + h), p.ln_pdf(x), p.ln_pdf(x - h));
        let c = -(up - 2.0 * mid + down) / (h * h);
        let g = (up - down) / (2.0 * h);
        precision[(j, j)] = if c.is_finite() { c.max(floor) } else { floor };
        gradient[j] = if g.is_finite() && h > 0.0 { g } else { 0.0 };
    }
    LocalPrior {
        precision,
        gradient,
    }
}

/// What the pilot gives.
struct Pilot {
    /// The observations, with sigmas and correlations.
    observations: Observations,
    /// Candidates left out, with why.
    left_out: Vec<(String, String)>,
    /// Observations left out as unstable: candidate, kind, index.
    unstable: Vec<(String, String, usize)>,
}

/// The pilot: every candidate filmed once at the nominal point, reduced at the truth.
fn pilot(design: &Design) -> Result<Pilot, DesignError> {
    let spec = &design.spec;
    let settings = SynthSettings {
        seed: spec.plan.seed,
        velocity_sd: 0.0,
        camera: spec.camera.clone(),
        extraction: spec.extraction.clone(),
        reduce: spec.reduce.clone(),
        write_frames: false,
        protocol: Protocol::PerInterface(PerInterfaceSettings {
            trigger_force: spec.strikes.trigger_force,
            random_phase: true,
            plan: design.candidate_strikes(),
            ..PerInterfaceSettings::default()
        }),
    };
    let pilot_error = |source| DesignError::Pilot {
        design: design.path.clone(),
        source: Box::new(source),
    };
    let data = synthesize_per_interface(&design.setup, &settings).map_err(pilot_error)?;
    let set = RecordingSet::named(data.recordings.clone())
        .map_err(|e| pilot_error(SynthError::Dataset(e)))?;
    let point = FitPoint {
        setup: design.setup.clone(),
        recordings: data
            .truth
            .recordings
            .iter()
            .map(|r| (r.name.clone(), r.striker_velocity, r.time_origin_s))
            .collect(),
    };
    let model = |rec: &beadfit_core::dataset::Recording| point.model_traces(rec);
    let reduced = reduce_recordings_at_model(&set, &design.setup, &spec.reduce, &model)
        .map_err(|e| pilot_error(SynthError::Reduce(e)))?;
    // Name the candidates by interface and speed (the pilot's names number the
    // design's speeds).
    let named = |name: &str| match candidate_of(design, name) {
        Some((i, v)) => format!("interface {i} at {v} m/s"),
        None => name.to_string(),
    };
    let left_out = reduced
        .unmodelled
        .iter()
        .map(|(name, why)| (named(name), why.clone()))
        .collect();
    let unstable = reduced
        .unstable
        .iter()
        .map(|u| {
            (
                named(u.recording.as_deref().unwrap_or("")),
                u.kind.as_str().to_string(),
                u.index,
            )
        })
        .collect();
    // The rows a study uses by default (every kind but the times to peak:
    // beadfit_infer::calibrate::study::default_use).
    let kept: Vec<usize> = reduced
        .observations
        .iter()
        .enumerate()
        .filter(|(_, o)| o.kind != beadfit_core::dataset::ObservationKind::TimeToPeak)
        .map(|(row, _)| row)
        .collect();
    Ok(Pilot {
        observations: reduced.observations.select(&kept),
        left_out,
        unstable,
    })
}

/// The interface and speed of a pilot recording, by its name: the pilot films
/// [`Design::candidate_strikes`] as a plan, named by [`plan_strikes`].
fn candidate_of(design: &Design, name: &str) -> Option<(usize, f64)> {
    let strikes = design.candidate_strikes();
    plan_strikes(&strikes)
        .iter()
        .zip(&strikes)
        .find(|(n, _)| n.name == name)
        .map(|(_, p)| (p.interface, p.speed))
}

fn prepare(design: &Design, obs: &Observations) -> Result<Prepared, DesignError> {
    let model_error = |source| DesignError::Model {
        design: design.path.clone(),
        source: Box::new(source),
    };
    let spec = &design.spec;
    let scatter = spec.strikes.scatter;
    let fastest = design.speeds.last().copied().unwrap_or(1.0) + 4.0 * scatter;
    let model = RecordingsModel::new(
        design.setup.clone(),
        design.targets.clone(),
        obs,
        Sampling {
            frame_rate: spec.camera.frame_rate_hz,
        },
        RecordingsSettings {
            fastest: Some(fastest),
            ..RecordingsSettings::default()
        },
    )
    .map_err(model_error)?;
    let dt = model.frame_interval();
    let np = design.targets.len();
    let mut cands = Vec::new();
    for plan in model.plans() {
        let (interface, speed) = candidate_of(design, &plan.name).ok_or_else(|| {
            model_error(ForwardError::Strike(format!(
                "pilot recording {:?} is not a candidate",
                plan.name
            )))
        })?;
        cands.push((interface, speed, plan.rows.len()));
    }
    // The design points: draw k from the stream DRAW_STREAM + k of the seed.
    let points: Vec<Vec<f64>> = (0..spec.plan.draws)
        .map(|k| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(spec.plan.seed);
            rng.set_stream(DRAW_STREAM + k as u64);
            design
                .design_priors
                .iter()
                .map(|p| p.sample(&mut rng))
                .collect()
        })
        .collect();
    let speed_precision = design.speed_precision();
    let window = spec.strikes.phase == PhaseChoice::Window;
    let phase_precision = if window {
        12.0 / (dt * dt)
    } else {
        f64::INFINITY
    };
    type Draw = (Vec<DMatrix<f64>>, Vec<LinearRecording>, LocalPrior);
    let per_draw: Vec<Option<Draw>> = points
        .par_iter()
        .map(|x| {
            let solves = shared_solves(&model, x).ok()?;
            let mut infos = Vec::with_capacity(cands.len());
            let mut lins = Vec::with_capacity(cands.len());
            for (r, &(_, speed, _)) in cands.iter().enumerate() {
                let strike = Strike {
                    speed,
                    speed_sd: speed_precision.powf(-0.5),
                    trigger_force: spec.strikes.trigger_force,
                    phase: 0.5 * dt,
                    phase_sd: f64::INFINITY,
                };
                let j = recording_jacobian_with(&model, obs, &solves, r, &strike).ok()?;
                let full = j.transpose() * &j;
                infos.push(conditional_information(
                    &full,
                    np,
                    speed_precision,
                    phase_precision,
                ));
                lins.push(LinearRecording::new(&j, speed_precision, window));
            }
            Some((infos, lins, local_prior(&design.priors, x)))
        })
        .collect();
    let mut information: Vec<Vec<DMatrix<f64>>> = vec![Vec::new(); cands.len()];
    let (mut linear, mut prior) = (Vec::new(), Vec::new());
    for (infos, lins, p) in per_draw.into_iter().flatten() {
        for (c, i) in infos.into_iter().enumerate() {
            information[c].push(i);
        }
        linear.push(lins);
        prior.push(p);
    }
    if prior.is_empty() {
        // Say why at the nominal point.
        let solves = shared_solves(&model, &design.nominal).map_err(model_error)?;
        for (r, &(_, speed, _)) in cands.iter().enumerate() {
            let strike = Strike {
                speed,
                speed_sd: 1.0,
                trigger_force: spec.strikes.trigger_force,
                phase: 0.5 * dt,
                phase_sd: f64::INFINITY,
            };
            recording_jacobian_with(&model, obs, &solves, r, &strike).map_err(model_error)?;
        }
        return Err(model_error(ForwardError::Strike(
            "the model cannot predict the candidates at any design draw".into(),
        )));
    }
    let candidates = cands
        .iter()
        .zip(information)
        .map(|(&(interface, speed, _), information)| Candidate {
            interface,
            speed,
            information,
        })
        .collect();
    let problem = Problem {
        candidates,
        prior_precision: prior.iter().map(|p| p.precision.clone()).collect(),
        interfaces: design.setup.n_beads() - 1,
        constraints: design.constraints,
    };
    Ok(Prepared {
        linear,
        prior,
        problem,
        dt,
        rows: cands.iter().map(|c| c.2).collect(),
    })
}

/// Checks that every parameter is informed by the candidates: the information of every
/// candidate filmed once, without the prior, must not leave a parameter's sd beyond
/// its prior's.
fn check_identified(design: &Design, prep: &Prepared) -> Result<(), DesignError> {
    let p = &prep.problem;
    let np = p.n_params();
    let mut total = DMatrix::zeros(np, np);
    for c in &p.candidates {
        total += &c.information[0];
    }
    let prior = &p.prior_precision[0];
    let with_prior = &total + prior;
    let cov = with_prior
        .clone()
        .try_inverse()
        .unwrap_or_else(|| DMatrix::from_element(np, np, f64::INFINITY));
    for j in 0..np {
        let data_share = 1.0 - prior[(j, j)] * cov[(j, j)];
        if data_share.is_nan() || data_share <= 0.5 {
            return Err(DesignError::Unidentified {
                path: design.path.clone(),
                target: design.targets[j].clone(),
                reason: format!(
                    "filming every candidate once leaves {:.0} % of its variance to the prior (its observations do not depend on it, or only together with another parameter)",
                    100.0 * (1.0 - data_share.max(0.0))
                ),
            });
        }
    }
    Ok(())
}

/// An importance sample below this effective size is warned of.
pub const MIN_ESS: f64 = 200.0;

/// First random stream of the design draws (simulated experiment `m` uses stream `m`,
/// the random plans [`RANDOM_PLAN_STREAM`] on).
const DRAW_STREAM: u64 = 1 << 32;
/// First random stream of the random plans: plan `r` of `n` strikes uses
/// `RANDOM_PLAN_STREAM + n 2^20 + r`.
const RANDOM_PLAN_STREAM: u64 = 1 << 40;

/// At least `experiments` simulated experiments of `counts`, as many at every design
/// draw (experiment `m` at draw `m mod draws`).
fn simulate(prep: &Prepared, counts: &[usize], experiments: usize, seed: u64) -> SimulationSummary {
    let k = prep.prior.len();
    simulate_plan(
        |m| (&prep.linear[m % k][..], &prep.prior[m % k]),
        counts,
        prep.dt,
        experiments.div_ceil(k) * k,
        seed,
    )
}

fn report_plan(design: &Design, prep: &Prepared, label: &str, counts: &[usize]) -> PlanReport {
    let spec = &design.spec;
    let sim = simulate(prep, counts, spec.plan.experiments, spec.plan.seed);
    let gaussian = prep.problem.expected_covariance(counts);
    let parameters = design
        .targets
        .iter()
        .enumerate()
        .map(|(j, t)| ParameterPrecision {
            target: t.clone(),
            nominal: design.nominal[j],
            expected_sd: sim.expected_covariance[(j, j)].sqrt(),
            scatter: sim.error_covariance[(j, j)].sqrt(),
            gaussian_sd: gaussian[(j, j)].sqrt(),
        })
        .collect();
    let cov: Vec<Vec<f64>> = (0..design.targets.len())
        .map(|i| {
            (0..design.targets.len())
                .map(|j| sim.expected_covariance[(i, j)])
                .collect()
        })
        .collect();
    let speed = design.setup.spec().striker.velocity;
    let restitution = beadfit_infer::calibrate::fit::speed_restitution(
        &design.setup,
        &design.targets,
        &design.nominal,
        &cov,
        &[speed],
    )
    .into_iter()
    .map(|r| RestitutionPrecision {
        contacts: r.contacts,
        speed: r.speed,
        e: r.e,
        expected_sd: r.sd,
    })
    .collect();
    let recordings: Vec<PlannedRow> = prep
        .problem
        .candidates
        .iter()
        .zip(counts)
        .filter(|(_, &n)| n > 0)
        .map(|(c, &n)| PlannedRow {
            interface: c.interface,
            speed: c.speed,
            strikes: n,
        })
        .collect();
    let mut speeds: Vec<f64> = recordings.iter().map(|r| r.speed).collect();
    speeds.sort_by(f64::total_cmp);
    speeds.dedup();
    PlanReport {
        label: label.into(),
        strikes: counts.iter().sum(),
        recordings,
        parameters,
        restitution,
        speeds_used: speeds.len(),
        experiments: sim.experiments,
        min_ess: sim.min_ess,
    }
}

/// The index of the candidate speed nearest the setup's.
fn nominal_speed(design: &Design) -> f64 {
    let v0 = design.setup.spec().striker.velocity;
    design
        .speeds
        .iter()
        .copied()
        .min_by(|a, b| (a - v0).abs().total_cmp(&(b - v0).abs()))
        .unwrap_or(v0)
}

/// The counts of the plan in `file` (`[plan] evaluate`) over the candidates.
fn given_counts(design: &Design, prep: &Prepared, file: &Path) -> Result<Vec<usize>, DesignError> {
    let base = design.path.parent().unwrap_or(Path::new("."));
    let path = resolve(base, file);
    let invalid = |reason: String| {
        DesignError::from(FileError::invalid(
            &design.path,
            "plan.evaluate",
            format!("{:?}", path.display().to_string()),
            reason,
        ))
    };
    let plan = beadfit_measure::synth::read_plan(&path).map_err(|e| invalid(e.to_string()))?;
    let mut counts = vec![0; prep.problem.candidates.len()];
    for (k, p) in plan.iter().enumerate() {
        let c = prep
            .problem
            .candidates
            .iter()
            .position(|c| c.interface == p.interface && c.speed == p.speed)
            .ok_or_else(|| {
                invalid(format!(
                    "strike {} (interface {} at {} m/s) is not a candidate (or the pilot could not observe it)",
                    k + 1,
                    p.interface,
                    p.speed
                ))
            })?;
        counts[c] += 1;
    }
    Ok(counts)
}

/// `n` candidate interfaces spread evenly along the chain at `speed`, once each.
fn spread_counts(prep: &Prepared, n: usize, speed: f64) -> Option<Vec<usize>> {
    let at: Vec<usize> = (0..prep.problem.candidates.len())
        .filter(|&c| prep.problem.candidates[c].speed == speed)
        .collect();
    if n == 0 || n > at.len() {
        return None;
    }
    let mut counts = vec![0; prep.problem.candidates.len()];
    for k in 0..n {
        let pos = if n == 1 {
            at.len() / 2
        } else {
            (k * (at.len() - 1) + (n - 1) / 2) / (n - 1)
        };
        counts[at[pos]] += 1;
    }
    Some(counts)
}

/// Runs a design (module docs) and writes DIR: design.json, plan.csv (the chosen
/// plan), plan_unconstrained.csv, report.md, the figures and pilot/observations.csv.
///
/// # Errors
/// [`DesignError`].
pub fn run_design(design: &Design, out: &Path) -> Result<DesignResult, DesignError> {
    let spec = &design.spec;
    let Pilot {
        observations: obs,
        left_out,
        unstable,
    } = pilot(design)?;
    let prep = prepare(design, &obs)?;
    check_identified(design, &prep)?;
    let plan_error = |source| DesignError::Plan {
        path: design.path.clone(),
        source,
    };
    let budget = spec.plan.budget;
    let (chosen, _) = prep
        .problem
        .choose(budget, design.criterion)
        .map_err(plan_error)?;
    let free_problem = Problem {
        constraints: Constraints::none(design.constraints.max_repeats),
        ..prep.problem.clone()
    };
    let (free, _) = free_problem
        .choose(budget, design.criterion)
        .map_err(plan_error)?;
    let v0 = nominal_speed(design);
    let every: Vec<usize> = prep
        .problem
        .candidates
        .iter()
        .map(|c| usize::from(c.speed == v0))
        .collect();
    let chosen_report = report_plan(design, &prep, "chosen", &chosen);
    let free_report = report_plan(design, &prep, "unconstrained optimum", &free);
    let every_report = report_plan(design, &prep, "every interface once", &every);
    let evaluated = match &spec.plan.evaluate {
        None => None,
        Some(file) => {
            let counts = given_counts(design, &prep, file)?;
            Some(report_plan(design, &prep, "evaluated plan", &counts))
        }
    };
    // Curves against strikes.
    let n_every = every.iter().sum::<usize>();
    let top = budget.max(n_every);
    let lowest = design
        .constraints
        .min_strikes()
        .max(prep.problem.n_params())
        .max(2);
    let steps = 10usize;
    let mut sizes: Vec<usize> = (0..=steps)
        .map(|k| lowest + (top.saturating_sub(lowest)) * k / steps)
        .collect();
    sizes.push(budget);
    sizes.sort_unstable();
    sizes.dedup();
    let curve_experiments = (spec.plan.experiments / 4).max(50);
    let np = design.targets.len();
    let sds = |s: &SimulationSummary| -> Vec<f64> {
        (0..np)
            .map(|j| s.expected_covariance[(j, j)].sqrt())
            .collect()
    };
    let mut curve = Vec::new();
    for &n in &sizes {
        let Ok((counts, _)) = prep.problem.choose(n, design.criterion) else {
            continue;
        };
        let chosen_sd = sds(&simulate(&prep, &counts, curve_experiments, spec.plan.seed));
        let every_sd = spread_counts(&prep, n, v0)
            .map(|c| sds(&simulate(&prep, &c, curve_experiments, spec.plan.seed)));
        let m = prep.problem.candidates.len();
        let randoms: Vec<Vec<f64>> = (0..spec.plan.random_plans)
            .map(|r| {
                let counts = random_plan(design, n, r, m);
                sds(&simulate(&prep, &counts, curve_experiments, spec.plan.seed))
            })
            .collect();
        let random = (0..np).map(|j| median_and_deciles(&randoms, j)).collect();
        curve.push(CurvePoint {
            strikes: n,
            chosen: chosen_sd,
            every_interface: every_sd,
            random,
        });
    }
    // Every candidate's value: one more recording added to the chosen plan.
    let base = prep.problem.expected_covariance(&chosen);
    let candidates = (0..prep.problem.candidates.len())
        .map(|c| {
            let mut counts = chosen.clone();
            counts[c] += 1;
            let cov = prep.problem.expected_covariance(&counts);
            CandidateValue {
                interface: prep.problem.candidates[c].interface,
                speed: prep.problem.candidates[c].speed,
                rows: prep.rows[c],
                variance_reduction: (0..np).map(|j| 1.0 - cov[(j, j)] / base[(j, j)]).collect(),
            }
        })
        .collect();
    let result = DesignResult {
        beadfit_version: beadfit_core::VERSION,
        name: spec.name.clone(),
        targets: design.targets.clone(),
        nominal: design.nominal.clone(),
        setup: {
            let base = design.path.parent().unwrap_or(Path::new("."));
            let p = resolve(base, &spec.setup);
            std::fs::canonicalize(&p).unwrap_or(p)
        },
        criterion: spec.plan.criterion.clone(),
        constraints: design.constraints,
        draws: prep.prior.len(),
        draws_failed: spec.plan.draws - prep.prior.len(),
        candidates_left_out: left_out,
        unstable_observations: unstable,
        chosen: chosen_report,
        unconstrained: free_report,
        every_interface: every_report,
        evaluated,
        curve,
        candidates,
        spec: spec.clone(),
    };
    write_outputs(out, &result, &obs)?;
    Ok(result)
}

/// The `r`-th random plan of `n` strikes among `m` candidates (each at most
/// `max_repeats` times), on its own stream of the plan's seed.
fn random_plan(design: &Design, n: usize, r: usize, m: usize) -> Vec<usize> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(design.spec.plan.seed);
    rng.set_stream(RANDOM_PLAN_STREAM + ((n as u64) << 20) + r as u64);
    let mut counts = vec![0usize; m];
    let mut placed = 0;
    while placed < n {
        let c = rand::Rng::random_range(&mut rng, 0..m);
        if counts[c] < design.constraints.max_repeats {
            counts[c] += 1;
            placed += 1;
        }
    }
    counts
}

/// The median, 10 % and 90 % quantiles (nearest rank) of entry `j` of `rows`; NaN
/// without rows.
fn median_and_deciles(rows: &[Vec<f64>], j: usize) -> [f64; 3] {
    let mut v: Vec<f64> = rows.iter().map(|r| r[j]).collect();
    v.sort_by(f64::total_cmp);
    let q = |p: f64| {
        if v.is_empty() {
            f64::NAN
        } else {
            v[((p * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)]
        }
    };
    [q(0.5), q(0.1), q(0.9)]
}

/// plan.csv of a plan: one row per strike, `recording,interface,speed` (the names
/// `beadfit synth --plan` gives them).
pub fn plan_csv(plan: &PlanReport) -> String {
    let strikes: Vec<PlannedStrike> = plan
        .recordings
        .iter()
        .flat_map(|r| {
            std::iter::repeat_n(
                PlannedStrike {
                    interface: r.interface,
                    speed: r.speed,
                },
                r.strikes,
            )
        })
        .collect();
    let mut s = String::from("recording,interface,speed\n");
    for (n, p) in plan_strikes(&strikes).iter().zip(&strikes) {
        s += &format!("{},{},{}\n", n.name, p.interface, p.speed);
    }
    s
}

fn write_outputs(out: &Path, result: &DesignResult, obs: &Observations) -> Result<(), DesignError> {
    let dir = AtomicDir::new(out)?;
    write_json_atomic(&dir.path("design.json"), result)?;
    write_file_atomic(&dir.path("plan.csv"), plan_csv(&result.chosen).as_bytes())?;
    write_file_atomic(
        &dir.path("plan_unconstrained.csv"),
        plan_csv(&result.unconstrained).as_bytes(),
    )?;
    let pilot = dir.path("pilot");
    std::fs::create_dir_all(&pilot).map_err(beadfit_core::output::io_err(&pilot))?;
    write_observations_with_correlations(&pilot.join("observations.csv"), obs)?;
    render::write_report(&dir, result)?;
    dir.commit()?;
    Ok(())
}

/// The refusal of a key of a design file: (key, value as written, why).
type Invalid<'a> = dyn Fn(&str, String, &str) -> DesignError + 'a;

/// The design's parameters: targets, the setup's values, priors, design priors.
type DesignParameters = (Vec<String>, Vec<f64>, Vec<Prior>, Vec<Prior>);

/// The design's parameters checked against its setup: their targets, the setup's
/// values, their priors and their design priors (the prior where none is given).
fn design_parameters(
    spec: &DesignSpec,
    setup: &Setup,
    invalid: &Invalid<'_>,
) -> Result<DesignParameters, DesignError> {
    let mut targets = Vec::new();
    let (mut nominal, mut priors, mut design_priors) = (Vec::new(), Vec::new(), Vec::new());
    for (i, p) in spec.parameters.iter().enumerate() {
        let key = |k: &str| format!("parameter[{}].{k}", i + 1);
        let x = setup
            .get(&p.target)
            .map_err(|e| invalid(&key("target"), format!("{:?}", p.target), &e.to_string()))?;
        if targets.contains(&p.target) {
            return Err(invalid(
                &key("target"),
                format!("{:?}", p.target),
                "named twice",
            ));
        }
        let prior = Prior::new(p.prior.clone(), p.bounds)
            .map_err(|e| invalid(&key("prior"), format!("{:?}", p.prior), &e.to_string()))?;
        let dp_spec = p.design_prior.clone().unwrap_or_else(|| p.prior.clone());
        let design_prior = Prior::new(dp_spec.clone(), p.bounds)
            .map_err(|e| invalid(&key("design_prior"), format!("{dp_spec:?}"), &e.to_string()))?;
        let (lo, hi) = prior.support();
        if !(lo <= x && x <= hi) {
            return Err(invalid(
                &key("target"),
                format!("{:?} (the setup's value {x})", p.target),
                &format!("the setup's value lies outside the bounds [{lo}, {hi}]"),
            ));
        }
        targets.push(p.target.clone());
        nominal.push(x);
        priors.push(prior);
        design_priors.push(design_prior);
    }
    Ok((targets, nominal, priors, design_priors))
}

/// The candidate interfaces (every one by default) and speeds (the setup's by default),
/// checked, sorted and without repeats.
fn candidates(
    spec: &DesignSpec,
    setup: &Setup,
    invalid: &Invalid<'_>,
) -> Result<(Vec<usize>, Vec<f64>), DesignError> {
    let n = setup.n_beads();
    let interfaces = match &spec.candidates.interfaces {
        None => (1..n).collect::<Vec<_>>(),
        Some(v) => {
            if v.is_empty() {
                return Err(invalid(
                    "candidates.interfaces",
                    "[]".into(),
                    "no interface to film",
                ));
            }
            if let Some(bad) = v.iter().find(|&&i| i == 0 || i >= n) {
                return Err(invalid(
                    "candidates.interfaces",
                    format!("{v:?}"),
                    &format!(
                        "{bad} is not an interface of the {n}-bead chain (1..{})",
                        n - 1
                    ),
                ));
            }
            let mut v = v.clone();
            v.sort_unstable();
            v.dedup();
            v
        }
    };
    let speeds = match &spec.candidates.speeds {
        None => vec![setup.spec().striker.velocity],
        Some(v) => {
            if v.is_empty() || v.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
                return Err(invalid(
                    "candidates.speeds",
                    format!("{v:?}"),
                    "speeds must be a non-empty list of values > 0 (m/s)",
                ));
            }
            let mut v = v.clone();
            v.sort_by(f64::total_cmp);
            v.dedup();
            v
        }
    };
    Ok((interfaces, speeds))
}
