//! Virtual experiments in the paper's protocol (`beadfit synth --protocol
//! per-interface`): every interface filmed in its own strike (docs/model.md, "The
//! experiment's protocol"; the paper's Experimental Approach: "Each experimental run
//! records the temporal evolution of the displacements of the two particles near a
//! single contact point").
//!
//! For interface `n = 1..N-1` (beads `n` and `n + 1`), recording `interface_NN`:
//!
//! 1. The striker speed `V_n` is drawn from a normal distribution around the setup's
//!    value with sd `velocity_sd` (the same flag as the same-strike protocol; default
//!    0.10 m/s, between the paper's 0.102 m/s steel and 0.110 m/s PTFE over ten
//!    strikes), redrawn if not > 0; `velocity_sd = 0` keeps every strike at the setup's
//!    speed.
//! 2. The chain is simulated at `V_n` on its own (no strike is derived from another:
//!    the truth does not rely on the speed scaling that inference may use), stored every
//!    sixteenth of a frame and read between samples by [`beadfit_model::scaling`]'s
//!    interpolation.
//! 3. The camera is triggered when the sensor's reading first reaches `trigger_force`
//!    (N; 0 = the contact instant). The sensor is the piezo disc in the truth setup's
//!    sensor bead (default bead 2, the struck bead), and it reads the force through the
//!    disc, the mean of the bead's two contact forces for a disc at its centre
//!    ([`beadfit_model::setup::Sensor`]). This is our reading of the paper's
//!    "synchronized with respect to this instant of impact", not its words.
//! 4. A free-running frame clock: the first frame is exposed at the trigger plus a
//!    phase drawn uniformly from `[0, 1 / fps)` (`random_phase = false`: 0). Frame `k`
//!    is exposed at `t_trig + phase + k / fps` after impact and recorded at time
//!    `k / fps`: the recording's clock starts at its trigger plus phase. There are no
//!    pre-trigger frames; the recording runs to the setup's duration.
//! 5. The frames are rendered and the edges extracted as in the same-strike protocol
//!    (camera and noise as there; the camera noise of interface `n` uses the ChaCha8
//!    stream `n` of the seed, as there), giving `interface_NN.csv`.
//! 6. observations.csv is `beadfit observe interface_*.csv` (each file one recording,
//!    [`crate::reduce::reduce_recordings`]), with the `recording` column.
//!
//! **Several speeds, some interfaces.** With `speeds` (the nominal speeds of several
//! ramp heights, m/s) every filmed interface is struck once per speed, each strike's
//! speed drawn around its own nominal as in 1; the recordings are then named
//! `v{g}_interface_NN` (`g = 1, 2, ...` in the order given). `interfaces` films a
//! subset (default: every interface). With `speed_measurement_sd > 0` each strike's
//! speed is also "measured" (the truth plus a normal error of that sd, as a camera
//! tracking the striker gives it) and written to strikes.csv (`recording,velocity,sd`,
//! the `[recordings] measured` file of a study). Strike `(g, n)` draws from the streams
//! of interface `n + 2^20 (g - 1)`, so a one-speed dataset is the same as before.
//!
//! **A plan** (`plan`, `beadfit synth --plan plan.csv`: `interface,speed` rows, as
//! `beadfit design` writes them) lists the strikes themselves, an interface filmed
//! several times if the plan says so. Speed group `g` is the rank of a strike's speed
//! among the plan's distinct speeds; the second and later strikes of one interface at
//! one speed are named `v{g}_interface_NN_k` and draw from the streams of interface
//! `n + 2^20 (g - 1) + 2^26 (k - 1)`.
//!
//! truth.json lists each recording's speed, trigger delay, phase and time origin, and
//! its noise-free observations (the truth sampled at the recording's exposure times,
//! on its clock). The speed and phase of interface `n` come from the ChaCha8 stream
//! `STRIKE_STREAM + n` of the seed, so a dataset is reproducible from its seed and
//! does not depend on the number of threads that simulate the strikes.

use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use super::{material_parameters, SynthError, SynthSettings};
use crate::camera::{Camera, InterfaceGeometry};
use crate::displacement::DisplacementTraces;
use crate::edge::{extract_displacements, ExtractionSettings};
use crate::frame::Frame;
use crate::frames::{write_frames, FrameFileFormat};
use crate::reduce::reduce_recordings;
use beadfit_core::dataset::{
    write_observations_with_correlations, write_traces, Observation, RecordingSet, Traces,
};
use beadfit_core::output::{write_file_atomic, write_json_atomic, AtomicDir, OutputError};
use beadfit_model::forward::SimulatedObservables;
use beadfit_model::scaling::{ReferenceMotion, ScalingError};
use beadfit_model::setup::Setup;
use beadfit_model::simulate::{simulate, SimulationSettings};

