//! The observation operator: from a setup and parameter values to the predicted value of
//! every observation, computed exactly as a measurement computes it (docs/model.md,
//! "Observables").
//!
//! The chain is simulated and sampled at the camera's frame interval; the contact forces
//! are the Hertz forces of the sampled relative approaches (paper eqs. 3-4), the pulses,
//! peaks and wave speed come from [`beadfit_core::observe`], the same functions that reduce
//! measured traces. So the sampling bias of a coarsely sampled peak appears in the
//! prediction as in the data and cancels instead of biasing E or alpha.

use crate::chain::Chain;
use serde::{Deserialize, Serialize};

use crate::setup::{Field, Setup, SetupError};
use crate::simulate::{
    simulate_forces_for, PulseNeeds, RecordOptions, SimulationError, SimulationSettings,
};
use beadfit_core::dataset::{ObservationKind, Observations};
use beadfit_core::observe::{
    incident_pulse, peak_parabolic, wave_speed_observable, ContactObservation, Series,
};

/// The paper's frame rate, 111,111 frames/s.
pub const PAPER_FRAME_RATE: f64 = 111_111.0;

/// How the measurement samples the motion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Sampling {
    /// Frame rate of the camera, frames/s. Default 111,111 (the paper's).
    pub frame_rate: f64,
}

impl Default for Sampling {
    fn default() -> Self {
        Sampling {
            frame_rate: PAPER_FRAME_RATE,
        }
    }
}

/// The simulation settings of a prediction: `setup`'s settings, sampled at the camera's
/// frame interval (the simulated observables are computed from the motion sampled as the
/// camera samples it), with the adaptive integrators at the setup's `forward_tolerance`
/// and `forward_dense_output`, with `forward_integrator` (see
/// [`SimulationSettings::forward_tolerance`], [`SimulationSettings::forward_integrator`]).
pub fn forward_settings(setup: &SimulationSettings, sampling: &Sampling) -> SimulationSettings {
    SimulationSettings {
        output_interval: 1.0 / sampling.frame_rate,
        integrator: setup.forward_integrator,
        rtol: setup.forward_tolerance,
        atol: setup.forward_tolerance,
        dense_output: setup.forward_dense_output,
        ..*setup
    }
}

