//! Predictions for recordings of the paper's protocol: every recording is its own strike,
//! with its own striker speed and clock (MODEL.md, "The experiment's protocol").
//!
//! A recording `r` is predicted from three numbers besides the shared parameters: its
//! striker speed `V_r`, the trigger threshold `F_trig` of the rig, and its frame phase
//! `phi_r`. Frame `k` of recording `r` is exposed at
//!
//! ```text
//! t_k = t_trig(V_r, F_trig) + phi_r + k / fps        (s since impact)
//! ```
//!
//! and recorded at time `k / fps`: the recording's clock starts at its trigger plus the
//! frame phase. `t_trig` is the first time the total force of the sensor contact
//! ([`SENSOR_CONTACT`]: the striker on bead 2, which carries the piezo disc) reaches
//! `F_trig`; `F_trig = 0` is the contact instant. The record runs to the setup's
//! `duration` after impact, as [`crate::forward::ForwardModel`]'s does.
//!
//! **One solve per parameter point.** [`RecordingsModel::solve`] integrates the chain
//! once at the setup's striker speed, stored finely ([`RecordingsSettings`]); every
//! recording's motion is that solve rescaled to its speed ([`crate::scaling`], exact for
//! Hertz + Tsuji without precompression), sampled at its exposure times, and reduced by
//! the same operator as the same-strike model ([`beadfit_core::observe`]: incident pulses
//! of the measured elastic force `A_nom delta^(3/2)`, displacement peaks). Chains that
//! break the symmetry are refused ([`ForwardError::NotScalable`]): they would need one
//! solve per recording and per trial speed.
//!
//! **Sensitivities.** [`RecordingsModel::speed_sensitivity`] and
//! [`RecordingsModel::clock_sensitivity`] give the derivatives of each prediction with
//! respect to the strike's speed and its clock origin that the symmetry implies for the
//! continuously sampled motion: a time since impact scales as `V^(-1/5)`, a
//! displacement as `V^(4/5)`, a force as `V^(6/5)`, a wave speed as `V^(1/5)`; a time on
//! the recording's clock moves by `-1` per second of origin. They neglect how the frame
//! grid's position changes a sampled peak, a second-order effect at the camera's rate.

use beadfit_core::dataset::{ObservationKind, Observations};
use beadfit_core::observe::ObservableSettings;

use crate::chain::Chain;
use crate::forward::{beads_read, check_inputs, pick_measured, setup_with, ForwardError, Sampling};
use crate::scaling::{scaling_obstacles, ReferenceMotion, ScalingError};
use crate::setup::Setup;
use crate::simulate::SimulationSettings;

/// The contact whose total force triggers the camera: contact 1, the striker on bead 2
/// (the struck bead, which carries the piezo disc; MODEL.md, "The experiment's
/// protocol").
pub const SENSOR_CONTACT: usize = 1;

/// Default storage steps of the shared solve per frame interval: quintic Hermite
/// interpolation between stored states then errs by about `(h / T)^6` of a pulse of
/// duration `T`, below 1e-6 relative for the steel chain's 10 us pulses at 111,111
/// frames/s.
pub const DEFAULT_STEPS_PER_FRAME: f64 = 8.0;

/// Settings of the shared solve. Every field has a default.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordingsSettings {
    /// Storage steps per frame interval. Default [`DEFAULT_STEPS_PER_FRAME`].
    pub steps_per_frame: f64,
    /// The fastest strike the solve must cover over the whole record, m/s (a faster
    /// strike reads the reference `(V / V_0)^(1/5)` times further). Default: the
    /// setup's striker speed.
    pub fastest: Option<f64>,
}

impl Default for RecordingsSettings {
    fn default() -> Self {
        RecordingsSettings {
            steps_per_frame: DEFAULT_STEPS_PER_FRAME,
            fastest: None,
        }
    }
}

/// One recording's part of the observations.
#[derive(Debug, Clone)]
pub struct RecordingPlan {
    /// Its name.
    pub name: String,
    /// Its rows (0-based positions in the observations), in order.
    pub rows: Vec<usize>,
    /// Kind and index of each row.
    pub requests: Vec<(ObservationKind, usize)>,
    /// The beads its observations read (1-based, increasing).
    pub beads: Vec<usize>,
}