/// Default trigger threshold, N: a value below the first contact's peak on every
/// reference chain. (The figures below are contact 1's force alone, measured when the
/// trigger read it; the default sensor reads the mean of contacts 1 and 2, which reaches
/// the same threshold later.) On the reference setups at their nominal speeds, 5 N is 0.3 % of
/// contact 1's peak (elastic) force on steel (1440 N at 1.49 m/s), reached 0.15 us
/// after contact, and 9 % of it on PTFE (54 N at 1.29 m/s), reached 0.56 us after
/// contact: the total force includes Tsuji's term `alpha sqrt(m* A) delta^(1/4)
/// delta'`, which carries the force at onset (PTFE alpha = 0.30). On the elastic part
/// alone the same threshold would be reached after about 0.4 us (steel) and 17 us
/// (PTFE).
pub const DEFAULT_TRIGGER_FORCE: f64 = 5.0;

/// First ChaCha8 stream of the strikes' speed and phase draws (the camera noise of
/// interface `n` uses stream `n`).
pub const STRIKE_STREAM: u64 = 1 << 32;

/// Storage steps of the truth per frame interval.
const STEPS_PER_FRAME: f64 = 16.0;

/// Settings of the per-interface protocol. Every field has a default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PerInterfaceSettings {
    /// Threshold of the sensor's force that triggers the camera, N; 0 = the contact
    /// instant. Default [`DEFAULT_TRIGGER_FORCE`].
    pub trigger_force: f64,
    /// Draw each recording's frame phase uniformly from `[0, 1 / fps)`; false: 0.
    /// Default true.
    pub random_phase: bool,
    /// Nominal striker speeds of the ramp heights, m/s (module docs). Default empty:
    /// the setup's speed alone.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub speeds: Vec<f64>,
    /// The interfaces filmed (1..N-1). Default empty: every one.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub interfaces: Vec<usize>,
    /// sd of each strike's measured speed written to strikes.csv, m/s; 0 (default):
    /// no strikes.csv.
    pub speed_measurement_sd: f64,
    /// A plan of strikes, each an interface at a nominal speed, repeats allowed (module
    /// docs; `beadfit design`'s plan.csv). Default empty: `speeds` x `interfaces`.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub plan: Vec<PlannedStrike>,
}

/// One strike of a plan: an interface filmed at a nominal speed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannedStrike {
    /// The interface (1..N-1).
    pub interface: usize,
    /// The nominal striker speed, m/s.
    pub speed: f64,
}

/// Offset between the random streams of two repeats of one interface at one speed.
pub const REPEAT_STREAM_STRIDE: u64 = 1 << 26;

/// Offset between the random streams of two speeds of one interface (module docs).
pub const SPEED_STREAM_STRIDE: u64 = 1 << 20;

impl Default for PerInterfaceSettings {
    fn default() -> Self {
        PerInterfaceSettings {
            trigger_force: DEFAULT_TRIGGER_FORCE,
            random_phase: true,
            speeds: Vec::new(),
            interfaces: Vec::new(),
            speed_measurement_sd: 0.0,
            plan: Vec::new(),
        }
    }
}

/// How the interfaces are filmed.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    /// One strike filmed at every interface at once (a multi-camera rig); the default.
    #[default]
    SameStrike,
    /// Every interface in its own strike (the paper's protocol; module docs).
    PerInterface(PerInterfaceSettings),
}

impl Protocol {
    /// Whether this is [`Protocol::SameStrike`].
    pub fn is_same_strike(&self) -> bool {
        matches!(self, Protocol::SameStrike)
    }
}