/// Why a prediction could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ForwardError {
    /// The parameter values make an invalid setup (e.g. a negative modulus).
    #[error("the parameter values give an invalid setup: {0}")]
    Setup(#[from] SetupError),
    /// The simulation failed.
    #[error("{0}")]
    Simulation(#[from] SimulationError),
    /// The simulated motion does not produce an observable (e.g. no pulse at a contact).
    #[error("the simulation produces no {kind} at index {index}: {reason}")]
    Missing {
        /// Kind of observation.
        kind: ObservationKind,
        /// Its index.
        index: usize,
        /// Why.
        reason: String,
    },
    /// The number of parameter values does not match the targets.
    #[error("{given} parameter values for {expected} targets")]
    Dimension {
        /// Values given.
        given: usize,
        /// Targets.
        expected: usize,
    },
    /// A bad sampling setting.
    #[error("frame rate {0} must be finite and > 0")]
    FrameRate(f64),
    /// The recording's frames cannot be predicted (another frame interval, off the grid).
    #[error("{0}")]
    Window(String),
    /// The chain breaks the striker-speed symmetry that per-recording predictions need.
    #[error("per-recording predictions need the striker-speed scaling symmetry, which this setup breaks: {0}")]
    NotScalable(String),
    /// A strike's motion could not be read (bad speed, trigger never reached, record too
    /// short).
    #[error("{0}")]
    Strike(String),
}

impl ForwardError {
    /// Whether the failure belongs to the parameter point (reject it and go on) rather than
    /// to the study (abort). Invalid setups, failed simulations and missing observables at
    /// a trial point are recoverable.
    pub fn is_recoverable(&self) -> bool {
        !matches!(
            self,
            ForwardError::Dimension { .. }
                | ForwardError::FrameRate(_)
                | ForwardError::Window(_)
                | ForwardError::NotScalable(_)
        )
    }
}

/// The Hertz coefficients the camera's force uses (docs/model.md, "Observables": the setup's
/// nominal A): the setup's chain, with speed-dependent properties at their reference
/// speed (the lab converts every strike with the same A).
///
/// # Errors
/// The setup's.
pub fn nominal_hertz(setup: &Setup) -> Result<Vec<f64>, ForwardError> {
    let mut nominal = setup.clone();
    if let Some(sd) = &setup.spec().speed_dependence {
        nominal.set("striker.velocity", sd.reference_speed)?;
    }
    Ok(Chain::from_setup(&nominal)?.hertz)
}

/// Predicts observations of one setup as functions of named numeric setup fields.
#[derive(Debug, Clone)]
pub struct ForwardModel {
    setup: Setup,
    targets: Vec<String>,
    /// The targets resolved to their fields of `setup`, once.
    fields: Vec<Field>,
    requests: Vec<(ObservationKind, usize)>,
    sampling: Sampling,
    /// Hertz coefficients of the nominal setup, per contact: the `A` with which
    /// `beadfit observe` turned measured approaches into forces.
    nominal_hertz: Vec<f64>,
    /// The recording's frames, as (index `k0` of its first frame on the grid `k / fps`
    /// since impact, number of frames), when the observations say; the prediction is made
    /// over those frames ([`ForwardModel::new`]).
    window: Option<(i64, usize)>,
}

/// Which observables a prediction reads (see [`ForwardModel::observables_for`]).
#[derive(Debug, Clone)]
struct Wanted {
    /// Incident pulse of contact k (0-based).
    contacts: Vec<bool>,
    /// Displacement peak of bead i (0-based).
    beads: Vec<bool>,
}

impl Wanted {
    /// Whether any bead's displacement is wanted.
    fn any_bead(&self) -> bool {
        self.beads.iter().any(|&b| b)
    }
}

/// Observables computed from one simulation, indexed for lookup.
#[derive(Debug, Clone, Default)]
pub struct SimulatedObservables {
    /// Incident pulse per contact (None where not found), index contact - 1.
    pub contacts: Vec<Option<ContactObservation>>,
    /// (peak displacement, time of peak) per bead.
    pub peaks: Vec<Option<(f64, f64)>>,
    /// Wave speed over the setup's contact range.
    pub wave_speed: Option<f64>,
}

impl SimulatedObservables {
    /// The same observables on a clock `offset` s later: arrival times and times of peak
    /// plus `offset` (a no-op for 0).
    pub fn shift_times(&mut self, offset: f64) {
        if offset == 0.0 {
            return;
        }
        for c in self.contacts.iter_mut().flatten() {
            c.arrival_time += offset;
        }
        for p in self.peaks.iter_mut().flatten() {
            p.1 += offset;
        }
    }
}

impl ForwardModel {
    /// A model predicting `observations` (their kinds and indices, in order) from the
    /// values of `targets` (dotted setup paths, see [`Setup::get`]).
    pub fn new(
        setup: Setup,
        targets: Vec<String>,
        observations: &Observations,
        sampling: Sampling,
    ) -> Result<Self, ForwardError> {
        let fields = resolve_inputs(&setup, &targets, &sampling)?;
        let nominal_hertz = nominal_hertz(&setup)?;
        let window = match observations.recording_names() {
            // One strike filmed everywhere: predicted on the grid k / fps from impact.
            [one] => match observations.window(one) {
                Some(w) => Some(
                    w.on_grid(1.0 / sampling.frame_rate)
                        .map_err(|e| ForwardError::Window(format!("recording {one}: {e}")))?,
                ),
                None => None,
            },
            _ => None,
        };
        Ok(ForwardModel {
            setup,
            targets,
            fields,
            requests: observations.iter().map(|o| (o.kind, o.index)).collect(),
            sampling,
            nominal_hertz,
            window,
        })
    }

    /// The nominal setup.
    pub fn setup(&self) -> &Setup {
        &self.setup
    }

    /// The parameter targets.
    pub fn targets(&self) -> &[String] {
        &self.targets
    }

    /// The current values of the targets in the nominal setup.
    pub fn nominal(&self) -> Result<Vec<f64>, ForwardError> {
        Ok(self
            .targets
            .iter()
            .map(|t| self.setup.get(t))
            .collect::<Result<Vec<_>, _>>()?)
    }

    /// The setup with the targets set to `values`.
    pub fn setup_at(&self, values: &[f64]) -> Result<Setup, ForwardError> {
        setup_with_fields(&self.setup, &self.fields, values)
    }

    /// The simulation settings used for predictions: the setup's, sampled at the frame
    /// interval.
    pub fn simulation_settings(&self, setup: &Setup) -> SimulationSettings {
        let settings = forward_settings(&setup.spec().simulation, &self.sampling);
        match self.window {
            // To the recording's last frame (half a frame more, so that rounding keeps it),
            // whatever the setup's `duration`.
            Some((k0, frames)) => SimulationSettings {
                duration: ((k0 + frames as i64 - 1).max(1) as f64 + 0.5) * settings.output_interval,
                ..settings
            },
            None => settings,
        }
    }

    /// Simulates `setup` and computes every observable the camera could give.
    ///
    /// A camera measures approaches, not forces: `beadfit observe` turns the measured
    /// approach `delta` into `A_nom delta^(3/2)` with the nominal setup's Hertz
    /// coefficient (paper eq. 4). The prediction is the same measured quantity,
    /// `A_nom delta_model^(3/2) = (A_nom / A) F_model`, so a modulus that differs from its
    /// nominal value changes the predicted forces only through the motion. (Arrival
    /// times, FWHM centres, do not depend on the scale of the force.)
    pub fn observables_of(&self, setup: &Setup) -> Result<SimulatedObservables, ForwardError> {
        self.observables_for(setup, false, None)
    }

    /// The contacts whose incident pulses and the beads whose displacement peaks the
    /// requested observations read (0-based flags; the wave speed reads every contact
    /// of its range).
    fn wanted(&self, setup: &Setup) -> Wanted {
        let n = setup.n_beads();
        let mut w = Wanted {
            contacts: vec![false; n],
            beads: vec![false; n],
        };
        for &(kind, index) in &self.requests {
            let flags = match kind {
                ObservationKind::ArrivalTime | ObservationKind::PeakForce => &mut w.contacts,
                ObservationKind::PeakDisplacement | ObservationKind::TimeToPeak => &mut w.beads,
                ObservationKind::WaveSpeed => {
                    let [a, b] = setup.spec().observables.wave_speed_range(n);
                    for f in w.contacts.iter_mut().take(b).skip(a.saturating_sub(1)) {
                        *f = true;
                    }
                    continue;
                }
            };
            if let Some(f) = index.checked_sub(1).and_then(|i| flags.get_mut(i)) {
                *f = true;
            }
        }
        w
    }

    /// What a prediction's record stores ([`ForwardModel::predict`]): displacements only
    /// when an observation is a displacement peak or its time.
    pub fn record_options(&self, setup: &Setup) -> RecordOptions {
        RecordOptions {
            displacements: self.wanted(setup).any_bead(),
        }
    }

    /// The incident pulses the requested observations need, or None if they need more
    /// (peak displacements and their times are read from the whole run).
    fn pulse_needs(&self, setup: &Setup) -> Option<PulseNeeds> {
        let n = setup.n_beads();
        let observables = setup.spec().observables;
        let mut contacts = Vec::new();
        for &(kind, index) in &self.requests {
            match kind {
                ObservationKind::ArrivalTime | ObservationKind::PeakForce => {
                    contacts.push(index.checked_sub(1)?);
                }
                ObservationKind::WaveSpeed => {
                    let [a, b] = observables.wave_speed_range(n);
                    contacts.extend(a.saturating_sub(1)..b);
                }
                ObservationKind::PeakDisplacement | ObservationKind::TimeToPeak => return None,
            }
        }
        Some(PulseNeeds {
            contacts,
            observables,
        })
    }

    /// [`ForwardModel::observables_of`]; with `early_stop`, the simulation stops once the
    /// requested observations are final (the setup's `forward_early_stop`), and only those
    /// are the full run's (the others may be truncated). With `wanted`, only the pulses
    /// and peaks it flags are extracted (the others are `None`): a prediction reads no
    /// others, and the extraction is a good part of a prediction's cost on a long record.
    fn observables_for(
        &self,
        setup: &Setup,
        early_stop: bool,
        wanted: Option<&Wanted>,
    ) -> Result<SimulatedObservables, ForwardError> {
        let chain = Chain::from_setup(setup)?;
        let settings = self.simulation_settings(setup);
        let needs = if early_stop && settings.forward_early_stop {
            self.pulse_needs(setup)
        } else {
            None
        };
        let options = RecordOptions {
            displacements: wanted.is_none_or(Wanted::any_bead),
        };
        let rec = simulate_forces_for(&chain, &settings, needs.as_ref(), options)?;
        let obs_settings = setup.spec().observables;
        let dt = rec.interval;
        // Contacts and beads the motion never reached have constant series: no pulse, and
        // a displacement peak of 0 at t = 0 (what `incident_pulse` and `peak_parabolic`
        // return for a constant series), without extracting them.
        let reached = rec.reached();
        // Times on the recording's clock: its first frame's (module docs of
        // `beadfit_core::dataset::RecordWindow`), impact without a window.
        let t0 = self.window.map_or(0.0, |(k0, _)| k0 as f64 * dt);
        let mut columns = rec.force_series_all(reached);
        let contacts: Vec<Option<ContactObservation>> = (0..rec.n)
            .map(|k| {
                if k >= reached || wanted.is_some_and(|w| !w.contacts[k]) {
                    return None;
                }
                let f = columns.column_mut(k);
                let ratio = self
                    .nominal_hertz
                    .get(k)
                    .map_or(1.0, |a| a / chain.hertz[k]);
                if ratio != 1.0 {
                    f.iter_mut().for_each(|x| *x *= ratio);
                }
                let f = over_window(f, rec.rest_force(k) * ratio, self.window);
                incident_pulse(Series { t0, dt, values: &f }, &obs_settings).map(|p| {
                    ContactObservation {
                        contact: k + 1,
                        arrival_time: p.arrival_time,
                        peak_force: p.peak,
                        merged: p.merged,
                    }
                })
            })
            .collect();
        let peaks = (0..rec.n)
            .map(|i| {
                if wanted.is_some_and(|w| !w.beads[i]) {
                    return None;
                }
                if i >= reached {
                    return Some((0.0, 0.0));
                }
                // Recorded whenever a bead is wanted (`options`).
                let u = rec.displacement_series(i)?;
                peak_parabolic(Series {
                    t0,
                    dt,
                    values: &over_window(&u, 0.0, self.window),
                })
            })
            .collect();
        let ws = wave_speed_observable(
            &contacts,
            &chain.contact_position,
            obs_settings.wave_speed_range(rec.n),
        )
        .map(|w| w.speed);
        Ok(SimulatedObservables {
            contacts,
            peaks,
            wave_speed: ws,
        })
    }

    /// Predicted values of the requested observations at parameter values `values`.
    pub fn predict(&self, values: &[f64]) -> Result<Vec<f64>, ForwardError> {
        let setup = self.setup_at(values)?;
        let wanted = self.wanted(&setup);
        let sim = self.observables_for(&setup, true, Some(&wanted))?;
        let scale = setup.spec().observables.displacement_scale;
        self.requests
            .iter()
            .map(|&(kind, index)| pick_measured(&sim, kind, index, scale))
            .collect()
    }
}

/// The recording's frames of a record sampled every `dt` from impact (sample `j` at
/// `j dt`): frames before impact at the rest value `rest`, frames past the record's end
/// (a run stopped early once its pulses are final) left out; the record itself without a
/// window.
fn over_window(f: &[f64], rest: f64, window: Option<(i64, usize)>) -> std::borrow::Cow<'_, [f64]> {
    use std::borrow::Cow;
    let Some((k0, frames)) = window else {
        return Cow::Borrowed(f);
    };
    let end = (k0 + frames as i64).clamp(0, f.len() as i64) as usize;
    if k0 >= 0 {
        let start = (k0 as usize).min(end);
        Cow::Borrowed(&f[start..end])
    } else {
        let before = (-k0) as usize;
        let mut v = Vec::with_capacity(before + end);
        v.resize(before.min(frames), rest);
        v.extend_from_slice(&f[..end]);
        Cow::Owned(v)
    }
}