/// Predicts observations of recordings of the paper's protocol (module docs).
#[derive(Debug, Clone)]
pub struct RecordingsModel {
    setup: Setup,
    targets: Vec<String>,
    sampling: Sampling,
    plans: Vec<RecordingPlan>,
    nominal_hertz: Vec<f64>,
    settings: RecordingsSettings,
}

/// The shared solve at one parameter point: every recording's prediction is a rescaled
/// read of it.
#[derive(Debug, Clone)]
pub struct SharedSolve {
    reference: ReferenceMotion,
    hertz_ratio: Vec<f64>,
    observables: ObservableSettings,
    frame_interval: f64,
    duration: f64,
}

impl RecordingsModel {
    /// A model of `observations`' recordings as functions of the setup fields `targets`.
    ///
    /// # Errors
    /// [`ForwardError::FrameRate`] for a bad frame rate, [`ForwardError::Setup`] for a bad
    /// target, [`ForwardError::NotScalable`] where the striker-speed symmetry fails.
    pub fn new(
        setup: Setup,
        targets: Vec<String>,
        observations: &Observations,
        sampling: Sampling,
        settings: RecordingsSettings,
    ) -> Result<Self, ForwardError> {
        check_inputs(&setup, &targets, &sampling)?;
        let chain = Chain::from_setup(&setup)?;
        let obstacles = scaling_obstacles(&chain);
        if !obstacles.is_empty() {
            return Err(ForwardError::NotScalable(
                obstacles
                    .iter()
                    .map(ToString::to_string)
                    .collect::<Vec<_>>()
                    .join("; "),
            ));
        }
        let n = setup.n_beads();
        let wave_range = setup.spec().observables.wave_speed_range(n);
        let plans = observations
            .recordings()
            .iter()
            .map(|r| {
                let (rows, requests): (Vec<usize>, Vec<_>) =
                    r.iter().map(|(row, o)| (row, (o.kind, o.index))).unzip();
                let beads = beads_read(requests.iter().copied(), n, wave_range);
                RecordingPlan {
                    name: r.name().to_string(),
                    rows,
                    requests,
                    beads,
                }
            })
            .collect();
        Ok(RecordingsModel {
            nominal_hertz: chain.hertz,
            setup,
            targets,
            sampling,
            plans,
            settings,
        })
    }

    /// The recordings, in the observations' order.
    pub fn plans(&self) -> &[RecordingPlan] {
        &self.plans
    }

    /// The nominal setup.
    pub fn setup(&self) -> &Setup {
        &self.setup
    }

    /// The frame interval `1 / fps`, s.
    pub fn frame_interval(&self) -> f64 {
        1.0 / self.sampling.frame_rate
    }

    /// The setup with the targets set to `values`.
    ///
    /// # Errors
    /// [`ForwardError::Dimension`] for a wrong number of values, else the setup's.
    pub fn setup_at(&self, values: &[f64]) -> Result<Setup, ForwardError> {
        setup_with(&self.setup, &self.targets, values)
    }

    /// The shared solve at parameter values `values` (module docs): the chain at the
    /// setup's striker speed `V_0`, over the setup's duration times
    /// `(V_fast / V_0)^(1/5)` so that strikes up to `V_fast`
    /// ([`RecordingsSettings::fastest`]) are covered over the whole record, stored every
    /// `1 / (fps steps_per_frame)`, with the forward model's tolerance.
    ///
    /// # Errors
    /// The setup's or the simulation's error.
    pub fn solve(&self, values: &[f64]) -> Result<SharedSolve, ForwardError> {
        let setup = self.setup_at(values)?;
        let chain = Chain::from_setup(&setup)?;
        let spec = setup.spec();
        let v0 = chain.striker_velocity;
        let fastest = self.settings.fastest.unwrap_or(v0).max(v0);
        let stretch = (fastest / v0).powf(0.2);
        let frame = self.frame_interval();
        let base = spec.simulation;
        let settings = SimulationSettings {
            duration: base.duration * stretch * (1.0 + 1e-9),
            output_interval: frame / self.settings.steps_per_frame,
            rtol: base.forward_tolerance,
            atol: base.forward_tolerance,
            dense_output: base.forward_dense_output,
            ..base
        };
        let reference = ReferenceMotion::simulate(&chain, &settings).map_err(scaling_error)?;
        let hertz_ratio = self
            .nominal_hertz
            .iter()
            .zip(&chain.hertz)
            .map(|(a_nom, a)| a_nom / a)
            .collect();
        Ok(SharedSolve {
            reference,
            hertz_ratio,
            observables: spec.observables,
            frame_interval: frame,
            duration: base.duration,
        })
    }