/// The truth of one recording.
#[derive(Debug, Clone, Serialize)]
pub struct RecordingTruth {
    /// Its name, `interface_NN`.
    pub name: String,
    /// The interface n: beads n and n + 1.
    pub interface: usize,
    /// The beads filmed.
    pub beads: [usize; 2],
    /// This strike's striker speed, m/s.
    pub striker_velocity: f64,
    /// The nominal speed it was drawn around, m/s.
    pub nominal_velocity: f64,
    /// Its measured speed (strikes.csv), m/s, if measured.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub measured_velocity: Option<f64>,
    /// Time from impact to the trigger, s.
    pub trigger_delay_s: f64,
    /// Frame phase: time from the trigger to the first frame's nominal exposure, s, in
    /// `[0, 1 / fps)`.
    pub frame_phase_s: f64,
    /// The recording's time origin after impact, `trigger_delay_s + frame_phase_s`.
    pub time_origin_s: f64,
    /// The camera's exposure-start jitter drawn for this recording, s (0 by default).
    pub exposure_offset_s: f64,
    /// Frames recorded.
    pub frames: usize,
    /// The recording's noise-free observations, in its rows' order in
    /// observations.csv (rows the truth does not have are in `spurious_observations`).
    pub noise_free_observations: Vec<Observation>,
    /// Observations the noisy data gave that the noise-free truth does not have.
    pub spurious_observations: Vec<Observation>,
    /// Estimated displacement noise per bead (bead, m).
    pub displacement_noise_m: Vec<(usize, f64)>,
}

/// truth.json of a per-interface virtual experiment.
#[derive(Debug, Clone, Serialize)]
pub struct PerInterfaceTruth {
    /// beadfit version.
    pub beadfit_version: &'static str,
    /// The seed.
    pub seed: u64,
    /// `"per_interface"`.
    pub protocol: &'static str,
    /// The nominal striker speed of setup.toml, m/s (each strike's is in `recordings`).
    pub nominal_striker_velocity: f64,
    /// The sd of the strikes' speeds, m/s.
    pub velocity_sd: f64,
    /// The trigger threshold, N.
    pub trigger_force_n: f64,
    /// The sensor whose reading triggers the camera (the truth setup's).
    pub sensor: beadfit_model::setup::Sensor,
    /// Every numeric material and damping field of the true setup, by target path
    /// (`striker.velocity`: the nominal speed).
    pub parameters: Vec<(String, f64)>,
    /// Every recording's truth, in interface order.
    pub recordings: Vec<RecordingTruth>,
    /// All recordings' noise-free observations, in observations.csv's row order
    /// (spurious rows left out).
    pub noise_free_observations: Vec<Observation>,
    /// Contacts left out because their pulse merged with the wall reflection (any
    /// recording).
    pub merged_contacts: Vec<usize>,
    /// The effective settings.
    pub settings: SynthSettings,
}

/// A per-interface virtual experiment in memory.
#[derive(Debug, Clone)]
pub struct PerInterfaceDataset {
    /// One traces per recording: `(name, traces)` in interface order, the traces on
    /// the recording's clock.
    pub recordings: Vec<(String, Traces)>,
    /// The observations, named by recording.
    pub observations: beadfit_core::dataset::Observations,
    /// The truth.
    pub truth: PerInterfaceTruth,
    /// Each recording's frames (when kept), by recording name.
    pub frames: Vec<(String, Vec<Frame>)>,
}

/// One strike filmed at one interface, before the reduction.
struct Strike {
    name: String,
    interface: usize,
    velocity: f64,
    nominal: f64,
    measured: Option<f64>,
    trigger: f64,
    phase: f64,
    offset: f64,
    traces: Traces,
    frames: Vec<Frame>,
    truth_observables: SimulatedObservables,
}