/// `setup` with each of `targets` (dotted paths) set to its value in `values`.
///
/// # Errors
/// [`ForwardError::Dimension`] for a wrong number of values, else the setup's.
pub fn setup_with(
    setup: &Setup,
    targets: &[String],
    values: &[f64],
) -> Result<Setup, ForwardError> {
    if values.len() != targets.len() {
        return Err(ForwardError::Dimension {
            given: values.len(),
            expected: targets.len(),
        });
    }
    // As `Setup::set`: a target need not be set yet.
    let fields = targets
        .iter()
        .map(|t| setup.field_to_set(t))
        .collect::<Result<Vec<_>, _>>()?;
    setup_with_fields(setup, &fields, values)
}

/// `setup` with each of `fields` (resolved from it, [`Setup::field`]) set to its value
/// in `values`: the setup copied and validated once, nothing parsed or searched.
///
/// # Errors
/// [`ForwardError::Dimension`] for a wrong number of values, else the setup's refusal.
pub fn setup_with_fields(
    setup: &Setup,
    fields: &[Field],
    values: &[f64],
) -> Result<Setup, ForwardError> {
    if values.len() != fields.len() {
        return Err(ForwardError::Dimension {
            given: values.len(),
            expected: fields.len(),
        });
    }
    Ok(setup.with_fields(fields, values)?)
}

