//! Predictions for recordings of the paper's protocol: every recording is its own strike,
//! with its own striker speed and clock (docs/model.md, "The experiment's protocol").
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
//! frame phase. `t_trig` is the first time the reading of the setup's sensor
//! ([`crate::setup::Sensor`]: the force through the piezo disc in the struck bead, the
//! mean of its two contact forces by default) reaches `F_trig`; `F_trig = 0` is the
//! contact instant. The record runs to the setup's
//! `duration` after impact, as [`crate::forward::ForwardModel`]'s does.
//!
//! **One solve per parameter point.** [`RecordingsModel::solve`] integrates the chain
//! once at the setup's striker speed, stored finely ([`RecordingsSettings`]); every
//! recording's motion is that solve rescaled to its speed ([`crate::scaling`], exact for
//! Hertz + Tsuji without precompression), sampled at its exposure times, and reduced by
//! the same operator as the same-strike model ([`beadfit_core::observe`]: incident pulses
//! of the measured elastic force `A_nom delta^(3/2)`, displacement peaks).
//!
//! **Chains without the symmetry** (a rate-dependent contact law, speed-dependent
//! properties, precompression: [`crate::scaling::scaling_obstacles`]) would need one
//! solve per recording and per trial speed. Instead the shared solve is a lattice of
//! solves at the speeds `V_j = V_0 exp(j h)` (`h` = [`RecordingsSettings::speed_spacing`]),
//! each exact at its own speed and made on first use; a strike at `V` is predicted from
//! the four nodes around it, each read rescaled to `V`, combined by cubic Lagrange
//! interpolation in `ln V`:
//!
//! ```text
//! P(V) = sum_{j=k-1}^{k+2} w_j(u) P_j(V),   u = ln(V / V_0) / h,  k = floor(u)
//! ```
//!
//! and likewise the trigger delay. Each `P_j(V)` is exact for the part of the motion
//! that scales; what breaks the symmetry varies smoothly with `ln V` (Kuwabara-Kono's
//! damping as `V^(1/5)`, a power law `(V / V_ref)^b` exactly linearly in `ln V`), and
//! the interpolation errs by `O(h^4)` in it: at the default `h = 0.1`, within 1e-6 of
//! the prediction from a solve at the strike's own speed on the PTFE chain
//! (tests/protocol.rs). The speed sensitivity gains the interpolation weights'
//! derivative term `sum_j w_j'(u) P_j(V) / (h V)`.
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
use crate::forward::{
    beads_read, pick_measured, resolve_inputs, setup_with_fields, ForwardError, Sampling,
};
use crate::scaling::{observables_of_frames, scaling_obstacles, ReferenceMotion, ScalingError};
use crate::setup::Field;
use crate::setup::Setup;
use crate::simulate::SimulationSettings;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, OnceLock};

/// Storage steps of the shared solve per shortest pulse, by default: the solve is stored
/// every `min(1 / fps, T / 40)`, `T` the shortest Hertz contact time of the chain's
/// contacts at twice the fastest strike ([`storage_step`]). Quintic Hermite interpolation
/// between stored states then errs by about `(1 / 40)^6 = 2e-10` of a pulse where the
/// motion is smooth. (Checked on the three-speed PTFE study's Kuwabara-Kono fit: one
/// storage step per 5 us frame instead of eight moved E and gamma by 0.007 and 0.009 of
/// their sds and the chi-square by 0.005, 2.6 times faster.)
pub const PULSE_STORAGE_STEPS: f64 = 40.0;