/// Runs a virtual experiment of `nominal` in the paper's protocol (module docs).
///
/// # Errors
/// [`SynthError::Settings`] for a protocol other than per-interface, a negative or
/// non-finite `velocity_sd` or trigger force, or a strike whose sensor force never
/// reaches the trigger force or that leaves fewer than three frames; else the camera's, extraction's, simulation's
/// or reduction's error.
pub fn synthesize_per_interface(
    nominal: &Setup,
    settings: &SynthSettings,
) -> Result<PerInterfaceDataset, SynthError> {
    let Protocol::PerInterface(protocol) = &settings.protocol else {
        return Err(SynthError::Settings(
            "synthesize_per_interface needs protocol = per_interface".into(),
        ));
    };
    if !(settings.velocity_sd.is_finite() && settings.velocity_sd >= 0.0) {
        return Err(SynthError::Settings(format!(
            "velocity_sd = {} must be finite and >= 0",
            settings.velocity_sd
        )));
    }
    if !(protocol.trigger_force.is_finite() && protocol.trigger_force >= 0.0) {
        return Err(SynthError::Settings(format!(
            "trigger_force = {} N must be finite and >= 0",
            protocol.trigger_force
        )));
    }
    if !(protocol.speed_measurement_sd.is_finite() && protocol.speed_measurement_sd >= 0.0) {
        return Err(SynthError::Settings(format!(
            "speed_measurement_sd = {} m/s must be finite and >= 0",
            protocol.speed_measurement_sd
        )));
    }
    if let Some(bad) = protocol
        .speeds
        .iter()
        .find(|v| !(v.is_finite() && **v > 0.0))
    {
        return Err(SynthError::Settings(format!(
            "speeds: {bad} m/s is not a speed > 0"
        )));
    }
    settings.camera.validate()?;
    let n = nominal.n_beads();
    if let Some(bad) = protocol
        .interfaces
        .iter()
        .chain(protocol.plan.iter().map(|p| &p.interface))
        .find(|&&i| i == 0 || i >= n)
    {
        return Err(SynthError::Settings(format!(
            "interfaces: {bad} is not an interface of the {n}-bead chain (1..{})",
            n - 1
        )));
    }
    if let Some(bad) = protocol
        .plan
        .iter()
        .find(|p| !(p.speed.is_finite() && p.speed > 0.0))
    {
        return Err(SynthError::Settings(format!(
            "plan: interface {} at {} m/s is not a speed > 0",
            bad.interface, bad.speed
        )));
    }
    if !protocol.plan.is_empty() && (!protocol.speeds.is_empty() || !protocol.interfaces.is_empty())
    {
        return Err(SynthError::Settings(
            "a plan names its own interfaces and speeds: give it without speeds or interfaces"
                .into(),
        ));
    }
    let jobs: Vec<Job> = if protocol.plan.is_empty() {
        let interfaces: Vec<usize> = if protocol.interfaces.is_empty() {
            (1..n).collect()
        } else {
            let mut v = protocol.interfaces.clone();
            v.sort_unstable();
            v.dedup();
            v
        };
        let speeds: Vec<Option<f64>> = if protocol.speeds.is_empty() {
            vec![None]
        } else {
            protocol.speeds.iter().copied().map(Some).collect()
        };
        let several = speeds.len() > 1;
        speeds
            .iter()
            .enumerate()
            .flat_map(|(g, &v)| {
                interfaces.iter().map(move |&i| Job {
                    name: if several {
                        format!("v{}_{}", g + 1, recording_name(i))
                    } else {
                        recording_name(i)
                    },
                    interface: i,
                    speed: v,
                    stream: i as u64 + SPEED_STREAM_STRIDE * g as u64,
                })
            })
            .collect()
    } else {
        plan_jobs(&protocol.plan)
    };
    let strikes: Vec<Strike> = jobs
        .into_par_iter()
        .map(|job| strike(nominal, settings, protocol, job))
        .collect::<Result<_, _>>()?;

    let set = RecordingSet::named(
        strikes
            .iter()
            .map(|s| (s.name.clone(), s.traces.clone()))
            .collect(),
    )?;
    let reduced = reduce_recordings(&set, nominal, &settings.reduce)?;
    let obs = &reduced.observations;
    let mut recordings = Vec::with_capacity(strikes.len());
    let mut noise_free_all = Vec::new();
    let mut noise = reduced.noise.iter();
    for s in &strikes {
        let mut noise_free = Vec::new();
        let mut spurious = Vec::new();
        if let Some(group) = obs.recording(&s.name) {
            for (_, o) in group.iter() {
                match beadfit_model::forward::pick(&s.truth_observables, o.kind, o.index) {
                    Ok(v) => noise_free.push(Observation { value: v, ..*o }),
                    Err(_) => spurious.push(*o),
                }
            }
        }
        noise_free_all.extend(noise_free.iter().copied());
        // reduce_recordings lists each recording's measured beads in order.
        let beads = s.traces.bead_indices().count();
        let displacement_noise_m = noise.by_ref().take(beads).copied().collect();
        recordings.push(RecordingTruth {
            name: s.name.clone(),
            interface: s.interface,
            beads: [s.interface, s.interface + 1],
            striker_velocity: s.velocity,
            nominal_velocity: s.nominal,
            measured_velocity: s.measured,
            trigger_delay_s: s.trigger,
            frame_phase_s: s.phase,
            time_origin_s: s.trigger + s.phase,
            exposure_offset_s: s.offset,
            frames: s.traces.len(),
            noise_free_observations: noise_free,
            spurious_observations: spurious,
            displacement_noise_m,
        });
    }
    let frames = if settings.write_frames {
        strikes
            .iter()
            .map(|s| (s.name.clone(), s.frames.clone()))
            .collect()
    } else {
        Vec::new()
    };
    Ok(PerInterfaceDataset {
        truth: PerInterfaceTruth {
            beadfit_version: beadfit_core::VERSION,
            seed: settings.seed,
            protocol: "per_interface",
            nominal_striker_velocity: nominal.spec().striker.velocity,
            velocity_sd: settings.velocity_sd,
            trigger_force_n: protocol.trigger_force,
            sensor: nominal.spec().sensor,
            parameters: material_parameters(nominal),
            recordings,
            noise_free_observations: noise_free_all,
            merged_contacts: reduced.merged.clone(),
            settings: settings.clone(),
        },
        recordings: strikes.into_iter().map(|s| (s.name, s.traces)).collect(),
        observations: reduced.observations,
        frames,
    })
}