/// Checks a prediction's inputs and resolves its targets once: a frame rate finite and
/// > 0, and every target a numeric field of `setup` ([`Setup::field`]).
///
/// # Errors
/// [`ForwardError::FrameRate`] or the setup's error for the first bad target.
pub fn resolve_inputs(
    setup: &Setup,
    targets: &[String],
    sampling: &Sampling,
) -> Result<Vec<Field>, ForwardError> {
    if !(sampling.frame_rate.is_finite() && sampling.frame_rate > 0.0) {
        return Err(ForwardError::FrameRate(sampling.frame_rate));
    }
    Ok(targets
        .iter()
        .map(|t| setup.field(t))
        .collect::<Result<Vec<_>, _>>()?)
}

/// The beads (1-based, increasing, distinct) whose displacements observations of
/// `requests` read in a chain of `n` beads: contact `k` reads beads `k` and `k + 1`
/// (the wall contact `N` bead `N` only), a bead's peak that bead, the wave speed every
/// bead of its contact range `wave_range`.
pub fn beads_read(
    requests: impl IntoIterator<Item = (ObservationKind, usize)>,
    n: usize,
    wave_range: [usize; 2],
) -> Vec<usize> {
    use beadfit_core::dataset::IndexKind;
    let mut beads = Vec::new();
    for (kind, index) in requests {
        match kind.index_kind() {
            IndexKind::Contact => {
                beads.push(index);
                if index < n {
                    beads.push(index + 1);
                }
            }
            IndexKind::Bead => beads.push(index),
            IndexKind::Chain => {
                let [a, b] = wave_range;
                beads.extend(a..=(b + 1).min(n));
            }
        }
    }
    beads.sort_unstable();
    beads.dedup();
    beads
}