    /// d(prediction)/d(V) of each of `plan`'s rows at speed `velocity` and clock origin
    /// `origin`, given the predictions `pred` (module docs, "Sensitivities").
    pub fn speed_sensitivity(
        plan: &RecordingPlan,
        pred: &[f64],
        velocity: f64,
        origin: f64,
    ) -> Vec<f64> {
        plan.requests
            .iter()
            .zip(pred)
            .map(|(&(kind, _), &p)| match kind {
                ObservationKind::ArrivalTime | ObservationKind::TimeToPeak => {
                    -0.2 * (p + origin) / velocity
                }
                ObservationKind::PeakForce => 1.2 * p / velocity,
                ObservationKind::PeakDisplacement => 0.8 * p / velocity,
                ObservationKind::WaveSpeed => 0.2 * p / velocity,
            })
            .collect()
    }

    /// d(prediction)/d(origin) of each of `plan`'s rows (module docs, "Sensitivities"):
    /// -1 for times on the recording's clock, 0 otherwise.
    pub fn clock_sensitivity(plan: &RecordingPlan) -> Vec<f64> {
        plan.requests
            .iter()
            .map(|&(kind, _)| match kind {
                ObservationKind::ArrivalTime | ObservationKind::TimeToPeak => -1.0,
                _ => 0.0,
            })
            .collect()
    }
}

fn scaling_error(e: ScalingError) -> ForwardError {
    match e {
        ScalingError::Simulation(s) => ForwardError::Simulation(s),
        other => ForwardError::Strike(other.to_string()),
    }
}

impl SharedSolve {
    /// The first time (s since impact) the sensor's force reaches `threshold` N in a
    /// strike at `velocity` (module docs).
    ///
    /// # Errors
    /// [`ForwardError::Strike`] for a bad speed or threshold, or a threshold the force
    /// never reaches.
    pub fn trigger_delay(&self, velocity: f64, threshold: f64) -> Result<f64, ForwardError> {
        let motion = self.reference.at_speed(velocity).map_err(scaling_error)?;
        motion
            .first_reaching(SENSOR_CONTACT, threshold)
            .map_err(scaling_error)?
            .ok_or_else(|| {
                ForwardError::Strike(format!(
                    "the sensor's force never reaches the trigger force {threshold} N in a strike at {velocity} m/s"
                ))
            })
    }

    /// The frames of a record whose first frame is exposed `origin` s after impact: every
    /// frame up to the setup's duration after impact that the solve covers.
    fn frames(&self, covered: f64, origin: f64) -> usize {
        let end = self.duration.min(covered);
        let span = end - origin;
        if span < 0.0 {
            0
        } else {
            (span / self.frame_interval * (1.0 + 1e-12)).floor() as usize + 1
        }
    }

    /// The predictions of `plan`'s rows for a strike at `velocity` whose first frame is
    /// exposed `origin` s after impact (module docs).
    ///
    /// # Errors
    /// [`ForwardError::Strike`] for a bad speed or a record of fewer than two frames,
    /// [`ForwardError::Missing`] for an observable the motion does not produce.
    pub fn predict(
        &self,
        plan: &RecordingPlan,
        velocity: f64,
        origin: f64,
    ) -> Result<Vec<f64>, ForwardError> {
        let motion = self.reference.at_speed(velocity).map_err(scaling_error)?;
        let frames = self.frames(motion.duration(), origin);
        let sim = motion
            .frame_observables(
                &plan.beads,
                origin,
                self.frame_interval,
                frames,
                &self.observables,
                &self.hertz_ratio,
            )
            .map_err(scaling_error)?;
        let scale = self.observables.displacement_scale;
        plan.requests
            .iter()
            .map(|&(kind, index)| pick_measured(&sim, kind, index, scale))
            .collect()
    }
}