/// Name of interface `n`'s recording.
pub fn recording_name(interface: usize) -> String {
    format!("interface_{interface:02}")
}

fn settings_error(e: impl std::fmt::Display) -> SynthError {
    SynthError::Settings(e.to_string())
}

/// One strike to make: its recording's name, interface, nominal speed (None: the
/// setup's) and random stream.
struct Job {
    name: String,
    interface: usize,
    speed: Option<f64>,
    stream: u64,
}

/// The strikes of a plan (module docs): speed group `g` is the rank of the strike's
/// speed among the plan's distinct speeds, and the `k`-th strike of one interface at
/// one speed is named with `_k` for `k >= 2` and draws from the streams of interface
/// `n + 2^20 (g - 1) + 2^26 (k - 1)`.
fn plan_jobs(plan: &[PlannedStrike]) -> Vec<Job> {
    plan_strikes(plan)
        .into_iter()
        .zip(plan)
        .map(|(s, p)| Job {
            name: s.name,
            interface: p.interface,
            speed: Some(p.speed),
            stream: p.interface as u64
                + SPEED_STREAM_STRIDE * s.group as u64
                + REPEAT_STREAM_STRIDE * s.repeat as u64,
        })
        .collect()
}

/// How a plan's strike is named and which streams it draws from (module docs).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlanName {
    /// The recording's name, `v{g}_interface_NN` or `v{g}_interface_NN_k`.
    pub name: String,
    /// Speed group `g - 1`: the rank of its speed among the plan's distinct speeds.
    pub group: usize,
    /// Earlier strikes of the same interface at the same speed (`k - 1`).
    pub repeat: usize,
}

/// The names of a plan's strikes, in order (module docs): what `synth --plan` calls
/// its recordings, and `beadfit design` writes in plan.csv.
pub fn plan_strikes(plan: &[PlannedStrike]) -> Vec<PlanName> {
    let mut speeds: Vec<f64> = plan.iter().map(|p| p.speed).collect();
    speeds.sort_by(f64::total_cmp);
    speeds.dedup();
    let mut seen: Vec<(usize, usize)> = Vec::new();
    plan.iter()
        .map(|p| {
            let group = speeds.iter().position(|&v| v == p.speed).unwrap_or(0);
            let repeat = seen.iter().filter(|&&x| x == (group, p.interface)).count();
            seen.push((group, p.interface));
            let base = format!("v{}_{}", group + 1, recording_name(p.interface));
            PlanName {
                name: if repeat == 0 {
                    base
                } else {
                    format!("{base}_{}", repeat + 1)
                },
                group,
                repeat,
            }
        })
        .collect()
}