/// [`pick`] as a camera whose displacements are `scale` times the true ones measures it
/// ([`beadfit_core::observe::scale_measured`]; `observables.displacement_scale`): what
/// every prediction compares with the data.
pub fn pick_measured(
    sim: &SimulatedObservables,
    kind: ObservationKind,
    index: usize,
    scale: f64,
) -> Result<f64, ForwardError> {
    pick(sim, kind, index).map(|v| beadfit_core::observe::scale_measured(kind, v, scale))
}

/// The value of one observation in a simulation's observables.
pub fn pick(
    sim: &SimulatedObservables,
    kind: ObservationKind,
    index: usize,
) -> Result<f64, ForwardError> {
    let missing = |reason: &str| ForwardError::Missing {
        kind,
        index,
        reason: reason.to_string(),
    };
    let contact = || {
        sim.contacts
            .get(index.wrapping_sub(1))
            .copied()
            .flatten()
            .ok_or_else(|| missing("no incident pulse is found at this contact"))
    };
    let peak = || {
        sim.peaks
            .get(index.wrapping_sub(1))
            .copied()
            .flatten()
            .ok_or_else(|| missing("no displacement record for this bead"))
    };
    match kind {
        ObservationKind::ArrivalTime => Ok(contact()?.arrival_time),
        ObservationKind::PeakForce => Ok(contact()?.peak_force),
        ObservationKind::PeakDisplacement => Ok(peak()?.0),
        ObservationKind::TimeToPeak => Ok(peak()?.1),
        ObservationKind::WaveSpeed => sim
            .wave_speed
            .ok_or_else(|| missing("fewer than two arrivals fall in the wave-speed range")),
    }
}