/// The default storage step of a shared solve of `chain` filmed every `frame` s, the
/// fastest strike `fastest` m/s ([`PULSE_STORAGE_STEPS`]): `min(frame, T / 40)` with
/// `T = 2.9432 (m*^2 / (A^2 2 V_fast))^(1/5)` the shortest contact time
/// ([`crate::restitution::hertz_contact_time`]).
pub fn storage_step(chain: &Chain, frame: f64, fastest: f64) -> f64 {
    let shortest = chain
        .hertz
        .iter()
        .zip(&chain.effective_mass)
        .filter(|(a, _)| **a > 0.0)
        .map(|(&a, &m)| crate::restitution::hertz_contact_time(m, a, 2.0 * fastest))
        .filter(|t| t.is_finite() && *t > 0.0)
        .fold(f64::INFINITY, f64::min);
    frame.min(shortest / PULSE_STORAGE_STEPS)
}

/// Room the shared solve leaves after a recording's last frame for its trigger delay and
/// frame phase, relative to the record's length: 10 % (the trigger fires microseconds
/// after impact, the phase is under a frame; a record of 9 ms leaves 0.9 ms). A strike
/// whose record still ends after the solve is refused by name.
pub const TRIGGER_ALLOWANCE: f64 = 0.1;

/// Default spacing of the speed lattice in `ln V` for chains without the symmetry
/// (module docs): 0.1, a node every 10.5 % in speed.
pub const DEFAULT_SPEED_SPACING: f64 = 0.1;

/// Settings of the shared solve. Every field has a default.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordingsSettings {
    /// Spacing of the speed lattice in `ln V` where the symmetry does not hold (module
    /// docs). Default [`DEFAULT_SPEED_SPACING`].
    pub speed_spacing: f64,
    /// Storage steps per frame interval. Default (`None`): from the pulse's duration,
    /// [`storage_step`].
    pub steps_per_frame: Option<f64>,
    /// The fastest strike the solve must cover over the whole record, m/s (a faster
    /// strike reads the reference `(V / V_0)^(1/5)` times further). Default: the
    /// setup's striker speed.
    pub fastest: Option<f64>,
}