/// Strike, trigger and film `job`'s interface at its speed.
fn strike(
    nominal: &Setup,
    settings: &SynthSettings,
    protocol: &PerInterfaceSettings,
    job: Job,
) -> Result<Strike, SynthError> {
    let Job {
        name,
        interface: iface,
        speed,
        stream,
    } = job;
    let rate = settings.camera.frame_rate_hz;
    let v_nom = speed.unwrap_or(nominal.spec().striker.velocity);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(settings.seed);
    rng.set_stream(STRIKE_STREAM + stream);
    let velocity = if settings.velocity_sd > 0.0 {
        let d = Normal::new(v_nom, settings.velocity_sd).map_err(settings_error)?;
        // Redraw a non-physical (<= 0) speed; with the paper's scatter this never happens.
        (0..100)
            .map(|_| d.sample(&mut rng))
            .find(|v| *v > 0.0)
            .unwrap_or(v_nom)
    } else {
        v_nom
    };
    // Always drawn, so that the speeds do not depend on the phase setting.
    let u: f64 = rng.random();
    let phase = if protocol.random_phase { u / rate } else { 0.0 };
    // Drawn after the phase, so that the speeds and phases do not depend on it.
    let z: f64 = rng.sample(rand_distr::StandardNormal);
    let measured_speed = (protocol.speed_measurement_sd > 0.0)
        .then_some(velocity + protocol.speed_measurement_sd * z);

    let mut truth = nominal.clone();
    truth.set("striker.velocity", velocity)?;
    let chain = beadfit_model::chain::Chain::from_setup(&truth)?;
    let sim = SimulationSettings {
        output_interval: 1.0 / (STEPS_PER_FRAME * rate),
        ..truth.spec().simulation
    };
    let trajectory = simulate(&chain, &sim)?;
    let reference = ReferenceMotion::from_trajectory(&chain, &trajectory)
        .map_err(|e| SynthError::Settings(format!("{name}: {e}")))?;
    drop(trajectory);
    let motion = reference.at_speed(velocity).map_err(settings_error)?;
    let scaling = |e: ScalingError| SynthError::Settings(format!("{name}: {e}"));
    let sensor = truth.spec().sensor;
    let trigger = motion
        .first_reaching(sensor, protocol.trigger_force)
        .map_err(scaling)?
        .ok_or_else(|| {
            SynthError::Settings(format!(
                "{name}: the reading of the sensor in bead {} never reaches the trigger force {} N within the {} s simulated (striker at {velocity} m/s)",
                sensor.bead,
                protocol.trigger_force,
                motion.duration()
            ))
        })?;
    let origin = trigger + phase;
    // The truth every quarter frame from the first exposure: frames fall on samples.
    let step = 0.25 / rate;
    let span = motion.duration() - origin;
    let samples = if span > 0.0 {
        (span / step * (1.0 - 1e-12)).floor() as usize + 1
    } else {
        0
    };
    if samples < 12 {
        return Err(SynthError::Settings(format!(
            "{name}: the trigger at {trigger} s leaves fewer than 3 frames of the {} s simulated",
            motion.duration()
        )));
    }
    let times: Vec<f64> = (0..samples).map(|j| origin + j as f64 * step).collect();
    let truth_pair = DisplacementTraces::new(
        times.clone(),
        motion.displacement_series(iface, &times).map_err(scaling)?,
        motion
            .displacement_series(iface + 1, &times)
            .map_err(scaling)?,
    )
    .map_err(settings_error)?;
    let camera = Camera::new(
        settings.camera.clone(),
        InterfaceGeometry {
            radius_left_m: chain.radius[iface - 1],
            radius_right_m: chain.radius[iface],
        },
    )?;
    let mut camera_rng = rand_chacha::ChaCha8Rng::seed_from_u64(settings.seed);
    camera_rng.set_stream(stream);
    let recording = camera.render_sequence(&truth_pair, &mut camera_rng)?;
    let extraction = ExtractionSettings {
        frame_rate_hz: rate,
        pixel_size_m: settings.camera.pixel_size_m,
        ..settings.extraction.clone()
    };
    let measured = extract_displacements(&recording.frames, &extraction).map_err(|source| {
        SynthError::Edge {
            interface: iface,
            source,
        }
    })?;
    let cells = |u: &[f64]| u.iter().map(|x| Some(*x)).collect::<Vec<_>>();
    let traces = Traces::new(
        measured.time_s.clone(),
        vec![
            (iface, cells(&measured.u_left)),
            (iface + 1, cells(&measured.u_right)),
        ],
        chain.len(),
    )?;
    // The truth as the camera sampled it, on the recording's clock (the nominal and the
    // true Hertz coefficients agree: the setup is the truth but for the speed).
    let truth_observables = motion
        .observables(
            &[iface, iface + 1],
            &recording.exposure_times_s,
            origin,
            &truth.spec().observables,
            &vec![1.0; chain.len()],
        )
        .map_err(scaling)?;
    Ok(Strike {
        name,
        interface: iface,
        velocity,
        nominal: v_nom,
        measured: measured_speed,
        trigger,
        phase,
        offset: recording.start_offset_s,
        traces,
        frames: if settings.write_frames {
            recording.frames
        } else {
            Vec::new()
        },
        truth_observables,
    })
}

/// Writes a per-interface dataset folder atomically: setup.toml (nominal), truth.json,
/// one `interface_NN.csv` per recording, observations.csv (with the recording column),
/// and frames/interface_NN/ when kept.
///
/// # Errors
/// The first file that cannot be written.
pub fn write_per_interface_dataset(
    dir: &Path,
    nominal: &Setup,
    data: &PerInterfaceDataset,
    command: &str,
) -> Result<PathBuf, SynthError> {
    let out = AtomicDir::new(dir)?;
    write_file_atomic(&out.path("setup.toml"), nominal.to_toml_string().as_bytes())?;
    #[derive(Serialize)]
    struct TruthFile<'a> {
        command: &'a str,
        #[serde(flatten)]
        truth: &'a PerInterfaceTruth,
    }
    write_json_atomic(
        &out.path("truth.json"),
        &TruthFile {
            command,
            truth: &data.truth,
        },
    )?;
    for (name, traces) in &data.recordings {
        write_traces(&out.path(&format!("{name}.csv")), traces)?;
    }
    write_observations_with_correlations(&out.path("observations.csv"), &data.observations)?;
    if !data.frames.is_empty() {
        let frames_dir = out.path("frames");
        std::fs::create_dir_all(&frames_dir).map_err(|source| OutputError::Io {
            path: frames_dir.clone(),
            source,
        })?;
        for (name, frames) in &data.frames {
            write_frames(&frames_dir.join(name), frames, FrameFileFormat::Png)?;
        }
    }
    let measured: Vec<(&str, f64)> = data
        .truth
        .recordings
        .iter()
        .filter_map(|r| r.measured_velocity.map(|v| (r.name.as_str(), v)))
        // A recording whose every observation was left out is not in the data.
        .filter(|(name, _)| {
            data.observations
                .recording_names()
                .iter()
                .any(|n| n == name)
        })
        .collect();
    if !measured.is_empty() {
        let Protocol::PerInterface(p) = &data.truth.settings.protocol else {
            return Err(SynthError::Settings(
                "measured speeds without the per-interface protocol".into(),
            ));
        };
        let mut text = String::from("recording,velocity,sd\n");
        for (name, v) in measured {
            text.push_str(&format!("{name},{v:.9},{:e}\n", p.speed_measurement_sd));
        }
        write_file_atomic(&out.path("strikes.csv"), text.as_bytes())?;
    }
    Ok(out.commit()?)
}

/// Reads a plan of strikes (`beadfit synth --plan`): a CSV file with the columns
/// `interface` and `speed` (m/s) in any order, one row per strike, other columns
/// ignored (`beadfit design` writes `recording,interface,speed`).
///
/// # Errors
/// [`SynthError::Settings`] naming the file, and the line and value of a bad row.
pub fn read_plan(path: &Path) -> Result<Vec<PlannedStrike>, SynthError> {
    let bad = |msg: String| SynthError::Settings(format!("{}: {msg}", path.display()));
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_path(path)
        .map_err(|e| bad(e.to_string()))?;
    let headers = reader.headers().map_err(|e| bad(e.to_string()))?.clone();
    let column = |name: &str| {
        headers.iter().position(|h| h == name).ok_or_else(|| {
            bad(format!(
                "no `{name}` column (the header is `{}`)",
                headers.iter().collect::<Vec<_>>().join(",")
            ))
        })
    };
    let (ci, cs) = (column("interface")?, column("speed")?);
    let mut plan = Vec::new();
    for (k, row) in reader.records().enumerate() {
        let line = k + 2;
        let row = row.map_err(|e| bad(format!("line {line}: {e}")))?;
        let field = |c: usize| row.get(c).unwrap_or("");
        let interface = field(ci).parse::<usize>().map_err(|_| {
            bad(format!(
                "line {line}: interface = {:?} is not an interface number",
                field(ci)
            ))
        })?;
        let speed = field(cs)
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite() && *v > 0.0)
            .ok_or_else(|| {
                bad(format!(
                    "line {line}: speed = {:?} is not a speed > 0 (m/s)",
                    field(cs)
                ))
            })?;
        plan.push(PlannedStrike { interface, speed });
    }
    if plan.is_empty() {
        return Err(bad("no strikes".into()));
    }
    Ok(plan)
}