impl Default for RecordingsSettings {
    fn default() -> Self {
        RecordingsSettings {
            steps_per_frame: None,
            fastest: None,
            speed_spacing: DEFAULT_SPEED_SPACING,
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
    /// The frames it was filmed over, when the observations say
    /// ([`beadfit_core::dataset::RecordWindow`], on its clock: frame `k` at `k / fps`
    /// after its first exposure's trigger-plus-phase origin); without one, every frame
    /// from the origin to the setup's `duration` after impact.
    pub window: Option<beadfit_core::dataset::RecordWindow>,
}

impl RecordingPlan {
    /// The recording's first frame's index `k0` on its clock and its number of frames,
    /// from its window (module docs, "The record").
    ///
    /// # Errors
    /// [`ForwardError::Strike`] for a window whose frame interval is not the model's or
    /// whose first frame is off the clock's frame grid.
    /// Length of each frame's exposure, centred on its time, s: its window's, 0 without
    /// one (an instantaneous exposure).
    pub fn exposure(&self) -> f64 {
        self.window.map_or(0.0, |w| w.exposure_s)
    }

    fn frames_of_window(&self, frame: f64) -> Result<Option<(i64, usize)>, ForwardError> {
        self.window
            .map(|w| w.on_grid(frame))
            .transpose()
            .map_err(|e| ForwardError::Strike(format!("recording {}: {e}", self.name)))
    }
}

/// Predicts observations of recordings of the paper's protocol (module docs).
#[derive(Debug, Clone)]
pub struct RecordingsModel {
    setup: Setup,
    /// The targets resolved to their fields of `setup`, once.
    fields: Vec<Field>,
    sampling: Sampling,
    plans: Vec<RecordingPlan>,
    nominal_hertz: Vec<f64>,
    settings: RecordingsSettings,
}

/// The shared solve at one parameter point: every recording's prediction is a rescaled
/// read of it, or of the lattice of solves around its speed (module docs).
#[derive(Debug, Clone)]
pub struct SharedSolve {
    motions: Motions,
    observables: ObservableSettings,
    sensor: crate::setup::Sensor,
    frame_interval: f64,
    duration: f64,
}

/// One solve and the ratios `A_nom / A` of its contacts (the camera's force).
#[derive(Debug)]
struct Node {
    reference: ReferenceMotion,
    hertz_ratio: Vec<f64>,
}

impl Node {
    /// A solve, with the ratios of `nominal_hertz` to its chain's coefficients.
    fn new(reference: ReferenceMotion, nominal_hertz: &[f64]) -> Node {
        let hertz_ratio = nominal_hertz
            .iter()
            .zip(&reference.chain().hertz)
            .map(|(a_nom, a)| a_nom / a)
            .collect();
        Node {
            reference,
            hertz_ratio,
        }
    }
}

#[derive(Debug, Clone)]
enum Motions {
    /// One solve, rescaled to every speed.
    Scaled(Arc<Node>),
    /// Solves on a lattice in `ln V`, made on first use.
    Lattice(Arc<Lattice>),
}

/// The lattice of solves of a chain without the symmetry (module docs).
#[derive(Debug)]
struct Lattice {
    /// The setup at the parameter point (its striker speed replaced per node).
    setup: Setup,
    nominal_hertz: Vec<f64>,
    settings: SimulationSettings,
    v0: f64,
    spacing: f64,
    nodes: Mutex<BTreeMap<i64, NodeCell>>,
}

/// A lattice node, solved on first use (its error as text: errors are not `Clone`).
type NodeCell = Arc<OnceLock<Result<Arc<Node>, String>>>;

/// Farthest a lattice reaches from the setup's speed, in `|ln(V / V_0)|` (a factor
/// of 100): a search that wanders past it has failed.
const LATTICE_REACH: f64 = 4.605;

impl Lattice {
    /// Node `j` (solved now if it is not yet).
    fn node(&self, j: i64) -> Result<Arc<Node>, ForwardError> {
        let cell = {
            let mut nodes = self.nodes.lock().unwrap_or_else(|e| e.into_inner());
            nodes.entry(j).or_default().clone()
        };
        let v = self.v0 * (j as f64 * self.spacing).exp();
        cell.get_or_init(|| {
            let mut setup = self.setup.clone();
            setup
                .set("striker.velocity", v)
                .map_err(|e| e.to_string())?;
            let chain = Chain::from_setup(&setup).map_err(|e| e.to_string())?;
            let reference =
                ReferenceMotion::simulate(&chain, &self.settings).map_err(|e| e.to_string())?;
            Ok(Arc::new(Node::new(reference, &self.nominal_hertz)))
        })
        .clone()
        .map_err(|e| ForwardError::Strike(format!("the solve at {v} m/s: {e}")))
    }

    /// The four nodes around `velocity` with their interpolation weights and the
    /// weights' derivatives in `ln V` (module docs).
    fn stencil(&self, velocity: f64) -> Result<[(Arc<Node>, f64, f64); 4], ForwardError> {
        let x = (velocity / self.v0).ln();
        if !(velocity.is_finite() && velocity > 0.0 && x.abs() <= LATTICE_REACH) {
            return Err(ForwardError::Strike(format!(
                "strike speed {velocity} m/s is outside the speeds the solves serve (a factor 100 of {} m/s)",
                self.v0
            )));
        }
        let u = x / self.spacing;
        let k = u.floor();
        let (w, dw) = cubic_lagrange(u - k);
        let k = k as i64;
        let mut out = Vec::with_capacity(4);
        for (i, (wi, dwi)) in w.iter().zip(&dw).enumerate() {
            out.push((self.node(k - 1 + i as i64)?, *wi, dwi / self.spacing));
        }
        out.try_into()
            .map_err(|_| ForwardError::Strike("stencil".into()))
    }
}

/// Weights of cubic Lagrange interpolation through nodes at `-1, 0, 1, 2` at `t` in
/// `[0, 1)`, and their derivatives in `t`.
fn cubic_lagrange(t: f64) -> ([f64; 4], [f64; 4]) {
    let w = [
        -t * (t - 1.0) * (t - 2.0) / 6.0,
        (t + 1.0) * (t - 1.0) * (t - 2.0) / 2.0,
        -(t + 1.0) * t * (t - 2.0) / 2.0,
        (t + 1.0) * t * (t - 1.0) / 6.0,
    ];
    let dw = [
        -(3.0 * t * t - 6.0 * t + 2.0) / 6.0,
        (3.0 * t * t - 4.0 * t - 1.0) / 2.0,
        -(3.0 * t * t - 2.0 * t - 2.0) / 2.0,
        (3.0 * t * t - 1.0) / 6.0,
    ];
    (w, dw)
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
        let fields = resolve_inputs(&setup, &targets, &sampling)?;
        if !(settings.speed_spacing.is_finite()
            && settings.speed_spacing > 0.0
            && settings.speed_spacing <= 0.5)
        {
            return Err(ForwardError::Strike(format!(
                "speed_spacing {} must be in (0, 0.5]",
                settings.speed_spacing
            )));
        }
        let nominal_hertz = crate::forward::nominal_hertz(&setup)?;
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
                    window: observations.window(r.name()).copied(),
                }
            })
            .collect();
        Ok(RecordingsModel {
            nominal_hertz,
            setup,
            fields,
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
        setup_with_fields(&self.setup, &self.fields, values)
    }

    /// The shared solve at parameter values `values` (module docs): the chain at the
    /// setup's striker speed `V_0`, over the setup's duration times
    /// `(V_fast / V_0)^(1/5)` so that strikes up to `V_fast`
    /// ([`RecordingsSettings::fastest`]) are covered over the whole record, stored every
    /// [`storage_step`] (or `1 / (fps steps_per_frame)`), with the forward model's tolerance. Without the
    /// symmetry, the lattice of such solves (each over the setup's duration times
    /// `exp(2h / 5)`, the reach of its stencils), none made yet.
    ///
    /// # Errors
    /// The setup's or the simulation's error.
    pub fn solve(&self, values: &[f64]) -> Result<SharedSolve, ForwardError> {
        let setup = self.setup_at(values)?;
        let chain = Chain::from_setup(&setup)?;
        let spec = setup.spec();
        let v0 = chain.striker_velocity;
        let lattice = !scaling_obstacles(&chain).is_empty();
        let fastest = self.settings.fastest.unwrap_or(v0).max(v0);
        let stretch = if lattice {
            (0.4 * self.settings.speed_spacing).exp()
        } else {
            (fastest / v0).powf(0.2)
        };
        let frame = self.frame_interval();
        let base = spec.simulation;
        let settings = SimulationSettings {
            duration: self.record_span(frame)? * stretch * (1.0 + 1e-9),
            output_interval: match self.settings.steps_per_frame {
                Some(steps) => frame / steps,
                None => storage_step(&chain, frame, fastest),
            },
            integrator: base.forward_integrator,
            rtol: base.forward_tolerance,
            atol: base.forward_tolerance,
            dense_output: base.forward_dense_output,
            ..base
        };
        let motions = if lattice {
            Motions::Lattice(Arc::new(Lattice {
                setup: setup.clone(),
                nominal_hertz: self.nominal_hertz.clone(),
                settings,
                v0,
                spacing: self.settings.speed_spacing,
                nodes: Mutex::new(BTreeMap::new()),
            }))
        } else {
            let reference = ReferenceMotion::simulate(&chain, &settings).map_err(scaling_error)?;
            Motions::Scaled(Arc::new(Node::new(reference, &self.nominal_hertz)))
        };
        Ok(SharedSolve {
            motions,
            observables: spec.observables,
            sensor: spec.sensor,
            frame_interval: frame,
            duration: base.duration,
        })
    }

    /// How long after impact the shared solve must run (module docs, "The record"): the
    /// longest recording's last frame on its clock, plus [`TRIGGER_ALLOWANCE`] for its
    /// trigger delay and phase; the setup's `duration` for a recording without a window.
    ///
    /// # Errors
    /// As [`RecordingPlan`]'s window checks.
    fn record_span(&self, frame: f64) -> Result<f64, ForwardError> {
        let mut span: f64 = 0.0;
        for plan in &self.plans {
            span = span.max(match plan.frames_of_window(frame)? {
                Some((k0, frames)) => {
                    let last = (k0 + frames as i64 - 1).max(1) as f64 * frame;
                    last * (1.0 + TRIGGER_ALLOWANCE) + 2.0 * frame
                }
                None => self.setup.spec().simulation.duration,
            });
        }
        Ok(if self.plans.is_empty() {
            self.setup.spec().simulation.duration
        } else {
            span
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
        let of_node = |node: &Node| -> Result<f64, ForwardError> {
            let motion = node
                .reference
                .rescaled_to(velocity)
                .map_err(scaling_error)?;
            motion
                .first_reaching(self.sensor, threshold)
                .map_err(scaling_error)?
                .ok_or_else(|| {
                    ForwardError::Strike(format!(
                        "the sensor's reading (bead {}) never reaches the trigger force {threshold} N in a strike at {velocity} m/s",
                        self.sensor.bead
                    ))
                })
        };
        match &self.motions {
            Motions::Scaled(node) => of_node(node),
            Motions::Lattice(lattice) => {
                let mut t = 0.0;
                for (node, w, _) in lattice.stencil(velocity)? {
                    t += w * of_node(&node)?;
                }
                Ok(t)
            }
        }
    }

    /// Whether the predictions interpolate between solves at several speeds (module
    /// docs) rather than rescale one.
    pub fn is_lattice(&self) -> bool {
        matches!(self.motions, Motions::Lattice(_))
    }

    /// Number of solves made so far (1 where the symmetry holds).
    pub fn solves(&self) -> usize {
        match &self.motions {
            Motions::Scaled(_) => 1,
            Motions::Lattice(l) => l
                .nodes
                .lock()
                .map(|n| n.values().filter(|c| c.get().is_some()).count())
                .unwrap_or(0),
        }
    }

    /// d(prediction)/d(V) of each of `plan`'s rows at speed `velocity` and clock origin
    /// `origin`, given the predictions `pred` there: the symmetry's
    /// ([`RecordingsModel::speed_sensitivity`]) plus, on a lattice, the interpolation
    /// weights' term (module docs).
    ///
    /// # Errors
    /// As [`SharedSolve::predict`].
    pub fn speed_sensitivity(
        &self,
        plan: &RecordingPlan,
        pred: &[f64],
        velocity: f64,
        origin: f64,
    ) -> Result<Vec<f64>, ForwardError> {
        let mut sv = RecordingsModel::speed_sensitivity(plan, pred, velocity, origin);
        if let Motions::Lattice(lattice) = &self.motions {
            for (node, _, dw) in lattice.stencil(velocity)? {
                let p = self.predict_node(&node, plan, velocity, origin)?;
                for (s, pj) in sv.iter_mut().zip(&p) {
                    *s += dw * pj / velocity;
                }
            }
        }
        Ok(sv)
    }

    /// The frames of `plan`'s record whose clock starts `origin` s after impact, as (the
    /// exposure time of its first frame since impact, the first frame's time on the
    /// recording's clock, the number of frames): the recording's own frames where its
    /// window is known (module docs, "The record"), else every frame from the origin up to
    /// the setup's duration after impact that the solve covers.
    ///
    /// # Errors
    /// [`ForwardError::Strike`] for a window the solve does not cover (naming the
    /// recording, its last frame and the solve's span) or that is off the clock's grid.
    fn frames(
        &self,
        plan: &RecordingPlan,
        covered: f64,
        origin: f64,
    ) -> Result<(f64, f64, usize), ForwardError> {
        let dt = self.frame_interval;
        if let Some((k0, frames)) = plan.frames_of_window(dt)? {
            let first = k0 as f64 * dt;
            let last = origin + (k0 + frames as i64 - 1) as f64 * dt;
            if last + 0.5 * plan.exposure() > covered * (1.0 + 1e-12) {
                return Err(ForwardError::Strike(format!(
                    "recording {}: its last frame is exposed {last} s after impact, the solve covers {covered} s",
                    plan.name
                )));
            }
            return Ok((origin + first, first, frames));
        }
        let end = self.duration.min(covered);
        let span = end - origin;
        let frames = if span < 0.0 {
            0
        } else {
            (span / dt * (1.0 + 1e-12)).floor() as usize + 1
        };
        Ok((origin, 0.0, frames))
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
        match &self.motions {
            Motions::Scaled(node) => self.predict_node(node, plan, velocity, origin),
            Motions::Lattice(lattice) => {
                // The filmed beads' frame series interpolated, then the operator once:
                // a sampled peak is the maximum of the interpolated motion, not an
                // average of maxima at different frames.
                let stencil = lattice.stencil(velocity)?;
                let mut blended: Vec<Vec<f64>> = Vec::new();
                let mut clock_first = 0.0;
                for (node, w, _) in &stencil {
                    let motion = node
                        .reference
                        .rescaled_to(velocity)
                        .map_err(scaling_error)?;
                    let (start, first, frames) = self.frames(plan, motion.duration(), origin)?;
                    clock_first = first;
                    let series = motion
                        .frame_displacements(
                            &plan.beads,
                            start,
                            self.frame_interval,
                            frames,
                            plan.exposure(),
                        )
                        .map_err(scaling_error)?;
                    if blended.is_empty() {
                        blended = series.iter().map(|x| vec![0.0; x.len()]).collect();
                    }
                    for (b, x) in blended.iter_mut().zip(&series) {
                        b.truncate(x.len());
                        for (bi, xi) in b.iter_mut().zip(x) {
                            *bi += w * xi;
                        }
                    }
                }
                if blended.first().map_or(0, Vec::len) < 2 {
                    return Err(ForwardError::Strike(format!(
                        "a record of fewer than two frames (strike at {velocity} m/s, first frame {origin} s after impact)"
                    )));
                }
                let node = &stencil[1].0;
                let chain = node.reference.chain();
                let hertz: Vec<f64> = node
                    .hertz_ratio
                    .iter()
                    .zip(&chain.hertz)
                    .map(|(q, a)| q * a)
                    .collect();
                let mut sim = observables_of_frames(
                    blended,
                    &plan.beads,
                    self.frame_interval,
                    &self.observables,
                    &hertz,
                    chain,
                    node.reference.rest(),
                );
                sim.shift_times(clock_first);
                let scale = self.observables.displacement_scale;
                plan.requests
                    .iter()
                    .map(|&(kind, index)| pick_measured(&sim, kind, index, scale))
                    .collect()
            }
        }
    }

    /// [`SharedSolve::predict`] from one solve, rescaled to `velocity`.
    fn predict_node(
        &self,
        node: &Node,
        plan: &RecordingPlan,
        velocity: f64,
        origin: f64,
    ) -> Result<Vec<f64>, ForwardError> {
        let motion = node
            .reference
            .rescaled_to(velocity)
            .map_err(scaling_error)?;
        let (start, first, frames) = self.frames(plan, motion.duration(), origin)?;
        let mut sim = motion
            .frame_observables(
                &plan.beads,
                crate::scaling::FrameGrid {
                    origin: start,
                    dt: self.frame_interval,
                    frames,
                    exposure: plan.exposure(),
                },
                &self.observables,
                &node.hertz_ratio,
            )
            .map_err(scaling_error)?;
        sim.shift_times(first);
        let scale = self.observables.displacement_scale;
        plan.requests
            .iter()
            .map(|&(kind, index)| pick_measured(&sim, kind, index, scale))
            .collect()
    }
}
